"""Blocks inside each other along a trajectory: the penetration depth between every pair of blocks
that can touch, at every output frame.

The ``contact`` effect is an angle barrier on the two voids of each hinge, so a large drive amplitude
can push a block straight through a neighbour (or a diagonal one) while every hinge angle stays legal;
the ``block_contact`` effect (:mod:`metarobo.effects.block_contact`, a penalty force on corners inside
other blocks) stops that, in the scenes that list it. This module measures it either way: at each
output frame, the corners of each block are rebuilt from its DOFs (exact rigid-body transforms,
:func:`~metarobo.kinematics.compute_kinematics`) and every pair of blocks that can reach each other
gets its separating-axis signed distance (:func:`~metarobo.geometry.convex_separation`).
:func:`~metarobo.simulate.simulate` reports the deepest penetration and refuses runs beyond
:data:`MAX_OVERLAP_MM`: without block contact what the physics lets through, with it a penalty
contact too soft for the load (its penetration is force / stiffness).

Only the output frames are checked: an overlap that opens and closes between two output times is
not seen (:func:`~metarobo.paths.simulate_phases`, used by the optimiser and the studies, outputs
only its drive-phase sample times).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from metarobo.errors import SimulationError
from metarobo.geometry import Design, convex_separation, mass_properties
from metarobo.kinematics import compute_kinematics

__all__ = ["MAX_OVERLAP_MM", "BlockOverlap", "block_overlap", "check_overlap", "overlap_diagnostics", "overlap_penalty", "reachable_pairs"]

#: penetration depth (mm) above which :func:`~metarobo.simulate.simulate` refuses a run (its
#: ``max_overlap_mm`` default). Blocks of a valid design are disjoint at rest (hinged neighbours are
#: a ligament apart, 0.15 x the spacing in the default design) and stay disjoint in the shipped
#: experiments; 0.05 mm is far below a block size (mm) yet above rounding.
MAX_OVERLAP_MM = 0.05

#: (frame, pair) entries per vectorised chunk of the narrow phase (bounds its temporaries to ~30 MB)
_CHUNK = 50_000


@dataclass(frozen=True)
class BlockOverlap:
    """Deepest penetration per batch element (B elements).

    depth_mm: (B,) penetration depth (mm; 0 where no blocks overlap). frame: (B,) output index of
    the deepest penetration and blocks: (B, 2) the two block ids there (0 and -1 where none).
    """

    depth_mm: torch.Tensor
    frame: torch.Tensor
    blocks: torch.Tensor


def _reference(corners: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Centroids (Bd, n, 2) mm, corner arms (Bd, n, 4, 2) mm and circumradii (Bd, n) mm."""
    centroid = mass_properties(corners).centroid
    arms = corners - centroid.unsqueeze(-2)
    return centroid, arms, arms.norm(dim=-1).amax(-1)


def reachable_pairs(corners: torch.Tensor, reach_mm: torch.Tensor) -> torch.Tensor:
    """Pairs ``(P, 2)`` (a < b) of blocks that can touch when every block b moves its centroid by at
    most ``reach_mm[b]`` (mm, (n,)) from the reference design ``corners (n, 4, 2)`` or
    ``(Bd, n, 4, 2)`` mm (any rotation): those whose centroids, in some design of the batch, are
    closer than their circumradii plus reaches. Other pairs cannot overlap."""
    centroid, _, radius = _reference(corners.reshape(-1, *corners.shape[-3:]))
    room = radius.unsqueeze(-1) + radius.unsqueeze(-2) + reach_mm.unsqueeze(-1) + reach_mm.unsqueeze(-2)
    return (torch.cdist(centroid, centroid) <= room).any(0).triu(1).nonzero()


