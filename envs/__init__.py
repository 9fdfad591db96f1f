"""Gymnasium environments of metarobo. Importing this package registers ``metarobo/Walker-v0``
(``gymnasium.make("metarobo/Walker-v0")`` after ``import envs``, or
``gymnasium.make("envs:metarobo/Walker-v0")`` with no import: Gymnasium imports the module named
before the colon) with a batched ``vector_entry_point`` (``gymnasium.make_vec(..., num_envs=N)``)."""

import gymnasium

WALKER_ID = "metarobo/Walker-v0"

if WALKER_ID not in gymnasium.registry:
    gymnasium.register(
        id=WALKER_ID,
        entry_point="envs.walker:WalkerEnv",
        vector_entry_point="envs.vector:WalkerVectorEnv",
    )

__all__ = ["WALKER_ID"]
