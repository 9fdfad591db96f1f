"""In-plane gravity for upright scenes (the walker): a uniform acceleration g on every block's mass.

Force on block b: m_b g (cos phi, sin phi) (N), phi = ``direction_deg`` (default -90: down = -y);
no torque (it acts at the centroid). m_b includes added and actuator mass. Stored energy
E = -sum_b m_b g . u_b (mJ), zero in the reference configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, as_param

__all__ = ["STANDARD_GRAVITY_MM_S2", "Gravity"]

#: standard gravity in mm/s^2
STANDARD_GRAVITY_MM_S2 = 9806.65


@dataclass
class Gravity(Effect):
    """Uniform in-plane gravity of magnitude ``g_mm_s2`` (mm/s^2) along ``direction_deg`` (from +x)."""

    g_mm_s2: float | torch.Tensor = STANDARD_GRAVITY_MM_S2
    direction_deg: float = -90.0

    name = "gravity"

    def bind(self, system) -> GravityTerm:
        return GravityTerm(self, system)


class GravityTerm(Term):
    name = "gravity"

    def __init__(self, effect: Gravity, system) -> None:
        g = as_param(effect.g_mm_s2, system, 1, "gravity g_mm_s2 (mm/s^2)", positive=False)  # (1 or B, 1)
        a = math.radians(effect.direction_deg)
        direction = torch.tensor([math.cos(a), math.sin(a)], dtype=system.dtype, device=system.device)
        #: (1 or B, n, 2) weight of every block (N)
        self.weight = system.mass_full[..., 0:1] * g.unsqueeze(-1) * direction

    def force(self, kin, out: torch.Tensor) -> None:
        out[..., :2] += self.weight

    def native_params(self, system) -> dict:
        """The native backend's gravity slot (csrc/gravity.h): the weights (1 or B, n, 2) N."""
        return {"gravity": self.weight}

    def energy(self, kin) -> torch.Tensor:
        return -(self.weight * kin.q[..., :2]).sum((-1, -2))
