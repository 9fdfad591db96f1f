"""Block geometry: designs, grid topology, hinges, mass properties, validation, parametrisations.

Conventions (DESIGN.md section 3): a design holds absolute reference corner coordinates in mm,
shape ``(n_blocks, 4, 2)`` (optionally with a leading batch dimension), corners ordered
0 = right, 1 = top, 2 = left, 3 = bottom (counter-clockwise), blocks row-major
(``id = row * n_cols + col``, row 0 at the bottom). Horizontal neighbours are joined from corner 0
of ``(col, row)`` to corner 2 of ``(col + 1, row)``; vertical neighbours from corner 1 of
``(col, row)`` to corner 3 of ``(col, row + 1)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

__all__ = [
    "DEFAULT_AREAL_DENSITY",
    "BondShifts",
    "Design",
    "DesignError",
    "FreeCorners",
    "MassProperties",
    "convex_separation",
    "hinge_topology",
    "mass_properties",
    "rotating_squares",
    "validate",
]

#: PLA plate about 5 mm thick, in Mg/mm^2 (tonne per square millimetre).
DEFAULT_AREAL_DENSITY = 6.18e-9


class DesignError(ValueError):
    """A design that cannot be simulated or manufactured; the message names the block."""


@dataclass(frozen=True)
class Design:
    """Reference geometry of a grid of rigid four-cornered blocks.

    Attributes:
        corners: absolute corner coordinates in mm, ``(n_blocks, 4, 2)`` or ``(batch, n_blocks, 4, 2)``.
            May carry ``requires_grad``; everything derived from it is differentiable.
        n_cols: number of block columns.
        n_rows: number of block rows.
    """

    corners: torch.Tensor
    n_cols: int
    n_rows: int

    def __post_init__(self) -> None:
        c = self.corners
        if not isinstance(c, torch.Tensor):
            object.__setattr__(self, "corners", torch.as_tensor(np.asarray(c), dtype=torch.float64))
            c = self.corners
        if self.n_cols < 1 or self.n_rows < 1:
            raise DesignError(f"grid must have at least 1 x 1 blocks, got {self.n_cols} x {self.n_rows}")
        if c.dim() not in (3, 4) or c.shape[-2:] != (4, 2):
            raise DesignError(f"corners must have shape (n_blocks, 4, 2) or (batch, n_blocks, 4, 2), got {tuple(c.shape)}")
        if c.shape[-3] != self.n_blocks:
            raise DesignError(
                f"grid {self.n_cols} x {self.n_rows} has {self.n_blocks} blocks but corners hold {c.shape[-3]}"
            )

    @property
    def n_blocks(self) -> int:
        return self.n_cols * self.n_rows

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.corners.shape[:-3])

    @property
    def hinges(self) -> torch.Tensor:
        """Hinge list ``(n_hinges, 4)`` of ``(block_a, corner_p, block_b, corner_q)``."""
        return hinge_topology(self.n_cols, self.n_rows)

    @property
    def n_hinges(self) -> int:
        return int(self.hinges.shape[0])

    def block_id(self, col: int, row: int) -> int:
        """Row-major block id of ``(col, row)``; raises on out-of-grid indices."""
        if not (0 <= col < self.n_cols and 0 <= row < self.n_rows):
            raise DesignError(f"block (col={col}, row={row}) is outside the {self.n_cols} x {self.n_rows} grid")
        return row * self.n_cols + col

    def check_block(self, block: int, what: str = "block") -> int:
        """Return ``block`` as int if it is a valid id, else raise naming the problem."""
        b = int(block)
        if b != block or not (0 <= b < self.n_blocks):
            raise DesignError(f"unknown {what} id {block!r}: the {self.n_cols} x {self.n_rows} grid has ids 0..{self.n_blocks - 1}")
        return b

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Design:
        return Design(self.corners.to(dtype=dtype, device=device), self.n_cols, self.n_rows)

    def with_corners(self, corners: torch.Tensor) -> Design:
        return Design(corners, self.n_cols, self.n_rows)

    def hinge_vectors(self) -> torch.Tensor:
        """Reference hinge vectors ``v0 = corner_b,q - corner_a,p`` in mm, ``(..., n_hinges, 2)``."""
        h = self.hinges.to(self.corners.device)
        return self.corners[..., h[:, 2], h[:, 3], :] - self.corners[..., h[:, 0], h[:, 1], :]

    def mass_properties(self, areal_density: float | torch.Tensor = DEFAULT_AREAL_DENSITY) -> MassProperties:
        return mass_properties(self.corners, areal_density)

    def validate(self, min_hinge_length: float = 1e-3) -> Design:
        """Raise :class:`DesignError` naming the first bad block or hinge; return self if valid."""
        validate(self, min_hinge_length=min_hinge_length)
        return self

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Save corners as ``.npy`` (shape (n_blocks, 4, 2)) or ``.csv`` (block,corner,x_mm,y_mm).

        The grid size travels in a ``.npy`` sidecar-free way: ``.npy`` stores (n_rows, n_cols, 4, 2).
        """
        path = Path(path)
        c = self.corners.detach().cpu().numpy()
        if c.ndim != 3:
            raise DesignError("only a single (unbatched) design can be saved")
        if path.suffix == ".npy":
            np.save(path, c.reshape(self.n_rows, self.n_cols, 4, 2))
        elif path.suffix == ".csv":
            rows = ["block,col,row,corner,x_mm,y_mm"]
            for b in range(self.n_blocks):
                for i in range(4):
                    rows.append(f"{b},{b % self.n_cols},{b // self.n_cols},{i},{float(c[b, i, 0])!r},{float(c[b, i, 1])!r}")
            path.write_text("\n".join(rows) + "\n")
        else:
            raise DesignError(f"unknown design file type {path.suffix!r} (use .npy or .csv)")

    @classmethod
    def load(cls, path: str | Path, n_cols: int | None = None, n_rows: int | None = None) -> Design:
        """Load corner coordinates from ``.npy`` ((n_rows, n_cols, 4, 2) or (n_blocks, 4, 2) with
        ``n_cols``/``n_rows`` given) or ``.csv`` (columns block,col,row,corner,x_mm,y_mm)."""
        path = Path(path)
        if not path.exists():
            raise DesignError(f"design file {path} does not exist")
        try:
            if path.suffix == ".npy":
                arr = np.load(path, allow_pickle=False)
                if arr.ndim == 4 and arr.shape[2:] == (4, 2):
                    n_rows, n_cols = arr.shape[0], arr.shape[1]
                    arr = arr.reshape(-1, 4, 2)
                elif arr.ndim == 3 and arr.shape[1:] == (4, 2):
                    if n_cols is None or n_rows is None:
                        raise DesignError(f"{path}: shape (n_blocks, 4, 2) needs n_cols and n_rows")
                else:
                    raise DesignError(f"{path}: expected shape (n_rows, n_cols, 4, 2), got {arr.shape}")
            elif path.suffix == ".csv":
                data = np.genfromtxt(path, delimiter=",", names=True)
                if data.dtype.names is None or not {"block", "col", "row", "corner", "x_mm", "y_mm"} <= set(data.dtype.names):
                    raise DesignError(f"{path}: expected columns block,col,row,corner,x_mm,y_mm")
                data = np.atleast_1d(data)
                n_cols = int(data["col"].max()) + 1
                n_rows = int(data["row"].max()) + 1
                arr = np.full((n_cols * n_rows, 4, 2), np.nan)
                arr[data["block"].astype(int), data["corner"].astype(int), 0] = data["x_mm"]
                arr[data["block"].astype(int), data["corner"].astype(int), 1] = data["y_mm"]
            else:
                raise DesignError(f"unknown design file type {path.suffix!r} (use .npy or .csv)")
        except DesignError:
            raise
        except Exception as exc:  # corrupt file: say which
            raise DesignError(f"could not read design file {path}: {exc}") from exc
        design = cls(torch.as_tensor(arr, dtype=torch.float64), int(n_cols), int(n_rows))
        return design.validate()


