"""The outputs of ``metarobo optimize`` and the studies around its result (``sweep``,
``robustness``): the run's portable and optimised configs, the resume check, the final evaluation
with ``result.json`` and the figures, and the f-A sweep and robustness reports of an output folder
(see docs/optimization.md)."""

from __future__ import annotations

import copy
import math
from importlib.metadata import version
from pathlib import Path

import numpy as np
import torch
import yaml

from metarobo import plot
from metarobo.cluster import ClusterSpec
from metarobo.config import load_checked
from metarobo.errors import ConfigError
from metarobo.optimize import PathProblem, problem_from_config
from metarobo.outputs import write_json
from metarobo.paths import signed_area
from metarobo.shards import TaskFiles, file_digest
from metarobo.simulate import backend_summary
from metarobo.studies import fa_sweep, robustness

__all__ = ["HISTORY", "OPTIMIZED", "RESUME_MAY_CHANGE", "SEARCH", "check_resume_config", "config_differences", "optimized_config", "optimized_problem",
           "portable_config", "robustness_study", "study_kwargs", "sweep_study", "write_figures", "write_optimize_outputs", "write_yaml"]

#: the files and folder of a ``metarobo optimize`` output folder
HISTORY = "history.jsonl"
SEARCH = "search"
OPTIMIZED = "design_optimized.yaml"
_GIF_FRAMES = 40


def portable_config(cfg: dict) -> dict:
    """Config copy without the loader's ``_base_dir`` and with file paths made absolute."""
    out = copy.deepcopy({k: v for k, v in cfg.items() if k != "_base_dir"})
    base = Path(cfg.get("_base_dir", "."))
    for section in [out.get("design", {}), out.get("target", {}), *[c.get("target", {}) for c in out.get("conditions", [])]]:
        if isinstance(section, dict) and section.get("type") == "file" and "path" in section:
            section["path"] = str((base / section["path"]).resolve())
    return out


def optimized_config(cfg: dict, f: list[float], a: list[float], target_shift: int = 0, dt_s: float | None = None) -> dict:
    """A config that simulates the optimised design (``design.npy`` next to it) at the final f, A
    (and, after a search, scores it with Eq. 1 on the target at the drive phase it chose); with
    ``dt_s`` (s) at the step the optimisation scored it with (set once from its start design: the
    optimised design's own stable step differs, and a design at a tolerance, e.g. blocks 0.050 mm
    into each other, must rescore as it was scored)."""
    out = portable_config(cfg)
    out["design"] = {"type": "file", "path": "design.npy"}
    if dt_s is not None:
        out.setdefault("simulation", {})["dt_s"] = float(dt_s)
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


def write_yaml(path: Path, data: dict) -> None:
    path.write_text(yaml.safe_dump(data, sort_keys=False))


#: config keys a resumed run may change: they stop the run, they do not define its problem
RESUME_MAY_CHANGE = {("optimizer", "maxeval"), ("optimizer", "ftol_rel"), ("optimizer", "xtol_rel")}


