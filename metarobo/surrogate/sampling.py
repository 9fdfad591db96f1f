"""Design sampling: the smooth corner-offset fields the surrogate's training designs are drawn
from, the manufacturability check of a batch of designs, and candidates drawn like the training
designs (for screening on a surrogate)."""

from __future__ import annotations

import numpy as np
import torch

from metarobo.geometry import Design
from metarobo.optimize import ConstraintSettings, corner_angles_deg, edge_lengths, gap_angles_deg, separations_mm
from metarobo.surrogate.experiment import Experiment, family_bases

__all__ = ["cosine_modes", "draw_candidates", "draw_family_candidates", "feasible", "smooth_field"]


def feasible(design: Design, reference: Design, limits: ConstraintSettings) -> torch.Tensor:
    """Boolean ``(B,)``: which designs of a batch meet the manufacturability limits (corner angle,
    gap angle, edge length, neighbour separation, hinge length ratio against ``reference``: one
    design, or one per design of the batch)."""
    c = design.corners
    ok = torch.ones(c.shape[0], dtype=torch.bool)
    if limits.min_corner_angle_deg is not None:
        ok &= corner_angles_deg(c).flatten(1).amin(1) >= limits.min_corner_angle_deg
    if limits.min_gap_angle_deg is not None:
        ok &= gap_angles_deg(design).flatten(1).amin(1) >= limits.min_gap_angle_deg
    if limits.min_edge_mm is not None:
        ok &= edge_lengths(c).flatten(1).amin(1) >= limits.min_edge_mm
    if limits.min_separation_mm is not None:
        ok &= separations_mm(design).flatten(1).amin(1) >= limits.min_separation_mm
    if limits.hinge_length_ratio is not None:
        ratio = design.hinge_vectors().norm(dim=-1) / reference.hinge_vectors().norm(dim=-1)
        ok &= (ratio.amin(1) >= limits.hinge_length_ratio[0]) & (ratio.amax(1) <= limits.hinge_length_ratio[1])
    return ok


def cosine_modes(n_cols: int, n_rows: int, n_modes: int) -> np.ndarray:
    """``(n_modes^2, n_rows * n_cols)``: ``cos(pi p x) cos(pi q y)`` (p, q < n_modes, peak 1) at the
    block centres, x and y the grid positions scaled to (0, 1), blocks row-major."""
    x = (np.arange(n_cols) + 0.5) / n_cols
    y = (np.arange(n_rows) + 0.5) / n_rows
    return np.stack([np.outer(np.cos(np.pi * q * y), np.cos(np.pi * p * x)).ravel() for p in range(n_modes) for q in range(n_modes)])


def smooth_field(rng: np.random.Generator, n_cols: int, n_rows: int, n_modes: int) -> np.ndarray:
    """A random smooth corner-offset field ``(n_rows * n_cols, 4, 2)`` with unit RMS: cosine modes
    ``cos(pi p x) cos(pi q y)`` (p, q < n_modes) over the grid, with one independent coefficient
    per mode, corner and coordinate (so neighbouring blocks move alike)."""
    basis = cosine_modes(n_cols, n_rows, n_modes)
    coeff = rng.standard_normal((basis.shape[0], 4, 2))
    field_ = np.einsum("mb,mcd->bcd", basis, coeff)
    return field_ / max(float(np.sqrt((field_**2).mean())), 1e-12)


def draw_candidates(exp: Experiment, n: int, seed: int) -> np.ndarray:
    """``n`` designs ``(m, n_blocks, 4, 2)`` mm drawn like the rotating-squares training designs
    (vectorised, no redraws: the ones that fail the constraints are dropped, so ``m <= n``); for
    screening many candidates on a surrogate."""
    return draw_family_candidates(exp, n, seed)[0]


def draw_family_candidates(exp: Experiment, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`draw_candidates`, with the start family of each kept design: (corners ``(m,
    n_blocks, 4, 2)`` mm, indices ``(m,)`` into ``exp.data.families(exp.scene_cfg)``). Each design
    is its family's design plus a perturbation; it is kept when it meets the constraints (the
    hinge-length ratio against its family's design) and, with ``dataset.max_shift_mm``, stays
    within that many mm of its family's design in every corner coordinate."""
    d = exp.data
    rng = np.random.default_rng([seed, 1_000_003])
    ref = exp.reference
    bases = np.stack([design.corners.numpy() for _, design in family_bases(exp)])
    pick = rng.integers(len(bases), size=n)
    fields = np.stack([smooth_field(rng, ref.n_cols, ref.n_rows, d.smooth_modes) for _ in range(n)])
    offset = (1 - d.noise_fraction) * fields + d.noise_fraction * rng.standard_normal(fields.shape)
    shift = rng.uniform(0, d.max_perturbation_mm, size=(n, 1, 1, 1)) * offset
    corners = bases[pick] + shift
    ok = feasible(ref.with_corners(torch.as_tensor(corners)), ref.with_corners(torch.as_tensor(bases[pick])), d.constraints).numpy()
    if d.max_shift_mm is not None:
        ok &= np.abs(shift).reshape(n, -1).max(1) <= d.max_shift_mm
    return corners[ok], pick[ok]
