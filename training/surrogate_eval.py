"""Evaluation of a trained surrogate against the simulator (``metarobo surrogate eval``).

Held-out test split (the checkpoint's own deterministic split): trajectory RMSE (mm, and relative
to the multi-gait targets' size), Eq. 1 cost error against every condition's target, CW/CCW
direction accuracy (sign of the signed area), all broken down by the distance of each test design
from its nearest training design (quartiles) and by the perturbation scale it was drawn with.
Speed: time per trajectory of the surrogate (single and batched) against the simulator (single and
batched, measured here on test designs, which also re-checks the stored trajectories). Work-precision
chart: trajectory error against a fine-step reference vs time per trajectory for the simulator's
fixed-step solvers and for the surrogate. Figures: ``parity.png``, ``work_precision.png``,
``error_by_distance.png``. A walker-velocity surrogate (:func:`evaluate_walker`): velocity (mm/s) and
overlap (mm) errors against the simulator's own noise floor (a smaller step, another batch).
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np
import torch

from metarobo.bench.speed import time_call
from metarobo.outputs import write_json
from metarobo.paths import l2_cost, signed_area
from metarobo.simulate import stable_step
from metarobo.system import System
from training.dataset import DTYPES, Experiment, load_dataset, load_datasets, simulate_batch
from training.surrogate import (
    SurrogateModule,
    expected_layout,
    load_surrogate,
    split_indices,
)

__all__ = ["data_error", "error_metrics", "evaluate", "evaluate_walker", "walker_noise_floor",
            "nearest_distance_mm", "plot_parity", "plot_work_precision", "predict", "speed_alternating",
           "work_precision"]

#: fixed-step solver settings on the work-precision chart: (label, solver, cfl); the reference is verlet at cfl 0.125
WORK_PRECISION_SOLVERS = (("verlet cfl 0.25", "verlet", 0.25), ("verlet cfl 0.5 (default)", "verlet", 0.5), ("verlet cfl 1.0", "verlet", 1.0),
                          ("verlet cfl 1.5", "verlet", 1.5), ("euler cfl 0.5", "euler", 0.5))
REFERENCE_CFL = 0.125


def predict(module: SurrogateModule, corners: np.ndarray, frequency_hz: np.ndarray, amplitude_mm: np.ndarray, batch: int = 4096) -> np.ndarray:
    """Surrogate trajectories ``(B, n, 2)`` mm (no gradient), in chunks of ``batch``."""
    out = []
    with torch.no_grad():
        for s in range(0, len(corners), batch):
            sl = slice(s, s + batch)
            out.append(module.predict_mm(torch.as_tensor(corners[sl], dtype=torch.float32), torch.as_tensor(frequency_hz[sl], dtype=torch.float32),
                                         torch.as_tensor(amplitude_mm[sl], dtype=torch.float32)).double().numpy())
    return np.concatenate(out)


def nearest_distance_mm(test: np.ndarray, train: np.ndarray, chunk: int = 256) -> np.ndarray:
    """RMS corner-coordinate distance (mm) of every test design ``(m, n, 4, 2)`` to its nearest training design."""
    a = torch.as_tensor(test.reshape(len(test), -1), dtype=torch.float64)
    b = torch.as_tensor(train.reshape(len(train), -1), dtype=torch.float64)
    out = [torch.cdist(a[s : s + chunk], b).amin(1) for s in range(0, len(a), chunk)]
    return (torch.cat(out) / np.sqrt(a.shape[1])).numpy()


def error_metrics(pred: np.ndarray, true: np.ndarray, targets: np.ndarray, size_mm: float) -> dict:
    """RMSE (mm, relative to ``size_mm``), cost error (mm, mean over samples and targets ``(C, n, 2)``),
    direction accuracy and the count, for trajectories ``(B, n, 2)`` mm."""
    p, t, tg = (torch.as_tensor(x, dtype=torch.float64) for x in (pred, true, targets))
    rmse = float((p - t).pow(2).sum(-1).mean().sqrt())
    cost_p, cost_t = l2_cost(p[:, None], tg[None]), l2_cost(t[:, None], tg[None])
    direction = (torch.sign(signed_area(p)) == torch.sign(signed_area(t))).double().mean()
    return {"rmse_mm": rmse, "rmse_rel": rmse / size_mm, "cost_abs_error_mm": float((cost_p - cost_t).abs().mean()),
            "direction_accuracy": float(direction), "n": len(p)}


def _time_per_call(fn, repeats: int = 3) -> float:
    """Median wall time (s) of ``repeats`` calls after one warm-up."""
    return float(np.median(time_call(fn, repeats=repeats)))


def surrogate_speed(module: SurrogateModule, corners: np.ndarray, f: np.ndarray, a: np.ndarray, batch: int = 1024) -> dict:
    """Seconds per trajectory of the surrogate for one trajectory and for a batch of ``batch`` (CPU)."""
    idx = np.arange(batch) % len(corners)
    c, fb, ab = (torch.as_tensor(x[idx], dtype=torch.float32) for x in (corners, f, a))
    with torch.no_grad():
        single = _time_per_call(lambda: module.predict_mm(c[:1], fb[:1], ab[:1]), repeats=20)
        batched = _time_per_call(lambda: module.predict_mm(c, fb, ab)) / batch
    return {"surrogate_single_s": single, "surrogate_batched_s_per_traj": batched, "surrogate_batch": batch}


def simulator_speed(exp: Experiment, corners: np.ndarray, f: float, a: np.ndarray, dt: float) -> tuple[dict, np.ndarray]:
    """Seconds per trajectory of the simulator (float64, the dataset's step) for one trajectory (the
    first design) and for a batch of ``len(a)`` trajectories (the first design at every amplitude,
    one frequency f Hz: one batched call); returns the timings and the single run's trajectory
    ``(n, 2)`` mm (to re-check the stored sample)."""
    d = exp.data
    c = torch.as_tensor(corners[:1], dtype=torch.float64)
    am = torch.as_tensor(a, dtype=torch.float64)
    with torch.no_grad():
        t0 = time.perf_counter()
        single_traj = simulate_batch(exp.scene, c[0], f, am[:1], d.n_points, d.n_periods, dt)[0, 1].numpy()
        single = time.perf_counter() - t0
        t0 = time.perf_counter()
        simulate_batch(exp.scene, c[0], f, am, d.n_points, d.n_periods, dt)
        batched = (time.perf_counter() - t0) / len(am)
    return {"simulator_single_s": single, "simulator_batched_s_per_traj": batched, "simulator_batch": len(am)}, single_traj


def speed_alternating(exp: Experiment, module: SurrogateModule, corners: np.ndarray, f: np.ndarray, a: np.ndarray, dt: float,
                      repeats: int = 5) -> tuple[dict, np.ndarray]:
    """Simulator against surrogate on the same batch of samples (designs ``(B, n, 4, 2)`` mm at
    their own drives, f ``(B,)`` Hz, A ``(B,)`` mm), timed in alternation ``repeats`` times: the
    simulator as the dataset runs it (float64 unless the dataset says otherwise, the dataset's step
    ``dt`` s, one batched simulation per distinct frequency), the surrogate in one call. Returns
    the per-repeat seconds per sample of both, their ratios and median, and the simulated
    trajectories ``(B, n, 2)`` mm (to re-check the stored ones)."""
    d = exp.data
    c = torch.as_tensor(corners, dtype=torch.float64)
    am = torch.as_tensor(a, dtype=torch.float64)
    cs, fs, amps = (torch.as_tensor(x, dtype=torch.float32) for x in (corners, f, a))
    traj = np.zeros((len(c), d.n_points, 2))

    def simulate_all() -> None:
        for fk in np.unique(f):
            idx = np.flatnonzero(f == fk)
            traj[idx] = simulate_batch(exp.scene, c[idx], float(fk), am[idx], d.n_points, d.n_periods, dt, dtype=DTYPES[d.dtype])[:, 1].numpy()

    sim_s, sur_s = [], []
    with torch.no_grad():
        module.predict_mm(cs, fs, amps)  # warm-up
        for _ in range(repeats):
            t0 = time.perf_counter()
            simulate_all()
            sim_s.append((time.perf_counter() - t0) / len(c))
            t0 = time.perf_counter()
            module.predict_mm(cs, fs, amps)
            sur_s.append((time.perf_counter() - t0) / len(c))
    ratios = [a_ / b_ for a_, b_ in zip(sim_s, sur_s)]
    return {"batch": len(c), "frequencies_hz": np.unique(f).tolist(), "simulator_s_per_sample": sim_s, "surrogate_s_per_sample": sur_s,
            "ratios": ratios, "ratio_median": float(np.median(ratios))}, traj


def data_error(exp: Experiment, corners: np.ndarray, f: np.ndarray, a: np.ndarray, stored: np.ndarray, n_periods: int) -> dict:
    """RMS point error (mm) of stored trajectories ``(B, n, 2)`` against a reference simulation of
    the same samples: float64, the scene config's own step (``simulation.cfl`` on the start
    design), ``n_periods`` periods from rest; what the dataset's periods, step and dtype cost."""
    from metarobo.config import simulation_section

    d = exp.data
    dt = stable_step(System(exp.scene), simulation_section(exp.scene_cfg, "simulate").cfl)[0]
    c = torch.as_tensor(corners, dtype=torch.float64)
    am = torch.as_tensor(a, dtype=torch.float64)
    ref = np.zeros_like(stored)
    with torch.no_grad():
        for fk in np.unique(f):
            idx = np.flatnonzero(f == fk)
            ref[idx] = simulate_batch(exp.scene, c[idx], float(fk), am[idx], d.n_points, n_periods, dt)[:, 1].numpy()
    per = np.sqrt(((stored - ref) ** 2).sum(-1).mean(-1))
    return {"rmse_mm": float(np.sqrt((per**2).mean())), "max_mm": float(per.max()), "n": len(per), "reference_periods": n_periods,
            "reference_dt_s": dt, "reference_dtype": "float64"}


