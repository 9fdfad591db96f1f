"""Time integrators behind one interface.

State: integrated coordinates z (B, n_z), canonical momenta p = m_z(t) zdot, and two energy
accumulators (dissipated energy D and actuator work W, mJ). The solvers come from the registry
:data:`metarobo.solvers.SOLVERS`: the symplectic fixed-step schemes (``verlet``, ``euler``) run
their registered steps here (or, for Verlet, as one native operator), every other one is a
torchdiffeq method, adaptive or fixed step, with ``odeint`` or the continuous adjoint
``odeint_adjoint``.

Gradients (:class:`metarobo.options.Gradient`): ``verlet``/``euler`` by autograd through the steps
(exact gradients of the discrete solution; optional checkpointing per run of at most 16 steps bounds
memory) or Verlet's native discrete adjoint; torchdiffeq methods by autograd (exact for the discrete
solver) or the continuous adjoint (exact as tolerances go to zero).
"""

from __future__ import annotations

import contextlib
import gc
import math
from dataclasses import dataclass, field

import torch
from torch.utils.checkpoint import checkpoint as torch_checkpoint

from metarobo.errors import BackendError, SimulationError, overflow_error
from metarobo.native import verlet as native_verlet
from metarobo.options import Gradient, Solver
from metarobo.solvers import SolverSpec, carried_force, linear_rate

__all__ = ["IntegrationResult", "integrate"]


@dataclass
class IntegrationResult:
    """States at the output times: z, p (n_out, B, n_z); D, W (n_out, B)."""

    z: torch.Tensor
    p: torch.Tensor
    dissipated: torch.Tensor
    work: torch.Tensor
    n_steps: int
    n_force_evals: int
    extra: dict = field(default_factory=dict)


#: |coordinate| (mm or rad) beyond which a run counts as diverged: no physical motion of a
#: millimetre-scale metamaterial comes near it, an unstable integration reaches it within a few steps
DIVERGENCE_BOUND = 1e6


#: output intervals between divergence checks of the fixed-step loop (each check syncs with the
#: device); a failed check looks back for the first bad output, so the error names its time
CHECK_EVERY = 16


def _check_finite(system, zs: list[torch.Tensor] | torch.Tensor, ps: list[torch.Tensor] | torch.Tensor, t_host: list[float],
                  first: int) -> None:
    """Raise :class:`SimulationError` naming the first output ``k >= first`` whose state is
    non-finite or beyond ``DIVERGENCE_BOUND``; ``zs[k]``/``ps[k]`` (lists of (B, n_z), or stacked
    tensors) are the states at ``t_host[k]``."""
    Z, P = (torch.stack(x[first:]).detach() if isinstance(x, list) else x[first:].detach() for x in (zs, ps))
    if Z.numel() == 0 or (-DIVERGENCE_BOUND < float(Z.min()) and float(Z.max()) < DIVERGENCE_BOUND
                          and bool(torch.isfinite(P.min() + P.max()))):
        return  # reductions without temporaries (a NaN propagates through min and max); the search only on failure
    good = torch.isfinite(Z) & torch.isfinite(P) & (Z.abs() < DIVERGENCE_BOUND)  # (n, B, n_z)
    ok = good.all(-1)
    if bool(ok.all()):
        return
    k = int((~ok).any(-1).nonzero()[0])
    bad_b = int((~ok[k]).nonzero()[0])
    j = int((~good[k, bad_b]).nonzero()[0])
    block, coord = system.dofs.block_of_z(j)
    where = f"t = {t_host[k + first]:.6g} s (batch element {bad_b}, block {block}, {coord})"
    if Z.dtype == torch.float32 and bool(torch.isinf(Z[k]).any() or torch.isinf(P[k]).any()):
        raise overflow_error(f"the state at {where}", "float32")
    raise SimulationError(
        f"non-finite or diverging state at {where};"
        " likely cause: a step too large for the stiffest mode (lower dt or use an adaptive solver),"
        " an inverted block or contact violation at large rotations, or unbounded resonant growth"
    )


#: most fixed steps traced into one compiled graph (longer graphs compile for minutes; fewer pay
#: the graph's call overhead more often)
UNROLL = 16
#: chunk sizes are multiples of this: an optimisation that moves f (and with it the steps per
#: output interval) then meets a few graph sizes instead of every size from 1 to UNROLL (each new
#: size is a compile of minutes on a CPU), for at most QUANTUM - 1 extra steps per chunk
CHUNK_QUANTUM = 2


