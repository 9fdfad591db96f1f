"""Fabrication export: print-ready layouts and bodies for dual-material printed designs.

Physical picture (thesis): PLA blocks, each hinge a TPU strip printed into a slit in the PLA so
that it is held inside the two blocks it joins, steel pins in holes at the actuated blocks, a
200 x 200 mm print bed. All lengths are in mm and in the design's own coordinates (nothing is
moved, so exported layouts read back to the exact design).

Hinge strip of hinge ``(a, p, b, q)``: a band of width ``hinge_width`` along the line from corner
``p`` of block ``a`` to corner ``q`` of block ``b`` (the bare hinge), continued by ``anchor`` into
each block along the bisector of the corner it leaves from (round bends at the corners). Between
the blocks the TPU is the bare hinge; inside them it fills a slit (the strip footprint grown by
``clearance``) cut through the bottom ``hinge_thickness + clearance`` of the plate (both bodies sit on the bed at z = 0).

Outputs: ``layout.svg`` / ``layout.dxf`` (blocks, strips, holes, clamp tabs, optional labels),
``pla.stl`` / ``tpu.stl`` and ``design.3mf`` (two named objects, PLA and TPU, one filament each),
``report.json`` (manufacturability) and ``layout.png``. :func:`read_layout` reads the SVG or DXF
block outlines back into a :class:`~metarobo.geometry.Design`.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import asdict, dataclass, field
from functools import cached_property
from itertools import combinations
from pathlib import Path

import numpy as np
import torch
import trimesh
from manifold3d import CrossSection, Manifold
from shapely import STRtree
from shapely.geometry import LineString, MultiPolygon, Point, Polygon
from shapely.geometry.polygon import orient
from shapely.ops import unary_union

from metarobo.errors import ConfigError
from metarobo.geometry import Design, DesignError, _neighbour_pairs
from metarobo.outputs import prepare_out_dir, write_json

__all__ = [
    "FORMATS",
    "SI_PIN_DIAMETERS_MM",
    "Bodies",
    "ExportResult",
    "FabricationParams",
    "HingeStrip",
    "Layout",
    "build_bodies",
    "build_layout",
    "check_printable",
    "export",
    "load_design_input",
    "manufacturability_report",
    "parse_formats",
    "plot_layout",
    "read_layout",
    "si_pins",
    "write_3mf",
    "write_dxf",
    "write_stl",
    "write_svg",
]

#: export formats and the files each one writes
FORMATS: dict[str, tuple[str, ...]] = {
    "svg": ("layout.svg",),
    "dxf": ("layout.dxf",),
    "stl": ("pla.stl", "tpu.stl"),
    "3mf": ("design.3mf",),
}

#: pin-hole diameters (mm) of the SI assembly: first and second actuated block
SI_PIN_DIAMETERS_MM = (1.6, 2.0)

_DXF_APPID = "METAROBO"
_SVG_NS = "http://www.w3.org/2000/svg"
_CIRCLE_QUAD_SEGS = 16  # polygon approximation of holes: 64 segments
_CUT_MARGIN = 1.0  # mm: slit cutters reach this far past the plate faces they cut through


@dataclass(frozen=True)
class FabricationParams:
    """Fabrication parameters, all lengths in mm.

    Attributes:
        plate_thickness: PLA plate thickness (z height of the blocks), 5 mm.
        hinge_width: TPU strip width measured across the hinge, 1 mm.
        hinge_thickness: TPU strip height in z; ``None`` = ``plate_thickness`` (through-thickness).
        anchor: how far each strip reaches past its corner into each of the two blocks, 2 mm.
        clearance: gap between strip and slit; the slit is the strip footprint grown by this, 0 mm.
        pins: pin holes ``(block_id, diameter_mm)`` at block centroids; none by default. The SI
            assembly uses 1.6 mm and 2 mm at the two actuated blocks (see :func:`si_pins`).
        clamp_tabs: block ids that get a rectangular clamp tab pointing out of the grid.
        clamp_tab_length: how far a clamp tab reaches past the block outline, 5 mm.
        clamp_tab_width: clamp tab width, 4 mm.
        nozzle: nozzle width, the thinnest printable wall or gap, 0.4 mm.
        bed: print bed ``(width, depth)``, 200 x 200 mm.
    """

    plate_thickness: float = 5.0
    hinge_width: float = 1.0
    hinge_thickness: float | None = None
    anchor: float = 2.0
    clearance: float = 0.0
    pins: tuple[tuple[int, float], ...] = ()
    clamp_tabs: tuple[int, ...] = ()
    clamp_tab_length: float = 5.0
    clamp_tab_width: float = 4.0
    nozzle: float = 0.4
    bed: tuple[float, float] = (200.0, 200.0)

    def __post_init__(self) -> None:
        positive = {
            "plate_thickness": self.plate_thickness,
            "hinge_width": self.hinge_width,
            "hinge_thickness": self.strip_height,
            "clamp_tab_length": self.clamp_tab_length,
            "clamp_tab_width": self.clamp_tab_width,
            "nozzle": self.nozzle,
            "bed": min(self.bed),
        }
        for name, value in positive.items():
            if not value > 0:
                raise ConfigError(f"fabrication parameter {name} must be > 0 mm, got {value}")
        for name in ("anchor", "clearance"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"fabrication parameter {name} must be >= 0 mm, got {getattr(self, name)}")
        if self.strip_height > self.plate_thickness:
            raise ConfigError(
                f"hinge_thickness {self.strip_height} mm exceeds plate_thickness {self.plate_thickness} mm"
            )
        for block, diameter in self.pins:
            if not diameter > 0:
                raise ConfigError(f"pin hole in block {block}: diameter must be > 0 mm, got {diameter}")

    @property
    def strip_height(self) -> float:
        """TPU strip height in z (mm)."""
        return self.plate_thickness if self.hinge_thickness is None else self.hinge_thickness

    @property
    def slit_top(self) -> float:
        """Top of the slit cut into the PLA (mm above the bed), at most the plate top."""
        return min(self.strip_height + self.clearance, self.plate_thickness)


@dataclass(frozen=True)
class HingeStrip:
    """One hinge's TPU strip and the slit it fills (2-D footprints, mm).

    Attributes:
        hinge: hinge index in ``design.hinges``.
        blocks: ``(block_a, block_b)`` it joins.
        length: bare hinge length, corner to corner (mm).
        strip: TPU footprint.
        slit: strip footprint grown by the clearance.
        ends: the slit's inner end caps in block a and block b.
    """

    hinge: int
    blocks: tuple[int, int]
    length: float
    strip: Polygon
    slit: Polygon
    ends: tuple[LineString, LineString]


@dataclass(frozen=True)
class Layout:
    """The 2-D fabrication layout of a design (mm).

    Attributes:
        design: the design exported (unbatched, detached, float64 on the CPU).
        params: fabrication parameters.
        blocks: design block outlines, by block id.
        tabs: clamp tab rectangles by block id.
        holes: pin-hole circles (polygons) by block id, with their diameters in ``hole_diameters``.
        strips: one :class:`HingeStrip` per hinge.
    """

    design: Design
    params: FabricationParams
    blocks: list[Polygon]
    tabs: dict[int, Polygon]
    holes: dict[int, Polygon]
    hole_diameters: dict[int, float]
    strips: list[HingeStrip]

    def outline(self, block: int) -> Polygon:
        """PLA outline of ``block`` before cuts: the design block plus its clamp tab."""
        tab = self.tabs.get(block)
        return self.blocks[block] if tab is None else unary_union([self.blocks[block], tab])

    @cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of everything printed (mm)."""
        return unary_union(self.blocks + list(self.tabs.values()) + [s.strip for s in self.strips]).bounds

    @property
    def extent(self) -> tuple[float, float]:
        """Printed width and depth (mm)."""
        x0, y0, x1, y1 = self.bounds
        return (x1 - x0, y1 - y0)