def hinge_topology(n_cols: int, n_rows: int) -> torch.Tensor:
    """Hinges of an ``n_cols x n_rows`` grid as ``(n_hinges, 4)`` int64 rows
    ``(block_a, corner_p, block_b, corner_q)``: horizontal hinges first, then vertical."""
    rows = []
    for r in range(n_rows):
        for c in range(n_cols - 1):
            rows.append((r * n_cols + c, 0, r * n_cols + c + 1, 2))
    for r in range(n_rows - 1):
        for c in range(n_cols):
            rows.append((r * n_cols + c, 1, (r + 1) * n_cols + c, 3))
    return torch.tensor(rows, dtype=torch.int64).reshape(-1, 4)


def rotating_squares(
    n_cols: int,
    n_rows: int,
    angle_deg: float = 15.0,
    spacing: float = 15.0,
    hinge_ratio: float = 0.15,
    dtype: torch.dtype = torch.float64,
) -> Design:
    """Rotating-squares design: square blocks centred on ``(i a, j a)`` mm, turned by ``-angle``
    where ``i + j`` is even and ``+angle`` where odd, half-diagonal ``(a - l) / (2 cos angle)`` with
    hinge length ``l = hinge_ratio * a``."""
    if spacing <= 0 or not (0 < hinge_ratio < 1):
        raise DesignError(f"need spacing > 0 and 0 < hinge_ratio < 1, got {spacing}, {hinge_ratio}")
    alpha = math.radians(angle_deg)
    if not (0 <= abs(alpha) < math.pi / 4):
        raise DesignError(f"rotating-squares angle must be within (-45, 45) degrees, got {angle_deg}")
    h = (spacing - hinge_ratio * spacing) / (2 * math.cos(alpha))
    grid_i, grid_j = np.meshgrid(np.arange(n_cols), np.arange(n_rows))  # (rows, cols)
    ii, jj = grid_i.ravel(), grid_j.ravel()
    rot = np.where((ii + jj) % 2 == 0, -alpha, alpha)
    base = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi
    ang = base[None, :] + rot[:, None]
    corners = np.stack(
        [ii[:, None] * spacing + h * np.cos(ang), jj[:, None] * spacing + h * np.sin(ang)], axis=-1
    )
    return Design(torch.as_tensor(corners, dtype=dtype), n_cols, n_rows)


