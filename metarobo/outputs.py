"""Output folders and result files: nothing a user produced is silently overwritten."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["OutputExistsError", "prepare_out_dir", "to_jsonable", "write_json"]


class OutputExistsError(FileExistsError):
    """The output folder exists and holds files; pass ``force=True`` (``--force``) to replace it."""


def prepare_out_dir(path: str | Path, force: bool = False) -> Path:
    """Create ``path`` for a run's outputs. An existing non-empty folder is refused unless
    ``force``, in which case it is emptied first."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a folder")
    if out.exists() and any(out.iterdir()):
        if not force:
            raise OutputExistsError(f"output folder {out} already exists and is not empty; use --force to overwrite it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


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
