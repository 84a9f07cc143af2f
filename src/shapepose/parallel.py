"""An ordered map over a pool of worker processes, for the CPU-bound data stages.

Results come back in the order of the inputs, so that what a stage writes does not depend on the
number of workers. Workers are forked (cheap: the data stages import no torch) unless the caller
asks for spawn; with one worker, or fewer than two items per worker, the map runs in this process.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


def data_workers(threads: int) -> int:
    """Processes for a data stage (``synthesize``, ``prepare``): every core this process may run
    on, at least ``threads`` (``device.workers``, the training stages' thread count). What the
    stage writes does not depend on it (:func:`ordered_map`), so the data stages at the head of
    the pipeline, which run with nothing beside them, use the whole machine."""
    return max(threads, len(os.sched_getaffinity(0)))


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int, *, method: str = "fork",
                initializer: Callable[[], None] | None = None, chunksize: int | None = None) -> Iterator[R]:
    """``map(fn, items)`` on ``workers`` processes (``fn`` and the items must pickle), in order.

    ``chunksize`` defaults to about eight chunks per worker, at most 16 items each."""
    items = list(items)
    if workers <= 1 or len(items) < 2 * workers:
        yield from map(fn, items)
        return
    if chunksize is None:
        chunksize = max(1, min(16, len(items) // (8 * workers)))
    with multiprocessing.get_context(method).Pool(workers, initializer=initializer) as pool:
        yield from pool.imap(fn, items, chunksize=chunksize)
