"""Replay an actuation schedule on the stage and log it.

A schedule is periodic segments (frequency in Hz, amplitude in mm about the centre, duration in s,
waveform ``triangle`` or ``sine``) or a sampled signal (t in s, position in mm), plus the stage's
moving mass (g), which sets its acceleration limit. YAML form::

    moving_mass_g: 20
    design: designs/robot.json          # optional, recorded in the log
    segments:
      - {frequency_hz: 14, amplitude_mm: 2.0, duration_s: 1.0, waveform: triangle}
    # or, instead of segments:  signal: {t_s: [...], position_mm: [...]}  or  signal: {csv: file}

A constant (f, A) is a single segment; a rollout of a trained policy is replayed through
:meth:`Schedule.from_signal` on its actuator positions. The whole schedule is checked against the
stage's limits before the port is opened.

Two ways to move, both with phase kept continuous across segments:

* targets (the thesis' triangle wave): DPOS alternates between +A and -A at SSPD = 4 A f, the
  target switching when the reference turns, so frequency is exact and the controller does the
  motion;
* streaming: DPOS setpoints of the reference, one tick ahead, at ``rate_hz``; sine waves and
  signals always stream (the stage has no sine mode), triangles when ``stream=True``.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from metarobo.config import load
from metarobo.errors import ConfigError
from metarobo.hardware.limits import (
    WAVEFORMS,
    XLA_5_55_1250,
    SegmentDemand,
    StageLimits,
)
from metarobo.hardware.mcaplog import RunLog, refuse_existing, summarize
from metarobo.hardware.protocol import status_names
from metarobo.hardware.xeryon import Sample, XeryonStage

__all__ = ["Schedule", "Segment", "drive", "load_schedule", "run_replay"]

#: streaming SSPD = this x the reference's peak speed (capped at the stage's maximum)
STREAM_SPEED_MARGIN = 1.5


@dataclass(frozen=True)
class Segment:
    """A periodic segment: frequency (Hz), amplitude (mm about the centre), duration (s)."""

    frequency_hz: float
    amplitude_mm: float
    duration_s: float
    waveform: str = "triangle"


@dataclass(frozen=True, eq=False)
class Schedule:
    """What to replay: ``segments`` or a sampled signal (``signal_t_s`` in s, ``signal_mm`` in
    mm), for a stage carrying ``moving_mass_g`` (g). ``stream_speed_mm_s``: the SSPD (mm/s) a
    signal streams at (None: :data:`STREAM_SPEED_MARGIN` x its peak speed, capped at the stage's)."""

    moving_mass_g: float
    segments: tuple[Segment, ...] = ()
    signal_t_s: np.ndarray | None = None
    signal_mm: np.ndarray | None = None
    design: str | None = None
    stream_speed_mm_s: float | None = None
    _starts: np.ndarray = field(init=False, repr=False)
    _phases: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if (self.signal_t_s is None) == (not self.segments):
            raise ConfigError("a schedule needs either segments or a signal (not both)")
        durations = np.array([s.duration_s for s in self.segments], float)
        if np.any(~(durations > 0)):
            raise ConfigError("every segment needs duration_s > 0")
        cycles = np.array([s.frequency_hz * s.duration_s for s in self.segments], float)
        object.__setattr__(self, "_starts", np.concatenate([[0.0], np.cumsum(durations)]))
        object.__setattr__(self, "_phases", np.concatenate([[0.0], np.cumsum(cycles)]))

    @classmethod
    def constant(
        cls, frequency_hz: float, amplitude_mm: float, duration_s: float, moving_mass_g: float, waveform: str = "triangle"
    ) -> Schedule:
        """One segment of constant (f, A)."""
        return cls(moving_mass_g, (Segment(frequency_hz, amplitude_mm, duration_s, waveform),))

    @classmethod
    def from_signal(
        cls, t_s: np.ndarray, position_mm: np.ndarray, moving_mass_g: float, design: str | None = None,
        stream_speed_mm_s: float | None = None,
    ) -> Schedule:
        """A sampled position signal (s, mm), e.g. a policy rollout's commanded stroke; time is
        shifted to start at 0. ``stream_speed_mm_s``: the SSPD to stream it at (mm/s)."""
        t_s = np.asarray(t_s, float)
        return cls(moving_mass_g, signal_t_s=t_s - t_s[0], signal_mm=np.asarray(position_mm, float), design=design,
                   stream_speed_mm_s=stream_speed_mm_s)

    @property
    def duration_s(self) -> float:
        """Total duration (s)."""
        return float(self.signal_t_s[-1]) if self.signal_t_s is not None else float(self._starts[-1])

    @property
    def streamed_only(self) -> bool:
        """True when the schedule can only be streamed (a signal, or any sine segment)."""
        return self.signal_t_s is not None or any(s.waveform == "sine" for s in self.segments)

    def validate(self, limits: StageLimits = XLA_5_55_1250) -> list[SegmentDemand]:
        """Check every segment (or the signal) against ``limits``; return their demands.
        Raises :class:`~metarobo.hardware.limits.LimitError` naming the segment."""
        if self.signal_t_s is not None:
            return [limits.check_signal(self.signal_t_s, self.signal_mm, self.moving_mass_g)]
        demands = []
        for number, s in enumerate(self.segments, start=1):
            try:
                demands.append(limits.check_segment(s.frequency_hz, s.amplitude_mm, s.waveform, self.moving_mass_g))
            except ConfigError as exc:
                raise type(exc)(
                    f"segment {number} ({s.frequency_hz:g} Hz, {s.amplitude_mm:g} mm, {s.waveform}): {exc}"
                ) from None
        return demands

    def locate(self, t_s: float) -> tuple[int, float]:
        """(segment index, phase in cycles) at time ``t_s``; phase is continuous over segments."""
        k = int(np.clip(np.searchsorted(self._starts, t_s, side="right") - 1, 0, len(self.segments) - 1))
        return k, float(self._phases[k] + self.segments[k].frequency_hz * (t_s - self._starts[k]))

    def turn_times_s(self) -> np.ndarray:
        """Times (s) at which a triangle's reference turns (phase 0.25 + n/2 cycles)."""
        times = []
        for k, seg in enumerate(self.segments):
            first = math.ceil((self._phases[k] - 0.25) / 0.5) * 0.5 + 0.25
            phases = np.arange(first, self._phases[k + 1], 0.5)
            times.append(self._starts[k] + (phases - self._phases[k]) / seg.frequency_hz)
        return np.concatenate(times) if times else np.zeros(0)

    def position_mm(self, t_s: float) -> float:
        """Reference position (mm) at ``t_s`` (s)."""
        if self.signal_t_s is not None:
            return float(np.interp(t_s, self.signal_t_s, self.signal_mm))
        k, phase = self.locate(t_s)
        seg = self.segments[k]
        if seg.waveform == "sine":
            return seg.amplitude_mm * math.sin(2 * math.pi * phase)
        return seg.amplitude_mm * (4 * abs((phase - 0.25) % 1.0 - 0.5) - 1)


_SEGMENT_KEYS = set(Segment.__dataclass_fields__)


def _segment(entry: Any, where: str) -> Segment:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where} must be a mapping with {', '.join(sorted(_SEGMENT_KEYS))}")
    unknown, missing = set(entry) - _SEGMENT_KEYS, {"frequency_hz", "amplitude_mm", "duration_s"} - set(entry)
    if unknown or missing:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}")
    waveform = entry.get("waveform", "triangle")
    if waveform not in WAVEFORMS:
        raise ConfigError(f"{where}.waveform must be one of {', '.join(WAVEFORMS)}, got {waveform!r}")
    try:
        return Segment(float(entry["frequency_hz"]), float(entry["amplitude_mm"]), float(entry["duration_s"]), waveform)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: frequency_hz, amplitude_mm and duration_s must be numbers") from None


