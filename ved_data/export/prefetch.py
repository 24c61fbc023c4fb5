"""Compute the next items of a sequence on a worker thread while the caller works on the current one.

Why: the export decodes each frame's raw colour image (the canonical view is stored as a patch over
it) and then hands the frame to lerobot's writer; PNG decoding in OpenCV releases the GIL, so
decoding frame k+1 overlaps with writing frame k instead of adding to it.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterable, Iterator, TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")


def prefetched(function: Callable[[Item], Result], items: Iterable[Item], ahead: int = 2) -> Iterator[Result]:
    """`function(item)` for every item, in order, at most `ahead` results computed in advance
    (so memory holds `ahead` results, not the sequence's). An exception surfaces at its item."""
    source = iter(items)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="ved-prefetch") as pool:
        pending: deque[Future[Result]] = deque()
        for item in source:
            pending.append(pool.submit(function, item))
            if len(pending) >= ahead:
                break
        while pending:
            result = pending.popleft().result()
            for item in source:
                pending.append(pool.submit(function, item))
                break
            yield result
