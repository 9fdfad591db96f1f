"""``metarobo bench effects|speed|env|walker|damping|accuracy|scaling|memory``: benchmarks that write tables, never timed tests."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from metarobo.outputs import FORCE_HELP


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
    s.add_argument("--repeats", type=int, default=5, help="timed calls after the first (medians reported)")
    s.add_argument("--eager", action="store_true", help="torch path without torch.compile (with --torch-path; no compile cost, slower steps)")
    s.add_argument("--torch-path", action="store_true", help="the torch path (autograd through the steps) instead of the native Verlet run and adjoint")
    s.add_argument("--batch", type=int, default=64, help="designs in the batched runs (0: skip the batch ratios)")
    s.add_argument("--solver", help="a registered solver instead of the config's (e.g. verlet4: the fourth-order composition)")
    s.add_argument("--cfl", type=float, help="dt * omega_max instead of the config's (e.g. verlet4 at 1.6: the JAX peer's 4e-6 mm accuracy)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=run_speed)
    v = bsub.add_parser("env", help="walker env steps per second, single env and batched vector env")
    v.add_argument("--n-envs", type=int, default=64, help="parallel envs in the vector env")
    v.add_argument("--steps", type=int, default=200, help="env steps timed per measurement")
    v.add_argument("--control-period-s", type=float, default=0.02, help="simulated time per env step (s)")
    v.add_argument("--model", choices=("full", "map"), default="full",
                   help="the env's dynamics: the full floor model (default) or the gait map (reduced model)")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    v.set_defaults(func=run_env)
    w = bsub.add_parser("walker", help="walker path evaluation and floor run: native Verlet operator vs the torch path")
    w.add_argument("--repeats", type=int, default=5, help="timed native calls (medians reported)")
    w.add_argument("--native-only", action="store_true", help="skip the torch-path comparison (its path evaluation takes minutes)")
    w.add_argument("--json", action="store_true", help="print one JSON object")
    w.set_defaults(func=run_walker)
    d = bsub.add_parser("damping", help="ground vs relative damping, and relative damping native vs the torch path (times in alternation)")
    d.add_argument("--config", default=str(Path(__file__).resolve().parents[2] / "experiments" / "ellipse_vertical.yaml"),
                   help="a scene with ground damping (its zeta is given to the relative damping)")
    d.add_argument("--periods", type=float, default=2.0, help="drive periods simulated (default 2)")
    d.add_argument("--repeats", type=int, default=5, help="timed pairs (medians reported)")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.set_defaults(func=run_damping)
    register_harnesses(bsub)


def run_effects(args: argparse.Namespace) -> int:
    from metarobo.bench.speed import effect_costs

    rows = effect_costs(args.config, batch=args.batch)
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{'effect':<20}{'us per evaluation':>20}")
        for name, us in rows.items():
            print(f"{name:<20}{us:>20.1f}")
    return 0


def run_speed(args: argparse.Namespace) -> int:
    from metarobo.bench.speed import speed

    if args.batch < 0 or (args.cfl is not None and not args.cfl > 0):
        raise SystemExit("metarobo bench speed: --batch must be >= 0 and --cfl > 0")
    try:
        res = speed(args.config, repeats=args.repeats, compile=not args.eager, batch=args.batch, cfl=args.cfl,
                    backend="torch" if args.torch_path else "auto", solver=args.solver)
    except ValueError as exc:
        raise SystemExit(f"metarobo bench speed: {exc}") from None
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0


def run_damping(args: argparse.Namespace) -> int:
    from metarobo.bench.damping import damping_models

    if not args.periods > 0 or args.repeats < 1:
        raise SystemExit("metarobo bench damping: --periods must be > 0 and --repeats >= 1")
    try:
        res = damping_models(args.config, args.periods, args.repeats)
    except ValueError as exc:  # a missing or unparsable config, or no ground damping: one line
        raise SystemExit(f"metarobo bench damping: {' '.join(str(exc).split())}") from None
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{args.config}: {res['t_end_s']:.3g} s simulated, {res['ground_n_steps']} steps; backends: ground {res['ground_backend']},"
          f" relative {res['relative_backend']}")
    print(f"{'pair (first / second)':<40}{'first (s)':>12}{'second (s)':>12}{'median ratio':>14}")
    for key in ("relative_over_ground_forward", "relative_over_ground_gradient", "torch_over_native_relative_forward",
                "torch_over_native_relative_gradient"):
        r = res[key]
        print(f"{key:<40}{r['first_s']:>12.4f}{r['second_s']:>12.4f}{r['ratio']:>14.2f}")
    return 0


def run_env(args: argparse.Namespace) -> int:
    from envs.bench import bench_env

    res = bench_env(n_envs=args.n_envs, n_steps=args.steps, control_period_s=args.control_period_s, model=args.model)
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0


def run_walker(args: argparse.Namespace) -> int:
    from metarobo.bench.walker import walker_speed

    if args.repeats < 1:
        raise SystemExit("metarobo bench walker: --repeats must be at least 1")
    res = walker_speed(repeats=args.repeats, torch_path=not args.native_only)
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0


def _grid(text: str) -> tuple[int, int]:
    """``13x7`` -> (13, 7)."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"grid must look like 13x7, got {text!r}") from None
    return cols, rows


