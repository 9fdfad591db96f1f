"""verlet4, the fourth-order composition of Verlet substeps (metarobo.solvers.SUZUKI4): the native run
and its discrete adjoint give the torch path's trajectories and autograd's gradients through the same
steps, the gradient equals finite differences, the time-symmetric substep keeps fourth order with
damping, its stability limit is the registry's, and the scenes it cannot take are refused by name."""

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import Contact, Hinges, small_scene
from test_adjoint import T_END, _compare, _leaves, _times_of, _value_and_grads

from metarobo.actuation import PrescribedMotion
from metarobo.effects import RelativeDamping
from metarobo.errors import SimulationError
from metarobo.native import build as fused
from metarobo.options import Checks, SaveAt, Solver
from metarobo.scene import load_config, scene_from_config
from metarobo.signals import RaisedCosine
from metarobo.simulate import simulate
from metarobo.solvers import SUZUKI4, solver_spec

pytestmark = pytest.mark.skipif(not fused.available(), reason="no C++ compiler / libmvec: the native library cannot build here")

V4 = Solver("verlet4", cfl=1.5)


@pytest.mark.parametrize("case", ["damping_contact", "contact_engaged", "batch", "moving_output_times"])
def test_native_equals_autograd_through_the_same_steps(case):
    kw: dict = {"solver": V4}
    if case == "contact_engaged":  # the barrier's cutoff above the voids' opening: engaged from the start
        scene_fn, leaves = _leaves(amp=4.0, contact=Contact(k_contact=0.5, min_angle_deg=5.0, cutoff_angle_deg=40.0))
    elif case == "batch":
        scene_fn, leaves = _leaves(batch=3)
    else:
        scene_fn, leaves = _leaves()
    if case == "moving_output_times":  # the step sizes' cotangents (each substep c_j h)
        kw["t_out_fn"] = lambda: _times_of(leaves[1], T_END)
    _compare(scene_fn, leaves, **kw)


def test_native_gradient_matches_finite_differences_in_the_amplitude():
    scene_fn, leaves = _leaves()
    _, g = _value_and_grads(scene_fn, leaves, True, solver=V4)

    def loss(a):
        base = scene_fn()
        sc = base.replace(drives=(PrescribedMotion(base.drives[0].block, RaisedCosine(leaves[1].detach(), a)),))
        tr = simulate(sc, T_END, saveat=SaveAt(n_out=9), solver=V4, checks=Checks(energy=False))
        assert tr.diagnostics["native"]
        return float((tr.endeffector_path() ** 2).sum() + tr.q[..., 2].square().sum())

    h = 1e-5
    fd = (loss(2.0 + h) - loss(2.0 - h)) / (2 * h)
    assert float(g[2]) == pytest.approx(fd, rel=1e-6)


def test_fourth_order_with_damping():
    """Halving the step divides the error by about 16 with ground damping on (the damping taken at
    p_half, solved for, keeps the substep time-symmetric; Verlet's predicted velocity would leave a
    second-order error), and the energy books balance."""
    scene_fn, _ = _leaves(amp=3.0)
    sc = scene_fn()

    def path(name, cfl):
        with torch.no_grad():  # the native run keeps the energy books only without a gradient
            tr = simulate(sc, T_END, saveat=SaveAt(n_out=9), solver=Solver(name, cfl=cfl), checks=Checks(max_energy_error=1e-3))
        assert tr.diagnostics["native"]
        return tr.endeffector_path()

    ref = path("verlet4", 0.1)
    e1, e2 = (float((path("verlet4", c) - ref).norm(dim=-1).max()) for c in (1.6, 0.8))
    assert e1 / e2 > 12, (e1, e2)
    # and at the same force evaluations it beats Verlet (5 substeps per step)
    assert e2 < float((path("verlet", 0.8 / 5) - ref).norm(dim=-1).max())


