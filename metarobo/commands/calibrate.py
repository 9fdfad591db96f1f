"""``metarobo calibrate static|dynamic CONFIG --out DIR``: fit hinge stiffness and damping to data."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from metarobo.outputs import FORCE_HELP, prepare_out_dir


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` verb with its ``static`` and ``dynamic`` sub-verbs."""
    p = sub.add_parser(
        "calibrate", help="fit hinge stiffness/damping to static tests or tracked dynamics",
        description="Fit the hinge model to measurements: 'static' to force-displacement tests of a gripped "
        "specimen (tension, compression, shear), 'dynamic' to tracked marker trajectories through the simulator. "
        "Writes DIR/result.json (fitted values, standard errors, correlations, identifiability) and DIR/fit.png.",
    )
    kinds = p.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True
    for kind, text in (("static", "experiments/calibrate_static.yaml"), ("dynamic", "experiments/calibrate_dynamic.yaml")):
        k = kinds.add_parser(kind, help=f"{kind} calibration (example: {text})", description=f"{kind} calibration; see {text}.")
        k.add_argument("config", help="calibration config (YAML/TOML)")
        k.add_argument("--out", required=True, help="output folder (refused if it exists and is not empty, unless --force)")
        k.add_argument("--force", action="store_true", help=FORCE_HELP)
        k.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the fit and print one line per parameter."""
    from metarobo.calibrate import run_dynamic, run_static
    from metarobo.config import load_checked

    cfg = load_checked(args.config, f"calibration_{args.kind}")
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / ("config" + Path(args.config).suffix))
    report = (run_static if args.kind == "static" else run_dynamic)(cfg, out)
    print(f"{args.kind} calibration: {report['n_data']} data, residual RMS {report['residual_rms']:.4g}, {report['n_evaluations']} evaluations")
    for name, p in report["parameters"].items():
        line = f"  {name} = {p['value']:.5g} {p['unit']} +/- {100 * p['rel_std']:.3g} %"
        if "rel_error" in p:
            line += f" (true {p['true']:.5g}: error {100 * p['rel_error']:+.3g} %)"
        print(line + ("" if p["identifiable"] else "  NOT identifiable from these data"))
    print(f"outputs in {out}")
    return 0
