"""Velocity-Verlet runs with a hand-written discrete adjoint (``csrc/verlet_adjoint.cpp``).

Autograd through the fixed-step loop records every step's intermediates and replays them through
the autograd engine: on the bench scene about 0.6 s for value and gradient, most of it graph and
dispatch overhead per 12-step chunk (docs/performance.md). Here the whole run is one native
operator, and so is its reverse sweep:

* forward: the Verlet steps of :func:`metarobo.integrate._steps` (same update, same forces), keeping
  only the states at the output times;
* backward: per output interval, the steps are recomputed from the interval's start state and swept
  in reverse. The forces are Q = -dE/dq, so the cotangent of a force evaluation is a Hessian-vector
  product of the energy over the DOFs and the parameters, computed exactly with forward-mode dual
  numbers through the analytic gradient of each hinge's energy; contact and ground damping have
  closed forms. Memory: the output states and one interval's steps, not every step's graph.

The operator returns cotangents of its batch-last inputs (geometry, stiffness, masses, damping,
the prescribed displacements at every step time, the initial state and force), and autograd
carries them back to corners, stiffness, f and A along the graphs that made those inputs. The
gradients are those of the discrete solution, equal to autograd's to rounding
(tests/test_adjoint.py).

It runs where it covers the scene exactly: CPU, float32/float64, the ``verlet`` solver, effects
among hinges, contact and ground damping (each at most once), drive signals that evaluate on a
vector of times; with the energy books (dissipated energy and actuator work, trapezoidal rule as in
the torch path) only in runs that record no gradient. It also covers the walker's world
(``csrc/world.h``): struts (body-mounted actuators, pinned or free), gravity,
the floor and its friction, with and without a gradient (their reverse sweep is in ``world.h`` too),
not with the energy books. Friction and damped struts need a scene without driven DOFs. Elsewhere
autograd through the steps runs.
``METAROBO_FUSED=0`` turns it off with the other native kernels (:mod:`metarobo.fused`).
"""

from __future__ import annotations

import torch

from metarobo import fused
from metarobo.effects.contact import ContactTerm
from metarobo.effects.floor import FloorFrictionTerm, FloorTerm
from metarobo.effects.gravity import GravityTerm
from metarobo.effects.ground_damping import GroundDampingTerm
from metarobo.effects.hinges import HingeTerm
from metarobo.signals import Sampled, StageStroke, _Periodic

__all__ = ["applies", "run"]

_SUPPORTED = (HingeTerm, ContactTerm, GroundDampingTerm)
#: the world effects of forward runs without gradient or books (csrc/world.h)
_WORLD = (GravityTerm, FloorTerm, FloorFrictionTerm)


def _signal_ok(sig) -> bool:
    return isinstance(sig, (_Periodic, StageStroke)) or (isinstance(sig, Sampled) and sig.positions_mm.dim() == 1)


def applies(system, solver: str, powers: bool, needs_grad: bool = False) -> bool:
    """Whether :func:`run` covers this system and run exactly (builds the library on first use).
    The energy books (``powers``) are kept only in runs that record no gradient (``needs_grad``
    False): the adjoint has no cotangents for them."""
    if solver != "verlet" or (powers and needs_grad) or system.device.type != "cpu" or system.dtype not in (torch.float32, torch.float64):
        return False
    if system.hinge_term() is None:
        return False
    kinds = [type(t) for t in system.terms]
    world = bool(system.dofs.struts) or any(k in _WORLD for k in kinds)
    if (powers and world) or any(k not in _SUPPORTED + _WORLD for k in kinds) or len(set(kinds)) != len(kinds):
        return False
    velocities = FloorFrictionTerm in kinds or (system.dofs.struts and GroundDampingTerm in kinds)
    if velocities and system.dofs.p_idx.numel():
        return False
    if not all(_signal_ok(sig) for sig in system.dofs.signals):
        return False
    return fused.enabled_and_available()


def _term(system, kind):
    return next((t for t in system.terms if isinstance(t, kind)), None)


