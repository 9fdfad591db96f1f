"""The solver registry: every integrator :func:`metarobo.simulate.simulate` accepts, by name, with what
it is (fixed step or adaptive, symplectic or not), what steps it and whether the native backend runs
it (as torchdiffeq's ``SOLVERS`` maps method names to solver classes).

* ``verlet``: velocity Verlet (kick-drift-kick), one force evaluation per step, symplectic for the
  conservative part; velocity-dependent forces see the predicted end-of-step velocity, so the
  scheme stays second order with damping. Stable for dt * omega_max < 2. The native backend runs it
  (:mod:`metarobo.native.verlet`).
* ``verlet4``: Suzuki's fourth-order composition of five Verlet substeps of p h, p h, (1 - 4p) h, p h,
  p h (p = 1 / (4 - 4^(1/3)); the middle substep runs backwards in time), five force evaluations per
  step. Its substep is time-symmetric, as a composition needs to reach its order: the forces linear in
  the momenta (ground damping, F = -D p) are taken at p_half, which the first half kick solves for
  (:func:`linear_rate`); scenes with other velocity-dependent effects (relative damping, the floor,
  damped struts) are refused by name. Stable for dt * omega_max < 2.72 (0.54 per force evaluation
  against Verlet's 2): it pays where accuracy, not stability, sets the step (docs/performance.md). The
  native backend runs it with its exact discrete adjoint (the same operator as ``verlet``).
* ``euler``: semi-implicit (symplectic) Euler, one force evaluation per step, first order.
* every torchdiffeq method under its own name (``dopri5``, ``dopri8``, ``bosh3``, ``rk4``, ...;
  torchdiffeq's explicit ``euler`` as ``euler_explicit``), fixed step where torchdiffeq's solver
  is a fixed-grid one.

``SOLVERS`` is complete on first access; torchdiffeq (which pulls in scipy, seconds of imports) is
imported only then, so runs of the symplectic solvers and the CLI's start never load it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["SOLVERS", "SUZUKI4", "SolverSpec", "carried_force", "linear_rate", "solver_spec"]


def _euler_steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps: int, powers: bool):
    """``n_steps`` semi-implicit Euler steps of size ``h`` from ``t0`` (0-d tensors, s): kick with the
    force at the start of the step, then drift with the new momentum; ``f``, ``m_const`` unused (the
    signature of :data:`SolverSpec.steps`)."""
    for j in range(n_steps):
        t = t0 + j * h
        _, pdot, m, pw = system._rhs(t, z, p, powers)
        p = p + h * pdot
        z = z + h * p / m
        if powers:
            D = D + h * pw[0]
            W = W + h * pw[1]
    return z, p, D, W, f, pw


def _verlet_steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps: int, powers: bool, stages: tuple[float, ...] = (1.0,)):
    """``n_steps`` steps of size ``h`` from ``t0`` (0-d tensors, s), starting from the force ``f`` and
    powers ``pw`` at the start state; returns the new (z, p, D, W) and the force and powers at the end
    state. Each step is one velocity-Verlet substep of ``c h`` for every ``c`` in ``stages`` (a
    composition; plain Verlet: one substep of h). With more than one stage the substep is the
    time-symmetric one (the forces linear in the momenta at p_half, solved for: :func:`linear_rate`)
    and ``f`` is the conservative force (:func:`carried_force`)."""
    predict = system.velocity_dependent
    struts = bool(system.dofs.struts)
    rate = linear_rate(system) if len(stages) > 1 else None
    offsets = [sum(stages[:i]) for i in range(len(stages))]
    substeps = [(t0 + (j + o) * h, c * h) for j in range(n_steps) for o, c in zip(offsets, stages)]
    for t, h in substeps:
        if rate is None:
            p_half = p + 0.5 * h * f
        else:  # time-symmetric: F = fc - rate p taken at p_half, solved for; f carries fc (carried_force)
            p_half = (p + 0.5 * h * f) / (1 + 0.5 * h * rate)
        m_mid = system.dofs.mass_z(system.dofs.signal_values(t + 0.5 * h, z.shape[0])) if struts else m_const
        z = z + h * p_half / m_mid
        # velocity-dependent forces (damping, friction) see the predicted end-of-step momentum
        # p_half + h/2 f (error O(h^2)), which keeps the scheme second order
        p_pred = p_half + 0.5 * h * f if predict and rate is None else p_half
        _, f_new, _, pw_new = system._rhs(t + h, z, p_pred, powers)
        p = p_half + 0.5 * h * f_new
        if rate is not None:
            f_new = f_new + rate * p_half
        if powers:
            # the symmetric substep's dissipated power is at p_half, its middle: the midpoint rule
            D = D + (h * pw_new[0] if rate is not None else 0.5 * h * (pw[0] + pw_new[0]))
            W = W + 0.5 * h * (pw[1] + pw_new[1])
        f, pw = f_new, pw_new
    return z, p, D, W, f, pw


def linear_rate(system) -> torch.Tensor:
    """The rate D (1/s; (1 or B, nz)) of the scene's forces linear in the momenta, F = -D p (the terms'
    ``linear_rate``: ground damping), which the compositions' time-symmetric substep solves for.
    ValueError naming the first velocity-dependent effect that is not linear in them (relative damping,
    floor friction and damping, damped struts): the compositions do not run it."""
    rate = torch.zeros((), dtype=system.dtype, device=system.device)
    for term in system.terms:
        if not (term.dissipative or term.needs_velocities):
            continue
        law = getattr(term, "linear_rate", None)
        if law is None:
            raise ValueError(f"effect {term.name!r} is not a force linear in the momenta, which the compositions (verlet4) need; use verlet")
        try:
            rate = rate + law(system)
        except ValueError as exc:
            raise ValueError(f"effect {term.name!r}: {exc}, which the compositions (verlet4) need; use verlet") from None
    return rate


def carried_force(system, spec: SolverSpec, f: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """The force a solver's steps carry, from the force ``f`` = F(z, p) at a start state: F itself, or
    for the compositions the conservative part F + D p (:func:`linear_rate`)."""
    return f + linear_rate(system) * p if len(spec.stages) > 1 else f


#: Suzuki's fourth-order symmetric composition (Phys. Lett. A 146, 1990): substeps p, p, 1 - 4p, p, p
SUZUKI4 = (_P4 := 1 / (4 - 4 ** (1 / 3)), _P4, 1 - 4 * _P4, _P4, _P4)


def _verlet4_steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps: int, powers: bool):
    """``n_steps`` steps of :data:`SUZUKI4`'s composition of Verlet substeps (:func:`_verlet_steps`)."""
    return _verlet_steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps, powers, SUZUKI4)


