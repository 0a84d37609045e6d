"""The PMBM map filter of paper §III.B for a batch of particles (vehicle states).

Per particle the map is a Poisson multi-Bernoulli mixture.  The Poisson part (undetected
landmarks) is represented by the measurement-driven birth of :mod:`slam5g.frontend.birth`; the MBM is
track-oriented: every cluster that is not explained otherwise starts a track, each track has one
Bernoulli (or none, -1) in each global hypothesis, and a particle's global hypotheses are a table
(H, T) of rows of the shared :class:`~slam5g.frontend.bernoulli.Bernoullis` store with log weights (H,).

An update (paper §III.B "Map update") computes, as batches over all Bernoullis and clusters, the
misdetection and detection cases, the newborns and the BS terms; then, per particle and prior
global hypothesis h, Murty's algorithm ranks the assignments of the clusters to the BS, to h's
landmarks or to new landmarks on the cost matrix

    cost[j, BS]      = -(log l_BS(Z_j) - log l_BS,miss)
    cost[j, track t] = -(log l_t,det(Z_j) - log l_t,miss)
    cost[j, new j]   = -log(c(Z_j) + ρ_U(Z_j))          (other new columns forbidden)

and a posterior hypothesis (h, A) weighs w_h Π_t l_t,miss l_BS,miss exp(-cost(A)).  The particle's
likelihood (paper §III.B "Vehicle update") is the sum of these weights.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.assignment import kbest_iter
from slam5g.frontend.bernoulli import AssociationLog, Bernoullis
from slam5g.frontend.birth import newborn_gaussians, newborns
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.sensor import StepClusters
from slam5g.frontend.update import bs_detections, detect, detection_probabilities, misdetect

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: log l_miss is floored here: a Bernoulli that cannot be missed (r = 1, p_D = 1) makes every
#: hypothesis that misses it weigh e^-690 relative to the others instead of breaking the costs.
LOG_MISS_FLOOR = -690.0


class FilterError(RuntimeError):
    """The filter cannot explain the data (every association is impossible)."""


@dataclass(frozen=True, eq=False)
class GlobalHypotheses:
    """A particle's global hypotheses: (H, T) Bernoulli rows (-1: no landmark), log weights (H,)
    normalised to log-sum-exp 0, and for each hypothesis the last node of its BS detections in
    the association log (H,) (-1: none yet), which the smoother needs for its LOS factors."""

    table: Index
    log_weight: Array
    bs_history: Index

    @classmethod
    def initial(cls) -> GlobalHypotheses:
        return cls(np.zeros((1, 0), dtype=np.int64), np.zeros(1), np.full(1, -1, np.int64))

    @property
    def best(self) -> int:
        return int(np.argmax(self.log_weight))


@dataclass(frozen=True)
class Landmark:
    """One landmark of a map estimate: its most likely type and that type's Gaussian.

    Attributes
    ----------
    type : SM, MR, VR or SP.
    position : (3,) VA (or scatter point) [m].
    cov : (3, 3) [m²].
    existence : r.
    type_weights : w_m over the filter's types.
    history : ((step, cluster index), ...) of every detection, oldest first.
    """

    type: str
    position: tuple[float, float, float]
    cov: tuple[tuple[float, ...], ...]
    existence: float
    type_weights: tuple[float, ...]
    history: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class UpdateStats:
    """What one update did, for diagnostics: hypotheses and Bernoullis after it."""

    hypotheses: int
    bernoullis: int
    assignments: int


class PmbmFilter:
    """PMBM map filters for N particles, sharing one Bernoulli store.

    Parameters
    ----------
    params : filter parameters (:meth:`PmbmParams.from_config`).
    particles : N.
    """

    def __init__(self, params: PmbmParams, particles: int = 1) -> None:
        if particles < 1:
            raise ValueError(f"PmbmFilter: particles is {particles}, expected >= 1")
        self.params = params
        self.bernoullis = Bernoullis.empty(len(params.types))
        self.hypotheses = [GlobalHypotheses.initial() for _ in range(particles)]
        self.log = AssociationLog()
        self.last = UpdateStats(particles, 0, 0)

    @property
    def particles(self) -> int:
        return len(self.hypotheses)

    def predict(self) -> None:
        """Map prediction: r <- p_S r (landmarks do not move; hypothesis weights unchanged)."""
        self.bernoullis = self.bernoullis.with_existence(
            self.bernoullis.existence * self.params.survival_probability
        )

    def step(self, k: int, clusters: StepClusters, state: Array) -> tuple[Landmark, ...]:
        """One step of the map filter of a single vehicle at the known ``state`` (7,): the
        prediction, the update with the clusters of step k, and the map of the best global
        hypothesis (the estimate of docs/pmbm.md §Outputs)."""
        if self.particles != 1:
            raise ValueError(f"PmbmFilter.step: the filter has {self.particles} particles, expected 1")
        self.predict()
        self.update(k, clusters, np.asarray(state, dtype=float)[None])
        return tuple(self.landmarks())

    def update(self, k: int, clusters: StepClusters, states: Array) -> Array:
        """Update every particle's map with the clusters of step k at its state (N, 7).

        Returns
        -------
        (N,) log Σ_h l^{n,h}, the log-likelihood of the step's clusters for each particle; -inf
        where no association is possible (that particle keeps its prior map).
        """
        states = np.asarray(states, dtype=float).reshape(self.particles, 7)
        p = self.params
        store = self.bernoullis
        row_states = states[store.particle]
        p_d = detection_probabilities(p, store.mean, row_states)
        miss = misdetect(store.existence, store.type_weights, p_d)
        log_miss = np.maximum(miss.log_weight, LOG_MISS_FLOOR)
        det = detect(p, store.existence, store.type_weights, store.mean, store.cov, row_states, p_d, clusters)
        born = newborns(p, clusters, states)
        bs_log, bs_miss = bs_detections(p, k, clusters, states)
        bs_miss = max(bs_miss, LOG_MISS_FLOOR)

        n_rows, n_clusters = len(store), clusters.count
        tables: list[Index] = []
        weights: list[Array] = []
        bs_links: list[tuple[Index, Index]] = []  # per particle: (parent node, cluster or -1) per hypothesis
        log_likelihood = np.empty(self.particles)
        assignments = 0
        for n, prior in enumerate(self.hypotheses):
            costs, bases = _cost_matrices(
                prior, det.log_weight, log_miss, bs_log[n], bs_miss, born.log_weight[n]
            )
            chosen, log_likelihood[n] = _enumerate(
                costs, bases, p.kbest, p.max_hypotheses, math.log(p.prune_weight)
            )
            if not chosen:
                tables.append(np.full((len(prior.log_weight), prior.table.shape[1]), -1, np.int64))
                weights.append(prior.log_weight)
                bs_links.append((prior.bs_history, np.full(len(prior.log_weight), -1, np.int64)))
                continue
            assignments += len(chosen)
            tables.append(_child_keys(prior, chosen, n, n_rows, n_clusters))
            weights.append(np.array([w for w, _, _ in chosen]))
            bs_links.append(_bs_links(prior, chosen))
        if self.particles == 1 and not np.isfinite(log_likelihood[0]):
            raise FilterError(
                f"step {k}: no association of its {n_clusters} clusters is possible "
                f"(sizes {clusters.size.tolist()}); check the likelihood table and the clutter model"
            )
        dead = ~np.isfinite(log_likelihood)
        self._materialise(k, tables, weights, bs_links, miss, det, born, dead, clusters, states)
        self.last = UpdateStats(
            sum(len(h.log_weight) for h in self.hypotheses), len(self.bernoullis), assignments
        )
        return log_likelihood

    def _materialise(self, k, tables, weights, bs_links, miss, det, born, dead, clusters, states) -> None:
        """Turn child keys into the new Bernoulli store and the new hypothesis tables, then prune."""
        store, p = self.bernoullis, self.params
        n_rows, n_clusters = len(store), born.existence.shape[1]
        keys = np.unique(
            np.concatenate([t.ravel() for t, d in zip(tables, dead, strict=True) if not d] + [[-1]])
        )
        keys = keys[keys >= 0]
        # a newborn below min_existence is pruned below anyway; it is not stored at all, so that no
        # Gaussian is conditioned for it (a LOS path's newborn has r = 0 and its VA at the BS)
        births = keys >= n_rows + n_rows * n_clusters
        b_n, b_j = np.divmod(keys[births] - n_rows - n_rows * n_clusters, max(n_clusters, 1))
        weak = np.zeros(len(keys), bool)
        weak[births] = born.existence[b_n, b_j] < p.min_existence
        keys = keys[~weak]
        is_miss = keys < n_rows
        is_det = (keys >= n_rows) & (keys < n_rows + n_rows * n_clusters)
        is_birth = keys >= n_rows + n_rows * n_clusters
        m_src = keys[is_miss]
        d_src, d_j = np.divmod(keys[is_det] - n_rows, n_clusters)
        b_n, b_j = np.divmod(keys[is_birth] - n_rows - n_rows * n_clusters, n_clusters)
        missed = Bernoullis(
            store.particle[m_src],
            miss.existence[m_src],
            miss.type_weights[m_src],
            store.mean[m_src],
            store.cov[m_src],
            store.history[m_src],
        )
        detected = Bernoullis(
            store.particle[d_src],
            np.ones(len(d_src)),
            det.type_weights[d_src, d_j],
            det.mean[d_src, d_j],
            det.cov[d_src, d_j],
            self.log.extend(k, d_j, store.history[d_src]),
        )
        born_mean, born_cov = newborn_gaussians(p, clusters, states[b_n], b_j)
        newborn = Bernoullis(
            b_n,
            born.existence[b_n, b_j],
            born.type_weights[b_n, b_j],
            born_mean,
            born_cov,
            self.log.extend(k, b_j, np.full(len(b_j), -1, np.int64)),
        )
        # keys are sorted, and the three groups are contiguous in this order
        new_store = Bernoullis.concatenate([missed, detected, newborn])
        bs_nodes = self._bs_nodes(k, [b for b, d in zip(bs_links, dead, strict=True) if not d])
        hypotheses = []
        for n, (table, log_w) in enumerate(zip(tables, weights, strict=True)):
            if dead[n]:
                hypotheses.append(self.hypotheses[n])
                continue
            found = np.searchsorted(keys, np.maximum(table, 0)).clip(max=max(len(keys) - 1, 0))
            stored = (table >= 0) & (keys[found] == table) if len(keys) else np.zeros(table.shape, bool)
            rows = np.where(stored, found, -1)
            alive = rows >= 0
            alive[alive] = new_store.existence[rows[alive]] >= p.min_existence
            hypotheses.append(_tidy(np.where(alive, rows, -1), log_w, next(bs_nodes)))
        self._compact(new_store, store, hypotheses, dead)

    def _bs_nodes(self, k: int, links: list[tuple[Index, Index]]):
        """Association-log nodes of the BS detections of step k: one node per distinct (parent,
        cluster), so that equal histories stay equal; yields each particle's (H,) node ids."""
        parents = np.concatenate([p for p, _ in links] + [np.empty(0, np.int64)])
        clusters = np.concatenate([c for _, c in links] + [np.empty(0, np.int64)])
        detected = clusters >= 0
        pairs, inverse = np.unique(
            np.column_stack([parents[detected], clusters[detected]]), axis=0, return_inverse=True
        )
        created = self.log.extend(k, pairs[:, 1], pairs[:, 0])
        nodes = parents.copy()
        nodes[detected] = created[inverse.reshape(-1)]
        start = 0
        for p, _ in links:
            yield nodes[start : start + len(p)]
            start += len(p)

    def _compact(self, new_store: Bernoullis, old_store: Bernoullis, hypotheses, dead) -> None:
        """Keep only the referenced Bernoulli rows (and association nodes), renumbering tables.

        Particles without any possible association (``dead``) keep their prior hypotheses, whose
        rows are those of ``old_store``.
        """
        offset = len(new_store)
        merged = Bernoullis.concatenate([new_store, old_store]) if dead.any() else new_store
        fixed = []
        for n, hyp in enumerate(hypotheses):
            table = hyp.table
            if dead[n]:
                table = np.where(table >= 0, table + offset, -1)
            fixed.append(GlobalHypotheses(table, hyp.log_weight, hyp.bs_history))
        used = np.unique(np.concatenate([h.table.ravel() for h in fixed] + [[-1]]))
        used = used[used >= 0]
        renumber = np.full(len(merged), -1, np.int64)
        renumber[used] = np.arange(len(used))
        compact = merged.take(used)
        bs = np.concatenate([h.bs_history for h in fixed])
        kept = self.log.compact(np.concatenate([compact.history, bs]))
        history, bs = kept[: len(compact)], kept[len(compact) :]
        self.bernoullis = Bernoullis(
            compact.particle, compact.existence, compact.type_weights, compact.mean, compact.cov, history
        )
        self.hypotheses = []
        start = 0
        for h in fixed:
            table = np.where(h.table >= 0, renumber[np.maximum(h.table, 0)], -1)
            self.hypotheses.append(
                GlobalHypotheses(table, h.log_weight, bs[start : start + len(h.log_weight)])
            )
            start += len(h.log_weight)

    def best_rows(self) -> tuple[Index, Index]:
        """The Bernoulli rows of every particle's best global hypothesis: (particle, row) pairs."""
        particle, rows = [], []
        for n, hyp in enumerate(self.hypotheses):
            r = hyp.table[hyp.best]
            r = r[r >= 0]
            particle.append(np.full(len(r), n, np.int64))
            rows.append(r)
        return np.concatenate(particle + [np.empty(0, np.int64)]), np.concatenate(
            rows + [np.empty(0, np.int64)]
        )

    def select(self, indices: Index) -> None:
        """Resampling: new particle p gets a copy of the map of old particle ``indices[p]``.

        Rows are duplicated per new particle (each particle's rows are updated at its own state);
        association histories are immutable and stay shared.
        """
        cache: dict[int, tuple[Index, Index]] = {}
        rows, owners, hypotheses = [], [], []
        offset = 0
        for p, i in enumerate(np.asarray(indices).tolist()):
            if i not in cache:
                table = self.hypotheses[i].table
                used, inverse = np.unique(table[table >= 0], return_inverse=True)
                relative = np.full(table.shape, -1, np.int64)
                relative[table >= 0] = inverse
                cache[i] = (used, relative)
            used, relative = cache[i]
            rows.append(used)
            owners.append(np.full(len(used), p, np.int64))
            old = self.hypotheses[i]
            hypotheses.append(
                GlobalHypotheses(
                    np.where(relative >= 0, relative + offset, -1), old.log_weight, old.bs_history
                )
            )
            offset += len(used)
        store = self.bernoullis.take(np.concatenate(rows + [np.empty(0, np.int64)]))
        self.bernoullis = Bernoullis(
            np.concatenate(owners + [np.empty(0, np.int64)]),
            store.existence,
            store.type_weights,
            store.mean,
            store.cov,
            store.history,
        )
        self.hypotheses = hypotheses

    def bs_detections(self, particle: int = 0, hypothesis: int | None = None) -> list[tuple[int, int]]:
        """The (step, cluster) detections of the BS in one global hypothesis (default: the best)."""
        hyp = self.hypotheses[particle]
        h = hyp.best if hypothesis is None else hypothesis
        return self.log.history(int(hyp.bs_history[h]))

    def landmarks(
        self, particle: int = 0, hypothesis: int | None = None, min_existence: float | None = None
    ) -> list[Landmark]:
        """The map of one global hypothesis (default: the best) of one particle (docs/pmbm.md §Outputs):
        the Bernoullis with existence >= ``min_existence`` (default ``estimate_existence``)."""
        hyp = self.hypotheses[particle]
        h = hyp.best if hypothesis is None else hypothesis
        threshold = self.params.estimate_existence if min_existence is None else min_existence
        out = []
        for row in hyp.table[h]:
            if row < 0 or self.bernoullis.existence[row] < threshold:
                continue
            w = self.bernoullis.type_weights[row]
            t = int(np.argmax(w))
            out.append(
                Landmark(
                    type=self.params.types[t],
                    position=tuple(float(x) for x in self.bernoullis.mean[row, t]),
                    cov=tuple(tuple(float(x) for x in r) for r in self.bernoullis.cov[row, t]),
                    existence=float(self.bernoullis.existence[row]),
                    type_weights=tuple(float(x) for x in w),
                    history=tuple(self.log.history(int(self.bernoullis.history[row]))),
                )
            )
        return out


