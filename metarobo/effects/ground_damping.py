"""Ground (absolute) viscous damping F = -c qdot on every free DOF; prescribed and clamped DOFs get none.

Default coefficients from a damping ratio zeta on a reference diamond of spacing a (the DifFlexMM
paper notebooks' formulas): c_xy = zeta 2 sqrt(0.36125 rho a^2 k_shear) (N s/mm) and
c_theta = zeta 2 sqrt(0.02175026 rho a^4 k_rot) (N mm s/rad), with rho the areal density.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, as_param

__all__ = ["GroundDamping", "reference_damping"]


def reference_damping(zeta, spacing: float, areal_density, k_trans, k_rot) -> tuple[torch.Tensor, torch.Tensor]:
    """(c_xy N s/mm, c_theta N mm s/rad) of a reference diamond with damping ratio ``zeta``."""
    c_xy = zeta * 2.0 * torch.sqrt(0.36125 * areal_density * spacing**2 * k_trans)
    c_th = zeta * 2.0 * torch.sqrt(0.02175026 * areal_density * spacing**4 * k_rot)
    return c_xy, c_th


@dataclass
class GroundDamping(Effect):
    """Viscous damping to ground. Give ``zeta`` (damping ratio, default 1.86 %) and the hinge
    stiffness is taken from the scene's Hinges (k_shear, k_rot; per-hinge values averaged), or give
    ``c_xy`` (N s/mm) and ``c_theta`` (N mm s/rad) directly (scalars or per block (n_blocks,))."""

    zeta: float | torch.Tensor = 0.0186
    spacing: float = 15.0
    c_xy: float | torch.Tensor | None = None
    c_theta: float | torch.Tensor | None = None

    name = "ground_damping"

    def bind(self, system) -> GroundDampingTerm:
        return GroundDampingTerm(self, system)


class GroundDampingTerm(Term):
    name = "ground_damping"
    dissipative = True

    def __init__(self, effect: GroundDamping, system) -> None:
        n = system.n_blocks
        if effect.c_xy is None or effect.c_theta is None:
            hinges = system.hinge_term()
            if hinges is None:
                raise ValueError("GroundDamping with zeta needs a Hinges effect in the scene (or give c_xy and c_theta)")
            zeta = as_param(effect.zeta, system, 1, "ground damping zeta", positive=False)
            k_sh = (hinges.ksh_l2 / hinges.l0**2).mean(-1, keepdim=True)
            c_xy, c_th = reference_damping(zeta, effect.spacing, system.areal_density, k_sh, hinges.kr.mean(-1, keepdim=True))
            c_xy, c_th = (c.expand(-1, n) for c in torch.broadcast_tensors(c_xy, c_th))
        else:
            c_xy = as_param(effect.c_xy, system, n, "c_xy (N s/mm)", positive=False).expand(-1, n)
            c_th = as_param(effect.c_theta, system, n, "c_theta (N mm s/rad)", positive=False).expand(-1, n)
        self.c = torch.stack([c_xy, c_xy, c_th], dim=-1) * system.dofs.damped_mask.to(c_xy)

    def native_params(self, system) -> dict:
        """The native backend's damping slots (csrc/ground_damping.h): cz (1 or B, nz), the damping
        of the integrated coordinates (0 on strut rows), and with struts strut_damping (1 or B, S, 4),
        that of the strut-derived rows xa, ya, xb, yb."""
        dofs = system.dofs
        c = self.c.reshape(self.c.shape[0], -1)
        cz = c[:, dofs.free_idx]
        out = {"cz": torch.cat([cz, cz.new_zeros(cz.shape[0], dofs.n_z - dofs.n_free)], -1)}
        if dofs.struts:
            out["strut_damping"] = torch.stack([self.c[:, dofs.s_a, 0], self.c[:, dofs.s_a, 1], self.c[:, dofs.s_b, 0], self.c[:, dofs.s_b, 1]], -1)
        return out

    def linear_rate(self, system) -> torch.Tensor:
        """The damping as a force linear in the integrated momenta, F = -D p: D = c / m (1/s) per
        integrated coordinate (1 or B, nz), for the time-symmetric substep of the compositions
        (:data:`metarobo.solvers.SUZUKI4`). ValueError with struts, whose damped blocks move with the
        strut coordinates nonlinearly."""
        dofs = system.dofs
        if dofs.struts:
            raise ValueError("ground damping of strut-driven blocks is not linear in the integrated momenta")
        m = system.mass_full.reshape(system.mass_full.shape[0], -1)[:, dofs.free_idx]
        return self.native_params(system)["cz"] / m

    def force(self, kin, out: torch.Tensor) -> None:
        out.sub_(self.c * kin.qd)
