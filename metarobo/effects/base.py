"""Effect interface: a scene lists effects; each binds to a compiled system as a Term that adds its
generalised forces (and, if conservative, its energy). Only listed effects are ever evaluated."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import torch

from metarobo.kinematics import Kinematics, cross2

if TYPE_CHECKING:  # pragma: no cover
    from metarobo.system import System

__all__ = ["Effect", "Term", "add_pair_forces", "as_param"]


class Effect:
    """Description of one physical effect (parameters only, no state)."""

    name: ClassVar[str] = "effect"

    def bind(self, system: System) -> Term:
        raise NotImplementedError

    def config(self) -> dict:
        """Plain-data description (for saving scenes)."""
        return {"type": self.name, **{k: v for k, v in vars(self).items() if not k.startswith("_")}}


class Term:
    """An effect bound to a system: tensors precomputed, ready for every force evaluation."""

    name: str = "term"
    #: True for forces that dissipate energy (their power is accumulated as dissipated energy)
    dissipative: bool = False
    #: True if :meth:`force` needs corner velocities in the kinematics
    needs_velocities: bool = False

    def force(self, kin: Kinematics, out: torch.Tensor) -> None:
        """Add generalised forces (N, N, N*mm) into ``out`` of shape (B, n, 3)."""
        raise NotImplementedError

    def energy(self, kin: Kinematics) -> torch.Tensor | None:
        """Stored energy (N*mm = mJ) per batch element, or None for non-conservative terms."""
        return None

    def stiffening_omega(self) -> float:
        """Upper bound (rad/s) of the angular frequency the term adds to the system once engaged, for
        terms slack at rest (penalty contact), which the linearisation of
        :meth:`~metarobo.system.System.omega_max` cannot see; 0 for the others."""
        return 0.0

    def native_params(self, system: System) -> dict[str, torch.Tensor | float]:
        """The term's parameters for the native backend (:mod:`metarobo.native`), by slot name of the
        C++ layout (the slots its ``csrc`` header declares, registered in ``csrc/effects.h``): batch-first tensors (1 or B, *shape), ``"slot.row"`` for a row
        of a stacked slot, floats for constants. Implementing it is what makes a term native: a term
        without it runs on the torch backend (``backend="auto"`` falls back and says so). Its physics
        lives in its own header ``csrc/<name>.h``; docs/architecture.md, "Adding an effect"."""
        raise NotImplementedError


def as_param(value, system: System, n_items: int, what: str, positive: bool = True) -> torch.Tensor:
    """Broadcastable parameter of shape (1 or B, n_items): accepts a scalar, a per-item 1-D tensor
    of length ``n_items``, or a per-design tensor of shape (B, 1) / (B, n_items)."""
    t = torch.as_tensor(value, dtype=system.dtype, device=system.device)
    if t.dim() == 0:
        t = t.reshape(1, 1)
    elif t.dim() == 1:
        if t.shape[0] != n_items:
            raise ValueError(f"{what}: a 1-D value must have one entry per item ({n_items}), got {t.shape[0]}")
        t = t.unsqueeze(0)
    elif t.dim() != 2 or t.shape[1] not in (1, n_items):
        raise ValueError(f"{what}: expected a scalar, ({n_items},), (B, 1) or (B, {n_items}) tensor, got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{what} must be finite")
    if positive and not bool((t > 0).all()):
        raise ValueError(f"{what} must be positive, got min {float(t.min()):.4g}")
    if not positive and not bool((t >= 0).all()):
        raise ValueError(f"{what} must be non-negative, got min {float(t.min()):.4g}")
    return t


def add_pair_forces(
    out: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    arm_p: torch.Tensor,
    arm_q: torch.Tensor,
    g: torch.Tensor,
    tau_common: torch.Tensor,
    tau_diff: torch.Tensor,
) -> None:
    """Accumulate the generalised forces of hinge-pair interactions into ``out`` (B, n, 3).

    For a potential (or dissipation function) with derivative ``g`` (B, H, 2) with respect to the
    hinge vector v = x_q - x_p (corner q of block b minus corner p of block a), plus direct
    rotational derivatives dE/dtheta_a = -tau_common - tau_diff and dE/dtheta_b = -tau_common + tau_diff:
    block b receives force -g and torque -(arm_q x g) + tau_common - tau_diff; block a receives
    +g and (arm_p x g) + tau_common + tau_diff.
    """
    fb = torch.stack([-g[..., 0], -g[..., 1], tau_common - tau_diff - cross2(arm_q, g)], dim=-1)
    fa = torch.stack([g[..., 0], g[..., 1], tau_common + tau_diff + cross2(arm_p, g)], dim=-1)
    out.index_add_(1, b, fb)
    out.index_add_(1, a, fa)
