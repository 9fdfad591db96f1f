"""Argument helpers shared by verbs (a module whose name starts with ``_`` is not a verb)."""

from __future__ import annotations

import argparse

from metarobo.outputs import FORCE_HELP


def verb_with_out(sub: argparse._SubParsersAction, name: str, summary: str, description: str, input_name: str, input_help: str) -> argparse.ArgumentParser:
    """A verb with one input, ``--out DIR`` and ``--force``."""
    p = sub.add_parser(name, help=summary, description=description)
    p.add_argument(input_name, help=input_help)
    p.add_argument("--out", required=True, help="output folder (refused if not empty, unless --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    return p
