"""Simulator-only vs surrogate-assisted velocity search of the floor walker at equal wall time
(issue 20; docs/surrogate.md 'Walker velocity').

``python -m training.walker_compare --out runs/swv/compare`` runs, in alternation on the same
machine (A B A B ...), ``metarobo optimize-velocity experiments/walker_velocity.yaml`` as configured
(A: one MMA start on native gradients; with ``--methods`` also a multi-start MMA of the same budget)
and the surrogate-assisted search of
``experiments/surrogate_walker_velocity.yaml`` (B: one simulator refinement start after screening,
surrogate MMA and one verification batch). Each run's timeline is the best feasible single-run
velocity (mm/s, at the lowest penalised cost so far, as ``optimize-velocity`` reports it) against
the wall time since the run started (s). ``result.json`` holds every run's timeline, final
velocity, wall time and simulator evaluations, and per round the velocity each reached by the
other's end (equal wall time) and the time each took to reach the other's best; with
``--offline-s`` (the surrogate's data generation and training, s) also the amortised comparison
(that time added to B's), and each method's best design re-simulated at other windows and a smaller
step (:func:`robustness`)."""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np
import torch

from metarobo.config import load_checked
from metarobo.errors import SimulationError
from metarobo.optimize import append_history, best_record, load_history, optimize
from metarobo.outputs import prepare_out_dir, write_json
from metarobo.walker import velocity_problem_from_config
from metarobo.walker_surrogate import surrogate_velocity_search, walker_search_settings

__all__ = ["CHECKS", "METHODS", "check_designs", "main", "robustness", "start_frequencies", "reach_time", "timeline", "velocity_at"]


def timeline(history: Path, times: dict[int, float], tol: float, offset_s: float = 0.0) -> list[tuple[float, float]]:
    """(wall time s, best feasible velocity so far mm/s) after every recorded evaluation of
    ``history`` whose time ``times[eval]`` (s since the run began) was seen; the best is the record
    of the lowest penalised cost within ``tol`` of the constraints (its velocity without the penalty)."""
    best_cost, best_v, out = np.inf, np.nan, []
    for r in load_history(history):
        if r["cost_mm"] is not None and r["violation"] <= tol and r["cost_mm"] < best_cost:
            best_cost, best_v = r["cost_mm"], -r["costs_mm"][0]
        if r["eval"] in times:
            out.append((times[r["eval"]] + offset_s, best_v))
    return out


def velocity_at(line: list[tuple[float, float]], t_s: float) -> float:
    """The best velocity (mm/s) a timeline had reached by ``t_s`` (NaN before its first point)."""
    vals = [v for t, v in line if t <= t_s]
    return vals[-1] if vals else float("nan")


def reach_time(line: list[tuple[float, float]], velocity: float) -> float | None:
    """The first wall time (s) a timeline reached ``velocity`` mm/s (None: never)."""
    return next((t for t, v in line if v >= velocity), None)


#: the methods: ``optimize-velocity`` as configured (one MMA start at the config's design and f),
#: multi-start MMA (the config's start, then the start design at ``--starts - 1`` frequencies spread
#: evenly over the bounds, each start ``maxeval / starts`` evaluations, one after the other) and the
#: surrogate-assisted search
METHODS = ("simulator_only", "simulator_multistart", "surrogate_assisted")


def start_frequencies(f0: float, bounds_hz: tuple[float, float], n_starts: int) -> list[float]:
    """The multi-start's frequencies (Hz): the config's ``f0``, then the centres of ``n_starts - 1``
    equal bands of ``bounds_hz``."""
    lo, hi = bounds_hz
    return [f0] + [lo + (hi - lo) * (j + 0.5) / (n_starts - 1) for j in range(n_starts - 1)]


