"""The walking robot's verbs (docs/walker.md):

* ``metarobo walker-floor CONFIG --out DIR``: the walker without floor (optimisation model) and on
  the floor: foot paths, costs, global velocity, figure;
* ``metarobo optimize-velocity CONFIG --out DIR``: MMA design optimisation for forward velocity on
  the floor;
* ``metarobo train-policy CONFIG --out DIR`` and ``metarobo eval-policy CHECKPOINT --out DIR``:
  stable-baselines3 PPO/SAC policies on metarobo/Walker-v0 and their comparison with the best
  constant (f, A) schedule.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
from pathlib import Path

import numpy as np

from metarobo.outputs import FORCE_HELP

#: first seed of the evaluation episodes (training uses the config's seed and seed + 10000)
EVAL_SEED = 1000


def _verb(sub: argparse._SubParsersAction, name: str, summary: str, description: str, input_name: str, input_help: str) -> argparse.ArgumentParser:
    """A verb with one input, ``--out DIR`` and ``--force``."""
    p = sub.add_parser(name, help=summary, description=description)
    p.add_argument(input_name, help=input_help)
    p.add_argument("--out", required=True, help="output folder (refused if not empty, unless --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    return p


def register(sub: argparse._SubParsersAction) -> None:
    w = _verb(sub, "walker-floor", "walker foot path and global velocity without and with the floor",
              "Simulate the walker as optimised (no floor, strut midpoint pinned) and on the floor (gravity, contact, friction).",
              "config", "walker floor config, e.g. experiments/walker_floor.yaml")
    w.set_defaults(func=run_floor)
    v = _verb(sub, "optimize-velocity", "optimise the walker design (and f) for forward velocity on the floor",
              "NLopt MMA on the walker's corners (and drive frequency), objective: minus the mean forward body velocity.",
              "config", "velocity config, e.g. experiments/walker_velocity.yaml")
    v.add_argument("--maxeval", type=int, help="override optimizer.maxeval")
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    v.set_defaults(func=run_velocity)
    t = _verb(sub, "train-policy", "train a walker policy (PPO or SAC) on metarobo/Walker-v0",
              "Train a stable-baselines3 policy on the batched walker env; log CSV/TensorBoard, checkpoints and evaluations.",
              "config", "policy config (YAML), e.g. experiments/walker_ppo.yaml")
    t.add_argument("--algorithm", choices=["ppo", "sac"], help="override the config's algorithm")
    t.add_argument("--total-timesteps", type=int, help="override total_timesteps (env steps)")
    t.add_argument("--seed", type=int, help="override the seed")
    t.add_argument("--publish", help="also copy model.zip, train.json and MODEL_CARD.md to this folder (e.g. checkpoints/walker_ppo)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run_train)
    e = _verb(sub, "eval-policy", "compare a walker policy with the best constant (f, A) schedule",
              "Evaluate a saved policy over seeds and sweep constant actions over the same action range.",
              "checkpoint", "policy folder with model.zip (e.g. checkpoints/walker_ppo) or a .zip file")
    e.add_argument("--episodes", type=int, default=16, help="evaluation episodes (seeds) per schedule (default %(default)s)")
    e.add_argument("--grid", type=int, default=21, help="constant-action sweep points per action axis (default %(default)s)")
    e.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed (default %(default)s)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=run_eval)


def _walker_settings(cfg: dict) -> tuple[float, float, int, int, float]:
    """(f Hz, A mm, n_periods, n_cycles, forward) of a walker config's strut signal, simulation and velocity keys."""
    from metarobo.errors import ConfigError

    try:
        sig = cfg["struts"][0]["signal"]
        f, a = float(sig["frequency_hz"]), float(sig["amplitude_mm"])
    except (KeyError, IndexError, TypeError) as exc:
        raise ConfigError(f"the walker config needs struts[0].signal with frequency_hz and amplitude_mm ({exc})") from exc
    vel = cfg.get("velocity", {}) or {}
    sim = cfg.get("simulation", {}) or {}
    return f, a, int(sim.get("n_periods", 20)), int(vel.get("n_cycles", 4)), float(vel.get("forward", 1.0))


def _overlap_tolerance(cfg: dict) -> float | None:
    """``simulation.max_overlap_mm`` of a walker config (mm; None only reports), default the simulator's."""
    from metarobo.overlap import MAX_OVERLAP_MM

    return (cfg.get("simulation") or {}).get("max_overlap_mm", MAX_OVERLAP_MM)


def run_floor(args: argparse.Namespace) -> int:
    from metarobo.outputs import prepare_out_dir, write_json
    from metarobo.paths import target_from_config
    from metarobo.config_keys import load_checked
    from metarobo.scene import scene_from_config
    from metarobo.walker import floor_params, floor_study

    cfg = load_checked(args.config, "optimisation")
    scene = scene_from_config(cfg)
    f, a, n_periods, n_cycles, forward = _walker_settings(cfg)
    target = target_from_config(cfg.get("target", {}), cfg.get("_base_dir", "."))
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    res = floor_study(scene, target, f, a, n_periods, n_cycles, forward, floor_params(scene), _overlap_tolerance(cfg))
    arrays = {k: v for k, v in res.items() if hasattr(v, "shape")}
    np.savez(out / "floor_study.npz", **arrays)
    _plot_floor(out / "floor_study.png", res, forward)
    scalars = {k: v for k, v in res.items() if k not in arrays}
    scalars["forward"] = forward
    scalars["velocity_x_mm_s"] = forward * res["velocity_mm_s"]
    write_json(out / "result.json", scalars)
    print(f"foot path without floor: {res['free_span_x_mm']:.2f} x {res['free_span_y_mm']:.2f} mm (cost {res['free_cost_mm']:.2f} mm);"
          f" on the floor: {res['floor_span_x_mm']:.2f} x {res['floor_span_y_mm']:.2f} mm (cost {res['floor_cost_mm']:.2f} mm);"
          f" forward velocity {res['velocity_mm_s']:.3f} mm/s at {f:g} Hz, {a:g} mm; outputs in {out}")
    return 0


