"""``metarobo/Walker-v0`` in RLlib: the env that RLlib's env runners build from its registered name
passes Gymnasium's env checker (RLlib 2.x has no single-agent checker of its own and relies on
Gymnasium's), and one PPO iteration of ``metarobo train-rllib`` runs, as its own process (slow: 30-70 s, most of it
starting Ray and the env runner; opt-in with ``-m slow``, and it needs the ``rl`` extra)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from gymnasium.utils.env_checker import check_env

from envs.rllib import make_walker

ROOT = Path(__file__).resolve().parents[1]


def test_the_rllib_env_passes_the_env_checker():
    env = make_walker({"model": "map", "episode_time_s": 0.2})
    check_env(env, skip_render_check=True)
    _, _, _, truncated, _ = env.step(env.action_space.sample())
    assert env.observation_space.shape == (9,) and env.action_space.shape == (2,) and not truncated


@pytest.mark.slow
def test_one_ppo_iteration(tmp_path):
    pytest.importorskip("ray.rllib", reason='RLlib is not installed (pip install -e ".[rl]"); opt-in, not in .ci/run')
    cfg = {"seed": 0, "iterations": 1, "env": {"model": "map", "episode_time_s": 0.4},
           "env_runners": {"num_env_runners": 1, "num_envs_per_env_runner": 2, "rollout_fragment_length": 32},
           "ppo": {"train_batch_size_per_learner": 64, "minibatch_size": 32, "num_epochs": 2, "lr": 3.0e-4, "gamma": 0.9},
           "model": {"fcnet_hiddens": [16, 16]}}
    path = tmp_path / "rllib.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "metarobo.cli", "train-rllib", str(path), "--out", str(tmp_path / "run"), "--cluster", "local:2"]
    done = subprocess.run(cmd, env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((tmp_path / "run" / "train.json").read_text())
    assert summary["iteration"] == 1 and summary["env_steps"] >= 64 and summary["episode_return_mean"] is not None
    from ray.rllib.algorithms.algorithm import Algorithm

    from envs.rllib import register

    register()  # the checkpoint names the env; a fresh process registers it before loading
    algo = Algorithm.from_checkpoint(summary["checkpoint"])
    try:
        assert algo.iteration == 1
    finally:
        algo.stop()
