"""Block-to-block contact (metarobo/effects/block_contact.py): the penalty law at a known depth, the
pair's invariants, energy conservation in a free collision, forces against the energy, the native
gradient against finite differences, and a drive that would push blocks through each other."""

import math

import pytest
import torch
from conftest import small_scene

from metarobo.effects import BlockContact, GroundDamping, Hinges
from metarobo.errors import ConfigError
from metarobo.geometry import Design, rotating_squares
from metarobo.kinematics import compute_kinematics, cross2
from metarobo.native import build
from metarobo.options import Checks, Gradient, SaveAt, Solver
from metarobo.overlap import MAX_OVERLAP_MM, block_overlap
from metarobo.scene import Scene
from metarobo.simulate import simulate
from metarobo.system import System

SQUARE = torch.tensor([[5.0, -5.0], [5.0, 5.0], [-5.0, 5.0], [-5.0, -5.0]], dtype=torch.float64)  # 10 mm, CCW
H = 5.0 * math.sqrt(2.0)
DIAMOND = torch.tensor([[H, 0.0], [0.0, H], [-H, 0.0], [0.0, -H]], dtype=torch.float64)  # the square turned 45 degrees


def _pair(offset, depth_mm: float, y_mm: float, k: float = 100.0, effects=None) -> System:
    """Block 0 the square at the origin; block 1 the diamond with its left corner ``depth_mm`` inside
    block 0's right edge at height ``y_mm`` (``offset``: extra displacement of block 1's centroid)."""
    centre = torch.tensor([5.0 + H - depth_mm, y_mm], dtype=torch.float64) + torch.as_tensor(offset, dtype=torch.float64)
    design = Design(torch.stack([SQUARE, DIAMOND + centre]), 2, 1)
    return System(Scene(design, effects or (BlockContact(stiffness_n_mm=k),)))


def _forces(system, q):
    kin = compute_kinematics(torch.tensor(0.0), q, torch.zeros_like(q), system.centroids, system.arms0, False)
    term = next(t for t in system.terms if t.name == "block_contact")
    out = torch.zeros_like(q)
    term.force(kin, out)
    return out, term.energy(kin), kin


@pytest.mark.parametrize("depth", [0.004, 0.03])  # inside the smoothing depth (0.01 mm) and beyond it
def test_a_corner_at_known_depth_gets_the_laws_force_along_the_edge_normal(depth):
    k, delta, y = 100.0, 0.01, 2.0
    system = _pair((0.0, 0.0), depth, y, k)
    out, e, _ = _forces(system, torch.zeros(1, 2, 3, dtype=torch.float64))
    f = k * (depth**2 / (2 * delta) if depth < delta else depth - delta / 2)  # dE/dd
    energy = k * (depth**3 / (6 * delta) if depth < delta else delta**2 / 6 + (depth**2 - delta * depth) / 2)
    assert float(e) == pytest.approx(energy, rel=1e-9)
    # the diamond's corner is pushed out through block 0's right edge (+x), block 0 back (-x)
    expected = torch.tensor([[[-f, 0.0, y * f], [f, 0.0, 0.0]]], dtype=torch.float64)  # block 0's torque: (5 - d, y) x (-f, 0)
    assert torch.allclose(out, expected, rtol=1e-9, atol=1e-12)


def test_separated_blocks_and_valid_designs_at_rest_feel_nothing():
    out, e, _ = _forces(_pair((0.2, 0.0), 0.0, 2.0), torch.zeros(1, 2, 3, dtype=torch.float64))
    assert float(out.abs().max()) == 0.0 and float(e) == 0.0
    for design in (rotating_squares(4, 3, 15.0), rotating_squares(13, 7, 30.0)):
        system = System(Scene(design, (Hinges(), BlockContact())))
        out, e, _ = _forces(system, torch.zeros(1, design.n_blocks, 3, dtype=torch.float64))
        assert float(out.abs().max()) == 0.0 and float(e) == 0.0


