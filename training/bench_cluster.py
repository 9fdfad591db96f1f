"""Throughput of ``surrogate generate`` in one process against a local Ray cluster, and the
per-task overhead of :mod:`metarobo.cluster` (docs/cluster.md has the figures)::

    python -m training.bench_cluster experiments/surrogate_multigait.yaml --samples 160 --workers 2 --pairs 2

Each pair runs the dataset in one process (torch's default threads), then on ``local:N`` (one
thread per worker), each into a fresh folder; the cluster runs also report the time their tasks
spent inside :func:`training.dataset.simulate_dataset_batch` (drawing and simulating a batch),
whose complement is the time outside the simulator (cluster start, worker start-up and imports,
transfers, idle workers at the end). Last, the steady-state overhead of one task: 200 tasks that
return at once, given the experiment as their shared payload, after a warm-up round."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from metarobo.cluster import ClusterSpec, gather, parse_cluster, session
from training.dataset import generate, load_experiment


def _nothing(shared: object, k: int) -> int:
    return k


def run_once(exp, spec: ClusterSpec | None) -> dict:
    """One dataset into a fresh folder: wall time (s) and, per batch, the task's own time (s, 0.1 s resolution)."""
    tasks: list[float] = []

    def log(msg: str) -> None:
        tasks.append(float(re.search(r"([0-9.]+) s$", msg).group(1)))  # type: ignore[union-attr]  # generate's batch line
        if len(tasks) % 50 == 0:
            print(f"  {len(tasks)} batches, {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)

    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        generate(exp, Path(tmp) / "data", progress=False, log=log, cluster=spec)
        wall = time.perf_counter() - start
    return {"cluster": str(spec) if spec else None, "wall_s": round(wall, 2), "tasks": len(tasks), "task_s_sum": round(sum(tasks), 1)}


def task_overhead(exp, spec: ClusterSpec, n: int = 200) -> dict:
    """Cluster start (s) and the wall time per task (ms) of ``n`` empty tasks after a warm-up."""
    t0 = time.perf_counter()
    with session(spec):
        t1 = time.perf_counter()
        gather(spec, _nothing, exp, range(20))
        t2 = time.perf_counter()
        gather(spec, _nothing, exp, range(n))
        t3 = time.perf_counter()
    return {"cluster_start_s": round(t1 - t0, 2), "warm_up_20_tasks_s": round(t2 - t1, 2), "ms_per_task": round(1000 * (t3 - t2) / n, 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", help="surrogate config")
    p.add_argument("--samples", type=int, default=160, help="dataset size (overrides dataset.n_samples)")
    p.add_argument("--workers", type=int, default=2, help="local Ray workers")
    p.add_argument("--pairs", type=int, default=2, help="single/cluster pairs, run in alternation")
    p.add_argument("--runs", choices=("both", "cluster", "single"), default="both",
                   help="both: the pairs; cluster or single: that side alone (--pairs times), for a workload too long to pair (default %(default)s)")
    args = p.parse_args()
    exp = load_experiment(args.config)
    exp = dataclasses.replace(exp, data=dataclasses.replace(exp.data, n_samples=args.samples))
    spec = parse_cluster(f"local:{args.workers}")
    print(json.dumps({"torch_threads": torch.get_num_threads(), "samples": args.samples, "batch_size": exp.data.batch_size}))
    ratios = []
    for _ in range(args.pairs):
        if args.runs in ("both", "single"):
            one = run_once(exp, None)
            print(json.dumps({**one, "outside_tasks_fraction": round(1 - one["task_s_sum"] / one["wall_s"], 4)}), flush=True)
        if args.runs in ("both", "cluster"):
            many = run_once(exp, spec)
            busy = many["task_s_sum"] / (args.workers * many["wall_s"])
            speedup = {"speedup": round(one["wall_s"] / many["wall_s"], 3)} if args.runs == "both" else {}
            print(json.dumps({**many, "workers_busy_fraction": round(busy, 4), **speedup}), flush=True)
            ratios += [speedup["speedup"]] if speedup else []
    median = {"median_speedup": round(statistics.median(ratios), 3)} if ratios else {}
    print(json.dumps({**median, **task_overhead(exp, spec)}), flush=True)


if __name__ == "__main__":
    main()
