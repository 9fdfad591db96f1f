"""Struts (body-mounted actuators), prescribed directions, signals."""

import math

import pytest
import torch
from conftest import GroundDamping, Hinges

from metarobo.actuation import Clamp, PrescribedMotion, Strut
from metarobo.geometry import rotating_squares
from metarobo.options import SaveAt, Solver
from metarobo.scene import Scene
from metarobo.signals import RaisedCosine, Sampled, Sine, StageStroke, Triangle
from metarobo.simulate import simulate
from metarobo.system import System


@pytest.mark.parametrize("pinned", [False, True])
def test_strut_length_follows_signal(pinned):
    d = rotating_squares(3, 3)
    sig = Triangle(40.0, 1.0)
    sc = Scene(d, (Hinges(), GroundDamping()), struts=(Strut(1, 7, sig, pinned_midpoint=pinned, actuator_mass=2e-6),), endeffector=2)
    tr = simulate(sc, 0.03, saveat=SaveAt(n_out=16))
    sys_ = System(sc)
    X = sys_.centroids[0]
    pa, pb = X[1] + tr.q[0, :, 1, :2], X[7] + tr.q[0, :, 7, :2]
    L0 = (X[7] - X[1]).norm()
    assert torch.allclose((pb - pa).norm(dim=-1), L0 + sig(tr.t), atol=1e-10)
    if pinned:
        mid = 0.5 * (pa + pb)
        assert torch.allclose(mid, (0.5 * (X[1] + X[7])).expand_as(mid), atol=1e-10)
    assert tr.diagnostics["energy_balance_rel_error"] < 1e-2


def test_free_strut_conserves_momentum_without_damping():
    """Internal forces only: linear momentum stays zero to rounding. Verlet (like any Runge-Kutta
    method) keeps linear invariants exactly at any step, as each step's forces sum to zero."""
    d = rotating_squares(3, 3)
    sc = Scene(d, (Hinges(),), struts=(Strut(1, 7, Sine(40.0, 0.5)),))
    tr = simulate(sc, 0.02, saveat=SaveAt(n_out=6), solver=Solver("verlet"))
    sys_ = System(sc)
    m = sys_.mass_full[0, :, 0]
    lin = (m[:, None] * tr.qdot[0, :, :, :2]).sum(1)
    assert lin.abs().max() < 1e-12


def test_diagonal_drive_direction():
    d = rotating_squares(3, 3)
    sc = Scene(d, (Hinges(),), clamps=(Clamp(4),), drives=(PrescribedMotion(8, RaisedCosine(20.0, 2.0), direction_deg=45),))
    tr = simulate(sc, 0.02, saveat=SaveAt(n_out=5))
    s = RaisedCosine(20.0, 2.0)(tr.t) / math.sqrt(2)
    assert torch.allclose(tr.q[0, :, 8, 0], s) and torch.allclose(tr.q[0, :, 8, 1], s)


def test_signal_derivatives():
    t = torch.linspace(0.013, 0.2, 50, dtype=torch.float64, requires_grad=True)
    for sig in (RaisedCosine(13.0, 2.0), Sine(7.0, 1.5), Triangle(9.0, 1.0)):
        s, v, a = sig.evaluate(t)
        (ds,) = torch.autograd.grad(s.sum(), t, create_graph=True)
        assert torch.allclose(ds, v, atol=1e-9)
    tri = Triangle(10.0, 2.0)
    assert torch.allclose(tri(torch.tensor([0.0, 0.025, 0.05, 0.075], dtype=torch.float64)), torch.tensor([0.0, 2.0, 0.0, -2.0], dtype=torch.float64))
    smp = Sampled([0.0, 1.0, 2.0], [0.0, 2.0, 0.0])
    s, v, _ = smp.evaluate(torch.tensor([0.5, 1.5, 3.0], dtype=torch.float64))
    assert torch.allclose(s, torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))
    assert torch.allclose(v, torch.tensor([2.0, -2.0, 0.0], dtype=torch.float64))


def test_bad_inputs():
    d = rotating_squares(3, 3)
    from metarobo.errors import ConfigError
    from metarobo.geometry import DesignError

    with pytest.raises(DesignError, match="unknown clamped block id 12"):
        Scene(d, (Hinges(),), clamps=(Clamp(12),))
    with pytest.raises(ConfigError, match="endeffector block 4 is clamped"):
        Scene(d, (Hinges(),), clamps=(Clamp(4),), endeffector=4)
    with pytest.raises(ConfigError, match="driven block"):
        Scene(d, (Hinges(),), drives=(PrescribedMotion(4, Sine(1.0, 1.0)),), endeffector=4)
    with pytest.raises(ValueError, match="already constrained"):
        System(Scene(d, (Hinges(),), clamps=(Clamp(4),), drives=(PrescribedMotion(4, Sine(1.0, 1.0)),)))
    with pytest.raises(ValueError, match="frequency_hz must be positive"):
        Sine(-1.0, 1.0)


def test_stage_stroke_is_the_triangle_from_rest_and_stays_continuous_across_commands():
    """The stage's stroke: from 0 upwards it is the triangle wave; chained segments with new (f, A)
    (what a schedule or policy commands) start where the last ended, move at 4 f A and turn at +-A."""
    t = torch.linspace(0.0, 0.2, 4001, dtype=torch.float64)
    tri = Triangle(12.0, 1.5).evaluate(t)
    first = StageStroke(0.0, 1.0, 12.0, 1.5).evaluate(t)
    inside = tri[0].abs() < 1.5 - 1e-9  # at the turns themselves the two pick either side
    assert torch.allclose(first[0], tri[0], atol=1e-12) and torch.equal(first[1][inside], tri[1][inside])
    pos, direction, T = torch.tensor(0.0, dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64), 0.02
    tt = torch.linspace(0.0, T, 401, dtype=torch.float64)
    path = []
    for f, a in ((10.0, 2.0), (25.0, 0.3), (6.0, 3.0), (30.0, 1.0), (15.0, 0.5)):
        seg = StageStroke(pos, direction, f, a)
        s, v, _ = seg.evaluate(tt)
        assert float(s[0]) == pytest.approx(float(pos), abs=1e-12)  # continuous at the command
        assert torch.allclose(v.abs(), torch.full_like(v, 4 * f * a))  # constant speed
        assert float(s.abs().max()) <= max(abs(float(pos)), a) + 1e-12  # never beyond the start or the target
        path.append(s)
        pos, direction = seg.end_state(torch.tensor(T, dtype=torch.float64))
        assert float(pos) == pytest.approx(float(s[-1]), abs=1e-12)
    jumps = torch.cat(path).diff().abs()
    assert float(jumps.max()) <= 4 * 30.0 * 1.0 * (T / 400) + 1e-9  # no step larger than the fastest speed allows
