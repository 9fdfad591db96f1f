"""Boundary conditions and actuators: clamps, prescribed motion of a block, body-mounted struts."""

from __future__ import annotations

import math
from dataclasses import dataclass

from metarobo.signals import Signal

__all__ = ["DOF_NAMES", "Clamp", "PrescribedMotion", "Strut", "dof_index"]

DOF_NAMES = ("x", "y", "theta")


def dof_index(dof: int | str) -> int:
    """0/'x' = u_x (mm), 1/'y' = u_y (mm), 2/'theta' = rotation (rad)."""
    if isinstance(dof, str):
        if dof not in DOF_NAMES:
            raise ValueError(f"unknown DOF {dof!r}; use one of {DOF_NAMES}")
        return DOF_NAMES.index(dof)
    if dof not in (0, 1, 2):
        raise ValueError(f"unknown DOF index {dof!r}; use 0 (x), 1 (y) or 2 (theta)")
    return int(dof)


@dataclass(frozen=True)
class Clamp:
    """Fix DOFs of a block at their reference value (default: all three)."""

    block: int
    dofs: tuple[int | str, ...] = ("x", "y", "theta")

    @property
    def dof_indices(self) -> tuple[int, ...]:
        return tuple(dof_index(d) for d in self.dofs)


@dataclass(frozen=True)
class PrescribedMotion:
    """Block centroid displacement follows ``signal(t) * direction`` (mm).

    ``direction_deg`` is measured from +x (90 = vertical). With ``lateral="fixed"`` both u_x and u_y
    are prescribed (a stiff drive rod); with ``lateral="free"`` only the driven axis is prescribed
    (axis-aligned directions only). ``rotation_fixed`` also fixes theta (default: the block rotates
    freely about the drive pin).
    """

    block: int
    signal: Signal
    direction_deg: float = 90.0
    lateral: str = "fixed"
    rotation_fixed: bool = False

    def __post_init__(self) -> None:
        if self.lateral not in ("fixed", "free"):
            raise ValueError(f"lateral must be 'fixed' or 'free', got {self.lateral!r}")
        if self.lateral == "free" and self.free_axis is None:
            raise ValueError("lateral='free' needs an axis-aligned direction (0, 90, 180 or 270 degrees)")

    @property
    def direction(self) -> tuple[float, float]:
        a = math.radians(self.direction_deg)
        dx, dy = math.cos(a), math.sin(a)
        return (0.0 if abs(dx) < 1e-15 else dx, 0.0 if abs(dy) < 1e-15 else dy)

    @property
    def free_axis(self) -> int | None:
        """Index of the driven axis when the direction is axis-aligned."""
        dx, dy = self.direction
        if dy == 0.0:
            return 0
        if dx == 0.0:
            return 1
        return None

    def prescribed(self) -> list[tuple[int, float]]:
        """(dof, coefficient of s(t)) pairs this drive prescribes."""
        dx, dy = self.direction
        if self.lateral == "free":
            axis = self.free_axis
            pairs = [(axis, dx if axis == 0 else dy)]
        else:
            pairs = [(0, dx), (1, dy)]
        if self.rotation_fixed:
            pairs.append((2, 0.0))
        return pairs


@dataclass(frozen=True)
class Strut:
    """Body-mounted linear actuator: the distance between the centroids of ``block_a`` and
    ``block_b`` follows ``L0 + signal(t)`` (mm); both blocks rotate freely. With
    ``pinned_midpoint`` the midpoint of the two centroids is fixed in space (as in the thesis's gait
    optimisation); otherwise the pair moves freely. ``actuator_mass`` (Mg) is shared equally by
    the two blocks."""

    block_a: int
    block_b: int
    signal: Signal
    pinned_midpoint: bool = False
    actuator_mass: float = 0.0

    def __post_init__(self) -> None:
        if self.block_a == self.block_b:
            raise ValueError("a strut needs two different blocks")
        if self.actuator_mass < 0:
            raise ValueError(f"actuator_mass must be >= 0 Mg, got {self.actuator_mass}")