#: the settings a final design is re-checked at: (label, periods, periods averaged, step factor)
CHECKS = (("periods 9-12", 12, 4, 1.0), ("periods 9-12 at 0.8 x the step", 12, 4, 0.8), ("periods 13-24", 24, 12, 1.0), ("periods 21-24", 24, 4, 1.0))


def robustness(cfg: dict, x: np.ndarray) -> dict:
    """Single-run velocity (mm/s) and penetration (mm) of design vector ``x`` at every setting of
    :data:`CHECKS` (another window, a smaller step, a longer horizon; docs/walker.md), and its f (Hz)."""
    out: dict = {}
    for label, n_periods, n_cycles, factor in CHECKS:
        c = copy.deepcopy(cfg)
        c["simulation"]["n_periods"], c["velocity"]["n_cycles"] = n_periods, n_cycles
        p = velocity_problem_from_config(c)
        p.dt = p.step() * factor
        ev = p.evaluate(x, gradient=False)
        out[label] = {"velocity_mm_s": -ev.costs_mm[0], "overlap_mm": ev.overlap_penalty_mm / p.opt.overlap_penalty if p.opt.overlap_penalty else None}
    out["frequency_hz"] = float(p.unpack(torch.as_tensor(x))[1][0])
    return out


def check_designs(cfg: dict, out: Path, methods: list[str]) -> dict:
    """:func:`robustness` of each method's best design of round 0 under ``out``; also written to ``out/robustness.json``."""
    tol = velocity_problem_from_config(cfg).opt.constraints.tol
    checks = {}
    for kind in methods:
        x = np.asarray(best_record(load_history(out / f"round0_{kind}" / "history.jsonl"), tol)["x"])
        checks[kind] = robustness(cfg, x)
        print(kind, json.dumps(checks[kind]), flush=True)
    write_json(out / "robustness.json", checks)
    return checks


