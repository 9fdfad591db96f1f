"""Blocks inside each other: the separating-axis penetration depth over a trajectory, the check in
``simulate`` and the per-element flag of the batched studies."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import small_scene

from metarobo.cli import main
from metarobo.config import simulation_section
from metarobo.errors import SimulationError
from metarobo.geometry import convex_separation, rotating_squares
from metarobo.options import Checks, SaveAt
from metarobo.overlap import MAX_OVERLAP_MM, block_overlap, overlap_penalty
from metarobo.render import deformed_corners
from metarobo.scene import load_config, scene_from_config
from metarobo.simulate import simulate
from metarobo.studies import failed_elements

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _diamond(cx: float, cy: float, r: float) -> torch.Tensor:
    """CCW square (4, 2) mm centred on (cx, cy) with its corners right, top, left, bottom at ``r`` mm."""
    a = torch.arange(4, dtype=torch.float64) * math.pi / 2
    return torch.stack([cx + r * torch.cos(a), cy + r * torch.sin(a)], -1)


def test_convex_separation_is_the_gap_or_minus_the_penetration_depth():
    unit = torch.tensor([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]], dtype=torch.float64)  # CCW unit square
    shifted = lambda dx, dy: unit + torch.tensor([dx, dy], dtype=torch.float64)
    assert float(convex_separation(unit, shifted(1.5, 0.0))) == pytest.approx(0.5)
    assert float(convex_separation(unit, shifted(0.7, 0.0))) == pytest.approx(-0.3)  # 0.3 mm inside
    assert float(convex_separation(unit, shifted(0.8, 0.9))) == pytest.approx(-0.1)  # the shortest way out: up
    diamond = _diamond(2.0, 0.5, math.sqrt(0.5))  # its left corner at x = 2 - sqrt(1/2), 0.29 mm right of the square
    assert float(convex_separation(unit, diamond)) == pytest.approx(1.0 - math.sqrt(0.5))
    batch = torch.stack([shifted(1.5, 0.0), shifted(0.7, 0.0)])
    assert convex_separation(unit.expand(2, 4, 2), batch).tolist() == pytest.approx([0.5, -0.3])


def _brute_force(corners: torch.Tensor, q: torch.Tensor) -> np.ndarray:
    """Deepest penetration (B,) mm over every pair and frame, corners rebuilt by the renderer."""
    n = corners.shape[-3]
    a, b = torch.triu_indices(n, n, 1)
    out = []
    for e in range(q.shape[0]):
        ref = corners if corners.dim() == 3 else corners[e]
        pos = torch.as_tensor(deformed_corners(ref, q[e]))  # (n_t, n, 4, 2)
        out.append(max(0.0, float(-convex_separation(pos[:, a], pos[:, b]).min())))
    return np.asarray(out)


def test_block_overlap_matches_all_pairs_brute_force_over_batch_and_frames():
    design = rotating_squares(4, 3, 15.0)
    g = torch.Generator().manual_seed(0)
    designs = design.corners + 0.2 * (torch.rand(3, *design.corners.shape, generator=g, dtype=torch.float64) - 0.5)
    q = torch.zeros(3, 5, 12, 3, dtype=torch.float64)
    q[..., :2] = 2.0 * (torch.rand(3, 5, 12, 2, generator=g, dtype=torch.float64) - 0.5)
    q[..., 2] = 0.4 * (torch.rand(3, 5, 12, generator=g, dtype=torch.float64) - 0.5)
    q[0] = 0.0  # element 0 at rest: disjoint blocks (hinged ones a ligament apart)
    q[1, 3, 5, :2] = torch.tensor([9.0, 0.0])  # block 5 (col 1, row 1) pushed into block 6
    q[2, 2, 0, 1] = 14.0  # block 0 pushed up into block 4 (col 0, row 1)
    for corners in (designs, designs[0]):
        ov = block_overlap(corners, q)
        ref = _brute_force(corners, q)
        assert ov.depth_mm.numpy() == pytest.approx(ref, abs=1e-12)
    assert ov.depth_mm[0] == 0 and ov.blocks[0].tolist() == [-1, -1]
    assert ov.frame[1:].tolist() == [3, 2] and ov.blocks[1].tolist() == [5, 6] and ov.blocks[2].tolist() == [0, 4]
    bad = q.clone()
    bad[0, 1, 3, 0] = math.nan  # non-finite frames are reported elsewhere, not as an overlap
    assert block_overlap(designs, bad).depth_mm[0] == 0


def test_overlap_penalty_is_the_root_of_the_summed_squared_depths_with_its_gradient():
    """sqrt(sum of squared penetration depths) over every frame and pair (brute force over all
    pairs), 0 for disjoint blocks, and its gradient w.r.t. the states and the corners agrees with
    central differences."""
    design = rotating_squares(4, 3, 15.0)
    q = torch.zeros(1, 3, 12, 3, dtype=torch.float64)
    assert float(overlap_penalty(design.corners, q)) == pytest.approx(0.0, abs=1e-14)
    q[0, 1, 5] = torch.tensor([4.5, 0.4, 0.05])  # block 5 pushed 1.7 mm into block 6 (a generic pose: SAT's
    q[0, 2, 0] = torch.tensor([0.3, 4.8, -0.04])  # maximum is a kink where two axes tie); block 0 1.9 mm into block 4
    q[0, 2, 5, 2] = 0.1
    n = 12
    a, b = torch.triu_indices(n, n, 1)
    pos = torch.as_tensor(deformed_corners(design.corners, q[0]))  # (n_t, n, 4, 2)
    depths = (-convex_separation(pos[:, a], pos[:, b])).clamp_min(0.0)
    assert (depths > 0).sum() == 2
    assert float(overlap_penalty(design.corners, q)) == pytest.approx(float(depths.square().sum().sqrt()), rel=1e-12)
    qv = q.clone().requires_grad_(True)
    cv = design.corners.clone().requires_grad_(True)
    g_q, g_c = torch.autograd.grad(overlap_penalty(cv, qv), (qv, cv))
    g = torch.Generator().manual_seed(1)
    dq, dc = torch.randn(q.shape, generator=g, dtype=torch.float64), torch.randn(design.corners.shape, generator=g, dtype=torch.float64)
    h = 1e-6
    fd = (overlap_penalty(design.corners + h * dc, q + h * dq) - overlap_penalty(design.corners - h * dc, q - h * dq)) / (2 * h)
    assert float((g_q * dq).sum() + (g_c * dc).sum()) == pytest.approx(float(fd), rel=1e-6)


def test_crushing_drive_is_refused_naming_time_blocks_and_depth():
    with pytest.raises(SimulationError) as err:
        simulate(small_scene(amp=torch.tensor([2.0, 12.0], dtype=torch.float64)), 2 / 30, saveat=SaveAt(n_out=60))
    msg = str(err.value)
    assert "blocks 2 (col 2, row 0) and 6 (col 2, row 1) of batch element 1 are 3.18 mm inside each other" in msg
    assert "at t = 0.04972 s" in msg and "1.95 mm apart at rest" in msg and "max_overlap_mm=None" in msg
    assert "the drive amplitude is likely too large (blocks crushing each other): lower it" in msg
    traj = simulate(small_scene(amp=12.0), 2 / 30, saveat=SaveAt(n_out=60), checks=Checks(max_overlap_mm=None))  # only reported
    d = traj.diagnostics
    assert d["max_block_overlap_mm"] == pytest.approx(3.18, abs=0.01) and d["block_overlap_blocks"] == [2, 6]
    assert d["block_overlap_time_s"] == pytest.approx(0.0497, abs=1e-4)
    assert "block_overlap_batch_element" not in d and d["block_overlap_rest_gap_mm"] == pytest.approx(1.949, abs=1e-3)
    no_contact = small_scene(amp=12.0, effects=small_scene().effects[:2])
    with pytest.raises(SimulationError, match="add the 'contact' effect"):
        simulate(no_contact, 2 / 30, saveat=SaveAt(n_out=60))
    assert simulate(small_scene(amp=12.0), 2 / 30, saveat=SaveAt(n_out=60), checks=Checks(max_overlap_mm=5.0)).diagnostics["max_block_overlap_mm"] < 5.0
    with pytest.raises(ValueError, match="max_overlap_mm must be >= 0"):
        simulate(small_scene(), 0.01, saveat=SaveAt(n_out=5), checks=Checks(max_overlap_mm=-1.0))


def test_issue_case_demo_small_at_30_mm_fails_and_shipped_settings_pass(tmp_path, capsys):
    cfg = yaml.safe_load((EXPERIMENTS / "demo_small.yaml").read_text())
    cfg["drives"][0]["signal"]["amplitude_mm"] = 30
    path = tmp_path / "demo30.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["simulate", str(path), "--out", str(tmp_path / "o30"), "--no-animation"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if not ln.startswith("simulating ")]  # the start line aside
    assert len(err) == 1 and "blocks 3 (col 3, row 0) and 10 (col 3, row 1) are 5.9 mm inside each other" in err[0]
    cfg["simulation"]["max_overlap_mm"] = None  # report only: the numbers reach result.json
    path.write_text(yaml.safe_dump(cfg))
    assert main(["simulate", str(path), "--out", str(tmp_path / "r30"), "--no-animation"]) == 0
    res = json.loads((tmp_path / "r30" / "result.json").read_text())
    assert res["max_block_overlap_mm"] == pytest.approx(5.9, abs=0.01) and res["block_overlap_blocks"] == [3, 10]
    assert res["block_overlap_time_s"] == pytest.approx(0.1749, abs=1e-3)
    for name in ("demo_small", "figure8_small"):  # the shipped settings: hinged neighbours near, never inside
        c = load_config(EXPERIMENTS / f"{name}.yaml")
        scene = scene_from_config(c)
        assert simulate(scene, **simulation_section(c).simulate_args(scene)).diagnostics["max_block_overlap_mm"] == 0.0, name


def test_failed_elements_flags_overlapping_elements():
    sc = small_scene(effects=small_scene().effects[:2])  # no contact effect: overlap alone decides
    q = torch.zeros(3, 4, sc.design.n_blocks, 3, dtype=torch.float64)
    q[1, 2, 5, 0] = 9.0  # block 5 pushed 9 mm into block 6
    q[2, 1, 5, 0] = 0.5 * (15.0 - 2 * 6.6)  # close to block 6, not inside
    assert failed_elements(sc, q).tolist() == [False, True, False]
    assert failed_elements(sc, q, max_overlap_mm=100.0).tolist() == [False, False, False]
    assert MAX_OVERLAP_MM == 0.05
