"""Velocity-Verlet runs with a discrete adjoint as native operators (``csrc/verlet_adjoint.cpp``).

Autograd through the fixed-step loop records every step's intermediates and replays them through
the autograd engine: on the bench scene about 0.6 s for value and gradient, most of it graph and
dispatch overhead per 12-step chunk (docs/performance.md). Here the whole run is one native
operator, and so is its reverse sweep:

* forward: the Verlet steps of :func:`metarobo.solvers._verlet_steps` (same update, same forces), keeping
  only the states at the output times;
* backward: per output interval, the steps are recomputed from the interval's start state and swept
  in reverse. The forces are Q = -dE/dq, so the cotangent of a force evaluation is a Hessian-vector
  product of the energy over the DOFs and the parameters, computed exactly with forward-mode dual
  numbers through each effect's analytic energy gradient or force law (one header per effect in
  ``csrc/``, the same code as the forward run's). Memory: the output states and one interval's
  steps, not every step's graph.

The operator returns cotangents of its batch-last inputs (geometry, stiffness, masses, damping,
the prescribed displacements at every step time, the initial state and force), and autograd
carries them back to corners, stiffness, f and A along the graphs that made those inputs. The
gradients are those of the discrete solution, equal to autograd's to rounding
(tests/test_adjoint.py).

It runs where it covers the scene exactly (:func:`unsupported` says why not, in words naming the
effect or option): CPU, float32/float64, the ``verlet`` solver, effects that declare their native
parameters (``native_params``; each at most once), drive signals that evaluate on a vector of times;
with the energy books (dissipated energy and actuator work, trapezoidal rule as in the torch path)
only in runs that record no gradient and have no world (struts, gravity, floor). Floor friction and
damped struts need a scene without driven DOFs. ``METAROBO_FUSED=0`` turns it off
(:mod:`metarobo.native.build`).
"""

from __future__ import annotations

import torch

from metarobo.native import build, layout
from metarobo.signals import Sampled, StageStroke, _Periodic
from metarobo.solvers import solver_spec

__all__ = ["applies", "run", "unsupported"]

def _signal_ok(sig) -> bool:
    return isinstance(sig, (_Periodic, StageStroke)) or isinstance(sig, Sampled)


def unsupported(system, solver: str, powers: bool, needs_grad: bool = False) -> str | None:
    """Why :func:`run` does not cover this system and run, in words naming the effect or option
    (None: it does; builds the library on first use). The energy books (``powers``) are kept only in
    runs that record no gradient (``needs_grad`` False): the adjoint has no cotangents for them."""
    if not solver_spec(solver).native:
        return f"solver {solver!r} (the native backend runs velocity Verlet and its compositions: verlet, verlet4)"
    if system.device.type != "cpu":
        return f"device {system.device.type!r} (the native backend is CPU only)"
    if system.dtype not in (torch.float32, torch.float64):
        return f"dtype {system.dtype} (the native backend runs float32 and float64)"
    if system.hinge_term() is None:
        return "a scene without hinges (the native backend needs the hinges effect)"
    names = [t.name for t in system.terms]
    for term in system.terms:
        if not layout.has_native_params(term):
            return f"effect {term.name!r} has no native implementation (no native_params, no csrc header)"
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        return f"effect {twice[0]!r} is listed more than once"
    if powers and needs_grad:
        return "energy books with a gradient (the adjoint has no cotangents for them; energy=False runs natively)"
    dofs = system.dofs
    bad = [type(sig).__name__ for sig in dofs.signals if not _signal_ok(sig)]
    if bad:
        return f"drive signal {bad[0]} (the native backend evaluates periodic, stage-stroke and sampled signals)"
    if not build.enabled():
        return "the native backend is switched off (METAROBO_FUSED=0 or metarobo.native.build.set_enabled(False))"
    if not build.available():
        return f"the native library is unavailable ({build.failure()})"
    if powers and dofs.struts:
        return "energy books with struts (the world's effects keep none; energy=False runs natively)"
    # what the world needs (csrc/world.h): which slots the scene's effects declare
    world_slots = set(layout.names()["world"])
    for term in system.terms:
        declared = {k.split(".")[0] for k in term.native_params(system)}
        if powers and declared & world_slots:
            return f"energy books with effect {term.name!r} (the world's effects keep none; energy=False runs natively)"
        if dofs.p_idx.numel() and ("friction" in declared or (dofs.struts and "strut_damping" in declared)):
            return f"effect {term.name!r} reads block velocities the world does not have with driven DOFs (prescribed motion)"
    return None


