"""Relative (Rayleigh) damping on hinge strain rates: does not damp rigid-body motion.

With n = v/|v| and corner velocities V: axial rate n.(V_q - V_p) (mm/s); shear rate
(n x (V_q - V_p)/|v| - (thetadot_a + thetadot_b)/2) l0 (mm/s); rotation rate thetadot_b - thetadot_a
(rad/s). R = 1/2 sum(c_axial ax^2 + c_shear sh^2 + c_rot rot^2) and the force is -dR/dqdot.
The native backend's twin is ``metarobo/csrc/relative_damping.h`` (slots: :meth:`RelativeDampingTerm.native_params`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, add_pair_forces, as_param
from metarobo.effects.ground_damping import reference_damping
from metarobo.kinematics import cross2

__all__ = ["RelativeDamping"]


@dataclass
class RelativeDamping(Effect):
    """Hinge-rate damping. Either ``zeta`` (ratio on the reference diamond, using the scene's hinge
    stiffnesses) or explicit ``c_axial``/``c_shear`` (N s/mm) and ``c_rot`` (N mm s/rad)."""

    zeta: float | torch.Tensor = 0.0186
    spacing: float = 15.0
    c_axial: float | torch.Tensor | None = None
    c_shear: float | torch.Tensor | None = None
    c_rot: float | torch.Tensor | None = None

    name = "relative_damping"

    def bind(self, system) -> RelativeDampingTerm:
        return RelativeDampingTerm(self, system)


class RelativeDampingTerm(Term):
    name = "relative_damping"
    dissipative = True
    needs_velocities = True

    def __init__(self, effect: RelativeDamping, system) -> None:
        h = system.hinges
        nh = h.shape[0]
        self.a, self.b = h[:, 0], h[:, 2]
        self.ia, self.ib = h[:, 0] * 4 + h[:, 1], h[:, 2] * 4 + h[:, 3]
        self.l0 = system.l0
        explicit = (effect.c_axial, effect.c_shear, effect.c_rot)
        if any(c is None for c in explicit):
            hinges = system.hinge_term()
            if hinges is None:
                raise ValueError("RelativeDamping with zeta needs a Hinges effect (or give c_axial, c_shear, c_rot)")
            zeta = as_param(effect.zeta, system, 1, "relative damping zeta", positive=False)
            rho = system.areal_density
            c_ax, _ = reference_damping(zeta, effect.spacing, rho, hinges.ks, hinges.kr)
            c_sh, c_rot = reference_damping(zeta, effect.spacing, rho, hinges.ksh_l2 / self.l0**2, hinges.kr)
        else:
            c_ax, c_sh, c_rot = (as_param(c, system, nh, name, positive=False) for c, name in zip(explicit, ("c_axial", "c_shear", "c_rot")))
        self.c_ax, self.c_sh, self.c_rot = c_ax, c_sh, c_rot

    def native_params(self, system) -> dict:
        """The native backend's slots (csrc/relative_damping.h): rd_axial, rd_shear (N s/mm) and rd_rot
        (N mm s/rad), each (1 or B, H); the rates' l0 is the hinges' own slot (``system.l0``)."""
        nh = self.l0.shape[-1]
        c = torch.broadcast_tensors(self.c_ax, self.c_sh, self.c_rot)
        return dict(zip(("rd_axial", "rd_shear", "rd_rot"), (x.expand(x.shape[0], nh) for x in c)))

    def rates(self, kin) -> tuple[torch.Tensor, ...]:
        v = kin.pos[:, self.ib] - kin.pos[:, self.ia]
        length = torch.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)
        n = v / length.unsqueeze(-1)
        dv = kin.vel[:, self.ib] - kin.vel[:, self.ia]
        wa, wb = kin.qd[:, self.a, 2], kin.qd[:, self.b, 2]
        ax = (n * dv).sum(-1)
        sh = (cross2(n, dv) / length - 0.5 * (wa + wb)) * self.l0
        return n, length, ax, sh, wb - wa

    def force(self, kin, out: torch.Tensor) -> None:
        n, length, ax, sh, rot = self.rates(kin)
        fa = self.c_ax * ax
        fs = self.c_sh * sh * self.l0 / length
        g = torch.stack([fa * n[..., 0] - fs * n[..., 1], fa * n[..., 1] + fs * n[..., 0]], dim=-1)
        add_pair_forces(out, self.a, self.b, kin.arm[:, self.ia], kin.arm[:, self.ib], g, 0.5 * self.c_sh * sh * self.l0, self.c_rot * rot)