@dataclass(frozen=True)
class Bodies:
    """The two printed bodies as watertight meshes (mm)."""

    pla: trimesh.Trimesh
    tpu: trimesh.Trimesh
    overlap_mm3: float


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export` wrote and measured."""

    out_dir: Path
    files: list[Path]
    report: dict = field(repr=False)
    seconds: float = 0.0


# ---------------------------------------------------------------------------- inputs
def load_design_input(path: str | Path) -> Design:
    """Load a design file (``.npy``/``.csv``) or a run folder holding ``design.npy`` (or
    ``design_optimized.npy``); a run folder's ``config.yaml`` may give ``n_cols``/``n_rows``
    (top level or under ``design:``) for ``(n_blocks, 4, 2)`` arrays."""
    path = Path(path)
    if not path.is_dir():
        return Design.load(path)
    for name in ("design.npy", "design_optimized.npy"):
        if (path / name).exists():
            return Design.load(path / name, **_grid_from_config(path / "config.yaml"))
    raise DesignError(f"run folder {path} holds neither design.npy nor design_optimized.npy")


def _grid_from_config(path: Path) -> dict[str, int]:
    """``n_cols``/``n_rows`` from a run's ``config.yaml`` when present, else ``{}``."""
    if not path.exists():
        return {}
    from metarobo.config import read_config

    cfg = read_config(path)[0]
    section = cfg.get("design") if isinstance(cfg.get("design"), dict) else cfg
    grid = {k: section[k] for k in ("n_cols", "n_rows") if k in section}
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in grid.values()):
        raise ConfigError(f"{path}: n_cols and n_rows must be whole numbers >= 1, got {grid}")
    return grid


def parse_formats(values: list[str] | None) -> tuple[str, ...]:
    """Formats from repeatable / comma-separated values (``None`` = all), in canonical order."""
    if not values:
        return tuple(FORMATS)
    asked = {v.strip().lower() for value in values for v in value.split(",") if v.strip()}
    unknown = sorted(asked - set(FORMATS))
    if unknown:
        raise ConfigError(f"unknown export format(s) {', '.join(unknown)}; choose from {', '.join(FORMATS)}")
    return tuple(f for f in FORMATS if f in asked)


def actuated_blocks(path: str | Path) -> list[int]:
    """Blocks a run folder's ``config.yaml`` drives (drives, then both ends of each strut), in
    order; empty for a design file or a folder without a config."""
    from metarobo.config import load_checked
    from metarobo.scene import scene_from_config

    config = Path(path) / "config.yaml"
    if not Path(path).is_dir() or not config.exists():
        return []
    scene = scene_from_config(load_checked(config, "experiment"))
    blocks = [d.block for d in scene.drives] + [b for st in scene.struts for b in (st.block_a, st.block_b)]
    return list(dict.fromkeys(blocks))


def si_pins(actuated: list[int]) -> tuple[tuple[int, float], ...]:
    """SI pin holes for the actuated blocks: the first gets 1.6 mm, the second 2 mm."""
    if len(actuated) > len(SI_PIN_DIAMETERS_MM):
        raise ConfigError(
            f"the SI assembly has {len(SI_PIN_DIAMETERS_MM)} actuated blocks, got {len(actuated)}: {actuated}"
        )
    return tuple(zip(actuated, SI_PIN_DIAMETERS_MM))


# ---------------------------------------------------------------------------- 2-D layout
def _rectangle(start: np.ndarray, end: np.ndarray, extend: float, half_width: float) -> tuple[Polygon, LineString, LineString]:
    """Rectangle along ``start -> end`` grown by ``extend`` past both ends and ``half_width``
    to each side (mm); also its end caps at the ``start`` and ``end`` sides."""
    d = (end - start) / np.linalg.norm(end - start)
    n = np.array([-d[1], d[0]]) * half_width
    s, e = start - extend * d, end + extend * d
    cap_s, cap_e = LineString([s - n, s + n]), LineString([e - n, e + n])
    return Polygon([s - n, e - n, e + n, s + n]), cap_s, cap_e


def _into_block(corners: np.ndarray, block: int, corner: int) -> np.ndarray:
    """Unit vector from a block's corner into the block along the bisector of its corner angle."""
    c = corners[block]
    u1, u2 = c[(corner - 1) % 4] - c[corner], c[(corner + 1) % 4] - c[corner]
    d = u1 / np.linalg.norm(u1) + u2 / np.linalg.norm(u2)
    return d / np.linalg.norm(d)


def _strip_path(start: np.ndarray, end: np.ndarray, into_a: np.ndarray, into_b: np.ndarray, reach: float) -> np.ndarray:
    """Centre line of a hinge strip (mm): ``reach`` into block a along ``into_a`` (its corner's
    bisector), the bare hinge from ``start`` (corner p) to ``end`` (corner q), ``reach`` into block
    b along ``into_b``. The bisector keeps the anchor inside the block whatever way the hinge
    points (an optimised design turns its hinges by up to 90 degrees against the corners they
    join) and the PLA beside it as thick as the corner angle allows."""
    return np.stack([start + reach * into_a, start, end, end + reach * into_b])


def _strip_polygon(path: np.ndarray, half_width: float) -> tuple[Polygon, LineString, LineString]:
    """Footprint of a strip along ``path`` (flat ends, round bends) and its end caps (mm)."""
    poly = LineString(path).buffer(half_width, cap_style="flat", join_style="round", quad_segs=8)
    caps = []
    for tip, inner in ((path[0], path[1]), (path[-1], path[-2])):
        d = (tip - inner) / np.linalg.norm(tip - inner)
        n = np.array([-d[1], d[0]]) * half_width
        caps.append(LineString([tip - n, tip + n]))
    return poly, caps[0], caps[1]


def _hinge_strips(corners: np.ndarray, hinges: np.ndarray, params: FabricationParams) -> list[HingeStrip]:
    strips = []
    half = params.hinge_width / 2
    for k, hinge in enumerate(hinges):
        a, p, b, q = (int(v) for v in hinge)
        ends = (corners[a, p], corners[b, q], _into_block(corners, a, p), _into_block(corners, b, q))
        strip, _, _ = _strip_polygon(_strip_path(*ends, params.anchor), half)
        slit, cap_a, cap_b = _strip_polygon(_strip_path(*ends, params.anchor + params.clearance), half + params.clearance)
        length = float(np.linalg.norm(ends[1] - ends[0]))
        strips.append(HingeStrip(k, (a, b), length, strip, slit, (cap_a, cap_b)))
    return strips


def _clamp_tab(design: Design, block: Polygon, block_id: int, params: FabricationParams) -> Polygon:
    """Rectangle from the block centroid outward (away from the grid, diagonal at grid corners)
    reaching ``clamp_tab_length`` past the block outline."""
    col, row = block_id % design.n_cols, block_id // design.n_cols
    direction = np.array(
        [(col == design.n_cols - 1) - (col == 0), (row == design.n_rows - 1) - (row == 0)], dtype=float
    )
    if not direction.any():
        raise DesignError(f"clamp tab on block {block_id} (col {col}, row {row}): the block is not on the grid boundary")
    direction /= np.linalg.norm(direction)
    centre = np.array(block.centroid.coords[0])
    x0, y0, x1, y1 = block.bounds
    reach = math.hypot(x1 - x0, y1 - y0)
    ray = LineString([centre, centre + reach * direction])
    inside = block.intersection(ray).length
    tab, _, _ = _rectangle(centre, centre + (inside + params.clamp_tab_length) * direction, 0.0, params.clamp_tab_width / 2)
    return tab


def build_layout(design: Design, params: FabricationParams | None = None) -> Layout:
    """Build the 2-D layout of ``design``; raises :class:`DesignError` for unknown block ids,
    pin holes that do not fit their block and clamp tabs that would hit another block."""
    params = params or FabricationParams()
    if design.batch_shape:
        raise DesignError("only a single (unbatched) design can be exported")
    design = design.with_corners(design.corners.detach().to(device="cpu", dtype=torch.float64)).validate()
    corners = design.corners.numpy()
    blocks = [Polygon(c) for c in corners]
    strips = _hinge_strips(corners, design.hinges.numpy(), params)
    tabs = {}
    for b in params.clamp_tabs:
        b = design.check_block(b, "clamp-tab block")
        tabs[b] = _clamp_tab(design, blocks[b], b, params)
        hit = [o for o, poly in enumerate(blocks) if o != b and poly.intersects(tabs[b])]
        if hit:
            raise DesignError(f"clamp tab on block {b} would run into block(s) {hit}")
    holes, diameters = {}, {}
    for b, diameter in params.pins:
        b = design.check_block(b, "pin block")
        if b in holes:
            raise DesignError(f"block {b} is given two pin holes ({diameters[b]} mm and {diameter} mm)")
        holes[b] = Point(blocks[b].centroid).buffer(diameter / 2, quad_segs=_CIRCLE_QUAD_SEGS)
        diameters[b] = float(diameter)
    layout = Layout(design, params, blocks, tabs, holes, diameters, strips)
    _check_holes(layout)
    return layout


def _check_holes(layout: Layout) -> None:
    """Raise :class:`DesignError` for a pin hole that leaves its block or cuts into a slit."""
    for b, hole in layout.holes.items():
        d = layout.hole_diameters[b]
        block = layout.blocks[b]
        if not block.contains(hole):
            room = block.exterior.distance(block.centroid)
            raise DesignError(
                f"pin hole of {d:g} mm in block {b} does not fit: the block centroid is only {room:.3g} mm"
                f" from the block edge (needs more than {d / 2:g} mm)"
            )
        cut = [s.hinge for s in layout.strips if s.slit.intersects(hole)]
        if cut:
            raise DesignError(f"pin hole of {d:g} mm in block {b} cuts into the slit of hinge(s) {cut}")


def _slits_by_block(layout: Layout) -> list[list[HingeStrip]]:
    """The strips whose slits cut each block's outline."""
    tree = STRtree([s.slit for s in layout.strips])
    return [
        [layout.strips[i] for i in sorted(tree.query(layout.outline(b), predicate="intersects"))]
        for b in range(layout.design.n_blocks)
    ]


def _pla_regions(layout: Layout, slits: list[list[HingeStrip]]) -> list[Polygon | MultiPolygon]:
    """Each block's PLA in the slit layers: outline minus its slits and pin hole (mm)."""
    regions = []
    for b, cutting in enumerate(slits):
        cuts = [s.slit for s in cutting] + ([layout.holes[b]] if b in layout.holes else [])
        regions.append(layout.outline(b).difference(unary_union(cuts)) if cuts else layout.outline(b))
    return regions


def check_printable(layout: Layout) -> None:
    """Raise :class:`DesignError` if the layout does not fit the print bed (either orientation)."""
    if not _fits(layout.extent, layout.params.bed):
        (ex, ey), (bx, by) = layout.extent, layout.params.bed
        raise DesignError(
            f"design extent {ex:.1f} x {ey:.1f} mm does not fit the {bx:g} x {by:g} mm print bed"
            f" (blocks 0..{layout.design.n_blocks - 1}); scale the design down or split it"
        )


def _fits(extent: tuple[float, float], bed: tuple[float, float]) -> bool:
    (ex, ey), (bx, by) = extent, bed
    return (ex <= bx and ey <= by) or (ex <= by and ey <= bx)


# ---------------------------------------------------------------------------- 3-D bodies
def _cross_section(geom: Polygon | MultiPolygon) -> CrossSection:
    parts = geom.geoms if isinstance(geom, MultiPolygon) else [geom]
    contours = []
    for poly in parts:
        poly = orient(poly)  # exterior CCW, holes CW
        contours.append(np.asarray(poly.exterior.coords)[:-1])
        contours.extend(np.asarray(r.coords)[:-1] for r in poly.interiors)
    return CrossSection(contours)  # default fill rule Positive: exteriors CCW (+1), holes CW (0)


def _prism(geom: Polygon | MultiPolygon, z0: float, z1: float) -> Manifold:
    return Manifold.extrude(_cross_section(geom), z1 - z0).translate((0.0, 0.0, z0))


def _to_trimesh(body: Manifold) -> trimesh.Trimesh:
    mesh = body.to_mesh64()
    return trimesh.Trimesh(
        vertices=np.asarray(mesh.vert_properties)[:, :3], faces=np.asarray(mesh.tri_verts), process=True
    )


def build_bodies(layout: Layout) -> Bodies:
    """PLA body = outlines extruded to the plate thickness, minus pin holes (through) and slits
    (from the bed up to ``slit_top``); TPU body = strips extruded to the hinge thickness."""
    p = layout.params
    outlines = unary_union([layout.outline(b) for b in range(layout.design.n_blocks)])
    plate = outlines.difference(unary_union(list(layout.holes.values()))) if layout.holes else outlines
    slit_top = p.slit_top if p.slit_top < p.plate_thickness else p.plate_thickness + _CUT_MARGIN
    pla = _prism(plate, 0.0, p.plate_thickness) - _prism(
        unary_union([s.slit for s in layout.strips]), -_CUT_MARGIN, slit_top
    )
    tpu = _prism(unary_union([s.strip for s in layout.strips]), 0.0, p.strip_height)
    return Bodies(_to_trimesh(pla), _to_trimesh(tpu), float((pla ^ tpu).volume()))


# ---------------------------------------------------------------------------- report
def _warning(kind: str, message: str, value_mm: float | None = None, **where: object) -> dict:
    """One report warning: its kind, the blocks/hinge it names, the measured mm and a message."""
    return {"kind": kind, **where, "value_mm": value_mm, "message": message}


@dataclass(frozen=True)
class _Wall:
    mm: float
    what: str
    block: int
    hinge: int | None = None


def _block_walls(layout: Layout, b: int, cutting: list[HingeStrip]) -> tuple[list[_Wall], list[dict]]:
    """PLA walls of block ``b`` (anchor ends, slit to slit, around its pin hole) and warnings for
    slits that leave the block or cut into a block they do not join."""
    outline = layout.outline(b)
    own = [s for s in cutting if b in s.blocks]
    warnings = [
        _warning("foreign_slit", f"slit of hinge {s.hinge} cuts into block {b}, which it does not join", hinge=s.hinge, blocks=[b])
        for s in cutting
        if b not in s.blocks
    ]
    walls = []
    for s in own:
        end = s.ends[s.blocks.index(b)]
        if outline.covers(end):
            walls.append(_Wall(end.distance(outline.exterior), f"at the anchor end of hinge {s.hinge}", b, s.hinge))
        else:
            warnings.append(_warning(
                "anchor_leaves_block",
                f"hinge {s.hinge}: its {layout.params.anchor:g} mm anchor leaves block {b}"
                " (hinge too short for its anchor or block too small)",
                hinge=s.hinge, blocks=[b],
            ))
    walls += [_Wall(s.slit.distance(t.slit), f"between the slits of hinges {s.hinge} and {t.hinge}", b, s.hinge)
              for s, t in combinations(own, 2)]
    if b in layout.holes:
        hole = layout.holes[b]
        walls.append(_Wall(hole.distance(outline.exterior), "around the pin hole", b))
        walls += [_Wall(hole.distance(s.slit), f"between the pin hole and the slit of hinge {s.hinge}", b, s.hinge) for s in own]
    return walls, warnings


def _walls(layout: Layout, slits: list[list[HingeStrip]]) -> tuple[float | None, list[dict]]:
    """Thinnest PLA wall (mm) over all blocks, with warnings for walls below the nozzle. The
    tapering wedge where a strip side crosses the block edge at its corner is not counted."""
    nozzle = layout.params.nozzle
    walls, warnings = [], []
    for b, cutting in enumerate(slits):
        block_walls, block_warnings = _block_walls(layout, b, cutting)
        walls += block_walls
        warnings += block_warnings
    for w in walls:
        if w.mm < nozzle:
            where = {"blocks": [w.block]} | ({} if w.hinge is None else {"hinge": w.hinge})
            message = f"block {w.block}: PLA wall {w.what} is {w.mm:.3g} mm, thinner than the {nozzle:g} mm nozzle"
            warnings.append(_warning("thin_wall", message, w.mm, **where))
    return (min(w.mm for w in walls) if walls else None), warnings


def _gaps(layout: Layout, regions: list[Polygon | MultiPolygon]) -> tuple[float | None, list[dict]]:
    """Narrowest gap (mm) between neighbouring (also diagonal) blocks' PLA; the slits are cut
    away, so the hinges joining them are excluded. Warnings for gaps below the nozzle."""
    nozzle = layout.params.nozzle
    pairs = _neighbour_pairs(layout.design.n_cols, layout.design.n_rows).tolist()
    gaps = [(float(regions[a].distance(regions[b])), a, b) for a, b in pairs]
    warnings = [
        _warning("narrow_gap", f"blocks {a} and {b}: PLA gap {mm:.3g} mm is narrower than the {nozzle:g} mm nozzle",
                 mm, blocks=[a, b])
        for mm, a, b in gaps
        if mm < nozzle
    ]
    return (min(g[0] for g in gaps) if gaps else None), warnings


def _changed_blocks(layout: Layout, regions: list[Polygon | MultiPolygon]) -> list[dict]:
    """Blocks whose printed PLA differs from the design beyond slits and holes."""
    warnings = [
        _warning("block_changed", f"block {b}: outline changed by a {layout.params.clamp_tab_length:g} mm clamp tab", blocks=[b])
        for b in sorted(layout.tabs)
    ]
    warnings += [
        _warning("block_changed", f"block {b}: slits and holes split its PLA into {len(r.geoms)} pieces", blocks=[b])
        for b, r in enumerate(regions)
        if isinstance(r, MultiPolygon)
    ]
    return warnings


def _short_hinges(layout: Layout) -> list[dict]:
    """Hinges whose bare TPU length (corner to corner) is below the nozzle width."""
    nozzle = layout.params.nozzle
    return [
        _warning("short_hinge",
                 f"hinge {s.hinge} (blocks {s.blocks[0]}-{s.blocks[1]}): bare length {s.length:.3g} mm"
                 f" is shorter than the {nozzle:g} mm nozzle",
                 s.length, hinge=s.hinge, blocks=list(s.blocks))
        for s in layout.strips
        if s.length < nozzle
    ]


def manufacturability_report(layout: Layout, bodies: Bodies) -> dict:
    """Bed fit, extent, thinnest wall, narrowest gap, body volumes (mm, mm^3) and warnings."""
    p = layout.params
    slits = _slits_by_block(layout)
    regions = _pla_regions(layout, slits)
    min_wall, wall_warnings = _walls(layout, slits)
    min_gap, gap_warnings = _gaps(layout, regions)
    warnings = wall_warnings + gap_warnings + _short_hinges(layout) + _changed_blocks(layout, regions)
    return {
        "bed_fit": _fits(layout.extent, p.bed),
        "bed_mm": list(p.bed),
        "extent_mm": list(layout.extent),
        "bounds_mm": list(layout.bounds),
        "n_blocks": layout.design.n_blocks,
        "n_hinges": len(layout.strips),
        "grid": [layout.design.n_cols, layout.design.n_rows],
        "min_wall_mm": min_wall,
        "min_gap_mm": min_gap,
        "min_hinge_length_mm": min(s.length for s in layout.strips) if layout.strips else None,
        "pla_volume_mm3": float(bodies.pla.volume),
        "tpu_volume_mm3": float(bodies.tpu.volume),
        "pla_tpu_overlap_mm3": bodies.overlap_mm3,
        "watertight": {"pla": bool(bodies.pla.is_watertight), "tpu": bool(bodies.tpu.is_watertight)},
        "nozzle_mm": p.nozzle,
        "params": asdict(p) | {"hinge_thickness": p.strip_height},
        "pin_holes": [{"block": b, "diameter_mm": d} for b, d in layout.hole_diameters.items()],
        "warnings": warnings,
    }


# ---------------------------------------------------------------------------- 2-D files
def _fmt(v: float) -> str:
    """Shortest exact text of a float (round-trips to the same double)."""
    return repr(float(v))


def _svg_points(coords: np.ndarray) -> str:
    """SVG ``points`` with y flipped (SVG y points down)."""
    return " ".join(f"{_fmt(x)},{_fmt(-y)}" for x, y in coords)


def _ring(poly: Polygon) -> np.ndarray:
    return np.asarray(poly.exterior.coords)[:-1]


def write_svg(layout: Layout, path: str | Path, labels: bool = False) -> None:
    """SVG in mm (viewBox in mm, y up): groups BLOCKS (``id="block-<id>"``, corner order kept,
    ``data-col``/``data-row``), TABS, HINGES (TPU strips), HOLES and optionally LABELS."""
    ET.register_namespace("", _SVG_NS)
    x0, y0, x1, y1 = layout.bounds
    margin = 2.0
    w, h = x1 - x0 + 2 * margin, y1 - y0 + 2 * margin
    svg = ET.Element(f"{{{_SVG_NS}}}svg", {
        "width": f"{w:.6f}mm", "height": f"{h:.6f}mm",
        "viewBox": f"{x0 - margin:.6f} {-y1 - margin:.6f} {w:.6f} {h:.6f}",
        "data-n-cols": str(layout.design.n_cols), "data-n-rows": str(layout.design.n_rows),
    })
    style = {"fill": "none", "stroke-width": "0.1"}

    def group(name: str, colour: str) -> ET.Element:
        return ET.SubElement(svg, f"{{{_SVG_NS}}}g", {"id": name, "stroke": colour, **style})

    g = group("BLOCKS", "black")
    corners = layout.design.corners.numpy()
    for b, c in enumerate(corners):
        ET.SubElement(g, f"{{{_SVG_NS}}}polygon", {
            "id": f"block-{b}", "data-col": str(b % layout.design.n_cols), "data-row": str(b // layout.design.n_cols),
            "points": _svg_points(c),
        })
    g = group("TABS", "grey")
    for b, tab in layout.tabs.items():
        ET.SubElement(g, f"{{{_SVG_NS}}}polygon", {"id": f"tab-{b}", "points": _svg_points(_ring(tab))})
    g = group("HINGES", "red")
    for s in layout.strips:
        ET.SubElement(g, f"{{{_SVG_NS}}}polygon", {"id": f"hinge-{s.hinge}", "points": _svg_points(_ring(s.strip))})
    g = group("HOLES", "blue")
    for b, d in layout.hole_diameters.items():
        cx, cy = layout.blocks[b].centroid.coords[0]
        ET.SubElement(g, f"{{{_SVG_NS}}}circle", {"id": f"hole-{b}", "cx": _fmt(cx), "cy": _fmt(-cy), "r": _fmt(d / 2)})
    if labels:
        g = ET.SubElement(svg, f"{{{_SVG_NS}}}g", {"id": "LABELS", "font-size": "3", "text-anchor": "middle", "fill": "green"})
        for b, block in enumerate(layout.blocks):
            cx, cy = block.centroid.coords[0]
            ET.SubElement(g, f"{{{_SVG_NS}}}text", {"x": f"{cx:.4f}", "y": f"{-cy + 1:.4f}"}).text = str(b)
    ET.ElementTree(svg).write(path, encoding="utf-8", xml_declaration=True)


def write_dxf(layout: Layout, path: str | Path, labels: bool = False) -> None:
    """DXF in mm: closed LWPOLYLINEs on BLOCKS (xdata ``METAROBO``: block id, col, row; corner
    order kept), TABS and HINGES, circles on HOLES, optional block-id TEXT on LABELS."""
    import ezdxf
    from ezdxf.enums import TextEntityAlignment

    doc = ezdxf.new(units=ezdxf.units.MM)
    doc.appids.add(_DXF_APPID)
    for name, colour in (("BLOCKS", 7), ("TABS", 8), ("HINGES", 1), ("HOLES", 5), ("LABELS", 3)):
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    n_cols = layout.design.n_cols
    for b, c in enumerate(layout.design.corners.numpy()):
        poly = msp.add_lwpolyline(c.tolist(), close=True, dxfattribs={"layer": "BLOCKS"})
        poly.set_xdata(_DXF_APPID, [(1000, "block"), (1071, b), (1071, b % n_cols), (1071, b // n_cols)])
    for tab in layout.tabs.values():
        msp.add_lwpolyline(_ring(tab).tolist(), close=True, dxfattribs={"layer": "TABS"})
    for s in layout.strips:
        poly = msp.add_lwpolyline(_ring(s.strip).tolist(), close=True, dxfattribs={"layer": "HINGES"})
        poly.set_xdata(_DXF_APPID, [(1000, "hinge"), (1071, s.hinge)])
    for b, d in layout.hole_diameters.items():
        msp.add_circle(layout.blocks[b].centroid.coords[0], d / 2, dxfattribs={"layer": "HOLES"})
    if labels:
        for b, block in enumerate(layout.blocks):
            text = msp.add_text(str(b), height=2.5, dxfattribs={"layer": "LABELS"})
            text.set_placement(block.centroid.coords[0], align=TextEntityAlignment.MIDDLE_CENTER)
    doc.saveas(path)


def read_layout(path: str | Path) -> Design:
    """Rebuild a design from the block outlines of an exported ``.svg`` or ``.dxf`` (block ids
    from ``id="block-<id>"`` / DXF xdata, corners in stored order)."""
    path = Path(path)
    if not path.exists():
        raise DesignError(f"layout file {path} does not exist")
    readers = {".svg": _read_svg_blocks, ".dxf": _read_dxf_blocks}
    if path.suffix.lower() not in readers:
        raise DesignError(f"unknown layout file type {path.suffix!r} (use .svg or .dxf)")
    found = readers[path.suffix.lower()](path)  # block id -> (col, row, corners (4, 2))
    if not found:
        raise DesignError(f"{path} holds no metarobo block outlines")
    n_cols = max(col for col, _, _ in found.values()) + 1
    n_rows = max(row for _, row, _ in found.values()) + 1
    missing = sorted(set(range(n_cols * n_rows)) - set(found))
    if missing:
        raise DesignError(f"{path}: blocks {missing} of the {n_cols} x {n_rows} grid are missing")
    corners = np.stack([found[b][2] for b in range(n_cols * n_rows)])
    return Design(torch.as_tensor(corners, dtype=torch.float64), n_cols, n_rows).validate()


def _block_entry(path: Path, block: int, col: int, row: int, coords: np.ndarray) -> tuple[int, int, np.ndarray]:
    if coords.shape != (4, 2):
        raise DesignError(f"{path}: block {block} outline has {len(coords)} corners, expected 4")
    return col, row, coords


def _read_svg_blocks(path: Path) -> dict[int, tuple[int, int, np.ndarray]]:
    found = {}
    for el in ET.parse(path).getroot().iter(f"{{{_SVG_NS}}}polygon"):
        ident = el.get("id", "")
        if ident.startswith("block-"):
            b = int(ident[len("block-"):])
            xy = np.array([[float(v) for v in pair.split(",")] for pair in el.get("points", "").split()])
            found[b] = _block_entry(path, b, int(el.get("data-col")), int(el.get("data-row")), xy * [1.0, -1.0])
    return found


def _read_dxf_blocks(path: Path) -> dict[int, tuple[int, int, np.ndarray]]:
    import ezdxf

    try:
        doc = ezdxf.readfile(path)
    except (OSError, ezdxf.DXFError) as exc:
        raise DesignError(f"could not read DXF {path}: {exc}") from exc
    found = {}
    for poly in doc.modelspace().query('LWPOLYLINE[layer=="BLOCKS"]'):
        if not poly.has_xdata(_DXF_APPID):
            continue
        tags = [value for _, value in poly.get_xdata(_DXF_APPID)]
        b, col, row = (int(v) for v in tags[1:4])
        found[b] = _block_entry(path, b, col, row, np.array(poly.get_points("xy"), dtype=float))
    return found


# ---------------------------------------------------------------------------- 3-D files
def write_stl(bodies: Bodies, out_dir: str | Path) -> list[Path]:
    """Binary STL of each body: ``pla.stl`` and ``tpu.stl``."""
    paths = [Path(out_dir) / "pla.stl", Path(out_dir) / "tpu.stl"]
    bodies.pla.export(paths[0], file_type="stl")
    bodies.tpu.export(paths[1], file_type="stl")
    return paths


def write_3mf(bodies: Bodies, path: str | Path) -> None:
    """3MF (core spec, mm) with the two bodies as separate named objects ``PLA`` and ``TPU``, so a
    multi-material slicer assigns one filament to each."""
    ns = "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"
    model = ET.Element("model", {"unit": "millimeter", "xml:lang": "en-US", "xmlns": ns})
    resources = ET.SubElement(model, "resources")
    build = ET.SubElement(model, "build")
    for oid, (name, mesh) in enumerate((("PLA", bodies.pla), ("TPU", bodies.tpu)), start=1):
        obj = ET.SubElement(resources, "object", {"id": str(oid), "name": name, "type": "model"})
        m = ET.SubElement(obj, "mesh")
        verts = ET.SubElement(m, "vertices")
        for x, y, z in mesh.vertices:
            ET.SubElement(verts, "vertex", {"x": _fmt(x), "y": _fmt(y), "z": _fmt(z)})
        tris = ET.SubElement(m, "triangles")
        for v1, v2, v3 in mesh.faces:
            ET.SubElement(tris, "triangle", {"v1": str(v1), "v2": str(v2), "v3": str(v3)})
        ET.SubElement(build, "item", {"objectid": str(oid)})
    content_types = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
        '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
        '<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>'
        "</Types>"
    )
    rels = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">'
        '<Relationship Target="/3D/3dmodel.model" Id="rel0"'
        ' Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>'
        "</Relationships>"
    )
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("[Content_Types].xml", content_types)
        z.writestr("_rels/.rels", rels)
        z.writestr("3D/3dmodel.model", ET.tostring(model, encoding="utf-8", xml_declaration=True))


def plot_layout(layout: Layout, path: str | Path) -> None:
    """PNG of the layout: blocks grey, clamp tabs dark grey, TPU strips red, pin holes, block ids."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle
    from matplotlib.patches import Polygon as Patch

    x0, y0, x1, y1 = layout.bounds
    scale = 10.0 / max(x1 - x0, y1 - y0)
    fig = Figure(figsize=(max(3.0, (x1 - x0) * scale + 1), max(3.0, (y1 - y0) * scale + 1)))
    ax = fig.add_subplot()
    for tab in layout.tabs.values():
        ax.add_patch(Patch(_ring(tab), facecolor="0.45", edgecolor="none"))
    for block in layout.blocks:
        ax.add_patch(Patch(_ring(block), facecolor="0.75", edgecolor="0.3", linewidth=0.4))
    for s in layout.strips:
        ax.add_patch(Patch(_ring(s.strip), facecolor="red", edgecolor="none", alpha=0.8))
    for b, d in layout.hole_diameters.items():
        ax.add_patch(Circle(layout.blocks[b].centroid.coords[0], d / 2, facecolor="white", edgecolor="blue", linewidth=0.5))
    fontsize = max(3.0, min(8.0, 40.0 / max(layout.design.n_cols, layout.design.n_rows)))
    for b, block in enumerate(layout.blocks):
        cx, cy = block.centroid.coords[0]
        ax.text(cx, cy, str(b), ha="center", va="top", fontsize=fontsize)
    ax.set_xlim(x0 - 2, x1 + 2)
    ax.set_ylim(y0 - 2, y1 + 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"{layout.design.n_cols} x {layout.design.n_rows} blocks: PLA grey, TPU hinges red")
    fig.savefig(path, dpi=150, bbox_inches="tight")


# ---------------------------------------------------------------------------- all together
def export(
    design: Design,
    out_dir: str | Path,
    formats: tuple[str, ...] = tuple(FORMATS),
    params: FabricationParams | None = None,
    labels: bool = False,
    force: bool = False,
) -> ExportResult:
    """Check ``design`` against ``params`` and write the asked formats plus ``report.json`` and
    ``layout.png`` into ``out_dir`` (refused if it exists and is not empty, unless ``force``).

    Raises :class:`DesignError` (bed too small, pin hole does not fit, unknown block id) before
    anything is written.
    """
    start = time.perf_counter()
    layout = build_layout(design, params)
    check_printable(layout)
    bodies = build_bodies(layout)
    report = manufacturability_report(layout, bodies)
    out = prepare_out_dir(out_dir, force)
    writers = {
        "svg": lambda: write_svg(layout, out / "layout.svg", labels),
        "dxf": lambda: write_dxf(layout, out / "layout.dxf", labels),
        "stl": lambda: write_stl(bodies, out),
        "3mf": lambda: write_3mf(bodies, out / "design.3mf"),
    }
    for fmt in formats:
        writers[fmt]()
    plot_layout(layout, out / "layout.png")
    seconds = time.perf_counter() - start
    report["export_seconds"] = seconds
    write_json(out / "report.json", report)
    files = [out / name for fmt in formats for name in FORMATS[fmt]] + [out / "layout.png", out / "report.json"]
    return ExportResult(out, files, report, seconds)
