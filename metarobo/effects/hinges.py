"""Geometrically nonlinear elastic hinges (DESIGN.md section 4).

Per hinge between corner p of block a and corner q of block b, with current hinge vector
v = x_q - x_p and reference vector v0 (length l0):
eps = |v|/l0 - 1; gamma = wrap(angle(v) - angle(R((theta_a + theta_b)/2) v0)); phi = theta_b - theta_a;
E = 1/2 k_stretch (eps l0)^2 + 1/2 k_shear (gamma l0)^2 + 1/2 k_rot phi^2.
gamma is computed as atan2(w x v, w . v) with w = R(theta_a/2) R(theta_b/2) v0, which equals the
wrapped angle difference without any extra trigonometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, add_pair_forces, as_param
from metarobo.kinematics import Kinematics, cross2

__all__ = ["STIFFNESS_SETS", "Hinges"]

#: Thesis SI Table 2: k_stretch (N/mm), k_shear (N/mm), k_rot (N*mm/rad)
STIFFNESS_SETS = {
    "dynamic": (19.48, 3.683, 2.640),
    "static": (19.48, 1.417, 0.1760),
}


@dataclass
class Hinges(Effect):
    """Elastic ligaments. Stiffness: scalar, per hinge (n_hinges,), or per design (B, 1)/(B, n_hinges);
    k_stretch and k_shear in N/mm, k_rot in N*mm/rad. ``preset`` picks a thesis set (dynamic/static)."""

    k_stretch: float | torch.Tensor = STIFFNESS_SETS["dynamic"][0]
    k_shear: float | torch.Tensor = STIFFNESS_SETS["dynamic"][1]
    k_rot: float | torch.Tensor = STIFFNESS_SETS["dynamic"][2]

    name = "hinges"

    @classmethod
    def preset(cls, which: str) -> Hinges:
        if which not in STIFFNESS_SETS:
            raise ValueError(f"unknown stiffness set {which!r}; choose one of {sorted(STIFFNESS_SETS)}")
        return cls(*STIFFNESS_SETS[which])

    def bind(self, system) -> HingeTerm:
        return HingeTerm(self, system)


class HingeTerm(Term):
    name = "hinges"

    def __init__(self, effect: Hinges, system) -> None:
        h = system.hinges
        nh = h.shape[0]
        self.a, self.b = h[:, 0], h[:, 2]
        self.ia, self.ib = h[:, 0] * 4 + h[:, 1], h[:, 2] * 4 + h[:, 3]
        self.v0, self.l0 = system.v0, system.l0
        self.ks = as_param(effect.k_stretch, system, nh, "k_stretch (N/mm)")
        self.ksh_l2 = as_param(effect.k_shear, system, nh, "k_shear (N/mm)") * self.l0**2
        self.kr = as_param(effect.k_rot, system, nh, "k_rot (N*mm/rad)")

    def native_params(self, system) -> dict:
        """The native backend's hinge slots (csrc/hinge.h): v0 (Bd, H, 2) mm, l0 (Bd, H) mm,
        ks = k_stretch (N/mm), kg = k_shear l0^2 (N mm), kr = k_rot (N mm/rad), each (1 or B, H)."""
        nh = self.l0.shape[-1]
        full = lambda x: x.expand(x.shape[0], nh)
        return {"v0": self.v0, "l0": self.l0, "ks": full(self.ks), "kg": full(self.ksh_l2), "kr": full(self.kr)}

    def strains(self, kin: Kinematics) -> tuple[torch.Tensor, ...]:
        """Hinge vector v (B, H, 2), its length, shear angle gamma (rad) and relative rotation phi (rad)."""
        v = kin.pos[:, self.ib] - kin.pos[:, self.ia]
        length = torch.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)
        cha, sha, chb, shb = kin.ch[:, self.a], kin.sh[:, self.a], kin.ch[:, self.b], kin.sh[:, self.b]
        cw, sw = cha * chb - sha * shb, sha * chb + cha * shb
        v0x, v0y = self.v0[..., 0], self.v0[..., 1]
        w = torch.stack([cw * v0x - sw * v0y, sw * v0x + cw * v0y], dim=-1)
        gamma = torch.atan2(cross2(w, v), (w * v).sum(-1))
        phi = kin.q[:, self.b, 2] - kin.q[:, self.a, 2]
        return v, length, gamma, phi

    def force(self, kin: Kinematics, out: torch.Tensor) -> None:
        v, length, gamma, phi = self.strains(kin)
        fs = self.ks * (length - self.l0) / length
        fsh = self.ksh_l2 * gamma / (length * length)
        g = torch.stack([fs * v[..., 0] - fsh * v[..., 1], fs * v[..., 1] + fsh * v[..., 0]], dim=-1)
        add_pair_forces(out, self.a, self.b, kin.arm[:, self.ia], kin.arm[:, self.ib], g, 0.5 * self.ksh_l2 * gamma, self.kr * phi)

    def energy(self, kin: Kinematics) -> torch.Tensor:
        _, length, gamma, phi = self.strains(kin)
        e = 0.5 * self.ks * (length - self.l0) ** 2 + 0.5 * self.ksh_l2 * gamma**2 + 0.5 * self.kr * phi**2
        return e.sum(-1)
