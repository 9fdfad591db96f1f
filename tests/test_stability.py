"""Hard cases stay numerically stable: finite with a physical bound, or a clear error first."""

import math

import pytest
import torch
from conftest import Contact, GroundDamping, Hinges, small_scene

from metarobo.actuation import Clamp, PrescribedMotion
from metarobo.errors import SimulationError
from metarobo.geometry import Design
from metarobo.options import Checks, SaveAt, Solver
from metarobo.scene import Scene
from metarobo.signals import Sine
from metarobo.simulate import simulate
from metarobo.system import System


def _ok(tr, bound_mm=30.0):
    assert torch.isfinite(tr.q).all()
    assert tr.q[..., :2].abs().max() < bound_mm
    assert tr.diagnostics["energy_balance_rel_error"] < 5e-2


def test_dynamic_stiffness_krot_15x_static():
    _ok(simulate(small_scene(n_cols=3, n_rows=2, stiffness=(19.48, 1.417, 0.176 * 15)), 0.03, saveat=SaveAt(n_out=10)))


def test_stretch_to_rotation_ratio_1e4():
    _ok(simulate(small_scene(n_cols=3, n_rows=2, stiffness=(1e3, 1.0, 0.1)), 0.01, saveat=SaveAt(n_out=5)))


def test_slender_blocks_aspect_1_to_20():
    # two diamonds 20 mm long and 1 mm high, joined by a 1 mm hinge
    blk = torch.tensor([[10.0, 0.0], [0.0, 0.5], [-10.0, 0.0], [0.0, -0.5]], dtype=torch.float64)
    corners = torch.stack([blk, blk + torch.tensor([21.0, 0.0], dtype=torch.float64)])
    d = Design(corners, 2, 1).validate()
    drive = PrescribedMotion(1, Sine(30.0, 0.5), direction_deg=90, lateral="free")
    sc = Scene(d, (Hinges(), GroundDamping(), Contact()), clamps=(Clamp(0),), drives=(drive,), endeffector=None)
    tr = simulate(sc, 0.02, saveat=SaveAt(n_out=10))
    _ok(tr)
    assert tr.diagnostics["omega_max_rad_s"] > 0


def test_drive_at_first_resonance():
    sc = small_scene(n_cols=3, n_rows=2, effects=(Hinges(), GroundDamping()))
    sys_ = System(sc)
    moving = (sys_.dofs.damped_mask.reshape(-1) > 0).nonzero().squeeze(-1)
    n3 = sys_.n_blocks * 3
    K = torch.autograd.functional.hessian(
        lambda x: sys_.potential(torch.zeros(n3, dtype=torch.float64).index_copy(0, moving, x).reshape(1, -1, 3)).sum(),
        torch.zeros(moving.numel(), dtype=torch.float64),
    )
    s = sys_.mass_full[0].reshape(-1)[moving].rsqrt()
    f1 = float(torch.linalg.eigvalsh(s[:, None] * K * s[None, :])[0].sqrt()) / (2 * math.pi)
    tr = simulate(sc.replace(drives=(PrescribedMotion(1, Sine(f1, 0.5)),)), 10 / f1, saveat=SaveAt(n_out=50))
    _ok(tr, bound_mm=15.0)  # damping bounds the resonant growth


def test_large_rotations_with_contact():
    # an 18 mm stroke on 3 x 3 blocks: rotations past 15 degrees stay stable within the contact
    # barrier, but the driven block is pushed 6.5 mm into the one above it (the model has no
    # block-to-block contact): reported when asked, refused by default
    sc = small_scene(n_cols=3, n_rows=3, amp=18.0, f=10.0)
    tr = simulate(sc, 0.05, saveat=SaveAt(n_out=25), checks=Checks(max_overlap_mm=None))
    _ok(tr)
    assert tr.q[..., 2].abs().max() > math.radians(15)
    assert tr.diagnostics["max_contact_violation_deg"] == 0.0
    assert tr.diagnostics["max_block_overlap_mm"] > 5.0 and tr.diagnostics["block_overlap_blocks"] == [1, 4]
    with pytest.raises(SimulationError, match="blocks overlap"):
        simulate(sc, 0.05, saveat=SaveAt(n_out=25))


def test_rotations_beyond_30_degrees_give_clear_error_not_garbage():
    # at 25 mm stroke the blocks rotate past 30 degrees into the contact barrier; the fixed step picked
    # at rest is too coarse there: the run must stop with an error, not return a spinning structure
    with pytest.raises(SimulationError, match="energy balance violated|contact barrier|blocks overlap"):
        simulate(small_scene(n_cols=3, n_rows=3, amp=25.0, f=10.0), 0.05, saveat=SaveAt(n_out=25))


