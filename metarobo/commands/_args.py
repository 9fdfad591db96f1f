"""Argument helpers shared by verbs (a module whose name starts with ``_`` is not a verb)."""

from __future__ import annotations

import argparse

from metarobo.cluster import CLUSTER_HELP, ClusterSpec, parse_cluster
from metarobo.errors import ClusterError, ConfigError
from metarobo.outputs import FORCE_HELP


def verb_with_out(sub: argparse._SubParsersAction, name: str, summary: str, description: str, input_name: str, input_help: str) -> argparse.ArgumentParser:
    """A verb with one input, ``--out DIR`` and ``--force``."""
    p = sub.add_parser(name, help=summary, description=description)
    p.add_argument(input_name, help=input_help)
    p.add_argument("--out", required=True, help="output folder (refused if not empty, unless --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    return p


def _cluster(spec: str) -> ClusterSpec:
    try:
        return parse_cluster(spec)
    except (ConfigError, ClusterError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_cluster_argument(p: argparse.ArgumentParser, default: str = "this process alone") -> None:
    """``--cluster local:N | auto | ray://HOST:PORT`` (:mod:`metarobo.cluster`), checked as the
    arguments are parsed: a bad value or a missing Ray is one line before any work; ``default``
    says what runs without it."""
    p.add_argument("--cluster", type=_cluster, default=None, metavar="local:N|auto|ray://HOST:PORT", help=f"{CLUSTER_HELP}; default: {default}")
