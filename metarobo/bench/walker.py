"""``metarobo bench walker``: the walking robot's runs on the native Verlet operator against the torch
path (docs/performance.md, session 8): a path-optimisation evaluation of ``experiments/walker.yaml``
(cost and gradient through its periods, struts in the reverse sweep) and a forward run of the walker
on the floor (``experiments/walker_floor.yaml``: gravity, floor, friction)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
import torch

from metarobo.native import build as native_build

__all__ = ["walker_speed"]

_EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def _median_s(fn, repeats: int):
    """(median wall time (s) of ``repeats`` calls after a warm-up, the last call's result)."""
    result = fn()  # warm-up: the library build, omega_max, lazy imports
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def walker_speed(repeats: int = 5, torch_path: bool = True, floor_time_s: float = 0.2) -> dict:
    """Median wall times (s) of ``repeats`` native calls, and one torch-path call each when
    ``torch_path`` (the evaluation alone takes minutes there), with the agreement of the two."""
    from metarobo.config import load_checked
    from metarobo.optimize import problem_from_config
    from metarobo.options import Checks, SaveAt, Solver
    from metarobo.scene import scene_from_config
    from metarobo.simulate import simulate

    if not native_build.enabled_and_available():
        raise SystemExit("metarobo bench walker: the native library is unavailable here (no C++ compiler, or METAROBO_FUSED=0)")
    out: dict = {"threads": torch.get_num_threads(), "repeats": repeats}
    problem = problem_from_config(load_checked(_EXPERIMENTS / "walker.yaml", "optimisation"))
    x = problem.x0.copy()
    out["path_evaluation_native_s"], native_eval = _median_s(lambda: problem.evaluate(x, gradient=True), repeats)
    floor = scene_from_config(load_checked(_EXPERIMENTS / "walker_floor.yaml", "optimisation"))
    kw = {"saveat": SaveAt(n_out=11), "solver": Solver(cfl=1.0), "checks": Checks(energy=False, max_energy_error=None), "dtype": torch.float32}
    run = lambda backend: simulate(floor, floor_time_s, backend=backend, **kw)
    out["floor_forward_native_s"], native_traj = _median_s(lambda: run("native"), repeats)
    out["floor_forward_steps"] = native_traj.diagnostics["n_steps"]
    out["floor_simulated_s"] = floor_time_s
    if torch_path:
        native_build.set_enabled(False)
        try:
            start = time.perf_counter()
            torch_eval = problem.evaluate(x, gradient=True)
            out["path_evaluation_torch_s"] = time.perf_counter() - start
            start = time.perf_counter()
            torch_traj = run("torch")
            out["floor_forward_torch_s"] = time.perf_counter() - start
        finally:
            native_build.set_enabled(True)
        out["path_cost_difference_mm"] = abs(native_eval.cost_mm - torch_eval.cost_mm)
        out["path_gradient_relative_difference"] = float(np.abs(native_eval.grad - torch_eval.grad).max() / np.abs(torch_eval.grad).max())
        out["floor_trajectory_difference_mm"] = float((native_traj.q - torch_traj.q).abs().max())
        out["path_evaluation_ratio"] = out["path_evaluation_torch_s"] / out["path_evaluation_native_s"]
        out["floor_forward_ratio"] = out["floor_forward_torch_s"] / out["floor_forward_native_s"]
    return out
