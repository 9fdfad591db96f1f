"""Cost vs problem size behind ``metarobo bench scaling``: rotating-squares grids from 4 x 4 to
40 x 40 and batches of 1 to 256 scenes, default Verlet, forward only.

Each case runs in a fresh process (:func:`metarobo.bench.accuracy.run_isolated`) and measures

* ``force_eval_us``: one right-hand side ``System.rhs`` (all effects, no energy accumulators) at a
  small random state, median over ``repeats`` loops of ``n_calls`` calls (us);
* ``setup_s``: ``System(scene)`` plus ``omega_max()`` (s), which the first :func:`simulate` call of a
  scene pays (the result is cached by the scene's content, so later calls do not);
* ``sim_s``: one :func:`simulate` call over ``t_end`` after the setup and a short warm-up call (s):
  steps, system build and output assembly, and from it ``step_us = sim_s / n_force_evals`` and ``period_s = sim_s / periods``;
* per-block costs (``force_eval_us`` and ``step_us`` over n_blocks x batch, in us) and their ratio
  to the 13 x 7 single scene, which should stay within 1.5 (linear growth).
"""

from __future__ import annotations

import copy
import importlib
import math
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from metarobo.bench.accuracy import (
    DEFAULT_CONFIG,
    config_mapping,
    differentiable_scene,
    peak_rss_mb,
    run_isolated,
    write_csv,
)
from metarobo.errors import ConfigError
from metarobo.options import DEFAULT_CFL, Checks, SaveAt, Solver
from metarobo.scene import scene_from_config
from metarobo.simulate import simulate

__all__ = ["BATCHES", "GRIDS", "REFERENCE_SIZE", "plot_scaling", "scaling"]

GRIDS = ((4, 4), (8, 8), (13, 7), (20, 20), (30, 30), (40, 40))
BATCHES = (1, 4, 16, 64, 256)
#: the size the per-block costs are compared against (the thesis-size scene, batch 1)
REFERENCE_SIZE = (13, 7)
#: largest allowed ratio of the per-block cost to the 13 x 7 one, from 13 x 7 up
FLAT_LIMIT = 1.5
COLUMNS = [
    "series", "n_cols", "n_rows", "batch", "n_blocks", "force_eval_us", "step_us", "period_s", "setup_s", "sim_s",
    "n_force_evals", "us_per_block_eval", "us_per_block_step", "ratio_to_13x7", "peak_mem_mb",
]


def _cost(cfg: dict, batch: int, periods: float, n_calls: int, repeats: int, threads: int) -> dict[str, Any]:
    """Costs of one grid/batch (the worker run in a fresh process; see the module docstring)."""
    from metarobo.system import System

    importlib.import_module("torch._dynamo")  # torch.func's lazy import: a first-call cost, not setup

    torch.set_num_threads(threads)
    base = scene_from_config(cfg)
    period = float(torch.as_tensor(base.drive_period).max())
    scene = differentiable_scene(base, batch)[0]
    with torch.no_grad():
        system = System(scene)
        g = torch.Generator().manual_seed(0)
        z = (torch.rand(system.batch_size, system.dofs.n_z, generator=g, dtype=system.dtype) - 0.5) * 0.1
        p = torch.zeros_like(z)
        t = torch.tensor(0.25 * period, dtype=system.dtype)
        system.rhs(t, z, p, False)
        loops = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n_calls):
                system.rhs(t, z, p, False)
            loops.append((time.perf_counter() - t0) / n_calls)
        baseline = peak_rss_mb()
        t0 = time.perf_counter()
        System(scene).omega_max()
        setup = time.perf_counter() - t0
        run = lambda t_end: simulate(scene, t_end=t_end, saveat=SaveAt(n_out=3), solver=Solver(cfl=DEFAULT_CFL),
                                     checks=Checks(energy=False, max_energy_error=None))
        run(periods * period / 100)  # warm-up: the first call in a process pays lazy imports and first-use costs
        t0 = time.perf_counter()
        traj = run(periods * period)
        sim = time.perf_counter() - t0
    evals = traj.diagnostics["n_force_evals"]
    steady = sim  # omega_max is cached from the setup: the call is the steady-state cost
    return {
        "force_eval_us": 1e6 * statistics.median(loops),
        "setup_s": setup,
        "sim_s": sim,
        "n_force_evals": evals,
        "step_us": 1e6 * steady / evals,
        "period_s": steady / periods,
        "n_blocks": scene.design.n_blocks,
        "peak_mem_mb": max(0.0, peak_rss_mb() - baseline),
    }


