"""Gradient memory and time behind ``metarobo bench memory``: Verlet's native discrete adjoint (the
default, :mod:`metarobo.native.verlet`), autograd through Verlet's steps (``backend="torch"``), checkpointed
autograd (``Gradient("checkpoint")``) and the continuous adjoint (dopri5, ``Gradient("adjoint")``) over growing
horizons, each case in a fresh process (peak RSS above its baseline, see
:mod:`metarobo.bench.accuracy`). Gradient of the mean squared endeffector displacement w.r.t.
all corners, f and A.

A case whose projection from the same mode's previous horizon (memory and time grow linearly
with the horizon for autograd; time for all) exceeds ``max_mem_mb`` or ``max_case_s`` is not run;
its row says so and carries the projection, marked as such.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from metarobo.bench.accuracy import (
    ATOL_PER_RTOL,
    DEFAULT_CONFIG,
    config_mapping,
    measure,
    run_isolated,
    write_csv,
)
from metarobo.errors import ConfigError
from metarobo.options import DEFAULT_CFL, Gradient, SaveAt, Solver
from metarobo.scene import scene_from_config

__all__ = ["ADJOINT_RTOL", "MODES", "PERIODS", "gradient_memory", "plot_memory", "recommendation"]

PERIODS = (5, 50, 500)
#: adaptive tolerance of the adjoint mode (atol = ATOL_PER_RTOL * rtol)
ADJOINT_RTOL = 1e-6
MODES = {
    "autograd": {"solver": Solver("verlet", cfl=DEFAULT_CFL), "backend": "torch"},
    "native": {"solver": Solver("verlet", cfl=DEFAULT_CFL)},
    "checkpoint": {"solver": Solver("verlet", cfl=DEFAULT_CFL), "gradient": Gradient("checkpoint"), "backend": "torch"},
    "adjoint": {"solver": Solver("dopri5", rtol=ADJOINT_RTOL, atol=ADJOINT_RTOL * ATOL_PER_RTOL), "gradient": Gradient("adjoint")},
}
COLUMNS = ["mode", "periods", "n_out", "wall_s", "wall_forward_s", "n_force_evals", "peak_mem_mb", "mb_per_period", "grad_rel_diff_vs_autograd",
           "projected_mem_mb", "projected_wall_s", "note"]


def gradient_memory(
    out_dir: str | Path,
    config: str | Path | dict = DEFAULT_CONFIG,
    grid: tuple[int, int] | None = (4, 4),
    periods: tuple[float, ...] = PERIODS,
    outputs_per_period: int = 50,
    max_mem_mb: float = 6000.0,
    max_case_s: float = 900.0,
    threads: int = 1,
) -> tuple[list[dict], dict]:
    """Write ``out_dir/memory.csv`` (after every row) and ``memory.png``; return rows and summary.

    Args:
        config: the scene (default the bench scene's material, effects, clamps and drive).
        grid: (n_cols, n_rows) replacing the config's grid (default 4 x 4 so that long horizons
            fit; None keeps the config's grid).
        periods: horizons in drive periods, ascending.
        outputs_per_period: output times per period (the bench scene has 50); checkpointing
            recomputes one output interval at a time, so this sets its memory/time trade.
        max_mem_mb, max_case_s: skip a case projected beyond these (MB, s).
        threads: torch threads per case.
    """
    if list(periods) != sorted(periods) or not periods or min(periods) <= 0:
        raise ConfigError(f"memory: periods must be positive and ascending, got {periods}")
    cfg = config_mapping(config)
    if grid is not None:
        cfg["grid"] = {"n_cols": int(grid[0]), "n_rows": int(grid[1])}
    scene = scene_from_config(cfg)
    if scene.drive_period is None:
        raise ConfigError("memory: the scene needs a periodic drive (horizons are counted in periods)")
    period = float(torch.as_tensor(scene.drive_period).max())
    out = Path(out_dir)
    comment = f"""gradient memory and time, {scene.design.n_cols} x {scene.design.n_rows} blocks, drive period {period:.6g} s, {outputs_per_period} outputs per period, {threads} torch thread(s)
modes: native = verlet cfl {DEFAULT_CFL}, native run and discrete adjoint; autograd = the same steps, autograd through them; checkpoint = same with checkpoint=True; adjoint = dopri5 rtol {ADJOINT_RTOL:g} continuous adjoint
wall_s: forward + backward (s); peak_mem_mb: peak RSS of the case's subprocess above its baseline (MB); mb_per_period = peak_mem_mb / periods
grad_rel_diff_vs_autograd: |g - g_autograd| / |g_autograd| at the same horizon
skipped rows: 'projected' values from the same mode's previous horizon, linear in the horizon, not measured"""  # noqa: E501  (report header lines, written as they are)
    rows: list[dict] = []
    grads: dict[tuple[str, float], np.ndarray] = {}
    cases = [(mode, p) for p in periods for mode in MODES]
    for mode, p in tqdm(cases, desc="gradient memory", unit="case"):
        n_out = max(2, round(p * outputs_per_period) + 1)
        row: dict[str, Any] = {"mode": mode, "periods": p, "n_out": n_out}
        prev = next((r for r in reversed(rows) if r["mode"] == mode and math.isfinite(r.get("peak_mem_mb", math.nan))), None)
        if prev is not None:
            scale = p / prev["periods"]
            mem = prev["peak_mem_mb"] * scale if mode in ("native", "autograd") else prev["peak_mem_mb"]
            wall = prev["wall_s"] * scale
            if mem > max_mem_mb or wall > max_case_s:
                row.update(peak_mem_mb=math.nan, wall_s=math.nan, projected_mem_mb=mem, projected_wall_s=wall,
                           note=f"skipped (not measured): projected {mem:.0f} MB, {wall:.0f} s, limits {max_mem_mb:.0f} MB, {max_case_s:.0f} s")
                rows.append(row)
                write_csv(out / "memory.csv", rows, COLUMNS, comment)
                continue
        m = run_isolated(measure, cfg, {**MODES[mode], "t_end": p * period, "saveat": SaveAt(n_out=n_out)}, True, threads=threads)
        grads[(mode, p)] = m["grad"]
        row.update({k: m[k] for k in ("wall_s", "wall_forward_s", "n_force_evals", "peak_mem_mb")}, mb_per_period=m["peak_mem_mb"] / p, note="")
        ref = grads.get(("autograd", p))
        row["grad_rel_diff_vs_autograd"] = math.nan if ref is None else float(np.linalg.norm(m["grad"] - ref) / np.linalg.norm(ref))
        rows.append(row)
        write_csv(out / "memory.csv", rows, COLUMNS, comment)
    plot_memory(rows, out / "memory.png", title=f"gradient memory and time, {scene.design.n_cols} x {scene.design.n_rows}")
    summary = {"grid": [scene.design.n_cols, scene.design.n_rows], "period_s": period, "threads": threads, "recommendation": recommendation(rows)}
    return rows, summary


def recommendation(rows: list[dict]) -> str:
    """One recommendation line from the measured rows (the longest horizon all modes ran);
    checkpointing is only recommended where it measurably saved memory (under half of autograd's)."""
    done = {(r["mode"], r["periods"]): r for r in rows if math.isfinite(r.get("peak_mem_mb", math.nan))}
    common = [p for p in sorted({r["periods"] for r in rows}) if all((m, p) in done for m in MODES)]
    if not common:
        return f"no horizon ran in all {len(MODES)} modes: no recommendation"
    p = common[-1]
    a, n, c, j = (done[(m, p)] for m in MODES)
    longest = max((r for r in done.values() if r["mode"] == "autograd"), key=lambda r: r["periods"])
    measured = (
        f"at {p:g} periods: native adjoint (verlet) {n['wall_s']:.3g} s and {n['peak_mem_mb']:.0f} MB;"
        f" autograd (verlet) {a['wall_s']:.3g} s and {a['peak_mem_mb']:.0f} MB, growing"
        f" {longest['mb_per_period']:.3g} MB per period; checkpoint=True {c['peak_mem_mb']:.0f} MB at {c['wall_s'] / a['wall_s']:.2g}x the time;"
        f" adjoint (dopri5) {j['peak_mem_mb']:.0f} MB at {j['wall_s'] / a['wall_s']:.2g}x the time."
    )
    native = (" The native adjoint is the default wherever it covers the scene (CPU; hinges, contact, ground damping;"
              " clamps and drives): autograd's discrete gradient, memory for the output states only.")
    if c["peak_mem_mb"] < 0.5 * a["peak_mem_mb"]:
        advice = (
            " Elsewhere use autograd while periods x batch x MB-per-period fits in memory, checkpoint=True beyond that"
            " (exact discrete gradient), the adjoint when memory must not grow at all."
        )
    else:
        advice = (
            " Elsewhere use autograd while periods x batch x MB-per-period fits in memory; checkpoint=True did not even halve the memory"
            " here, so beyond that use the adjoint (constant memory, continuous-limit gradient, tight rtol)."
        )
    return measured + native + advice


def plot_memory(rows: list[dict], path: Path, title: str = "") -> None:
    """Peak memory and wall time vs horizon (periods), log-log, one line per mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, key, label in ((axes[0], "peak_mem_mb", "peak memory above baseline (MB)"), (axes[1], "wall_s", "forward + backward (s)")):
        plotted = 0
        for mode, marker in zip(MODES, "o^sD"):
            rs = [r for r in rows if r["mode"] == mode and math.isfinite(r.get(key, math.nan)) and r[key] > 0]
            ax.plot([r["periods"] for r in rs], [r[key] for r in rs], marker=marker, label=mode)
            plotted += len(rs)
        if plotted:  # log axes need a positive value (a tiny case's memory above baseline can be 0)
            ax.set_xscale("log")
            ax.set_yscale("log")
        else:
            ax.text(0.5, 0.5, "no positive values measured", transform=ax.transAxes, ha="center")
        ax.set_xlabel("horizon (drive periods)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