def _signal(entry: Any, base: Path) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(entry, dict) and set(entry) == {"csv"}:
        path = base / str(entry["csv"])
        data = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
        if data.shape[1] != 2:
            raise ConfigError(f"signal csv {path} needs two columns: t_s, position_mm")
        return data[:, 0], data[:, 1]
    if isinstance(entry, dict) and set(entry) == {"t_s", "position_mm"}:
        return np.asarray(entry["t_s"], float), np.asarray(entry["position_mm"], float)
    raise ConfigError("signal must be {t_s: [...], position_mm: [...]} or {csv: FILE}")


def schedule_from_dict(config: dict[str, Any], base: Path = Path(".")) -> Schedule:
    """Build a schedule from its YAML mapping (``base``: folder that relative paths start from)."""
    if not isinstance(config, dict):
        raise ConfigError("a schedule file must hold a mapping")
    unknown = set(config) - {"moving_mass_g", "segments", "signal", "design"}
    if unknown:
        raise ConfigError(f"unknown schedule keys: {', '.join(sorted(unknown))}")
    if "moving_mass_g" not in config:
        raise ConfigError("moving_mass_g (g) is required: it sets the acceleration limit")
    mass = float(config["moving_mass_g"])
    design = None if config.get("design") is None else str(config["design"])
    if "signal" in config:
        if "segments" in config:
            raise ConfigError("give either segments or signal, not both")
        return Schedule.from_signal(*_signal(config["signal"], base), mass, design=design)
    entries = config.get("segments")
    if not isinstance(entries, list) or not entries:
        raise ConfigError("segments must be a non-empty list")
    return Schedule(mass, tuple(_segment(e, f"segments[{i}]") for i, e in enumerate(entries)), design=design)