def _penetrations(corners: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every (batch element, frame, pair) whose blocks' circumcircles meet in ``q (B, n_t, n, 3)``
    (finite) of reference design ``corners (n, 4, 2)`` or ``(B, n, 4, 2)`` mm: ``(e, t, blocks, pen)``,
    element and frame indices ``(S,)``, block ids ``(S, 2)`` and the penetration depth ``(S,)`` mm
    (negative: the separation). The broad phase carries no gradient; ``pen`` is differentiable
    w.r.t. ``q`` and ``corners`` where they require it."""
    corners = corners.to(q).reshape(-1, *corners.shape[-3:])
    centroid, arms, radius = _reference(corners)
    none = q.new_zeros(0, dtype=torch.long)
    with torch.no_grad():
        pairs = reachable_pairs(corners.detach(), q.detach()[..., :2].norm(dim=-1).amax(1).amax(0))
        if pairs.numel() == 0:
            return none, none, none.reshape(0, 2), q.new_zeros(0)
        now = centroid.detach().unsqueeze(1) + q.detach()[..., :2]  # (B, n_t, n, 2)
        a, b = pairs[:, 0], pairs[:, 1]
        near = (now[..., a, :] - now[..., b, :]).norm(dim=-1) <= (radius[:, a] + radius[:, b]).unsqueeze(1)  # (B, n_t, P)
        e, t, p = near.nonzero(as_tuple=True)
    d = centroid.shape[0] > 1
    pen = []
    for s in range(0, e.numel(), _CHUNK):
        es, ts, ps = e[s : s + _CHUNK], t[s : s + _CHUNK], p[s : s + _CHUNK]
        ids = pairs[ps]  # (S, 2)
        ref = es.unsqueeze(-1) if d else 0
        qs = q[es.unsqueeze(-1), ts.unsqueeze(-1), ids]  # (S, 2, 3)
        pos = compute_kinematics(q.new_zeros(()), qs, qs, centroid[ref, ids], arms[ref, ids], False).pos  # (S, 8, 2)
        pen.append(-convex_separation(pos[:, :4], pos[:, 4:]))
    return e, t, pairs[p], torch.cat(pen) if pen else q.new_zeros(0)


def block_overlap(corners: torch.Tensor, q: torch.Tensor) -> BlockOverlap:
    """Deepest block-into-block penetration (mm) of the trajectory ``q (B, n_t, n, 3)`` (u_x mm,
    u_y mm, theta rad) of reference design ``corners (n, 4, 2)`` or ``(B, n, 4, 2)`` mm, over all
    output frames and block pairs. Broad phase: the pairs that can reach each other at all
    (:func:`reachable_pairs`, from each block's largest displacement), then per frame those whose
    circumcircles meet; narrow phase: the separating-axis signed distance of their deformed corners
    (:func:`~metarobo.geometry.convex_separation`). Non-finite frames count as no overlap (they are
    reported elsewhere). Vectorised over frames and batch; no gradient."""
    with torch.no_grad():
        q = torch.nan_to_num(q.detach().to(torch.float64), nan=0.0, posinf=0.0, neginf=0.0)
        B = q.shape[0]
        depth = q.new_zeros(B)
        frame = torch.zeros(B, dtype=torch.long, device=q.device)
        blocks = torch.full((B, 2), -1, dtype=torch.long, device=q.device)
        e, t, ids, pen = _penetrations(corners.detach(), q)
        if e.numel() == 0:
            return BlockOverlap(depth, frame, blocks)
        worst = q.new_full((B,), -torch.inf).scatter_reduce(0, e, pen, "amax")
        first = torch.full((B,), e.numel(), dtype=torch.long, device=q.device)
        at = (pen == worst[e]).nonzero().squeeze(-1)
        first = first.scatter_reduce(0, e[at], at, "amin")
        hit = worst > 0
        k = first.clamp_max(e.numel() - 1)
        depth = torch.where(hit, worst, depth)
        frame = torch.where(hit, t[k], frame)
        blocks = torch.where(hit.unsqueeze(-1), ids[k], blocks)
        return BlockOverlap(depth, frame, blocks)


def overlap_penalty(corners: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``sqrt(sum of squared penetration depths)`` (mm) over every output frame and block pair of
    ``q (B, n_t, n, 3)`` (finite) of reference design ``corners`` mm, all batch elements together
    (a scalar): 0 where no blocks overlap, differentiable w.r.t. ``q`` and ``corners``, so an
    optimiser can be steered away from overlapping designs instead of failing on them (the root of a
    sum of squares, as the path cost of Eq. 1)."""
    _, _, _, pen = _penetrations(corners, q)
    return (pen.clamp_min(0.0).square().sum() + 1e-30).sqrt()


#: blocks closer than this at rest (mm) count as touching in the refusal's diagnosis
_TOUCHING_AT_REST_MM = 0.1


def overlap_diagnostics(design: Design, q: torch.Tensor, t: torch.Tensor) -> dict:
    """Diagnostics of :func:`block_overlap` over a whole batch: ``max_block_overlap_mm`` (mm) and,
    where it is positive, where: ``block_overlap_time_s`` (s), ``block_overlap_blocks`` ([a, b]
    ids), ``block_overlap_rest_gap_mm`` (their separation in the reference design, mm) and, for
    batches, ``block_overlap_batch_element``. ``q (B, n_t, n, 3)`` at times ``t`` (s), ``(n_t,)``
    or, when each element has its own frames, ``(B, n_t)``."""
    ov = block_overlap(design.corners, q)
    k = int(ov.depth_mm.argmax())
    out: dict = {"max_block_overlap_mm": float(ov.depth_mm[k])}
    if out["max_block_overlap_mm"] > 0:
        a, b = (int(i) for i in ov.blocks[k])
        ref = design.corners.detach() if design.corners.dim() == 3 else design.corners.detach()[k]
        t = t.detach()  # differentiable output times (a free frequency): a diagnostic needs only the value
        out["block_overlap_time_s"] = float(t[ov.frame[k]] if t.dim() == 1 else t[k, ov.frame[k]])
        out["block_overlap_blocks"] = [a, b]
        out["block_overlap_rest_gap_mm"] = float(convex_separation(ref[a], ref[b]))
        if q.shape[0] > 1:
            out["block_overlap_batch_element"] = k
    return out


def check_overlap(diag: dict, max_overlap_mm: float, scene) -> None:
    """Raise :class:`SimulationError` when ``diag`` (of :func:`overlap_diagnostics`) reports blocks
    of ``scene`` penetrating deeper than ``max_overlap_mm`` (mm), naming time, blocks, depth and the
    likely cause."""
    depth = diag["max_block_overlap_mm"]
    if not depth > max_overlap_mm:
        return
    n_cols = scene.design.n_cols
    a, b = (f"{i} (col {i % n_cols}, row {i // n_cols})" for i in diag["block_overlap_blocks"])
    where = f" of batch element {diag['block_overlap_batch_element']}" if "block_overlap_batch_element" in diag else ""
    gap = diag["block_overlap_rest_gap_mm"]
    if gap < _TOUCHING_AT_REST_MM:
        cause = ("they (nearly) touch at rest, so any load pushes one into the other: keep them apart in the design"
                 " (optimizer.constraints.min_separation_mm > 0)")
    else:
        cause = "the drive amplitude is likely too large (blocks crushing each other): lower it"
        if scene.effect("block_contact") is None:
            cause += " or add the 'block_contact' effect (a penalty force on corners inside other blocks)"
        else:
            cause += " or raise the block_contact stiffness_n_mm (its penetration is force / stiffness)"
        if scene.effect("contact") is None:
            cause += " or add the 'contact' effect (its hinge angle barrier keeps hinged blocks from rotating into each other)"
    raise SimulationError(
        f"blocks overlap: at t = {diag['block_overlap_time_s']:.4g} s, blocks {a} and {b}{where} are {depth:.3g} mm inside each other"
        f" ({gap:.3g} mm apart at rest; tolerance {max_overlap_mm:g} mm); {cause}"
        " (simulate(checks=Checks(max_overlap_mm=None)) or, for `metarobo simulate`, simulation.max_overlap_mm: null only reports it)"
    )
