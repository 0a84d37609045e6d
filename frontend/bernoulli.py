"""Storage of single-target hypotheses (Bernoullis) of every particle, and their association
histories.

All Bernoullis of all particles live in flat arrays with a leading axis S, so that prediction and
the update cases run as one batch; ``particle`` says whose each row is.  Global hypotheses refer
to rows by index (:mod:`slam5g.frontend.pmbm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Bernoullis:
    """S Bernoulli densities with type mixtures.

    Attributes
    ----------
    particle : (S,) the particle each belongs to.
    existence : (S,) r.
    type_weights : (S, M) w_m, summing to 1.
    mean : (S, M, 3) landmark position per type (VA or scatter point) [m].
    cov : (S, M, 3, 3) [m²].
    history : (S,) the last node of the association history in an :class:`AssociationLog`.
    """

    particle: Index
    existence: Array
    type_weights: Array
    mean: Array
    cov: Array
    history: Index

    @classmethod
    def empty(cls, types: int) -> Bernoullis:
        return cls(
            np.empty(0, np.int64),
            np.empty(0),
            np.empty((0, types)),
            np.empty((0, types, 3)),
            np.empty((0, types, 3, 3)),
            np.empty(0, np.int64),
        )

    def __len__(self) -> int:
        return len(self.existence)

    def take(self, index: Index) -> Bernoullis:
        """The rows ``index``, in that order."""
        return Bernoullis(
            self.particle[index],
            self.existence[index],
            self.type_weights[index],
            self.mean[index],
            self.cov[index],
            self.history[index],
        )

    def with_existence(self, existence: Array) -> Bernoullis:
        return Bernoullis(self.particle, existence, self.type_weights, self.mean, self.cov, self.history)

    @staticmethod
    def concatenate(parts: list[Bernoullis]) -> Bernoullis:
        return Bernoullis(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


_FIELDS = ("particle", "existence", "type_weights", "mean", "cov", "history")


@dataclass(frozen=True)
class HistoryCache:
    """The log's arrays as lists (read per node) and the histories built so far, by node; the
    log's ``parent`` array it was made from, ``parents`` (a log that changes replaces its arrays)."""

    log: tuple[list[int], list[int], list[int]]
    built: dict[int, tuple[tuple[int, int], ...]]
    parents: NDArray[np.int64]


class AssociationLog:
    """Association histories as a persistent linked list: node i is the detection of a landmark
    at step ``step[i]`` by cluster ``cluster[i]`` (the index in that step's cluster list), and
    ``parent[i]`` the landmark's previous detection (-1 at its birth).

    Histories share their common prefixes, so a detection costs one node however many global
    hypotheses carry it.
    """

    def __init__(self) -> None:
        self.step = np.empty(0, np.int64)
        self.cluster = np.empty(0, np.int64)
        self.parent = np.empty(0, np.int64)
        # the histories asked for without a cache, by node: a node's history never changes while
        # nodes are only appended, so they are kept until a compaction renumbers the nodes
        self.built: dict[int, tuple[tuple[int, int], ...]] = {}

    def __len__(self) -> int:
        return len(self.step)

    def extend(self, step: int, cluster: Index, parent: Index) -> Index:
        """Append detections at ``step`` and return their node ids."""
        start = len(self.step)
        self.step = np.concatenate([self.step, np.full(len(cluster), step, np.int64)])
        self.cluster = np.concatenate([self.cluster, np.asarray(cluster, np.int64)])
        self.parent = np.concatenate([self.parent, np.asarray(parent, np.int64)])
        return np.arange(start, start + len(cluster))

    def history(self, node: int, cache: HistoryCache | None = None) -> tuple[tuple[int, int], ...]:
        """The (step, cluster) detections ending at ``node``, oldest first.

        ``cache`` (:meth:`cache`), when given, holds the histories already built: the walk stops
        at the first cached ancestor, and every node on the way is cached, so the histories of
        many nodes with common ancestors cost one visit per node.  Without it the log's own
        store of the histories asked for so far serves (``built``, kept until a compaction),
        so a landmark's history each step costs its newest detection."""
        if cache is None:
            return _walk(node, self.built, self.step, self.cluster, self.parent)
        if cache.parents is not self.parent:
            raise ValueError(
                "AssociationLog.history: the cache is of another log, or of this one before it changed"
            )
        return _walk(node, cache.built, *cache.log)

    def cache(self, nodes: Index | None = None) -> HistoryCache:
        """A cache for :meth:`history` over many nodes, valid until the log changes, holding the
        histories of ``nodes`` already: their walks to the root run together, one array
        operation per generation (a history of K detections has K generations)."""
        built: dict[int, tuple[tuple[int, int], ...]] = {}
        nodes = np.unique(np.asarray([] if nodes is None else nodes, np.int64))
        if np.any(nodes >= 0):
            chain = [nodes]
            while np.any(chain[-1] >= 0):
                last = chain[-1]
                chain.append(np.where(last >= 0, self.parent[np.maximum(last, 0)], -1))
            walks = np.stack(chain[-2::-1])  # (generations, nodes): oldest first, -1 above the root
            depth = np.count_nonzero(walks >= 0, axis=0)
            valid = np.maximum(walks, 0)
            steps, clusters = self.step[valid].T.tolist(), self.cluster[valid].T.tolist()
            start = (len(walks) - depth).tolist()
            for node, s, c, k in zip(nodes.tolist(), steps, clusters, start, strict=True):
                built[node] = tuple(zip(s[k:], c[k:], strict=True))
        return HistoryCache(
            (self.step.tolist(), self.cluster.tolist(), self.parent.tolist()), built, self.parent
        )

    def compact(self, keep: Index) -> Index:
        """Drop the nodes no history in ``keep`` reaches; returns the new ids of ``keep``."""
        alive = np.zeros(len(self.step), dtype=bool)
        frontier = np.zeros(len(self.step), dtype=bool)
        frontier[keep[keep >= 0]] = True
        while True:  # one generation of ancestors per pass, as boolean masks (no sorting)
            nodes = np.flatnonzero(frontier & ~alive)
            if nodes.size == 0:
                break
            alive[nodes] = True
            parents = self.parent[nodes]
            frontier[:] = False
            frontier[parents[parents >= 0]] = True
        self.built = {}
        new_id = np.cumsum(alive) - 1
        if not alive.any():
            self.step, self.cluster, self.parent = self.step[:0], self.cluster[:0], self.parent[:0]
            return np.full(len(keep), -1, np.int64)
        parent = self.parent[alive]
        self.parent = np.where(parent >= 0, new_id[np.maximum(parent, 0)], -1)
        self.step = self.step[alive]
        self.cluster = self.cluster[alive]
        return np.where(keep >= 0, new_id[np.maximum(keep, 0)], -1)


def _walk(node: int, built: dict, step, cluster, parent) -> tuple[tuple[int, int], ...]:
    """The history of ``node`` from the log's ``step``, ``cluster`` and ``parent`` (arrays or
    lists): up to the first ancestor in ``built``, whose history it extends; every node on the
    way is added to ``built``."""
    path = []
    while node >= 0 and node not in built:
        path.append(node)
        node = int(parent[node])
    out = built[node] if node >= 0 else ()
    for n in reversed(path):
        out = (*out, (int(step[n]), int(cluster[n])))
        built[n] = out
    return out