def _parameters(system, B: int) -> list[torch.Tensor]:
    """The operator's 12 batch-last parameter tensors (differentiable functions of the system's).
    Strut coordinates (rows after the free ones) get no direct damping and their masses at rest
    (the angle's time-varying mass is the world's, ``csrc/world.h``)."""
    dofs = system.dofs
    nz, nf = dofs.n_z, dofs.n_free
    empty = system.corners.new_zeros(0)
    contact, damping = _term(system, ContactTerm), _term(system, GroundDampingTerm)
    cz = None
    if damping:
        cz = damping.c.reshape(damping.c.shape[0], -1)[:, dofs.free_idx]
        cz = torch.cat([cz, cz.new_zeros(cz.shape[0], nz - nf)], -1)
    m = dofs.mass_z(dofs.signal_values(system.corners.new_zeros(()), 1)) if dofs.struts else dofs.m_free
    return [
        *system.hinge_term().batch_last(system, B),
        *(contact.batch_last(B) if contact else (empty, empty, empty)),
        fused.batch_last(cz, B, nz) if damping else empty,
        fused.batch_last(m[:, :nz], B, nz),
    ]


def _native_rows(system) -> torch.Tensor:
    """The full-layout rows of the integrated coordinates: the free DOFs, then the strut rows."""
    dofs = system.dofs
    n3 = system.n_blocks * 3
    return torch.cat([dofs.free_idx.cpu(), torch.arange(n3, n3 + dofs.n_z - dofs.n_free)]).contiguous()


def _signal_values(sig, t: torch.Tensor, B: int) -> list[torch.Tensor]:
    """A drive's value, rate and acceleration at the times ``t`` (M,), each (M, B)."""
    values = [x.unsqueeze(-1) for x in sig.evaluate(t)] if isinstance(sig, Sampled) else sig.evaluate(t.unsqueeze(-1))
    return [x.expand(t.shape[0], B) for x in values]


def _world(system, B: int, t_end: torch.Tensor, t_mid: torch.Tensor) -> list[torch.Tensor]:
    """The forward run's world tensors (``csrc/world.h``), or [] when the scene has none of its effects."""
    dofs = system.dofs
    gravity, floor, friction = (_term(system, k) for k in _WORLD)
    if not (dofs.struts or gravity or floor):
        return []
    empty = system.corners.new_zeros(0)
    sidx, sprm, sdamp, ssig = torch.zeros(0, 4, dtype=torch.int64), empty, empty, empty
    if dofs.struts:
        sidx, sprm = dofs.strut_batch_last(B)
        damping = _term(system, GroundDampingTerm)
        if damping:
            c = torch.stack([damping.c[:, dofs.s_a, 0], damping.c[:, dofs.s_a, 1], damping.c[:, dofs.s_b, 0], damping.c[:, dofs.s_b, 1]], -1)
            sdamp = fused.batch_last(c, B, *c.shape[1:])
        cols = []
        for k in dofs.s_sig:
            s, sd, _ = _signal_values(dofs.signals[k], t_end, B)
            cols.append(torch.stack([s, sd, _signal_values(dofs.signals[k], t_mid, B)[0]], 1))  # (M, 3, B)
        ssig = torch.stack(cols, 1).contiguous()
    floor = floor or (friction.floor if friction else None)
    consts = torch.tensor([floor.delta if floor else 1.0, friction.vs2 if friction else 1.0, float(friction is not None)], dtype=torch.float64)
    return [sidx, sprm, sdamp, ssig, gravity.batch_last(B) if gravity else empty, floor.batch_last(B, friction) if floor else empty, consts]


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
    """(z0, p0, f0 (nz, B), prescribed values, step sizes hs (K,), *parameters) -> states z, p at the
    output times (K+1, nz, B), the first diverged output (0-d int64, -1: none) and the energy books
    (K+1, 2, B; empty without them); the last two are not differentiable. The kernels read the step
    sizes from ``meta`` (float64); ``hs`` is there for its cotangent."""

    @staticmethod
    def forward(ctx, meta, z0, p0, f0, presc, hs, *tensors):
        steps, hs, hinges, free_idx, p_idx, consts, bound, books, fixed = meta
        params, moving = list(tensors[:_N_PARAMS]), list(tensors[_N_PARAMS:])
        zs, ps, fs, bad, dw = torch.ops.metarobo.verlet_run(z0, p0, f0, steps, hs, presc, hinges, params, free_idx, p_idx,
                                                           *consts, bound, books, _world_list(fixed, moving))
        ctx.meta, ctx.hs_dtype = meta, hs.dtype
        ctx.save_for_backward(zs, ps, fs, presc, *params, *moving)
        first_bad = torch.tensor(bad)
        ctx.mark_non_differentiable(first_bad, dw)
        return zs, ps, first_bad, dw

    @staticmethod
    def backward(ctx, gzs, gps, *_):
        zs, ps, fs, presc, *rest = ctx.saved_tensors
        params, moving = rest[:_N_PARAMS], rest[_N_PARAMS:]
        steps, hs, hinges, free_idx, p_idx, consts = ctx.meta[:6]
        gzs = torch.zeros_like(zs) if gzs is None else gzs.contiguous()
        gps = torch.zeros_like(ps) if gps is None else gps.contiguous()
        step_grads = ctx.needs_input_grad[5]
        grads = torch.ops.metarobo.verlet_adjoint(zs, ps, fs, gzs, gps, steps, hs, presc, hinges, params, free_idx, p_idx, *consts,
                                                  _world_list(ctx.meta[8], moving), step_grads)
        inputs = [*params, *moving]
        ghs = grads[-1].sum(-1).to(ctx.hs_dtype) if step_grads else None
        return (None, *grads[:4], ghs, *(g if x.numel() else None for g, x in zip(grads[4:-1], inputs)))


