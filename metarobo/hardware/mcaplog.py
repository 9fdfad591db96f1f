"""MCAP run logs: JSON messages with JSON schemas (Foxglove opens them), flushed as they go.

Channels (every message has ``t_s``, seconds since the run started; log times are wall-clock ns):

=====================  ==========================================================
topic                  content
=====================  ==========================================================
/stage/commanded       reference position (mm) and the last DPOS target (mm)
/stage/measured        encoder position (counts and mm)
/stage/status          STAT value and the names of its set bits (on change)
/replay/action         schedule events: start, segment, end (with reason)
/run/metadata          design, configuration, software and controller versions
=====================  ==========================================================

A policy replay (``metarobo replay-policy``) adds :data:`POLICY_TOPICS`, its rollout on the
simulated walker, on the same clock (``t_s`` = the schedule's start + the rollout's time):

=====================  ==========================================================
/policy/metadata       checkpoint (path, SHA-256), env id and version, options, seed
/policy/action         per control period: action, frequency (Hz), amplitude (mm)
/sim/stroke            the stroke the simulated walker's strut made (mm)
/sim/stage_predicted   the stage model's response to the commanded stroke (mm)
/sim/body              the simulated body's x, y (mm) and tilt (rad)
=====================  ==========================================================

:class:`RunLog` finishes a chunk and flushes (and fsyncs) the file at least every
``flush_interval_s`` (0.25 s), so a crash or an unplugged cable loses at most that much and the
file stays readable: :func:`read_log` reads a file that was never finished up to its last complete
chunk. :func:`load_actuation` returns the measured actuation for a simulation.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from metarobo.errors import ConfigError
from metarobo.outputs import OutputExistsError, to_jsonable

__all__ = [
    "MCAP_MAGIC",
    "POLICY_TOPICS",
    "TOPICS",
    "LogContents",
    "RunLog",
    "cadence_times",
    "format_summary",
    "load_actuation",
    "read_log",
    "refuse_existing",
    "require_mcap",
    "summarize",
]

COMMANDED, MEASURED, STATUS, ACTION, METADATA = (
    "/stage/commanded",
    "/stage/measured",
    "/stage/status",
    "/replay/action",
    "/run/metadata",
)
POLICY_METADATA, POLICY_ACTION, SIM_STROKE, SIM_STAGE, SIM_BODY = (
    "/policy/metadata",
    "/policy/action",
    "/sim/stroke",
    "/sim/stage_predicted",
    "/sim/body",
)


def _schema(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {"t_s": {"type": "number", "description": "seconds since the run started"}, **properties},
        "required": ["t_s", *properties],
    }


_NUMBER = {"type": "number"}
#: topic -> JSON schema of its messages
TOPICS: dict[str, dict[str, Any]] = {
    COMMANDED: _schema(
        "metarobo.Commanded",
        {
            "position_mm": {**_NUMBER, "description": "reference position the schedule asks for (mm)"},
            "target_mm": {**_NUMBER, "description": "last DPOS target sent (mm)"},
        },
    ),
    MEASURED: _schema(
        "metarobo.Measured",
        {"position_mm": {**_NUMBER, "description": "encoder position (mm)"}, "counts": {"type": "integer"}},
    ),
    STATUS: _schema(
        "metarobo.Status",
        {"stat": {"type": "integer"}, "flags": {"type": "array", "items": {"type": "string"}}},
    ),
    ACTION: _schema("metarobo.Action", {"action": {"type": "string"}, "detail": {"type": "object"}}),
    METADATA: _schema(
        "metarobo.RunMetadata",
        {"design": {"type": ["string", "null"]}, "config": {"type": "object"}, "versions": {"type": "object"}},
    ),
}


def _quantity(description: str, unit: str) -> dict[str, Any]:
    """A number with its unit, in the description (as the other topics) and as ``unit``."""
    return {**_NUMBER, "description": f"{description} ({unit})", "unit": unit}


#: topic -> JSON schema of the messages a policy replay adds
POLICY_TOPICS: dict[str, dict[str, Any]] = {
    POLICY_METADATA: _schema(
        "metarobo.PolicyMetadata",
        {
            "checkpoint": {"type": "string", "description": "path of the policy's model.zip"},
            "sha256": {"type": "string", "description": "SHA-256 of model.zip (hex)"},
            "env_id": {"type": "string"}, "env_version": {"type": "integer"},
            "env": {"type": "object", "description": "env options of the rollout"},
            "seed": {"type": "integer"}, "design_hash": {"type": ["string", "null"]},
            "duration_s": _quantity("rollout duration", "s"),
            "velocity_mm_s": _quantity("simulated mean forward velocity", "mm/s"),
        },
    ),
    POLICY_ACTION: _schema(
        "metarobo.PolicyAction",
        {
            "action": {"type": "array", "items": _NUMBER, "description": "policy output in [-1, 1]^2"},
            "frequency_hz": _quantity("commanded stroke frequency", "Hz"),
            "amplitude_mm": _quantity("commanded stroke amplitude", "mm"),
        },
    ),
    SIM_STROKE: _schema("metarobo.SimStroke", {"position_mm": _quantity("stroke the simulated strut made", "mm")}),
    SIM_STAGE: _schema("metarobo.SimStage", {"position_mm": _quantity("stage model's position under the commanded stroke", "mm")}),
    SIM_BODY: _schema(
        "metarobo.SimBody",
        {
            "x_mm": _quantity("simulated body forward position", "mm"),
            "y_mm": _quantity("simulated body height from rest", "mm"),
            "tilt_rad": _quantity("simulated body tilt", "rad"),
        },
    ),
}


#: the first bytes of every MCAP file
MCAP_MAGIC = b"\x89MCAP0\r\n"


def require_mcap(path: str | Path) -> Path:
    """``path`` as a Path if it is an MCAP file (it starts with :data:`MCAP_MAGIC`); otherwise a
    :class:`ConfigError` that says what it is instead."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"log {path} does not exist")
    if not path.is_file():
        raise ConfigError(f"log {path} is not a file (an MCAP log is one file)")
    with open(path, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
    if not head:
        raise ConfigError(f"log {path} is empty (nothing was ever flushed to it)")
    if head != MCAP_MAGIC:
        raise ConfigError(f"{path} is not an MCAP log (it does not start with the MCAP magic bytes)")
    return path


def refuse_existing(path: str | Path, force: bool) -> None:
    """Raise :class:`OutputExistsError` if ``path`` exists, unless ``force`` and it is an MCAP
    log (``--force`` replaces an old log, never another file)."""
    path = Path(path)
    if not path.exists():
        return
    if not force:
        raise OutputExistsError(f"log {path} already exists; use --force to overwrite it")
    try:
        require_mcap(path)
    except ConfigError as exc:
        raise OutputExistsError(f"--force replaces only an old MCAP log: {exc}") from None


class RunLog:
    """Writer of one run's MCAP log (thread-safe). An existing file is refused unless ``force``.
    ``topics`` adds channels to :data:`TOPICS` (topic -> JSON schema), e.g. :data:`POLICY_TOPICS`."""

    def __init__(
        self, path: str | Path, force: bool = False, flush_interval_s: float = 0.25, chunk_size: int = 16384,
        topics: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        refuse_existing(path, force)
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._file: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._writer.start(profile="", library="metarobo")
        self._channels = {}
        for topic, schema in {**TOPICS, **(topics or {})}.items():
            schema_id = self._writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        self._lock = threading.Lock()
        self._start_ns = time.time_ns()
        self._last_flush = time.monotonic()
        self._closed = False
        self._sequence = 0
        #: ``t_s`` of the schedule's start event (None until it is logged)
        self.start_s: float | None = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def write(self, topic: str, t_s: float, **fields: Any) -> None:
        """Log a message on ``topic`` at ``t_s`` (s since the run started)."""
        data = json.dumps(to_jsonable({"t_s": t_s, **fields})).encode()
        log_time = self._start_ns + int(t_s * 1e9)
        with self._lock:
            if self._closed:
                return
            self._sequence += 1
            self._writer.add_message(self._channels[topic], log_time, data, log_time, sequence=self._sequence)
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._flush()

    def _flush(self) -> None:
        self._writer.flush()
        os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()

    def metadata(self, design: str | None, config: dict[str, Any], versions: dict[str, str]) -> None:
        """Log the run's design, configuration and versions."""
        self.write(METADATA, 0.0, design=design, config=config, versions=versions)

    def commanded(self, t_s: float, position_mm: float, target_mm: float) -> None:
        """Log the reference position and last DPOS target (mm)."""
        self.write(COMMANDED, t_s, position_mm=position_mm, target_mm=target_mm)

    def measured(self, t_s: float, position_mm: float, counts: int) -> None:
        """Log an encoder reading."""
        self.write(MEASURED, t_s, position_mm=position_mm, counts=counts)

    def status(self, t_s: float, stat: int, flags: list[str]) -> None:
        """Log a STAT value and its set bits."""
        self.write(STATUS, t_s, stat=stat, flags=flags)

    def action(self, t_s: float, action: str, **detail: Any) -> None:
        """Log a schedule event (a ``start`` also sets :attr:`start_s`)."""
        if action == "start":
            self.start_s = t_s
        self.write(ACTION, t_s, action=action, detail=detail)

    def close(self) -> None:
        """Finish the file (summary and footer) and close it."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()


@dataclass
class LogContents:
    """Decoded messages of a log, by topic; ``complete`` is False for a file that was never
    finished (then ``note`` says where reading stopped)."""

    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    complete: bool = False
    note: str = ""

    def series(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, values of ``key``) of a topic as arrays."""
        rows = self.messages.get(topic, [])
        return np.array([r["t_s"] for r in rows], float), np.array([r[key] for r in rows], float)


def read_log(path: str | Path) -> LogContents:
    """Read every message of an MCAP log, finished or not (a crash, a copy taken mid-run): it
    reads records in order and stops at the first incomplete one. A file that is not MCAP at all
    is refused with a :class:`ConfigError`."""
    contents = LogContents()
    channels: dict[int, Channel] = {}
    with open(require_mcap(path), "rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic = channels[record.channel_id].topic
                    contents.messages.setdefault(topic, []).append(json.loads(record.data))
            contents.complete = True
        except (McapError, CRCValidationError, struct.error) as exc:
            contents.note = f"file not finished, read up to its last complete chunk ({type(exc).__name__})"
    return contents


def load_actuation(path: str | Path, dejitter: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Measured actuation of a run, for a simulation's sampled-signal input: (t_s in s from the
    schedule's start, encoder position in mm), cut to the schedule's start and end events when
    the log has them (a log cut short keeps everything after the start).

    The controller streams one encoder sample every ``poll_ms`` on its own clock, but the log
    holds the times the host *received* them, which scatter by the host's scheduling (a ms or
    more on a busy machine: 0.075 mm at 75 mm/s). With ``dejitter`` and a start event that names
    ``poll_ms``, the samples are put back on the controller's cadence (:func:`cadence_times`;
    where the times cannot be explained that way, e.g. samples lost, they are kept)."""
    contents = read_log(path)
    t_s, position_mm = contents.series(MEASURED, "position_mm")
    events = {row["action"]: row for row in reversed(contents.messages.get(ACTION, []))}
    start = events["start"]["t_s"] if "start" in events else -np.inf
    end = events["end"]["t_s"] if "end" in events else np.inf
    keep = (t_s >= start) & (t_s <= end)
    if not keep.any():
        raise ConfigError(f"{path} has no {MEASURED} messages during the schedule")
    t_s, position_mm = t_s[keep], position_mm[keep]
    poll_ms = events.get("start", {}).get("detail", {}).get("poll_ms")
    if dejitter and poll_ms:
        t_s = cadence_times(t_s, 1e-3 * float(poll_ms))
    return t_s - (start if np.isfinite(start) else t_s[0]), position_mm


def cadence_times(received_s: np.ndarray, period_s: float, window: int = 25) -> np.ndarray:
    """Times (s) of consecutive stream samples on the controller's cadence, from the times the
    host received them: a line a + b k through the earliest arrival of every ``window`` samples
    (arrivals are only ever late, so their lower envelope is the sending clock; b absorbs clock
    drift). ``received_s`` is returned unchanged where it cannot be explained that way: a slope
    more than 1 % off the nominal period, an envelope point a quarter period off the line (a lost
    sample shifts all later ones by a whole period), or a sample earlier than the line."""
    n = received_s.size
    k = np.arange(n, dtype=float)
    if n < 2 * window:
        return received_s
    starts = np.arange(0, n - window + 1, window)
    idx = np.array([i + int(np.argmin(received_s[i : i + window] - k[i : i + window] * period_s)) for i in starts])
    slope, offset = np.polyfit(k[idx], received_s[idx], 1)
    fitted = offset + slope * k
    envelope_off = np.abs(received_s[idx] - fitted[idx]).max()
    if abs(slope / period_s - 1.0) > 0.01 or envelope_off > period_s / 4 or (received_s - fitted).min() < -period_s / 4:
        return received_s
    return fitted


def tracking_error(contents: LogContents, max_lag_s: float = 0.05) -> dict[str, float]:
    """RMS of measured minus commanded position (mm), raw and after removing the best constant
    lag in [0, ``max_lag_s``] s (latency of the link and the controller)."""
    t_c, x_c = contents.series(COMMANDED, "position_mm")
    t_m, x_m = contents.series(MEASURED, "position_mm")
    inside = (t_m >= t_c[0]) & (t_m <= t_c[-1]) if t_c.size else np.zeros(0, bool)
    if t_c.size < 2 or inside.sum() < 2:
        return {}
    t_m, x_m = t_m[inside], x_m[inside]
    lags = np.arange(0.0, max_lag_s + 1e-12, 5e-4)
    rms = [float(np.sqrt(np.mean((x_m - np.interp(t_m - lag, t_c, x_c)) ** 2))) for lag in lags]
    best = int(np.argmin(rms))
    return {"rms_error_mm": rms[0], "lag_s": float(lags[best]), "rms_error_after_lag_mm": rms[best]}


def summarize(path: str | Path) -> dict[str, Any]:
    """Summary of a log: messages per topic, duration, position ranges, tracking error,
    schedule events, metadata, and whether the file was finished."""
    contents = read_log(path)
    summary: dict[str, Any] = {
        "file": str(path),
        "complete": contents.complete,
        "note": contents.note,
        "messages": {topic: len(rows) for topic, rows in contents.messages.items()},
    }
    times = [row["t_s"] for rows in contents.messages.values() for row in rows]
    summary["duration_s"] = max(times) - min(times) if times else 0.0
    for topic, name in ((COMMANDED, "commanded"), (MEASURED, "measured")):
        _, x = contents.series(topic, "position_mm")
        if x.size:
            summary[f"{name}_range_mm"] = [float(x.min()), float(x.max())]
    summary.update(tracking_error(contents))
    summary["actions"] = [{"t_s": r["t_s"], "action": r["action"], **r["detail"]} for r in contents.messages.get(ACTION, [])]
    statuses = contents.messages.get(STATUS, [])
    summary["last_status"] = statuses[-1]["flags"] if statuses else None
    meta = contents.messages.get(METADATA, [])
    summary["metadata"] = {k: meta[0][k] for k in ("design", "versions")} if meta else None
    return summary


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable text of :func:`summarize`'s result."""
    lines = [
        f"log {summary['file']}: {'finished' if summary['complete'] else 'NOT finished'}"
        + (f" ({summary['note']})" if summary["note"] else ""),
        f"duration {summary['duration_s']:.3f} s",
    ]
    lines += [f"  {topic}: {count} messages" for topic, count in summary["messages"].items()]
    for name in ("commanded", "measured"):
        if f"{name}_range_mm" in summary:
            lo, hi = summary[f"{name}_range_mm"]
            lines.append(f"{name} position {lo:+.4f} .. {hi:+.4f} mm")
    if "rms_error_mm" in summary:
        lines.append(
            f"tracking: RMS(measured - commanded) = {summary['rms_error_mm']:.4f} mm; "
            f"{summary['rms_error_after_lag_mm']:.4f} mm after removing a {summary['lag_s'] * 1e3:.1f} ms lag"
        )
    for act in summary["actions"]:
        detail = ", ".join(f"{k}={v}" for k, v in act.items() if k not in ("t_s", "action"))
        lines.append(f"  t={act['t_s']:8.3f} s  {act['action']}" + (f"  {detail}" if detail else ""))
    if summary["last_status"] is not None:
        lines.append(f"last status: {', '.join(summary['last_status']) or '(none)'}")
    if summary["metadata"]:
        lines.append(f"design: {summary['metadata']['design']}")
        lines.append("versions: " + ", ".join(f"{k} {v}" for k, v in summary["metadata"]["versions"].items()))
    return "\n".join(lines)