def _plot_floor(path: Path, res: dict, forward: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    tgt = res["target_mm"]
    ax1.plot(*np.vstack([tgt, tgt[:1]]).T, "k--", label="target ellipse")
    for key, label in (("free", "no floor (optimisation model)"), ("floor", "on the floor")):
        p = res[f"{key}_foot_path_mm"]
        ax1.plot(*np.vstack([p, p[:1]]).T, "o-", ms=2, label=f"{label}, C = {res[f'{key}_cost_mm']:.1f} mm")
    ax1.set_aspect("equal")
    ax1.set_xlabel("foot x relative to body (mm)")
    ax1.set_ylabel("foot y relative to body (mm)")
    ax1.set_title("last drive period")
    ax1.legend(fontsize=7)
    ax2.plot(res["t_s"], res["body_x_mm"], color="C1")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("body x (mm)")
    ax2.set_title(f"on the floor: forward ({'-x' if forward < 0 else '+x'}) velocity {res['velocity_mm_s']:.2f} mm/s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_velocity(args: argparse.Namespace) -> int:
    import torch

    from metarobo.optimize import optimize
    from metarobo.outputs import prepare_out_dir, write_json
    from metarobo.config_keys import load_checked
    from metarobo.walker import velocity_problem_from_config

    cfg = load_checked(args.config, "optimisation")
    problem = velocity_problem_from_config(cfg, args.maxeval)
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    res = optimize(problem, out / "history.jsonl", progress=not args.quiet)
    design, f, a = problem.unpack(torch.as_tensor(res.x_best))
    design.save(out / "design.npy")
    result = {"velocity_start_mm_s": -res.cost_initial_mm, "velocity_final_mm_s": -res.cost_best_mm, "n_evaluations": res.n_evaluations,
              "frequency_hz": float(f[0]), "amplitude_mm": float(a[0]), "wall_s": res.wall_s, "stop_reason": res.stop_reason,
              "forward": problem.forward, "n_cycles": problem.n_cycles}
    write_json(out / "result.json", result)
    print(f"forward velocity {result['velocity_start_mm_s']:.3f} -> {result['velocity_final_mm_s']:.3f} mm/s after {res.n_evaluations} evaluations"
          f" ({res.stop_reason}); f = {result['frequency_hz']:.3f} Hz; outputs in {out}")
    return 0


def run_train(args: argparse.Namespace) -> int:
    from metarobo.config_keys import load_checked
    from metarobo.outputs import prepare_out_dir
    from training.policy import (
        PolicyConfig,
        compare_with_baseline,
        publish,
        train_policy,
        write_model_card,
    )

    raw = load_checked(args.config, "policy")
    for key in ("algorithm", "total_timesteps", "seed"):
        if getattr(args, key) is not None:
            raw[key] = getattr(args, key)
    cfg = PolicyConfig.from_dict(raw)
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    info = train_policy(cfg, out, progress=not args.quiet)
    (out / "eval_result").mkdir()
    result = compare_with_baseline(out, out / "eval_result", cfg.n_eval_episodes, cfg.baseline_grid, seed=EVAL_SEED, progress=not args.quiet)
    overrides = [f"--{k.replace('_', '-')} {getattr(args, k)}" for k in ("algorithm", "total_timesteps", "seed", "publish") if getattr(args, k) is not None]
    command = " ".join(["metarobo train-policy", shlex.quote(args.config), "--out", shlex.quote(args.out), *overrides])
    write_model_card(out, info, result, command)
    if args.publish:
        publish(out, Path(args.publish))
    print(f"policy {out / 'model.zip'}: {info['total_timesteps']} steps in {info['train_wall_s']:.0f} s;"
          f" forward velocity {result['policy_velocity_mm_s']:.3f} +- {result['policy_velocity_std_mm_s']:.3f} mm/s"
          f" vs best constant {result['baseline_velocity_mm_s']:.3f} mm/s ({result['baseline_frequency_hz']:.2f} Hz, {result['baseline_amplitude_mm']:.3f} mm)")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from metarobo.errors import ConfigError
    from metarobo.outputs import prepare_out_dir
    from training.policy import compare_with_baseline

    if args.episodes < 1 or args.grid < 2:
        raise ConfigError(f"--episodes must be >= 1 and --grid >= 2, got {args.episodes} and {args.grid}")
    if not Path(args.checkpoint).exists():
        raise ConfigError(f"checkpoint {args.checkpoint} does not exist")
    out = prepare_out_dir(args.out, force=args.force)
    r = compare_with_baseline(Path(args.checkpoint), out, args.episodes, args.grid, args.seed, progress=not args.quiet)
    print(f"{'schedule':<34}{'forward velocity (mm/s)':>26}")
    print(f"{'policy':<34}{r['policy_velocity_mm_s']:>16.3f} +- {r['policy_velocity_std_mm_s']:.3f}")
    label = f"best constant ({r['baseline_frequency_hz']:.2f} Hz, {r['baseline_amplitude_mm']:.3f} mm)"
    print(f"{label:<34}{r['baseline_velocity_mm_s']:>16.3f} +- {r['baseline_velocity_std_mm_s']:.3f}")
    print(f"{r['n_episodes']} episodes; outputs in {out} (result.json, comparison.csv, position.png)")
    return 0
