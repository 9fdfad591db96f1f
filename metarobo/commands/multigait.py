"""``metarobo multigait CONFIG --out DIR``: the two multi-gait searches (simulator-only MMA and
surrogate-assisted) from the same start, with simulator-verified costs, wall times, a table and
the f-A map of both gaits (see docs/surrogate.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from metarobo.commands._args import add_cluster_argument
from metarobo.outputs import FORCE_HELP

#: the two searches (as metarobo.multigait_report.SEARCHES; kept here so --help needs no torch import)
SEARCHES = ("simulator_only", "surrogate_assisted")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("multigait", help="multi-gait search: simulator-only MMA vs surrogate-assisted, simulator-verified",
                       description="Run both searches of a multi-gait config (or one with --only); a search already finished in DIR is kept.")
    p.add_argument("config", help="multi-gait config, e.g. experiments/multigait.yaml")
    p.add_argument("--out", required=True, help="output folder: result.json, result.md, fa_map.png, paths.png, one subfolder per search")
    p.add_argument("--only", choices=SEARCHES, default=None, help="run just this search (the other, if present in DIR, is reported too)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--map-n", type=int, default=9, help="frequencies on the f-A map (default %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_cluster_argument(p)  # each simulator verification batch: one task per design
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from metarobo.cluster import ambient
    from metarobo.multigait_report import run_study

    with ambient(args.cluster):  # the verification batches run on the cluster (one session for the whole study)
        run_study(args.config, args.out, args.only, args.force, args.map_n, progress=not args.quiet)
    print((Path(args.out) / "result.md").read_text())
    return 0
