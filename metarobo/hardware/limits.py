"""Limits of the Xeryon XLA-5-55-1250 linear piezo stage, checked before anything is sent.

Every check raises :class:`LimitError` naming the limit and by how much it is exceeded, e.g.
``peak speed 2*pi*f*A = 502.7 mm/s exceeds the stage's 400 mm/s by 25.7 %``.
Positions are in mm about the encoder index (the centre of travel), speeds in mm/s,
accelerations in mm/s^2 internally (messages quote m/s^2), masses in g, frequencies in Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from metarobo.errors import ConfigError

__all__ = ["WAVEFORMS", "XLA_5_55_1250", "LimitError", "SegmentDemand", "StageLimits"]

#: waveforms a schedule segment may use
WAVEFORMS = ("triangle", "sine")


class LimitError(ConfigError):
    """A request the stage cannot perform; the message names the limit and the excess."""


def _excess(what: str, value: float, limit: float, unit: str, note: str = "") -> LimitError:
    pct = 100.0 * (value - limit) / limit
    return LimitError(f"{what} = {value:.1f} {unit} exceeds the stage's {limit:g} {unit}{note} by {pct:.1f} %")


@dataclass(frozen=True)
class SegmentDemand:
    """What one periodic segment asks of the stage: peak speed (mm/s) and acceleration (mm/s^2)."""

    peak_speed_mm_s: float
    peak_accel_mm_s2: float


@dataclass(frozen=True)
class StageLimits:
    """Rated limits of a linear stage.

    ``triangle_turn_fraction`` is the largest fraction of the amplitude a triangle wave may spend
    decelerating at each turn (the corner rounding, v^2 / (2 a) <= fraction * A); it sets how much
    acceleration a triangle wave of speed v = 4 A f needs.
    """

    travel_mm: float = 55.0
    min_speed_mm_s: float = 0.005
    max_speed_mm_s: float = 400.0
    max_accel_m_s2: float = 840.0
    max_force_n: float = 5.0
    counts_per_mm: float = 800.0
    triangle_turn_fraction: float = 0.05

    @property
    def half_travel_mm(self) -> float:
        """Largest |position| in mm about the centre of travel."""
        return self.travel_mm / 2.0

    def accel_limit_mm_s2(self, moving_mass_g: float) -> float:
        """Acceleration limit in mm/s^2: min(rated acceleration, force / moving mass)."""
        if not moving_mass_g > 0:
            raise ConfigError(f"moving_mass_g must be > 0 g, got {moving_mass_g}")
        force_limited_m_s2 = self.max_force_n / (moving_mass_g * 1e-3)
        return 1e3 * min(self.max_accel_m_s2, force_limited_m_s2)

    def _accel_note(self, moving_mass_g: float) -> str:
        return f" (min({self.max_accel_m_s2:g} m/s^2, {self.max_force_n:g} N / {moving_mass_g:g} g))"

    def check_position(self, position_mm: float) -> None:
        """Refuse a position outside +/- half the travel (mm)."""
        if not math.isfinite(position_mm):
            raise LimitError(f"position {position_mm} mm is not finite")
        if abs(position_mm) > self.half_travel_mm:
            raise _excess("position |x|", abs(position_mm), self.half_travel_mm, "mm", " half travel")

    def check_speed(self, speed_mm_s: float) -> None:
        """Refuse a speed setting (mm/s) outside [min_speed, max_speed]."""
        if not math.isfinite(speed_mm_s):
            raise LimitError(f"speed {speed_mm_s} mm/s is not finite")
        if speed_mm_s > self.max_speed_mm_s:
            raise _excess("speed", speed_mm_s, self.max_speed_mm_s, "mm/s")
        if speed_mm_s < self.min_speed_mm_s:
            raise LimitError(f"speed = {speed_mm_s:g} mm/s is below the stage's minimum {self.min_speed_mm_s:g} mm/s")

    def check_acceleration(self, accel_mm_s2: float, moving_mass_g: float) -> None:
        """Refuse an acceleration (mm/s^2) above the limit for ``moving_mass_g``."""
        limit = self.accel_limit_mm_s2(moving_mass_g)
        if not accel_mm_s2 <= limit * (1 + 1e-9):
            raise _excess("acceleration", accel_mm_s2 / 1e3, limit / 1e3, "m/s^2", self._accel_note(moving_mass_g))

    def check_segment(
        self, frequency_hz: float, amplitude_mm: float, waveform: str, moving_mass_g: float
    ) -> SegmentDemand:
        """Check a periodic segment (frequency in Hz, amplitude in mm about the centre) against
        travel, speed (f x A) and acceleration (f^2 x A, mass-dependent); return its demand."""
        if waveform not in WAVEFORMS:
            raise ConfigError(f"waveform must be one of {', '.join(WAVEFORMS)}, got {waveform!r}")
        if not (frequency_hz > 0 and amplitude_mm > 0):
            raise ConfigError(f"frequency_hz and amplitude_mm must be > 0, got {frequency_hz} Hz, {amplitude_mm} mm")
        if amplitude_mm > self.half_travel_mm:
            raise _excess("amplitude A", amplitude_mm, self.half_travel_mm, "mm", " half travel")
        if waveform == "sine":
            speed, speed_expr = 2 * math.pi * frequency_hz * amplitude_mm, "2*pi*f*A"
            accel, accel_expr = (2 * math.pi * frequency_hz) ** 2 * amplitude_mm, "(2*pi*f)^2*A"
        else:
            speed, speed_expr = 4 * amplitude_mm * frequency_hz, "4*A*f"
            accel = speed**2 / (2 * self.triangle_turn_fraction * amplitude_mm)
            accel_expr = f"(4*A*f)^2/(2*{self.triangle_turn_fraction:g}*A)"
        if speed > self.max_speed_mm_s:
            raise _excess(f"peak speed {speed_expr}", speed, self.max_speed_mm_s, "mm/s")
        if speed < self.min_speed_mm_s:
            raise LimitError(
                f"speed {speed_expr} = {speed:g} mm/s is below the stage's minimum {self.min_speed_mm_s:g} mm/s"
            )
        limit = self.accel_limit_mm_s2(moving_mass_g)
        if accel > limit:
            raise _excess(
                f"peak acceleration {accel_expr}", accel / 1e3, limit / 1e3, "m/s^2", self._accel_note(moving_mass_g)
            )
        return SegmentDemand(peak_speed_mm_s=speed, peak_accel_mm_s2=accel)

    def check_strokes(
        self, t_start_s: np.ndarray, frequency_hz: np.ndarray, amplitude_mm: np.ndarray, moving_mass_g: float
    ) -> list[SegmentDemand]:
        """Check a sequence of triangle strokes (a policy's commanded (f, A) per control period,
        starting at ``t_start_s`` s) as :meth:`check_segment` does; the error names the first
        segment that fails, its time and its (f, A)."""
        demands = []
        for k, (t, f, a) in enumerate(zip(t_start_s, frequency_hz, amplitude_mm), start=1):
            try:
                demands.append(self.check_segment(float(f), float(a), "triangle", moving_mass_g))
            except LimitError as exc:
                raise LimitError(f"segment {k} (t = {t:.3f} s, {f:.2f} Hz, {a:.3f} mm, triangle): {exc}") from None
        return demands

    def check_signal(self, t_s: np.ndarray, position_mm: np.ndarray, moving_mass_g: float) -> SegmentDemand:
        """Check a sampled position signal (s, mm) by its peak |x|, |dx/dt| and |d2x/dt2|
        (finite differences); return its demand."""
        t_s, position_mm = np.asarray(t_s, float), np.asarray(position_mm, float)
        if t_s.ndim != 1 or t_s.shape != position_mm.shape or t_s.size < 3:
            raise ConfigError("a sampled signal needs matching 1-D t_s and position_mm with at least 3 samples")
        if not np.all(np.diff(t_s) > 0):
            raise ConfigError("signal t_s must be strictly increasing")
        peak = int(np.argmax(np.abs(position_mm)))
        self.check_position(float(position_mm[peak]))
        velocity = np.gradient(position_mm, t_s)
        speed = float(np.max(np.abs(velocity)))
        if speed > self.max_speed_mm_s:
            raise _excess("peak speed of the signal |dx/dt|", speed, self.max_speed_mm_s, "mm/s")
        accel = float(np.max(np.abs(np.gradient(velocity, t_s))))
        limit = self.accel_limit_mm_s2(moving_mass_g)
        if accel > limit:
            raise _excess(
                "peak acceleration of the signal |d2x/dt2|", accel / 1e3, limit / 1e3, "m/s^2",
                self._accel_note(moving_mass_g),
            )
        return SegmentDemand(peak_speed_mm_s=speed, peak_accel_mm_s2=accel)


#: the project's stage: Xeryon XLA-5 (5 N), 55 mm travel, 1250 nm encoder
XLA_5_55_1250 = StageLimits()
