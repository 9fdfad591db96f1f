"""Output folders and result files: nothing a user produced is silently overwritten or deleted.

:func:`prepare_out_dir` is the one place every verb makes its output folder. It refuses a folder
that is, or contains, the working directory, the home directory, a git repository or (inside
:func:`guarded_outputs`, where the CLI runs every verb) one of the verb's inputs; it refuses an
existing non-empty folder unless ``force``, and then moves the old folder aside
(``DIR.old-<timestamp>``) instead of deleting anything. When the verb fails before it wrote a
result, :func:`guarded_outputs` removes the folder made in that call again and puts back the folder
``force`` moved aside for it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FORCE_HELP", "OutputExistsError", "OutputRefusedError", "guarded_outputs", "prepare_out_dir", "to_jsonable", "write_json"]

#: help of every verb's --force
FORCE_HELP = "move a non-empty output folder aside (to DIR.old-<timestamp>) and write a fresh one"
#: name stem of the config copy a verb writes first (``config.yaml``, ``config.toml``); it is no result
CONFIG_COPY_STEM = "config"


class OutputExistsError(FileExistsError):
    """The output folder exists and holds files; pass ``force=True`` (``--force``) to move it aside."""


class OutputRefusedError(OutputExistsError):
    """The output folder is, or contains, something the verb did not write: one of its inputs,
    the working directory, the home directory or a git repository."""


@dataclass
class _Guard:
    """The verb running inside :func:`guarded_outputs`: its inputs, and the folders
    :func:`prepare_out_dir` made for it, each with the old folder ``force`` moved aside (or None)."""

    inputs: list[Path]
    made: list[tuple[Path, Path | None]] = field(default_factory=list)


_guard: _Guard | None = None


def _refuse_unsafe(out: Path, inputs: Iterable[Path]) -> None:
    """Raise :class:`OutputRefusedError` if ``out`` is or contains one of ``inputs``, the working or
    home directory, or is a git repository (a folder holding ``.git``)."""
    target = out.resolve()
    protected = [(p.resolve(), f"the input {p}") for p in inputs]
    protected += [(Path.cwd().resolve(), "the current working directory"), (Path.home().resolve(), "the home directory")]
    for path, what in protected:
        if path == target or target in path.parents:
            verb = "is" if path == target else "contains"
            raise OutputRefusedError(f"output folder {out} {verb} {what}; choose a new folder for the outputs")
    if (target / ".git").exists():
        raise OutputRefusedError(f"output folder {out} is a git repository; choose a new folder for the outputs")


def _refuse_nested_repository(out: Path) -> None:
    """Raise :class:`OutputRefusedError` if a folder below ``out`` is a git repository."""
    for root, dirs, files in os.walk(out):
        if ".git" in dirs or ".git" in files:
            raise OutputRefusedError(f"output folder {out} contains the git repository {root}; choose a new folder for the outputs")


def _aside_name(out: Path) -> Path:
    """A free name ``DIR.old-YYYYmmdd-HHMMSS`` (``-2``, ``-3``, ... appended if taken) beside ``out``."""
    stem = f"{out.name}.old-{time.strftime('%Y%m%d-%H%M%S')}"
    old, k = out.with_name(stem), 1
    while old.exists():
        k += 1
        old = out.with_name(f"{stem}-{k}")
    return old


def prepare_out_dir(path: str | Path, force: bool = False) -> Path:
    """Create the folder ``path`` for a verb's outputs and return it.

    Refused with :class:`OutputRefusedError` when it is, or contains, the working directory, the
    home directory, a git repository or, inside :func:`guarded_outputs`, one of the verb's inputs.
    An existing non-empty folder is refused with :class:`OutputExistsError` unless ``force``; then
    it is renamed to ``PATH.old-<timestamp>`` (nothing is deleted, one line on stderr says where)
    and a fresh folder is made."""
    out = Path(path)
    _refuse_unsafe(out, _guard.inputs if _guard else ())
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a folder")
    old = None
    if out.exists() and any(out.iterdir()):
        if not force:
            raise OutputExistsError(f"output folder {out} already exists and is not empty; use --force to move it aside")
        _refuse_nested_repository(out)
        old = _aside_name(out)
        out.rename(old)
        print(f"--force: moved the old {out} to {old}", file=sys.stderr)
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    if made and _guard is not None:
        _guard.made.append((out, old))
    return out


def _holds_result(folder: Path) -> bool:
    """Whether ``folder`` holds a result: a non-empty file other than the config copy at its top."""
    return any(f.is_file() and f.stat().st_size > 0 and not (f.parent == folder and f.stem == CONFIG_COPY_STEM) for f in folder.rglob("*"))


@contextmanager
def guarded_outputs(inputs: Iterable[str | Path] = ()) -> Iterator[None]:
    """Run a verb whose inputs (config, checkpoint, data folders) are ``inputs``:
    :func:`prepare_out_dir` refuses an output folder that is or contains one of them, and when the
    block raises (any error, Ctrl-C included) every folder it made in the block that holds no
    result yet (only the config copy and empty files) is removed again and the old folder
    ``force`` moved aside for it is put back, so the rerun finds what was there before. Folders
    that hold a result are kept."""
    global _guard
    outer, guard = _guard, _Guard([Path(p) for p in inputs])
    _guard = guard
    try:
        yield
    except BaseException:
        for out, old in reversed(guard.made):
            if out.is_dir() and not _holds_result(out):
                shutil.rmtree(out)
                if old is not None:
                    old.rename(out)
        raise
    finally:
        _guard = outer


def to_jsonable(value: Any) -> Any:
    """Convert tensors/arrays/numpy scalars to plain JSON values (non-finite floats become null)."""
    try:
        import torch

        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(value, np.ndarray):
        return [to_jsonable(v) for v in value.tolist()] if value.ndim else to_jsonable(value.item())
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as indented JSON (atomically: a crash never leaves half a file)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(data), indent=2, sort_keys=False) + "\n")
    tmp.replace(path)
