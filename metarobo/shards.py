"""Per-task result files of a study, so a stopped driver or a killed worker loses at most the tasks
in flight and ``--resume`` runs only the rest (docs/cluster.md).

A study's output folder holds ``tasks/manifest.json`` (what defines the study: the parameters and
a hash of its input files) and one ``tasks/task-<k>.npz`` per finished task, written atomically
(a temporary file renamed into place) by this process as each task returns, whether it ran here or
on a Ray cluster. The study's own files are then made from the task files alone, so a resumed run
writes what an uninterrupted one writes, and a run on a cluster what one in this process writes.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

from metarobo.cluster import ClusterSpec, session
from metarobo.errors import ConfigError
from metarobo.outputs import OutputExistsError, prepare_out_dir, to_jsonable, write_json

__all__ = ["TASKS", "TaskFiles", "file_digest", "run_tasks", "write_npz"]

S = TypeVar("S")
T = TypeVar("T")
Arrays = dict[str, np.ndarray]

#: the folder of a study's task files, and its manifest
TASKS = "tasks"
MANIFEST = "manifest.json"


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` of ``arrays`` into ``path`` atomically: a temporary file beside it, synced,
    then renamed, so a crash leaves the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]  # numpy's stub wants one array type for every keyword
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)


def file_digest(paths: Sequence[Path]) -> str:
    """SHA-256 (hex) of the bytes of ``paths``, in order (a missing file counts as empty)."""
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode() + b"\0" + (p.read_bytes() if p.is_file() else b"") + b"\0")
    return h.hexdigest()


class TaskFiles:
    """The task files of one study in ``out/tasks``, for the study ``identity`` (a JSON-able
    mapping of everything its numbers depend on: parameters, input hashes).

    :meth:`open` makes or reopens the folder; :func:`run_tasks` fills it."""

    def __init__(self, out: Path, identity: dict) -> None:
        self.out = out
        self.folder = out / TASKS
        self.identity = to_jsonable(identity)
        self.digest = hashlib.sha256(json.dumps(self.identity, sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def open(cls, out: str | Path, identity: dict, resume: bool = False, force: bool = False) -> TaskFiles:
        """The task files of the study ``identity`` in the folder ``out``.

        Without ``resume``, ``out`` is made by :func:`~metarobo.outputs.prepare_out_dir` (a
        non-empty folder refused, or with ``force`` moved aside: nothing else is touched). With
        ``resume``, a folder holding task files of the same study is reopened as it is (files
        that are not its task files are left alone), one of another study is refused in one line
        naming the first difference, one holding other files but no task files is refused, and a
        missing or empty folder starts afresh. The manifest is written with the first task file,
        so a run that fails before any task returned leaves no study behind."""
        out = Path(out)
        files = cls(out, identity)
        if resume and files.manifest.exists():
            files._check()
            return files
        if not (resume or force) and files.manifest.exists():
            raise OutputExistsError(f"{out} holds the task files of an earlier run: --resume continues it (with the same options),"
                                    " --force moves it aside")
        if resume and out.is_dir():
            if any(p.is_file() for p in out.rglob("*")):
                raise ConfigError(f"--resume: {out} holds no task files of an earlier run ({TASKS}/{MANIFEST} is missing);"
                                  " use --force to move it aside and start afresh")
        else:
            prepare_out_dir(out, force=force)
        files.folder.mkdir(exist_ok=True)
        return files

    @property
    def manifest(self) -> Path:
        """``tasks/manifest.json``: the study's identity and digest."""
        return self.folder / MANIFEST

    def _check(self) -> None:
        try:
            found = json.loads(self.manifest.read_text())["identity"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            found = exc
        if not isinstance(found, dict):
            raise ConfigError(f"--resume: {self.manifest} is unreadable ({type(found).__name__}); use --force to move {self.out} aside") from None
        for key in sorted(set(found) | set(self.identity)):
            if found.get(key) != self.identity.get(key):
                raise ConfigError(f"--resume: {self.out} was begun with {key} = {_short(found.get(key))}, this run has {_short(self.identity.get(key))};"
                                  " rerun with the same options and inputs, or use --force to move it aside")

    def path(self, k: int) -> Path:
        """The file of task ``k``."""
        return self.folder / f"task-{k:05d}.npz"

    def write(self, k: int, arrays: Arrays) -> None:
        """Write task ``k``'s ``arrays`` (atomically), tagged with the study's digest and ``k``
        (the manifest first, with the first task)."""
        if not self.manifest.exists():
            write_json(self.manifest, {"identity": self.identity, "digest": self.digest})
        write_npz(self.path(k), {**arrays, "study_digest": np.array(self.digest), "task_index": np.array(k)})

    def load(self, k: int) -> Arrays:
        """Task ``k``'s arrays; a file that is unreadable, of another study or of another task is
        refused in one line (delete it and resume to run that task again)."""
        path = self.path(k)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {key: z[key] for key in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise ConfigError(f"corrupt task file {path} ({type(exc).__name__}); delete it and rerun with --resume to run that task again") from None
        if str(data.pop("study_digest", "")) != self.digest or int(data.pop("task_index", -1)) != k:
            raise ConfigError(f"task file {path} belongs to another study or task; delete it and rerun with --resume")
        return data


def _short(value: object) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def run_tasks(files: TaskFiles | None, cluster: ClusterSpec | None, fn: Callable[[S, T], Arrays], shared: S, items: Sequence[T],
              progress: bool = False, desc: str = "tasks") -> list[Arrays]:
    """``[fn(shared, item) for item in items]`` as tasks run by :func:`metarobo.cluster.session`
    ``(cluster)``; with ``files``, the tasks whose file is there are read instead of run, and each
    task's result is written there as it returns. ``progress`` shows a bar over the tasks."""
    from tqdm import tqdm

    results: dict[int, Arrays] = {}
    if files is not None:
        results = {k: files.load(k) for k in range(len(items)) if files.path(k).exists()}
    todo = [k for k in range(len(items)) if k not in results]
    with tqdm(total=len(items), initial=len(results), desc=desc, unit="task", disable=not progress, dynamic_ncols=True) as bar:
        if todo:
            with session(cluster) as runner:
                for j, arrays in runner.map(fn, shared, [items[k] for k in todo]):
                    if files is not None:
                        files.write(todo[j], arrays)
                    results[todo[j]] = arrays
                    bar.update(1)
    return [results[k] for k in range(len(items))]
