"""Hardware: the Xeryon XLA-5-55-1250 linear piezo stage that actuates a metamaterial.

* :mod:`~metarobo.hardware.limits` - the stage's limits and the feasibility checks,
* :mod:`~metarobo.hardware.protocol` - the controller's serial ASCII protocol and units,
* :mod:`~metarobo.hardware.xeryon` - the driver (index on start, STOP on every exit),
* :mod:`~metarobo.hardware.emulator` - an emulated controller and stage (pty or in-process),
* :mod:`~metarobo.hardware.replay` - schedules and their replay on the stage,
* :mod:`~metarobo.hardware.mcaplog` - MCAP run logs, their summary and ``load_actuation``.
"""

from metarobo.hardware.limits import XLA_5_55_1250, LimitError, StageLimits
from metarobo.hardware.mcaplog import load_actuation

__all__ = ["XLA_5_55_1250", "LimitError", "StageLimits", "load_actuation"]
