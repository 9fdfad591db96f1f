"""``metarobo export``: print-ready SVG/DXF layouts, PLA/TPU bodies (STL, 3MF) and a
manufacturability report for a design file or run folder."""

from __future__ import annotations

import argparse

from metarobo.fabricate import (
    FORMATS,
    SI_PIN_DIAMETERS_MM,
    FabricationParams,
    actuated_blocks,
    export,
    load_design_input,
    parse_formats,
    si_pins,
)
from metarobo.outputs import FORCE_HELP

_MAX_WARNINGS_SHOWN = 10


def _pin(text: str) -> tuple[int, float]:
    """``BLOCK:DIAMETER`` -> (block id, diameter in mm)."""
    try:
        block, diameter = text.split(":")
        return int(block), float(diameter)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected BLOCK:DIAMETER_MM (e.g. 45:1.6), got {text!r}") from None


def _block_ids(text: str) -> list[int]:
    """Comma-separated block ids."""
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated block ids, got {text!r}") from None


def _bed(text: str) -> tuple[float, float]:
    """``WIDTHxDEPTH`` in mm."""
    try:
        width, depth = text.lower().split("x")
        return float(width), float(depth)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxDEPTH in mm (e.g. 200x200), got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    d = FabricationParams()
    p = subparsers.add_parser(
        "export",
        help="export a design for dual-material printing (SVG, DXF, STL, 3MF, report)",
        description="Export a design for dual-material printing: SVG/DXF layouts, PLA/TPU bodies (STL, 3MF),"
        " a manufacturability report (report.json) and layout.png. See docs/fabrication.md.",
    )
    p.add_argument("design", help="design file (.npy/.csv) or run folder holding design.npy")
    p.add_argument(
        "--format", action="append", metavar="FMT", help=f"{'|'.join(FORMATS)}; repeatable or comma list (default: all)"
    )
    p.add_argument("--out", required=True, help="output folder (refused if it exists and is not empty)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--thickness", type=float, default=d.plate_thickness, help="PLA plate thickness, mm (default %(default)s)")
    p.add_argument(
        "--hinge-width", type=float, default=d.hinge_width, help="TPU strip width across the hinge, mm (default %(default)s)"
    )
    p.add_argument("--hinge-thickness", type=float, default=None, help="TPU strip height in z, mm (default: plate thickness)")
    p.add_argument(
        "--anchor", type=float, default=d.anchor, help="strip length reaching into each block, mm (default %(default)s)"
    )
    p.add_argument("--clearance", type=float, default=d.clearance, help="gap between strip and slit, mm (default %(default)s)")
    p.add_argument(
        "--pin", type=_pin, action="append", default=[], metavar="BLOCK:DIAMETER",
        help="pin hole of DIAMETER mm at the centroid of BLOCK; repeatable",
    )
    p.add_argument(
        "--actuated", type=_block_ids, action="extend", default=[], metavar="IDS",
        help=f"actuated blocks get the SI pin holes {' and '.join(f'{v:g}' for v in SI_PIN_DIAMETERS_MM)} mm (in that order);"
        " default for a run folder: the blocks its config drives (--no-pins: none)",
    )
    p.add_argument("--no-pins", action="store_true", help="no SI pin holes at the run's actuated blocks")
    p.add_argument(
        "--clamp-tab", type=_block_ids, action="extend", default=[], metavar="IDS",
        help="boundary blocks that get an outward clamp tab; repeatable or comma list",
    )
    p.add_argument("--nozzle", type=float, default=d.nozzle, help="nozzle width, mm (default %(default)s)")
    p.add_argument("--bed", type=_bed, default=d.bed, metavar="WxD", help="print bed, mm (default 200x200)")
    p.add_argument("--labels", action="store_true", help="write block-id labels into the SVG/DXF")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    design = load_design_input(args.design)
    actuated = args.actuated or ([] if args.no_pins else actuated_blocks(args.design))
    params = FabricationParams(
        plate_thickness=args.thickness,
        hinge_width=args.hinge_width,
        hinge_thickness=args.hinge_thickness,
        anchor=args.anchor,
        clearance=args.clearance,
        pins=tuple(args.pin) + si_pins(actuated),
        clamp_tabs=tuple(args.clamp_tab),
        nozzle=args.nozzle,
        bed=args.bed,
    )
    result = export(design, args.out, parse_formats(args.format), params, labels=args.labels, force=args.force)
    r = result.report
    print(f"exported {design.n_cols} x {design.n_rows} design to {result.out_dir}: {', '.join(f.name for f in result.files)}")
    if actuated:
        print("SI pin holes at the actuated blocks: " + ", ".join(f"block {b} {d:g} mm" for b, d in si_pins(actuated)))
    print(
        f"extent {r['extent_mm'][0]:.1f} x {r['extent_mm'][1]:.1f} mm (bed {params.bed[0]:g} x {params.bed[1]:g}),"
        f" min wall {_mm(r['min_wall_mm'])}, min gap {_mm(r['min_gap_mm'])},"
        f" PLA {r['pla_volume_mm3']:.0f} mm^3, TPU {r['tpu_volume_mm3']:.0f} mm^3, {result.seconds:.1f} s"
    )
    warnings = r["warnings"]
    print(f"{len(warnings)} warning(s)" + (":" if warnings else ""))
    for w in warnings[:_MAX_WARNINGS_SHOWN]:
        print(f"  {w['message']}")
    if len(warnings) > _MAX_WARNINGS_SHOWN:
        print(f"  ... {len(warnings) - _MAX_WARNINGS_SHOWN} more in report.json")
    return 0


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g} mm"
