"""The ``metarobo`` command: a thin layer over the library. Each verb lives in
``metarobo/commands/<verb>.py`` with a ``register(subparsers)`` function; modules there are found
automatically."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType


def command_modules() -> list[str]:
    """Every module in :mod:`metarobo.commands` is a verb (sorted, so ``--help`` is stable)."""
    from metarobo import commands

    return sorted(f"metarobo.commands.{m.name}" for m in pkgutil.iter_modules(commands.__path__) if not m.name.startswith("_"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="metarobo", description="metarobo: dynamic path-generating metamaterials and the robots built from them")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in command_modules():
        importlib.import_module(name).register(sub)
    return parser


@contextmanager
def _noting_ctrl_c() -> Iterator[threading.Event]:
    """An event set when Ctrl-C (SIGINT) arrives while the block runs; the KeyboardInterrupt is
    raised as usual. Code that turns the KeyboardInterrupt into another error (NLopt's callbacks
    do) then still ends as an interrupt. Nothing changes where Ctrl-C is not Python's default
    (ignored, or another handler) or off the main thread."""
    seen = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        seen.set()
        signal.default_int_handler(signum, frame)

    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield seen
        return
    signal.signal(signal.SIGINT, handler)
    try:
        yield seen
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


#: options that name what a verb writes, not what it reads
OUTPUT_OPTIONS = ("out", "log", "publish")


def input_paths(args: argparse.Namespace) -> list[Path]:
    """Every existing file or folder named on the command line, outside :data:`OUTPUT_OPTIONS`:
    the verb's inputs (config, checkpoint, design, data folders)."""
    values = [v for k, v in vars(args).items() if k not in OUTPUT_OPTIONS]
    named = [x for v in values for x in (v if isinstance(v, list) else [v]) if isinstance(x, str)]
    return [Path(x) for x in named if Path(x).exists()]


def _interrupted(command: str) -> int:
    """Report a Ctrl-C in one line; the exit code of a SIGINT."""
    print(f"metarobo {command}: interrupted (Ctrl-C)", file=sys.stderr)
    return 130


def main(argv: list[str] | None = None) -> int:
    """Run one verb; user errors and Ctrl-C end in one line on stderr and a nonzero exit code. The
    verb runs inside :func:`metarobo.outputs.guarded_outputs` with its :func:`input_paths`: its
    output folder may not hold them, and a folder it made but wrote no result into is removed again."""
    from metarobo.outputs import guarded_outputs

    parser = build_parser()
    args = parser.parse_args(argv)
    with _noting_ctrl_c() as ctrl_c:
        try:
            with guarded_outputs(input_paths(args)):
                return int(args.func(args) or 0)
        except KeyboardInterrupt:
            return _interrupted(args.command)
        except BrokenPipeError:  # output piped into `head` and the like: stop quietly
            sys.stderr.close()
            return 0
        except Exception as exc:  # user-facing errors: one clear line, no traceback unless asked
            from metarobo.errors import UserError

            if ctrl_c.is_set():  # the KeyboardInterrupt became another error on its way up
                return _interrupted(args.command)
            if isinstance(exc, UserError) and not getattr(args, "traceback", False):
                print(f"metarobo {args.command}: error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line, whatever the message holds
                return 2
            raise


if __name__ == "__main__":
    sys.exit(main())
