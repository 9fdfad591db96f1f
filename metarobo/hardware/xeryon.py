"""Driver for a Xeryon controller driving one XLA stage, over pyserial.

``XeryonStage`` is a context manager: entering opens the port, enables the stage, starts the
EPOS/STAT stream (INFO=1, POLI) and finds the encoder index (INDX) so positions are absolute;
leaving sends STOP whatever happened (normal end, exception, Ctrl-C). Every command goes through
:meth:`XeryonStage.send`, which checks it against :class:`~metarobo.hardware.limits.StageLimits`
*before* writing a byte. Positions are in mm, speeds in mm/s, accelerations in mm/s^2.

A reader thread parses the stream; ``on_sample(sample)`` is called from it for every EPOS and
``on_command(t_s, tag, value)`` from the caller's thread for every command written.
:meth:`XeryonStage.check_health` raises :class:`ConnectionLostError` when the port failed or fell
silent and :class:`StageFaultError` when STAT shows a fault.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import serial

from metarobo.hardware.limits import XLA_5_55_1250, LimitError, StageLimits
from metarobo.hardware.protocol import (
    BAUDRATE,
    FAULTS,
    ProtocolError,
    Status,
    acce_to_accel,
    accel_to_acce,
    counts_to_mm,
    encode,
    mm_to_counts,
    parse_line,
    query,
    read_settings,
    speed_to_sspd,
    sspd_to_speed,
    status_names,
)

__all__ = ["ConnectionLostError", "Sample", "StageError", "StageFaultError", "XeryonStage"]


class StageError(RuntimeError):
    """The stage or its link failed; the message says what, when and what to do."""


class ConnectionLostError(StageError):
    """The serial link failed or went silent."""


class StageFaultError(StageError):
    """STAT reported a fault (thermal, end stop, error limit, safety timeout, position fail...)."""


@dataclass(frozen=True)
class Sample:
    """One streamed reading: host time (s since the driver started), EPOS (counts and mm), STAT."""

    t_s: float
    counts: int
    position_mm: float
    status: Status


class XeryonStage:
    """One XLA stage on a Xeryon controller.

    ``port`` is a device path or pyserial URL (a real port, the emulator's pseudo-terminal) or an
    already open serial-like object (the in-process emulator). ``moving_mass_g`` (g) sets the
    acceleration limit. ``poll_ms`` is the EPOS/STAT streaming period (ms); the link counts as lost
    after ``timeout_s`` (s) without a line. ``settings`` is an optional Xeryon settings file sent
    after enabling.
    """

    def __init__(
        self,
        port: str | Any,
        moving_mass_g: float,
        limits: StageLimits = XLA_5_55_1250,
        poll_ms: int = 5,
        timeout_s: float = 0.5,
        index_timeout_s: float = 10.0,
        settings: str | Path | None = None,
        on_sample: Callable[[Sample], None] | None = None,
        on_command: Callable[[float, str, str], None] | None = None,
    ) -> None:
        self.limits = limits
        self.moving_mass_g = moving_mass_g
        self.accel_limit_mm_s2 = limits.accel_limit_mm_s2(moving_mass_g)
        self.poll_ms = poll_ms
        self.timeout_s = timeout_s
        self.index_timeout_s = index_timeout_s
        self.settings = read_settings(settings, limits.counts_per_mm) if settings else []
        self.on_sample = on_sample
        self.on_command = on_command
        self._port = port
        self.port_name = port if isinstance(port, str) else getattr(port, "port", repr(port))
        self._serial: Any = None
        self._t0 = time.monotonic()
        self._last_rx_s = self._t0
        self._status = Status(0)
        self._latest: Sample | None = None
        self._replies: dict[str, str] = {}
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self._link_error: BaseException | None = None
        self.stop_sent = False

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> XeryonStage:
        try:
            self.open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: object) -> None:
        try:
            self.close()
        except StageError as close_error:
            if exc is None:
                raise
            exc.add_note(str(close_error))

    def now_s(self) -> float:
        """Seconds since the driver was created (the time base of samples and commands)."""
        return time.monotonic() - self._t0

    def connect(self) -> None:
        """Open the serial port (nothing is sent); :meth:`open` does it when not done yet."""
        if self._serial is not None:
            return
        if isinstance(self._port, str):
            try:
                self._serial = serial.serial_for_url(self._port, baudrate=BAUDRATE, timeout=0.02)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise ConnectionLostError(f"cannot open {self._port}: {exc}") from None
        else:
            self._serial = self._port

    def open(self) -> None:
        """Connect, enable, stream EPOS/STAT, send settings, set the acceleration limit and find
        the index (blocks until found or ``index_timeout_s``)."""
        self.connect()
        self._last_rx_s = time.monotonic()
        self._reader = threading.Thread(target=self._read_loop, name="xeryon-reader", daemon=True)
        self._reader.start()
        self.send("ENBL", 1)
        self.send("POLI", self.poll_ms)
        self.send("INFO", 1)
        for tag, value in self.settings:
            self.send(tag, value)
        self.set_acceleration(self.accel_limit_mm_s2)
        self.send("INDX", 0)
        sent_s, deadline = self.now_s(), time.monotonic() + self.index_timeout_s
        while not self._indexed_since(sent_s):
            self.check_health()
            if time.monotonic() > deadline:
                raise StageError(f"encoder index not found within {self.index_timeout_s:g} s on {self.port_name}")
            time.sleep(0.005)

    def _indexed_since(self, t_s: float) -> bool:
        sample = self._latest
        return (
            sample is not None
            and sample.t_s > t_s
            and bool(sample.status & Status.ENCODER_VALID)
            and not sample.status & Status.SEARCHING_INDEX
            and abs(sample.counts) <= 2
        )

    def close(self) -> None:
        """Send STOP (retried if a Ctrl-C interrupts it), stop streaming and close the port.
        Raises :class:`ConnectionLostError` if STOP could not be written."""
        stop_error: BaseException | None = None
        if self._serial is not None:
            for _ in range(3):
                try:
                    self._write("STOP", 0)
                    self.stop_sent = True
                    break
                except KeyboardInterrupt:
                    continue  # a second Ctrl-C must not skip the STOP
                except StageError as exc:
                    stop_error = exc
                    break
            if self.stop_sent:
                try:
                    self._write("INFO", 0)
                except StageError:
                    pass  # streaming stops anyway when the port closes
        self._closing.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
            self._serial = None
        if stop_error is not None:
            raise ConnectionLostError(
                f"could not send STOP to {self.port_name} ({stop_error}); the stage may still be moving: "
                "switch the controller off"
            )

    # -- commands ----------------------------------------------------------------------------
    def validate(self, tag: str, value: int | str) -> None:
        """Raise :class:`LimitError` if writing ``tag=value`` could exceed the stage's limits."""
        cpm, number = self.limits.counts_per_mm, value
        if tag in ("DPOS", "LLIM", "HLIM", "SSPD", "MSPD", "ISPD", "ACCE", "DECE", "SCAN", "INDX"):
            try:
                number = int(value)
            except ValueError:
                raise LimitError(f"{tag} needs an integer, got {value!r}") from None
        if tag in ("DPOS", "LLIM", "HLIM"):
            self.limits.check_position(counts_to_mm(number, cpm))
        elif tag in ("SSPD", "MSPD", "ISPD"):
            self.limits.check_speed(sspd_to_speed(number))
        elif tag in ("ACCE", "DECE"):
            self.limits.check_acceleration(acce_to_accel(number), self.moving_mass_g)
        elif tag in ("SCAN", "INDX") and number not in (-1, 0, 1):
            raise LimitError(f"{tag} takes -1, 0 or 1, got {value}")

    def send(self, tag: str, value: int | str) -> None:
        """Check ``tag=value`` against the limits, then write it (raises before any byte is sent)."""
        self.validate(tag, value)
        self._write(tag, value)

    def _write(self, tag: str, value: int | str) -> None:
        if self._serial is None:
            raise ConnectionLostError(f"{self.port_name} is not open")
        line = encode(tag, value)
        with self._write_lock:
            try:
                self._serial.write(line)
            except (serial.SerialException, OSError) as exc:
                raise ConnectionLostError(
                    f"connection to {self.port_name} lost at t = {self.now_s():.2f} s: writing {tag} failed: {exc}"
                ) from None
        if self.on_command is not None:
            self.on_command(self.now_s(), tag, str(value))

    def query(self, tag: str, timeout_s: float = 0.5) -> str:
        """Ask the controller for ``tag``; return its answer (raises on timeout)."""
        with self._cond:
            self._replies.pop(tag, None)
        with self._write_lock:
            try:
                self._serial.write(query(tag))
            except (serial.SerialException, OSError) as exc:
                raise ConnectionLostError(
                    f"connection to {self.port_name} lost at t = {self.now_s():.2f} s: writing {tag}=? failed: {exc}"
                ) from None
        with self._cond:
            if not self._cond.wait_for(lambda: tag in self._replies or self._link_error, timeout=timeout_s):
                raise ConnectionLostError(
                    f"connection to {self.port_name} lost: no answer to {tag}=? within {timeout_s:g} s"
                )
            self.check_health()
            return self._replies[tag]

    def move_to(self, position_mm: float) -> None:
        """Target ``position_mm`` (mm from the index); moves at the current speed setting."""
        self.send("DPOS", mm_to_counts(position_mm, self.limits.counts_per_mm))

    def set_speed(self, speed_mm_s: float) -> None:
        """Speed for DPOS moves and SCAN (mm/s)."""
        self.send("SSPD", speed_to_sspd(speed_mm_s))

    def set_acceleration(self, accel_mm_s2: float) -> None:
        """Acceleration and deceleration (mm/s^2)."""
        self.send("ACCE", accel_to_acce(accel_mm_s2))
        self.send("DECE", accel_to_acce(accel_mm_s2))

    def scan(self, direction: int) -> None:
        """Move continuously at the speed setting: +1, -1, or 0 to stop scanning."""
        self.send("SCAN", direction)

    def stop(self) -> None:
        """Stop moving."""
        self._write("STOP", 0)

    # -- state -------------------------------------------------------------------------------
    @property
    def status(self) -> Status:
        """Latest STAT bits."""
        return self._status

    @property
    def latest(self) -> Sample | None:
        """Latest streamed sample (None before the first)."""
        return self._latest

    def check_health(self) -> None:
        """Raise if the link failed or is silent for ``timeout_s``, or if STAT shows a fault."""
        if self._link_error is not None:
            raise ConnectionLostError(
                f"connection to {self.port_name} lost at t = {self.now_s():.2f} s: {self._link_error}"
            )
        silent_s = time.monotonic() - self._last_rx_s
        if silent_s > self.timeout_s:
            raise ConnectionLostError(
                f"connection to {self.port_name} lost: nothing received for {silent_s:.2f} s "
                f"(t = {self.now_s():.2f} s); check the cable and the controller's power"
            )
        faults = self._status & FAULTS
        if faults:
            names = ", ".join(status_names(faults))
            raise StageFaultError(
                f"stage fault at t = {self.now_s():.2f} s: {names} (STAT={int(self._status)}); "
                "fix the cause, then re-enable (ENBL=1) or power-cycle the controller"
            )

    def _read_loop(self) -> None:
        buffer = b""
        while not self._closing.is_set():
            try:
                chunk = self._serial.read(max(1, getattr(self._serial, "in_waiting", 0)))
            except (serial.SerialException, OSError) as exc:
                if not self._closing.is_set():
                    with self._cond:
                        self._link_error = exc
                        self._cond.notify_all()
                return
            if not chunk:
                continue
            self._last_rx_s = time.monotonic()
            buffer += chunk
            *lines, buffer = buffer.split(b"\n")
            for line in lines:
                self._dispatch(line)

    def _dispatch(self, line: bytes) -> None:
        try:
            tag, value = parse_line(line)
        except ProtocolError:
            print(f"xeryon: ignoring malformed line {line!r}", file=sys.stderr)
            return
        if tag == "STAT" and value.isdigit():
            self._status = Status(int(value))
        elif tag == "EPOS" and value.lstrip("-").isdigit():
            counts = int(value)
            self._latest = Sample(self.now_s(), counts, counts_to_mm(counts, self.limits.counts_per_mm), self._status)
            if self.on_sample is not None:
                self.on_sample(self._latest)
        with self._cond:
            self._replies[tag] = value
            self._cond.notify_all()
