"""Block-to-block contact: a penalty force on every block corner that enters another block.

The ``contact`` effect is an angle barrier on the voids of each hinge; it cannot see a block pass
through a neighbour (or a diagonal one) while every hinge angle stays legal. This effect can. The
candidate pairs are fixed at bind time from the rest design (:func:`metarobo.overlap.reachable_pairs`:
blocks whose circumcircles come within twice ``reach_mm`` of each other, hinged and diagonal
neighbours included). For every pair (i, j), each corner x of block i is tested against the convex
quad of block j and vice versa (8 corner-quad tests per pair): with the quad's CCW corners c_k and
inward unit edge normals n_k, the corner's depth is d = min_k n_k . (x - c_k), positive only inside
all four half-planes, and the contact normal is the nearest edge's n_k. The energy per corner is the
floor's penalty law (:func:`~metarobo.effects.floor.penalty_energy`: k d^3 / (6 delta) up to the
smoothing depth delta, then k delta^2/6 + k (d^2 - delta d)/2; force C1 in d, energy C2, so Verlet
keeps its order through first touch). Its gradient puts -f n on the corner (f = dE/dd, pushing it out
through the nearest edge) and the reaction +f n on block j at the corner's location: the pair's
forces and torques sum to zero (linear and angular momentum conserved), and the forces are exactly
minus the gradient of the energy (conservative; where two edges are equally near, a subgradient).

Only corners are tested: two quads crossing with no corner inside the other (thin blocks in a plus
shape) are not seen; the blocks of these grids are far from that.

Stable step: the contact is slack at rest, where :meth:`~metarobo.system.System.omega_max`
linearises, so the term reports the stiffest contact frequency it can add,
omega_c^2 = 2 k max over the pairs of (1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j) (two corners on
one edge, lever arms at most the circumradii R), and omega_max adds omega_c^2 to its top eigenvalue
(Weyl's bound): the default cfl then holds with the contact engaged. The native backend's twin is
``metarobo/csrc/block_contact.h``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from metarobo.effects.base import Effect, Term, as_param
from metarobo.effects.floor import penalty_energy, penalty_force
from metarobo.errors import ConfigError
from metarobo.kinematics import cross2
from metarobo.overlap import reachable_pairs

__all__ = ["BlockContact", "corner_depths"]


@dataclass
class BlockContact(Effect):
    """Penalty contact between blocks: stiffness ``stiffness_n_mm`` (N/mm per corner, the force's slope
    beyond the smoothing depth), smoothing depth ``delta_mm`` (mm) and ``reach_mm`` (mm): pairs whose
    circumcircles are within twice it at rest are candidates (the default takes in hinged and diagonal
    neighbours of the shipped grids, 15 mm spacing; nothing farther can touch without tearing hinges)."""

    stiffness_n_mm: float | torch.Tensor = 100.0
    delta_mm: float = 0.01
    reach_mm: float = 5.0

    name = "block_contact"

    def bind(self, system) -> BlockContactTerm:
        return BlockContactTerm(self, system)


def corner_depths(pos: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth d (mm) of each corner of block i inside block j and the nearest edge's inward unit normal,
    for the directed pairs ``(i, j)`` (D,) of corner positions ``pos (..., n, 4, 2)`` (mm, CCW quads):
    d (..., D, 4) (positive inside, negative outside) and n (..., D, 4, 2)."""
    x, quad = pos[..., i, :, :], pos[..., j, :, :]  # (..., D, 4, 2)
    e = torch.roll(quad, -1, -2) - quad
    normal = torch.stack([-e[..., 1], e[..., 0]], -1) / e.norm(dim=-1, keepdim=True)  # inward for CCW
    s = ((x.unsqueeze(-2) - quad.unsqueeze(-3)) * normal.unsqueeze(-3)).sum(-1)  # (..., D, 4 corners, 4 edges)
    d, k = s.min(-1)
    n = torch.gather(normal, -2, k.unsqueeze(-1).expand(*k.shape, 2))
    return d, n


