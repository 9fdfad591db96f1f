"""The option objects of :func:`metarobo.simulate.simulate` (as diffrax's ``diffeqsolve`` takes
``saveat`` and ``adjoint`` objects): which solver and step (:class:`Solver`), which output times
(:class:`SaveAt`), how gradients are taken (:class:`Gradient`) and which physical checks a run must
pass (:class:`Checks`). Each is frozen and checks its fields on construction (one ValueError line
naming the field)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from metarobo.overlap import MAX_OVERLAP_MM
from metarobo.solvers import SolverSpec, solver_spec

__all__ = ["DEFAULT_CFL", "DEFAULT_SOLVER", "GRADIENT_MODES", "Checks", "Gradient", "SaveAt", "Solver"]

DEFAULT_SOLVER = "verlet"
#: default dt * omega_max for the fixed-step schemes (linear stability limit: 2). 0.5 keeps a wide
#: margin for the stiffening of contact at large rotations and for fast initial velocities (the hard
#: cases in tests/test_stability.py and test_invariants.py break between 1.0 and 1.25); scenes
#: whose energy balance has been checked run faster at larger values, e.g. the 13 x 7 benchmark at
#: 1.9 (endeffector error 3.3e-4 mm against a tight dopri8 reference; ``metarobo bench accuracy``)
DEFAULT_CFL = 0.5


def _number(owner: str, name: str, value: Any, *, allow_none: bool = False, allow_zero: bool = False, finite: bool = True) -> None:
    """ValueError naming ``owner: name`` unless ``value`` is a (finite) real number > 0 (>= 0 with
    ``allow_zero``; or None with ``allow_none``)."""
    if value is None and allow_none:
        return
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and (math.isfinite(value) or not finite and value > 0)
    ok = ok and (value >= 0 if allow_zero else value > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{owner}: {name} must be {'a finite number ' if finite else ''}{bound}{' or None' if allow_none else ''}, got {value!r}")


@dataclass(frozen=True)
class Solver:
    """Integrator and step.

    name: a registered solver (:data:`metarobo.solvers.SOLVERS`): ``verlet`` (default), ``verlet4``
        (fourth-order composition of Verlet substeps, five force evaluations per step), ``euler`` or a
        torchdiffeq method (``dopri5``, ``rk4``, ...).
    dt: fixed step (s); default ``cfl / omega_max`` for the symplectic solvers (torchdiffeq's
        fixed-grid methods without it step at the output times). A step with dt * omega_max at or
        beyond the solver's linear stability limit (``SolverSpec.stable_cfl``: 2 for Verlet, 2.72 for
        verlet4; 2 where none is registered) is refused unless ``allow_unstable``.
    cfl: dt * omega_max when ``dt`` is None (dimensionless; dt is the whole step, all substeps).
    rtol, atol: tolerances of the adaptive torchdiffeq methods (atol in the state's units: mm,
        rad, and momenta).
    options: extra torchdiffeq options (e.g. ``{"step_size": ...}``, ``{"first_step": ...}``).
    """

    name: str = DEFAULT_SOLVER
    dt: float | None = None
    cfl: float = DEFAULT_CFL
    rtol: float = 1e-7
    atol: float = 1e-9
    allow_unstable: bool = False
    options: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        try:
            solver_spec(self.name)
        except ValueError as exc:
            raise ValueError(f"Solver: name: {exc}") from None
        _number("Solver", "dt (s)", self.dt, allow_none=True)
        _number("Solver", "cfl", self.cfl)
        _number("Solver", "rtol", self.rtol)
        _number("Solver", "atol", self.atol, allow_zero=True)
        if not isinstance(self.allow_unstable, bool):
            raise ValueError(f"Solver: allow_unstable must be True or False, got {self.allow_unstable!r}")
        if self.options is not None and not isinstance(self.options, Mapping):
            raise ValueError(f"Solver: options must be a mapping of torchdiffeq options or None, got {type(self.options).__name__}")

    @property
    def spec(self) -> SolverSpec:
        """The registry entry of ``name``."""
        return solver_spec(self.name)


@dataclass(frozen=True)
class SaveAt:
    """Output times.

    n_out: outputs at ``n_out`` equally spaced times from 0 to ``t_end`` (s), both included.
    t_out: the output times (s; 1-D, strictly increasing, from the start time) instead of
        ``n_out``; may carry a gradient (the fixed steps then stretch with them).
    overlap_frames: ``(B, k)`` indices of the output times at which each batch element's block
        overlap is measured (default all: a batch of several drive frequencies outputs the union of
        all their sample times, of which each element needs only its own).
    """

    n_out: int = 250
    t_out: torch.Tensor | None = None
    overlap_frames: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if isinstance(self.n_out, bool) or not isinstance(self.n_out, numbers.Integral) or self.n_out < 2:
            raise ValueError(f"SaveAt: n_out must be an integer >= 2 (output times from 0 to t_end), got {self.n_out!r}")


#: how :class:`Gradient` differentiates a run (see there)
GRADIENT_MODES = ("discrete", "checkpoint", "adjoint")


@dataclass(frozen=True)
class Gradient:
    """How gradients of a run are taken (where the inputs require them).

    mode: ``"discrete"`` (default): the exact gradient of the discrete solution, by the native
        discrete adjoint where the backend runs the scene natively (``backend="auto"``/``"native"``),
        else by autograd through the solver's steps; ``"checkpoint"``: autograd through the steps,
        recomputing each run of at most 16 steps in the backward pass (time for memory on long or
        batched gradient runs; the torch backend); ``"adjoint"``: the continuous adjoint of a
        torchdiffeq method (exact as the tolerances go to zero; memory independent of the steps).
    """

    mode: str = "discrete"

    def __post_init__(self) -> None:
        if self.mode not in GRADIENT_MODES:
            raise ValueError(f"Gradient: mode must be one of {', '.join(GRADIENT_MODES)}, got {self.mode!r}")

    @property
    def checkpoint(self) -> bool:
        return self.mode == "checkpoint"

    @property
    def adjoint(self) -> bool:
        return self.mode == "adjoint"


@dataclass(frozen=True)
class Checks:
    """The energy books and the physical checks a run must pass.

    energy: integrate dissipated energy and actuator work and record all energies (mJ) for the
        energy balance diagnostic (False: faster, ``Trajectory.energies`` is empty, no balance check).
    max_energy_error: raise :class:`~metarobo.errors.SimulationError` when the energy balance is off
        by more than this fraction, or when blocks were pushed through the contact barrier (None:
        only report).
    max_overlap_mm: raise :class:`~metarobo.errors.SimulationError` when two blocks penetrate each
        other by more than this depth (mm) at an output time (:mod:`metarobo.overlap`; only output
        frames are checked); None: only report ``max_block_overlap_mm`` in the diagnostics.
    """

    energy: bool = True
    max_energy_error: float | None = 0.05
    max_overlap_mm: float | None = MAX_OVERLAP_MM

    def __post_init__(self) -> None:
        if not isinstance(self.energy, bool):
            raise ValueError(f"Checks: energy must be True or False, got {self.energy!r}")
        _number("Checks", "max_energy_error", self.max_energy_error, allow_none=True, allow_zero=True, finite=False)
        _number("Checks", "max_overlap_mm", self.max_overlap_mm, allow_none=True, allow_zero=True, finite=False)
