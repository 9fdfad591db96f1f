"""``metarobo log inspect FILE``: summarise an MCAP run log; ``metarobo log compare FILE``: the
sim-to-real check of a ``replay-policy`` log."""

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
    compare = sub.add_parser(
        "compare", help="re-simulate a replay-policy log with its measured stroke",
        description="Re-simulate the walker (full floor model, the rollout's seed and actions) with the log's measured stroke and "
        "on the stage model (actuator stage); print the velocities beside the policy's simulated one and the best constant (f, A) "
        "schedule's, evaluated the same way (the stage model's stroke) and on the ideal actuator.",
    )
    compare.add_argument("file", help="MCAP log written by metarobo replay-policy")
    compare.add_argument("--grid", type=int, default=7, help="constant-action sweep points per action axis (default %(default)s)")
    compare.add_argument("--json", action="store_true", help="print the result as JSON")
    compare.add_argument("--quiet", action="store_true", help="no progress bar")
    compare.set_defaults(func=run_compare)


def run_inspect(args: argparse.Namespace) -> int:
    """Print the summary of ``args.file``."""
    summary = summarize(args.file)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def run_compare(args: argparse.Namespace) -> int:
    """Print the comparison table (or JSON) of ``args.file``."""
    from metarobo.errors import ConfigError
    from training.policy import compare_replay, format_replay_comparison

    if args.grid < 2:
        raise ConfigError(f"--grid must be at least 2, got {args.grid}")
    result = compare_replay(args.file, args.grid, progress=not args.quiet)
    print(json.dumps(result, indent=2) if args.json else format_replay_comparison(result))
    return 0
