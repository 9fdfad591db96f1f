"""Independent tasks on a Ray cluster, or in this process (docs/cluster.md).

The studies, datasets and scans cut their work into tasks that each run one batched simulation.
:func:`session` runs such tasks: without a cluster (``spec`` None) one after the other in this
process, exactly as before; with one (``--cluster local:N | auto | ray://HOST:PORT``) as Ray tasks
(``ray.remote``), whose results come back as they finish (``ray.wait``), so a caller writes each
task's output as it arrives. Ray does the scheduling and retries a task whose worker died
(``max_retries``); nothing here queues or pools workers. A stopped driver loses the tasks in
flight; the callers that keep shards (``surrogate generate``) resume the rest.

Ray is imported only when a cluster is asked for: ``import metarobo`` and every verb without
``--cluster`` work without it installed.
"""

from __future__ import annotations

import importlib.util
import re
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from metarobo.errors import ClusterError, ConfigError

__all__ = ["CLUSTER_HELP", "ClusterSpec", "TaskRunner", "ambient", "ambient_cluster", "gather", "parse_cluster", "session"]

S = TypeVar("S")
T = TypeVar("T")
R = TypeVar("R")

CLUSTER_HELP = ("run the tasks on Ray: local:N (a local cluster of N workers, started and stopped here), auto (the running cluster)"
                " or ray://HOST:PORT (Ray client)")
INSTALL_HINT = 'pip install -e ".[cluster]"'
#: retries of a task whose worker process died (a task that raises is not retried: it would raise again)
MAX_RETRIES = 3
_CLIENT = re.compile(r"ray://(?P<host>[^:/\s]+):(?P<port>\d{1,5})")


@dataclass(frozen=True)
class ClusterSpec:
    """Where tasks run: ``kind`` ``"local"`` (a cluster of ``num_cpus`` workers started in this
    process's session), ``"auto"`` (the cluster this machine belongs to) or ``"client"`` (Ray client
    at ``address``, ``ray://HOST:PORT``)."""

    kind: str
    num_cpus: int | None = None
    address: str | None = None

    def __str__(self) -> str:
        return {"local": f"local:{self.num_cpus}", "auto": "auto"}.get(self.kind, str(self.address))


def parse_cluster(spec: str) -> ClusterSpec:
    """``"local:N"`` (N >= 1 workers), ``"auto"`` or ``"ray://HOST:PORT"`` -> :class:`ClusterSpec`.

    Raises :class:`ConfigError` for any other text and :class:`ClusterError` when Ray is not installed
    (both one line), so a verb refuses the option before it does any work."""
    text = spec.strip()
    if (m := re.fullmatch(r"local:(\d+)", text)) and int(m.group(1)) >= 1:
        parsed = ClusterSpec("local", num_cpus=int(m.group(1)))
    elif text == "auto":
        parsed = ClusterSpec("auto", address="auto")
    elif (m := _CLIENT.fullmatch(text)) and 0 < int(m.group("port")) < 65536:
        parsed = ClusterSpec("client", address=text)
    else:
        raise ConfigError(f"{spec!r} is not a cluster: use local:N (N >= 1 workers), auto or ray://HOST:PORT")
    if importlib.util.find_spec("ray") is None:
        raise ClusterError(f"{spec} needs Ray, which is not installed: {INSTALL_HINT}")
    return parsed


class TaskRunner(Protocol):
    """Runs ``fn(shared, item)`` for every item; yields ``(index of the item, result)`` as each finishes."""

    def map(self, fn: Callable[[S, T], R], shared: S, items: Iterable[T]) -> Iterator[tuple[int, R]]: ...


class InProcess:
    """The tasks one after the other in this process, in order (no cluster)."""

    def map(self, fn: Callable[[S, T], R], shared: S, items: Iterable[T]) -> Iterator[tuple[int, R]]:
        for i, item in enumerate(items):
            yield i, fn(shared, item)


