"""``metarobo bench env``: walker env steps per second, one env and N batched envs."""

from __future__ import annotations

import time

import numpy as np
import torch

__all__ = ["bench_env"]


def bench_env(n_envs: int = 64, n_steps: int = 200, control_period_s: float = 0.02, warmup_steps: int = 20, model: str = "full") -> dict:
    """Time ``n_steps`` steps (after ``warmup_steps``) of one :class:`WalkerEnv` and of the
    batched :class:`WalkerVectorEnv` with ``n_envs`` envs, uniform random actions, with the env's
    ``model`` ("full": the floor model simulated every step; "map": the gait map); return env
    steps per second (wall clock) of each, with the settings and threads used."""
    from envs.vector import WalkerVectorEnv
    from envs.walker import WalkerEnv

    if n_envs < 1 or n_steps < 1:
        raise ValueError(f"n_envs and n_steps must be at least 1, got {n_envs} and {n_steps}")
    rng = np.random.default_rng(0)
    single = WalkerEnv(control_period_s=control_period_s, model=model)
    single.reset(seed=0)
    acts = rng.uniform(-1, 1, (warmup_steps + n_steps, 2)).astype(np.float32)
    for k in range(warmup_steps + n_steps):
        if k == warmup_steps:
            t0 = time.perf_counter()
        _, _, term, trunc, _ = single.step(acts[k])
        if term or trunc:
            single.reset()
    single_s = time.perf_counter() - t0
    vec = WalkerVectorEnv(num_envs=n_envs, control_period_s=control_period_s, model=model)
    vec.reset(seed=0)
    vacts = rng.uniform(-1, 1, (warmup_steps + n_steps, n_envs, 2)).astype(np.float32)
    for k in range(warmup_steps + n_steps):
        if k == warmup_steps:
            t0 = time.perf_counter()
        vec.step(vacts[k])
    vec_s = time.perf_counter() - t0
    res = {
        "steps_per_s_single": n_steps / single_s,
        "steps_per_s_vector": n_envs * n_steps / vec_s,
        "n_envs": n_envs,
        "control_period_s": control_period_s,
        "simulated_s_per_wall_s_vector": n_envs * n_steps * control_period_s / vec_s,
        "n_steps": n_steps,
        "torch_threads": torch.get_num_threads(),
        "model": model,
        "model_note": {"full": "full floor model: native Verlet run per control period (envs/full_model.py)",
                       "map": "gait-map reduced model (docs/walker.md)"}[model],
    }
    if model == "full":
        res["verlet_steps_per_env_step"] = vec.core.batch.n_sub
    return res


def reduced_model_error(frequencies_hz=(10.5, 16.5, 22.5), amp_fractions=(0.375, 0.875), **env_opts) -> dict:
    """How far the env's gait-map model is from the full floor model between its grid points:
    simulate the full model (as the map was built) at off-grid (f, u) and compare the steady
    forward velocity (mm/s) and the foot path over one drive period (mm, RMS over 24 phases) with
    the map's bilinear interpolation. Minutes on 2 CPU cores."""
    import math

    from envs.map_model import WalkerBatch
    from envs.task import WalkerSettings
    from envs.walker import load_gait_map
    from metarobo.walker import build_gait_map

    settings = WalkerSettings(**env_opts)
    gmap, scene = load_gait_map(settings=settings)
    m = gmap.meta
    full = build_gait_map(scene, np.asarray(frequencies_hz), np.asarray(amp_fractions), m["amplitude_min_mm"], m["amplitude_cap_mm"],
                          m["moving_mass_g"], floor=m["floor"], t_end_s=m["t_end_s"], window_s=m["window_s"])
    f, u = (torch.tensor(v, dtype=torch.float32).reshape(-1) for v in np.meshgrid(frequencies_hz, amp_fractions, indexing="ij"))
    lut = WalkerBatch(gmap, settings, f.numel())._sample(f, u).double().numpy()
    phase = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    k = np.arange(1, (gmap.foot.shape[-1] - 1) // 2 + 1)
    basis = np.concatenate([np.ones((24, 1)), np.cos(phase[:, None] * k), np.sin(phase[:, None] * k)], 1)  # (24, 2K+1)
    foot_full = np.einsum("pc,bdc->bpd", basis, full.foot.reshape(-1, 2, basis.shape[1]))
    foot_map = np.einsum("pc,bdc->bpd", basis,
                         lut[:, 4:].reshape(-1, 2, basis.shape[1]) + gmap.foot[..., 0].mean((0, 1))[None, :, None] * (np.arange(basis.shape[1]) == 0))
    v_full, v_map = full.velocity_mm_s.reshape(-1), lut[:, 0]
    return {
        "frequency_hz": f.tolist(), "amp_fraction": u.tolist(), "amplitude_mm": full.amplitude_mm.reshape(-1).tolist(),
        "velocity_full_mm_s": v_full.tolist(), "velocity_map_mm_s": v_map.tolist(),
        "velocity_abs_error_mm_s": np.abs(v_full - v_map).tolist(),
        "foot_rms_error_mm": np.sqrt(((foot_full - foot_map) ** 2).sum(-1).mean(-1)).tolist(),
        "foot_rms_size_mm": np.sqrt(((foot_full - foot_full.mean(1, keepdims=True)) ** 2).sum(-1).mean(-1)).tolist(),
        "wall_s": full.meta["wall_s"],
    }


def full_model_velocity(pairs: list[tuple[float, float]], t_end_s: float = 1.0, window_s: float = 0.4, **env_opts) -> dict:
    """Steady forward velocity (mm/s) of the env's design in the full floor model for constant
    actuations ``pairs`` [(f Hz, A mm), ...], simulated as the gait map was (float32, cfl 1, from
    rest to ``t_end_s``, mean over the last whole periods in ``window_s``), all in one batch."""
    from envs.task import WalkerSettings
    from envs.walker import design_forward, load_gait_map
    from metarobo.options import Checks, SaveAt, Solver
    from metarobo.paths import with_actuation
    from metarobo.simulate import simulate
    from metarobo.walker import floor_scene, forward_velocity

    settings = design_forward(WalkerSettings(**env_opts))
    gmap, scene = load_gait_map(settings=settings)
    fs = floor_scene(scene, gmap.meta["floor"])
    f = torch.tensor([p[0] for p in pairs], dtype=torch.float32)
    a = torch.tensor([p[1] for p in pairs], dtype=torch.float32)
    traj = simulate(with_actuation(fs, f, a), t_end_s, saveat=SaveAt(n_out=round(t_end_s * 1000) + 1), solver=Solver(cfl=1.0),
                    checks=Checks(energy=False, max_energy_error=None), dtype=torch.float32)
    v = forward_velocity(fs, traj, f.double(), torch.clamp(torch.round(window_s * f.double()), min=1), forward=settings.forward)
    return {"frequency_hz": f.tolist(), "amplitude_mm": a.tolist(), "velocity_full_mm_s": v.tolist(), "wall_s": traj.diagnostics["wall_s"]}


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description="walker env benchmarks: speed (default) or the reduced model's error against the full model")
    parser.add_argument("--validate", action="store_true", help="compare the gait map with the full floor model at off-grid actuations")
    parser.add_argument("--full", nargs="+", metavar="F:A", help="full-model velocity at constant actuations, e.g. 24:0.778 (Hz:mm)")
    args = parser.parse_args()
    if args.full:
        res = full_model_velocity([tuple(float(v) for v in p.split(":")) for p in args.full])
    else:
        res = reduced_model_error() if args.validate else bench_env()
    print(json.dumps(res, indent=1))
