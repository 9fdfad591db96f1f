"""``metarobo/Walker-v0`` in RLlib: the env registered under :data:`RLLIB_ENV` with
``ray.tune.registry.register_env``, so RLlib's env runners (on any node of a Ray cluster) build it
from its name and an ``env_config`` of :class:`envs.walker.WalkerEnv`'s keyword arguments.

RLlib vectorises single envs itself (``gymnasium.vector.SyncVectorEnv`` per env runner, next-step
autoreset), so it gets the single :class:`~envs.walker.WalkerEnv`; the batched
:class:`~envs.vector.WalkerVectorEnv` (same-step autoreset) stays the fast single-machine path for
stable-baselines3. Needs the ``rl`` extra (``pip install -e ".[rl]"``)."""

from __future__ import annotations

from collections.abc import Mapping

from envs.walker import WalkerEnv

__all__ = ["RLLIB_ENV", "make_walker", "register"]

#: the name RLlib configs use for the walker (``PPOConfig().environment(RLLIB_ENV, env_config={...})``)
RLLIB_ENV = "metarobo-walker"


def make_walker(env_config: Mapping) -> WalkerEnv:
    """One walker env from an RLlib ``env_config`` (an ``EnvContext``: a mapping of :class:`WalkerEnv`'s keyword arguments)."""
    return WalkerEnv(**dict(env_config))


def register() -> str:
    """Register the walker with Ray Tune's registry (RLlib copies it to its workers); returns :data:`RLLIB_ENV`."""
    from ray.tune.registry import register_env

    register_env(RLLIB_ENV, make_walker)
    return RLLIB_ENV