def _run(kind: str, out: Path, cfg: dict, surrogate: str, sim_maxeval: int | None, refine_maxeval: int | None, n_starts: int = 5) -> dict:
    import dataclasses

    problem = velocity_problem_from_config(cfg, sim_maxeval)
    times: dict[int, float] = {}
    t0 = time.perf_counter()

    def stamp(i: int, _ev) -> None:
        times[i] = time.perf_counter() - t0

    if kind == "simulator_only":
        res = optimize(problem, out / "history.jsonl", progress=False, callback=stamp)
        info = {"n_evaluations": res.n_evaluations, "stop_reason": res.stop_reason, "stages": []}
    elif kind == "simulator_multistart":
        f0 = float(problem.f0[0])
        budget = problem.opt.maxeval // n_starts
        records, reasons = [], []
        (out / "history.jsonl").write_text("")
        for j, f in enumerate(start_frequencies(f0, (f0 * problem.lower[-1], f0 * problem.upper[-1]), n_starts)):
            part = copy.copy(problem)
            part.opt = dataclasses.replace(problem.opt, maxeval=budget)
            offset = len(records)
            x0 = problem.x0.copy()
            x0[-1] = f / f0
            try:
                res = optimize(part, out / f"history_start{j}.jsonl", progress=False, x0=x0,
                               callback=lambda i, ev, o=offset: stamp(o + i, ev))
            except SimulationError as exc:  # the start itself fails (blocks through the contact barrier): next start
                reasons.append(f"{f:.2f} Hz: the start failed ({exc})")
                continue
            records += [{**r, "eval": offset + r["eval"], "start": j} for r in res.history]
            reasons.append(f"{f:.2f} Hz: {res.stop_reason}")
        append_history(out / "history.jsonl", records)
        info = {"n_evaluations": len(records), "stop_reason": "; ".join(reasons), "stages": []}
    else:
        exp, s = walker_search_settings(surrogate)
        if refine_maxeval is not None:
            s = dataclasses.replace(s, refine_maxeval=refine_maxeval)
        res = surrogate_velocity_search(problem, exp, s, out, progress=False, callback=stamp)
        info = {"n_evaluations": res["n_evaluations"], "stop_reason": res["stop_reason"], "stages": res["stages"],
                "velocity_verified_mm_s": res["velocity_verified_mm_s"]}
    wall = time.perf_counter() - t0
    line = timeline(out / "history.jsonl", times, problem.opt.constraints.tol)
    return {"method": kind, "wall_s": wall, "velocity_final_mm_s": line[-1][1] if line else None, "timeline": line, **info}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="experiments/walker_velocity.yaml", help="velocity config (default %(default)s)")
    ap.add_argument("--surrogate", default="experiments/surrogate_walker_velocity.yaml", help="walker-velocity surrogate config (default %(default)s)")
    ap.add_argument("--out", required=True, help="output folder: one folder per run, result.json")
    ap.add_argument("--rounds", type=int, default=2, help="A B rounds (default %(default)s)")
    ap.add_argument("--sim-maxeval", type=int, default=None, help="override optimizer.maxeval of the simulator-only run")
    ap.add_argument("--refine-maxeval", type=int, default=None, help="override search.refine_maxeval of the surrogate-assisted run")
    ap.add_argument("--methods", default="simulator_only,surrogate_assisted", help=f"comma-separated, run in this order each round, of {METHODS}")
    ap.add_argument("--starts", type=int, default=5, help="simulator_multistart: MMA starts (default %(default)s)")
    ap.add_argument("--offline-s", type=float, default=0.0, help="the surrogate's data generation + training wall time (s), for the amortised view")
    ap.add_argument("--check-only", action="store_true", help="only re-check the best designs of the comparison already in --out")
    ap.add_argument("--force", action="store_true", help="replace an existing output folder")
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    if set(methods) - set(METHODS) or "surrogate_assisted" not in methods or len(methods) < 2:
        raise SystemExit(f"--methods: the surrogate_assisted search and at least one of {METHODS[:2]}, got {args.methods!r}")
    cfg = load_checked(args.config, "optimisation")
    if args.check_only:  # the designs of an earlier comparison in --out, re-checked
        check_designs(cfg, Path(args.out), methods)
        return 0
    out = prepare_out_dir(args.out, force=args.force)
    runs, rounds = [], []
    for r in range(args.rounds):
        done = {}
        for kind in methods:
            d = out / f"round{r}_{kind}"
            d.mkdir()
            run = _run(kind, d, cfg, args.surrogate, args.sim_maxeval, args.refine_maxeval, args.starts)
            runs.append({"round": r, **run})
            done[kind] = run
            print(f"round {r} {kind}: {run['velocity_final_mm_s']:.3f} mm/s in {run['wall_s']:.1f} s, {run['n_evaluations']} evaluations", flush=True)
        b = done["surrogate_assisted"]
        for kind in (m for m in methods if m != "surrogate_assisted"):
            a = done[kind]
            equal = min(a["wall_s"], b["wall_s"])
            b_amortised = [(t + args.offline_s, v) for t, v in b["timeline"]]
            rounds.append({
                "round": r, "baseline": kind, "equal_wall_s": equal,
                "baseline_at_equal_mm_s": velocity_at(a["timeline"], equal), "surrogate_assisted_at_equal_mm_s": velocity_at(b["timeline"], equal),
                "baseline_reaches_surrogate_best_s": reach_time(a["timeline"], b["velocity_final_mm_s"]),
                "surrogate_assisted_reaches_baseline_best_s": reach_time(b["timeline"], a["velocity_final_mm_s"]),
                "amortised_surrogate_reaches_baseline_best_s": reach_time(b_amortised, a["velocity_final_mm_s"]),
                "offline_s": args.offline_s,
            })
            print(json.dumps(rounds[-1]), flush=True)
    write_json(out / "result.json", {"runs": runs, "rounds": rounds, "robustness": check_designs(cfg, out, methods),
                                     "config": args.config, "surrogate": args.surrogate})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
