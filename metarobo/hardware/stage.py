"""The stage's motion law, in one place: the emulated controller (:mod:`metarobo.hardware.emulator`)
and the walker env's ``actuator="stage"`` (``envs/full_model.py``) both move the stage with it.

:class:`StageDynamics` is the XLA stage as a point mass under its position loop: towards a target
(DPOS) it runs at the speed setting (SSPD, mm/s) and brakes to arrive, v = min(SSPD,
sqrt(2 d |error|)), changing speed at most at the acceleration the ACCE/DECE settings ask for,
capped by the stage's capability min(840 m/s^2, 5 N / moving mass) (:class:`StageLimits`). It
arrives when it crosses the target or comes within half an encoder count. Positions in mm,
speeds in mm/s, accelerations in mm/s^2, times in s. The law takes Python floats (the emulator,
one stage) or NumPy arrays (a batch of stages, elementwise).

:class:`StreamedStage` is how ``metarobo replay-policy`` drives the stage
(:func:`metarobo.hardware.replay.drive` in streaming mode), simulated for a batch: every tick of
``rate_hz`` the host sends the commanded stroke one tick ahead as DPOS (rounded to encoder
counts), which reaches the controller ``latency_s`` later (the emulator's default one-way
latency), at SSPD ``speed_mm_s``. The stage's lag behind the commanded stroke and the rounding of
its corners come from that: the setpoints see a corner only at the ticks, and the stage brakes
into every setpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from metarobo.errors import ConfigError
from metarobo.hardware.limits import XLA_5_55_1250, StageLimits

__all__ = ["LATENCY_S", "PHYSICS_STEP_S", "STREAM_RATE_HZ", "StageDynamics", "StreamedStage"]

#: s, integration step of the motion law (the emulator's and the env's)
PHYSICS_STEP_S = 1e-4
#: Hz, rate at which a policy's stroke is streamed as DPOS setpoints (``replay``'s default rate)
STREAM_RATE_HZ = 200.0
#: s, one-way latency of the link to the controller (the emulator's default)
LATENCY_S = 1e-3

#: the law's elementwise operations on Python floats (NumPy's own for arrays)
_SCALAR = SimpleNamespace(
    abs=abs, minimum=min, maximum=max, sqrt=math.sqrt, copysign=math.copysign, where=lambda c, a, b: a if c else b
)


def _ops(*values: Any) -> Any:
    return np if any(isinstance(v, np.ndarray) for v in values) else _SCALAR


@dataclass(frozen=True)
class StageDynamics:
    """The motion law of a stage (``limits``) carrying ``moving_mass_g`` (g); see the module docstring."""

    limits: StageLimits = XLA_5_55_1250
    moving_mass_g: float = 40.0

    @property
    def capability_mm_s2(self) -> float:
        """Largest acceleration (mm/s^2) the stage can give the moving mass."""
        return self.limits.accel_limit_mm_s2(self.moving_mass_g)

    @property
    def tolerance_mm(self) -> float:
        """Distance (mm) within which a target counts as reached: half an encoder count."""
        return 0.5 / self.limits.counts_per_mm

    def accelerate(self, x_mm: Any, v_mm_s: Any, v_des_mm_s: Any, accel_mm_s2: Any, decel_mm_s2: Any, dt_s: float) -> tuple[Any, Any]:
        """One step of ``dt_s`` towards the velocity ``v_des_mm_s``: speeding up at ``accel_mm_s2``,
        slowing down or reversing at ``decel_mm_s2``, both capped by the capability; returns the new
        (position mm, velocity mm/s)."""
        xp = _ops(x_mm, v_mm_s, v_des_mm_s)
        speeding_up = (xp.abs(v_des_mm_s) > xp.abs(v_mm_s)) & (v_des_mm_s * v_mm_s >= 0)
        a = xp.minimum(xp.where(speeding_up, accel_mm_s2, decel_mm_s2), self.capability_mm_s2)
        v = v_mm_s + xp.maximum(-a * dt_s, xp.minimum(a * dt_s, v_des_mm_s - v_mm_s))
        return x_mm + v * dt_s, v

    def move_towards(self, x_mm: Any, v_mm_s: Any, target_mm: Any, speed_mm_s: Any, accel_mm_s2: Any, decel_mm_s2: Any,
                     dt_s: float) -> tuple[Any, Any]:
        """One step of ``dt_s`` of the position loop towards ``target_mm`` at the speed setting
        ``speed_mm_s``, braking at ``decel_mm_s2`` to arrive; returns the new (position mm,
        velocity mm/s), at rest on the target once it arrives."""
        xp = _ops(x_mm, v_mm_s, target_mm)
        error = target_mm - x_mm
        v_des = xp.copysign(xp.minimum(speed_mm_s, xp.sqrt(2 * decel_mm_s2 * xp.abs(error))), error)
        x, v = self.accelerate(x_mm, v_mm_s, v_des, accel_mm_s2, decel_mm_s2, dt_s)
        arrived = (error * (target_mm - x) <= 0) | (xp.abs(target_mm - x) < self.tolerance_mm)
        return xp.where(arrived, target_mm, x), xp.where(arrived, 0.0, v)


class StreamedStage:
    """``n`` stages (:class:`StageDynamics` ``dynamics``) following a commanded stroke streamed as
    DPOS setpoints every 1 / ``rate_hz`` s, one tick ahead, arriving ``latency_s`` s after they are
    sent, at SSPD ``speed_mm_s`` (default the stage's top speed) and ACCE = DECE = the
    capability (what :class:`metarobo.hardware.xeryon.XeryonStage` sets). State: position
    ``x_mm``, velocity ``v_mm_s`` and the target in effect ``target_mm``, each (n,)."""

    def __init__(self, n: int, dynamics: StageDynamics, rate_hz: float = STREAM_RATE_HZ, latency_s: float = LATENCY_S,
                 speed_mm_s: float | None = None) -> None:
        if not (rate_hz > 0 and 0 <= latency_s < 1.0 / rate_hz):
            raise ConfigError(f"the stream needs rate_hz > 0 and 0 <= latency_s < 1 / rate_hz, got {rate_hz} Hz and {latency_s} s")
        self.dynamics, self.rate_hz, self.latency_s = dynamics, rate_hz, latency_s
        self.speed_mm_s = dynamics.limits.max_speed_mm_s if speed_mm_s is None else speed_mm_s
        dynamics.limits.check_speed(self.speed_mm_s)
        self.x_mm, self.v_mm_s, self.target_mm = np.zeros(n), np.zeros(n), np.zeros(n)

    def reset(self, idx: np.ndarray) -> None:
        """Stages ``idx`` at rest on the encoder index (0 mm), where indexing leaves the stage."""
        self.x_mm[idx], self.v_mm_s[idx], self.target_mm[idx] = 0.0, 0.0, 0.0

    def ticks(self, period_s: float) -> np.ndarray:
        """Times (s from the period's start) of the setpoints sent during a period of ``period_s``
        s, which must hold a whole number of ticks."""
        n = round(period_s * self.rate_hz)
        if n < 1 or abs(n - period_s * self.rate_hz) > 1e-6:
            raise ConfigError(f"a period of {period_s} s is not a whole number of {self.rate_hz:g} Hz stream ticks")
        return np.arange(n) / self.rate_hz

    @staticmethod
    def grid(period_s: float) -> np.ndarray:
        """Times (s from a period's start) at which :meth:`follow` reports positions: every
        PHYSICS_STEP_S through the period's end."""
        return np.arange(round(period_s / PHYSICS_STEP_S) + 1) * PHYSICS_STEP_S

    def follow(self, setpoints_mm: np.ndarray, period_s: float) -> np.ndarray:
        """Move the stages over one period of ``period_s`` s in which the setpoints
        ``setpoints_mm`` (n, ticks) are sent at :meth:`ticks`; return the positions (mm, (n,
        steps + 1)) at the times :meth:`grid`."""
        dyn = self.dynamics
        steps = self.grid(period_s).size - 1
        cpm, accel = dyn.limits.counts_per_mm, dyn.capability_mm_s2
        due = {round((t + self.latency_s) / PHYSICS_STEP_S): k for k, t in enumerate(self.ticks(period_s))}
        targets = np.round(np.asarray(setpoints_mm, float) * cpm) / cpm  # DPOS is sent in encoder counts
        out = np.empty((self.x_mm.size, steps + 1))
        out[:, 0] = self.x_mm
        for i in range(steps):
            if i in due:
                self.target_mm = targets[:, due[i]].copy()
            self.x_mm, self.v_mm_s = dyn.move_towards(self.x_mm, self.v_mm_s, self.target_mm, self.speed_mm_s, accel, accel, PHYSICS_STEP_S)
            out[:, i + 1] = self.x_mm
        return out
