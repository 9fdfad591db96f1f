"""The walker policy verbs (docs/walker.md): ``metarobo train-policy CONFIG --out DIR`` and
``metarobo eval-policy CHECKPOINT --out DIR``: stable-baselines3 PPO/SAC policies on
metarobo/Walker-v0 (``training/policy.py``) and their comparison with the best constant (f, A)
schedule; ``metarobo train-rllib CONFIG --out DIR``: PPO with RLlib (``training/rllib.py``,
docs/cluster.md).
"""

from __future__ import annotations

import argparse
import shlex
import shutil
from pathlib import Path

from metarobo.commands._args import add_cluster_argument, verb_with_out

#: first seed of the evaluation episodes (training uses the config's seed and seed + 10000)
EVAL_SEED = 1000


def register(sub: argparse._SubParsersAction) -> None:
    t = verb_with_out(sub, "train-policy", "train a walker policy (PPO or SAC) on metarobo/Walker-v0",
              "Train a stable-baselines3 policy on the batched walker env; log CSV/TensorBoard, checkpoints and evaluations.",
              "config", "policy config (YAML), e.g. experiments/walker_ppo.yaml")
    t.add_argument("--algorithm", choices=["ppo", "sac"], help="override the config's algorithm")
    t.add_argument("--total-timesteps", type=int, help="override total_timesteps (env steps)")
    t.add_argument("--seed", type=int, help="override the seed")
    t.add_argument("--publish", help="also copy model.zip, train.json and MODEL_CARD.md to this folder (e.g. checkpoints/walker_ppo)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run_train)
    e = verb_with_out(sub, "eval-policy", "compare a walker policy with the best constant (f, A) schedule",
              "Evaluate a saved policy over seeds and sweep constant actions over the same action range.",
              "checkpoint", "policy folder with model.zip (e.g. checkpoints/walker_ppo) or a .zip file")
    e.add_argument("--episodes", type=int, default=16, help="evaluation episodes (seeds) per schedule (default %(default)s)")
    e.add_argument("--grid", type=int, default=21, help="constant-action sweep points per action axis (default %(default)s)")
    e.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed (default %(default)s)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=run_eval)
    r = verb_with_out(sub, "train-rllib", "train a walker policy with RLlib's PPO (its env runners on this machine or a Ray cluster)",
                      "PPO on metarobo/Walker-v0 with RLlib; needs the rl extra (pip install -e \".[rl]\").",
                      "config", "rllib config (YAML), e.g. experiments/walker_rllib.yaml")
    r.add_argument("--iterations", type=int, help="override iterations")
    add_cluster_argument(r, default="a local Ray instance of this machine's CPUs")
    r.set_defaults(func=run_train_rllib)


def run_train(args: argparse.Namespace) -> int:
    from metarobo.config import load_checked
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
    if raw.get("init_policy") is not None:  # relative to the config file, as the other paths of a config
        raw["init_policy"] = str(Path(args.config).parent / raw["init_policy"])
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


def run_train_rllib(args: argparse.Namespace) -> int:
    from metarobo.config import load_checked
    from metarobo.outputs import prepare_out_dir
    from training.rllib import RLlibConfig, ppo_config, train_rllib

    cfg = RLlibConfig.from_dict(load_checked(args.config, "rllib"), iterations=args.iterations)
    ppo_config(cfg)  # RLlib installed, the config's keywords known: before the output folder is made
    out = prepare_out_dir(args.out, force=args.force)
    shutil.copy(args.config, out / "config.yaml")
    s = train_rllib(cfg, out, args.cluster)
    print(f"{s['iteration']} PPO iterations, {s['env_steps']} env steps in {s['time_s']:.0f} s; mean return {s['episode_return_mean']};"
          f" checkpoint {s['checkpoint']}")
    return 0