@dataclass(frozen=True)
class MassProperties:
    """Per-block area (mm^2), centroid (mm), mass (Mg) and polar moment about the centroid (Mg mm^2)."""

    area: torch.Tensor
    centroid: torch.Tensor
    mass: torch.Tensor
    inertia: torch.Tensor


def mass_properties(corners: torch.Tensor, areal_density: float | torch.Tensor = DEFAULT_AREAL_DENSITY) -> MassProperties:
    """Polygon (shoelace) area, centroid and polar second moment of each block.

    ``corners``: ``(..., n_blocks, 4, 2)`` mm; ``areal_density``: Mg/mm^2 (scalar or per block).
    """
    x, y = corners[..., 0], corners[..., 1]
    x1, y1 = torch.roll(x, -1, dims=-1), torch.roll(y, -1, dims=-1)
    cr = x * y1 - x1 * y
    area = 0.5 * cr.sum(-1)
    cx = ((x + x1) * cr).sum(-1) / (6 * area)
    cy = ((y + y1) * cr).sum(-1) / (6 * area)
    # polar moment about the origin, then shifted to the centroid (parallel axis theorem)
    ixx = ((y * y + y * y1 + y1 * y1) * cr).sum(-1) / 12
    iyy = ((x * x + x * x1 + x1 * x1) * cr).sum(-1) / 12
    j0 = ixx + iyy
    j = j0 - area * (cx * cx + cy * cy)
    rho = torch.as_tensor(areal_density, dtype=corners.dtype, device=corners.device)
    return MassProperties(area=area, centroid=torch.stack([cx, cy], -1), mass=rho * area, inertia=rho * j)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _segments_intersect(p1, p2, p3, p4) -> torch.Tensor:
    """Proper intersection of segments p1-p2 and p3-p4 (strict, touching ends do not count)."""
    d1 = _cross(p2 - p1, p3 - p1)
    d2 = _cross(p2 - p1, p4 - p1)
    d3 = _cross(p4 - p3, p1 - p3)
    d4 = _cross(p4 - p3, p2 - p3)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def convex_separation(pa: torch.Tensor, pb: torch.Tensor) -> torch.Tensor:
    """Signed separation (mm) of pairs of convex CCW quads ``pa``, ``pb`` ``(..., 4, 2)`` mm,
    ``(...)``: the largest gap between their projections over the edge normals of both
    (separating-axis theorem). Positive iff the quads are disjoint (then a lower bound on their
    distance); negative when they overlap, and then minus the penetration depth (the shortest
    translation that separates them)."""
    edges = torch.cat([torch.roll(pa, -1, -2) - pa, torch.roll(pb, -1, -2) - pb], -2)  # (..., 8, 2)
    normals = edges.flip(-1) * edges.new_tensor([1.0, -1.0])
    normals = (normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-300)).unsqueeze(-2)  # (..., 8 axes, 1, 2)
    proj_a = (normals * pa.unsqueeze(-3)).sum(-1)  # (..., 8 axes, 4 corners); elementwise: tiny matmuls are slow
    proj_b = (normals * pb.unsqueeze(-3)).sum(-1)
    gap = torch.maximum(proj_b.amin(-1) - proj_a.amax(-1), proj_a.amin(-1) - proj_b.amax(-1))
    return gap.amax(-1)


