"""`ved_data.prefetch`: ordered results from worker threads, bounded look-ahead, thread count."""

from __future__ import annotations

import threading
import time

import pytest

from ved_data.prefetch import FRAME_THREADS_ENV, frame_threads, prefetched


def test_prefetched_keeps_order_and_bounds_the_lookahead() -> None:
    started: list[int] = []
    lock = threading.Lock()

    def slow_square(x: int) -> int:
        with lock:
            started.append(x)
        time.sleep(0.001)
        return x * x

    results = []
    for index, value in enumerate(prefetched(slow_square, range(20), ahead=2)):
        time.sleep(0.002)
        with lock:
            assert len(started) <= index + 1 + 2  # the current item and at most `ahead` beyond it
        results.append(value)
    assert results == [x * x for x in range(20)]


def test_several_workers_run_at_once_and_results_stay_in_order() -> None:
    running, most = 0, 0
    lock = threading.Lock()

    def square(x: int) -> int:
        nonlocal running, most
        with lock:
            running += 1
            most = max(most, running)
        time.sleep(0.02 if x % 3 == 0 else 0.001)  # later items finish first
        with lock:
            running -= 1
        return x * x

    assert list(prefetched(square, range(12), ahead=4, workers=3)) == [x * x for x in range(12)]
    assert most >= 2


@pytest.mark.parametrize("workers", [1, 2])
def test_an_item_that_fails_raises_at_that_item(workers: int) -> None:
    def check(x: int) -> int:
        if x == 3:
            raise ValueError("frame 3 is bad")
        return x

    seen = []
    with pytest.raises(ValueError, match="frame 3"):
        for value in prefetched(check, range(10), workers=workers):
            seen.append(value)
    assert seen == [0, 1, 2]


def test_frame_threads_from_the_environment_or_the_cpus_per_job(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FRAME_THREADS_ENV, "3")
    assert frame_threads(jobs=8) == 3
    monkeypatch.setenv(FRAME_THREADS_ENV, "0")
    with pytest.raises(ValueError, match=FRAME_THREADS_ENV):
        frame_threads()
    monkeypatch.delenv(FRAME_THREADS_ENV)
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(8)), raising=False)
    assert frame_threads(jobs=1) == 4   # capped
    assert frame_threads(jobs=4) == 2
    assert frame_threads(jobs=16) == 1