def load_schedule(path: str | Path) -> tuple[Schedule, dict[str, Any]]:
    """Read a schedule YAML file; return the schedule and the raw mapping (for the log)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"schedule file {path} not found")
    config = {k: v for k, v in load(path, "schedule").data.items() if not k.startswith("_")}
    return schedule_from_dict(config, path.parent), config


def _speed_for(schedule: Schedule, k: int, demand: SegmentDemand, stream: bool, limits: StageLimits) -> float:
    if not stream:
        seg = schedule.segments[k]
        return 4 * seg.amplitude_mm * seg.frequency_hz
    if schedule.stream_speed_mm_s is not None:
        return schedule.stream_speed_mm_s
    return min(limits.max_speed_mm_s, STREAM_SPEED_MARGIN * demand.peak_speed_mm_s)


def _end_reason(exc: BaseException) -> str:
    """The log's end reason for a run stopped by ``exc``."""
    return "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else f"{type(exc).__name__}: {exc}"


def drive(schedule: Schedule, stage: XeryonStage, log: RunLog, rate_hz: float = 200.0, stream: bool = False) -> None:
    """Move ``stage`` along ``schedule`` (validated beforehand), logging the reference, the
    targets and the schedule events to ``log``; ``rate_hz`` is the loop (and streaming) rate."""
    stream = stream or schedule.streamed_only
    demands = schedule.validate(stage.limits)
    dt = 1.0 / rate_hz
    wakes = np.arange(0.0, schedule.duration_s, dt)
    if not stream:  # wake exactly at the turns too, so targets switch on time
        wakes = np.union1d(wakes, schedule.turn_times_s() + 1e-6)
    wakes = np.append(wakes, schedule.duration_s)
    t0 = stage.now_s()
    log.action(
        t0, "start", mode="stream" if stream else "targets", rate_hz=rate_hz, duration_s=schedule.duration_s, poll_ms=stage.poll_ms
    )
    current, target, t = -1, math.nan, 0.0
    try:
        while True:
            stage.check_health()
            k, phase = schedule.locate(t) if schedule.segments else (0, 0.0)
            if k != current:
                current = k
                speed = _speed_for(schedule, k, demands[k], stream, stage.limits)
                stage.set_speed(speed)
                detail = asdict(schedule.segments[k]) if schedule.segments else {"signal": True}
                log.action(stage.now_s(), "segment", index=k, speed_mm_s=speed, **detail)
            if stream:
                target = schedule.position_mm(min(t + dt, schedule.duration_s))
                stage.move_to(target)
            else:
                rising = (phase + 0.25) % 1.0 < 0.5
                new_target = schedule.segments[k].amplitude_mm * (1 if rising else -1)
                if new_target != target:
                    target = new_target
                    stage.move_to(target)
            log.commanded(stage.now_s(), schedule.position_mm(t), target)
            if t >= schedule.duration_s:
                break
            wake = wakes[np.searchsorted(wakes, t, side="right")]
            time.sleep(max(0.0, t0 + wake - stage.now_s()))
            t = min(stage.now_s() - t0, schedule.duration_s)
    except BaseException as exc:
        log.action(stage.now_s(), "end", reason=_end_reason(exc))
        raise
    log.action(stage.now_s(), "end", reason="completed")


