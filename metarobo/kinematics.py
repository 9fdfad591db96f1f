"""Per-evaluation kinematics shared by all effects: rotations, corner arms, positions, velocities.

Computed once per force evaluation from the full block state, so each effect reuses the same
trigonometry: one sin and one cos of theta/2 per block (the full angle follows by the double-angle
formulas, and the hinge's mean rotation by a product of half-angle rotations)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Kinematics", "compute_kinematics", "cross2"]


def cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """z-component of the 2-D cross product over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@dataclass
class Kinematics:
    """State-dependent quantities of one evaluation (batch B, blocks n).

    q, qd: (B, n, 3) full DOFs (u_x mm, u_y mm, theta rad) and their rates.
    ch, sh: (B, n) cos and sin of theta/2. arm: (B, n*4, 2) rotated corner vectors R(theta) r (mm).
    pos: (B, n*4, 2) corner positions (mm). vel: (B, n*4, 2) corner velocities (mm/s) or None.
    """

    t: torch.Tensor
    q: torch.Tensor
    qd: torch.Tensor
    ch: torch.Tensor
    sh: torch.Tensor
    arm: torch.Tensor
    pos: torch.Tensor
    vel: torch.Tensor | None


def compute_kinematics(
    t: torch.Tensor, q: torch.Tensor, qd: torch.Tensor, centroids: torch.Tensor, arms0: torch.Tensor, need_velocities: bool
) -> Kinematics:
    """``centroids`` (Bd, n, 2) and ``arms0`` (Bd, n, 4, 2) are the reference geometry (mm)."""
    half = 0.5 * q[..., 2]
    ch, sh = torch.cos(half), torch.sin(half)
    c = (ch * ch - sh * sh).unsqueeze(-1)
    s = (2.0 * ch * sh).unsqueeze(-1)
    rx, ry = arms0[..., 0], arms0[..., 1]
    arm = torch.stack([c * rx - s * ry, s * rx + c * ry], dim=-1)  # (B, n, 4, 2)
    pos = (centroids + q[..., :2]).unsqueeze(-2) + arm
    B, n = q.shape[0], q.shape[1]
    arm = arm.reshape(B, n * 4, 2)
    pos = pos.reshape(B, n * 4, 2)
    vel = None
    if need_velocities:
        w = qd[..., 2].repeat_interleave(4, dim=1).unsqueeze(-1)
        perp = torch.stack([-arm[..., 1], arm[..., 0]], dim=-1)
        vel = qd[..., :2].repeat_interleave(4, dim=1) + w * perp
    return Kinematics(t=t, q=q, qd=qd, ch=ch, sh=sh, arm=arm, pos=pos, vel=vel)