def _cost_matrices(
    prior: GlobalHypotheses, det_log: Array, log_miss: Array, bs_log: Array, bs_miss: float, birth_log: Array
) -> tuple[list[Array], Array]:
    """Per prior hypothesis: the assignment cost matrix (J, 1 + T_h + J) and the base log weight."""
    n_clusters = len(birth_log)
    costs, bases = [], np.empty(len(prior.log_weight))
    eye = np.arange(n_clusters)
    for h, rows in enumerate(prior.table):
        rows = rows[rows >= 0]
        cost = np.full((n_clusters, 1 + len(rows) + n_clusters), np.inf)
        cost[:, 0] = -(bs_log - bs_miss)
        cost[:, 1 : 1 + len(rows)] = -(det_log[rows].T - log_miss[rows])
        cost[eye, 1 + len(rows) + eye] = -birth_log
        costs.append(np.where(np.isnan(cost), np.inf, cost))
        bases[h] = prior.log_weight[h] + log_miss[rows].sum() + bs_miss
    return costs, bases


def _enumerate(
    costs: list[Array], bases: Array, kbest: int, cap: int, log_prune: float
) -> tuple[list[tuple[float, int, Index]], float]:
    """k-best assignments of every prior hypothesis, with early termination.

    First the best assignment of each prior hypothesis; then, per hypothesis, further ones while
    they weigh at least ``exp(log_prune)`` times the overall best, up to ``kbest`` each.  Returns
    the ``cap`` heaviest (log weight, prior hypothesis, assignment) and the log of the summed
    weight of everything enumerated.
    """
    streams = [kbest_iter(c) for c in costs]
    found: list[tuple[float, int, Index]] = []
    for h, stream in enumerate(streams):
        first = next(stream, None)
        if first is not None:
            found.append((bases[h] - first[1], h, first[0]))
    if not found:
        return [], -math.inf
    threshold = max(w for w, _, _ in found) + log_prune
    for w0, h, _ in list(found):
        if w0 < threshold:
            continue
        for assignment, total in itertools.islice(streams[h], kbest - 1):
            w = bases[h] - total
            if w < threshold:
                break
            found.append((w, h, assignment))
    log_total = _log_sum(np.array([w for w, _, _ in found]))
    kept = sorted((f for f in found if f[0] >= threshold), key=lambda f: -f[0])[:cap]
    return kept, log_total


