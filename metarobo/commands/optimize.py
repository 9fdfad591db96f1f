"""``metarobo optimize|sweep|robustness``: path-generating design optimisation and the batched
studies around its result (see docs/optimization.md)."""

from __future__ import annotations

import argparse
import copy
import math
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from metarobo import plot
from metarobo.config_keys import check_keys
from metarobo.errors import ConfigError
from metarobo.optimize import PathProblem, append_history, load_history, optimize, problem_from_config
from metarobo.outputs import prepare_out_dir, write_json
from metarobo.paths import signed_area
from metarobo.simulate import backend_summary
from metarobo.scene import load_config
from metarobo.search import run_search, search_from_config
from metarobo.studies import PERTURBATION_MODES, fa_sweep, robustness

HISTORY = "history.jsonl"
SEARCH = "search"
OPTIMIZED = "design_optimized.yaml"
_GIF_FRAMES = 40


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("optimize", help="optimise a design (and f, A) for a target endeffector path",
                              description="Optimise corner coordinates (and drive frequency/amplitude) with NLopt MMA so the endeffector traces a target path; with a search: section, a global search (batched scans of start families x f x A, multi-start MMA, refinement) comes first.")
    p.add_argument("config", help="experiment config (YAML/TOML), e.g. experiments/figure8_small.yaml")
    p.add_argument("--out", required=True, help="output folder (refused if not empty, unless --force or --resume)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its history (evaluations keep counting)")
    p.add_argument("--maxeval", type=int, default=None, help="total evaluations (overrides optimizer.maxeval)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_optimize)

    s = subparsers.add_parser("sweep", help="f-A cost map around an optimised design (one batched simulation)")
    s.add_argument("dir", help="output folder of 'metarobo optimize'")
    s.add_argument("--n", type=int, default=11, help="points per axis (default %(default)s)")
    s.add_argument("--step", type=float, default=0.1, help="step as a fraction of f_opt and A_opt (default %(default)s)")
    s.add_argument("--force", action="store_true", help="replace DIR/sweep")
    s.set_defaults(func=run_sweep)

    r = subparsers.add_parser("robustness", help="cost under random manufacturing errors (thesis Eq. 4)")
    r.add_argument("dir", help="output folder of 'metarobo optimize'")
    r.add_argument("--seeds", type=int, default=5, help="perturbed designs per error factor (default %(default)s)")
    r.add_argument("--max-error", type=float, default=0.5, help="largest error factor e_f (default %(default)s)")
    r.add_argument("--n-errors", type=int, default=11, help="error factors from 0 to --max-error (default %(default)s)")
    r.add_argument("--mode", choices=PERTURBATION_MODES, default="thesis", help="thesis: (x, y)(1 + e_f R); block: + e_f R sqrt(block area)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default %(default)s)")
    r.add_argument("--force", action="store_true", help="replace DIR/robustness")
    r.set_defaults(func=run_robustness)


# ---------------------------------------------------------------------------- optimize
def _portable(cfg: dict) -> dict:
    """Config copy without the loader's ``_base_dir`` and with file paths made absolute."""
    out = copy.deepcopy({k: v for k, v in cfg.items() if k != "_base_dir"})
    base = Path(cfg.get("_base_dir", "."))
    for section in [out.get("design", {}), out.get("target", {}), *[c.get("target", {}) for c in out.get("conditions", [])]]:
        if isinstance(section, dict) and section.get("type") == "file" and "path" in section:
            section["path"] = str((base / section["path"]).resolve())
    return out


def _optimized_config(cfg: dict, f: list[float], a: list[float], target_shift: int = 0) -> dict:
    """A config that simulates the optimised design (``design.npy`` next to it) at the final f, A
    (and, after a search, scores it with Eq. 1 on the target at the drive phase it chose)."""
    out = _portable(cfg)
    out["design"] = {"type": "file", "path": "design.npy"}
    if "search" in out:
        del out["search"]
        out.setdefault("optimizer", {})["cost"] = "l2"
        tgt = out["target"]
        n, sign = int(tgt.get("n_points", 51)), (1.0 if str(tgt.get("direction", "ccw")).lower() == "ccw" else -1.0)
        tgt["phase0"] = float(tgt.get("phase0", 0.0)) - sign * 2 * math.pi * target_shift / n
    for key in ("drives", "struts"):
        for act in out.get(key, []):
            act.setdefault("signal", {}).update(frequency_hz=f[0], amplitude_mm=a[0])
    for cond, fc, ac in zip(out.get("conditions", []), f, a):
        cond.update(frequency_hz=fc, amplitude_mm=ac)
    return out


def _write_yaml(path: Path, data: dict) -> None:
    path.write_text(yaml.safe_dump(data, sort_keys=False))


#: config keys a resumed run may change: they stop the run, they do not define its problem
RESUME_MAY_CHANGE = {("optimizer", "maxeval"), ("optimizer", "ftol_rel"), ("optimizer", "xtol_rel")}


def _differences(old, new, prefix: tuple = ()) -> list[tuple[tuple, object, object]]:
    """(key path, old value, new value) of every leaf where two config trees differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new), key=str) for d in _differences(old.get(k), new.get(k), (*prefix, k))]
    return [] if old == new else [(prefix, old, new)]


def _check_resume_config(saved: Path, cfg: dict) -> None:
    """Refuse ``--resume`` when what defines the problem changed since the run began (its
    ``config.yaml``); only :data:`RESUME_MAY_CHANGE` may differ."""
    if not saved.exists():
        raise ConfigError(f"--resume: {saved} is missing, so the run's problem is unknown; start a new run")
    old = yaml.safe_load(saved.read_text())
    changed = [d for d in _differences(old, cfg) if d[0] not in RESUME_MAY_CHANGE]
    if changed:
        key, was, now = changed[0]
        more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
        allowed = ", ".join(".".join(k) for k in sorted(RESUME_MAY_CHANGE))
        raise ConfigError(f"--resume: the config changed since the run began: {'.'.join(map(str, key))} was {was!r}, now {now!r}{more};"
                          f" only {allowed} may change (or start a new run)")


def _out_dir(args: argparse.Namespace, progress_file: str) -> Path:
    out = Path(args.out)
    if args.resume and (out / progress_file).exists():
        return out
    return prepare_out_dir(out, force=args.force)


def run_optimize(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    check_keys(cfg, "optimisation", args.config)
    problem = problem_from_config(cfg, maxeval=args.maxeval)
    settings = search_from_config(cfg.get("search"))
    if settings is not None and settings.free_phase and cfg.get("target", {}).get("type") not in ("figure8", "ellipse"):
        raise ConfigError("search.free_phase needs a figure8 or ellipse target (its drive phase is the target's phase0)")
    out = _out_dir(args, SEARCH if settings else HISTORY)
    resume = args.resume and ((out / SEARCH).is_dir() if settings else bool(load_history(out / HISTORY)))
    if resume:
        _check_resume_config(out / "config.yaml", _portable(cfg))
    else:
        _write_yaml(out / "config.yaml", _portable(cfg))
    start = time.perf_counter()
    if settings is None:
        res = optimize(problem, out / HISTORY, resume=resume, progress=not args.quiet)
        search = None
    else:
        try:
            found = run_search(problem, settings, out / SEARCH, design_spec=cfg.get("design"), progress=not args.quiet)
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
          f" ({res.stop_reason}); f = {summary['frequency_hz']} Hz, A = {summary['amplitude_mm']} mm;"
          f" {time.perf_counter() - start:.1f} s; outputs in {out}")
    return 0


def _one_or_list(values: list[float]) -> float | list[float]:
    return values[0] if len(values) == 1 else values


def write_optimize_outputs(out: Path, cfg: dict, problem: PathProblem, res, search: dict | None = None) -> dict:
    """Final evaluation of the best design and every output file; returns the result summary
    (with the search's summary, if a search ran)."""
    final = problem.evaluate(res.x_best, gradient=False)
    initial = problem.evaluate(problem.x0, gradient=False)
    design, f, a = problem.unpack(torch.as_tensor(res.x_best))
    design.save(out / "design.npy")
    fl, al = f.tolist(), a.tolist()
    _write_yaml(out / OPTIMIZED, _optimized_config(cfg, fl, al, search["winner"]["target_shift"] if search else 0))
    last = final.phases.last.detach()
    summary = {
        "cost_initial_mm": res.cost_initial_mm,
        "cost_final_mm": final.cost_mm,
        "costs_final_mm": final.costs_mm,
        "cost": problem.opt.cost,
        "n_points": problem.conditions[0].target.n_points,
        "frequency_hz": _one_or_list(fl),
        "amplitude_mm": _one_or_list(al),
        "frequency_initial_hz": _one_or_list(problem.f0.tolist()),
        "amplitude_initial_mm": _one_or_list(problem.a0.tolist()),
        "n_evaluations": res.n_evaluations,
        "wall_s": res.wall_s,
        "time_per_evaluation_s": res.wall_s / max(res.n_evaluations, 1),
        "stop_reason": res.stop_reason,
        "constraint_violation_max": problem.violation(res.x_best),
        "constraints": dict(zip(problem.constraint_names, problem.constraints(res.x_best, gradient=False)[0].tolist())),
        "measures": problem.measures(res.x_best),
        "periodicity": _one_or_list(final.periodicity),
        "signed_area_mm2": _one_or_list(signed_area(last).tolist()),
        "target_signed_area_mm2": _one_or_list(signed_area(problem.targets).tolist()),
        "dt_s": problem.dt,
        "n_periods": problem.sim.n_periods,
        "verification": problem.verify(res.x_best),
        **backend_summary(final.phases.trajectory.diagnostics),
    }
    if problem.gradient_backend:
        summary["gradient_backend"] = problem.gradient_backend
    if search is not None:
        summary["search"] = search
    write_json(out / "result.json", summary)
    _figures(out, problem, design, res, final, initial)
    return summary


def _figures(out: Path, problem: PathProblem, design, res, final, initial) -> None:
    scene = problem.scene
    corners = design.corners.detach().numpy()
    target = problem.targets[0].numpy()
    plot.plot_geometry(out / "geometry.png", problem.base.corners.numpy(), corners, scene)
    plot.plot_trajectory(out / "trajectory.png", final.phases.samples[0].detach().numpy(), target,
                         f"optimised: cost {final.costs_mm[0]:.3g} mm", initial.phases.samples[0].detach().numpy())
    plot.plot_history(out / "history.png", res.history)
    f, a = problem.unpack(torch.as_tensor(res.x_best))[1:]
    plot.plot_design_path(out / "design_path.png", final.phases.samples[0].detach().numpy(), target, problem.base.corners.numpy(), corners, scene,
                          f"C = {final.costs_mm[0]:.3g} mm (Eq. 1, {target.shape[0]} points) at f = {float(f[0]):.4g} Hz, A = {float(a[0]):.4g} mm")
    ph = final.phases
    n = problem.conditions[0].target.n_points
    idx = ph.index[0, -n:]
    frames = idx[:: max(1, n // _GIF_FRAMES)]
    q = ph.trajectory.q[0, frames].detach().numpy()
    trail = ph.trajectory.q[0, frames, scene.endeffector, :2].detach().numpy()
    plot.animate(out / "animation.gif", corners, q, scene.replace(design=design), trail)


# ---------------------------------------------------------------------------- studies
def _study_kwargs(problem: PathProblem) -> dict:
    """Simulation settings of a study: the optimisation's, without torch.compile (a study is one
    batched call, far shorter than the compile of its batch size)."""
    return {**problem.sim.kwargs(None), "compile": False}


def _optimized_problem(folder: str) -> PathProblem:
    path = Path(folder) / OPTIMIZED
    if not path.exists():
        raise ConfigError(f"{folder} is not a 'metarobo optimize' output folder ({OPTIMIZED} is missing)")
    return problem_from_config(load_config(path))


def run_sweep(args: argparse.Namespace) -> int:
    problem = _optimized_problem(args.dir)
    out = prepare_out_dir(Path(args.dir) / "sweep", force=args.force)
    cond = problem.conditions[0]
    sw = fa_sweep(problem.scene, cond.target, cond.frequency_hz, cond.amplitude_mm, n=args.n, step=args.step,
                  n_periods=problem.sim.n_periods, cost=problem.opt.cost, cost_options=problem.opt.cost_options, **_study_kwargs(problem))
    np.savez(out / "sweep.npz", frequencies_hz=sw.frequencies_hz, amplitudes_mm=sw.amplitudes_mm, costs_mm=sw.costs_mm,
             paths_mm=sw.paths_mm, periodicity=sw.periodicity, target_mm=cond.target.points.numpy())
    i, j = np.unravel_index(np.nanargmin(sw.costs_mm), sw.costs_mm.shape)
    write_json(out / "sweep.json", {
        "frequency_opt_hz": cond.frequency_hz, "amplitude_opt_mm": cond.amplitude_mm, "n": args.n, "step": args.step,
        "cost_at_optimum_mm": float(sw.costs_mm[args.n // 2, args.n // 2]),
        "cost_min_mm": float(sw.costs_mm[i, j]), "frequency_at_min_hz": float(sw.frequencies_hz[j]), "amplitude_at_min_mm": float(sw.amplitudes_mm[i]),
        "cost_max_mm": float(np.nanmax(sw.costs_mm)), "n_simulations": int(sw.costs_mm.size), "wall_s": sw.wall_s,
    })
    plot.plot_sweep(out / "sweep.png", sw, cond.target.points.numpy())
    print(f"swept {sw.costs_mm.size} (f, A) points in one batch in {sw.wall_s:.1f} s: cost at the optimum"
          f" {sw.costs_mm[args.n // 2, args.n // 2]:.4g} mm, min {sw.costs_mm[i, j]:.4g} mm at"
          f" ({sw.frequencies_hz[j]:.3g} Hz, {sw.amplitudes_mm[i]:.3g} mm); outputs in {out}")
    return 0


def run_robustness(args: argparse.Namespace) -> int:
    problem = _optimized_problem(args.dir)
    out = prepare_out_dir(Path(args.dir) / "robustness", force=args.force)
    cond = problem.conditions[0]
    errors = np.round(np.linspace(0.0, args.max_error, args.n_errors), 6)
    rb = robustness(problem.scene, cond.target, cond.frequency_hz, cond.amplitude_mm, errors, n_seeds=args.seeds, mode=args.mode,
                    seed=args.seed, n_periods=problem.sim.n_periods, cost=problem.opt.cost, cost_options=problem.opt.cost_options,
                    **_study_kwargs(problem))
    stats = rb.stats()
    write_json(out / "robustness.json", {"mode": args.mode, "seeds": args.seeds, "seed": args.seed, "wall_s": rb.wall_s, "per_error_factor": stats})
    np.savez(out / "robustness.npz", error_factors=rb.error_factors, n_invalid=np.array(rb.n_invalid),
             **{f"costs_mm_{k}": c for k, c in enumerate(rb.costs_mm)})
    plot.plot_robustness(out / "robustness.png", rb, problem.base.corners.numpy())
    for s in stats:
        mean = "n/a" if s["mean_cost_mm"] is None else f"{s['mean_cost_mm']:.4g} +- {s['std_cost_mm']:.2g} mm"
        print(f"e_f = {s['error_factor']:.3g}: cost {mean} ({s['n_valid']} valid, {s['n_invalid']} invalid)")
    print(f"{rb.wall_s:.1f} s; outputs in {out}")
    return 0
