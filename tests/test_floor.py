"""Gravity and floor effects: forces are energy gradients, a block at rest on the floor stays at
rest, a sliding block decelerates at mu g, and contact never adds energy."""

import math

import pytest
import torch
from conftest import Hinges, small_scene

from metarobo.effects import Floor, FloorFriction, Gravity
from metarobo.errors import ConfigError
from metarobo.geometry import DEFAULT_AREAL_DENSITY, Design
from metarobo.kinematics import compute_kinematics
from metarobo.options import Checks, SaveAt, Solver
from metarobo.scene import Scene
from metarobo.simulate import simulate
from metarobo.system import System

G = 9806.65
SIDE = 10.0
MASS = SIDE * SIDE * DEFAULT_AREAL_DENSITY  # Mg
K, DELTA = 20.0, 0.01
DT = 1e-4  # s: contact omega about 3400 rad/s, damping c_n/m about 3200 /s at rest


def _block_scene(mu=0.4, friction=True, k=K):
    h = SIDE / 2
    corners = torch.tensor([[[h, -h], [h, h], [-h, h], [-h, -h]]], dtype=torch.float64)
    effects = [Gravity(), Floor(stiffness_n_mm=k, delta_mm=DELTA)]
    if friction:
        effects.append(FloorFriction(mu=mu, slip_velocity_mm_s=10.0, damping_n_s_mm=2e-3))
    return Scene(Design(corners, 1, 1), tuple(effects))


def _rest_depth():
    """Penetration (mm) of each of the two bottom corners carrying half the weight."""
    return math.sqrt(MASS * G * DELTA / K)


def _q(x=0.0, y=0.0, th=0.0):
    return torch.tensor([[[x, y, th]]], dtype=torch.float64)


def test_floor_and_gravity_forces_are_energy_gradients():
    sys_ = System(small_scene(effects=(Hinges(), Gravity(), Floor(stiffness_n_mm=5.0, delta_mm=0.05))))
    g = torch.Generator().manual_seed(4)
    q = ((torch.rand(3, sys_.n_blocks, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([1.0, 1.0, 0.4], dtype=torch.float64))
    q[..., 1] -= 0.4  # part of the bottom row below the floor, some corners in the smooth band
    q.requires_grad_(True)
    kin = compute_kinematics(torch.zeros((), dtype=torch.float64), q, torch.zeros_like(q), sys_.centroids, sys_.arms0, False)
    for term in sys_.terms[1:]:
        energy = term.energy(kin).sum()
        (grad,) = torch.autograd.grad(energy, q, retain_graph=True)
        out = torch.zeros_like(q)
        term.force(kin, out)
        assert torch.allclose(out, -grad, rtol=1e-9, atol=1e-12), term.name
    assert float(sys_.terms[2].energy(kin).detach().min()) > 0  # the floor is active in every sample


def test_block_at_rest_on_floor_stays_at_rest():
    traj = simulate(_block_scene(), 0.1, saveat=SaveAt(n_out=21), solver=Solver(dt=DT), q0=_q(y=-_rest_depth()))
    assert float((traj.q[0, :, 0] - _q(y=-_rest_depth())[0, 0]).abs().max()) < 1e-7
    assert float(traj.qdot.abs().max()) < 1e-5


def test_dropped_block_settles_on_floor_without_drifting():
    traj = simulate(_block_scene(), 0.3, saveat=SaveAt(n_out=61), solver=Solver(dt=DT))
    final = traj.q[0, -1, 0]
    assert abs(float(final[0])) < 1e-9 and abs(float(final[2])) < 1e-9  # symmetric: no sideways creep
    assert float(final[1]) == pytest.approx(-_rest_depth(), rel=1e-3)
    assert float(traj.qdot[0, -1].abs().max()) < 1e-3


@pytest.mark.parametrize("mu", [0.2, 0.5])
def test_sliding_block_decelerates_at_mu_g(mu):
    v0 = 300.0
    t_out = torch.linspace(0.0, 0.5 * v0 / (mu * G), 41, dtype=torch.float64)
    traj = simulate(_block_scene(mu=mu), 1.0, saveat=SaveAt(t_out=t_out), solver=Solver(dt=DT), q0=_q(y=-_rest_depth()), qdot0=_q(x=v0))
    t, vx = traj.t[5:], traj.qdot[0, 5:, 0, 0]
    slope = float(((t - t.mean()) * (vx - vx.mean())).sum() / ((t - t.mean()) ** 2).sum())
    assert -slope == pytest.approx(mu * G, rel=0.03)
    assert float(vx.min()) > 0  # still sliding forwards, no reversal


def test_sliding_block_stops_and_stays():
    mu, v0 = 0.5, 200.0
    t_stop = v0 / (mu * G)
    traj = simulate(_block_scene(mu=mu), 3 * t_stop, saveat=SaveAt(n_out=61), solver=Solver(dt=DT), q0=_q(y=-_rest_depth()), qdot0=_q(x=v0))
    vx = traj.qdot[0, :, 0, 0]
    assert float(vx[-1].abs()) < 0.5  # mm/s: stopped to within the slip velocity scale
    assert float(traj.q[0, -1, 0, 0]) == pytest.approx(v0 * v0 / (2 * mu * G), rel=0.05)


@pytest.mark.parametrize("friction", [False, True])
def test_contact_never_adds_energy(friction):
    """Drop a spinning, sliding block from 0.5 mm: elastic contact conserves energy (Verlet error
    only); with damping and friction the mechanical energy only decreases and the balance
    kinetic + stored + dissipated stays closed."""
    q0, qd0 = _q(y=0.5, th=0.1), _q(x=80.0, th=3.0)
    traj = simulate(_block_scene(friction=friction), 0.06, saveat=SaveAt(n_out=121), solver=Solver(dt=DT / 4), checks=Checks(max_energy_error=None),
                    q0=q0, qdot0=qd0)
    e = traj.energies
    mech = e["kinetic"][0] + e["stored"][0]
    assert float(e["stored"][0].min()) < 0.2 * float(e["stored"][0, 0])  # it fell and hit the floor
    assert traj.diagnostics["energy_balance_rel_error"] < (2e-2 if friction else 2e-3)
    scale = float(mech.abs().max())
    if friction:
        assert float(torch.diff(e["dissipated"][0]).min()) >= -1e-12
        assert float(torch.diff(mech).max()) < 1e-6 * scale
        assert float(mech[-1]) < float(mech[0]) - 0.1 * scale
    else:
        assert float((mech - mech[0]).abs().max()) < 1e-3 * scale


def test_floor_friction_needs_a_floor():
    h = SIDE / 2
    corners = torch.tensor([[[h, -h], [h, h], [-h, h], [-h, -h]]], dtype=torch.float64)
    with pytest.raises(ConfigError, match="needs a 'floor'"):
        System(Scene(Design(corners, 1, 1), (Gravity(), FloorFriction())))
