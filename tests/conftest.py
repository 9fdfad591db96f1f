"""Shared small problems for the simulator tests."""

from __future__ import annotations

import pytest
import torch

from metarobo.actuation import Clamp, PrescribedMotion
from metarobo.effects import Contact, GroundDamping, Hinges, RelativeDamping
from metarobo.geometry import rotating_squares
from metarobo.scene import Scene
from metarobo.signals import RaisedCosine

torch.set_num_threads(1)


def small_scene(n_cols=4, n_rows=3, effects=None, f=30.0, amp=2.0, angle=15.0, drive=True, clamps=True, stiffness=(19.48, 3.683, 2.64)):
    d = rotating_squares(n_cols, n_rows, angle)
    eff = effects if effects is not None else (Hinges(*stiffness), GroundDamping(), Contact())
    cl = (Clamp(0), Clamp(n_cols - 1)) if clamps else ()
    dr = (PrescribedMotion(n_cols // 2, RaisedCosine(f, amp)),) if drive else ()
    return Scene(d, eff, clamps=cl, drives=dr, endeffector=n_cols * n_rows - 1)


@pytest.fixture
def scene():
    return small_scene()


def random_state(n_blocks, batch=1, scale=0.3, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    q = (torch.rand(batch, n_blocks, 3, generator=g, dtype=dtype) - 0.5) * scale
    qd = (torch.rand(batch, n_blocks, 3, generator=g, dtype=dtype) - 0.5) * 50 * scale
    return q, qd


#: the kind of each shipped config (experiments/, experiments/rules/) that is not an optimisation config:
#: what its command checks it as (tests/test_config.py, tests/test_config_keys.py)
SHIPPED_KIND = {
    "bench_13x7": "experiment", "demo_small": "experiment", "calibrate_dynamic": "calibration_dynamic",
    "calibrate_static": "calibration_static", "multigait": "multigait", "multigait_thesis": "multigait",
    "multigait_thesis_low_damping": "multigait", "multigait_thesis_low_damping_found": "multigait",
    "multigait_thesis_low_damping_weighted": "multigait", "multigait_thesis_low_damping_block_contact": "multigait",
    "multigait_thesis_found": "multigait", "multigait_thesis_block_contact": "multigait",
    "multigait_thesis_block_contact_found": "multigait",
    "multigait_thesis_block_contact_from_low_damping": "multigait",
    "multigait_thesis_damping05_block_contact": "multigait", "multigait_thesis_damping07_block_contact": "multigait",
    "multigait_thesis_damping05_block_contact_found": "multigait", "schedule_example": "schedule",
    "surrogate_multigait": "surrogate", "surrogate_multigait_thesis": "surrogate",
    "surrogate_walker_velocity": "surrogate", "multigait_thesis_budget": "multigait",
    "walker_ppo": "policy", "walker_ppo_stage": "policy", "walker_rllib": "rllib",
}

__all__ = ["SHIPPED_KIND", "Contact", "GroundDamping", "Hinges", "RelativeDamping", "random_state", "small_scene"]