def _oscillator_trace(stages, x: float) -> float:
    """|trace| of one composed step's matrix on q'' = -q at step x (Verlet substeps c x)."""
    out = np.eye(2)
    for c in stages:
        h = c * x
        kick = np.array([[1.0, 0.0], [-h / 2, 1.0]])
        out = kick @ np.array([[1.0, h], [0.0, 1.0]]) @ kick @ out
    return abs(float(np.trace(out)))


@pytest.mark.parametrize("name", ["verlet", "verlet4"])
def test_stable_cfl_is_the_linear_stability_limit(name):
    spec = solver_spec(name)
    assert spec.stages == ((1.0,) if name == "verlet" else SUZUKI4)
    xs = np.linspace(1e-3, spec.stable_cfl * 0.999, 400)
    assert max(_oscillator_trace(spec.stages, x) for x in xs) < 2
    assert _oscillator_trace(spec.stages, spec.stable_cfl * 1.005) > 2


def test_a_step_beyond_the_limit_is_refused():
    sc = small_scene()
    tr = simulate(sc, 1e-3, solver=Solver("verlet4", cfl=2.6))  # beyond Verlet's 2, within its 2.72
    omega = tr.diagnostics["omega_max_rad_s"]
    with pytest.raises(SimulationError, match="verlet4's stability limit: dt \\* omega_max = 2.8 >= 2.72"):
        simulate(sc, 1e-3, solver=Solver("verlet4", dt=2.8 / omega))


@pytest.mark.parametrize("backend", ["auto", "torch", "native"])
def test_velocity_dependent_effects_it_cannot_take_are_refused_by_name(backend):
    sc = small_scene().replace(effects=(Hinges(19.48, 3.683, 2.64), RelativeDamping()))
    with pytest.raises(ValueError, match="effect 'relative_damping' is not a force linear in the momenta"):
        simulate(sc, 1e-3, solver=V4, backend=backend)
    from metarobo.walker import floor_scene

    walker = floor_scene(scene_from_config(load_config(Path(__file__).resolve().parents[1] / "experiments" / "walker_floor.yaml")))
    with pytest.raises(ValueError, match="effect '.*'.*which the compositions \\(verlet4\\) need; use verlet"):
        simulate(walker, 1e-3, solver=V4, backend=backend)


def test_the_crushing_drive_is_refused_as_with_verlet():
    """The reliability issue's crushing drive (12 mm on the small grid): verlet4 at cfl 1.5 reaches the
    same overlap as Verlet and is refused naming the time, the blocks and the depth."""
    with pytest.raises(SimulationError, match=r"at t = 0.04972 s, blocks 2 \(col 2, row 0\) and 6 \(col 2, row 1\) are 3.18 mm inside each other"):
        simulate(small_scene(amp=12.0), 2 / 30, saveat=SaveAt(n_out=60), solver=Solver("verlet4", cfl=1.5))


def test_energy_books_equal_the_torch_path_and_balance():
    """The symmetric substep's dissipated power sits at p_half, its middle (midpoint rule): the books of
    the native run equal the torch path's and balance to 2e-9 here (the trapezoid's: 1e-5)."""
    scene_fn, _ = _leaves(batch=3, amp=4.0, contact=Contact(k_contact=0.5, min_angle_deg=5.0, cutoff_angle_deg=40.0))
    with torch.no_grad():
        sc = scene_fn()
        a = simulate(sc, T_END, saveat=SaveAt(n_out=9), solver=V4)
        b = simulate(sc, T_END, saveat=SaveAt(n_out=9), solver=V4, backend="torch")
    assert a.diagnostics["native"] and not b.diagnostics["native"]
    for key in ("kinetic", "stored", "dissipated", "work"):
        assert torch.allclose(a.energies[key], b.energies[key], rtol=1e-9, atol=1e-12), key
    assert float(a.energies["dissipated"][..., -1].min()) > 0
    assert a.diagnostics["energy_balance_rel_error"] < 1e-6
