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
from slam5g.frontend.bernoulli import AssociationLog, Bernoullis, HistoryCache
from slam5g.frontend.birth import Newborns, birth_terms, newborn_gaussians, newborns
from slam5g.frontend.fragments import fragment_log_weights, fragments_modelled, void_log_weights
from slam5g.frontend.parallel import map_slices
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.sensor import StepClusters
from slam5g.frontend.update import Detections, bs_detections, detect, detection_probabilities, misdetect

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: log l_miss is floored here: a Bernoulli that cannot be missed (r = 1, p_D = 1) makes every
#: hypothesis that misses it weigh e^-690 relative to the others instead of breaking the costs.
LOG_MISS_FLOOR = -690.0

#: The association log is compacted once it holds more than LOG_SLACK times the nodes its last
#: compaction kept (and at least LOG_SLACK * LOG_MIN_NODES): its memory stays within that
#: factor of what is reachable, and a step rarely pays for the walk.
LOG_SLACK = 2
LOG_MIN_NODES = 2048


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
    """What one update did, for diagnostics: hypotheses and Bernoullis after it, the
    assignments it kept, and the clusters whose only explanation is a false cluster (clutter or
    a fragment: neither the BS, nor a landmark's detection, nor a newborn can have made them),
    per particle on average."""

    hypotheses: int
    bernoullis: int
    assignments: int
    clutter_only: float = 0.0