class RayRunner:
    """The tasks as Ray tasks of one CPU each, at most ``window`` in flight (twice the cluster's
    CPUs: enough to keep every worker busy while results stream back), results as they arrive."""

    def __init__(self, ray: Any) -> None:
        self.ray = ray
        self.window = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))

    def map(self, fn: Callable[[S, T], R], shared: S, items: Iterable[T]) -> Iterator[tuple[int, R]]:
        ray = self.ray
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(fn)
        shared_ref = ray.put(shared)
        pending: dict[Any, int] = {}
        todo = iter(enumerate(items))
        try:
            while True:
                for i, item in todo:
                    pending[remote.remote(shared_ref, item)] = i
                    if len(pending) >= self.window:
                        break
                if not pending:
                    return
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), self._get(ref)
        finally:
            # a stopped caller (an error, Ctrl-C): queued tasks never start, and a running one's worker
            # process is ended, not interrupted: a KeyboardInterrupt raised inside a task can land in the
            # middle of a first import (torch.func's lazy import of torch._dynamo), and the half-imported
            # module would break every later task on that worker; Ray starts a fresh worker instead
            for ref in pending:
                ray.cancel(ref, force=True)

    def _get(self, ref: Any) -> Any:
        ray = self.ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # the task raised: re-raise its own error (a ConfigError stays one line)
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Exception):
                raise cause from None
            raise ClusterError(f"a task failed on the cluster: {exc}") from None
        except ray.exceptions.RayError as exc:  # its worker died more than MAX_RETRIES times, or the cluster went away
            raise ClusterError(f"a task was lost on the cluster after {MAX_RETRIES} retries ({type(exc).__name__}): {str(exc).splitlines()[0]}") from None


@contextmanager
def session(spec: ClusterSpec | None) -> Iterator[TaskRunner]:
    """A :class:`TaskRunner` for ``spec``: None runs in this process; ``local:N`` starts a local
    Ray cluster of N CPUs and stops it afterwards; ``auto`` and ``ray://`` connect to a running
    cluster and disconnect afterwards (the cluster keeps running). A process already connected to
    Ray (a script or test that called ``ray.init``) uses that connection and keeps it.

    Workers import this package as the driver does: a local cluster inherits the driver's
    environment (``PYTHONPATH`` included); the workers of another cluster need metarobo installed."""
    if spec is None:
        yield InProcess()
        return
    try:
        import ray
    except ImportError:
        raise ClusterError(f"--cluster {spec} needs Ray, which is not installed: {INSTALL_HINT}") from None
    if ray.is_initialized():
        yield RayRunner(ray)
        return
    kwargs: dict[str, Any] = {"address": spec.address, "logging_level": "warning"}
    if spec.kind == "local":  # a new cluster of this process: its size, and no dashboard (a running cluster keeps its own settings)
        kwargs.update(address="local", num_cpus=spec.num_cpus, include_dashboard=False)
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ClusterError(f"--cluster {spec}: cannot start or reach the Ray cluster: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    try:
        yield RayRunner(ray)
    finally:
        ray.shutdown()


def gather(spec: ClusterSpec | None, fn: Callable[[S, T], R], shared: S, items: Iterable[T]) -> list[R]:
    """``[fn(shared, item) for item in items]``, the tasks run as :func:`session` ``(spec)`` runs them
    (for callers that need every result before writing anything)."""
    items = list(items)
    results: list[Any] = [None] * len(items)
    with session(spec) as runner:
        for i, result in runner.map(fn, shared, items):
            results[i] = result
    return results


_AMBIENT: ContextVar[ClusterSpec | None] = ContextVar("metarobo_cluster", default=None)


@contextmanager
def ambient(spec: ClusterSpec | None) -> Iterator[None]:
    """Inside the block, library code that takes no cluster argument but asks
    :func:`ambient_cluster` (the multi-gait verification batches, whose callers are many levels
    up) runs its tasks on ``spec``; one :func:`session` is held open for the whole block, so a
    ``local:N`` cluster starts once. ``spec`` None: this process, as without the block."""
    with session(spec):
        token = _AMBIENT.set(spec)
        try:
            yield
        finally:
            _AMBIENT.reset(token)


def ambient_cluster() -> ClusterSpec | None:
    """The cluster of the innermost :func:`ambient` block (None outside any: this process)."""
    return _AMBIENT.get()
