"""Error types the CLI reports as one clear line (no traceback)."""

from __future__ import annotations

from metarobo.geometry import DesignError
from metarobo.outputs import OutputExistsError

__all__ = ["ConfigError", "SimulationError", "UserError"]


class ConfigError(ValueError):
    """A scene/experiment configuration that cannot be used; the message names the key."""


class SimulationError(RuntimeError):
    """A run that stopped (non-finite state, unstable step); the message names time, block and cause."""


#: exceptions shown to CLI users as one line
UserError = (DesignError, ConfigError, SimulationError, OutputExistsError, FileNotFoundError)
