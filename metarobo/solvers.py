"""The solver registry: every integrator :func:`metarobo.simulate.simulate` accepts, by name, with what
it is (fixed step or adaptive, symplectic or not), what steps it and whether the native backend runs
it (as torchdiffeq's ``SOLVERS`` maps method names to solver classes).

* ``verlet``: velocity Verlet (kick-drift-kick), one force evaluation per step, symplectic for the
  conservative part; velocity-dependent forces see the predicted end-of-step velocity, so the
  scheme stays second order with damping. Stable for dt * omega_max < 2. The native backend runs it
  (:mod:`metarobo.native.verlet`).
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

__all__ = ["SOLVERS", "SolverSpec", "solver_spec"]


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


def _verlet_steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps: int, powers: bool):
    """``n_steps`` velocity-Verlet steps of size ``h`` from ``t0`` (0-d tensors, s), starting from the
    force ``f`` and powers ``pw`` at the start state; returns the new (z, p, D, W) and the force and
    powers at the end state."""
    predict = system.velocity_dependent
    struts = bool(system.dofs.struts)
    for j in range(n_steps):
        t = t0 + j * h
        p_half = p + 0.5 * h * f
        m_mid = system.dofs.mass_z(system.dofs.signal_values(t + 0.5 * h, z.shape[0])) if struts else m_const
        z = z + h * p_half / m_mid
        # velocity-dependent forces (damping, friction) see the predicted end-of-step momentum
        # p_half + h/2 f (error O(h^2)), which keeps the scheme second order
        p_pred = p_half + 0.5 * h * f if predict else p_half
        _, f_new, _, pw_new = system._rhs(t + h, z, p_pred, powers)
        p = p_half + 0.5 * h * f_new
        if powers:
            D = D + 0.5 * h * (pw[0] + pw_new[0])
            W = W + 0.5 * h * (pw[1] + pw_new[1])
        f, pw = f_new, pw_new
    return z, p, D, W, f, pw


@dataclass(frozen=True)
class SolverSpec:
    """One registered solver.

    fixed_step: steps of a set size (dt s: ``cfl / omega_max`` or given) rather than adaptive step
    control by rtol/atol. symplectic: one of metarobo's own fixed-step schemes, stepped by ``steps``
    (``steps(system, m_const, z, p, D, W, f, pw, t0, h, n_steps, powers) -> (z, p, D, W, f, pw)``:
    every tensor it reads comes through its arguments, so one ``torch.compile`` trace serves all
    systems of the same shapes); ``start_force``: it starts from the force at the start state (one
    force evaluation before the first step). method: the torchdiffeq method that steps the others.
    native: the native backend (:mod:`metarobo.native.verlet`) runs it."""

    name: str
    fixed_step: bool
    symplectic: bool = False
    steps: Callable | None = None
    start_force: bool = False
    method: str | None = None
    native: bool = False

    @property
    def adaptive(self) -> bool:
        return not self.fixed_step


#: torchdiffeq methods registered under another name (metarobo's ``euler`` is the symplectic one)
_RENAMED = {"euler": "euler_explicit"}

_SYMPLECTIC: dict[str, SolverSpec] = {
    "verlet": SolverSpec("verlet", fixed_step=True, symplectic=True, steps=_verlet_steps, start_force=True, native=True),
    "euler": SolverSpec("euler", fixed_step=True, symplectic=True, steps=_euler_steps),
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
