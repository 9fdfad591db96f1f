"""An emulated Xeryon controller with an XLA stage behind it, for tests and ``--dry-run``.

:class:`EmulatedController` speaks the protocol of :mod:`metarobo.hardware.protocol` over a
simple physical model of the stage (:class:`StageModel`): the motion law of
:class:`metarobo.hardware.stage.StageDynamics` (acceleration-limited motion towards DPOS that
decelerates to arrive, a trapezoidal profile, with the acceleration limit min(840 m/s^2, 5 N /
mass); the walker env's ``actuator="stage"`` moves with the same law), SCAN at SSPD, an encoder
index search, end stops and 1/800 mm encoder quantisation.
A background thread serves it, with a one-way latency on both directions, through either

* :class:`PtyEmulator`: a pseudo-terminal; give :attr:`PtyEmulator.port` (``/dev/pts/N``) as
  PORT to the driver or ``metarobo replay`` (POSIX only), or
* :class:`LoopbackEmulator`: in-process, :attr:`LoopbackEmulator.serial` is a pyserial-like
  object to hand to :class:`~metarobo.hardware.xeryon.XeryonStage`.

``drop_after_s`` simulates an unplugged cable: that many seconds after the first byte arrives
the link goes dead.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections import deque

import serial

from metarobo.hardware.limits import XLA_5_55_1250, StageLimits
from metarobo.hardware.protocol import (
    ProtocolError,
    Status,
    acce_to_accel,
    accel_to_acce,
    counts_to_mm,
    encode,
    mm_to_counts,
    parse_line,
    speed_to_sspd,
    sspd_to_speed,
)
from metarobo.hardware.stage import PHYSICS_STEP_S, StageDynamics

__all__ = ["EmulatedController", "LoopbackEmulator", "LoopbackSerial", "PtyEmulator", "StageModel"]

SERVE_TICK_S = 5e-4  # s, longest wait for input between model updates
STREAM_RESYNC_S = 1.0  # s: a stream this far behind restarts from now instead of catching up


class StageModel:
    """Point-mass model of the stage, moved by :attr:`dynamics` (the shared motion law) in the
    controller's modes. Positions in mm from the encoder index (the centre of travel), speeds in
    mm/s, accelerations in mm/s^2."""

    def __init__(self, limits: StageLimits, moving_mass_g: float, start_mm: float, index_speed_mm_s: float) -> None:
        self.limits = limits
        self.dynamics = StageDynamics(limits, moving_mass_g)
        self.capability_mm_s2 = self.dynamics.capability_mm_s2
        self.x_mm = start_mm
        self.v_mm_s = 0.0
        self.offset_mm = start_mm  # encoder zero: power-on position until the index is found
        self.mode = "idle"  # idle | position | scan | index
        self.target_mm = start_mm
        self.scan_direction = 0
        self.speed_mm_s = 10.0
        self.index_speed_mm_s = index_speed_mm_s
        self.accel_mm_s2 = self.decel_mm_s2 = self.capability_mm_s2
        self.encoder_valid = False
        self.force_zero = False
        self.faults = Status(0)

    def step(self, dt_s: float) -> None:
        """Advance the model by ``dt_s`` seconds."""
        if self.faults or self.force_zero:
            self.v_mm_s = 0.0
            return
        x_old, dyn = self.x_mm, self.dynamics
        if self.mode == "position":
            self.x_mm, self.v_mm_s = dyn.move_towards(
                self.x_mm, self.v_mm_s, self.target_mm, self.speed_mm_s, self.accel_mm_s2, self.decel_mm_s2, dt_s
            )
        else:
            v_des = 0.0
            if self.mode == "scan":
                v_des = self.scan_direction * self.speed_mm_s
            elif self.mode == "index":
                v_des = -math.copysign(self.index_speed_mm_s, self.x_mm)
            self.x_mm, self.v_mm_s = dyn.accelerate(self.x_mm, self.v_mm_s, v_des, self.accel_mm_s2, self.decel_mm_s2, dt_s)
        if self.mode == "index" and x_old * self.x_mm <= 0:
            self.encoder_valid, self.offset_mm = True, 0.0
            self.mode, self.target_mm = "position", 0.0
        end = self.limits.half_travel_mm
        if abs(self.x_mm) >= end:
            self.x_mm, self.v_mm_s = math.copysign(end, self.x_mm), 0.0
            self.faults |= Status.LEFT_END_STOP if self.x_mm < 0 else Status.RIGHT_END_STOP

    def epos_counts(self) -> int:
        """Quantised encoder reading (counts)."""
        return mm_to_counts(self.x_mm - self.offset_mm, self.limits.counts_per_mm)

    def status(self) -> Status:
        """STAT bits of the current state."""
        bits = Status.AMPLIFIERS_ENABLED | Status.CLOSED_LOOP | self.faults
        moving = self.v_mm_s != 0.0
        if self.force_zero:
            bits |= Status.FORCE_ZERO
        if moving:
            bits |= Status.MOTOR_ON
        if self.encoder_valid:
            bits |= Status.ENCODER_VALID
        if abs(self.x_mm) < 0.5 / self.limits.counts_per_mm:
            bits |= Status.ENCODER_AT_INDEX
        if self.mode == "index":
            bits |= Status.SEARCHING_INDEX
        if self.mode == "scan":
            bits |= Status.SCANNING
        if self.mode == "position" and not moving and self.x_mm == self.target_mm:
            bits |= Status.POSITION_REACHED
        return bits


class EmulatedController:
    """The controller's side of the protocol on top of a :class:`StageModel`.

    ``received`` records every line received, as (time in s on ``time.monotonic``, line)."""

    def __init__(
        self,
        moving_mass_g: float = 20.0,
        limits: StageLimits = XLA_5_55_1250,
        start_mm: float = 0.5,
        index_speed_mm_s: float = 20.0,
    ) -> None:
        self.model = StageModel(limits, moving_mass_g, start_mm, index_speed_mm_s)
        self.received: list[tuple[float, str]] = []
        self.settings: dict[str, str] = {"SOFT": "metarobo-emulator", "SRNO": "0", "INFO": "0", "POLI": "200"}
        self._last_s: float | None = None
        self._next_poll_s: float | None = None

    def handle(self, line: str, now_s: float) -> bytes:
        """Apply one received line; return the reply bytes."""
        self.received.append((now_s, line))
        try:
            tag, value = parse_line(line)
        except ProtocolError:
            return b""
        if value == "?":
            return encode(tag, self._read(tag))
        m, cpm = self.model, self.model.limits.counts_per_mm
        number = int(value) if value.lstrip("-").isdigit() else 0
        if tag in ("DPOS", "SCAN", "INDX"):
            m.force_zero = False
        if tag == "DPOS":
            m.mode, m.target_mm = "position", counts_to_mm(number, cpm) + m.offset_mm
        elif tag == "SSPD":
            m.speed_mm_s = min(sspd_to_speed(number), m.limits.max_speed_mm_s)
        elif tag == "ISPD":
            m.index_speed_mm_s = min(sspd_to_speed(number), m.limits.max_speed_mm_s)
        elif tag == "ACCE":
            m.accel_mm_s2 = acce_to_accel(number)
        elif tag == "DECE":
            m.decel_mm_s2 = acce_to_accel(number)
        elif tag == "SCAN":
            m.mode, m.scan_direction = ("scan", max(-1, min(1, number))) if number else ("idle", 0)
        elif tag == "INDX":
            m.mode = "index"
        elif tag == "STOP":
            m.mode = "idle"
        elif tag == "ZERO":
            m.mode, m.force_zero = "idle", True
        elif tag == "ENBL":
            m.faults = Status(0)
        else:
            self.settings[tag] = value
        return encode(tag, value)

    def _read(self, tag: str) -> str:
        m = self.model
        values = {
            "EPOS": m.epos_counts(),
            "DPOS": mm_to_counts(m.target_mm - m.offset_mm, m.limits.counts_per_mm),
            "STAT": int(m.status()),
            "SSPD": speed_to_sspd(m.speed_mm_s),
            "ACCE": accel_to_acce(m.accel_mm_s2),
            "DECE": accel_to_acce(m.decel_mm_s2),
        }
        return str(values.get(tag, self.settings.get(tag, "0")))

    def advance(self, now_s: float) -> bytes:
        """Step the model up to ``now_s`` (s); return the EPOS/STAT lines streamed meanwhile.

        The stream runs on the controller's own clock, one sample every ``POLI`` ms, each the
        position at its own instant, as a controller's timer does: a host (or this emulator's
        thread) that is late gets the samples it missed in a burst, not fewer samples."""
        streaming = self.settings["INFO"] != "0"
        period = max(1, int(self.settings["POLI"])) * 1e-3
        if not streaming or self._next_poll_s is None or now_s - self._next_poll_s > STREAM_RESYNC_S:
            self._next_poll_s = now_s if streaming else None
        out = b""
        while self._next_poll_s is not None and self._next_poll_s <= now_s:
            self._step_to(self._next_poll_s)
            out += encode("STAT", int(self.model.status())) + encode("EPOS", self.model.epos_counts())
            self._next_poll_s += period
        self._step_to(now_s)
        return out

    def _step_to(self, t_s: float) -> None:
        if self._last_s is not None:
            remaining = t_s - self._last_s
            while remaining > 0:
                dt = min(PHYSICS_STEP_S, remaining)
                self.model.step(dt)
                remaining -= dt
        if self._last_s is None or t_s > self._last_s:
            self._last_s = t_s


class _EmulatorThread:
    """Serves an :class:`EmulatedController` from a thread with a one-way ``latency_s`` (s) on
    each direction; ``drop_after_s`` (s after the first byte received) cuts the link like an
    unplugged cable."""

    def __init__(
        self, controller: EmulatedController | None, latency_s: float, drop_after_s: float | None
    ) -> None:
        self.controller = controller or EmulatedController()
        self.latency_s = latency_s
        self.drop_after_s = drop_after_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=type(self).__name__, daemon=True)

    def __enter__(self) -> _EmulatorThread:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop serving and release the link."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _serve(self) -> None:
        start: float | None = None
        pending_in: deque[tuple[float, str]] = deque()
        pending_out: deque[tuple[float, bytes]] = deque()
        buffer = b""
        try:
            while not self._stop.is_set():
                buffer += self._recv(SERVE_TICK_S)
                now = time.monotonic()
                if start is None and buffer:
                    start = now
                if self.drop_after_s is not None and start is not None and now - start >= self.drop_after_s:
                    break
                *lines, buffer = buffer.split(b"\n")
                pending_in.extend((now + self.latency_s, line.decode("ascii", "replace")) for line in lines)
                out = b""
                while pending_in and pending_in[0][0] <= now:
                    due, line = pending_in.popleft()
                    out += self.controller.advance(due) + self.controller.handle(line, due)
                out += self.controller.advance(now)
                if out:
                    pending_out.append((now + self.latency_s, out))
                while pending_out and pending_out[0][0] <= now:
                    self._send(pending_out.popleft()[1])
        finally:
            self._hang_up()

    def _recv(self, timeout_s: float) -> bytes:  # pragma: no cover - overridden
        raise NotImplementedError

    def _send(self, data: bytes) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _hang_up(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


class PtyEmulator(_EmulatorThread):
    """The emulator behind a pseudo-terminal; :attr:`port` is the device path to open."""

    def __init__(
        self, controller: EmulatedController | None = None, latency_s: float = 1e-3, drop_after_s: float | None = None
    ) -> None:
        super().__init__(controller, latency_s, drop_after_s)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)

    def _recv(self, timeout_s: float) -> bytes:
        readable, _, _ = select.select([self._master], [], [], timeout_s)
        if not readable:
            return b""
        try:
            return os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def _send(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except (BlockingIOError, OSError):
            pass  # nobody is reading: the bytes are lost, as on a real port

    def _hang_up(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class LoopbackSerial:
    """Host end of an in-process link: the subset of ``serial.Serial`` the driver uses."""

    port = "loopback://xeryon-emulator"

    def __init__(self, timeout: float = 0.05) -> None:
        self.timeout = timeout
        self.is_open = True
        self._connected = True
        self._to_host = bytearray()
        self._to_device = bytearray()
        self._cond = threading.Condition()

    @property
    def in_waiting(self) -> int:
        """Bytes ready to read."""
        return len(self._to_host)

    def write(self, data: bytes) -> int:
        """Send bytes to the controller; raises ``serial.SerialException`` once disconnected."""
        with self._cond:
            if not (self._connected and self.is_open):
                raise serial.SerialException(f"write failed: {self.port} is disconnected")
            self._to_device += data
            self._cond.notify_all()
        return len(data)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes, waiting at most ``timeout`` s for the first one."""
        with self._cond:
            self._cond.wait_for(lambda: self._to_host or not self._connected, timeout=self.timeout)
            if not self._to_host and not self._connected:
                raise serial.SerialException(f"read failed: {self.port} is disconnected")
            data = bytes(self._to_host[:size])
            del self._to_host[:size]
            return data

    def close(self) -> None:
        """Close the host end."""
        self.is_open = False

    def device_recv(self, timeout_s: float) -> bytes:
        """Controller side: bytes the host wrote, waiting at most ``timeout_s``."""
        with self._cond:
            self._cond.wait_for(lambda: self._to_device, timeout=timeout_s)
            data = bytes(self._to_device)
            self._to_device.clear()
            return data

    def device_send(self, data: bytes) -> None:
        """Controller side: bytes for the host."""
        with self._cond:
            self._to_host += data
            self._cond.notify_all()

    def hang_up(self) -> None:
        """Controller side: the cable is gone."""
        with self._cond:
            self._connected = False
            self._cond.notify_all()


class LoopbackEmulator(_EmulatorThread):
    """The emulator in-process; hand :attr:`serial` to the driver instead of a port path."""

    def __init__(
        self, controller: EmulatedController | None = None, latency_s: float = 1e-3, drop_after_s: float | None = None
    ) -> None:
        super().__init__(controller, latency_s, drop_after_s)
        self.serial = LoopbackSerial()

    def _recv(self, timeout_s: float) -> bytes:
        return self.serial.device_recv(timeout_s)

    def _send(self, data: bytes) -> None:
        self.serial.device_send(data)

    def _hang_up(self) -> None:
        self.serial.hang_up()
