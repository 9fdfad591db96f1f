"""Batched walkers: every sub-env advances in one batched call of the env's model (the full floor
model, :class:`envs.full_model.FullWalkerBatch`, or the gait map, :class:`envs.map_model.WalkerBatch`;
both :class:`envs.task.WalkerTask` models).

Two faces over one core:

* :class:`WalkerVectorEnv` — a Gymnasium ``VectorEnv`` (the registry's ``vector_entry_point``,
  ``gymnasium.make_vec("metarobo/Walker-v0", num_envs=N)``), autoreset mode SAME_STEP: a finished
  sub-env is reset inside the step that ended it; its last observation is in ``info["final_obs"]``
  (mask ``info["_final_obs"]``).
* :class:`WalkerSB3VecEnv` — a stable-baselines3 ``VecEnv`` (SB3 does not take Gymnasium vector
  envs): finished envs are reset in the same step, with ``info["terminal_observation"]`` and
  ``info["TimeLimit.truncated"]`` as SB3 expects.

Sub-env i is seeded with ``seed + i``; each has its own generator for its initial phase and actuation.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from envs.task import WalkerSettings, clip_actions, make_spaces
from envs.walker import make_batch, render_frame
from metarobo.errors import ConfigError

__all__ = ["WalkerCore", "WalkerSB3VecEnv", "WalkerVectorEnv"]


class WalkerCore:
    """N walkers with per-env generators, clipped-action counters and same-step autoreset."""

    def __init__(self, num_envs: int, config: str | Path | None = None, floor: dict | None = None,
                 cache_dir: str | Path | None = None, model: str = "full", **settings) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.n = int(num_envs)
        self.model = model
        self.batch, self.scene, self.model_hash = make_batch(model, self.n, config, floor, WalkerSettings(**settings), cache_dir)
        self.settings = self.batch.s
        self.rngs = [np.random.default_rng() for _ in range(self.n)]
        self.n_clipped = np.zeros(self.n, dtype=np.int64)

    def reset(self, idx: np.ndarray, seeds: list[int | None] | None = None) -> None:
        """Reset the walkers ``idx``; reseed their generators where ``seeds`` gives a seed."""
        if seeds is not None:
            for i, s in zip(idx, seeds):
                if s is not None:
                    self.rngs[i] = np.random.default_rng(int(s))
        phase = [float(self.rngs[i].uniform(0.0, 2 * math.pi)) for i in idx]
        start = np.stack([self.rngs[i].uniform(-1.0, 1.0, 2) for i in idx]).astype(np.float32)
        self.batch.reset(torch.as_tensor(idx), torch.tensor(phase), torch.from_numpy(start))
        self.n_clipped[idx] = 0

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One control period for all walkers; finished ones are reset. Returns (obs after reset,
        final obs before reset, reward, terminated, truncated, info arrays)."""
        a, changed = clip_actions(np.asarray(actions).reshape(self.n, -1))
        self.n_clipped += changed
        reward, fwd, term, trunc = self.batch.step(torch.from_numpy(a))
        info = {"x_mm": self.batch.x.numpy().copy(), "forward_velocity_mm_s": fwd.numpy(), "frequency_hz": self.batch.f_hz.numpy().copy(),
                "amplitude_mm": self.batch.amp_mm.numpy().copy(), "n_clipped_actions": self.n_clipped.copy()}
        final = self.batch.observe().numpy()
        term, trunc = term.numpy(), trunc.numpy() & ~term.numpy()
        done = np.flatnonzero(term | trunc)
        if done.size:
            self.reset(done)
        return self.batch.observe().numpy(), final, reward.numpy(), term, trunc, info


class WalkerVectorEnv(VectorEnv):
    """Gymnasium vector env of ``num_envs`` walkers (constructor options as :class:`envs.walker.WalkerEnv`).

    ``max_episode_steps`` (control periods; ``gymnasium.make_vec`` passes the registration's) must
    equal the settings' own episode length, episode_time_s / control_period_s: the sub-envs
    truncate there themselves."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, max_episode_steps: int | None = None, **kwargs) -> None:
        self.core = WalkerCore(num_envs, **kwargs)
        steps = self.core.settings.max_steps
        if max_episode_steps is not None and max_episode_steps != steps:
            raise ConfigError(f"max_episode_steps = {max_episode_steps} but the walkers truncate after episode_time_s / control_period_s ="
                              f" {steps} control periods; pass max_episode_steps={steps} or matching episode_time_s")
        self.num_envs = self.core.n
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = make_spaces()
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        super().reset(seed=seed if isinstance(seed, int) or seed is None else None)
        seeds = [None] * self.num_envs if seed is None else ([seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed))
        self.core.reset(np.arange(self.num_envs), seeds)
        return self.core.batch.observe().numpy(), {}

    def step(self, actions):
        obs, final, reward, term, trunc, info = self.core.step(actions)
        done = term | trunc
        info["final_obs"] = np.where(done[:, None], final, 0.0).astype(np.float32)
        info["_final_obs"] = done
        return obs, reward, term, trunc, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return np.stack([render_frame(self.core.scene, self.core.batch, i) for i in range(self.num_envs)])


class WalkerSB3VecEnv(VecEnv):
    """stable-baselines3 VecEnv of ``num_envs`` walkers (same-step reset, ``terminal_observation``)."""

    def __init__(self, num_envs: int = 8, **kwargs) -> None:
        self.core = WalkerCore(num_envs, **kwargs)
        self.render_mode = "rgb_array"
        obs_space, act_space = make_spaces()
        super().__init__(self.core.n, obs_space, act_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seeds = [None if s is None else int(s) for s in self._seeds]
        self.core.reset(np.arange(self.num_envs), seeds)
        self._reset_seeds()
        return self.core.batch.observe().numpy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, final, reward, term, trunc, info = self.core.step(self._actions)
        infos: list[dict[str, Any]] = []
        for i in range(self.num_envs):
            d = {k: v[i].item() for k, v in info.items()}
            if term[i] or trunc[i]:
                d["terminal_observation"] = final[i]
                d["TimeLimit.truncated"] = bool(trunc[i])
            infos.append(d)
        return obs, reward.astype(np.float32), term | trunc, infos

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """A setting (``WalkerSettings`` field) or an attribute of this VecEnv, once per sub-env."""
        owner = self.core.settings if hasattr(self.core.settings, attr_name) else self
        return [getattr(owner, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"the walker VecEnv has no settable attribute {attr_name!r} (its settings are frozen)")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"the walker VecEnv has no per-env method {method_name!r}: its sub-envs are rows of one batch")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return [render_frame(self.core.scene, self.core.batch, i) for i in range(self.num_envs)]
