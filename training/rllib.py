"""PPO on ``metarobo/Walker-v0`` with RLlib (``metarobo train-rllib``, config kind ``rllib``,
e.g. ``experiments/walker_rllib.yaml``): RLlib's env runners step the walker in parallel, on the
CPUs of this machine or of a Ray cluster (``--cluster``), and its learner updates the policy.
Needs the ``rl`` extra (``pip install -e ".[rl]"``); the SB3 path (``train-policy``) stays the fast
one on a single machine."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from metarobo.cluster import ClusterSpec, session
from metarobo.errors import ClusterError, ConfigError

__all__ = ["RLlibConfig", "ppo_config", "train_rllib"]


@dataclass(frozen=True)
class RLlibConfig:
    """The ``rllib`` config kind: ``iterations`` PPO iterations (each samples
    ``ppo.train_batch_size_per_learner`` env steps), a checkpoint every ``checkpoint_every``
    iterations, the walker env's keyword arguments (``env``), the env runners
    (``num_env_runners`` processes of ``num_envs_per_env_runner`` envs, ``rollout_fragment_length``
    steps per env and sample), ``ppo``: ``PPOConfig.training`` keyword arguments, and ``model``:
    RLlib's ``DefaultModelConfig`` fields (e.g. ``fcnet_hiddens``)."""

    seed: int = 0
    iterations: int = 10
    checkpoint_every: int = 10
    env: dict = field(default_factory=dict)
    env_runners: dict = field(default_factory=dict)
    ppo: dict = field(default_factory=dict)
    model: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("iterations", "checkpoint_every"):
            if int(getattr(self, key)) < 1:
                raise ConfigError(f"{key} must be at least 1, got {getattr(self, key)}")

    @classmethod
    def from_dict(cls, data: dict, iterations: int | None = None) -> RLlibConfig:
        data = {k: v for k, v in data.items() if not k.startswith("_")}
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"rllib config: unknown keys {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**{**data, **({"iterations": iterations} if iterations is not None else {})})


def ppo_config(cfg: RLlibConfig) -> Any:
    """RLlib's ``PPOConfig`` for the walker (registered by :func:`envs.rllib.register`)."""
    try:
        from ray.rllib.algorithms.ppo import PPOConfig
        from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    except ImportError:
        raise ClusterError('RLlib is not installed: pip install -e ".[rl]"') from None
    from envs.rllib import register

    try:
        return (PPOConfig().environment(register(), env_config=dict(cfg.env))
                .env_runners(**cfg.env_runners)
                .training(**cfg.ppo)
                .rl_module(model_config=DefaultModelConfig(**cfg.model))
                .debugging(seed=cfg.seed))
    except TypeError as exc:  # an unknown keyword of env_runners, ppo or model
        raise ConfigError(f"rllib config: {exc}") from None


def train_rllib(cfg: RLlibConfig, out: Path, cluster: ClusterSpec | None = None, log: Callable[[str], None] = print) -> dict:
    """Run ``cfg.iterations`` PPO iterations on ``cluster`` (None: a local Ray instance of this
    machine's CPUs, started and stopped here); checkpoints in ``out/checkpoint`` (RLlib's
    ``save_to_path``; ``Algorithm.from_checkpoint`` reloads it once :func:`envs.rllib.register` has run), one line per iteration in
    ``out/progress.jsonl``. Returns the summary written to ``out/train.json``."""
    import os

    config = ppo_config(cfg)
    start = time.perf_counter()
    with session(cluster or ClusterSpec("local", num_cpus=os.cpu_count() or 1)):
        algo = config.build_algo()
        try:
            for i in range(1, cfg.iterations + 1):
                r = algo.train()
                runners = r.get("env_runners", {})
                row = {"iteration": i, "env_steps": int(r.get("num_env_steps_sampled_lifetime", 0)), "time_s": round(time.perf_counter() - start, 2),
                       "episode_return_mean": runners.get("episode_return_mean"), "episode_len_mean": runners.get("episode_len_mean")}
                with (out / "progress.jsonl").open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                log(f"iteration {i}: {row['env_steps']} env steps, mean return {row['episode_return_mean']}, {row['time_s']} s")
                if i % cfg.checkpoint_every == 0 or i == cfg.iterations:
                    algo.save_to_path(str((out / "checkpoint").resolve()))
        finally:
            algo.stop()
    summary = {**row, "checkpoint": str(out / "checkpoint"), "cluster": str(cluster) if cluster else "local"}
    (out / "train.json").write_text(json.dumps(summary, indent=1))
    return summary