def applies(system, solver: str, powers: bool, needs_grad: bool = False) -> bool:
    """Whether :func:`run` covers this system and run exactly (:func:`unsupported` is None)."""
    return unsupported(system, solver, powers, needs_grad) is None


def _native_rows(system) -> torch.Tensor:
    """The full-layout rows of the integrated coordinates: the free DOFs, then the strut rows."""
    dofs = system.dofs
    n3 = system.n_blocks * 3
    return torch.cat([dofs.free_idx.cpu(), torch.arange(n3, n3 + dofs.n_z - dofs.n_free)]).contiguous()


def _signal_values(sig, t: torch.Tensor, B: int) -> list[torch.Tensor]:
    """A drive's value, rate and acceleration at the times ``t`` (M,), each (M, B)."""
    values = sig.evaluate(t.unsqueeze(-1))
    return [x.expand(t.shape[0], B) for x in values]


def _prescribed(system, t: torch.Tensor, B: int, order: int = 1) -> list[torch.Tensor]:
    """The prescribed displacements (mm), and with ``order`` 3 also velocities (mm/s) and
    accelerations (mm/s^2), at the step times ``t`` (M,), each (M, n_prescribed, B)."""
    dofs = system.dofs
    M = t.shape[0]
    cols: list[list[torch.Tensor]] = [[] for _ in range(order)]
    for j, k in enumerate(dofs.p_sig):
        for c, x in zip(cols, _signal_values(dofs.signals[k], t, B)):
            c.append(x * dofs.p_coef[j])
    return [torch.stack(c, 1).contiguous() if c else t.new_zeros(M, 0, B) for c in cols]


class _NativeVerlet(torch.autograd.Function):
    """(z0, p0, f0 (nz, B), prescribed values, their rates (mm/s, rad/s; empty where no force reads the
    driven blocks' velocities), step sizes hs (K,), *parameters) -> states z, p at the
    output times (K+1, nz, B), the first diverged output (0-d int64, -1: none) and the energy books
    (K+1, 2, B; empty without them); the last two are not differentiable. The kernels read the step
    sizes and the composition's substep fractions from ``meta`` (float64); ``hs`` is there for its
    cotangent."""

    @staticmethod
    def forward(ctx, meta, z0, p0, f0, presc, presc_rate, hs, *tensors):
        steps, hs, stages, hinges, free_idx, p_idx, consts, bound, books, fixed = meta
        n = len(layout.names()["params"])
        params, moving = list(tensors[:n]), list(tensors[n:])
        rate = presc_rate if presc_rate.numel() else None
        zs, ps, fs, bad, dw = torch.ops.metarobo.verlet_run(z0, p0, f0, steps, hs, stages, presc, hinges, params, free_idx, p_idx,
                                                           *consts, bound, books, _world_list(fixed, moving), rate)
        ctx.meta, ctx.hs_dtype = meta, hs.dtype
        ctx.save_for_backward(zs, ps, fs, presc, presc_rate, *params, *moving)
        first_bad = torch.tensor(bad)
        ctx.mark_non_differentiable(first_bad, dw)
        return zs, ps, first_bad, dw

    @staticmethod
    def backward(ctx, gzs, gps, *_):
        zs, ps, fs, presc, presc_rate, *rest = ctx.saved_tensors
        n = len(layout.names()["params"])
        params, moving = rest[:n], rest[n:]
        steps, hs, stages, hinges, free_idx, p_idx, consts = ctx.meta[:7]
        gzs = torch.zeros_like(zs) if gzs is None else gzs.contiguous()
        gps = torch.zeros_like(ps) if gps is None else gps.contiguous()
        step_grads = ctx.needs_input_grad[6]
        rate = presc_rate if presc_rate.numel() else None
        grads = torch.ops.metarobo.verlet_adjoint(zs, ps, fs, gzs, gps, steps, hs, stages, presc, hinges, params, free_idx, p_idx, *consts,
                                                  _world_list(ctx.meta[9], moving), step_grads, rate)
        inputs = [*params, *moving]
        ghs = grads[-2].sum(-1).to(ctx.hs_dtype) if step_grads else None
        g_rate = grads[-1] if rate is not None else None
        return (None, *grads[:4], g_rate, ghs, *(g if x.numel() else None for g, x in zip(grads[4:-2], inputs)))


