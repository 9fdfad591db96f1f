"""A rigid horizontal floor under the blocks: penalty normal force on block corners below it
(``Floor``, conservative) plus normal damping and regularised Coulomb friction (``FloorFriction``,
dissipative). Two effects so that the energy bookkeeping stays exact: elastic penalty energy is
stored, damping and friction power is dissipated. Everything acts per corner, vectorised over
blocks, corners and the batch.

Per corner at height y (mm) with penetration d = h - y (h the floor height, mm):

* normal penalty (Floor), smooth at first touch (force C1 in d, energy C2):
  F_n = k d^2 / (2 delta) for 0 <= d < delta, k (d - delta/2) beyond; stored energy
  E = k d^3 / (6 delta), respectively k delta^2/6 + k (d^2 - delta d)/2 (k in N/mm per corner,
  delta the transition depth in mm);
* normal damping (FloorFriction): F_d = -c_n r(d) v_y, r(d) = min(d, delta)/delta ramps it in, so it
  vanishes at first touch (c_n in N s/mm per corner);
* friction (FloorFriction): F_t = -mu F_n v_x / sqrt(v_x^2 + v_s^2), a smooth Coulomb law with slip
  velocity scale v_s (mm/s): for |v_x| >> v_s the kinetic friction mu F_n, a block with no
  tangential load feels none. It uses the elastic normal force F_n (>= 0), so its power
  -mu F_n v_x^2 / sqrt(v_x^2 + v_s^2) is never positive; the damping power -c_n r v_y^2 neither.

Stability of the explicit schemes: the friction law is a viscous damper of coefficient
mu F_n / v_s near sticking; keep dt mu F_n / (m v_s) and dt c_n / m below about 1 (m the lightest
contacting block's mass), and sqrt(k / m) dt below 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, as_param
from metarobo.errors import ConfigError
from metarobo.kinematics import cross2

__all__ = ["Floor", "FloorFriction", "corner_forces_to_blocks", "penalty_energy", "penalty_force"]


@dataclass
class Floor(Effect):
    """Penalty floor at height ``height_mm`` (absolute y, mm; None: the lowest reference corner of
    each design, so the scene starts just touching it), stiffness ``stiffness_n_mm`` (N/mm per
    corner) and smoothing depth ``delta_mm`` (mm)."""

    stiffness_n_mm: float | torch.Tensor = 20.0
    delta_mm: float = 0.01
    height_mm: float | None = None

    name = "floor"

    def bind(self, system) -> FloorTerm:
        return FloorTerm(self, system)


def corner_forces_to_blocks(fx: torch.Tensor, fy: torch.Tensor, arm: torch.Tensor, out: torch.Tensor) -> None:
    """Add corner forces ``fx, fy`` (B, n*4) (N) acting at corners with rotated arms ``arm``
    (B, n*4, 2) (mm) to the generalised forces ``out`` (B, n, 3) as block forces and torques."""
    B, n = out.shape[0], out.shape[1]
    tau = cross2(arm, torch.stack([fx, fy], -1))
    out += torch.stack([fx, fy, tau], -1).reshape(B, n, 4, 3).sum(-2)


def penalty_force(d: torch.Tensor, k: torch.Tensor | float, delta: float) -> torch.Tensor:
    """The penalty law's force (N) at penetration depths ``d`` (mm), zero for d <= 0: k d^2 / (2 delta)
    up to the smoothing depth ``delta`` (mm), k (d - delta/2) beyond (``k`` N/mm); C1 in d."""
    dq = d.clamp(0.0, delta)
    return k * (0.5 * dq * dq / delta + (d - delta).clamp_min(0.0))


def penalty_energy(d: torch.Tensor, delta: float) -> torch.Tensor:
    """The penalty law's energy per unit stiffness (mJ per N/mm = mm^2) at depths ``d`` (mm), the
    integral of :func:`penalty_force` over d: d^3 / (6 delta), then delta^2/6 + (d^2 - delta d)/2."""
    dq = d.clamp(0.0, delta)
    deep = (d - delta).clamp_min(0.0)
    return dq**3 / (6.0 * delta) + deep * (0.5 * delta + 0.5 * deep)


class FloorTerm(Term):
    name = "floor"

    def __init__(self, effect: Floor, system) -> None:
        if not effect.delta_mm > 0:
            raise ConfigError(f"floor: delta_mm must be positive, got {effect.delta_mm}")
        self.k = as_param(effect.stiffness_n_mm, system, 1, "floor stiffness_n_mm (N/mm)")  # (1 or B, 1)
        self.delta = float(effect.delta_mm)
        if effect.height_mm is None:
            self.height = system.corners[..., 1].amin((-1, -2)).unsqueeze(-1)  # (Bd, 1)
        else:
            self.height = torch.full((1, 1), float(effect.height_mm), dtype=system.dtype, device=system.device)

    def penetration(self, kin) -> torch.Tensor:
        """Depth d = h - y (mm) of every corner below the floor (B, n*4); negative above it."""
        return self.height - kin.pos[..., 1]

    def normal_force(self, d: torch.Tensor) -> torch.Tensor:
        """Elastic normal force (N) per corner for penetrations ``d`` (mm), zero above the floor."""
        return penalty_force(d, self.k, self.delta)

    def force(self, kin, out: torch.Tensor) -> None:
        fy = self.normal_force(self.penetration(kin))
        corner_forces_to_blocks(torch.zeros_like(fy), fy, kin.arm, out)

    def native_params(self, system) -> dict:
        """The native backend's floor slots (csrc/floor.h): rows k (N/mm per corner) and height (mm)
        of the stacked floor slot, each (1 or B,), and the smoothing depth (mm)."""
        return {"floor.k": self.k[:, 0], "floor.height": self.height[:, 0], "floor_delta": self.delta}

    def energy(self, kin) -> torch.Tensor:
        return (self.k * penalty_energy(self.penetration(kin), self.delta)).sum(-1)


@dataclass
class FloorFriction(Effect):
    """Normal damping ``damping_n_s_mm`` (N s/mm per corner) and regularised Coulomb friction
    (coefficient ``mu``, slip velocity scale ``slip_velocity_mm_s`` in mm/s) at the corners in
    contact with the scene's ``floor`` effect (which must be listed too)."""

    mu: float | torch.Tensor = 0.4
    slip_velocity_mm_s: float = 10.0
    damping_n_s_mm: float | torch.Tensor = 3.0e-3

    name = "floor_friction"

    def bind(self, system) -> FloorFrictionTerm:
        return FloorFrictionTerm(self, system)


