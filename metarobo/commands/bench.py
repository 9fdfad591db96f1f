"""``metarobo bench effects|speed|env``: benchmarks that write tables, never timed tests."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (cost per effect, speed)")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH")
    bsub.required = True
    e = bsub.add_parser("effects", help="cost of each effect per force evaluation on a scene")
    e.add_argument("--config", default=str(Path(__file__).resolve().parents[2] / "experiments" / "bench_13x7.yaml"))
    e.add_argument("--batch", type=int, default=1)
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=run_effects)
    s = bsub.add_parser("speed", help="forward and gradient time of the speed-benchmark scene")
    s.add_argument("--config", default=str(Path(__file__).resolve().parents[2] / "experiments" / "bench_13x7.yaml"))
    s.add_argument("--repeats", type=int, default=3)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=run_speed)
    v = bsub.add_parser("env", help="walker env steps per second, single env and batched vector env")
    v.add_argument("--n-envs", type=int, default=64, help="parallel envs in the vector env")
    v.add_argument("--steps", type=int, default=200, help="env steps timed per measurement")
    v.add_argument("--control-period-s", type=float, default=0.02, help="simulated time per env step (s)")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    v.set_defaults(func=run_env)


def run_effects(args: argparse.Namespace) -> int:
    from metarobo.benchmarks import effect_costs

    rows = effect_costs(args.config, batch=args.batch)
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{'effect':<20}{'us per evaluation':>20}")
        for name, us in rows.items():
            print(f"{name:<20}{us:>20.1f}")
    return 0


def run_speed(args: argparse.Namespace) -> int:
    from metarobo.benchmarks import speed

    res = speed(args.config, repeats=args.repeats)
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0


def run_env(args: argparse.Namespace) -> int:
    from envs.bench import bench_env

    res = bench_env(n_envs=args.n_envs, n_steps=args.steps, control_period_s=args.control_period_s)
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0
