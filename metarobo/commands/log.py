"""``metarobo log inspect FILE``: summarise an MCAP run log."""

from __future__ import annotations

import argparse
import json

from metarobo.hardware.mcaplog import format_summary, summarize


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``log`` verb and its ``inspect`` sub-verb."""
    p = subparsers.add_parser("log", help="work with MCAP run logs", description="Work with MCAP run logs.")
    sub = p.add_subparsers(dest="log_command", metavar="SUBCOMMAND")
    sub.required = True
    inspect = sub.add_parser(
        "inspect", help="summarise a log", description="Summarise a log (finished or not): channels, duration, "
        "position ranges, tracking error, schedule events, metadata."
    )
    inspect.add_argument("file", help="MCAP log")
    inspect.add_argument("--json", action="store_true", help="print the summary as JSON")
    inspect.set_defaults(func=run_inspect)


def run_inspect(args: argparse.Namespace) -> int:
    """Print the summary of ``args.file``."""
    summary = summarize(args.file)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0
