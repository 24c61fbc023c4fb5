"""Compute the next items of a sequence on worker threads while the caller works on the current one.

Why: a stage's per-frame work is mostly PNG decoding (OpenCV) and array passes (NumPy, OpenCV),
which release the GIL, so frames decoded or processed on other threads overlap with the caller's
work instead of adding to it; results still come back in order, and at most `ahead` of them are
held, so memory stays a few frames whatever the episode's length.

How many threads a stage uses per process is :func:`frame_threads`: the process's CPUs shared
between the episodes that run at once (`--jobs`), overridable with `VED_DATA_FRAME_THREADS`. The
thread count never changes a result, only when it is ready, so it is not part of any cache key.
While several workers run, BLAS is held to one thread (``threadpoolctl``): every worker calling a
multi-threaded BLAS at once would put more threads on the cores than there are cores.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext
from typing import Callable, Iterable, Iterator, TypeVar

from threadpoolctl import threadpool_limits

Item = TypeVar("Item")
Result = TypeVar("Result")

#: Environment variable naming the worker threads per stage (a whole number >= 1).
FRAME_THREADS_ENV = "VED_DATA_FRAME_THREADS"
#: Most worker threads a stage starts by default: beyond this the per-frame Python work that holds
#: the GIL limits the gain, and every thread holds frames in flight.
MAX_DEFAULT_FRAME_THREADS = 4


def frame_threads(jobs: int = 1) -> int:
    """Worker threads per stage: `VED_DATA_FRAME_THREADS` if set, else this process's CPUs divided
    among `jobs` episodes running at once (at least 1, at most :data:`MAX_DEFAULT_FRAME_THREADS`)."""
    configured = os.environ.get(FRAME_THREADS_ENV, "").strip()
    if configured:
        try:
            threads = int(configured)
        except ValueError:
            raise ValueError(f"{FRAME_THREADS_ENV}={configured!r}: expected a whole number >= 1") from None
        if threads < 1:
            raise ValueError(f"{FRAME_THREADS_ENV}={configured!r}: expected a whole number >= 1")
        return threads
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(MAX_DEFAULT_FRAME_THREADS, cpus // max(1, jobs)))


def prefetched(function: Callable[[Item], Result], items: Iterable[Item], ahead: int = 2,
               workers: int = 1) -> Iterator[Result]:
    """`function(item)` for every item, in order, computed on `workers` threads with at most
    `ahead` results computed in advance (so memory holds `ahead` results, not the sequence's).
    `items` is consumed on the caller's thread, one item per result taken. An exception surfaces
    at its item. `function` must be safe to call from several threads at once when `workers` > 1."""
    ahead = max(ahead, workers)
    source = iter(items)
    blas_limit = threadpool_limits(limits=1, user_api="blas") if workers > 1 else nullcontext()
    with blas_limit, ThreadPoolExecutor(max_workers=workers, thread_name_prefix="ved-prefetch") as pool:
        pending: deque[Future[Result]] = deque()
        for item in source:
            pending.append(pool.submit(function, item))
            if len(pending) >= ahead:
                break
        try:
            while pending:
                result = pending.popleft().result()
                for item in source:
                    pending.append(pool.submit(function, item))
                    break
                yield result
        finally:
            for future in pending:  # the caller stopped early or an item failed: drop what is queued
                future.cancel()
