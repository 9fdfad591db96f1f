"""Physics invariants of the integrated dynamics."""

import math
from pathlib import Path

import pytest
import torch
from conftest import Contact, GroundDamping, Hinges, RelativeDamping, small_scene

from metarobo.actuation import PrescribedMotion
from metarobo.geometry import Design
from metarobo.options import SaveAt, Solver
from metarobo.simulate import simulate
from metarobo.system import System


def test_rest_state_stays_at_rest():
    sc = small_scene(drive=False)
    tr = simulate(sc, 0.05, saveat=SaveAt(n_out=20))
    assert tr.q.abs().max() < 1e-12


def _perturbed(scene, amp=0.2, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = scene.design.n_blocks
    q0 = (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5) * amp
    q0[:, 2] *= 0.2
    return q0


def test_undamped_energy_conserved_adaptive():
    sc = small_scene(n_cols=3, n_rows=2, effects=(Hinges(), Contact()), drive=False)
    tr = simulate(sc, 0.01, saveat=SaveAt(n_out=10), solver=Solver("dopri5", rtol=1e-10, atol=1e-12), q0=_perturbed(sc))
    e = tr.energies["kinetic"] + tr.energies["stored"]
    assert float((e - e[:, :1]).abs().max() / e[0, 0]) < 1e-7


def test_undamped_energy_bounded_symplectic_200_periods():
    sc = small_scene(n_cols=3, n_rows=2, effects=(Hinges(),), drive=False)
    sys_ = System(sc)
    w = sys_.omega_max()
    period = 2 * math.pi / w
    q0 = _perturbed(sc, 0.3)
    # 200 periods of the fastest mode at dt * omega_max = 0.5
    tr = simulate(sc, 200 * period, saveat=SaveAt(n_out=201), solver=Solver(cfl=0.5), q0=q0)
    e = (tr.energies["kinetic"] + tr.energies["stored"])[0]
    rel = (e - e[0]).abs() / e[0]
    assert rel.max() < 5e-2  # shadow-energy oscillation O((omega dt)^2)
    first, last = rel[:100].max(), rel[100:].max()
    assert last < 2 * first + 1e-6  # bounded oscillation, no drift


def test_free_structure_conserves_momentum():
    sc = small_scene(effects=(Hinges(), Contact()), drive=False, clamps=False)
    sys_ = System(sc)
    g = torch.Generator().manual_seed(1)
    qd0 = (torch.rand(sc.design.n_blocks, 3, generator=g, dtype=torch.float64) - 0.5) * 20
    tr = simulate(sc, 0.03, saveat=SaveAt(n_out=10), q0=_perturbed(sc), qdot0=qd0)
    m, inertia = sys_.mass_full[0, :, 0], sys_.mass_full[0, :, 2]
    X = sys_.centroids[0]
    pos = X + tr.q[0, :, :, :2]
    vel = tr.qdot[0, :, :, :2]
    lin = (m[:, None] * vel).sum(1)
    ang = (m * (pos[..., 0] * vel[..., 1] - pos[..., 1] * vel[..., 0]) + inertia * tr.qdot[0, :, :, 2]).sum(1)
    assert torch.allclose(lin, lin[:1].expand_as(lin), atol=1e-9 * lin.abs().max() + 1e-14)
    assert torch.allclose(ang, ang[:1].expand_as(ang), rtol=1e-9, atol=1e-12)


def _rotate(x, beta):
    c, s = math.cos(beta), math.sin(beta)
    return torch.stack([c * x[..., 0] - s * x[..., 1], s * x[..., 0] + c * x[..., 1]], -1)


def test_rigid_motion_invariance():
    base = small_scene()
    beta = 0.7
    shift = torch.tensor([31.0, -12.0], dtype=torch.float64)
    moved = Design(_rotate(base.design.corners, beta) + shift, base.design.n_cols, base.design.n_rows)
    drive = base.drives[0]
    rot_drive = PrescribedMotion(drive.block, drive.signal, direction_deg=90 + math.degrees(beta))
    sc2 = base.replace(design=moved, drives=(rot_drive,))
    a = simulate(base, 0.04, saveat=SaveAt(n_out=9))
    b = simulate(sc2, 0.04, saveat=SaveAt(n_out=9))
    assert torch.allclose(_rotate(a.q[..., :2], beta), b.q[..., :2], atol=1e-9)
    assert torch.allclose(a.q[..., 2], b.q[..., 2], atol=1e-11)


def test_small_amplitude_frequency_matches_eigenfrequency():
    sc = small_scene(n_cols=3, n_rows=3, effects=(Hinges(),), drive=False)
    sys_ = System(sc)
    moving = (sys_.dofs.damped_mask.reshape(-1) > 0).nonzero().squeeze(-1)
    n3 = sys_.n_blocks * 3

    def energy(x):
        q = torch.zeros(n3, dtype=torch.float64).index_copy(0, moving, x)
        return sys_.potential(q.reshape(1, -1, 3)).sum()

    K = torch.autograd.functional.hessian(energy, torch.zeros(moving.numel(), dtype=torch.float64))
    m = sys_.mass_full[0].reshape(-1)[moving]
    s = m.rsqrt()
    lam, vec = torch.linalg.eigh(s[:, None] * K * s[None, :])
    k = 0  # lowest mode
    omega = float(lam[k].sqrt())
    mode = s * vec[:, k]
    q0 = torch.zeros(n3, dtype=torch.float64).index_copy(0, moving, 1e-4 * mode / mode.abs().max()).reshape(-1, 3)
    period = 2 * math.pi / omega
    tr = simulate(sc, 2 * period, saveat=SaveAt(n_out=81), solver=Solver("dopri5", rtol=1e-10, atol=1e-14), q0=q0)
    amp = (tr.q[0].reshape(81, -1)[:, moving] * (m * mode)).sum(-1) / (m * mode * mode).sum()
    expected = 1e-4 / mode.abs().max() * torch.cos(omega * tr.t)
    assert torch.allclose(amp, expected, atol=2e-3 * float(expected.abs().max()))
    assert omega < sys_.omega_max() + 1e-6
    hz = sys_.natural_frequencies_hz(3)[0]
    assert torch.allclose(hz, lam[:3].clamp_min(0).sqrt() / (2 * math.pi), rtol=1e-9)


def test_natural_frequencies_by_lanczos_match_the_dense_solver(monkeypatch):
    import metarobo.system as system_module

    sc = small_scene(n_cols=4, n_rows=3, effects=(Hinges(),))
    dense = System(sc).natural_frequencies_hz(4)
    top = System(sc).omega_max()
    monkeypatch.setattr(system_module, "DENSE_HESSIAN_MAX", 0)
    assert torch.allclose(System(sc).natural_frequencies_hz(4), dense, rtol=1e-5)
    assert System(sc).omega_max() == pytest.approx(top, rel=1e-5)
    assert float(dense[0, 0]) > 0  # the clamps hold the scene: no rigid-body modes


def test_energy_balance_with_damping_and_drive():
    sc = small_scene(n_cols=3, n_rows=2)
    tr = simulate(sc, 0.03, saveat=SaveAt(n_out=20), solver=Solver("dopri5", rtol=1e-9, atol=1e-12))
    assert tr.diagnostics["energy_balance_rel_error"] < 1e-6
    tr = simulate(sc, 0.03, saveat=SaveAt(n_out=20))
    assert tr.diagnostics["energy_balance_rel_error"] < 1e-2


def test_driven_block_follows_signal():
    sc = small_scene()
    tr = simulate(sc, 0.05, saveat=SaveAt(n_out=11))
    s = sc.drives[0].signal(tr.t)
    assert torch.allclose(tr.q[0, :, 2, 1], s)
    assert tr.q[0, :, 2, 0].abs().max() == 0  # lateral fixed
    assert tr.q[0, :, 0].abs().max() == 0  # clamped


@pytest.fixture(scope="module")
def tight_reference():
    """The 3 x 2 scene over 20 ms with dopri5 at rtol 1e-10 (1.0e-9 mm from the same at rtol 1e-11,
    measured), far below the tolerances the solvers are held to; computed once for all of them."""
    sc = small_scene(n_cols=3, n_rows=2)
    return sc, simulate(sc, 0.02, saveat=SaveAt(n_out=11), solver=Solver("dopri5", rtol=1e-10, atol=1e-12))


@pytest.mark.parametrize("solver", ["verlet", "euler", "rk4", "dopri5"])
def test_solvers_agree(solver, tight_reference):
    sc, ref = tight_reference
    tr = simulate(sc, 0.02, saveat=SaveAt(n_out=11), solver=Solver(solver, dt=None if solver != "rk4" else 2e-5, cfl=0.2 if solver == "euler" else 0.5))
    tol = 5e-2 if solver == "euler" else 2e-3
    assert (tr.q - ref.q).abs().max() < tol


def _lowest_mode(sys_):
    """(omega rad/s, mass-scaled shape over the moving DOFs, moving DOF indices, their masses) of the lowest mode."""
    moving = sys_._moving_dofs()
    m = sys_.mass_full[0].reshape(-1)[moving]
    matvec, B, nm = sys_._modal_operator()
    lam, vec = torch.linalg.eigh(sys_._dense_modal_matrix(matvec, B, nm)[0])
    return float(lam[0].sqrt()), m.rsqrt() * vec[:, 0], moving, m


def test_modal_damping_ratio_is_exact_for_damping_proportional_to_mass():
    sc0 = small_scene(n_cols=3, n_rows=3, drive=False, effects=(Hinges(),))
    mass = System(sc0).mass_full[0]  # (n_blocks, 3): m, m, I
    rate = 7.0  # 1/s: C = rate M, so every mode has zeta = rate / (2 omega)
    sc = small_scene(n_cols=3, n_rows=3, drive=False, effects=(Hinges(), GroundDamping(c_xy=rate * mass[:, 0], c_theta=rate * mass[:, 2])))
    hz, zeta = System(sc).modal_damping_ratios(5)
    assert torch.allclose(zeta, rate / (2 * 2 * math.pi * hz), rtol=1e-9)
    assert torch.allclose(hz, System(sc0).natural_frequencies_hz(5), rtol=1e-9)


@pytest.mark.parametrize("damping, bounds", [(GroundDamping(), (0.02, 0.1)), (RelativeDamping(zeta=0.1), (0.005, 0.1))])
def test_modal_damping_ratio_matches_the_free_decay_of_the_lowest_mode(damping, bounds):
    """The thesis's ground damping (zeta 1.86 % of a reference diamond) and relative damping: the lowest
    mode, started alone, decays at the predicted ratio (fitted e^(-zeta omega t) cos(omega_d t + phase),
    least squares)."""
    sc = small_scene(n_cols=3, n_rows=3, drive=False, effects=(Hinges(), damping))
    sys_ = System(sc)
    predicted = float(sys_.modal_damping_ratios(1)[1][0, 0])
    omega, mode, moving, m = _lowest_mode(sys_)
    q0 = torch.zeros(sys_.n_blocks * 3, dtype=torch.float64).index_copy(0, moving, 1e-4 * mode / mode.abs().max()).reshape(-1, 3)
    tr = simulate(sc, 6 * 2 * math.pi / omega, saveat=SaveAt(n_out=301), solver=Solver("dopri5", rtol=1e-10, atol=1e-14), q0=q0)
    amp = (tr.q[0].reshape(301, -1)[:, moving] * (m * mode)).sum(-1) / (m * mode * mode).sum()

    def residual(z: float) -> float:
        decay, wd = torch.exp(-z * omega * tr.t), omega * math.sqrt(1 - z * z)
        x = torch.stack([decay * torch.cos(wd * tr.t), decay * torch.sin(wd * tr.t)], -1)
        return float((x @ torch.linalg.lstsq(x, amp[:, None]).solution - amp[:, None]).pow(2).sum())

    grid = torch.linspace(0.5 * predicted, 1.5 * predicted, 401).tolist()
    fitted = min(grid, key=residual)
    assert bounds[0] < predicted < bounds[1]  # ground damping: several times the 1.86 % of the reference diamond
    assert fitted == pytest.approx(predicted, rel=0.02)


def test_modal_damping_ratios_refuse_a_damping_that_is_not_viscous():
    from metarobo.config import load_checked
    from metarobo.scene import scene_from_config

    scene = scene_from_config(load_checked(Path(__file__).resolve().parents[1] / "experiments" / "walker_floor.yaml", "experiment"))
    with pytest.raises(ValueError, match="viscous damping"):
        System(scene).modal_damping_ratios(3)