def _world_list(fixed, moving: list[torch.Tensor]) -> list[torch.Tensor]:
    """The operators' world list from its fixed part (the strut index) and its differentiable part
    (the other world slots, in the order of the C++ layout); [] without a world."""
    return [] if fixed is None else [fixed, *moving]


def run(system, z0: torch.Tensor, p0: torch.Tensor, t_out: torch.Tensor, steps: list[int], hs: torch.Tensor, bound: float,
        powers: bool = False, stages: tuple[float, ...] = (1.0,)):
    """Verlet from (z0, p0) (B, nz) at ``t_out[0]`` with ``steps[k]`` steps of ``hs[k]`` (s) in
    output interval k, each step the Verlet substeps ``c hs[k]`` for ``c`` in ``stages`` (a
    composition, :attr:`metarobo.solvers.SolverSpec.stages`; plain Verlet: (1,)). Returns the states z, p (n_out, B, nz) at the output times, differentiable
    by the native discrete adjoint (w.r.t. the step sizes ``hs`` and output times ``t_out`` too,
    when they carry a gradient: each step's dependence on its length and the prescribed values at
    the step times); the first output index whose state is non-finite or has a
    coordinate beyond +-``bound`` (mm, rad; -1: none; the run stops there, later outputs are NaN);
    and with ``powers`` the dissipated energy and actuator work (n_out, B) mJ, else None."""
    B = z0.shape[0]
    t = t_out
    s = len(stages)
    steps_t = torch.tensor(steps, dtype=torch.int64) * s  # substeps per output interval
    hs_d = hs.detach().to(torch.float64).cpu().contiguous()
    stages_t = torch.tensor(stages, dtype=torch.float64)
    k = torch.repeat_interleave(torch.arange(len(steps)), steps_t)
    first = torch.cumsum(steps_t, 0) - steps_t
    i = torch.arange(int(steps_t.sum())) - first[k]  # substep i of its interval: step i // s, stage i % s
    ends = torch.cumsum(stages_t, 0).to(t)  # each stage's end within its step, as a fraction of the step
    h_steps = hs[k].to(t) * stages_t.to(t)[i % s]
    t_steps = t[k] + ((i // s).to(t) + ends[i % s]) * hs[k].to(t)
    _, f0, _, pw0 = system.rhs(t_out[0], z0, p0, powers)
    # the driven blocks' velocities where a force reads the block velocities (relative damping)
    driven_rates = bool(system.dofs.p_idx.numel()) and system.need_velocities
    presc, *rates = _prescribed(system, t_steps, B, 3 if powers else 2 if driven_rates else 1)
    presc_rate = rates[0] if driven_rates else presc.new_zeros(0)
    books = []
    if powers:
        dofs = system.dofs
        m_p = dofs.mass_full.reshape(dofs.mass_full.shape[0], -1)[:, dofs.p_idx]
        books = [*rates, layout.batch_last(m_p, B), torch.stack([x.expand(B) for x in pw0]).contiguous()]
    inputs = layout.assemble(system, B)
    world = inputs.world
    if world:
        world[layout.names()["world"].index("strut_signals")] = _strut_signals(system, B, t_steps, t_steps - 0.5 * h_steps)
    fixed = world[0] if world else None
    meta = (steps_t, hs_d, stages_t, system.hinges.contiguous(), _native_rows(system), system.dofs.p_idx.contiguous(),
            (inputs.consts, bool(system.velocity_dependent)), float(bound), [b.detach() for b in books], fixed)
    zs, ps, bad, dw = _NativeVerlet.apply(meta, z0.T.contiguous(), p0.T.contiguous(), f0.T.contiguous(), presc, presc_rate, hs, *inputs.params,
                                          *world[1:])
    return zs.transpose(1, 2), ps.transpose(1, 2), int(bad), (dw[:, 0], dw[:, 1]) if powers else None


def _strut_signals(system, B: int, t_end: torch.Tensor, t_mid: torch.Tensor) -> torch.Tensor:
    """The struts' signal values at every step (steps, S, 3, B): s and its rate at the step's end, s at
    its middle (empty without struts)."""
    dofs = system.dofs
    if not dofs.struts:
        return system.corners.new_zeros(0)
    cols = []
    for k in dofs.s_sig:
        s, sd, _ = _signal_values(dofs.signals[k], t_end, B)
        cols.append(torch.stack([s, sd, _signal_values(dofs.signals[k], t_mid, B)[0]], 1))  # (M, 3, B)
    return torch.stack(cols, 1).contiguous()
