"""``metarobo replay SCHEDULE --port PORT --log run.mcap``: drive the stage along a schedule."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from metarobo.errors import ConfigError
from metarobo.hardware.emulator import EmulatedController, LoopbackEmulator
from metarobo.hardware.mcaplog import format_summary
from metarobo.hardware.replay import Schedule, load_schedule, run_replay
from metarobo.hardware.xeryon import StageError

#: what --force means for a verb that writes an MCAP log (it replaces only an old MCAP log)
LOG_FORCE_HELP = "overwrite an existing --log file (only an MCAP log)"


def add_stage_arguments(p: argparse.ArgumentParser) -> None:
    """The options every verb that drives the stage shares: ``--port``, ``--dry-run``, ``--log``, ``--force``."""
    p.add_argument("--port", help="serial device of the controller (e.g. /dev/ttyACM0, COM3, or a pty)")
    p.add_argument("--dry-run", action="store_true", help="replay on the in-process emulated controller")
    p.add_argument("--log", required=True, help="MCAP log to write (refused if it exists, unless --force)")
    p.add_argument("--force", action="store_true", help=LOG_FORCE_HELP)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``replay`` verb."""
    p = subparsers.add_parser(
        "replay",
        help="replay an actuation schedule on the Xeryon stage (or the emulator with --dry-run)",
        description="Replay a schedule YAML (segments of frequency_hz, amplitude_mm, duration_s, waveform, "
        "plus moving_mass_g) on the stage. The schedule is checked against the stage's limits before the "
        "port is opened; the stage is sent STOP on every exit.",
    )
    p.add_argument("schedule", help="schedule YAML file")
    add_stage_arguments(p)
    p.add_argument("--stream", action="store_true", help="stream DPOS setpoints for triangle waves too")
    p.add_argument("--rate", type=float, default=200.0, help="control/streaming rate in Hz (default 200)")
    p.add_argument("--settings", help="Xeryon settings file to send after enabling the stage")
    p.add_argument("--latency-ms", type=float, default=1.0, help="emulator one-way latency with --dry-run (ms)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate, replay, print the log summary. Exit 1 when the stage or its link failed."""
    schedule, config = load_schedule(args.schedule)
    if not args.dry_run and not args.port:
        raise ConfigError("give --port PORT (the controller's serial device), or --dry-run for the emulator")
    if not args.rate > 0:
        raise ConfigError(f"--rate must be > 0 Hz, got {args.rate}")
    options = {"schedule": config, "rate_hz": args.rate, "stream": args.stream, "dry_run": args.dry_run}
    summary = replay_reporting(args, schedule, options, rate_hz=args.rate, stream=args.stream)
    if summary is None:
        return 1
    print(format_summary(summary))
    return 0


def replay_reporting(args: argparse.Namespace, schedule: Schedule, options: dict[str, Any], **replay: Any) -> dict[str, Any] | None:
    """:func:`run_replay` of ``schedule`` on ``args.port`` or, with ``args.dry_run``, on the
    in-process emulator (``args.latency_ms`` one-way); ``replay`` are run_replay's further keyword
    arguments. Returns the log's summary, or None after printing the stage error in one line."""
    try:
        if args.dry_run:
            controller = EmulatedController(moving_mass_g=schedule.moving_mass_g)
            with LoopbackEmulator(controller, latency_s=args.latency_ms * 1e-3) as emulator:
                return run_replay(schedule, emulator.serial, args.log, args.force, settings=args.settings, config=options, **replay)
        options["port"] = args.port
        return run_replay(schedule, args.port, args.log, args.force, settings=args.settings, config=options, **replay)
    except StageError as exc:
        notes = "".join(f"; {note}" for note in getattr(exc, "__notes__", []))
        where = f" (log: {args.log})" if Path(args.log).exists() else ""
        print(f"metarobo {args.command}: stage error: {exc}{notes}{where}", file=sys.stderr)
        return None
