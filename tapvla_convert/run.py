"""Executors for the per-recording / per-episode units of work.

A unit is a top-level function of picklable arguments (paths, ids, small settings) that
writes workspace or dataset files and returns a small result; what it writes depends only
on its arguments, so any executor, any number of workers, gives the same files. Two
executors run units:

* ``LocalExecutor(workers)``: in this process (``workers=1``) or in a process pool started
  with ``spawn`` (no inherited state);
* ``RayExecutor(address, workers)``: as Ray tasks, on a running cluster (``address``) or on a
  local one started here; the optional extra ``tapvla-convert[ray]``. Every node must import
  the same tapvla-convert and see the same paths (``docs/scaling.md``).

Both yield ``(job index, result)`` in completion order; a unit's exception is raised here as
itself (not wrapped), after the units still pending are cancelled.
"""

from __future__ import annotations

import multiprocessing
import socket
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol, Sequence

from tapvla_convert.errors import ConfigError
from tapvla_convert.util.threads import limit_threads, per_worker

EXECUTORS = ("local", "ray")


class Executor(Protocol):
    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        """Run ``fn(*job)`` for every job; yield ``(job index, result)`` as each finishes."""
        ...


@dataclass(frozen=True)
class LocalExecutor:
    """This machine: in-process for one worker, else a ``spawn`` process pool of ``workers``, each
    with ``threads`` threads for its libraries (default: cores / workers; ``threads.py``)."""

    workers: int = 1
    threads: int | None = None

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        if self.workers <= 1 or len(jobs) <= 1:
            if self.threads is not None:
                limit_threads(self.threads)
            for i, job in enumerate(jobs):
                yield i, fn(*job)
            return
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), mp_context=ctx,
                                   initializer=limit_threads, initargs=(per_worker(self.workers, self.threads),))
        try:
            futures: dict[Future[Any], int] = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=futures.__getitem__):  # a stable order among those done together
                    yield futures[fut], fut.result()
        finally:
            # On an error (or a consumer that stops early) drop what has not started yet.
            pool.shutdown(wait=True, cancel_futures=True)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install 'tapvla-convert[ray]' (on every node of the "
                          "cluster), or use --executor local") from None
    return ray


def _refused(address: str) -> str | None:
    """Why nothing answers at a ``HOST:PORT`` (or ``ray://HOST:PORT``) address, if so: Ray itself
    would retry an unreachable head for minutes."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return None  # "auto" and the like: Ray resolves them
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as exc:
        return str(exc)
    return None


def _call(fn: Callable[..., Any], job: tuple[Any, ...], threads: int) -> Any:
    limit_threads(threads)  # a task holds one CPU of its node
    return fn(*job)


@dataclass(frozen=True)
class RayExecutor:
    """Ray tasks of one CPU each. ``address``: a running cluster (``auto``, ``HOST:PORT`` or
    ``ray://HOST:10001``); ``None`` joins the Ray already initialised in this process, else the
    cluster in ``RAY_ADDRESS``, else starts a local one. ``workers`` caps the tasks in flight
    (``None``: as many as there are jobs; Ray schedules them onto the free CPUs)."""

    address: str | None = None
    workers: int | None = None
    threads: int | None = None

    def connect(self) -> Any:
        """Join (or start) the cluster once; returns the ``ray`` module."""
        ray = _import_ray()
        if not ray.is_initialized():
            refused = _refused(self.address) if self.address else None
            if refused:
                raise ConfigError(f"cannot join the Ray cluster at --address {self.address}: {refused}; start it with "
                                  "`ray start --head` (docs/scaling.md) or check the address")
            try:
                ray.init(address=self.address, include_dashboard=False, log_to_driver=False,
                         logging_level="warning", configure_logging=True)
            except (ConnectionError, RuntimeError, TimeoutError) as exc:  # no cluster, refused, timed out
                raise ConfigError(f"cannot join the Ray cluster at --address {self.address}: {exc}; start it with "
                                  "`ray start --head` (docs/scaling.md) or check the address") from None
        return ray

    def map(self, fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        ray = self.connect()
        # A task whose worker or node died is retried (units are idempotent: atomic files, manifests);
        # an error the unit raised is not (it would fail the same way).
        remote = ray.remote(num_cpus=1, retry_exceptions=False)(_call)
        limit = len(jobs) if not self.workers or self.workers < 1 else self.workers
        queue = list(enumerate(jobs))[::-1]
        running: dict[Any, int] = {}
        try:
            while queue or running:
                while queue and len(running) < limit:
                    i, job = queue.pop()
                    running[remote.remote(fn, job, self.threads or 1)] = i
                done, _ = ray.wait(list(running), num_returns=1)
                for ref in done:
                    i = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause if isinstance(exc.cause, BaseException) else exc
                        raise cause from None
                    yield i, result
        finally:
            for ref in running:
                ray.cancel(ref)


def make_executor(kind: str = "local", workers: int = 1, address: str | None = None,
                  threads: int | None = None) -> Executor:
    """The executor the CLI options name (``--executor``, ``--workers``, ``--address``, ``--threads``)."""
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads must be at least 1, got {threads}")
    if kind == "local":
        if address is not None:
            raise ConfigError("--address names a Ray cluster; give it with --executor ray")
        return LocalExecutor(workers, threads)
    if kind == "ray":
        executor = RayExecutor(address, workers if workers > 1 else None, threads)
        executor.connect()  # a missing extra or a wrong address is a config error before any work starts
        return executor
    raise ConfigError(f"unknown executor {kind!r}; use one of {', '.join(EXECUTORS)}")


def run_units(fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]], workers: int | Executor = 1) -> Iterator[tuple[int, Any]]:
    """Run ``fn(*job)`` for every job on ``workers`` (a count of local workers, or an executor);
    yields ``(job index, result)`` in completion order."""
    executor = LocalExecutor(workers) if isinstance(workers, int) else workers
    return executor.map(fn, jobs)
