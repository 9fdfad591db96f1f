"""Work-precision benchmark behind ``metarobo bench accuracy``: trajectory and gradient error of
every solver against a tight float64 reference, with wall time, force evaluations and peak memory.

Each case runs in a fresh ``spawn`` subprocess (:func:`run_isolated`) so that its peak memory
is its own: peak resident set size (``resource.getrusage(RUSAGE_SELF).ru_maxrss``, the process's
high-water mark) after the run minus the high-water mark after imports, scene building and a
warm-up run over the first output interval (which also keeps first-call costs, such as lazy
imports, out of the timings). torch has no CPU allocator statistics, so RSS it is; it counts what
the run allocated on top of the baseline (autograd graph, solver buffers), in MB (2**20 bytes),
short by at most the warm-up interval's share (1 / (n_out - 1)).

The same subprocess runner, the differentiable scene and the CSV writer serve
:mod:`metarobo.bench.scaling` and :mod:`metarobo.bench.memory`.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import math
import multiprocessing
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from metarobo.config import load_checked, simulation_section, torch_dtype
from metarobo.errors import ConfigError, SimulationError
from metarobo.options import DEFAULT_CFL, DEFAULT_SOLVER, Checks, Gradient, SaveAt, Solver
from metarobo.scene import Scene, scene_from_config
from metarobo.simulate import simulate
from metarobo.solvers import solver_spec

__all__ = [
    "DEFAULT_CONFIG",
    "REFERENCE",
    "REFERENCE_CHECK",
    "Case",
    "config_mapping",
    "differentiable_scene",
    "measure",
    "peak_rss_mb",
    "reference_record",
    "plot_work_precision",
    "run_isolated",
    "work_precision",
    "work_precision_cases",
    "write_csv",
]

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "experiments" / "bench_13x7.yaml"
#: atol = ATOL_PER_RTOL * rtol for the adaptive methods (the ratio of simulate()'s defaults)
ATOL_PER_RTOL = 1e-2
#: the continuous reference: float64 dopri8, continuous adjoint for the gradient (:func:`simulate`'s keywords)
REFERENCE = {"solver": Solver("dopri8", rtol=1e-11, atol=1e-11 * ATOL_PER_RTOL), "gradient": Gradient("adjoint")}
CSV_COLUMNS = [
    "solver", "setting", "dtype", "gradient_mode", "error_mm", "grad_rel_error", "wall_s",
    "wall_forward_s", "n_steps", "n_force_evals", "peak_mem_mb", "dt_s", "note",
]


@dataclasses.dataclass(frozen=True)
class Case:
    """One row of the work-precision table.

    setting: dt * omega_max (cfl) for the fixed-step solvers (verlet, euler, torchdiffeq rk4),
    rtol for the adaptive ones (atol = ATOL_PER_RTOL * rtol). gradient_mode: native (Verlet as
    one native operator with its discrete adjoint, :mod:`metarobo.native.verlet`), autograd (through
    the solver's steps, torch path), checkpoint (autograd, recomputing each output interval),
    adjoint (continuous adjoint), none (forward only)."""

    solver: str
    setting: float
    dtype: str = "float64"
    gradient_mode: str = "autograd"

    def simulate_args(self, omega_max: float) -> dict[str, Any]:
        """Keywords of :func:`simulate` for this case (``omega_max`` in rad/s sets the step of the
        torchdiffeq fixed-step methods, rk4)."""
        spec = solver_spec(self.solver)
        if spec.symplectic:
            solver = Solver(self.solver, cfl=self.setting)
        elif spec.fixed_step:
            solver = Solver(self.solver, dt=self.setting / omega_max)
        else:
            solver = Solver(self.solver, rtol=self.setting, atol=self.setting * ATOL_PER_RTOL)
        mode = self.gradient_mode if self.gradient_mode in ("checkpoint", "adjoint") else "discrete"
        return {"solver": solver, "gradient": Gradient(mode), "dtype": torch_dtype(self.dtype),
                "backend": "auto" if self.gradient_mode in ("native", "none") else "torch"}

    @property
    def is_default(self) -> bool:
        """The solver simulate() uses by default, at its default step, in float64."""
        return self.solver == DEFAULT_SOLVER and self.setting == DEFAULT_CFL and self.dtype == "float64" and self.gradient_mode == "native"


#: independent check of the reference: autograd through fine-step Verlet (the torch path, not the
#: native adjoint the rows use), whose discrete gradient converges to the continuous one as O(dt^2);
#: checkpointed on the full horizon to bound memory
REFERENCE_CHECK = {"full": Case("verlet", 0.1, gradient_mode="checkpoint"), "quick": Case("verlet", 0.1)}


def reference_record() -> dict[str, Any]:
    """:data:`REFERENCE` as recorded (report, result.json, the reference cache's key): solver, rtol,
    atol and whether the gradient is the continuous adjoint."""
    solver, gradient = REFERENCE["solver"], REFERENCE.get("gradient", Gradient())
    return {"solver": solver.name, "rtol": solver.rtol, "atol": solver.atol, "adjoint": gradient.adjoint}


def work_precision_cases(quick: bool = False) -> list[Case]:
    """The rows of the report: fixed-step solvers over cfl, adaptive ones over rtol. Verlet's and
    verlet4's rows use the native adjoint (the default); one row at the default step shows autograd
    through the same steps (the same gradient, another cost)."""
    cfls = sorted({0.25, 0.5, 1.0, 1.9, DEFAULT_CFL})
    verlet = lambda c, dtype="float64": Case("verlet", c, dtype, gradient_mode="native")
    verlet4 = [Case("verlet4", c, gradient_mode="native") for c in (2.6, 1.6, 1.0)]
    if quick:
        return [
            *(verlet(c) for c in cfls),
            *verlet4,
            Case("verlet", DEFAULT_CFL),
            *(verlet(c, "float32") for c in (DEFAULT_CFL, 1.9)),
            *(Case("euler", c) for c in (0.5, 1.9)),
            *(Case("dopri5", r, gradient_mode="adjoint") for r in (1e-3, 1e-6)),
        ]
    # most telling rows first, so that an interrupted run (the CSV is rewritten per row) keeps them
    return [
        *(verlet(c) for c in sorted(cfls, key=lambda c: c != DEFAULT_CFL)),
        *verlet4,
        Case("verlet", DEFAULT_CFL),
        *(Case("dopri5", r, gradient_mode="adjoint") for r in (1e-3, 1e-5)),
        *(verlet(c, "float32") for c in (0.5, 1.9, 0.25)),
        *(Case("euler", c) for c in (0.5, 1.9, 0.25)),
        verlet(1.5),
        *(Case("rk4", c) for c in (0.5, 1.9)),
        Case("dopri5", 1e-7, gradient_mode="adjoint"),
        Case("dopri5", 1e-3),
        *(Case("bosh3", r, gradient_mode="adjoint") for r in (1e-3, 1e-6)),
        Case("dopri8", 1e-6, gradient_mode="adjoint"),
        Case("verlet", DEFAULT_CFL, gradient_mode="checkpoint"),
    ]


def differentiable_scene(scene: Scene, batch: int = 1) -> tuple[Scene, list[torch.Tensor]]:
    """``scene`` with its corners (mm) and its first drive's frequency (Hz) and amplitude (mm) as
    fresh leaf tensors (float64) that require gradients; with ``batch`` > 1 the amplitudes are
    spread over +-20 % so that the batch elements differ (shape (batch,))."""
    if not scene.drives:
        raise ConfigError("the benchmark scene needs a drive (its frequency and amplitude are differentiated)")
    drive = scene.drives[0]
    sig = drive.signal
    corners = scene.design.corners.detach().clone().requires_grad_(True)
    f0, a0 = float(sig.frequency_hz), float(sig.amplitude_mm)
    if batch == 1:
        f = torch.tensor(f0, dtype=torch.float64)
        a = torch.tensor(a0, dtype=torch.float64)
    else:
        f = torch.full((batch,), f0, dtype=torch.float64)
        a = a0 * torch.linspace(0.8, 1.2, batch, dtype=torch.float64)
    f.requires_grad_(True)
    a.requires_grad_(True)
    sc = scene.replace(design=scene.design.with_corners(corners), drives=(dataclasses.replace(drive, signal=type(sig)(f, a)), *scene.drives[1:]))
    return sc, [corners, f, a]


def peak_rss_mb() -> float:
    """High-water resident set size of this process (MB; Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _run(base: Scene, sim: dict[str, Any], gradient: bool, batch: int) -> tuple[Any, np.ndarray | None, float, float]:
    """One simulation (and backward pass): (trajectory, flat gradient, forward s, total s)."""
    scene, leaves = differentiable_scene(base, batch)
    t0 = time.perf_counter()
    with torch.set_grad_enabled(gradient):
        traj = simulate(scene, checks=Checks(energy=False, max_energy_error=None), **sim)
    forward = time.perf_counter() - t0
    grad = None
    if gradient:
        (traj.endeffector_path() ** 2).mean().backward()
        grad = torch.cat([p.grad.reshape(-1) for p in leaves]).double().numpy()
    return traj, grad, forward, time.perf_counter() - t0


def measure(cfg: dict, sim: dict[str, Any], gradient: bool, batch: int = 1, threads: int = 1, repeats: int = 1) -> dict[str, Any]:
    """Simulate ``cfg``'s scene with ``simulate(**sim)`` (``sim`` holds t_end s and saveat) and, if
    ``gradient``, backpropagate the mean squared endeffector displacement (mm^2), ``repeats``
    times after one untimed warm-up over the first output interval (first-call costs: lazy
    imports, allocator growth). Returns median wall times (s), force evaluations, the endeffector
    path of batch element 0 (n_out, 2) mm, the gradient w.r.t. corners, f and A (one flat float64
    array), and the peak memory above the high-water mark after the warm-up (MB)."""
    import torchdiffeq  # noqa: F401  (loaded before the memory baseline)

    torch.set_num_threads(threads)
    base = scene_from_config(cfg)
    warm_t = float(sim["t_end"]) / (sim.get("saveat", SaveAt()).n_out - 1)
    _run(base, {**sim, "t_end": warm_t, "saveat": SaveAt(n_out=2)}, gradient, batch)
    baseline = peak_rss_mb()
    runs = [_run(base, sim, gradient, batch) for _ in range(repeats)]
    traj, grad = runs[-1][:2]
    d = traj.diagnostics
    return {
        "path": traj.endeffector_path()[0].detach().double().numpy(),
        "grad": grad,
        "wall_s": statistics.median(r[3] for r in runs),
        "wall_forward_s": statistics.median(r[2] for r in runs),
        "n_force_evals": d["n_force_evals"],
        "n_steps": d["n_steps"],
        "dt_s": d["dt_s"],
        "n_blocks": base.design.n_blocks,
        "peak_mem_mb": max(0.0, peak_rss_mb() - baseline),
    }


def run_isolated(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a fresh spawned process (its own memory high-water mark, no
    state left over from earlier cases); exceptions are re-raised here."""
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(fn, args, kwargs)


def write_csv(path: Path, rows: list[dict], columns: list[str], comment: str) -> None:
    """``rows`` as CSV with the given columns, after ``#``-prefixed comment lines (units, method)."""
    with open(path, "w", newline="") as fh:
        fh.writelines(f"# {line}\n" for line in comment.strip().splitlines())
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def config_mapping(config: str | Path | dict) -> dict:
    """A private copy of a config mapping, or the mapping loaded from a config file."""
    return copy.deepcopy(config) if isinstance(config, dict) else load_checked(config, "experiment")


def _config(config: str | Path | dict, t_end: float | None, n_out: int | None) -> tuple[dict, float, int]:
    """(config mapping, horizon s, outputs): the config's simulation horizon unless overridden."""
    cfg = config_mapping(config)
    opts = simulation_section(cfg, "simulate").simulate_args(scene_from_config(cfg))
    return cfg, float(t_end or opts["t_end"]), int(n_out or opts["saveat"].n_out)


def _measure_case(isolate: bool, *args: Any, **kwargs: Any) -> dict[str, Any]:
    """:func:`measure` in a fresh process, or in this one (then without a peak memory)."""
    if isolate:
        return run_isolated(measure, *args, **kwargs)
    return {**measure(*args, **kwargs), "peak_mem_mb": math.nan}


#: the ``--quick`` reference of the default scene, shipped because it is the slow part of a quick
#: run (dopri8 at rtol 1e-11 with the continuous adjoint: about 4 minutes on one core)
SHIPPED_REFERENCES = {"quick": DEFAULT_CONFIG.parent / "data" / "bench_13x7_quick_reference.npz"}
#: a shipped reference is used only if its check case, rerun now, reproduces the stored one this
#: closely (mm; relative for the gradient): otherwise the physics changed and it is recomputed
SHIPPED_MATCH = (1e-10, 1e-8)


def _scene_key(cfg: dict) -> str:
    """Hash of everything in a config but its ``simulation`` section (which the rows override)."""
    import hashlib
    import json

    scene = {k: v for k, v in cfg.items() if k not in ("simulation", "_base_dir")}
    return hashlib.sha256(json.dumps(scene, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _load_reference(path: Path, key: dict) -> dict:
    data = np.load(path, allow_pickle=False)
    stored = {k: data[k].item() if k in data.files else None for k in key}
    if stored != key:
        raise ConfigError(f"reference {path} was computed for {stored}, this run needs {key}")
    return {k: data[k] for k in data.files if k not in key}


def _reference(cfg: dict, t_end: float, n_out: int, check: Case, out_dir: Path, cached: Path | None, threads: int, isolate: bool,
               shipped: Path | None = None) -> dict:
    """Reference path (n_out, 2) mm and gradient, and the same from the ``check`` case; cached as
    ``out_dir/reference.npz`` (``cached``: reuse an earlier run's file if it matches; ``shipped``:
    reuse it if it matches and its check case, rerun now, reproduces it within ``SHIPPED_MATCH``)."""
    from metarobo.system import System

    key = {"t_end": t_end, "n_out": n_out, "n_blocks": scene_from_config(cfg).design.n_blocks, "scene": _scene_key(cfg),
           "reference": repr(reference_record()), "check": repr(check)}
    def omega() -> float:  # the Hessian only when a case runs
        return System(scene_from_config(cfg)).omega_max()

    horizon = {"t_end": t_end, "saveat": SaveAt(n_out=n_out)}
    ref = None
    if cached is not None:
        ref = {**_load_reference(cached, key), "source": str(cached)}
    elif shipped is not None and shipped.exists():
        try:
            stored = _load_reference(shipped, key)
        except ConfigError:
            stored = None
        if stored is not None:
            chk = _measure_case(isolate, cfg, {**check.simulate_args(omega()), **horizon}, True, threads=threads)
            dp = float(np.max(np.abs(chk["path"] - stored["check_path"])))
            dg = float(np.linalg.norm(chk["grad"] - stored["check_grad"]) / np.linalg.norm(stored["check_grad"]))
            if dp <= SHIPPED_MATCH[0] and dg <= SHIPPED_MATCH[1]:
                ref = {**stored, "check_wall_s": chk["wall_s"], "source": f"{shipped} (check rerun: {dp:.2g} mm, {dg:.2g} rel.)"}
            else:
                print(f"bench accuracy: the shipped reference's check case moved by {dp:.3g} mm / {dg:.3g} (the simulator changed); recomputing it")
    if ref is None:
        ref, chk = (
            _measure_case(isolate, cfg, {**sim, **horizon}, True, threads=threads)
            for sim in tqdm((REFERENCE, check.simulate_args(omega())), desc="reference and its check", leave=False)
        )
        ref = {
            "path": ref["path"], "grad": ref["grad"], "wall_s": ref["wall_s"], "n_force_evals": ref["n_force_evals"],
            "check_path": chk["path"], "check_grad": chk["grad"], "check_wall_s": chk["wall_s"], "source": "computed",
        }
    np.savez(out_dir / "reference.npz", **{k: v for k, v in ref.items() if k != "source"}, **key)
    return ref


def _errors(path: np.ndarray, grad: np.ndarray | None, ref: dict) -> tuple[float, float]:
    """(max endeffector deviation mm over the outputs, relative L2 gradient error)."""
    err = float(np.max(np.linalg.norm(path - ref["path"], axis=-1)))
    gerr = math.nan if grad is None else float(np.linalg.norm(grad - ref["grad"]) / np.linalg.norm(ref["grad"]))
    return err, gerr


def work_precision(
    config: str | Path | dict = DEFAULT_CONFIG,
    out_dir: str | Path = "out/bench_accuracy",
    quick: bool = False,
    t_end: float | None = None,
    n_out: int | None = None,
    cases: list[Case] | None = None,
    reference: str | Path | None = None,
    threads: int = 1,
    isolate: bool = True,
) -> tuple[list[dict], dict]:
    """Write ``out_dir/work_precision.csv`` (rewritten after every row, so that an interrupted run
    keeps its rows) and ``work_precision.png``; return the rows and a summary.

    Args:
        config: the scene (default the 13 x 7 bench scene, 5 periods, 250 outputs).
        out_dir: an existing folder (see :func:`metarobo.outputs.prepare_out_dir`).
        quick: fewer rows and half a drive period (same output spacing) instead of the config's horizon.
        t_end, n_out: override the horizon (s) and the number of outputs.
        cases: override the rows (default :func:`work_precision_cases`).
        reference: a ``reference.npz`` of an earlier run of the same scene and horizon to reuse.
        threads: torch threads per case.
        isolate: one fresh process per case (False: all in this one, faster for tiny checks, but
            then peak_mem_mb is not measured and left empty).
    """
    from metarobo.system import System

    out = Path(out_dir)
    cfg, t_horizon, n = _config(config, t_end, n_out)
    scene = scene_from_config(cfg)
    if quick and t_end is None:
        period = float(torch.as_tensor(scene.drive_period).max())
        n = max(2, round((n - 1) * 0.5 * period / t_horizon) + 1)
        t_horizon = 0.5 * period
    check = REFERENCE_CHECK["quick" if quick else "full"]
    default_scene = quick and t_end is None and n_out is None and _scene_key(cfg) == _scene_key(config_mapping(DEFAULT_CONFIG))
    shipped = SHIPPED_REFERENCES["quick"] if default_scene else None
    ref = _reference(cfg, t_horizon, n, check, out, None if reference is None else Path(reference), threads, isolate, shipped)
    check_err, check_gerr = _errors(ref["check_path"], ref["check_grad"], ref)
    omega = System(scene).omega_max()
    comment = f"""work-precision on {n} outputs over {t_horizon:.6g} s, scene {scene.design.n_cols} x {scene.design.n_rows}
reference: float64 {reference_record()['solver']} rtol {reference_record()['rtol']:g} atol {reference_record()['atol']:g}, gradient by continuous adjoint; {ref['source']}
reference check ({check.solver} cfl {check.setting} {check.gradient_mode}): error_mm {check_err:.3g}, grad_rel_error {check_gerr:.3g}
setting: dt * omega_max (verlet, verlet4, euler, rk4; omega_max = {omega:.6g} rad/s) or rtol (atol = {ATOL_PER_RTOL:g} rtol)
n_steps: steps (verlet4: of five force evaluations each; adaptive solvers: -1); n_force_evals: force evaluations (no Jacobians: every solver here is explicit)
error_mm: max over outputs of the endeffector deviation from the reference (mm)
grad_rel_error: |g - g_ref| / |g_ref| of d mean(|u_endeffector|^2) / d (corners, f, A)
wall_s: forward + backward (s); wall_forward_s: forward with the graph recorded (s); {threads} torch thread(s) per case
peak_mem_mb: peak RSS (ru_maxrss) of the case's own subprocess minus its high-water mark after imports, scene building and a warm-up over one output interval (MB)"""  # noqa: E501  (report header lines, written as they are)
    rows = []
    for case in tqdm(cases or work_precision_cases(quick), desc="work-precision", unit="case"):
        row: dict[str, Any] = dataclasses.asdict(case)
        try:
            sim = {**case.simulate_args(omega), "t_end": t_horizon, "saveat": SaveAt(n_out=n)}
            m = _measure_case(isolate, cfg, sim, case.gradient_mode != "none", threads=threads)
        except SimulationError as exc:
            row.update(error_mm=math.nan, grad_rel_error=math.nan, note=f"failed: {exc}")
        else:
            row["error_mm"], row["grad_rel_error"] = _errors(m["path"], m["grad"], ref)
            row.update({k: m[k] for k in ("wall_s", "wall_forward_s", "n_steps", "n_force_evals", "peak_mem_mb", "dt_s")})
            row["note"] = "default" if case.is_default else ""
        rows.append(row)
        write_csv(out / "work_precision.csv", rows, CSV_COLUMNS, comment)
    plot_work_precision(rows, out / "work_precision.png", title=f"work-precision, {scene.design.n_cols} x {scene.design.n_rows}, {t_horizon:.4g} s")
    summary = {
        "t_end_s": t_horizon, "n_out": n, "n_blocks": scene.design.n_blocks, "omega_max_rad_s": omega, "threads": threads,
        "reference": {**reference_record(), "wall_s": float(ref["wall_s"]), "n_force_evals": int(ref["n_force_evals"]), "source": ref["source"]},
        "reference_check": {**dataclasses.asdict(check), "error_mm": check_err, "grad_rel_error": check_gerr, "wall_s": float(ref["check_wall_s"])},
        "default": next((r for r in rows if r.get("note") == "default"), None),
    }
    return rows, summary


def plot_work_precision(rows: list[dict], path: Path, title: str = "") -> None:
    """Two log-log panels, trajectory error vs forward time and gradient error vs forward + backward
    time; one colour and marker per solver, float32 hollow, the default solver ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    solvers = sorted({r["solver"] for r in rows})
    markers = dict(zip(solvers, "osD^vP*Xh"))
    colours = {s: plt.cm.tab10(i % 10) for i, s in enumerate(solvers)}
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    panels = ((axes[0], "wall_forward_s", "error_mm", "endeffector error (mm)"), (axes[1], "wall_s", "grad_rel_error", "gradient relative error"))
    for ax, xkey, ykey, ylabel in panels:
        groups: dict[tuple, list[dict]] = {}
        for r in rows:
            if r.get(xkey) is not None and np.isfinite(r.get(ykey, math.nan)) and r[ykey] > 0:
                groups.setdefault((r["solver"], r["dtype"], r["gradient_mode"]), []).append(r)
        for (solver, dtype, mode), rs in sorted(groups.items()):
            rs = sorted(rs, key=lambda r: r[xkey])
            face = "none" if dtype == "float32" else colours[solver]
            ax.plot([r[xkey] for r in rs], [r[ykey] for r in rs], marker=markers[solver], color=colours[solver], mfc=face,
                    ls="--" if mode == "adjoint" else "-", label=f"{solver} {dtype} {mode}")
            for r in rs:
                if r["note"] == "default":
                    ax.plot(r[xkey], r[ykey], "o", ms=18, mfc="none", mec="k", mew=2, label=f"default ({DEFAULT_SOLVER}, cfl {DEFAULT_CFL})")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"{xkey} (s)")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