def test_200_periods():
    sc = small_scene(n_cols=3, n_rows=2, f=200.0, amp=0.5)
    tr = simulate(sc, 200 / 200.0, saveat=SaveAt(n_out=201), checks=Checks(energy=True))
    _ok(tr)
    late = tr.endeffector_path()[0, -20:]
    assert late.abs().max() < 10


def test_float32():
    tr32 = simulate(small_scene(n_cols=3, n_rows=2), 0.02, saveat=SaveAt(n_out=6), dtype=torch.float32)
    tr64 = simulate(small_scene(n_cols=3, n_rows=2), 0.02, saveat=SaveAt(n_out=6))
    assert tr32.q.dtype == torch.float32
    assert (tr32.q.double() - tr64.q).abs().max() < 1e-3


def test_step_beyond_stability_limit_is_refused():
    sc = small_scene(n_cols=3, n_rows=2)
    w = System(sc).omega_max()
    with pytest.raises(SimulationError, match="stability limit"):
        simulate(sc, 0.01, solver=Solver(dt=2.5 / w))


def test_unstable_step_when_forced_reports_time_and_block():
    sc = small_scene(n_cols=3, n_rows=2)
    w = System(sc).omega_max()
    with pytest.raises(SimulationError, match=r"non-finite or diverging state at t = .* block \d+"):
        simulate(sc, 0.05, saveat=SaveAt(n_out=50), solver=Solver(dt=3.0 / w, allow_unstable=True))
    # with the balance check off the same run reports the divergence all the same (no garbage)
    with pytest.raises(SimulationError, match="diverging"):
        simulate(sc, 0.05, saveat=SaveAt(n_out=50), solver=Solver(dt=3.0 / w, allow_unstable=True), checks=Checks(max_energy_error=None))


def test_divergence_check_names_the_first_bad_output_time():
    from metarobo.integrate import _check_finite

    system = System(small_scene(n_cols=3, n_rows=2))
    nz = system.dofs.n_z
    zs = [torch.zeros(1, nz, dtype=torch.float64) for _ in range(20)]
    ps = [torch.zeros_like(z) for z in zs]
    _check_finite(system, zs, ps, [0.001 * k for k in range(20)], 0)  # all finite: no error
    zs[7] = zs[7].clone().index_fill_(1, torch.tensor([2]), float("nan"))
    zs[12] = zs[12] + 1e9
    with pytest.raises(SimulationError, match=r"at t = 0\.007 s \(batch element 0, block"):
        _check_finite(system, zs, ps, [0.001 * k for k in range(20)], 4)


def test_omega_max_cache_follows_the_content_not_the_object(monkeypatch):
    import metarobo.system as system_module

    monkeypatch.setattr(system_module, "_OMEGA_CACHE", {})
    base = System(small_scene(n_cols=3, n_rows=2)).omega_max()
    assert len(system_module._OMEGA_CACHE) == 1
    assert System(small_scene(n_cols=3, n_rows=2)).omega_max() == base  # same content: served from the cache
    stiffer = System(small_scene(n_cols=3, n_rows=2, stiffness=(4 * 19.48, 4 * 3.683, 4 * 2.64))).omega_max()
    assert stiffer == pytest.approx(2 * base, rel=1e-9)  # stiffness x4 -> omega x2, not the cached value
    sc = small_scene(n_cols=3, n_rows=2)
    with torch.no_grad():
        sc.design.corners.mul_(2.0)  # mutated in place: the digest sees the new geometry
    assert System(sc).omega_max() != base
    assert len(system_module._OMEGA_CACHE) == 3


def test_chunk_plan_covers_the_interval_with_few_graph_sizes():
    from metarobo.integrate import CHUNK_QUANTUM, UNROLL, chunk_plan

    for m in range(1, 200):
        n, size = chunk_plan(m)
        assert n * size >= m and size <= UNROLL and (size == 1 or size % CHUNK_QUANTUM == 0)
        assert n * size - m < n * CHUNK_QUANTUM  # at most QUANTUM - 1 extra steps per chunk
    # an optimisation moving f by +-15 % around 20 steps per interval meets two graph sizes, not eight
    assert {chunk_plan(m)[1] for m in range(17, 25)} == {10, 12}


def test_diagnostics_report_the_step_taken_beside_the_step_bound():
    tr = simulate(small_scene(), 0.004, saveat=SaveAt(n_out=5), solver=Solver(cfl=1.0), checks=Checks(energy=False))
    d = tr.diagnostics
    assert d["dt_taken_s"] <= d["dt_s"] and d["dt_taken_s"] * d["omega_max_rad_s"] < 2.0
    assert d["n_steps"] * d["dt_taken_s"] == pytest.approx(0.004, rel=1e-9)  # equal outputs: equal steps
