"""``metarobo optimize|sweep|robustness``: path-generating design optimisation and the batched
studies around its result (see docs/optimization.md)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from metarobo import plot
from metarobo.commands._args import add_cluster_argument
from metarobo.config import load
from metarobo.errors import ConfigError
from metarobo.optimize import append_history, load_history, optimize, problem_from_config
from metarobo.optimize_outputs import (  # noqa: F401  (OPTIMIZED: the output folder's names, read as cmd.OPTIMIZED too)
    HISTORY,
    OPTIMIZED,
    SEARCH,
    check_resume_config,
    portable_config,
    robustness_study,
    sweep_study,
    write_optimize_outputs,
    write_yaml,
)
from metarobo.outputs import prepare_out_dir
from metarobo.search import run_search, search_from_config
from metarobo.studies import PERTURBATION_MODES


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("optimize", help="optimise a design (and f, A) for a target endeffector path",
                              description="Optimise corner coordinates (and drive frequency/amplitude) with NLopt MMA so the endeffector traces a"
                                          " target path; with a search: section, a global search (batched scans of start families x f x A,"
                                          " multi-start MMA, refinement) comes first.")
    p.add_argument("config", help="experiment config (YAML/TOML), e.g. experiments/figure8_small.yaml")
    p.add_argument("--out", required=True, help="output folder (refused if not empty, unless --force or --resume)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its history (evaluations keep counting)")
    p.add_argument("--maxeval", type=int, default=None, help="total evaluations (overrides optimizer.maxeval)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_argument(p)
    p.set_defaults(func=run_optimize)

    s = subparsers.add_parser("sweep", help="f-A cost map around an optimised design (one batched simulation per frequency)")
    s.add_argument("dir", help="output folder of 'metarobo optimize'")
    s.add_argument("--n", type=int, default=11, help="points per axis (default %(default)s)")
    s.add_argument("--step", type=float, default=0.1, help="step as a fraction of f_opt and A_opt (default %(default)s)")
    _study_options(s, "DIR/sweep", "frequency column")
    s.set_defaults(func=run_sweep)

    r = subparsers.add_parser("robustness", help="cost under random manufacturing errors (thesis Eq. 4)")
    r.add_argument("dir", help="output folder of 'metarobo optimize'")
    r.add_argument("--seeds", type=int, default=5, help="perturbed designs per error factor (default %(default)s)")
    r.add_argument("--max-error", type=float, default=0.5, help="largest error factor e_f (default %(default)s)")
    r.add_argument("--n-errors", type=int, default=11, help="error factors from 0 to --max-error (default %(default)s)")
    r.add_argument("--mode", choices=PERTURBATION_MODES, default="thesis", help="thesis: (x, y)(1 + e_f R); block: + e_f R sqrt(block area)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default %(default)s)")
    _study_options(r, "DIR/robustness", "error factor")
    r.set_defaults(func=run_robustness)


def _study_options(p: argparse.ArgumentParser, folder: str, task: str) -> None:
    """--force | --resume, --quiet and --cluster of a study writing ``folder``, one task per ``task``."""
    again = p.add_mutually_exclusive_group()
    again.add_argument("--force", action="store_true", help=f"move an old {folder} aside (to {folder}.old-<timestamp>) and start afresh")
    again.add_argument("--resume", action="store_true", help=f"continue a stopped study in {folder} with the same options: only the tasks"
                                                             f" (one per {task}) not yet in {folder}/tasks run")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_argument(p)


# ---------------------------------------------------------------------------- optimize
def _out_dir(args: argparse.Namespace, progress_file: str) -> Path:
    out = Path(args.out)
    if args.resume and (out / progress_file).exists():
        return out
    return prepare_out_dir(out, force=args.force)


def run_optimize(args: argparse.Namespace) -> int:
    source = load(args.config, "optimisation")
    cfg = source.data
    problem = problem_from_config(cfg, maxeval=args.maxeval)
    settings = search_from_config(cfg.get("search"), source)
    if settings is not None and settings.free_phase and cfg.get("target", {}).get("type") not in ("figure8", "ellipse"):
        raise ConfigError("search.free_phase needs a figure8 or ellipse target (its drive phase is the target's phase0)")
    out = _out_dir(args, SEARCH if settings else HISTORY)
    resume = args.resume and ((out / SEARCH).is_dir() if settings else bool(load_history(out / HISTORY)))
    if resume:
        check_resume_config(out / "config.yaml", portable_config(cfg))
    else:
        write_yaml(out / "config.yaml", portable_config(cfg))
    start = time.perf_counter()
    if settings is None:
        res = optimize(problem, out / HISTORY, resume=resume, progress=not args.quiet)
        search = None
    else:
        try:
            found = run_search(problem, settings, out / SEARCH, design_spec=cfg.get("design"), progress=not args.quiet, cluster=args.cluster)
        except KeyboardInterrupt:
            print(f"metarobo optimize: interrupted (Ctrl-C); the search's stages so far are kept in {out / SEARCH}: --resume continues")
            return 130
        problem, res, search = found.problem, found.result, found.summary
        plot.plot_scan(out / SEARCH / "scan.png", load_history(out / SEARCH / "scan.jsonl"), search["starts"])
        (out / HISTORY).write_text("")  # the whole search's MMA records, numbered through (rewritten on --resume)
        append_history(out / HISTORY, found.records)
    if res.stop_reason.startswith(("stopped", "interrupted")):
        print(f"metarobo optimize: {res.stop_reason}; keeping the best design of {res.n_evaluations} evaluations")
    summary = write_optimize_outputs(out, cfg, problem, res, search)
    print(f"cost {summary['cost_initial_mm']:.4g} mm -> {summary['cost_final_mm']:.4g} mm after {res.n_evaluations} evaluations"
          f" ({res.stop_reason}); f = {_numbers(summary['frequency_hz'])} Hz, A = {_numbers(summary['amplitude_mm'])} mm;"
          f" {time.perf_counter() - start:.1f} s; outputs in {out}")
    return 0


def _numbers(value: float | list[float]) -> str:
    """One value, or one per condition, to 4 significant digits."""
    return ", ".join(f"{v:.4g}" for v in value) if isinstance(value, list) else f"{value:.4g}"


# ---------------------------------------------------------------------------- studies
def run_sweep(args: argparse.Namespace) -> int:
    s = sweep_study(args.dir, args.n, args.step, force=args.force, cluster=args.cluster, resume=args.resume, progress=not args.quiet)
    how = f"{args.n} tasks" + ("" if args.cluster is None else f" on --cluster {args.cluster}")
    print(f"swept {s['n_simulations']} (f, A) points in {how} in {s['wall_s']:.1f} s: cost at the optimum"
          f" {s['cost_at_optimum_mm']:.4g} mm, min {s['cost_min_mm']:.4g} mm at"
          f" ({s['frequency_at_min_hz']:.3g} Hz, {s['amplitude_at_min_mm']:.3g} mm); outputs in {s['out']}")
    return 0


def run_robustness(args: argparse.Namespace) -> int:
    stats, wall_s, out = robustness_study(args.dir, args.max_error, args.n_errors, args.seeds, args.mode, args.seed, force=args.force,
                                          cluster=args.cluster, resume=args.resume, progress=not args.quiet)
    for s in stats:
        mean = "n/a" if s["mean_cost_mm"] is None else f"{s['mean_cost_mm']:.4g} +- {s['std_cost_mm']:.2g} mm"
        print(f"e_f = {s['error_factor']:.3g}: cost {mean} ({s['n_valid']} valid, {s['n_invalid']} invalid)")
    print(f"{wall_s:.1f} s; outputs in {out}")
    return 0
