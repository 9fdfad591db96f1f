"""The Xeryon controller's serial ASCII protocol (XD-C / XD-M / XD-OEM boards).

USB virtual COM port at 115200 baud. Every message is one line ``TAG=VALUE\\n``; a query is
``TAG=?\\n`` and the controller answers ``TAG=VALUE``. Multi-axis boards prefix an axis letter
(``X:DPOS=800``); a single-axis board, like ours, takes none. Units on the wire:

========  =================================================  ===========================
tag       meaning                                            unit
========  =================================================  ===========================
DPOS      desired (target) position                          encoder counts
EPOS      measured encoder position                          encoder counts
SSPD      speed setting for DPOS moves and SCAN              um/s (linear stages)
ACCE/DECE acceleration / deceleration setting                unitless, 0..65500
SCAN      continuous motion at SSPD: 1, -1, or 0 to stop     -
INDX      search the encoder index (0: default direction)    -
STOP      stop moving (value ignored)                        -
ZERO      force the piezo output to zero (value ignored)     -
ENBL      re-enable after a fault                            -
INFO/POLI stream EPOS/STAT when INFO=1, every POLI ms        ms
STAT      status bits, see :class:`Status`                   -
LLIM/HLIM low / high software limit                          encoder counts
========  =================================================  ===========================

The 1250 nm encoder gives 800 counts per mm. ACCE/DECE are unitless on the controller; this
package maps full scale (65500) to the stage's rated 840 m/s^2, linearly (an assumption of ours,
used consistently by the driver and the emulator).
"""

from __future__ import annotations

from enum import IntFlag
from pathlib import Path

from metarobo.errors import ConfigError
from metarobo.hardware.limits import XLA_5_55_1250

__all__ = [
    "BAUDRATE",
    "FAULTS",
    "ProtocolError",
    "Status",
    "acce_to_accel",
    "accel_to_acce",
    "counts_to_mm",
    "encode",
    "mm_to_counts",
    "parse_line",
    "query",
    "read_settings",
    "speed_to_sspd",
    "sspd_to_speed",
    "status_names",
]

BAUDRATE = 115200
ACCE_FULL_SCALE = 65500
#: full scale of ACCE: the stage's rated acceleration (mm/s^2)
ACCE_FULL_SCALE_MM_S2 = 1e3 * XLA_5_55_1250.max_accel_m_s2


class ProtocolError(ValueError):
    """A line that is not ``TAG=VALUE``."""


class Status(IntFlag):
    """STAT bits, as the Xeryon controllers number them (bit 0 first)."""

    AMPLIFIERS_ENABLED = 1 << 0
    END_STOP = 1 << 1
    THERMAL_PROTECTION_1 = 1 << 2
    THERMAL_PROTECTION_2 = 1 << 3
    FORCE_ZERO = 1 << 4
    MOTOR_ON = 1 << 5
    CLOSED_LOOP = 1 << 6
    ENCODER_AT_INDEX = 1 << 7
    ENCODER_VALID = 1 << 8  # the index was found: positions are absolute
    SEARCHING_INDEX = 1 << 9
    POSITION_REACHED = 1 << 10
    ERROR_COMPENSATION = 1 << 11
    ENCODER_ERROR = 1 << 12
    SCANNING = 1 << 13
    LEFT_END_STOP = 1 << 14
    RIGHT_END_STOP = 1 << 15
    ERROR_LIMIT = 1 << 16  # following error above ELIM: motor disabled until ENBL=1
    SEARCHING_OPTIMAL_FREQUENCY = 1 << 17
    SAFETY_TIMEOUT = 1 << 18  # TOU2: kept oscillating around the target; ENBL=1 needed
    ETHERCAT_ACKNOWLEDGE = 1 << 19
    EMERGENCY_STOP = 1 << 20
    POSITION_FAIL = 1 << 21  # TOU3: target not reached in time


#: status bits that end a run
FAULTS = (
    Status.END_STOP
    | Status.THERMAL_PROTECTION_1
    | Status.THERMAL_PROTECTION_2
    | Status.ENCODER_ERROR
    | Status.LEFT_END_STOP
    | Status.RIGHT_END_STOP
    | Status.ERROR_LIMIT
    | Status.SAFETY_TIMEOUT
    | Status.EMERGENCY_STOP
    | Status.POSITION_FAIL
)


def status_names(status: Status) -> list[str]:
    """Names of the bits set in ``status``, lowest bit first."""
    return [flag.name for flag in Status if flag in status]


def encode(tag: str, value: int | str) -> bytes:
    """The line that sets ``tag`` to ``value``."""
    return f"{tag}={value}\n".encode("ascii")


def query(tag: str) -> bytes:
    """The line that asks the controller for ``tag``."""
    return f"{tag}=?\n".encode("ascii")


def parse_line(line: bytes | str) -> tuple[str, str]:
    """Split a received line into (tag, value), dropping an axis prefix and line ending."""
    text = line.decode("ascii", errors="replace") if isinstance(line, bytes) else line
    text = text.strip()
    if ":" in text.split("=", 1)[0]:
        text = text.split(":", 1)[1]
    tag, sep, value = text.partition("=")
    if not sep or not tag.isalnum():
        raise ProtocolError(f"not a TAG=VALUE line: {text!r}")
    return tag, value


def mm_to_counts(position_mm: float, counts_per_mm: float) -> int:
    """Position in mm -> nearest encoder count."""
    return int(round(position_mm * counts_per_mm))


def counts_to_mm(counts: int, counts_per_mm: float) -> float:
    """Encoder counts -> position in mm."""
    return counts / counts_per_mm


def speed_to_sspd(speed_mm_s: float) -> int:
    """Speed in mm/s -> SSPD value (um/s)."""
    return int(round(speed_mm_s * 1e3))


def sspd_to_speed(sspd: int) -> float:
    """SSPD value (um/s) -> speed in mm/s."""
    return sspd / 1e3


def accel_to_acce(accel_mm_s2: float) -> int:
    """Acceleration in mm/s^2 -> ACCE/DECE value (rounded down so the limit is never exceeded)."""
    return min(ACCE_FULL_SCALE, int(accel_mm_s2 / ACCE_FULL_SCALE_MM_S2 * ACCE_FULL_SCALE))


def acce_to_accel(acce: int) -> float:
    """ACCE/DECE value -> acceleration in mm/s^2."""
    return acce / ACCE_FULL_SCALE * ACCE_FULL_SCALE_MM_S2


def read_settings(path: str | Path, counts_per_mm: float) -> list[tuple[str, str]]:
    """Read a Xeryon settings file (``TAG=VALUE`` lines, ``%`` comments, optional ``X:`` axis
    prefix) into (tag, wire value) pairs. As in Xeryon's files, SSPD/MSPD/ISPD are written in
    mm/s and LLIM/HLIM in mm; they are converted to um/s and encoder counts."""
    settings = []
    for number, raw in enumerate(Path(path).read_text().splitlines(), start=1):
        text = raw.split("%", 1)[0].replace(" ", "")
        if not text:
            continue
        try:
            tag, value = parse_line(text)
            if tag in ("SSPD", "MSPD", "ISPD"):
                value = str(speed_to_sspd(float(value)))
            elif tag in ("LLIM", "HLIM"):
                value = str(mm_to_counts(float(value), counts_per_mm))
        except ValueError as exc:
            raise ConfigError(f"{path}:{number}: {exc}") from None
        settings.append((tag, value))
    return settings