def work_precision(exp: Experiment, module: SurrogateModule, corners: np.ndarray, f: float, a: np.ndarray, omega_max: float) -> list[dict]:
    """Error (RMS point error, mm, against verlet at cfl 0.125) and seconds per trajectory of each
    fixed-step solver setting (float64, one design per call) and of the surrogate (batched), on
    designs ``(B, n, 4, 2)`` at one frequency (Hz) and amplitudes ``(B,)`` mm."""
    d = exp.data
    c = torch.as_tensor(corners, dtype=torch.float64)
    am = torch.as_tensor(a, dtype=torch.float64)

    def run(solver: str, cfl: float) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        with torch.no_grad():
            traj = np.stack([simulate_batch(exp.scene, c[i], f, am[i : i + 1], d.n_points, d.n_periods, cfl / omega_max, solver=solver)[0, 1].numpy()
                             for i in range(len(c))])
        return traj, (time.perf_counter() - t0) / len(c)

    ref, ref_s = run("verlet", REFERENCE_CFL)
    rows = [{"label": f"verlet cfl {REFERENCE_CFL} (reference)", "error_mm": 0.0, "s_per_traj": ref_s, "kind": "reference"}]
    for label, solver, cfl in WORK_PRECISION_SOLVERS:
        traj, s = run(solver, cfl)
        rows.append({"label": label, "error_mm": float(np.sqrt(((traj - ref) ** 2).sum(-1).mean())), "s_per_traj": s, "kind": "simulator"})
    pred = predict(module, corners, np.full(len(c), f), a)
    s = surrogate_speed(module, corners, np.full(len(c), f), a)["surrogate_batched_s_per_traj"]
    rows.append({"label": "surrogate (batched)", "error_mm": float(np.sqrt(((pred - ref) ** 2).sum(-1).mean())), "s_per_traj": s, "kind": "surrogate"})
    return rows


