"""Executors for the per-recording / per-episode units of work.

A unit is a top-level function of picklable arguments that writes workspace files and
returns a small result. ``run_units`` runs them in this process (``workers=1``) or in
a process pool started with ``spawn`` (no inherited state: what a worker does depends
only on its arguments), yielding results as they finish.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterator, Sequence


def run_units(fn: Callable[..., Any], jobs: Sequence[tuple[Any, ...]], workers: int = 1) -> Iterator[tuple[int, Any]]:
    """Run ``fn(*job)`` for every job; yields ``(job index, result)`` in completion order."""
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            yield i, fn(*job)
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
