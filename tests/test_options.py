"""simulate's option objects (metarobo.options) and the solver registry (metarobo.solvers)."""

from __future__ import annotations

import dataclasses
import re

import pytest
import torch
from torchdiffeq._impl.odeint import SOLVERS as TORCHDIFFEQ_SOLVERS

from metarobo.integrate import integrate
from metarobo.options import DEFAULT_CFL, Checks, Gradient, SaveAt, Solver
from metarobo.overlap import MAX_OVERLAP_MM
from metarobo.simulate import simulate
from metarobo.solvers import SOLVERS, solver_spec
from metarobo.system import System
from tests.conftest import small_scene


def test_defaults_are_the_old_keyword_defaults():
    """simulate(scene, t_end) runs as before: 250 outputs, Verlet at cfl 0.5, rtol 1e-7, atol 1e-9,
    the discrete gradient, energy books, a 5 % energy limit and the overlap limit."""
    assert dataclasses.asdict(SaveAt()) == {"n_out": 250, "t_out": None, "overlap_frames": None}
    assert dataclasses.asdict(Solver()) == {"name": "verlet", "dt": None, "cfl": 0.5, "rtol": 1e-7, "atol": 1e-9, "allow_unstable": False,
                                            "options": None}
    assert DEFAULT_CFL == 0.5 and Gradient().mode == "discrete" and not Gradient().adjoint and not Gradient().checkpoint
    assert dataclasses.asdict(Checks()) == {"energy": True, "max_energy_error": 0.05, "max_overlap_mm": MAX_OVERLAP_MM}
    tr = simulate(small_scene(n_cols=3, n_rows=2), 0.002)
    assert tr.t.shape == (250,) and tr.diagnostics["solver"] == "verlet" and tr.energies


@pytest.mark.parametrize("make, message", [
    (lambda: Solver(cfl=-1), "Solver: cfl must be a finite number > 0, got -1"),
    (lambda: Solver(dt=0.0), "Solver: dt (s) must be a finite number > 0 or None, got 0.0"),
    (lambda: Solver(rtol=float("nan")), "Solver: rtol must be a finite number > 0, got nan"),
    (lambda: Solver(atol=-1e-9), "Solver: atol must be a finite number >= 0, got -1e-09"),
    (lambda: Solver(allow_unstable=1), "Solver: allow_unstable must be True or False, got 1"),
    (lambda: Solver(options=[1]), "Solver: options must be a mapping of torchdiffeq options or None, got list"),
    (lambda: SaveAt(n_out=1), "SaveAt: n_out must be an integer >= 2 (output times from 0 to t_end), got 1"),
    (lambda: SaveAt(n_out=2.5), "SaveAt: n_out must be an integer >= 2"),
    (lambda: Gradient("autograd"), "Gradient: mode must be one of discrete, checkpoint, adjoint, got 'autograd'"),
    (lambda: Checks(energy="yes"), "Checks: energy must be True or False, got 'yes'"),
    (lambda: Checks(max_energy_error=-0.1), "Checks: max_energy_error must be >= 0 or None, got -0.1"),
    (lambda: Checks(max_overlap_mm=-1.0), "Checks: max_overlap_mm must be >= 0 or None, got -1.0"),
])
def test_each_object_refuses_a_bad_field_in_one_line_naming_it(make, message):
    with pytest.raises(ValueError, match=re.escape(message)) as info:
        make()
    assert "\n" not in str(info.value)


def test_the_objects_are_frozen_and_accept_the_limits():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Solver().cfl = 1.0  # type: ignore[misc]
    Checks(max_energy_error=None, max_overlap_mm=float("inf"))
    Checks(max_overlap_mm=0)
    Solver(atol=0.0, dt=1e-5)
    SaveAt(n_out=torch.tensor(3).item())


def test_the_registry_holds_verlet_euler_and_every_torchdiffeq_method():
    assert {"verlet", "verlet4", "euler"} <= set(SOLVERS)
    assert {SOLVERS["euler_explicit"].method} | {s.method for s in SOLVERS.values() if s.method} == set(TORCHDIFFEQ_SOLVERS)
    verlet, euler = SOLVERS["verlet"], SOLVERS["euler"]
    assert verlet.symplectic and verlet.fixed_step and verlet.native and verlet.start_force and verlet.steps is not None
    assert euler.symplectic and euler.fixed_step and not euler.native and not euler.start_force
    assert SOLVERS["euler_explicit"].method == "euler" and SOLVERS["euler_explicit"].fixed_step
    assert SOLVERS["rk4"].fixed_step and not SOLVERS["rk4"].symplectic
    assert SOLVERS["dopri5"].adaptive and SOLVERS["dopri8"].adaptive and not SOLVERS["dopri5"].native
    assert [n for n, s in SOLVERS.items() if s.native] == ["verlet", "verlet4"]
    assert SOLVERS["verlet4"].symplectic and len(SOLVERS["verlet4"].stages) == 5 and SOLVERS["verlet"].stages == (1.0,)
    assert Solver("dopri5").spec is SOLVERS["dopri5"]


def test_an_unknown_solver_is_one_error_listing_the_registered_names():
    with pytest.raises(ValueError, match=r"unknown solver 'verlett'; registered: verlet, verlet4, euler, .*dopri5") as info:
        solver_spec("verlett")
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match=r"Solver: name: unknown solver 'rk45'; registered: verlet, verlet4, euler, "):
        Solver("rk45")


def test_integrate_reads_the_solver_from_the_registry():
    """The fixed-step loop runs a registered symplectic solver's steps; rk4 (torchdiffeq fixed grid)
    takes dt as its step size; the native backend refuses a solver the registry does not mark native."""
    system = System(small_scene(n_cols=3, n_rows=2))
    z0 = torch.zeros(1, system.dofs.n_z, dtype=torch.float64)
    t_out = torch.linspace(0.0, 0.002, 3, dtype=torch.float64)
    dt = 0.5 / system.omega_max()
    eu = integrate(system, z0, z0, t_out, Solver("euler", dt=dt), powers=False, backend="torch")
    assert eu.extra["backend"] == "torch" and eu.n_force_evals == eu.n_steps  # no start force
    ve = integrate(system, z0, z0, t_out, Solver("verlet", dt=dt), powers=False, backend="torch")
    assert ve.n_force_evals == ve.n_steps + 1
    rk = integrate(system, z0, z0, t_out, Solver("rk4", dt=dt), powers=False)
    assert rk.extra["backend_fallback"].startswith("solver 'rk4'") and rk.n_force_evals >= 4 * (0.002 / dt - 1)
    with pytest.raises(ValueError, match="solver 'euler' needs a step dt"):
        integrate(system, z0, z0, t_out, Solver("euler"), powers=False)
    with pytest.raises(ValueError, match=r"Gradient\('adjoint'\) needs a torchdiffeq method"):
        integrate(system, z0, z0, t_out, Solver("verlet", dt=dt), Gradient("adjoint"), powers=False)