# ---------------------------------------------------------------------------- figures
def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_parity(path: Path, simulated: np.ndarray, predicted: np.ndarray, names: list[str]) -> None:
    """Predicted vs simulated Eq. 1 cost (mm), one colour per target ``(B, C)``."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    for c, name in enumerate(names):
        ax.scatter(simulated[:, c], predicted[:, c], s=8, alpha=0.6, label=name)
    lo, hi = float(min(simulated.min(), predicted.min())), float(max(simulated.max(), predicted.max()))
    ax.plot([lo, hi], [lo, hi], "k--", lw=1)
    ax.set(xlabel="simulated cost (mm)", ylabel="surrogate cost (mm)", title="held-out designs")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_work_precision(path: Path, rows: list[dict]) -> None:
    """Error vs seconds per trajectory (log-log) for the solver settings and the surrogate."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for r in rows:
        if r["kind"] == "reference":
            ax.axvline(r["s_per_traj"], color="grey", ls=":", lw=1, label=r["label"])
            continue
        ax.scatter(r["s_per_traj"], max(r["error_mm"], 1e-9), marker="*" if r["kind"] == "surrogate" else "o", s=80 if r["kind"] == "surrogate" else 30)
        ax.annotate(r["label"], (r["s_per_traj"], max(r["error_mm"], 1e-9)), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set(xscale="log", yscale="log", xlabel="wall seconds per trajectory (CPU machine)", ylabel="trajectory error vs reference (mm RMS)",
           title="work-precision")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_error_by_distance(path: Path, distance_mm: np.ndarray, error_mm: np.ndarray) -> None:
    """Per-sample trajectory RMSE (mm) vs distance to the nearest training design (mm)."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.scatter(distance_mm, error_mm, s=8, alpha=0.6)
    ax.set(xlabel="distance to nearest training design (mm RMS)", ylabel="trajectory RMSE (mm)", title="error vs distance from the training data")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _bins(values: np.ndarray, edges: np.ndarray, pred: np.ndarray, true: np.ndarray, targets: np.ndarray, size_mm: float, name: str) -> list[dict]:
    rows = []
    for lo, hi in itertools.pairwise(edges):
        sel = (values >= lo) & (values <= hi)
        if sel.any():
            rows.append({f"{name}_low": float(lo), f"{name}_high": float(hi), **error_metrics(pred[sel], true[sel], targets, size_mm)})
    return rows


def evaluate(checkpoint: str | Path, exp: Experiment, data_dirs: list[str], out: Path, sim_batch: int = 8, work_precision_batch: int = 2,
             ood_dirs: tuple[str, ...] = (), speed_repeats: int = 5, reference_periods: int = 0) -> dict:
    """Evaluate ``checkpoint`` on the held-out split of ``data_dirs`` (and on any extra datasets
    ``ood_dirs``, all samples); write ``out/result.json`` and the figures; return the result.
    ``sim_batch`` test designs (each at all its drives) are timed on simulator and surrogate in
    alternation ``speed_repeats`` times; ``reference_periods`` > 0 also re-simulates them in float64
    at the scene config's step for that many periods (the dataset's own error)."""
    from metarobo.optimize import conditions_from_config

    module = load_surrogate(checkpoint, expected_layout(exp))
    manifests, arrays = load_datasets(data_dirs)
    manifest = manifests[0]
    keep = arrays["valid"].astype(bool)
    arrays = {k: v[keep] for k, v in arrays.items()}
    sp = module.hparams.split or {"seed": 0, "val_fraction": 0.1, "test_fraction": 0.1}
    splits = split_indices(arrays["design_index"], sp["seed"], sp["val_fraction"], sp["test_fraction"], arrays["part"])
    te, tr = splits["test"], splits["train"]
    targets_obj = [c.target for c in conditions_from_config(exp.scene_cfg)]
    targets = np.stack([t.points.numpy() for t in targets_obj])
    size = float(np.mean([t.size_mm for t in targets_obj]))
    pred = predict(module, arrays["corners"][te], arrays["frequency_hz"][te], arrays["amplitude_mm"][te])
    true = arrays["trajectory"][te]
    overall = error_metrics(pred, true, targets, size)
    dist = nearest_distance_mm(arrays["corners"][te], arrays["corners"][tr])
    by_distance = _bins(dist, np.quantile(dist, [0, 0.25, 0.5, 0.75, 1.0]), pred, true, targets, size, "nearest_train_mm")
    by_scale = _bins(arrays["scale_mm"][te], np.linspace(0, exp.data.max_perturbation_mm, 4), pred, true, targets, size, "perturbation_mm")
    baseline = error_metrics(np.broadcast_to(arrays["trajectory"][tr].mean(0), true.shape).copy(), true, targets, size)
    by_drive = []
    for fk in np.unique(arrays["frequency_hz"][te]) if exp.data.drive == "conditions" else []:
        sel = arrays["frequency_hz"][te] == fk
        mean = arrays["trajectory"][tr][arrays["frequency_hz"][tr] == fk].mean(0)
        by_drive.append({"frequency_hz": float(fk), **error_metrics(pred[sel], true[sel], targets, size),
                         "mean_predictor_rmse_mm": error_metrics(np.broadcast_to(mean, true[sel].shape).copy(), true[sel], targets, size)["rmse_mm"],
                         "path_size_mm_median": float(np.median(arrays["size_mm"][te][sel]))})
    ood = []
    for od in ood_dirs:
        _, oa = load_dataset(od)
        ok = oa["valid"].astype(bool)
        op = predict(module, oa["corners"][ok], oa["frequency_hz"][ok], oa["amplitude_mm"][ok])
        od_dist = nearest_distance_mm(oa["corners"][ok], arrays["corners"][tr])
        ood.append({"data": str(od), "nearest_train_mm_median": float(np.median(od_dist)), **error_metrics(op, oa["trajectory"][ok], targets, size)})

    # speed: a batch of test designs that share one frequency (one stored simulation batch)
    dt = manifest["dt_s"]
    batch_ids = arrays["part"][te] * 10**6 + arrays["sample_index"][te] // np.asarray([m["batch_size"] for m in manifests])[arrays["part"][te]]
    ids, counts = np.unique(batch_ids, return_counts=True)
    first = te[batch_ids == ids[counts.argmax()]]
    f0 = float(arrays["frequency_hz"][first[0]])
    first = first[arrays["frequency_hz"][first] == f0][: max(sim_batch, work_precision_batch)]
    # the alternating comparison: the first sim_batch test designs, each at all its drives
    designs = np.unique(arrays["design_index"][te])[:sim_batch]
    chosen = te[np.isin(arrays["design_index"][te], designs)]
    cf = (arrays[k][chosen] for k in ("corners", "frequency_hz", "amplitude_mm"))
    alternating, alt_traj = speed_alternating(exp, module, *cf, dt, repeats=speed_repeats)
    alternating["designs"] = len(designs)
    alternating["recheck_rmse_mm"] = float(np.sqrt(((alt_traj - arrays["trajectory"][chosen]) ** 2).sum(-1).mean()))
    data_err = (data_error(exp, *(arrays[k][chosen] for k in ("corners", "frequency_hz", "amplitude_mm", "trajectory")), reference_periods)
                if reference_periods else None)
    sim_timing, sim_traj = simulator_speed(exp, arrays["corners"][first[:sim_batch]], f0, arrays["amplitude_mm"][first[:sim_batch]], dt)
    sur_timing = surrogate_speed(module, arrays["corners"][te], arrays["frequency_hz"][te], arrays["amplitude_mm"][te])
    recheck = float(np.sqrt(((sim_traj - arrays["trajectory"][first[0]]) ** 2).sum(-1).mean()))
    omega = stable_step(System(exp.scene))[1]
    wp = work_precision(exp, module, arrays["corners"][first[:work_precision_batch]], f0, arrays["amplitude_mm"][first[:work_precision_batch]], omega)
    result = {
        **{k: overall[k] for k in ("rmse_mm", "rmse_rel", "cost_abs_error_mm", "direction_accuracy")},
        "speedup": sim_timing["simulator_batched_s_per_traj"] / sur_timing["surrogate_batched_s_per_traj"],
        "speedup_single": sim_timing["simulator_single_s"] / sur_timing["surrogate_single_s"],
        "n_test": overall["n"],
        "n_train": len(tr),
        "target_size_mm": size,
        "rmse_rel_definition": "rmse_mm / mean RMS radius of the scene's condition targets",
        "mean_predictor": {k: baseline[k] for k in ("rmse_mm", "rmse_rel", "cost_abs_error_mm", "direction_accuracy")},
        "by_nearest_train_distance": by_distance,
        "by_perturbation_scale": by_scale,
        "by_drive": by_drive,
        "speed_alternating": alternating,
        "data_error_vs_reference": data_err,
        "out_of_distribution": ood,
        **sim_timing,
        **sur_timing,
        "simulator_recheck_rmse_mm": recheck,
        "simulator_recheck_note": "float64 re-simulation of one stored test sample (the dataset's dtype may be float32)",
        "work_precision": wp,
        "checkpoint": str(checkpoint),
        "data": [str(d) for d in data_dirs],
        "config_hashes": [m["config_hash"] for m in manifests],
        "simulator_version": manifest["simulator_version"],
    }
    write_json(out / "result.json", result)
    cost_p = l2_cost(torch.as_tensor(pred)[:, None], torch.as_tensor(targets)[None]).numpy()
    cost_t = l2_cost(torch.as_tensor(true)[:, None], torch.as_tensor(targets)[None]).numpy()
    plot_parity(out / "parity.png", cost_t, cost_p, [t.name + f" {i}" for i, t in enumerate(targets_obj)])
    plot_work_precision(out / "work_precision.png", wp)
    plot_error_by_distance(out / "error_by_distance.png", dist, np.sqrt(((pred - true) ** 2).sum(-1).mean(-1)))
    np.savez(out / "test_predictions.npz", predicted_mm=pred, simulated_mm=true, nearest_train_mm=dist, sample_index=arrays["sample_index"][te],
             part=arrays["part"][te])
    return result


def _outputs(module, corners: np.ndarray, f: np.ndarray, a: np.ndarray, batch: int = 4096) -> np.ndarray:
    """Surrogate named outputs ``(B, n_outputs)`` (no gradient), in chunks of ``batch``."""
    with torch.no_grad():
        return np.concatenate([module.predict_outputs(*(torch.as_tensor(v[s : s + batch], dtype=torch.float32) for v in (corners, f, a))).double().numpy()
                               for s in range(0, len(corners), batch)])


def _scalar_errors(pred: np.ndarray, true: np.ndarray) -> dict:
    """RMSE, MAE, R^2 and Spearman rank correlation of predicted vs true scalars ``(B,)``."""
    err = pred - true
    rank = lambda v: np.argsort(np.argsort(v))  # noqa: E731
    return {"rmse": float(np.sqrt(np.mean(err**2))), "mae": float(np.mean(np.abs(err))),
            "r2": float(1 - np.sum(err**2) / max(np.sum((true - true.mean()) ** 2), 1e-30)),
            "spearman": float(np.corrcoef(rank(pred), rank(true))[0, 1]) if len(true) > 2 else float("nan"), "n": len(true)}


def walker_noise_floor(exp: Experiment, corners: np.ndarray, f: np.ndarray, stored: np.ndarray, dt: float, step_factor: float = 0.8) -> dict:
    """How reproducible the stored velocities ``(K,)`` mm/s of designs ``(K, n, 4, 2)`` at ``(K,)`` Hz
    are: re-simulated (a) at ``step_factor`` times the dataset's step ``dt`` (s), each frequency one
    batch, and (b) each design alone at the dataset's step (another batch composition). Returns the
    RMS and largest differences (mm/s) to the stored values and the wall time (s)."""
    from metarobo.walker import velocity_batch
    from training.dataset import walker_problem

    t0 = time.perf_counter()
    fine, alone = np.full(len(f), np.nan), np.full(len(f), np.nan)
    problem = walker_problem(exp, dt * step_factor)
    for fk in np.unique(f):
        sel = np.flatnonzero(f == fk)
        fine[sel] = velocity_batch(problem, torch.as_tensor(corners[sel]), torch.as_tensor(f[sel]))["velocity_mm_s"]
    problem = walker_problem(exp, dt)
    for i in range(len(f)):
        alone[i] = velocity_batch(problem, torch.as_tensor(corners[i : i + 1]), torch.as_tensor(f[i : i + 1]))["velocity_mm_s"][0]

    def diff(v: np.ndarray) -> dict:
        d = v - stored
        d = d[np.isfinite(d)]
        return {"rms_mm_s": float(np.sqrt(np.mean(d**2))), "max_mm_s": float(np.abs(d).max()), "n": len(d)}

    return {"step_factor": step_factor, "smaller_step": diff(fine), "alone": diff(alone), "wall_s": time.perf_counter() - t0}


def _walker_data_summary(exp: Experiment, arrays: dict[str, np.ndarray]) -> dict:
    """What a walker-velocity dataset holds: valid share (overall, up to and above 25 Hz), velocity
    quantiles (mm/s), share without overlap and the best sample by the search's penalised cost."""
    from metarobo.walker import velocity_problem_from_config

    ok = arrays["valid"].astype(bool)
    v, o, f = arrays["velocity_mm_s"][ok], arrays["overlap_mm"][ok], arrays["frequency_hz"][ok]
    weight = velocity_problem_from_config(exp.scene_cfg).opt.overlap_penalty
    i = int(np.argmin(-v + weight * o))
    free = o < 1e-6
    j = int(np.argmax(np.where(free, v, -np.inf)))
    return {"n_samples": len(ok), "valid_fraction": float(ok.mean()), "valid_fraction_up_to_25_hz": float(ok[arrays["frequency_hz"] <= 25].mean()),
            "valid_fraction_above_25_hz": float(ok[arrays["frequency_hz"] > 25].mean()) if (arrays["frequency_hz"] > 25).any() else None,
            "velocity_quantiles_5_50_95_mm_s": np.percentile(v, [5, 50, 95]).tolist(), "no_overlap_fraction": float(free.mean()),
            "best_penalised": {"velocity_mm_s": float(v[i]), "overlap_mm": float(o[i]), "frequency_hz": float(f[i])},
            "best_without_overlap": {"velocity_mm_s": float(v[j]), "frequency_hz": float(f[j])} if free.any() else None}


