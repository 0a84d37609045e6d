"""Murty's k-best assignment (Murty 1968) on top of ``scipy.optimize.linear_sum_assignment``.

Rows are clusters, columns are what a cluster may be assigned to (a landmark, the BS, its own
new-landmark column); every row gets a distinct column and ``np.inf`` marks a forbidden pair.

The problem splits into independent blocks (rows that share no feasible column with each other
never interact); :func:`kbest` enumerates each block with Murty's partitioning and merges the
blocks' sorted solution lists lazily, so a matrix of many small blocks costs little more than
its blocks.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

Assignment = NDArray[np.int64]

#: Matrices with at most this many entries are solved whole: splitting into blocks and merging
#: their solution streams costs more than it saves when few solutions are needed.
DIRECT_SIZE = 256


def _solve(cost: NDArray[np.float64]) -> tuple[Assignment, float] | None:
    """The best assignment of a (n, m) matrix, n <= m, or None when infeasible."""
    try:
        rows, cols = linear_sum_assignment(cost)
    except ValueError:  # "cost matrix is infeasible"
        return None
    total = float(cost[rows, cols].sum())
    if not np.isfinite(total):
        return None
    assignment = np.empty(cost.shape[0], dtype=np.int64)
    assignment[rows] = cols
    return assignment, total


def _murty(cost: NDArray[np.float64]) -> Iterator[tuple[Assignment, float]]:
    """All feasible assignments of a (n, m) block, 1 <= n <= m, in ascending total cost, lazily
    (Murty's algorithm).

    Each popped solution is partitioned into subproblems: for row i, keep the solution's choices
    of rows 0..i-1 fixed and forbid its choice of row i.  The subproblems are disjoint and cover
    every other solution, so popping from a priority queue yields solutions in order.
    """
    n = cost.shape[0]
    first = _solve(cost)
    if first is None:
        return
    counter = itertools.count()
    # queue entries: (total, tie-breaker, assignment, matrix of the subproblem, rows already fixed)
    queue = [(first[1], next(counter), first[0], cost, 0)]
    while queue:
        total, _, assignment, matrix, fixed = heapq.heappop(queue)
        yield assignment, total
        sub = matrix.copy()
        for i in range(fixed, n):
            col = assignment[i]
            branch = sub.copy()
            branch[i, col] = np.inf
            solution = _solve(branch)
            if solution is not None:
                heapq.heappush(queue, (solution[1], next(counter), solution[0], branch, i))
            # fix row i to its column for the following branches
            keep = sub[i, col]
            sub[i, :] = np.inf
            sub[:, col] = np.inf
            sub[i, col] = keep


def blocks(cost: NDArray[np.float64]) -> list[tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """Independent blocks of a cost matrix: (rows, columns) of each connected component of the
    bipartite graph of feasible pairs.  Columns no row can use are left out.

    Rows are connected when they share a feasible column; components come from repeated
    boolean products of the (n, n) row adjacency (n is small here).
    """
    feasible = np.isfinite(cost)
    shared = feasible.astype(np.int64)
    adjacency = ((shared @ shared.T) > 0) | np.eye(len(cost), dtype=bool)
    reach = adjacency
    while True:
        grown = (reach.astype(np.int64) @ adjacency.astype(np.int64)) > 0
        if np.array_equal(grown, reach):
            break
        reach = grown
    out = []
    assigned = np.zeros(len(cost), dtype=bool)
    for i in range(len(cost)):
        if assigned[i]:
            continue
        rows = np.flatnonzero(reach[i])
        assigned[rows] = True
        out.append((rows, np.flatnonzero(feasible[rows].any(axis=0))))
    return out


def _merge(streams: list[Iterator[tuple[Assignment, float]]]) -> Iterator[tuple[list[Assignment], float]]:
    """Combine independent sorted solution streams into sorted combinations (k-best of a sum)."""
    cached: list[list[tuple[Assignment, float]]] = []
    for stream in streams:
        head = next(stream, None)
        if head is None:
            return
        cached.append([head])
    start = (0,) * len(streams)
    seen = {start}
    counter = itertools.count()
    queue = [(sum(c[0][1] for c in cached), next(counter), start)]
    while queue:
        total, _, index = heapq.heappop(queue)
        yield [cached[b][i][0] for b, i in enumerate(index)], total
        for b in range(len(streams)):
            nxt = index[b] + 1
            if nxt == len(cached[b]):
                item = next(streams[b], None)
                if item is None:
                    continue
                cached[b].append(item)
            successor = (*index[:b], nxt, *index[b + 1 :])
            if successor not in seen:
                seen.add(successor)
                step = cached[b][nxt][1] - cached[b][index[b]][1]
                heapq.heappush(queue, (total + step, next(counter), successor))


def kbest_iter(cost: NDArray[np.float64]) -> Iterator[tuple[Assignment, float]]:
    """Every feasible assignment in ascending cost, lazily, solving independent blocks apart."""
    cost = np.asarray(cost, dtype=float)
    n, m = cost.shape
    if n > m:
        raise ValueError(f"kbest: cost has {n} rows and {m} columns, expected rows <= columns")
    if n == 0:
        yield np.empty(0, dtype=np.int64), 0.0
        return
    if n * m <= DIRECT_SIZE:
        yield from _murty(cost)
        return
    parts = blocks(cost)
    if any(cols.size < rows.size for rows, cols in parts):
        return  # some block has fewer usable columns than rows: infeasible
    if len(parts) == 1:
        yield from _murty(cost)
        return
    streams = [_murty(cost[np.ix_(rows, cols)]) for rows, cols in parts]
    for pieces, total in _merge(streams):
        assignment = np.empty(n, dtype=np.int64)
        for (rows, cols), piece in zip(parts, pieces, strict=True):
            assignment[rows] = cols[piece]
        yield assignment, total


def kbest(cost: NDArray[np.float64], k: int) -> list[tuple[Assignment, float]]:
    """Up to ``k`` best assignments of ``cost`` (shape (n, m), n <= m, ``np.inf`` forbidden).

    Returns ``(assignment, total_cost)`` pairs in ascending cost, ``assignment[i]`` the column of
    row i; fewer than k when fewer are feasible.
    """
    if k < 0:
        raise ValueError(f"kbest: k is {k}, expected k >= 0")
    return list(itertools.islice(kbest_iter(cost), k))
