"""The walking robot's design verbs (docs/walker.md; the module name sorts them where ``--help`` always listed them):

* ``metarobo walker-floor CONFIG --out DIR``: the walker without floor (optimisation model) and on
  the floor: foot paths, costs, global velocity, figure;
* ``metarobo optimize-velocity CONFIG --out DIR``: MMA design optimisation for forward velocity on
  the floor; with ``--surrogate SURROGATE_CONFIG``, or by default when the config names one
  (``surrogate:``), the surrogate-assisted search of :mod:`metarobo.walker_surrogate` (screen and
  optimise on the surrogate, verify, refine on the simulator); ``--simulator-only`` forces MMA alone.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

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
    mode = v.add_mutually_exclusive_group()
    mode.add_argument("--surrogate", metavar="SURROGATE_CONFIG", help="surrogate-assisted search with this walker-velocity surrogate config"
                      " (its search: section and checkpoint), e.g. experiments/surrogate_walker_velocity.yaml (default: the velocity config's"
                      " 'surrogate' key, if any); --maxeval then overrides search.refine_maxeval")
    mode.add_argument("--simulator-only", action="store_true", help="simulator MMA only, even if the config names a surrogate")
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
    if args.surrogate is None and cfg.get("surrogate") and not args.simulator_only:  # the config's default: the assisted search
        args.surrogate = str(Path(cfg["_base_dir"]) / cfg["surrogate"])
    if args.surrogate:
        return _run_assisted(args, cfg)
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    result = run_velocity_optimisation(cfg, out, args.maxeval, progress=not args.quiet)
    start = "a failed start" if result["velocity_start_mm_s"] is None else f"{result['velocity_start_mm_s']:.3f}"
    penalty = f"; overlap penalty {result['overlap_penalty_final_mm']:.3g} mm" if "overlap_penalty_final_mm" in result else ""
    print(f"forward velocity {start} -> {result['velocity_final_mm_s']:.3f} mm/s after {result['n_evaluations']} evaluations"
          f" ({result['stop_reason']}); f = {result['frequency_hz']:.3f} Hz{penalty}; outputs in {out}")
    return 0


def _run_assisted(args: argparse.Namespace, cfg: dict) -> int:
    import dataclasses

    import torch

    from metarobo.outputs import prepare_out_dir, write_json
    from metarobo.walker import velocity_problem_from_config
    from metarobo.walker_surrogate import surrogate_velocity_search, walker_search_settings

    exp, settings = walker_search_settings(args.surrogate)
    if args.maxeval is not None:
        settings = dataclasses.replace(settings, refine_maxeval=args.maxeval)
    problem = velocity_problem_from_config(cfg)
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    shutil.copy(args.surrogate, out / "surrogate_config.yaml")
    result = surrogate_velocity_search(problem, exp, settings, out, progress=not args.quiet)
    design, _, _ = problem.unpack(torch.as_tensor(result.pop("x_best")))
    design.save(out / "design.npy")
    write_json(out / "result.json", result)
    print(f"surrogate-assisted: verified {result['velocity_verified_mm_s']:.3f} -> {result['velocity_final_mm_s']:.3f} mm/s after"
          f" {result['n_simulator_runs']} simulator runs ({result['stop_reason']}); f = {result['frequency_hz']:.3f} Hz;"
          f" {result['wall_s']:.1f} s; outputs in {out}")
    return 0
