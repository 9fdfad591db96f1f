"""Contact between neighbouring blocks at each hinge: an angle barrier on the two voids.

For a hinge from corner n1 (block a) to n2 (block b): void 1 = signed angle from
unit(prev(n2) - n2) to unit(next(n1) - n1); void 2 = signed angle from unit(prev(n1) - n1) to
unit(next(n2) - n2). The edges are rigid, so void 1 = void1_ref + theta_a - theta_b and
void 2 = void2_ref + theta_b - theta_a: no trigonometry per step. The angles are followed
continuously from the reference, never wrapped: a void opening past 180 degrees (its partner void
closes by the same amount) stays open instead of reappearing at -180 as a deep penetration.
Per void angle a with cutoff c and minimum m, x = (a - c)/(c - m):
E = k_c/4 (c - m)^2 (1/(x+1) - 1/(x-1) - 2) for m <= a < c, else 0; below m + (c - m) delta the
barrier continues linearly (finite, and reported as a contact violation in diagnostics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, as_param

__all__ = ["Contact", "void_angles", "void_angles_ref"]


def void_angles(ref1: torch.Tensor, ref2: torch.Tensor, dth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Current void angles (rad) from the reference ones and theta_a - theta_b (rad), unwrapped."""
    return ref1 + dth, ref2 - dth


def _signed_angle(u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return torch.atan2(u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0], (u * w).sum(-1))


def void_angles_ref(corners: torch.Tensor, hinges: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference void angles (rad), each (..., n_hinges), of a design's corners (..., n, 4, 2)."""
    a, p, b, q = hinges.unbind(-1)
    nxt = lambda i: (i + 1) % 4
    prv = lambda i: (i + 3) % 4
    ca = lambda blk, i: corners[..., blk, i, :]
    void1 = _signed_angle(ca(b, prv(q)) - ca(b, q), ca(a, nxt(p)) - ca(a, p))
    void2 = _signed_angle(ca(a, prv(p)) - ca(a, p), ca(b, nxt(q)) - ca(b, q))
    return void1, void2


@dataclass
class Contact(Effect):
    """Angle barrier. ``k_contact`` (N*mm/rad) defaults to the scene's k_rot; angles in degrees."""

    k_contact: float | torch.Tensor | None = None
    min_angle_deg: float = -15.0
    cutoff_angle_deg: float = -10.0
    delta: float = 1e-3

    name = "contact"

    def bind(self, system) -> ContactTerm:
        if not self.min_angle_deg < self.cutoff_angle_deg:
            raise ValueError(f"contact: min_angle_deg ({self.min_angle_deg}) must be below cutoff_angle_deg ({self.cutoff_angle_deg})")
        return ContactTerm(self, system)


class ContactTerm(Term):
    name = "contact"

    def __init__(self, effect: Contact, system) -> None:
        h = system.hinges
        self.a, self.b = h[:, 0], h[:, 2]
        self.void1, self.void2 = void_angles_ref(system.corners, h)
        if effect.k_contact is None:
            hinges = system.hinge_term()
            if hinges is None:
                raise ValueError("Contact without k_contact needs a Hinges effect (k_contact defaults to k_rot)")
            self.k = hinges.kr
        else:
            self.k = as_param(effect.k_contact, system, h.shape[0], "k_contact (N*mm/rad)")
        self.m = math.radians(effect.min_angle_deg)
        self.c = math.radians(effect.cutoff_angle_deg)
        self.x_min = -1.0 + effect.delta

    def native_params(self, system) -> dict:
        """The native backend's contact slots (csrc/contact_barrier.h): ck = k (N mm/rad) and the
        reference void angles void1, void2 (rad), each (1 or B, H); the cutoff (rad), the width
        cutoff - minimum (rad) and x_min of the linear continuation."""
        nh = self.a.shape[0]
        return {"ck": self.k.expand(self.k.shape[0], nh), "void1": self.void1, "void2": self.void2, "cutoff": self.c,
                "width": self.c - self.m, "x_min": self.x_min}

    def angles(self, kin) -> tuple[torch.Tensor, torch.Tensor]:
        """The two void angles (rad) of every pair; ``kin.q`` is (B, n, 3) or, for a whole
        trajectory, (B, n_t, n, 3)."""
        th = kin.q[..., 2]  # the rotations first: a trajectory's gathers then touch a third of the data
        dth = th[..., self.a] - th[..., self.b]
        v1, v2 = (self.void1, self.void2) if dth.dim() == 2 else (self.void1.unsqueeze(1), self.void2.unsqueeze(1))
        return void_angles(v1, v2, dth)

    def _barrier(self, ang: torch.Tensor, energy: bool) -> torch.Tensor:
        w = self.c - self.m
        x = ((ang - self.c) / w).clamp(max=0.0)
        xc = x.clamp(min=self.x_min)
        de = 0.25 * self.k * w * (1.0 / (xc - 1.0) ** 2 - 1.0 / (xc + 1.0) ** 2)  # dE/da
        if not energy:
            return de
        e = 0.25 * self.k * w * w * (1.0 / (xc + 1.0) - 1.0 / (xc - 1.0) - 2.0)
        return e + de * w * (x - xc)

    def force(self, kin, out: torch.Tensor) -> None:
        a1, a2 = self.angles(kin)
        d = self._barrier(a1, False) - self._barrier(a2, False)  # dE/dtheta_a
        th = out[:, :, 2]
        th.index_add_(1, self.a, -d)
        th.index_add_(1, self.b, d)

    def energy(self, kin) -> torch.Tensor:
        a1, a2 = self.angles(kin)
        return (self._barrier(a1, True) + self._barrier(a2, True)).sum(-1)
