"""Walker helpers: floor scenes, body state, forward velocity and its gradient, standing check,
actuator envelope, floor study."""

import math

import numpy as np
import pytest
import torch

from metarobo.errors import ConfigError
from metarobo.hardware.limits import XLA_5_55_1250
from metarobo.optimize import problem_from_config
from metarobo.paths import ellipse
from metarobo.scene import scene_from_config
from metarobo.simulate import Trajectory
from metarobo.walker import (
    VelocityProblem,
    amplitude_limit_mm,
    body_state,
    check_stands,
    floor_scene,
    floor_study,
    forward_velocity,
    free_scene,
)


def _cfg(n_cols=5, n_rows=3, floor=True, f=40.0):
    effects = ["hinges", {"type": "ground_damping", "zeta": 0.05}]
    if floor:
        effects += ["gravity", {"type": "floor"}, {"type": "floor_friction", "mu": 0.4}]
    return {
        "grid": {"n_cols": n_cols, "n_rows": n_rows},
        "effects": effects,
        "struts": [{"block_a": "bottom_middle", "block_b": "top_middle", "pinned_midpoint": not floor, "actuator_mass": 2e-6,
                    "signal": {"type": "triangle", "frequency_hz": f, "amplitude_mm": 1.0}}],
        "endeffector": "lower_right",
        "target": {"type": "ellipse", "ra_mm": 1.0, "rb_mm": 0.5, "n_points": 8},
        "simulation": {"n_periods": 3, "solver": "verlet", "cfl": 1.0, "dtype": "float64"},
        "optimizer": {"maxeval": 2, "optimize_amplitude": False, "constraints": {"actuator": False}},
    }


def test_floor_scene_and_free_scene_switch_the_model():
    scene = scene_from_config(_cfg(floor=False))
    fs = floor_scene(scene, {"mu": 0.7})
    assert [e.name for e in fs.effects][-3:] == ["gravity", "floor", "floor_friction"]
    assert fs.effect("floor_friction").mu == 0.7 and not fs.struts[0].pinned_midpoint
    back = free_scene(fs)
    assert [e.name for e in back.effects] == [e.name for e in scene.effects] and back.struts[0].pinned_midpoint
    with pytest.raises(ConfigError, match="unknown keys"):
        floor_scene(scene, {"friction": 0.3})


def test_body_state_and_velocity_of_a_rigid_translation():
    scene = scene_from_config(_cfg())
    t = torch.linspace(0, 0.5, 101, dtype=torch.float64)
    q = torch.zeros(2, 101, scene.design.n_blocks, 3, dtype=torch.float64)
    q[0, :, :, 0] = -3.0 * t[:, None]  # 3 mm/s to the left
    q[1, :, :, 0] = 2.0 * t[:, None]
    traj = Trajectory(t=t, q=q, qdot=torch.zeros_like(q), energies={})
    v = forward_velocity(scene, traj, torch.tensor([10.0, 20.0]), 2, forward=-1.0)
    assert torch.allclose(v, torch.tensor([3.0, -2.0], dtype=torch.float64), atol=1e-12)
    pos, tilt = body_state(scene, q)
    assert torch.allclose(tilt, torch.zeros_like(tilt)) and torch.allclose(pos[0, :, 0], -3.0 * t)
    with pytest.raises(ConfigError, match="shorter"):
        forward_velocity(scene, traj, 1.0, 2)


def _velocity_gradient_against_fd(indices, h=1e-4, rel=1e-3):
    cfg = _cfg()
    cfg["simulation"]["n_periods"] = 2
    prob = VelocityProblem(problem_from_config(cfg), n_cycles=1, forward=-1.0)
    x = prob.x0.copy()
    ev = prob.evaluate(x)
    assert math.isfinite(ev.cost_mm) and ev.grad is not None
    for i in (x.size - 1 if i == -1 else i for i in indices):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = (prob.evaluate(xp, gradient=False).cost_mm - prob.evaluate(xm, gradient=False).cost_mm) / (2 * h)
        assert ev.grad[i] == pytest.approx(fd, rel=rel, abs=1e-4)


@pytest.mark.slow
def test_velocity_objective_gradient_matches_finite_differences():
    _velocity_gradient_against_fd((3, 10))  # two corner coordinates


def test_velocity_objective_frequency_gradient_matches_finite_differences():
    """The frequency moves the sample times k / (n f), the output times, and so every step length
    (t_{k+1} - t_k) / m_k: the gradient differentiates the steps (it was 65.9 against 21.0 while they
    were held fixed). Central differences in f of the discrete solution are converged at steps of
    1e-6 (20.98524; 1e-4 is off by 3e-4 on the floor's contact, 3e-5 changes a step count)."""
    _velocity_gradient_against_fd((-1,), h=1e-6, rel=1e-4)


def test_velocity_problem_needs_the_floor():
    with pytest.raises(ConfigError, match="floor"):
        VelocityProblem(problem_from_config(_cfg(floor=False)), n_cycles=1, forward=-1.0)


def test_design_that_cannot_stand_is_refused():
    cfg = _cfg(n_cols=1, n_rows=3)  # one column standing on a single corner, off its centre of mass
    cfg["effects"][1] = {"type": "ground_damping", "zeta": 0.0}
    tower = scene_from_config(cfg)
    with pytest.raises(ConfigError, match="cannot stand"):
        check_stands(tower, t_settle_s=0.12)
    assert check_stands(scene_from_config(_cfg()), t_settle_s=0.02)["tilt_deg"] < 1.0


def test_env_refuses_a_design_that_cannot_stand(tmp_path):
    """The full-model env settles the design at construction and names the problem."""
    import yaml

    from envs.walker import WalkerEnv

    cfg = _cfg(n_cols=1, n_rows=3)
    cfg["effects"][1] = {"type": "ground_damping", "zeta": 0.0}
    path = tmp_path / "tower.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match="cannot stand"):
        WalkerEnv(config=path)


def test_amplitude_limit_respects_the_stage():
    f = np.linspace(5.0, 40.0, 36)
    a = amplitude_limit_mm(f, 40.0, 3.0)
    lim = XLA_5_55_1250
    assert (2 * np.pi * f * a <= lim.max_speed_mm_s + 1e-9).all() and (a <= 3.0).all()
    for fi, ai in zip(f, a):  # the stage's own check accepts every limit amplitude
        lim.check_segment(float(fi), float(ai) * (1 - 1e-9), "triangle", 40.0)


def test_floor_study_crushes_nothing_it_should_not():
    scene = scene_from_config(_cfg())
    res = floor_study(scene, ellipse(1.0, 0.5, 8), 40.0, 1.0, n_periods=2, n_cycles=1)
    for key in ("free", "floor"):
        assert res[f"{key}_foot_path_mm"].shape == (8, 2) and math.isfinite(res[f"{key}_cost_mm"])
    assert math.isfinite(res["velocity_mm_s"]) and res["body_x_mm"].shape == res["t_s"].shape