class BlockContactTerm(Term):
    name = "block_contact"

    def __init__(self, effect: BlockContact, system) -> None:
        if not effect.delta_mm > 0:
            raise ConfigError(f"block_contact: delta_mm must be positive, got {effect.delta_mm}")
        if not effect.reach_mm > 0:
            raise ConfigError(f"block_contact: reach_mm must be positive, got {effect.reach_mm}")
        _check_convex(system.corners)
        self.k = as_param(effect.stiffness_n_mm, system, 1, "block_contact stiffness_n_mm (N/mm)")  # (1 or B, 1)
        self.delta = float(effect.delta_mm)
        reach = torch.full((system.n_blocks,), float(effect.reach_mm), dtype=system.dtype, device=system.device)
        self.pairs = reachable_pairs(system.corners.detach(), reach)  # (P, 2)
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        self.i, self.j = torch.cat([a, b]), torch.cat([b, a])  # directed: corners of i against quad j
        self.centroids = system.centroids
        self.omega_contact = _contact_omega(system, self.pairs, float(self.k.detach().max()))

    def native_params(self, system) -> dict:
        """The native backend's slots (csrc/block_contact.h): bc_k, the stiffness (N/mm per corner,
        (1 or B, 1)), bc_pairs, the candidate pairs' block ids as numbers ((1, P, 2): the parameter
        slots are floating point; ids below 2^24 are exact in float32), and the smoothing depth (mm)."""
        return {"bc_k": self.k, "bc_pairs": self.pairs.to(system.dtype).unsqueeze(0), "bc_delta": self.delta}

    def stiffening_omega(self) -> float:
        return self.omega_contact

    def _contacts(self, kin) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        lead = kin.q.shape[:-2]
        pos = kin.pos.reshape(*lead, -1, 4, 2)
        d, n = corner_depths(pos, self.i, self.j)
        return pos, d, n

    def force(self, kin, out: torch.Tensor) -> None:
        pos, d, n = self._contacts(kin)
        B = out.shape[0]
        f = (-penalty_force(d, self.k.unsqueeze(-1), self.delta)).unsqueeze(-1) * n  # (B, D, 4, 2) on the corners of i
        arm_i = kin.arm.reshape(B, -1, 4, 2)[:, self.i]
        lever_j = pos[:, self.i] - (self.centroids + kin.q[..., :2])[:, self.j].unsqueeze(-2)  # corner from j's centroid
        fi = torch.cat([f.sum(-2), cross2(arm_i, f).sum(-1, keepdim=True)], -1)
        fj = torch.cat([-f.sum(-2), -cross2(lever_j, f).sum(-1, keepdim=True)], -1)
        out.index_add_(1, self.i, fi)
        out.index_add_(1, self.j, fj)

    def energy(self, kin) -> torch.Tensor:
        _, d, _ = self._contacts(kin)
        k = self.k if d.dim() == 3 else self.k.unsqueeze(1)
        return (k.unsqueeze(-1) * penalty_energy(d, self.delta)).sum((-1, -2))


def _check_convex(corners: torch.Tensor) -> None:
    """Refuse, naming the first, blocks of ``corners (Bd, n, 4, 2)`` (mm) that are not strictly convex
    CCW quads (the corner-in-quad depth needs four inward half-planes)."""
    e = torch.roll(corners, -1, -2) - corners
    turn = cross2(e, torch.roll(e, -1, -2))  # (Bd, n, 4): positive at every corner of a convex CCW quad
    bad = (turn <= 0).any(-1).nonzero()
    if bad.numel():
        design, block = (int(v) for v in bad[0])
        where = f"design {design}, " if corners.shape[0] > 1 else ""
        raise ConfigError(f"block_contact: {where}block {block} is not a convex counter-clockwise quad (needed for its corner-in-block"
                          " depth)")


def _contact_omega(system, pairs: torch.Tensor, k: float) -> float:
    """Upper bound (rad/s) of the angular frequency the contact adds when engaged, for stiffness ``k``
    (N/mm per corner): sqrt(2 k max over the pairs of (1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j)), masses
    (Mg) and inertias (Mg mm^2) of ``system`` and the circumradii R (mm) of its rest blocks."""
    if pairs.numel() == 0:
        return 0.0
    mass, inertia = system.mass_full[..., 0], system.mass_full[..., 2]
    radius2 = system.arms0.square().sum(-1).amax(-1)  # (Bd, n)
    flex = 1.0 / mass + radius2 / inertia  # (Bd, n): 1/m + R^2/I
    worst = (flex[..., pairs[:, 0]] + flex[..., pairs[:, 1]]).max()
    return math.sqrt(2.0 * k * float(worst.detach()))
