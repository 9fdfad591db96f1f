"""The walking robot's design verbs (docs/walker.md; the module name sorts them where ``--help`` always listed them):

* ``metarobo walker-floor CONFIG --out DIR``: the walker without floor (optimisation model) and on
  the floor: foot paths, costs, global velocity, figure;
* ``metarobo optimize-velocity CONFIG --out DIR``: MMA design optimisation for forward velocity on
  the floor.
"""

from __future__ import annotations

import argparse
import shutil

from metarobo.commands._args import verb_with_out


def register(sub: argparse._SubParsersAction) -> None:
    w = verb_with_out(sub, "walker-floor", "walker foot path and global velocity without and with the floor",
              "Simulate the walker as optimised (no floor, strut midpoint pinned) and on the floor (gravity, contact, friction).",
              "config", "walker floor config, e.g. experiments/walker_floor.yaml")
    w.set_defaults(func=run_floor)
    v = verb_with_out(sub, "optimize-velocity", "optimise the walker design (and f) for forward velocity on the floor",
              "NLopt MMA on the walker's corners (and drive frequency), objective: minus the mean forward body velocity.",
              "config", "velocity config, e.g. experiments/walker_velocity.yaml")
    v.add_argument("--maxeval", type=int, help="override optimizer.maxeval")
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    v.set_defaults(func=run_velocity)


def run_floor(args: argparse.Namespace) -> int:
    from metarobo.config import load_checked
    from metarobo.outputs import prepare_out_dir
    from metarobo.walker import run_floor_study

    cfg = load_checked(args.config, "optimisation")
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    res = run_floor_study(cfg, out)
    print(f"foot path without floor: {res['free_span_x_mm']:.2f} x {res['free_span_y_mm']:.2f} mm (cost {res['free_cost_mm']:.2f} mm);"
          f" on the floor: {res['floor_span_x_mm']:.2f} x {res['floor_span_y_mm']:.2f} mm (cost {res['floor_cost_mm']:.2f} mm);"
          f" forward velocity {res['velocity_mm_s']:.3f} mm/s at {res['frequency_hz']:g} Hz, {res['amplitude_mm']:g} mm; outputs in {out}")
    return 0


def run_velocity(args: argparse.Namespace) -> int:
    from metarobo.config import load_checked
    from metarobo.outputs import prepare_out_dir
    from metarobo.walker import run_velocity_optimisation

    cfg = load_checked(args.config, "optimisation")
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    result = run_velocity_optimisation(cfg, out, args.maxeval, progress=not args.quiet)
    start = "a failed start" if result["velocity_start_mm_s"] is None else f"{result['velocity_start_mm_s']:.3f}"
    penalty = f"; overlap penalty {result['overlap_penalty_final_mm']:.3g} mm" if "overlap_penalty_final_mm" in result else ""
    print(f"forward velocity {start} -> {result['velocity_final_mm_s']:.3f} mm/s after {result['n_evaluations']} evaluations"
          f" ({result['stop_reason']}); f = {result['frequency_hz']:.3f} Hz{penalty}; outputs in {out}")
    return 0