def _neighbour_pairs(n_cols: int, n_rows: int) -> torch.Tensor:
    pairs = []
    for r in range(n_rows):
        for c in range(n_cols):
            b = r * n_cols + c
            for dc, dr in ((1, 0), (0, 1), (1, 1), (-1, 1)):
                cc, rr = c + dc, r + dr
                if 0 <= cc < n_cols and 0 <= rr < n_rows:
                    pairs.append((b, rr * n_cols + cc))
    return torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)


def validate(design: Design, min_hinge_length: float = 1e-3, overlap_tol: float = 1e-9) -> None:
    """Check a design and raise :class:`DesignError` naming the first offending block or hinge.

    Rejects NaN/inf coordinates, clockwise, self-intersecting and non-convex blocks, overlapping
    neighbours (including diagonal ones) and hinges shorter than ``min_hinge_length`` mm.
    """
    c = design.corners.detach()
    flat = c.reshape(-1, design.n_blocks, 4, 2)
    prefix = (lambda i: f"design {i} of the batch: ") if flat.shape[0] > 1 else (lambda i: "")

    def block_name(b: int) -> str:
        return f"block {b} (col {b % design.n_cols}, row {b // design.n_cols})"

    bad = ~torch.isfinite(flat).all(-1).all(-1)
    if bad.any():
        i, b = [int(v) for v in bad.nonzero()[0]]
        raise DesignError(f"{prefix(i)}{block_name(b)} has non-finite (NaN or inf) corner coordinates")
    edges = torch.roll(flat, -1, dims=-2) - flat
    turn = _cross(edges, torch.roll(edges, -1, dims=-2))  # (D, n, 4)
    area = 0.5 * _cross(flat, torch.roll(flat, -1, dims=-2)).sum(-1)
    self_x = _segments_intersect(flat[..., 0, :], flat[..., 1, :], flat[..., 2, :], flat[..., 3, :]) | _segments_intersect(
        flat[..., 1, :], flat[..., 2, :], flat[..., 3, :], flat[..., 0, :]
    )
    for i in range(flat.shape[0]):
        si = self_x[i].nonzero()
        if si.numel():
            raise DesignError(f"{prefix(i)}{block_name(int(si[0]))} is self-intersecting (its edges cross)")
        cw = (area[i] <= 0).nonzero()
        if cw.numel():
            raise DesignError(
                f"{prefix(i)}{block_name(int(cw[0]))} is clockwise or degenerate (signed area {float(area[i, cw[0]]):.4g} mm^2);"
                " corners must be ordered right, top, left, bottom (counter-clockwise)"
            )
        nc = (turn[i] <= 0).any(-1).nonzero()
        if nc.numel():
            raise DesignError(f"{prefix(i)}{block_name(int(nc[0]))} is non-convex (a corner angle is 180 degrees or more)")
    h = design.hinges.to(c.device)
    v0 = flat[:, h[:, 2], h[:, 3]] - flat[:, h[:, 0], h[:, 1]]
    l0 = v0.norm(dim=-1)
    short = (l0 < min_hinge_length).nonzero()
    if short.numel():
        i, k = int(short[0, 0]), int(short[0, 1])
        a, b = int(h[k, 0]), int(h[k, 2])
        raise DesignError(
            f"{prefix(i)}hinge {k} between {block_name(a)} and {block_name(b)} has length {float(l0[i, k]):.3g} mm,"
            f" below the minimum {min_hinge_length} mm"
        )
    pairs = _neighbour_pairs(design.n_cols, design.n_rows).to(c.device)
    if pairs.numel():
        hit = (convex_separation(flat[:, pairs[:, 0]], flat[:, pairs[:, 1]]) < -overlap_tol).nonzero()
        if hit.numel():
            i, k = int(hit[0, 0]), int(hit[0, 1])
            raise DesignError(f"{prefix(i)}{block_name(int(pairs[k, 0]))} overlaps its neighbour {block_name(int(pairs[k, 1]))}")