def _engaged_states():
    """The 4 x 3 test scene at random states deep enough for several corners to be inside blocks."""
    system = System(small_scene(effects=(Hinges(), BlockContact())))
    g = torch.Generator().manual_seed(1)
    q = (torch.rand(8, system.n_blocks, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([6.0, 6.0, 3.0], dtype=torch.float64)
    out, _, kin = _forces(system, q)
    engaged = out.abs().amax((1, 2)) > 0
    assert int(engaged.sum()) >= 3
    return system, q[engaged], out[engaged], kin


def test_the_pair_forces_conserve_linear_and_angular_momentum():
    system, q, out, _ = _engaged_states()
    centre = system.centroids + q[..., :2]  # current centroids (mm)
    assert float(out[..., :2].sum(1).abs().max()) <= 1e-10 * float(out.abs().max())
    moment = out[..., 2] + cross2(centre, out[..., :2])  # torques about the origin (N mm)
    assert float(moment.sum(1).abs().max()) <= 1e-10 * float(out.abs().max()) * 100.0


def test_forces_are_minus_the_energy_gradient_by_finite_differences():
    system, q, out, _ = _engaged_states()
    h = 1e-7
    fd = torch.zeros_like(q)
    for idx in torch.cartesian_prod(torch.arange(q.shape[1]), torch.arange(3)):
        dq = torch.zeros_like(q)
        dq[:, idx[0], idx[1]] = h
        fd[:, idx[0], idx[1]] = -(_forces(system, q + dq)[1] - _forces(system, q - dq)[1]) / (2 * h)
    assert float((fd - out).abs().max()) <= 1e-5 * float(out.abs().max())


def test_an_undamped_collision_of_two_free_blocks_conserves_energy_and_momentum():
    system = _pair((1.0, 0.0), 0.0, 2.0)  # 1 mm apart, the diamond's corner level with y = 2 mm
    qd0 = torch.tensor([[[0.0, 0.0, 0.0], [-200.0, 0.0, 0.0]]], dtype=torch.float64)  # 200 mm/s towards block 0
    tr = simulate(system.scene, 0.012, q0=torch.zeros_like(qd0), qdot0=qd0, saveat=SaveAt(n_out=241),
                  checks=Checks(max_energy_error=5e-3, max_overlap_mm=None))
    d = tr.diagnostics
    assert d["energy_balance_rel_error"] < 5e-3  # Verlet at cfl 0.5 through a stiff impact: 1.1e-3
    assert d["max_block_overlap_mm"] > 0  # they did collide ...
    m = system.mass_full[0, :, 0]
    v = torch.diff(tr.q[0, -2:, :, :2], dim=0)[0] / (tr.t[1] - tr.t[0])
    assert float((m.unsqueeze(-1) * v).sum(0)[0]) == pytest.approx(float(m[1] * -200.0), rel=1e-3)
    assert float(v[1, 0] - v[0, 0]) > 0  # ... and bounced apart


def test_a_drive_that_would_crush_blocks_now_keeps_them_apart():
    """The 5 x 3 test scene driven 8.5 mm at 30 Hz: without block contact blocks pass 0.31 mm into each
    other, with it (the default stiffness) 0.036 mm, below the overlap tolerance, and the run stays
    finite at the default cfl and at the shipped studies' cfl 1."""

    def run(effects, cfl):
        sc = small_scene(n_cols=5, n_rows=3, effects=effects, f=30.0, amp=8.5)
        tr = simulate(sc, 1 / 30, saveat=SaveAt(n_out=201), solver=Solver("verlet", cfl=cfl), checks=Checks(energy=False, max_overlap_mm=None))
        assert bool(torch.isfinite(tr.q).all())
        return float(block_overlap(sc.design.corners, tr.q).depth_mm.max())

    base = (Hinges(), GroundDamping())
    assert run(base, 0.5) > 5 * MAX_OVERLAP_MM
    for cfl in (0.5, 1.0):
        assert run((*base, BlockContact()), cfl) < MAX_OVERLAP_MM


def test_omega_max_includes_the_engaged_contact():
    plain = System(small_scene(effects=(Hinges(),))).omega_max()
    system = System(small_scene(effects=(Hinges(), BlockContact(stiffness_n_mm=50.0))))
    term = system.terms[1]
    m, inertia = system.mass_full[0, 0, 0], system.mass_full[0, 0, 2]
    r2 = float(system.arms0[0, 0].square().sum(-1).max())
    assert term.stiffening_omega() == pytest.approx(math.sqrt(2 * 50.0 * 2 * (1 / float(m) + r2 / float(inertia))), rel=1e-9)
    assert system.omega_max() == pytest.approx(math.hypot(plain, term.stiffening_omega()), rel=1e-9)


def test_non_convex_blocks_and_bad_parameters_are_refused_by_name():
    bad = SQUARE.clone()
    bad[1] = torch.tensor([-4.0, -4.0], dtype=torch.float64)  # a reflex corner
    design = Design(torch.stack([SQUARE - 20.0, bad]), 2, 1)
    with pytest.raises(ConfigError, match="block 1 is not a convex"):
        System(Scene(design, (BlockContact(),)))
    for kwargs, what in (({"delta_mm": 0.0}, "delta_mm"), ({"reach_mm": -1.0}, "reach_mm"), ({"stiffness_n_mm": -1.0}, "stiffness")):
        with pytest.raises(ValueError, match=what):
            System(small_scene(effects=(Hinges(), BlockContact(**kwargs))))


@pytest.mark.skipif(not build.available(), reason="no C++ compiler / libmvec: the native library cannot build here")
def test_native_gradient_of_an_engaged_run_matches_finite_differences():
    """The native adjoint through contacts: d(loss)/d(stiffness) and d(loss)/d(q0) of a run in which
    corners are inside neighbouring blocks, against central differences of native runs."""
    sc = small_scene(effects=(Hinges(), BlockContact()), drive=False)
    g = torch.Generator().manual_seed(5)
    q0 = (torch.rand(1, sc.design.n_blocks, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([6.0, 6.0, 3.0], dtype=torch.float64)
    w = torch.randn(1, 11, sc.design.n_blocks, 3, generator=g, dtype=torch.float64)
    # omega_max depends on the stiffness: the step is held at the nominal stiffness's
    fixed = Solver("verlet", dt=0.5 / System(sc).omega_max())

    def loss(k, q):
        tr = simulate(sc.replace(effects=(Hinges(), BlockContact(stiffness_n_mm=k))), 2e-4, q0=q, saveat=SaveAt(n_out=11), solver=fixed,
                      gradient=Gradient("discrete"), checks=Checks(energy=False, max_overlap_mm=None), backend="native")
        return (w * tr.q).sum()

    k = torch.tensor([[100.0]], dtype=torch.float64, requires_grad=True)
    q = q0.clone().requires_grad_(True)
    gk, gq = torch.autograd.grad(loss(k, q), (k, q))
    hk = 1e-4
    fd_k = (loss(k.detach() + hk, q0) - loss(k.detach() - hk, q0)) / (2 * hk)
    assert float(gk) == pytest.approx(float(fd_k), rel=1e-5, abs=1e-9)
    i = int(gq.abs().argmax())
    e = torch.zeros_like(q0).flatten()
    e[i] = 1e-6
    e = e.reshape(q0.shape)
    fd_q = (loss(k.detach(), q0 + e) - loss(k.detach(), q0 - e)) / 2e-6
    assert float(gq.flatten()[i]) == pytest.approx(float(fd_q), rel=1e-5)
