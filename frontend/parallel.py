"""Threads over slices of a batch (docs/particles.md §Speed).

The batched maths of a step (the detection and newborn updates, the scatter points, the
proposal) is the same function applied to every row of a batch: each output row depends on
its input row alone.  :func:`map_slices` runs such a function on contiguous slices of the batch
in a pool of threads and returns the pieces in order; numpy releases the GIL inside its loops
over large arrays (ufuncs, einsum, the batched linear algebra), so the slices run on separate
cores.  Every row sees the same floating-point operations as in one call, so the result does
not depend on the number of threads.
"""

from __future__ import annotations

import functools
import itertools
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")

#: Rows per slice below which a batch is not split: a thread's fixed cost (the GIL it takes
#: between numpy calls) outweighs what it saves on small batches.
MIN_SLICE = 256


def default_cores() -> int:
    """Cores for a run that has the machine to itself: the machine's, at most two (what the
    speed was measured with, docs/particles.md §Speed)."""
    return max(1, min(2, os.cpu_count() or 1))


@functools.cache
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(threads, thread_name_prefix="slam5g")


# a forked child has none of the parent's threads: it starts its own pools
os.register_at_fork(after_in_child=_pool.cache_clear)


def slices(n: int, threads: int, minimum: int | None = None) -> list[slice]:
    """``n`` rows cut into at most ``threads`` contiguous slices of about equal size, each of at
    least ``minimum`` rows (default :data:`MIN_SLICE`; one slice when ``n`` is small)."""
    if threads < 1:
        raise ValueError(f"slices: threads is {threads}, expected >= 1")
    minimum = MIN_SLICE if minimum is None else minimum
    count = max(1, min(threads, n // max(minimum, 1)))
    bounds = [n * i // count for i in range(count + 1)]
    return [slice(a, b) for a, b in itertools.pairwise(bounds)]


def map_slices(function: Callable[[slice], T], n: int, threads: int, minimum: int | None = None) -> list[T]:
    """``function(part)`` for the :func:`slices` of ``n`` rows, in order; in a pool of
    ``threads`` threads when there is more than one slice, else in this thread."""
    parts = slices(n, threads, minimum)
    if len(parts) == 1:
        return [function(parts[0])]
    return list(_pool(threads).map(function, parts))