#: the operators' parameter tensors (csrc/verlet_adjoint.cpp, kParams)
_N_PARAMS = 12


def _world_list(fixed, moving: list[torch.Tensor]) -> list[torch.Tensor]:
    """The operators' world list from its fixed part (strut index, constants) and its differentiable
    part (strut parameters, strut damping, strut signals, gravity weight, floor); [] without a world."""
    if fixed is None:
        return []
    sidx, consts = fixed
    return [sidx, *moving, consts]


def run(system, z0: torch.Tensor, p0: torch.Tensor, t_out: torch.Tensor, steps: list[int], hs: torch.Tensor, bound: float,
        powers: bool = False):
    """Verlet from (z0, p0) (B, nz) at ``t_out[0]`` with ``steps[k]`` steps of ``hs[k]`` (s) in
    output interval k. Returns the states z, p (n_out, B, nz) at the output times, differentiable
    by the native discrete adjoint (w.r.t. the step sizes ``hs`` and output times ``t_out`` too,
    when they carry a gradient: each step's dependence on its length and the prescribed values at
    the step times); the first output index whose state is non-finite or has a
    coordinate beyond +-``bound`` (mm, rad; -1: none; the run stops there, later outputs are NaN);
    and with ``powers`` the dissipated energy and actuator work (n_out, B) mJ, else None."""
    B = z0.shape[0]
    t = t_out
    steps_t = torch.tensor(steps, dtype=torch.int64)
    hs_d = hs.detach().to(torch.float64).cpu().contiguous()
    k = torch.repeat_interleave(torch.arange(len(steps)), steps_t)
    first = torch.cumsum(steps_t, 0) - steps_t
    i = (torch.arange(int(steps_t.sum())) - first[k] + 1).to(t)
    h_steps = hs[k].to(t)
    t_steps = t[k] + i * h_steps
    _, f0, _, pw0 = system.rhs(t_out[0], z0, p0, powers)
    presc, *rates = _prescribed(system, t_steps, B, 3 if powers else 1)
    books = []
    if powers:
        dofs = system.dofs
        m_p = dofs.mass_full.reshape(dofs.mass_full.shape[0], -1)[:, dofs.p_idx]
        books = [*rates, fused.batch_last(m_p, B, dofs.p_idx.numel()), torch.stack([x.expand(B) for x in pw0]).contiguous()]
    contact = _term(system, ContactTerm)
    consts = (contact.c, contact.c - contact.m, contact.x_min) if contact else (0.0, 1.0, -1.0)
    world = _world(system, B, t_steps, t_steps - 0.5 * h_steps)
    fixed = (world[0], world[6]) if world else None
    meta = (steps_t, hs_d, system.hinges.contiguous(), _native_rows(system), system.dofs.p_idx.contiguous(),
            (*consts, bool(system.velocity_dependent)), float(bound), [b.detach() for b in books], fixed)
    zs, ps, bad, dw = _NativeVerlet.apply(meta, z0.T.contiguous(), p0.T.contiguous(), f0.T.contiguous(), presc, hs, *_parameters(system, B),
                                          *world[1:6])
    return zs.transpose(1, 2), ps.transpose(1, 2), int(bad), (dw[:, 0], dw[:, 1]) if powers else None
