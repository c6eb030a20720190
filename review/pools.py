"""Where review tasks run: in this process, in a pool of local processes, or on Ray.

Each pool takes a module-level function and its one argument (``submit``) and hands back
results as they finish (``next_done``), so the reviewer drives all three alike. Ray is
imported only by :class:`RayPool` (the ``cluster`` extra).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Collection
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Done:
    """A finished task: its handle, and its result or the exception it raised."""

    handle: Any
    result: Any
    error: BaseException | None = None


class _Deferred:
    """A task of a one-worker pool: it runs when ``next_done`` comes to it."""

    def __init__(self, fn: Callable[[Any], Any], arg: Any):
        self.fn, self.arg = fn, arg


class LocalPool:
    """``workers`` processes of this machine (spawned: the parent's Rerun and numba threads do
    not survive a fork). With one worker, tasks run in this process, one at a time in the
    order they were submitted, each when ``next_done`` asks: a video's outputs then land as
    soon as its last task ran, as they do with more workers."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = workers
        self._executor = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) \
            if workers > 1 else None

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> Future | _Deferred:
        return self._executor.submit(fn, arg) if self._executor is not None else _Deferred(fn, arg)

    def next_done(self, pending: Collection[Any]) -> list[Done]:
        """At least one finished task of ``pending``, with its result or what it raised (a
        worker process that died raises ``BrokenProcessPool`` for every task it held)."""
        if self._executor is None:
            task = next(iter(pending))  # the oldest: pending keeps submission order
            try:
                return [Done(task, task.fn(task.arg))]
            except Exception as exc:
                return [Done(task, None, exc)]
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        return [Done(f, None, f.exception()) if f.exception() is not None else Done(f, f.result()) for f in done]

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(cancel_futures=True)


class RayPool:
    """Ray tasks, one CPU each: ``address="auto"`` starts a local Ray with ``workers`` CPUs;
    any other address (``HOST:6379``, ``ray://HOST:10001``) joins that cluster, whose nodes
    must have cabletrack installed."""

    name = "ray"

    def __init__(self, address: str, workers: int):
        try:
            import ray
        except ImportError:
            raise RuntimeError("--ray needs Ray: pip install 'cabletrack[cluster]'") from None
        self._ray = ray
        if address == "auto":
            ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self._remote: dict[Callable, Any] = {}

    def submit(self, fn: Callable[[Any], Any], arg: Any):
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = self._ray.remote(num_cpus=1, max_retries=1)(fn)
        return remote.remote(arg)

    def next_done(self, pending: Collection[Any]) -> list[Done]:
        ready, _ = self._ray.wait(list(pending), num_returns=1)
        out = []
        for ref in ready:
            try:
                out.append(Done(ref, self._ray.get(ref)))
            except Exception as exc:  # RayTaskError, a worker or node that died
                out.append(Done(ref, None, exc))
        return out

    def close(self) -> None:
        self._ray.shutdown()