def _versions(stage: XeryonStage) -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("metarobo", "numpy", "pyserial", "mcap"):
        try:
            versions[package] = importlib_metadata.version(package)
        except importlib_metadata.PackageNotFoundError:
            versions[package] = "not installed"
    versions["controller_soft"] = stage.query("SOFT")
    versions["controller_srno"] = stage.query("SRNO")
    return versions


def run_replay(
    schedule: Schedule,
    port: str | Any,
    log_path: str | Path,
    force: bool = False,
    rate_hz: float = 200.0,
    stream: bool = False,
    settings: str | Path | None = None,
    config: dict[str, Any] | None = None,
    limits: StageLimits = XLA_5_55_1250,
    poll_ms: int = 5,
    topics: dict[str, dict[str, Any]] | None = None,
    on_stopped: Callable[[RunLog, float], None] | None = None,
) -> dict[str, Any]:
    """Validate ``schedule``, then replay it on the stage at ``port`` (path, URL or serial-like
    object) with a log at ``log_path``; return the log's summary. Nothing reaches the port when
    the schedule is infeasible; the stage is sent STOP on every exit path. ``poll_ms``: period of
    the controller's EPOS/STAT stream (ms), i.e. the encoder log's resolution in time.
    ``topics`` (topic -> JSON schema) adds channels to the log, which ``on_stopped(log, t0)``
    may write once the stage is stopped (on every exit path), ``t0`` being the schedule's start
    (s, the log's clock; not called if the schedule never started)."""
    schedule.validate(limits)
    refuse_existing(log_path, force)
    stage = XeryonStage(port, schedule.moving_mass_g, limits, settings=settings, poll_ms=poll_ms)
    stage.connect()  # a port that cannot be opened leaves no log behind
    try:
        log = RunLog(log_path, force=force, topics=topics)
    except BaseException:
        stage.close()
        raise
    with log:
        last_status: list[int | None] = [None]

        def on_sample(sample: Sample) -> None:
            log.measured(sample.t_s, sample.position_mm, sample.counts)
            if int(sample.status) != last_status[0]:
                last_status[0] = int(sample.status)
                log.status(sample.t_s, int(sample.status), status_names(sample.status))

        def on_command(t_s: float, tag: str, value: str) -> None:
            if tag != "DPOS":
                log.action(t_s, "command", tag=tag, value=value)

        stage.on_sample, stage.on_command = on_sample, on_command
        driving = False  # once drive() runs, it writes the log's end record itself
        try:
            with stage:
                log.metadata(schedule.design, config or {}, _versions(stage))
                driving = True
                drive(schedule, stage, log, rate_hz=rate_hz, stream=stream)
        except BaseException as exc:
            if not driving:  # stopped while the stage was being set up (Ctrl-C, a lost link)
                log.action(stage.now_s(), "end", reason=_end_reason(exc))
            raise
        finally:
            if on_stopped is not None and log.start_s is not None:
                on_stopped(log, log.start_s)
    return summarize(log_path)