def chunk_plan(min_steps: int) -> tuple[int, int]:
    """(number of chunks, steps per chunk) for an output interval that needs at least
    ``min_steps`` steps: equal chunks of at most ``UNROLL`` steps, each a multiple of
    ``CHUNK_QUANTUM`` (or a single step)."""
    n_chunks = -(-min_steps // UNROLL)
    per = -(-min_steps // n_chunks)
    return n_chunks, (per if per == 1 else CHUNK_QUANTUM * -(-per // CHUNK_QUANTUM))


_compiled_steps: dict[tuple[str, bool, bool], object] = {}


def compiled_steps(spec: SolverSpec, device_type: str = "cpu", powers: bool = False):
    """The steps of the symplectic solver ``spec`` (:attr:`~metarobo.solvers.SolverSpec.steps`) under
    ``torch.compile`` (built on first use; one graph per batch size, dtype,
    grad mode and number of steps; the first call of each pays the compile). On the CPU the graph
    wrapper is generated as C++ (inductor's ``cpp_wrapper``): the Python wrapper's ~200 buffer
    allocations per call cost more than the kernel itself (bench scene, one thread: forward
    0.27 -> 0.16 s, value and gradient 1.2 -> 0.9 s, measured beside another job). Graphs without
    the energy books (``powers`` False: benchmarks, optimisation, sweeps) also take their
    intermediates from one planned pool per call (``memory_planning``) instead of ~40
    allocations per step (forward median 0.15-0.19 -> 0.11-0.15 s in three interleaved pairs of
    30 runs); with the books, inductor's memory planner overflows Python's recursion limit
    (torch 2.13), so those keep the default allocation. Other devices keep the defaults (not
    measured here: no GPU)."""
    cpu = device_type == "cpu"
    key = (spec.name, cpu, powers and cpu)
    if key not in _compiled_steps:
        import torch._dynamo

        torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit, 64)
        options = {"cpp_wrapper": True, "memory_planning": not powers} if cpu else None
        _compiled_steps[key] = torch.compile(spec.steps, dynamic=False, options=options)
    return _compiled_steps[key]


@contextlib.contextmanager
def _gc_paused():
    """Pause Python's cyclic garbage collector (restored on exit). The step loop makes only
    acyclic, refcount-freed objects, but enough of them to trigger collections that scan every
    object torch has loaded: about 9 % of a compiled forward run of the bench scene."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _schedule(t_host: list[float], t_out: torch.Tensor, dt_target: float) -> tuple[list[tuple[int, int]], torch.Tensor]:
    """:func:`chunk_plan` of every output interval and its step size (s), (n_out - 1,). The step
    counts are fixed by the plan; the step sizes ``(t_{k+1} - t_k) / m_k`` are differentiable
    functions of ``t_out`` (output times that depend on a drive frequency, as the phase sample times
    ``k / (n f)`` do, stretch every step, and the gradient sees it)."""
    plans = [chunk_plan(max(1, math.ceil((t_host[k + 1] - t_host[k]) / dt_target * (1 - 1e-9)))) for k in range(len(t_host) - 1)]
    m_all = torch.tensor([n * size for n, size in plans], dtype=t_out.dtype, device=t_out.device)
    return plans, (t_out[1:] - t_out[:-1]) / m_all


def _fixed_step(system, z0, p0, t_out, dt_target, spec: SolverSpec, powers, checkpoint, compile=False):
    """Symplectic fixed-step loop; dt divides each output interval evenly (within 1e-9), in
    :func:`chunk_plan`'s chunks."""
    with _gc_paused():
        return _fixed_step_loop(system, z0, p0, t_out, dt_target, spec, powers, checkpoint, compile)


def _native_verlet(system, z0, p0, t_out, dt_target, powers, spec: SolverSpec):
    """Verlet or one of its compositions (``spec.stages``) as one native operator
    (:func:`metarobo.native.verlet.run`), with the same steps per output interval as :func:`_fixed_step`."""
    t_host = t_out.detach().cpu().tolist()
    plans, hs = _schedule(t_host, t_out, dt_target)
    steps = [n * size for n, size in plans]
    zs, ps, bad, books = native_verlet.run(system, z0, p0, t_out, steps, hs, DIVERGENCE_BOUND, powers, spec.stages)
    if bad >= 0:
        _check_finite(system, zs, ps, t_host, bad)
    D, W = books if books is not None else (zs.new_zeros(zs.shape[:2]),) * 2
    n_steps = sum(steps)
    return IntegrationResult(zs, ps, D, W, n_steps, n_steps * len(spec.stages) + 1,
                             extra={"dt_taken_s": float(hs.detach().max()), "backend": "native"})


def _fixed_step_loop(system, z0, p0, t_out, dt_target, spec: SolverSpec, powers, checkpoint, compile):
    step_fn = compiled_steps(spec, z0.device.type, powers) if compile else spec.steps
    B = z0.shape[0]
    z, p = z0, p0
    D, W = z0.new_zeros(B), z0.new_zeros(B)
    zs, ps, Ds, Ws = [z], [p], [D], [W]
    n_steps = evals = 0
    t_host = t_out.detach().cpu().tolist()
    m_const = None if system.dofs.struts else system.dofs.mass_z(None)  # masses only vary with struts
    f = pw = None
    checked = 0
    if spec.start_force:
        _, f, _, pw = system.rhs(t_out[0], z, p, powers)
        f = carried_force(system, spec, f, p)
        evals += 1
    # the plan, step sizes and chunk start times of every interval, made in a few tensor ops
    plans, hs = _schedule(t_host, t_out, dt_target)
    width = max(n for n, _ in plans)
    sizes = torch.tensor([size for _, size in plans], dtype=z0.dtype, device=z0.device)
    starts = t_out[:-1].unsqueeze(1) + torch.arange(width, dtype=z0.dtype, device=z0.device) * (sizes * hs).unsqueeze(1)
    hs_list, starts_list = list(hs.unbind()), [list(row.unbind()) for row in starts]
    for k, (n_chunks, size) in enumerate(plans):
        h = hs_list[k]
        for c in range(n_chunks):
            args = (system, m_const, z, p, D, W, f, pw, starts_list[k][c], h, size, powers)
            if checkpoint and torch.is_grad_enabled():
                z, p, D, W, f, pw = torch_checkpoint(step_fn, *args, use_reentrant=False)
            else:
                z, p, D, W, f, pw = step_fn(*args)
        m_steps = n_chunks * size
        n_steps += m_steps
        evals += m_steps * max(1, len(spec.stages))
        zs.append(z)
        ps.append(p)
        Ds.append(D)
        Ws.append(W)
        if (k + 1) % CHECK_EVERY == 0 or k == len(t_host) - 2:
            _check_finite(system, zs, ps, t_host, checked)
            checked = len(zs)
    return IntegrationResult(torch.stack(zs), torch.stack(ps), torch.stack(Ds), torch.stack(Ws), n_steps, evals,
                             extra={"dt_taken_s": float(hs.detach().max())})


class _ODEFunc(torch.nn.Module):
    def __init__(self, system, nz: int, powers: bool):
        super().__init__()
        self.system, self.nz, self.powers = system, nz, powers
        self.n_evals = 0

    def forward(self, t, y):
        self.n_evals += 1
        nz = self.nz
        z, p = y[:, :nz], y[:, nz : 2 * nz]
        zd, pdot, _, pw = self.system.rhs(t, z, p, self.powers)
        parts = [zd, pdot]
        if self.powers:
            parts += [pw[0].unsqueeze(-1), pw[1].unsqueeze(-1)]
        return torch.cat(parts, dim=-1)


def _with_tensors(slots, leaves, fn):
    """Run ``fn`` with every slot's tensor replaced by its independent leaf, then restore."""
    for group, leaf in zip(slots, leaves):
        for obj, name, _ in group:
            setattr(obj, name, leaf)
    try:
        return fn()
    finally:
        for group in slots:
            for obj, name, original in group:
                setattr(obj, name, original)


class _AdjointSolve(torch.autograd.Function):
    """Continuous adjoint with the scene's derived tensors (l0, masses, damping, ...) as independent
    inputs: torchdiffeq takes the partial derivative with respect to each adjoint parameter, which is
    only right when no parameter is computed from another; here each derived tensor gets its direct
    partial and autograd then carries it back along its own graph to corners, stiffness, f and A."""

    @staticmethod
    def forward(ctx, slots, solve, *params):
        with torch.enable_grad():
            leaves = [p.detach().requires_grad_(True) for p in params]
            y = _with_tensors(slots, leaves, lambda: solve(leaves))
        ctx.y, ctx.leaves, ctx.slots = y, leaves, slots
        return y.detach()

    @staticmethod
    def backward(ctx, grad_y):
        # the adjoint re-evaluates the dynamics: it must see the same independent leaves
        with torch.enable_grad():
            grads = _with_tensors(ctx.slots, ctx.leaves, lambda: torch.autograd.grad(ctx.y, ctx.leaves, grad_y, allow_unused=True))
        return (None, None, *grads)


def _torchdiffeq(system, z0, p0, t_out, solver: Solver, adjoint: bool, powers):
    import torchdiffeq

    spec = solver.spec
    method = spec.method
    nz = z0.shape[1]
    func = _ODEFunc(system, nz, powers)
    parts = [z0, p0] + ([z0.new_zeros(z0.shape[0], 2)] if powers else [])
    y0 = torch.cat(parts, dim=-1)
    opts = dict(solver.options or {})
    if solver.dt is not None and spec.fixed_step:
        opts.setdefault("step_size", solver.dt)
    kwargs = dict(rtol=solver.rtol, atol=solver.atol, method=method, options=opts)
    if adjoint:
        # the backward solve's step control watches the state adjoints only, not the parameter
        # integrals (torchdiffeq's seminorm; Kidger et al. 2021): the same gradients in fewer steps
        adjoint_opts = {"norm": "seminorm"}
        slots = system.grad_slots()
        solve = lambda leaves: torchdiffeq.odeint_adjoint(func, y0, t_out, adjoint_params=tuple(leaves), adjoint_options=adjoint_opts, **kwargs)
        y = _AdjointSolve.apply(slots, solve, *[group[0][2] for group in slots])
    else:
        y = torchdiffeq.odeint(func, y0, t_out, **kwargs)
    z, p = y[..., :nz], y[..., nz : 2 * nz]
    zero = torch.zeros_like(y[..., 0])
    D = y[..., 2 * nz] if powers else zero
    W = y[..., 2 * nz + 1] if powers else zero
    _check_finite(system, list(z), list(p), t_out.detach().cpu().tolist(), 0)
    return IntegrationResult(z, p, D, W, n_steps=-1, n_force_evals=func.n_evals)


#: the backends :func:`integrate` (and :func:`metarobo.simulate.simulate`) accept
BACKENDS = ("auto", "native", "torch")


def native_unsupported(system, solver: str, powers: bool, needs_grad: bool, gradient: Gradient = Gradient()) -> str | None:
    """Why the native backend does not run this system and run, naming the effect or option (None:
    it does)."""
    if gradient.adjoint:
        return "Gradient('adjoint') (the continuous adjoint of a torchdiffeq method)"
    if gradient.checkpoint:
        return "Gradient('checkpoint') (asks for autograd through the torch steps)"
    return native_verlet.unsupported(system, solver, powers, needs_grad)


def integrate(system, z0, p0, t_out, solver: Solver = Solver(), gradient: Gradient = Gradient(), powers=True, compile=False,
              backend="auto") -> IntegrationResult:
    """Integrate from (z0, p0) at t_out[0] and return the states at every time in ``t_out`` (s) with
    ``solver`` (its ``dt`` s set for the symplectic ones: :func:`metarobo.simulate.simulate` sets it
    from ``cfl``) and ``gradient``'s mode.
    ``compile``: run the fixed-step solvers' steps through ``torch.compile`` (:func:`compiled_steps`).
    ``backend``: ``"native"`` runs Verlet as one native operator with its discrete adjoint
    (:mod:`metarobo.native.verlet`) and raises :class:`~metarobo.errors.BackendError` naming what it
    lacks; ``"torch"`` the torch steps (or torchdiffeq); ``"auto"`` the native run where it covers the
    scene, else the torch path, with the reason in ``extra["backend_fallback"]``. ``extra["backend"]``
    says which ran."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if t_out.dim() != 1 or t_out.numel() < 2:
        raise ValueError("t_out must be a 1-D tensor of at least two output times")
    if not bool((torch.diff(t_out) > 0).all()):
        raise ValueError("output times must be strictly increasing")
    spec, dt = solver.spec, solver.dt
    if spec.symplectic:
        if gradient.adjoint:
            raise ValueError(f"solver {spec.name!r} differentiates by autograd through the steps; Gradient('adjoint') needs a torchdiffeq method")
        if dt is None:
            raise ValueError(f"solver {spec.name!r} needs a step dt")
        if len(spec.stages) > 1:
            linear_rate(system)  # a composition refuses, naming it, an effect its symmetric substep cannot take
    reason = None
    if backend != "torch":
        needs_grad = torch.is_grad_enabled() and (z0.requires_grad or p0.requires_grad or t_out.requires_grad or bool(system.grad_slots()))
        reason = native_unsupported(system, spec.name, powers, needs_grad, gradient)
        if reason is None:
            return _native_verlet(system, z0, p0, t_out, float(dt), powers, spec)
        if backend == "native":
            raise BackendError(f"backend='native' cannot run this simulation: {reason}; use backend='auto' or 'torch'")
    if spec.symplectic:
        res = _fixed_step(system, z0, p0, t_out, float(dt), spec, powers, gradient.checkpoint, compile)
    else:
        res = _torchdiffeq(system, z0, p0, t_out, solver, gradient.adjoint, powers)
    res.extra["backend"] = "torch"
    if reason is not None:
        res.extra["backend_fallback"] = reason
    return res