@dataclass(frozen=True)
class SolverSpec:
    """One registered solver.

    fixed_step: steps of a set size (dt s: ``cfl / omega_max`` or given) rather than adaptive step
    control by rtol/atol. symplectic: one of metarobo's own fixed-step schemes, stepped by ``steps``
    (``steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps, powers) -> (z, p, D, W, f, pw)``:
    every tensor it reads comes through its arguments, so one ``torch.compile`` trace serves all
    systems of the same shapes); ``start_force``: it starts from the force at the start state (one
    force evaluation before the first step). method: the torchdiffeq method that steps the others.
    native: the native backend (:mod:`metarobo.native.verlet`) runs it. stages: the Verlet substeps
    of one step as fractions of it (a composition; one force evaluation each; () for the schemes that
    are not Verlet compositions). stable_cfl: the largest dt * omega_max at which the linearised
    scheme is stable (dimensionless; Verlet 2; 0: no fixed limit, the adaptive methods)."""

    name: str
    fixed_step: bool
    symplectic: bool = False
    steps: Callable | None = None
    start_force: bool = False
    method: str | None = None
    native: bool = False
    stages: tuple[float, ...] = ()
    stable_cfl: float = 0.0

    @property
    def adaptive(self) -> bool:
        return not self.fixed_step


#: torchdiffeq methods registered under another name (metarobo's ``euler`` is the symplectic one)
_RENAMED = {"euler": "euler_explicit"}

_SYMPLECTIC: dict[str, SolverSpec] = {
    "verlet": SolverSpec("verlet", fixed_step=True, symplectic=True, steps=_verlet_steps, start_force=True, native=True, stages=(1.0,),
                         stable_cfl=2.0),
    # the harmonic oscillator's Suzuki-composed step matrix has |trace| < 2 up to dt * omega = 2.7210
    "verlet4": SolverSpec("verlet4", fixed_step=True, symplectic=True, steps=_verlet4_steps, start_force=True, native=True, stages=SUZUKI4,
                          stable_cfl=2.72),
    "euler": SolverSpec("euler", fixed_step=True, symplectic=True, steps=_euler_steps, stable_cfl=2.0),
}
_registry: dict[str, SolverSpec] = {}
#: the registry by name (declared, not bound: the module's ``__getattr__`` completes it on first access)
SOLVERS: dict[str, SolverSpec]


def _solvers() -> dict[str, SolverSpec]:
    """The full registry: the symplectic solvers, then every method of torchdiffeq's own list
    (``torchdiffeq``'s ``SOLVERS``; fixed step where its solver is a fixed-grid one)."""
    if not _registry:
        from torchdiffeq._impl.odeint import SOLVERS as TORCHDIFFEQ_SOLVERS
        from torchdiffeq._impl.solvers import FixedGridODESolver

        _registry.update(_SYMPLECTIC)
        for method, cls in TORCHDIFFEQ_SOLVERS.items():
            name = _RENAMED.get(method, method)
            _registry[name] = SolverSpec(name, fixed_step=issubclass(cls, FixedGridODESolver), method=method)
    return _registry


def __getattr__(name: str) -> Any:
    if name == "SOLVERS":  # the registry, ``dict[str, SolverSpec]``, completed on first access
        return _solvers()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def solver_spec(name: str) -> SolverSpec:
    """The registered solver ``name`` (ValueError naming the registered ones if there is none)."""
    spec = _SYMPLECTIC.get(name) if isinstance(name, str) else None
    if spec is None:
        spec = _solvers().get(name) if isinstance(name, str) else None
    if spec is None:
        raise ValueError(f"unknown solver {name!r}; registered: {', '.join(_solvers())}")
    return spec
