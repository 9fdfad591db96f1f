"""Error types the CLI reports as one clear line (no traceback)."""

from __future__ import annotations

from metarobo.geometry import DesignError
from metarobo.outputs import OutputExistsError

__all__ = ["BackendError", "ClusterError", "ConfigError", "SimulationError", "UserError", "overflow_error"]


class ConfigError(ValueError):
    """A scene/experiment configuration that cannot be used; the message names the key."""


class SimulationError(RuntimeError):
    """A run that stopped (non-finite state, unstable step); the message names time, block and cause."""


class BackendError(ValueError):
    """``backend="native"`` asked for a scene or option the native backend lacks; the message names it."""


class ClusterError(RuntimeError):
    """``--cluster`` that cannot be used: Ray missing, a cluster that cannot be reached, a task lost on it."""


def overflow_error(what: str, dtype: str) -> SimulationError:
    """The error for ``what`` having left the range of ``dtype`` ("float32" or "float64"): float32
    ends near 3.4e38, which a large stiffness reaches (stiffness / mass in (rad/s)^2, force times
    velocity in the energy books) long before any step is too large, so the advice is float64."""
    if dtype == "float32":
        return SimulationError(f"{what} overflowed float32's range (about 3.4e38): the stiffness and force scale is too large for float32;"
                               " run in float64 (simulation.dtype: float64, or --dtype float64)")
    return SimulationError(f"{what} overflowed {dtype}'s range: check the stiffness, masses and units (mm, N, Mg)")


#: exceptions shown to CLI users as one line
UserError = (DesignError, ConfigError, SimulationError, BackendError, ClusterError, OutputExistsError, FileNotFoundError)