def _harness_parser(bsub: argparse._SubParsersAction, name: str, help_text: str, func, config: bool = True) -> argparse.ArgumentParser:
    """A harness verb with the options they all share: --out (required), --force, --quick, --threads, --config."""
    p = bsub.add_parser(name, help=help_text)
    p.add_argument("--out", required=True, help="output folder (refused if it exists and is not empty, unless --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--quick", action="store_true", help="fewer, shorter cases")
    p.add_argument("--threads", type=int, default=1, help="torch threads per case (default 1)")
    if config:
        p.add_argument("--config", default=str(Path(__file__).resolve().parents[2] / "experiments" / "bench_13x7.yaml"))
    p.set_defaults(func=func)
    return p


def register_harnesses(bsub: argparse._SubParsersAction) -> None:
    """``bench accuracy|scaling|memory``: work-precision, cost vs size and gradient memory reports."""
    a = _harness_parser(bsub, "accuracy", "work-precision report: error vs time and memory of every solver (CSV, PNG)", run_accuracy)
    a.add_argument("--t-end", type=float, help="horizon (s) instead of the config's (--quick: half a drive period)")
    a.add_argument("--n-out", type=int, help="number of outputs instead of the config's")
    a.add_argument("--reference", help="reference.npz of an earlier run of the same scene and horizon to reuse")
    a.add_argument("--solvers", nargs="+", help="only the rows of these solvers (verlet, verlet4, euler, rk4, dopri5, bosh3, dopri8)")
    a.add_argument("--in-process", action="store_true", help="run every case in this process (faster; no peak memory)")
    s = _harness_parser(bsub, "scaling", "cost per force evaluation, per period and per block vs grid and batch size (CSV, PNG)", run_scaling)
    s.add_argument("--grids", nargs="+", type=_grid, help="grids as COLSxROWS (default 4x4 8x8 13x7 20x20 30x30 40x40)")
    s.add_argument("--batches", nargs="+", type=int, help="batch sizes on 13x7 (default 1 4 16 64 256)")
    s.add_argument("--periods", type=float, default=0.25, help="drive periods simulated per case")
    m = _harness_parser(bsub, "memory", "gradient memory and time: autograd vs checkpoint vs adjoint over horizons (CSV, PNG)", run_memory)
    m.add_argument("--grid", type=_grid, default=(4, 4), help="grid replacing the config's (default 4x4)")
    m.add_argument("--periods", nargs="+", type=float, help="horizons in drive periods (default 5 50 500)")
    m.add_argument("--max-mem-mb", type=float, default=6000.0, help="skip cases projected above this peak memory (MB)")
    m.add_argument("--max-case-s", type=float, default=900.0, help="skip cases projected above this wall time (s)")


def _finish(out: Path, summary: dict, started: float, csv_name: str) -> int:
    """Write metrics.json (with the total wall time) and print where the report is."""
    import time

    from metarobo.outputs import write_json

    summary["total_wall_s"] = time.perf_counter() - started
    write_json(out / "metrics.json", summary)
    print(f"wrote {out / csv_name}, {out / csv_name.replace('.csv', '.png')} and {out / 'metrics.json'} in {summary['total_wall_s']:.0f} s")
    return 0


def run_accuracy(args: argparse.Namespace) -> int:
    import time

    from metarobo.bench.accuracy import work_precision, work_precision_cases
    from metarobo.errors import ConfigError
    from metarobo.outputs import prepare_out_dir

    started = time.perf_counter()
    cases = [c for c in work_precision_cases(args.quick) if not args.solvers or c.solver in args.solvers]
    if not cases:
        raise ConfigError(f"--solvers {' '.join(args.solvers)}: no such rows (use verlet, verlet4, euler, rk4, dopri5, bosh3, dopri8)")
    out = prepare_out_dir(args.out, force=args.force)
    rows, summary = work_precision(
        args.config, out, quick=args.quick, t_end=args.t_end, n_out=args.n_out, cases=cases, reference=args.reference,
        threads=args.threads, isolate=not args.in_process,
    )
    summary.update(quick=args.quick, config=args.config, n_rows=len(rows))
    return _finish(out, summary, started, "work_precision.csv")


def run_scaling(args: argparse.Namespace) -> int:
    import time

    from metarobo.bench.scaling import BATCHES, GRIDS, scaling
    from metarobo.outputs import prepare_out_dir

    started = time.perf_counter()
    out = prepare_out_dir(args.out, force=args.force)
    grids = tuple(args.grids) if args.grids else ((4, 4), (8, 8), (13, 7)) if args.quick else GRIDS
    batches = tuple(args.batches) if args.batches else (1, 4, 16) if args.quick else BATCHES
    periods = min(args.periods, 0.05) if args.quick else args.periods
    _, summary = scaling(out, args.config, grids=grids, batches=batches, periods=periods, threads=args.threads)
    summary.update(quick=args.quick, config=args.config)
    return _finish(out, summary, started, "scaling.csv")


def run_memory(args: argparse.Namespace) -> int:
    import time

    from metarobo.bench.memory import PERIODS, gradient_memory
    from metarobo.outputs import prepare_out_dir

    started = time.perf_counter()
    out = prepare_out_dir(args.out, force=args.force)
    periods = tuple(args.periods) if args.periods else (0.05, 0.1, 0.2) if args.quick else PERIODS
    _, summary = gradient_memory(out, args.config, grid=args.grid, periods=periods, max_mem_mb=args.max_mem_mb, max_case_s=args.max_case_s,
                                 threads=args.threads)
    summary.update(quick=args.quick, config=args.config)
    print(summary["recommendation"])
    return _finish(out, summary, started, "memory.csv")