def _child_keys(prior: GlobalHypotheses, chosen, particle: int, n_rows: int, n_clusters: int) -> Index:
    """The rows of the posterior hypotheses as keys: a missed row s is s; row s detected by
    cluster j is n_rows + s J + j; the newborn of (particle, j) is n_rows (1 + J) + particle J + j;
    -1 is no landmark.  Columns: the prior's tracks, then one new track per cluster."""
    n_tracks = prior.table.shape[1]
    out = np.full((len(chosen), n_tracks + n_clusters), -1, np.int64)
    birth_base = n_rows + n_rows * n_clusters + particle * n_clusters
    for i, (_, h, assignment) in enumerate(chosen):
        rows = prior.table[h]
        present = np.flatnonzero(rows >= 0)
        out[i, present] = rows[present]
        col = assignment - 1  # 0..T_h-1: a track of h; T_h..T_h+J-1: new; -1: the BS
        to_track = (col >= 0) & (col < len(present))
        j = np.flatnonzero(to_track)
        tracks = present[col[to_track]]
        out[i, tracks] = n_rows + rows[tracks] * n_clusters + j
        new = np.flatnonzero(col >= len(present))
        out[i, n_tracks + new] = birth_base + new
    return out


def _log_sum(values: Array) -> float:
    """log Σ exp(values) of a small 1-D array (scipy's logsumexp has a large fixed cost per call,
    which this hot path pays once per particle and hypothesis)."""
    top = float(np.max(values))
    if not math.isfinite(top):
        return top
    return top + math.log(float(np.sum(np.exp(values - top))))


def _tidy(table: Index, log_weight: Array, bs_history: Index) -> GlobalHypotheses:
    """Drop tracks that no hypothesis has, merge identical hypotheses (same landmarks and the same
    BS detections), normalise the weights."""
    table = table[:, np.any(table >= 0, axis=0)]
    if len(table) == 1:
        return GlobalHypotheses(table, np.zeros(1), bs_history)
    unique, inverse = np.unique(np.column_stack([table, bs_history]), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    merged = np.full(len(unique), -math.inf)
    np.logaddexp.at(merged, inverse, log_weight)
    merged -= _log_sum(merged)
    return GlobalHypotheses(unique[:, :-1], merged, unique[:, -1])


def _bs_links(prior: GlobalHypotheses, chosen) -> tuple[Index, Index]:
    """Per posterior hypothesis: the prior's BS node and the cluster assigned to the BS (-1)."""
    parents = np.array([prior.bs_history[h] for _, h, _ in chosen], dtype=np.int64)
    clusters = np.array(
        [int(np.flatnonzero(a == 0)[0]) if np.any(a == 0) else -1 for _, _, a in chosen], dtype=np.int64
    )
    return parents, clusters