def config_differences(old, new, prefix: tuple = ()) -> list[tuple[tuple, object, object]]:
    """(key path, old value, new value) of every leaf where two config trees differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new), key=str) for d in config_differences(old.get(k), new.get(k), (*prefix, k))]
    return [] if old == new else [(prefix, old, new)]


def check_resume_config(saved: Path, cfg: dict) -> None:
    """Refuse ``--resume`` when what defines the problem changed since the run began (its
    ``config.yaml``); only :data:`RESUME_MAY_CHANGE` may differ."""
    if not saved.exists():
        raise ConfigError(f"--resume: {saved} is missing, so the run's problem is unknown; start a new run")
    old = yaml.safe_load(saved.read_text())
    changed = [d for d in config_differences(old, cfg) if d[0] not in RESUME_MAY_CHANGE]
    if changed:
        key, was, now = changed[0]
        more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
        allowed = ", ".join(".".join(k) for k in sorted(RESUME_MAY_CHANGE))
        raise ConfigError(f"--resume: the config changed since the run began: {'.'.join(map(str, key))} was {was!r}, now {now!r}{more};"
                          f" only {allowed} may change (or start a new run)")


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
    write_yaml(out / OPTIMIZED, optimized_config(cfg, fl, al, search["winner"]["target_shift"] if search else 0, problem.step()))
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
    write_figures(out, problem, design, res, final, initial)
    return summary


def write_figures(out: Path, problem: PathProblem, design, res, final, initial) -> None:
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


def study_kwargs(problem: PathProblem) -> dict:
    """Simulation settings of a study: the optimisation's (its step, which ``design_optimized.yaml``
    pins as ``simulation.dt_s``), without torch.compile (a study is one batched call, far shorter
    than the compile of its batch size)."""
    return {**problem.sim.evaluation_args(problem.sim.dt_s), "compile": False}


def optimized_problem(folder: str | Path) -> PathProblem:
    path = Path(folder) / OPTIMIZED
    if not path.exists():
        raise ConfigError(f"{folder} is not a 'metarobo optimize' output folder ({OPTIMIZED} is missing)")
    return problem_from_config(load_checked(path, "optimisation"))


def _study_inputs(folder: str | Path) -> dict:
    """What a study's numbers depend on in a ``metarobo optimize`` folder: a hash of its optimised
    config and design (the identity part of the study's task files, :mod:`metarobo.shards`)."""
    return {"inputs_sha256": file_digest([Path(folder) / OPTIMIZED, Path(folder) / "design.npy"]), "metarobo": version("metarobo")}


def sweep_study(folder: str | Path, n: int, step: float, force: bool = False, cluster: ClusterSpec | None = None, resume: bool = False,
                progress: bool = False) -> dict:
    """The f-A cost map around the optimised design of a ``metarobo optimize`` folder into
    ``FOLDER/sweep``: ``sweep.npz``, ``sweep.json`` and ``sweep.png``, made from one task file per
    frequency column in ``FOLDER/sweep/tasks`` (written as each column returns, in this process or on a
    ``cluster``; ``resume`` reopens a stopped sweep of the same options and runs only the missing
    columns; ``force`` moves an old ``FOLDER/sweep`` aside). Returns the summary (``sweep.json``'s
    content, with ``out`` the folder)."""
    problem = optimized_problem(folder)
    identity = {"study": "sweep", "tasks": "frequency columns", "n": n, "step": step, **_study_inputs(folder)}
    tasks = TaskFiles.open(Path(folder) / "sweep", identity, resume, force)
    out = tasks.out
    cond = problem.conditions[0]
    sw = fa_sweep(problem.scene, cond.target, cond.frequency_hz, cond.amplitude_mm, n=n, step=step,
                  n_periods=problem.sim.n_periods, cost=problem.opt.cost, cost_options=problem.opt.cost_options, cluster=cluster, tasks=tasks,
                  progress=progress, **study_kwargs(problem))
    np.savez(out / "sweep.npz", frequencies_hz=sw.frequencies_hz, amplitudes_mm=sw.amplitudes_mm, costs_mm=sw.costs_mm,
             paths_mm=sw.paths_mm, periodicity=sw.periodicity, target_mm=cond.target.points.numpy())
    i, j = np.unravel_index(np.nanargmin(sw.costs_mm), sw.costs_mm.shape)
    summary = {
        "frequency_opt_hz": cond.frequency_hz, "amplitude_opt_mm": cond.amplitude_mm, "n": n, "step": step,
        "cost_at_optimum_mm": float(sw.costs_mm[n // 2, n // 2]),
        "cost_min_mm": float(sw.costs_mm[i, j]), "frequency_at_min_hz": float(sw.frequencies_hz[j]), "amplitude_at_min_mm": float(sw.amplitudes_mm[i]),
        "cost_max_mm": float(np.nanmax(sw.costs_mm)), "n_simulations": int(sw.costs_mm.size), "wall_s": sw.wall_s,
    }
    write_json(out / "sweep.json", summary)
    plot.plot_sweep(out / "sweep.png", sw, cond.target.points.numpy())
    return {**summary, "out": out}


def robustness_study(folder: str | Path, max_error: float, n_errors: int, seeds: int, mode: str, seed: int,
                     force: bool = False, cluster: ClusterSpec | None = None, resume: bool = False,
                     progress: bool = False) -> tuple[list[dict], float, Path]:
    """Cost under random manufacturing errors (thesis Eq. 4) of the optimised design of a
    ``metarobo optimize`` folder into ``FOLDER/robustness``: ``robustness.json``, ``.npz`` and
    ``.png``, made from one task file per error factor in ``FOLDER/robustness/tasks`` (written as
    each factor returns, in this process or on a ``cluster``; ``resume`` and ``force`` as in
    :func:`sweep_study`). Returns (the statistics per error factor, the wall time (s), the folder)."""
    problem = optimized_problem(folder)
    identity = {"study": "robustness", "max_error": max_error, "n_errors": n_errors, "seeds": seeds, "mode": mode, "seed": seed, **_study_inputs(folder)}
    tasks = TaskFiles.open(Path(folder) / "robustness", identity, resume, force)
    out = tasks.out
    cond = problem.conditions[0]
    errors = np.round(np.linspace(0.0, max_error, n_errors), 6)
    rb = robustness(problem.scene, cond.target, cond.frequency_hz, cond.amplitude_mm, errors, n_seeds=seeds, mode=mode,
                    seed=seed, n_periods=problem.sim.n_periods, cost=problem.opt.cost, cost_options=problem.opt.cost_options,
                    cluster=cluster, tasks=tasks, progress=progress, **study_kwargs(problem))
    stats = rb.stats()
    write_json(out / "robustness.json", {"mode": mode, "seeds": seeds, "seed": seed, "wall_s": rb.wall_s, "per_error_factor": stats})
    np.savez(out / "robustness.npz", error_factors=rb.error_factors, n_invalid=np.array(rb.n_invalid),
             **{f"costs_mm_{k}": c for k, c in enumerate(rb.costs_mm)})  # type: ignore[arg-type]  # numpy stub
    plot.plot_robustness(out / "robustness.png", rb, problem.base.corners.numpy())
    return stats, rb.wall_s, out