def evaluate_walker(checkpoint: str | Path, exp: Experiment, data_dirs: list[str], out: Path, noise_designs: int = 32,
                    step_factor: float = 0.8) -> dict:
    """Held-out errors of a walker-velocity surrogate (velocity mm/s, overlap mm: RMSE, MAE, R^2,
    rank correlation; the velocity by frequency band) against the simulator's noise floor on the
    first ``noise_designs`` test designs (:func:`walker_noise_floor`); ``out/result.json`` and
    ``out/parity.png``. Returns the result."""
    module = load_surrogate(checkpoint, expected_layout(exp))
    manifests, arrays = load_datasets(data_dirs)
    keep = arrays["valid"].astype(bool)
    data = _walker_data_summary(exp, arrays)
    arrays = {k: v[keep] for k, v in arrays.items()}
    sp = module.hparams.split or {"seed": 0, "val_fraction": 0.1, "test_fraction": 0.1}
    splits = split_indices(arrays["design_index"], sp["seed"], sp["val_fraction"], sp["test_fraction"], arrays["part"])
    te, tr = splits["test"], splits["train"]
    t0 = time.perf_counter()
    pred = _outputs(module, arrays["corners"][te], arrays["frequency_hz"][te], arrays["amplitude_mm"][te])
    predict_s = time.perf_counter() - t0
    names = module.layout.outputs
    true = np.stack([arrays[k][te] for k in names], -1)
    result: dict = {"n_test": len(te), "n_train": len(tr), "surrogate_s_per_design": predict_s / max(len(te), 1), "data": data}
    for j, name in enumerate(names):
        result[name] = _scalar_errors(pred[:, j], true[:, j])
        result[name]["mean_predictor_rmse"] = float(np.sqrt(np.mean((true[:, j] - arrays[name][tr].mean()) ** 2)))
        result[name]["std"] = float(true[:, j].std())
    f_te = arrays["frequency_hz"][te]
    edges = np.linspace(*exp.data.frequency_hz, 5)
    result["velocity_by_frequency"] = [{"frequency_hz": [float(lo), float(hi)], **_scalar_errors(pred[sel, 0], true[sel, 0])}
                                       for lo, hi in zip(edges[:-1], edges[1:]) if (sel := (f_te >= lo) & (f_te <= hi)).sum() > 2]
    k = te[:noise_designs]
    result["noise_floor"] = walker_noise_floor(exp, arrays["corners"][k].astype(np.float64), arrays["frequency_hz"][k], arrays["velocity_mm_s"][k],
                                               manifests[0]["dt_s"], step_factor)
    plt = _figure()
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 4.2))
    for j, (ax, name) in enumerate(zip(np.atleast_1d(axes), names)):
        ax.scatter(true[:, j], pred[:, j], s=8, alpha=0.6)
        lo, hi = float(min(true[:, j].min(), pred[:, j].min())), float(max(true[:, j].max(), pred[:, j].max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set(xlabel=f"simulated {name}", ylabel=f"surrogate {name}", title=f"held-out designs (RMSE {result[name]['rmse']:.3g})")
    fig.tight_layout()
    fig.savefig(out / "parity.png", dpi=120)
    plt.close(fig)
    write_json(out / "result.json", result)
    return result