class PmbmFilter:
    """PMBM map filters for N particles, sharing one Bernoulli store.

    Parameters
    ----------
    params : filter parameters (:meth:`PmbmParams.from_config`).
    particles : N.
    threads : the batched maths of an update runs on slices of the Bernoullis and of the
        particles in this many threads (:mod:`slam5g.frontend.parallel`; the result does not
        depend on it).
    """

    def __init__(self, params: PmbmParams, particles: int = 1, threads: int = 1) -> None:
        if particles < 1:
            raise ValueError(f"PmbmFilter: particles is {particles}, expected >= 1")
        if threads < 1:
            raise ValueError(f"PmbmFilter: threads is {threads}, expected >= 1")
        self.params = params
        self.threads = threads
        self.bernoullis = Bernoullis.empty(len(params.types))
        self.hypotheses = [GlobalHypotheses.initial() for _ in range(particles)]
        self.log = AssociationLog()
        self.log_alive = 0  # nodes the association log kept at its last compaction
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
        # the scatter points of the diffuse paths, shared by each particle's landmarks and newborns
        shared = p.batched and p.variant == "all-paths"
        scatter = clusters.scatter_points(states, p.bs, self.threads) if shared else None
        det = Detections.concatenate(
            map_slices(
                lambda rows: detect(
                    p,
                    store.existence[rows],
                    store.type_weights[rows],
                    store.mean[rows],
                    store.cov[rows],
                    row_states[rows],
                    p_d[rows],
                    clusters,
                    store.particle[rows],
                    scatter,
                ),
                len(store),
                self.threads,
            )
        )
        born = Newborns.concatenate(
            map_slices(
                lambda part: newborns(p, clusters, states[part], None if scatter is None else scatter[part]),
                self.particles,
                self.threads,
            )
        )
        bs_log, bs_miss = bs_detections(p, k, clusters, states)
        bs_miss = max(bs_miss, LOG_MISS_FLOOR)
        frag = None
        if fragments_modelled(p) and len(store):
            void = void_log_weights(p, store.existence, store.type_weights, p_d)
            frag = _Fragments(
                fragment_log_weights(
                    p,
                    store.existence,
                    store.type_weights,
                    store.mean,
                    p_d,
                    states,
                    clusters,
                    store.particle,
                    void,
                    scatter,
                ),
                void,
            )

        n_rows, n_clusters = len(store), clusters.count
        single = (
            _single_assignments(
                self.hypotheses, det.log_weight, log_miss, bs_log, bs_miss, born.log_weight, p, n_rows, frag
            )
            if p.batched
            else _Single.none(n_clusters)
        )
        log_likelihood = np.empty(self.particles)
        log_likelihood[single.particle] = single.log_weight
        general: dict[int, _Posterior] = {}
        through_murty = np.ones(self.particles, bool)
        through_murty[single.particle] = False
        for n in np.flatnonzero(through_murty).tolist():
            prior = self.hypotheses[n]
            costs, bases = _cost_matrices(
                prior, det.log_weight, log_miss, bs_log[n], bs_miss, born.log_weight[n], frag
            )
            chosen, log_likelihood[n] = _enumerate(
                costs, bases, p.kbest, p.max_hypotheses, math.log(p.prune_weight)
            )
            if chosen:
                general[n] = _Posterior(
                    _child_keys(prior, chosen, n, n_rows, n_clusters, frag is not None),
                    np.array([w for w, _, _ in chosen]),
                    *_bs_links(prior, chosen),
                )
        if self.particles == 1 and not np.isfinite(log_likelihood[0]):
            options = np.vstack([bs_log[:1], det.log_weight, born.log_weight[:1]])
            reasons = [
                _unexplained(p, k, clusters, states[0], j, len(store))
                for j in np.flatnonzero(~np.isfinite(options).any(axis=0)).tolist()
            ]
            raise FilterError(
                f"step {k}: no association of its {n_clusters} clusters is possible "
                f"(sizes {clusters.size.tolist()}): {'; '.join(reasons) or 'no joint assignment'}; "
                "check the likelihood table and the clutter model"
            )
        self._materialise(k, single, general, miss, det, born, clusters, states, scatter)
        self.last = UpdateStats(
            sum(len(h.log_weight) for h in self.hypotheses),
            len(self.bernoullis),
            len(single.particle) + sum(len(g.log_weight) for g in general.values()),
            _clutter_only(bs_log, det.log_weight, store.particle, born, frag),
        )
        return log_likelihood

    def _materialise(
        self,
        k: int,
        single: _Single,
        general: dict[int, _Posterior],
        miss,
        det,
        born,
        clusters: StepClusters,
        states: Array,
        scatter: Array | None,
    ) -> None:
        """Turn child keys into the new Bernoulli store and the new hypothesis tables, then prune.

        Particles in neither ``single`` nor ``general`` had no possible association (dead) and
        keep their prior hypotheses."""
        store, p = self.bernoullis, self.params
        n_rows, n_clusters = len(store), born.existence.shape[1]
        keys = np.unique(
            np.concatenate([single.keys.ravel()] + [g.keys.ravel() for g in general.values()] + [[-1]])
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
        d_mean, d_cov = det.gaussians(d_src, d_j)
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
            d_mean,
            d_cov,
            self.log.extend(k, d_j, store.history[d_src]),
        )
        gaussians = map_slices(
            lambda t: newborn_gaussians(p, clusters, states[b_n[t]], b_j[t], b_n[t], scatter),
            len(b_n),
            self.threads,
        )
        born_mean = np.concatenate([mean for mean, _ in gaussians])
        born_cov = np.concatenate([cov for _, cov in gaussians])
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
        nodes = self._bs_nodes(
            k,
            np.concatenate([single.bs_parent] + [g.bs_parent for g in general.values()]),
            np.concatenate([single.bs_cluster] + [g.bs_cluster for g in general.values()]),
        )
        hypotheses: list[GlobalHypotheses | None] = [None] * self.particles
        rows = _rows_of(keys, single.keys, new_store.existence, p.min_existence)
        kept = rows >= 0
        pieces = _split(rows[kept], kept.sum(axis=1))
        for i, (n, piece) in enumerate(zip(single.particle.tolist(), pieces, strict=True)):
            hypotheses[n] = GlobalHypotheses(piece[None, :], np.zeros(1), nodes[i : i + 1])
        start = len(single.particle)
        for n, g in general.items():
            table = _rows_of(keys, g.keys, new_store.existence, p.min_existence)
            hypotheses[n] = _tidy(table, g.log_weight, nodes[start : start + len(g.log_weight)])
            start += len(g.log_weight)
        self._compact(new_store, store, hypotheses)

    def _bs_nodes(self, k: int, parents: Index, clusters: Index) -> Index:
        """Association-log nodes of the BS detections of step k, for posterior hypotheses with
        the BS nodes ``parents`` of their priors and the cluster each assigns to the BS (-1:
        none): one node per distinct (parent, cluster), so that equal histories stay equal."""
        detected = clusters >= 0
        # (parent, cluster) as one key, ordered as the pairs are (parents >= -1, 0 <= cluster < J)
        width = int(clusters.max(initial=0)) + 1
        keys, inverse = np.unique(parents[detected] * width + clusters[detected], return_inverse=True)
        parent, cluster = np.divmod(keys, width)
        created = self.log.extend(k, cluster, parent)
        nodes = parents.copy()
        nodes[detected] = created[inverse.reshape(-1)]
        return nodes

    def _compact(
        self, new_store: Bernoullis, old_store: Bernoullis, hypotheses: list[GlobalHypotheses | None]
    ) -> None:
        """Keep only the referenced Bernoulli rows, renumbering tables, and the referenced
        association nodes once the log has grown :data:`LOG_SLACK` times past what its last
        compaction kept (a compaction walks every history, one generation a pass; it renumbers
        the nodes in their order, so when it runs does not change any result).

        Particles without any possible association (``None``) keep their prior hypotheses, whose
        rows are those of ``old_store``.  The tables are renumbered as one flat array.
        """
        dead = [n for n, h in enumerate(hypotheses) if h is None]
        offset = len(new_store)
        merged = Bernoullis.concatenate([new_store, old_store]) if dead else new_store
        for n in dead:
            prior = self.hypotheses[n]
            table = np.where(prior.table >= 0, prior.table + offset, -1)
            hypotheses[n] = GlobalHypotheses(table, prior.log_weight, prior.bs_history)
        fixed = [h for h in hypotheses if h is not None]
        flat = np.concatenate([h.table.ravel() for h in fixed] + [np.empty(0, np.int64)])
        used = np.unique(flat[flat >= 0])
        renumber = np.full(len(merged), -1, np.int64)
        renumber[used] = np.arange(len(used))
        compact = merged.take(used)
        bs = np.concatenate([h.bs_history for h in fixed])
        nodes = np.concatenate([compact.history, bs])
        if len(self.log) > LOG_SLACK * max(self.log_alive, LOG_MIN_NODES):
            kept = self.log.compact(nodes)
            self.log_alive = len(self.log)
        else:  # dropping the unreachable nodes keeps the others' order, so it can wait
            kept = nodes
        history, bs = kept[: len(compact)], kept[len(compact) :]
        self.bernoullis = Bernoullis(
            compact.particle, compact.existence, compact.type_weights, compact.mean, compact.cov, history
        )
        flat = np.where(flat >= 0, renumber[np.maximum(flat, 0)], -1)
        tables = _split(flat, np.array([h.table.size for h in fixed], np.int64))
        weights = _split(bs, np.array([len(h.log_weight) for h in fixed], np.int64))
        self.hypotheses = [
            GlobalHypotheses(t.reshape(h.table.shape), h.log_weight, b)
            for h, t, b in zip(fixed, tables, weights, strict=True)
        ]

    def best_rows(self) -> tuple[Index, Index]:
        """The Bernoulli rows of every particle's best global hypothesis: (particle, row) pairs."""
        best = [h.table[0] if len(h.log_weight) == 1 else h.table[h.best] for h in self.hypotheses]
        rows = np.concatenate(best + [np.empty(0, np.int64)])
        particle = np.repeat(np.arange(self.particles), [len(r) for r in best])
        return particle[rows >= 0], rows[rows >= 0]

    def select(self, indices: Index) -> None:
        """Resampling: new particle p gets a copy of the map of old particle ``indices[p]``.

        Rows are duplicated per new particle (each particle's rows are updated at its own state);
        association histories are immutable and stay shared.  Each copy holds its ancestor's
        referenced rows in increasing order, its tables renumbered to them; done for all
        particles at once, with the rows keyed by (ancestor, row).
        """
        indices = np.asarray(indices, dtype=np.int64)
        old = self.hypotheses
        ancestors, which = np.unique(indices, return_inverse=True)
        tables = [old[a].table for a in ancestors.tolist()]
        size = np.array([t.size for t in tables], dtype=np.int64)
        flat = np.concatenate([t.ravel() for t in tables] + [np.empty(0, np.int64)])
        owner = np.repeat(np.arange(len(ancestors)), size)
        present = flat >= 0
        n_rows = max(len(self.bernoullis), 1)
        keys, position = np.unique(owner[present] * n_rows + flat[present], return_inverse=True)
        count = np.bincount(keys // n_rows, minlength=len(ancestors))
        start = np.cumsum(count) - count
        relative = np.full(len(flat), -1, np.int64)
        relative[present] = position.reshape(-1) - start[owner[present]]
        # the copies, in the order of the new particles: rows, then the flattened tables
        copies, flat_copies = count[which], size[which]
        offset, flat_offset = np.cumsum(copies) - copies, np.cumsum(flat_copies) - flat_copies
        rows = keys[np.repeat(start[which] - offset, copies) + np.arange(copies.sum())] % n_rows
        flat_start = np.cumsum(size) - size
        table = relative[
            np.repeat(flat_start[which] - flat_offset, flat_copies) + np.arange(flat_copies.sum())
        ]
        table = np.where(table >= 0, table + np.repeat(offset, flat_copies), -1)
        store = self.bernoullis.take(rows)
        self.bernoullis = Bernoullis(
            np.repeat(np.arange(len(indices)), copies),
            store.existence,
            store.type_weights,
            store.mean,
            store.cov,
            store.history,
        )
        self.hypotheses = [
            GlobalHypotheses(t.reshape(old[i].table.shape), old[i].log_weight, old[i].bs_history)
            for i, t in zip(indices.tolist(), _split(table, flat_copies), strict=True)
        ]

    def bs_detections(
        self,
        particle: int = 0,
        hypothesis: int | None = None,
        cache: HistoryCache | None = None,
    ) -> tuple[tuple[int, int], ...]:
        """The (step, cluster) detections of the BS in one global hypothesis (default: the best);
        ``cache`` as for :meth:`AssociationLog.history`."""
        hyp = self.hypotheses[particle]
        h = hyp.best if hypothesis is None else hypothesis
        return self.log.history(int(hyp.bs_history[h]), cache)

    def landmarks(
        self, particle: int = 0, hypothesis: int | None = None, min_existence: float | None = None
    ) -> list[Landmark]:
        """The map of one global hypothesis (default: the best) of one particle (docs/pmbm.md §Outputs):
        the Bernoullis with existence >= ``min_existence`` (default ``estimate_existence``)."""
        hyp = self.hypotheses[particle]
        h = hyp.best if hypothesis is None else hypothesis
        threshold = self.params.estimate_existence if min_existence is None else min_existence
        store = self.bernoullis
        rows = hyp.table[h]
        rows = rows[rows >= 0]
        rows = rows[store.existence[rows] >= threshold]
        weights = store.type_weights[rows]
        best = np.argmax(weights, axis=1)
        return [
            Landmark(
                type=self.params.types[t],
                position=tuple(position),
                cov=tuple(tuple(r) for r in cov),
                existence=existence,
                type_weights=tuple(w),
                history=self.log.history(node),
            )
            for t, position, cov, existence, w, node in zip(
                best.tolist(),
                store.mean[rows, best].tolist(),
                store.cov[rows, best].tolist(),
                store.existence[rows].tolist(),
                weights.tolist(),
                store.history[rows].tolist(),
                strict=True,
            )
        ]


@dataclass(frozen=True, eq=False)
class _Posterior:
    """A particle's posterior hypotheses before materialisation: child keys (H, W)
    (:func:`_child_keys`), log weights (H,), and per hypothesis its prior's BS node and the
    cluster it assigns to the BS (-1: none)."""

    keys: Index
    log_weight: Array
    bs_parent: Index
    bs_cluster: Index


@dataclass(frozen=True, eq=False)
class _Fragments:
    """The fragment columns of a step (:mod:`slam5g.frontend.fragments`): log l_F of every
    Bernoulli and cluster (S, J), and log of each Bernoulli's no-fragment probability (S,)."""

    log_weight: Array
    void: Array


@dataclass(frozen=True, eq=False)
class _Single:
    """Particles whose update has exactly one posterior hypothesis (:func:`_single_assignments`):
    their indices (P,), its child keys (P, W) padded with -1, its log weight (the particle's
    log-likelihood) (P,), its prior's BS node and the cluster it assigns to the BS (P,)."""

    particle: Index
    keys: Index
    log_weight: Array
    bs_parent: Index
    bs_cluster: Index

    @classmethod
    def none(cls, clusters: int) -> _Single:
        empty = np.empty(0, np.int64)
        return cls(empty, np.empty((0, clusters), np.int64), np.empty(0), empty, empty)


def _single_assignments(
    hypotheses: list[GlobalHypotheses],
    det_log: Array,
    log_miss: Array,
    bs_log: Array,
    bs_miss: float,
    birth_log: Array,
    params: PmbmParams,
    n_rows: int,
    fragments: _Fragments | None = None,
) -> _Single:
    """The particles whose update certainly keeps one posterior hypothesis, solved as one batch.

    A particle qualifies when it has one prior hypothesis and, in its cost matrix
    (:func:`_cost_matrices`), every cluster's cheapest column is finite, no two clusters' cheapest
    columns coincide, and every cluster's second-cheapest column costs more than
    -log(``prune_weight``) beyond its cheapest.  The row minima are then the optimal assignment
    A* (no assignment costs less than the sum of the row minima), and any other assignment
    changes some row, so it costs at least min_j gap_j more: its weight is below
    ``prune_weight`` times A*'s and Murty's enumeration (:func:`_enumerate`) would stop after A*.
    With ``fragments`` every track has a fragment column too (a fragment leaves its key as it is).
    The result is what :func:`_enumerate` and :func:`_child_keys` give (the same sums in the
    same order, so bit for bit while the matrix has at most
    :data:`~slam5g.frontend.assignment.DIRECT_SIZE` entries; above, Murty adds up the totals of
    independent blocks, which can differ in the last bit).  The others go through Murty.
    """
    n_clusters = birth_log.shape[1]
    candidates = np.flatnonzero(np.array([len(h.log_weight) == 1 for h in hypotheses], bool))
    if n_clusters == 0 or len(candidates) == 0:
        return _Single.none(n_clusters)
    tables = [hypotheses[n].table[0] for n in candidates.tolist()]
    width = np.array([len(t) for t in tables], dtype=np.int64)
    n_cols = int(width.max())
    table = np.full((len(candidates), n_cols), -1, np.int64)
    table[np.arange(n_cols) < width[:, None]] = np.concatenate(tables)
    present = table >= 0
    n_present = present.sum(axis=1)
    column = np.argsort(~present, axis=1, kind="stable")  # the table columns of the present tracks first
    rows = np.take_along_axis(table, column, axis=1)
    valid = np.arange(n_cols) < n_present[:, None]
    safe = np.maximum(rows, 0)
    track_cost = -(det_log[safe] - log_miss[safe][..., None])  # (P, T, J)
    track_cost = np.where(valid[..., None], track_cost, np.inf).transpose(0, 2, 1)
    blocks = [-(bs_log[candidates] - bs_miss)[..., None], track_cost]
    if fragments is not None:
        fragment_cost = np.where(valid[..., None], -fragments.log_weight[safe], np.inf)
        blocks.append(fragment_cost.transpose(0, 2, 1))
    blocks.append(-birth_log[candidates][..., None])
    options = np.concatenate(blocks, axis=-1)  # (P, J, 1 + T (+ T) + 1): BS, tracks, fragments, new
    options = np.where(np.isnan(options), np.inf, options)
    choice = np.argmin(options, axis=-1)
    best = np.ascontiguousarray(np.take_along_axis(options, choice[..., None], axis=-1)[..., 0])
    with np.errstate(invalid="ignore"):  # inf - inf where a cluster has no finite column
        gap = np.partition(options, 1, axis=-1)[..., 1] - best
    new = choice == options.shape[-1] - 1
    code = np.where(new, -1 - np.arange(n_clusters), choice)  # new columns are distinct by construction
    code = np.sort(code, axis=1)
    distinct = np.all(code[:, 1:] != code[:, :-1], axis=1)
    total = best.sum(axis=1)  # row order, as Murty sums cost[rows, cols]
    miss_sum, void_sum = np.zeros(len(candidates)), np.zeros(len(candidates))
    for count in np.unique(n_present).tolist():  # equal lengths: the same pairwise sums as one row alone
        of = np.flatnonzero(n_present == count)
        miss_sum[of] = log_miss[rows[of, :count]].sum(axis=1)
        if fragments is not None:
            void_sum[of] = fragments.void[rows[of, :count]].sum(axis=1)
    log_weight0 = np.array([hypotheses[n].log_weight[0] for n in candidates.tolist()])
    base = log_weight0 + miss_sum + bs_miss
    if fragments is not None:
        base = base + void_sum
    weight = base - total
    ok = np.all(np.isfinite(best), axis=1) & distinct & np.isfinite(weight)
    if params.kbest > 1:
        margin = 1e-6 * (1.0 + np.abs(total) + np.abs(base))  # the rounding of Murty's own sums
        ok &= np.min(gap, axis=1) > -math.log(params.prune_weight) + margin
    keep = np.flatnonzero(ok)
    particle, table, rows, column, choice, new = (
        candidates[keep],
        table[keep],
        rows[keep],
        column[keep],
        choice[keep],
        new[keep],
    )
    keys = np.concatenate([table, np.full((len(keep), n_clusters), -1, np.int64)], axis=1)
    p_idx, j_idx = np.nonzero((choice >= 1) & (choice <= n_cols))
    track = choice[p_idx, j_idx] - 1
    keys[p_idx, column[p_idx, track]] = n_rows + rows[p_idx, track] * n_clusters + j_idx
    p_idx, j_idx = np.nonzero(new)
    keys[p_idx, n_cols + j_idx] = n_rows + n_rows * n_clusters + particle[p_idx] * n_clusters + j_idx
    to_bs = choice == 0
    bs_cluster = np.where(to_bs.any(axis=1), np.argmax(to_bs, axis=1), -1)
    bs_parent = np.array([hypotheses[n].bs_history[0] for n in particle.tolist()], dtype=np.int64)
    return _Single(particle, keys, weight[keep], bs_parent, bs_cluster)


def _split(values: NDArray, sizes: Index) -> list[NDArray]:
    """``values`` cut into consecutive pieces of ``sizes`` (views; np.split costs more per piece)."""
    ends = np.cumsum(sizes).tolist()
    return [values[a:b] for a, b in zip([0, *ends], ends, strict=False)]


def _rows_of(keys: Index, table: Index, existence: Array, min_existence: float) -> Index:
    """Child keys ``table`` (any shape) as rows of the new store (sorted ``keys``); -1 where the
    key is -1, was not stored, or its Bernoulli is below ``min_existence``."""
    found = np.searchsorted(keys, np.maximum(table, 0)).clip(max=max(len(keys) - 1, 0))
    stored = (table >= 0) & (keys[found] == table) if len(keys) else np.zeros(table.shape, bool)
    rows = np.where(stored, found, -1)
    alive = rows >= 0
    alive[alive] = existence[rows[alive]] >= min_existence
    return np.where(alive, rows, -1)


def _clutter_only(
    bs_log: Array, det_log: Array, particle: Index, born: Newborns, fragments: _Fragments | None = None
) -> float:
    """The mean number per particle of clusters that only a false cluster explains (UpdateStats):
    BS weight 0, no landmark's detection or fragment weight above 0, newborn existence 0, and a
    finite weight of the new-or-false option (bs_log, born (N, J); det_log (T, J) of rows of
    ``particle``)."""
    detected = np.zeros(bs_log.shape, bool)
    np.logical_or.at(detected, particle, np.isfinite(det_log))
    if fragments is not None:
        np.logical_or.at(detected, particle, np.isfinite(fragments.log_weight))
    only = ~np.isfinite(bs_log) & ~detected & (born.existence == 0) & np.isfinite(born.log_weight)
    return float(only.sum() / len(bs_log))


def _unexplained(params: PmbmParams, k: int, clusters: StepClusters, state: Array, j: int, rows: int) -> str:
    """What cannot explain cluster j of step k at ``state`` (every option's weight is 0): the
    BS, the landmarks, clutter and a newborn, with the factor that is 0 for each type."""
    size = int(clusters.size[j])
    if params.bs_detection_probability(k) == 0:
        bs = "the LOS is known blocked"
    elif params.variant == "all-paths" and not np.isfinite(params.likelihood["BS"].log_size(size)):
        bs = f"the BS row has {params.likelihood['BS'].min_paths} path"
    else:
        bs = "its weight underflows"
    paths = clusters.pairs(np.array([j]), np.array([0]), None)
    why = []
    for t, kind in enumerate(params.types):
        terms = birth_terms(params, kind, params.rows.take([t]), paths, state[None])
        zero = [
            name
            for name, value in (
                ("its VA is at the BS", terms.away),
                ("not visible", terms.visibility),
                (f"|Z| = {size} impossible", terms.size),
                ("d̂ underflows", terms.diffuse),
            )
            if not np.isfinite(value[0])
        ]
        why.append(f"{kind}: {', '.join(zero) or 'underflows'}")
    clutter = ""
    if params.log_clutter(clusters)[j] == -math.inf:
        no_fragments = "it has several paths and the likelihood table has no fragments"
        clutter = f"not clutter ({no_fragments if size > 1 else 'the clutter rate is 0'})"
    parts = [f"not the BS ({bs})", f"none of the {rows} landmarks' detections" if rows else "", clutter]
    return (
        f"cluster {j} ({size} paths, first TOA {clusters.first[j, 0]:.2f} m) is "
        + ", ".join(x for x in parts if x)
        + f", and no newborn ({'; '.join(why)})"
    )


def _cost_matrices(
    prior: GlobalHypotheses,
    det_log: Array,
    log_miss: Array,
    bs_log: Array,
    bs_miss: float,
    birth_log: Array,
    fragments: _Fragments | None = None,
) -> tuple[list[Array], Array]:
    """Per prior hypothesis: the assignment cost matrix (J, 1 + T_h + J), with ``fragments``
    (J, 1 + 2 T_h + J) (the BS, the tracks' detections, their fragments, the newborns), and the
    base log weight."""
    n_clusters = len(birth_log)
    costs, bases = [], np.empty(len(prior.log_weight))
    eye = np.arange(n_clusters)
    for h, rows in enumerate(prior.table):
        rows = rows[rows >= 0]
        t = len(rows)
        columns = t if fragments is None else 2 * t
        cost = np.full((n_clusters, 1 + columns + n_clusters), np.inf)
        cost[:, 0] = -(bs_log - bs_miss)
        cost[:, 1 : 1 + t] = -(det_log[rows].T - log_miss[rows])
        if fragments is not None:
            cost[:, 1 + t : 1 + columns] = -fragments.log_weight[rows].T
        cost[eye, 1 + columns + eye] = -birth_log
        costs.append(np.where(np.isnan(cost), np.inf, cost))
        bases[h] = prior.log_weight[h] + log_miss[rows].sum() + bs_miss
        if fragments is not None:
            bases[h] += fragments.void[rows].sum()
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


def _child_keys(
    prior: GlobalHypotheses, chosen, particle: int, n_rows: int, n_clusters: int, fragments: bool = False
) -> Index:
    """The rows of the posterior hypotheses as keys: a missed row s is s; row s detected by
    cluster j is n_rows + s J + j; the newborn of (particle, j) is n_rows (1 + J) + particle J + j;
    -1 is no landmark.  Columns: the prior's tracks, then one new track per cluster.  With
    ``fragments`` the cost matrices have a fragment column per track after the tracks' (a
    fragment leaves its track's key as it is)."""
    n_tracks = prior.table.shape[1]
    out = np.full((len(chosen), n_tracks + n_clusters), -1, np.int64)
    birth_base = n_rows + n_rows * n_clusters + particle * n_clusters
    for i, (_, h, assignment) in enumerate(chosen):
        rows = prior.table[h]
        present = np.flatnonzero(rows >= 0)
        out[i, present] = rows[present]
        # 0..T_h-1: a track of h; then T_h fragments (with ``fragments``); then J new; -1: the BS
        col = assignment - 1
        to_track = (col >= 0) & (col < len(present))
        j = np.flatnonzero(to_track)
        tracks = present[col[to_track]]
        out[i, tracks] = n_rows + rows[tracks] * n_clusters + j
        new = np.flatnonzero(col >= len(present) * (2 if fragments else 1))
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