class FloorFrictionTerm(Term):
    name = "floor_friction"
    dissipative = True
    needs_velocities = True

    def __init__(self, effect: FloorFriction, system) -> None:
        floor = next((e for e in system.scene.effects if isinstance(e, Floor)), None)
        if floor is None:
            raise ConfigError("floor_friction needs a 'floor' effect in the scene (it acts where corners touch it)")
        if not effect.slip_velocity_mm_s > 0:
            raise ConfigError(f"floor_friction: slip_velocity_mm_s must be positive, got {effect.slip_velocity_mm_s}")
        self.floor = FloorTerm(floor, system)
        self.mu = as_param(effect.mu, system, 1, "floor friction mu", positive=False)
        self.c_n = as_param(effect.damping_n_s_mm, system, 1, "floor damping_n_s_mm (N s/mm)", positive=False)
        self.vs2 = float(effect.slip_velocity_mm_s) ** 2

    def native_params(self, system) -> dict:
        """The native backend's friction slots (csrc/floor.h): rows mu and c_n (N s/mm per corner) of
        the stacked floor slot, each (1 or B,), the slip velocity squared (mm^2/s^2), friction on."""
        return {"floor.mu": self.mu[:, 0], "floor.c_n": self.c_n[:, 0], "slip_vs2": self.vs2, "friction": 1.0}

    def force(self, kin, out: torch.Tensor) -> None:
        d = self.floor.penetration(kin)
        vx, vy = kin.vel[..., 0], kin.vel[..., 1]
        fx = -self.mu * self.floor.normal_force(d) * vx * torch.rsqrt(vx * vx + self.vs2)
        fy = -self.c_n * (d.clamp(0.0, self.floor.delta) / self.floor.delta) * vy
        corner_forces_to_blocks(fx, fy, kin.arm, out)
