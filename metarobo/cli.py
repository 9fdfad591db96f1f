"""The ``metarobo`` command: a thin layer over the library. Each verb lives in
``metarobo/commands/<verb>.py`` with a ``register(subparsers)`` function; modules there are found
automatically."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys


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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: stop quietly
        sys.stderr.close()
        return 0
    except Exception as exc:  # user-facing errors: one clear line, no traceback unless asked
        from metarobo.errors import UserError

        if isinstance(exc, UserError) and not getattr(args, "traceback", False):
            print(f"metarobo {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
