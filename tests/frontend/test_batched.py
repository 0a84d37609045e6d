"""The batched update of single-assignment particles against Murty's path, and the batched
resampling against one particle at a time (docs/pmbm.md §Cost)."""

import itertools
import math

import numpy as np
import pytest
from slam_runs import assert_identical, run_slam

from slam5g.frontend.bernoulli import Bernoullis
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.frontend.pmbm import (
    GlobalHypotheses,
    PmbmFilter,
    _bs_links,
    _child_keys,
    _cost_matrices,
    _enumerate,
    _Fragments,
    _single_assignments,
)
from slam5g.frontend.proposal import _greedy
from slam5g.model.likelihood import TABLE_I, ClutterModel

BS = (0.0, 0.0, 40.0)


def random_problem(rng, particles=60, clusters=4, tracks=6):
    """Particles with disjoint Bernoulli rows; each cluster is gated to a few tracks, with costs
    that are sometimes clear-cut and sometimes close (ambiguous)."""
    n_rows = particles * tracks
    det_log = np.full((n_rows, clusters), -np.inf)
    hypotheses = []
    for n in range(particles):
        rows = n * tracks + np.arange(tracks)
        spread = 30.0 if rng.random() < 0.7 else 1.0
        for j in range(clusters):
            near = rng.choice(rows, size=rng.integers(0, 3), replace=False)
            det_log[near, j] = rng.normal(5.0, spread, len(near))
        table = rows[None, :].copy()
        table[0, rng.random(tracks) < 0.2] = -1  # tracks absent from the hypothesis
        if rng.random() < 0.15:  # two prior hypotheses: never batched
            hypotheses.append(
                GlobalHypotheses(np.vstack([table, rows]), np.log([0.3, 0.7]), np.array([-1, 3]))
            )
        else:
            hypotheses.append(
                GlobalHypotheses(table, np.array([rng.normal(0.0, 1e-3)]), np.array([n % 5 - 1]))
            )
    log_miss = -rng.exponential(1.0, n_rows)
    bs_log = np.where(
        rng.random((particles, clusters)) < 0.3, rng.normal(8.0, 6.0, (particles, clusters)), -np.inf
    )
    birth_log = rng.normal(-8.0, 3.0, (particles, clusters))
    return hypotheses, det_log, log_miss, bs_log, math.log(0.1), birth_log, n_rows


def random_fragments(rng, n_rows, clusters):
    """Fragment columns: a few finite weights per cluster, sometimes close to a detection's."""
    log_weight = np.where(
        rng.random((n_rows, clusters)) < 0.1, rng.normal(4.0, 3.0, (n_rows, clusters)), -np.inf
    )
    return _Fragments(log_weight, -rng.exponential(0.3, n_rows))


@pytest.mark.parametrize("with_fragments", [False, True])
def test_single_assignments_are_what_murty_gives_bit_for_bit(rng, with_fragments):
    """The batched single-hypothesis path against Murty, with and without fragment columns (a
    fragment leaves its track's key as it is)."""
    params = PmbmParams(BS, TABLE_I, ClutterModel(1.0, (0.0, 600.0)), 0.9)
    hypotheses, det_log, log_miss, bs_log, bs_miss, birth_log, n_rows = random_problem(rng)
    clusters = birth_log.shape[1]
    frag = random_fragments(rng, n_rows, clusters) if with_fragments else None
    single = _single_assignments(
        hypotheses, det_log, log_miss, bs_log, bs_miss, birth_log, params, n_rows, frag
    )
    log_prune = math.log(params.prune_weight)
    assert 10 < len(single.particle) < len(hypotheses) - 10  # both paths are exercised
    fragment_taken = 0
    for i, n in enumerate(single.particle.tolist()):
        prior = hypotheses[n]
        costs, bases = _cost_matrices(prior, det_log, log_miss, bs_log[n], bs_miss, birth_log[n], frag)
        chosen, log_total = _enumerate(costs, bases, params.kbest, params.max_hypotheses, log_prune)
        assert len(chosen) == 1 and chosen[0][0] == single.log_weight[i] == log_total
        width = np.sum(prior.table[0] >= 0)
        fragment_taken += int(np.any((chosen[0][2] > width) & (chosen[0][2] <= 2 * width))) if frag else 0
        keys = _child_keys(prior, chosen, n, n_rows, clusters, frag is not None)[0]
        width = prior.table.shape[1]
        assert np.array_equal(keys[:width], single.keys[i, :width])
        assert np.all(single.keys[i, width : single.keys.shape[1] - clusters] == -1)
        assert np.array_equal(keys[width:], single.keys[i, -clusters:])
        parents, to_bs = _bs_links(prior, chosen)
        assert (parents[0], to_bs[0]) == (single.bs_parent[i], single.bs_cluster[i])
        # brute force: every other assignment weighs less than prune_weight times the best
        cost = costs[0]
        totals = sorted(
            float(cost[np.arange(clusters), list(cols)].sum())
            for cols in itertools.permutations(range(cost.shape[1]), clusters)
            if np.all(np.isfinite(cost[np.arange(clusters), list(cols)]))
        )
        assert len(totals) == 1 or bases[0] - totals[1] < single.log_weight[i] + log_prune
    assert fragment_taken > 5 if with_fragments else fragment_taken == 0


