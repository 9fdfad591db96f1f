"""Simulator-only vs surrogate-assisted velocity search of the floor walker at equal wall time
(issue 20; docs/surrogate.md 'Walker velocity').

``python -m training.walker_compare --out runs/swv/compare`` runs, in alternation on the same
machine (A B A B ...), ``metarobo optimize-velocity experiments/walker_velocity.yaml`` as configured
(A: one MMA start on native gradients) and the surrogate-assisted search of
``experiments/surrogate_walker_velocity.yaml`` (B: one simulator refinement start after screening,
surrogate MMA and one verification batch). Each run's timeline is the best feasible single-run
velocity (mm/s, at the lowest penalised cost so far, as ``optimize-velocity`` reports it) against
the wall time since the run started (s). ``result.json`` holds every run's timeline, final
velocity, wall time and simulator evaluations, and per round the velocity each reached by the
other's end (equal wall time) and the time each took to reach the other's best; with
``--offline-s`` (the surrogate's data generation and training, s) also the amortised comparison
(that time added to B's)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from metarobo.config import load_checked
from metarobo.optimize import load_history, optimize
from metarobo.outputs import prepare_out_dir, write_json
from metarobo.walker import velocity_problem_from_config
from metarobo.walker_surrogate import surrogate_velocity_search, walker_search_settings

__all__ = ["main", "reach_time", "timeline", "velocity_at"]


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


def _run(kind: str, out: Path, cfg: dict, surrogate: str, sim_maxeval: int | None, refine_maxeval: int | None) -> dict:
    import dataclasses

    problem = velocity_problem_from_config(cfg, sim_maxeval)
    times: dict[int, float] = {}
    t0 = time.perf_counter()

    def stamp(i: int, _ev) -> None:
        times[i] = time.perf_counter() - t0

    if kind == "simulator_only":
        res = optimize(problem, out / "history.jsonl", progress=False, callback=stamp)
        info = {"n_evaluations": res.n_evaluations, "stop_reason": res.stop_reason, "stages": []}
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
    ap.add_argument("--offline-s", type=float, default=0.0, help="the surrogate's data generation + training wall time (s), for the amortised view")
    ap.add_argument("--force", action="store_true", help="replace an existing output folder")
    args = ap.parse_args(argv)
    cfg = load_checked(args.config, "optimisation")
    out = prepare_out_dir(args.out, force=args.force)
    runs, rounds = [], []
    for r in range(args.rounds):
        pair = {}
        for kind in ("simulator_only", "surrogate_assisted"):
            d = out / f"round{r}_{kind}"
            d.mkdir()
            run = _run(kind, d, cfg, args.surrogate, args.sim_maxeval, args.refine_maxeval)
            runs.append({"round": r, **run})
            pair[kind] = run
            print(f"round {r} {kind}: {run['velocity_final_mm_s']:.3f} mm/s in {run['wall_s']:.1f} s, {run['n_evaluations']} evaluations", flush=True)
        a, b = pair["simulator_only"], pair["surrogate_assisted"]
        equal = min(a["wall_s"], b["wall_s"])
        b_amortised = [(t + args.offline_s, v) for t, v in b["timeline"]]
        rounds.append({
            "round": r, "equal_wall_s": equal,
            "simulator_only_at_equal_mm_s": velocity_at(a["timeline"], equal), "surrogate_assisted_at_equal_mm_s": velocity_at(b["timeline"], equal),
            "simulator_only_reaches_surrogate_best_s": reach_time(a["timeline"], b["velocity_final_mm_s"]),
            "surrogate_assisted_reaches_simulator_best_s": reach_time(b["timeline"], a["velocity_final_mm_s"]),
            "amortised_surrogate_reaches_simulator_best_s": reach_time(b_amortised, a["velocity_final_mm_s"]),
            "offline_s": args.offline_s,
        })
        print(json.dumps(rounds[-1]), flush=True)
    write_json(out / "result.json", {"runs": runs, "rounds": rounds, "config": args.config, "surrogate": args.surrogate})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