# ---------------------------------------------------------------------------- parametrisations
class FreeCorners:
    """Design vector = every corner coordinate (8 per block), in mm."""

    def __init__(self, base: Design):
        self.base = base

    @property
    def size(self) -> int:
        return self.base.n_blocks * 8

    def to_vector(self, design: Design | None = None) -> torch.Tensor:
        return (design or self.base).corners.reshape(*((design or self.base).batch_shape), -1)

    def to_design(self, x: torch.Tensor) -> Design:
        return self.base.with_corners(x.reshape(*x.shape[:-1], self.base.n_blocks, 4, 2))


class BondShifts:
    """Bond-shift parametrisation (as in the public DifFlexMM code): one 2-vector per hinge moves
    both corners of that hinge together (keeping its reference vector v0), and each corner that
    belongs to no hinge (the outer boundary) gets its own 2-vector. Vector = shifts in mm."""

    def __init__(self, base: Design):
        self.base = base
        n = base.n_blocks
        h = base.hinges
        owner = torch.full((n * 4,), -1, dtype=torch.int64)
        owner[h[:, 0] * 4 + h[:, 1]] = torch.arange(h.shape[0])
        owner[h[:, 2] * 4 + h[:, 3]] = torch.arange(h.shape[0])
        free = (owner < 0).nonzero().squeeze(-1)
        owner[free] = h.shape[0] + torch.arange(free.numel())
        self._owner = owner  # corner (flat) -> parameter slot
        self._n_slots = h.shape[0] + free.numel()

    @property
    def size(self) -> int:
        return self._n_slots * 2

    def to_vector(self, design: Design | None = None) -> torch.Tensor:
        """Zero shift reproduces the base design."""
        ref = self.base.corners
        return torch.zeros(*self.base.batch_shape, self.size, dtype=ref.dtype, device=ref.device)

    def to_design(self, x: torch.Tensor) -> Design:
        shifts = x.reshape(*x.shape[:-1], self._n_slots, 2)
        per_corner = shifts[..., self._owner.to(x.device), :]
        corners = self.base.corners + per_corner.reshape(*x.shape[:-1], self.base.n_blocks, 4, 2)
        return self.base.with_corners(corners)