def test_batched_slam_equals_the_murty_path_bit_for_bit():
    particles = ParticleParams(particles=40)
    assert_identical(run_slam(3, particles, batched=True), run_slam(3, particles, batched=False))


def sequential_greedy(owner, d2, gate):
    """The greedy pass, one pair at a time."""
    rows, cols = np.nonzero(d2 <= gate)
    order = np.lexsort((d2[rows, cols], owner[rows]))
    taken, out = set(), []
    for r, c in zip(rows[order].tolist(), cols[order].tolist(), strict=True):
        if ("source", r) not in taken and (owner[r], c) not in taken:
            taken |= {("source", r), (owner[r], c)}
            out.append((r, c))
    return out


def test_greedy_association_in_rounds_is_the_sequential_greedy_pass(rng):
    for trial in range(300):
        owner = np.sort(rng.integers(0, 5, rng.integers(1, 30)))
        d2 = rng.exponential(3.0, (len(owner), rng.integers(1, 8)))
        if trial % 3 == 0:
            d2 = np.round(d2)  # ties are broken by the order of the pairs
        rows, cols = _greedy(owner, d2, 4.0)
        assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == sequential_greedy(owner, d2, 4.0)


def looped_select(pmbm, indices):
    """Resampling one new particle at a time: each copy holds its ancestor's referenced rows
    in increasing order (np.unique), its tables renumbered to them."""
    rows, owners, tables = [], [], []
    offset = 0
    for p, i in enumerate(indices.tolist()):
        table = pmbm.hypotheses[i].table
        used, inverse = np.unique(table[table >= 0], return_inverse=True)
        relative = np.full(table.shape, -1, np.int64)
        relative[table >= 0] = inverse.reshape(-1) + offset
        rows.append(used)
        owners.append(np.full(len(used), p))
        tables.append(relative)
        offset += len(used)
    return np.concatenate(rows), np.concatenate(owners), tables


def test_resampling_copies_the_maps_as_one_particle_at_a_time(rng):
    for _ in range(20):
        particles, n_rows = int(rng.integers(1, 12)), int(rng.integers(1, 40))
        pmbm = PmbmFilter(PmbmParams(BS, TABLE_I, ClutterModel(1.0, (0.0, 600.0)), 0.9), particles)
        pmbm.bernoullis = Bernoullis(
            rng.integers(0, particles, n_rows),
            rng.random(n_rows),
            rng.random((n_rows, 3)),
            rng.normal(size=(n_rows, 3, 3)),
            rng.normal(size=(n_rows, 3, 3, 3)),
            rng.integers(-1, 50, n_rows),
        )
        pmbm.hypotheses = [
            GlobalHypotheses(
                np.where(rng.random((h, t)) < 0.3, -1, rng.integers(0, n_rows, (h, t))),
                rng.normal(size=h),
                rng.integers(-1, 9, h),
            )
            for h, t in rng.integers(1, 4, (particles, 2)).tolist()
        ]
        pmbm.hypotheses[0] = GlobalHypotheses(
            np.full((1, 2), -1), np.zeros(1), np.full(1, -1)
        )  # an empty map
        indices = rng.integers(0, particles, particles)
        rows, owners, tables = looped_select(pmbm, indices)
        prior, store = list(pmbm.hypotheses), pmbm.bernoullis
        pmbm.select(indices)
        assert np.array_equal(pmbm.bernoullis.particle, owners)
        for field in ("existence", "type_weights", "mean", "cov", "history"):
            assert np.array_equal(getattr(pmbm.bernoullis, field), getattr(store, field)[rows])
        for h, table, i in zip(pmbm.hypotheses, tables, indices.tolist(), strict=True):
            assert np.array_equal(h.table, table)
            assert h.log_weight is prior[i].log_weight and h.bs_history is prior[i].bs_history