def scaling(
    out_dir: str | Path,
    config: str | Path | dict = DEFAULT_CONFIG,
    grids: tuple[tuple[int, int], ...] = GRIDS,
    batches: tuple[int, ...] = BATCHES,
    periods: float = 0.25,
    n_calls: int = 50,
    repeats: int = 3,
    threads: int = 1,
) -> tuple[list[dict], dict]:
    """Write ``out_dir/scaling.csv`` (after every row) and ``scaling.png``; return rows and summary.

    Args:
        out_dir: an existing folder.
        config: the material, effects, clamps and drive (default the 13 x 7 bench scene); its grid
            is replaced by each of ``grids`` (n_cols, n_rows); the batches run on ``REFERENCE_SIZE``.
        periods: simulated drive periods per :func:`simulate` call.
        n_calls, repeats: force evaluations per timing loop, and loops (median).
        threads: torch threads per case.
    """
    if not grids and not batches:
        raise ConfigError("scaling: give at least one grid or batch size")
    if any(min(g) < 3 for g in grids) or any(b < 1 for b in batches):
        raise ConfigError("scaling: grids need at least 3 x 3 blocks (clamps and drive on the bottom row), batches >= 1")
    base = config_mapping(config)
    cases = [("grid", g, 1) for g in grids] + [("batch", REFERENCE_SIZE, b) for b in batches]
    out = Path(out_dir)
    rows: list[dict] = []
    comment = f"""cost vs problem size: verlet at cfl {DEFAULT_CFL}, forward only, {periods:g} drive periods per simulate call, {threads} torch thread(s)
force_eval_us: System.rhs per call (torch path, us), median of {repeats} loops of {n_calls}; setup_s: System + omega_max (s); sim_s: one simulate call after the setup (omega_max cached; s)
step_us = sim_s / n_force_evals (us); period_s = sim_s / periods (s per simulated period)
us_per_block_*: per block and batch element (us); ratio_to_13x7: us_per_block_eval over the 13 x 7 batch-1 value
peak_mem_mb: peak RSS of the case's subprocess above its mark after the rhs timing loops (MB)"""  # noqa: E501  (report header lines, written as they are)
    for series, (nc, nr), batch in tqdm(cases, desc="scaling", unit="case"):
        cfg = copy.deepcopy(base)
        cfg["grid"] = {"n_cols": nc, "n_rows": nr}
        m = run_isolated(_cost, cfg, batch, periods, n_calls, repeats, threads)
        blocks = m["n_blocks"] * batch
        rows.append({"series": series, "n_cols": nc, "n_rows": nr, "batch": batch, **m,
                     "us_per_block_eval": m["force_eval_us"] / blocks, "us_per_block_step": m["step_us"] / blocks})
        ref = next((r for r in rows if (r["n_cols"], r["n_rows"], r["batch"]) == (*REFERENCE_SIZE, 1)), None)
        for r in rows:
            r["ratio_to_13x7"] = math.nan if ref is None else r["us_per_block_eval"] / ref["us_per_block_eval"]
        write_csv(out / "scaling.csv", rows, COLUMNS, comment)
    plot_scaling(rows, out / "scaling.png")
    big = [r for r in rows if r["n_blocks"] * r["batch"] >= REFERENCE_SIZE[0] * REFERENCE_SIZE[1] and math.isfinite(r["ratio_to_13x7"])]
    worst = max(big, key=lambda r: r["ratio_to_13x7"], default=None)
    summary = {
        "periods_per_call": periods, "threads": threads, "flat_limit": FLAT_LIMIT,
        "worst_ratio_to_13x7": None if worst is None else worst["ratio_to_13x7"],
        "worst_case": None if worst is None else f"{worst['n_cols']} x {worst['n_rows']} batch {worst['batch']}",
        "flat": None if worst is None else worst["ratio_to_13x7"] <= FLAT_LIMIT,
    }
    return rows, summary


def plot_scaling(rows: list[dict], path: Path) -> None:
    """Three log-log panels over the total number of blocks (n_blocks x batch): time per simulated
    period, time per force evaluation, and cost per block; grids and batches as two series."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    panels = (("period_s", "s per simulated period"), ("force_eval_us", "us per force evaluation"), ("us_per_block_eval", "us per block per force evaluation"))
    for ax, (key, label) in zip(axes, panels):
        for series, marker in (("grid", "o"), ("batch", "s")):
            rs = sorted((r for r in rows if r["series"] == series), key=lambda r: r["n_blocks"] * r["batch"])
            label = f"{series} (force eval)" if key != "period_s" else series
            ax.plot([r["n_blocks"] * r["batch"] for r in rs], [r[key] for r in rs], marker=marker, label=label)
            if key == "us_per_block_eval":
                ax.plot([r["n_blocks"] * r["batch"] for r in rs], [r["us_per_block_step"] for r in rs], marker=marker, ls="--", label=f"{series} (whole step)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("blocks x batch")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"cost vs size (verlet, cfl {DEFAULT_CFL}); per-block cost should be flat from 13 x 7 up")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
