"""Gymnasium environments of metarobo. Importing this package registers ``metarobo/Walker-v0``
(``gymnasium.make("metarobo/Walker-v0")`` after ``import envs``, or
``gymnasium.make("envs:metarobo/Walker-v0")`` with no import: Gymnasium imports the module named
before the colon) with a batched ``vector_entry_point`` (``gymnasium.make_vec(..., num_envs=N)``).

``max_episode_steps`` is the env's own episode length at the default settings (episode_time_s /
control_period_s = 250 control periods), so ``gymnasium.make``'s TimeLimit truncates on the very step
the env does. With other ``episode_time_s`` or ``control_period_s``, pass the matching
``max_episode_steps`` too (the vector env refuses a mismatch)."""

import gymnasium

from envs.task import WalkerSettings

WALKER_ID = "metarobo/Walker-v0"

if WALKER_ID not in gymnasium.registry:
    gymnasium.register(
        id=WALKER_ID,
        entry_point="envs.walker:WalkerEnv",
        vector_entry_point="envs.vector:WalkerVectorEnv",
        max_episode_steps=WalkerSettings().max_steps,
    )

__all__ = ["WALKER_ID"]
