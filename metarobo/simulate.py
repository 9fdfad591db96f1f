"""``simulate(scene, t_end, saveat=..., solver=..., gradient=..., checks=...)``: the one entry point from a
scene to a trajectory with diagnostics; the option objects are :mod:`metarobo.options`'s."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import torch

from metarobo.errors import SimulationError, overflow_error
from metarobo.integrate import integrate
from metarobo.options import DEFAULT_CFL, DEFAULT_SOLVER, Checks, Gradient, SaveAt, Solver
from metarobo.overlap import check_overlap, overlap_diagnostics
from metarobo.scene import Scene
from metarobo.system import System

__all__ = ["DEFAULT_CFL", "DEFAULT_SOLVER", "MAX_STEPS", "Trajectory", "backend_summary", "simulate", "stable_step"]
#: fixed steps beyond which a run is refused: a dt or cfl that small is a typo (1e9 steps of the
#: 13 x 7 benchmark take hours; the step count of a far smaller one overflows)
MAX_STEPS = 10**9


@dataclass
class Trajectory:
    """Result of a simulation (batch B always leading, B = 1 for a single scene).

    t: (n_t,) s. q, qdot: (B, n_t, n_blocks, 3) as u_x mm, u_y mm, theta rad (and rates).
    energies: kinetic, stored, dissipated, work (B, n_t) in mJ (N mm); empty when simulated with
    ``Checks(energy=False)``.
    diagnostics: solver, dt_s (the step asked for, or the stability-limited one), dt_taken_s
    (fixed-step solvers: the largest step taken, after each output interval is split into
    :func:`~metarobo.integrate.chunk_plan`'s equal steps), omega_max_rad_s, backend (``"native"`` or
    ``"torch"``, which ran), native (backend == "native"), backend_fallback (only where ``backend="auto"``
    ran the torch path: why, naming the effect or option), n_steps, n_force_evals, wall_s,
    energy_balance_rel_error and energy_check (one line: passed, or not checked and why; see
    :func:`_energy_check`), max_contact_violation_deg (if contact is on), max_block_overlap_mm
    (and where: block_overlap_time_s, block_overlap_blocks, block_overlap_batch_element; see
    :func:`~metarobo.overlap.overlap_diagnostics`).
    """

    t: torch.Tensor
    q: torch.Tensor
    qdot: torch.Tensor
    energies: dict[str, torch.Tensor]
    diagnostics: dict = field(default_factory=dict)
    endeffector: int | None = None

    def endeffector_path(self, block: int | None = None) -> torch.Tensor:
        """Centroid displacement (B, n_t, 2) mm of ``block`` (default: the scene's endeffector)."""
        b = self.endeffector if block is None else block
        if b is None:
            raise ValueError("the scene has no endeffector; pass a block id")
        return self.q[:, :, b, :2]


def stable_step(system: System, cfl: float = DEFAULT_CFL) -> tuple[float, float]:
    """(dt s, omega_max rad/s) with dt * omega_max = cfl."""
    w = system.omega_max()
    if w <= 0:
        raise SimulationError("the linearised system has no stiffness (omega_max = 0): nothing sets a step")
    return cfl / w, w


def simulate(
    scene: Scene,
    t_end: float,
    *,
    saveat: SaveAt = SaveAt(),
    solver: Solver = Solver(),
    gradient: Gradient = Gradient(),
    checks: Checks = Checks(),
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
    q0: torch.Tensor | None = None,
    qdot0: torch.Tensor | None = None,
    compile: bool = False,
    backend: str = "auto",
) -> Trajectory:
    """Simulate ``scene`` from rest for ``t_end`` seconds.

    Args:
        t_end: duration (s); outputs at ``saveat``'s times (default 250 equally spaced from 0).
        saveat: output times and the frames each batch element's overlap is measured at
            (:class:`~metarobo.options.SaveAt`).
        solver: integrator, step (s) or cfl, tolerances (:class:`~metarobo.options.Solver`; default
            velocity Verlet at dt = 0.5 / omega_max).
        gradient: how gradients are taken (:class:`~metarobo.options.Gradient`: the discrete
            solution's by the native adjoint or autograd, checkpointed autograd, continuous adjoint).
        checks: energy books and the physical checks the run must pass
            (:class:`~metarobo.options.Checks`: energy balance, contact barrier, block overlap in mm).
        compile: run through ``torch.compile`` (fixed-step solvers: several steps per compiled
            graph; others: the force evaluation). Several times faster per step after a one-off
            compile per shape and grad mode (tens of seconds to minutes, cached on disk by torch);
            worth it for long runs, sweeps and optimisation loops.
        backend: ``"auto"`` (default) runs ``verlet`` as one native operator with its discrete
            adjoint (:mod:`metarobo.native.verlet`) where it covers the scene (CPU; effects with a
            native implementation, each once; clamps, drives, struts; with the energy books only when
            no gradient is recorded and there is no world): the same trajectory, energies and
            gradients to rounding, no compilation, memory for the output states only; elsewhere the
            torch path, and ``diagnostics["backend_fallback"]`` says why. ``"native"`` raises
            :class:`~metarobo.errors.BackendError` naming the effect or option the native backend
            lacks instead of falling back; ``"torch"`` always runs the torch path (``compile``
            applies only there). ``diagnostics["backend"]`` says which ran.
        q0, qdot0: optional initial full DOFs (n, 3) or (B, n, 3) (mm, rad and rates); only the
            free DOFs are taken (driven, clamped and strut-driven DOFs follow their constraints).
    """
    if not t_end > 0:
        raise ValueError(f"t_end must be positive, got {t_end}")
    start = time.perf_counter()
    spec = solver.spec
    system = System(scene, dtype=dtype, device=device)
    if compile and not spec.symplectic:
        system.compile()
    B = system.batch_size
    if saveat.t_out is None:
        t_out = torch.linspace(0.0, float(t_end), int(saveat.n_out), dtype=dtype, device=system.device)
    else:
        t_out = torch.as_tensor(saveat.t_out, dtype=dtype, device=system.device)
    omega = None
    dt = solver.dt
    if spec.symplectic or dt is not None:
        omega = system.omega_max()
        limit = spec.stable_cfl or 2.0
        if dt is None:
            dt = solver.cfl / omega
        elif dt * omega >= limit and not solver.allow_unstable:
            raise SimulationError(
                f"step dt = {dt:.3g} s is beyond {spec.name}'s stability limit: dt * omega_max = {dt * omega:.3g} >= {limit:g}"
                f" (omega_max = {omega:.4g} rad/s); use dt <= {limit / omega:.3g} s or an adaptive solver"
            )
        span = float((t_out[-1] - t_out[0]).detach())  # output times may carry a gradient (phase samples of a differentiable f)
        if not span / dt <= MAX_STEPS:
            raise SimulationError(
                f"{span:.4g} s in steps of dt = {dt:.3g} s would take {span / dt:.3g} steps (limit {MAX_STEPS:.0e}): the step is far"
                f" too small (dt_s, or cfl = dt * omega_max with omega_max = {omega:.4g} rad/s); the default cfl is {DEFAULT_CFL}"
            )
    nz = system.dofs.n_z
    z0 = torch.zeros(B, nz, dtype=dtype, device=system.device)
    p0 = torch.zeros_like(z0)
    nf, free = system.dofs.n_free, system.dofs.free_idx
    if q0 is not None:
        z0 = z0.clone()
        z0[:, :nf] = torch.as_tensor(q0, dtype=dtype, device=system.device).reshape(-1, system.n_blocks * 3)[:, free]
    if qdot0 is not None:
        p0 = p0.clone()
        p0[:, :nf] = system.dofs.m_free * torch.as_tensor(qdot0, dtype=dtype, device=system.device).reshape(-1, system.n_blocks * 3)[:, free]
    energy = checks.energy
    res = integrate(system, z0, p0, t_out, dataclasses.replace(solver, dt=dt), gradient, powers=energy, compile=compile, backend=backend)
    # full states (and energies) at every output time in one vectorised call over the times
    if energy:
        def at(t, z, p):
            ke, pe, ex = system.energies(t, z, p)
            return ex.q, ex.qd, ke, pe
    else:
        def at(t, z, p):
            ex = system.state_at(t, z, p)
            return ex.q, ex.qd
    outs = torch.func.vmap(at, out_dims=1)(t_out, res.z, res.p)
    q, qd = outs[0], outs[1]
    energies = {}
    if energy:
        energies = {
            "kinetic": outs[2],
            "stored": outs[3],
            "dissipated": res.dissipated.transpose(0, 1),
            "work": res.work.transpose(0, 1),
        }
    wall = time.perf_counter() - start
    diag = {
        "solver": spec.name,
        "adjoint": gradient.adjoint,
        "dtype": str(dtype).replace("torch.", ""),
        "batch_size": B,
        "dt_s": dt,
        "omega_max_rad_s": omega,
        **({"dt_taken_s": res.extra["dt_taken_s"]} if "dt_taken_s" in res.extra else {}),
        "backend": res.extra["backend"],
        "native": res.extra["backend"] == "native",
        **({"backend_fallback": res.extra["backend_fallback"]} if "backend_fallback" in res.extra else {}),
        "n_steps": res.n_steps,
        "n_force_evals": res.n_force_evals,
        "wall_s": wall,
    }
    max_energy_error = checks.max_energy_error
    diag.update(_energy_check(energies, system, max_energy_error))
    contact = next((t for t in system.terms if t.name == "contact"), None)
    if contact is not None:
        with torch.no_grad():
            a1, a2 = contact.angles(_KinView(q))
            worst = float((contact.m - torch.minimum(a1, a2)).max())
        diag["max_contact_violation_deg"] = max(0.0, math.degrees(worst))
    if max_energy_error is not None:  # first: a crushed run fails here, before the costlier overlap measure
        _check_physical(diag, max_energy_error)
    if saveat.overlap_frames is None:
        diag.update(overlap_diagnostics(scene.design, q, t_out))
    else:
        frames = saveat.overlap_frames.to(q.device).expand(q.shape[0], -1)
        own = torch.gather(q, 1, frames[..., None, None].expand(-1, -1, *q.shape[2:]))
        diag.update(overlap_diagnostics(scene.design, own, t_out.to(q.device)[frames]))
    if checks.max_overlap_mm is not None:
        check_overlap(diag, checks.max_overlap_mm, scene)
    return Trajectory(t=t_out, q=q, qdot=qd, energies=energies, diagnostics=diag, endeffector=scene.endeffector)


def backend_summary(diagnostics: dict) -> dict:
    """What result.json writers record about the backend of a run: ``backend`` (which ran) and, where
    ``backend="auto"`` fell back to the torch path, ``backend_fallback`` (why)."""
    return {k: diagnostics[k] for k in ("backend", "backend_fallback") if k in diagnostics}


def _energy_check(energies: dict[str, torch.Tensor], system: System, max_energy_error: float | None) -> dict:
    """Diagnostics of the energy balance: ``energy_balance_rel_error`` (when the books are kept),
    ``energy_balance_checked`` (whether :func:`_check_physical` holds the run to
    ``max_energy_error``) and ``energy_check``, one line saying which and why: "passed: ...",
    "not checked: ..." (no books, no limit, or a drive with velocity jumps, whose impulsive
    actuator work the books do not see)."""
    if not energies:
        return {"energy_balance_checked": False, "energy_check": "not checked: simulated without energy books (Checks(energy=False))"}
    err = energy_balance_error(energies)
    rough = sorted({type(sig).__name__ for sig in system.dofs.signals if not sig.smooth})
    if rough:
        why = f"not checked: the {', '.join(rough)} drive has velocity jumps, whose impulsive actuator work is not in the energy books"
    elif max_energy_error is None:
        why = f"not checked (no limit asked): relative error {err:.2e}"
    else:
        why = f"passed: relative error {err:.2e} within {max_energy_error:g}"
    return {"energy_balance_rel_error": err, "energy_balance_checked": not rough and max_energy_error is not None, "energy_check": why}


def _check_physical(diag: dict, max_energy_error: float) -> None:
    """Refuse to return a trajectory that broke energy conservation (or whose energy books
    overflowed) or interpenetrated."""
    err = diag.get("energy_balance_rel_error") if diag["energy_balance_checked"] else None
    if err is not None and not math.isfinite(err):
        raise overflow_error("the energy books (kinetic, stored and dissipated energy, actuator work)", diag["dtype"])
    if err is not None and err > max_energy_error:
        raise SimulationError(
            f"energy balance violated by {100 * err:.3g} % (limit {100 * max_energy_error:.3g} %) with solver"
            f" {diag['solver']} (dt = {diag['dt_s']}): the step is too large for the stiffening at large deformation"
            " (contact barrier, stretched hinges); lower cfl/dt or use an adaptive solver (dopri5)"
        )
    violation = diag.get("max_contact_violation_deg", 0.0)
    if violation > 0:
        raise SimulationError(
            f"blocks were pushed {violation:.3g} degrees past the contact barrier's minimum angle (interpenetration);"
            " lower cfl/dt, use an adaptive solver, or raise the contact stiffness"
        )


@dataclass
class _KinView:
    q: torch.Tensor


def energy_balance_error(energies: dict[str, torch.Tensor]) -> float:
    """max over time of |E_kin + E_stored + D - W - E_0| relative to the largest energy scale."""
    e = energies
    total = e["kinetic"] + e["stored"] + e["dissipated"] - e["work"]
    resid = (total - total[:, :1]).abs().amax(1)
    scale = torch.stack([e["kinetic"].abs().amax(1), e["stored"].abs().amax(1), e["work"].abs().amax(1), e["dissipated"].abs().amax(1)]).amax(0)
    return float((resid / scale.clamp_min(1e-300)).max().detach())
