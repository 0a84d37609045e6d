"""The island particle filter (slam5g.frontend.islands, docs/particles.md §Islands)."""

import math
import multiprocessing as mp

import numpy as np
import pytest

from slam5g.backend.filtering import filter_slam, run_island
from slam5g.catalog import load_scenario
from slam5g.frontend.hypotheses import BEST, Hypothesis, Selection
from slam5g.frontend.islands import (
    IslandRun,
    island_log_weights,
    island_sizes,
    pooled,
    pooled_hypotheses,
)
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams, SlamStep, weighted_estimate
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate


def test_island_sizes_cut_the_particles_evenly():
    assert island_sizes(10, 3) == [4, 3, 3]
    assert island_sizes(2000, 2) == [1000, 1000]
    assert island_sizes(5, 5) == [1] * 5
    with pytest.raises(ValueError, match="3 islands of 2 particles"):
        island_sizes(2, 3)
    with pytest.raises(ValueError, match="islands is 0"):
        ParticleParams(particles=10, islands=0)


def _hypothesis(log_weight, label, steps=2, copies=1, log_mass=None):
    return Hypothesis(log_weight, np.zeros((steps, 7)), (), ((1, label),), copies, log_mass)


def _fake_island(rng, n, evidences, label, degenerate=()):
    """An island of n particles over len(evidences) steps with random states and weights."""
    steps, states, log_weights = [], [], []
    for k, evidence in enumerate(evidences):
        s = np.tile(np.array([30.0, 60.0, 0.0, 0.0, 0.0, 1.0, 0.0]), (n, 1))
        s[:, [0, 1, 3, 6]] += rng.normal(0.0, 1.0, (n, 4))
        log_w = rng.normal(0.0, 1.0, n)
        log_w -= np.logaddexp.reduce(log_w)
        best = _hypothesis(float(log_w.max()) - 0.5, label, len(evidences))
        steps.append(
            SlamStep(
                k + 1,
                s[0],
                np.eye(4),
                (f"map {label}",),
                best,
                0.0,
                k == 0,
                k in degenerate,
                2.0 * n,
                evidence,
            )
        )
        states.append(s)
        log_weights.append(log_w)
    paths = rng.normal(0.0, 1.0, (len(evidences), n, 7))
    final = np.full(n, -math.log(n))
    return IslandRun(
        tuple(steps),
        tuple(states),
        tuple(log_weights),
        (_hypothesis(-0.1, label, len(evidences)), _hypothesis(-2.0, "shared", len(evidences), 3, -1.5)),
        paths,
        final,
        np.zeros((len(evidences), 7)),
        np.zeros((len(evidences), 4, 4)),
        (0.1,) * len(evidences),
        1.0,
    )


def test_pooled_particles_weigh_by_the_product_of_the_island_evidences():
    # by hand: particle (i, n) weighs (N_i / N) Π_t Ẑ_i^t ω_{i,n} in the pooled system
    rng = np.random.default_rng(3)
    evidences = [[-1.0, 0.5, -2.0], [-1.5, 1.5, -1.0], [0.0, -3.0, -0.5]]
    sizes = [4, 3, 3]
    runs = [_fake_island(rng, n, e, i) for i, (n, e) in enumerate(zip(sizes, evidences, strict=True))]
    lam = island_log_weights(runs)
    for k in range(3):
        island = np.array(sizes) / 10 * np.exp(np.sum(np.array(evidences)[:, : k + 1], axis=1))
        assert np.allclose(np.exp(lam[k]), island / island.sum(), rtol=1e-12)
        step = pooled(runs, BEST)[0][k]
        weights = np.concatenate([a * np.exp(r.log_weights[k]) for a, r in zip(island, runs, strict=True)])
        weights /= weights.sum()
        mean, cov = weighted_estimate(np.concatenate([r.states[k] for r in runs]), weights)
        assert np.allclose(step.mean, mean, rtol=1e-12) and np.allclose(step.cov, cov, rtol=1e-12)
        assert math.isclose(step.ess, 1.0 / np.sum(weights**2), rel_tol=1e-12)
        heaviest = np.argmax(weights)
        assert step.map == (f"map {np.searchsorted(np.cumsum(sizes), heaviest, side='right')}",)
        best = np.array(
            [
                math.log(a / island.sum()) + r.steps[k].best.log_weight
                for a, r in zip(island, runs, strict=True)
            ]
        )
        assert step.best.bs == ((1, int(np.argmax(best))),)
        assert math.isclose(step.best.log_weight, best.max(), rel_tol=1e-12)
        before = np.array(sizes) / 10 * np.exp(np.sum(np.array(evidences)[:, :k], axis=1))
        z = np.sum(before / before.sum() * np.exp(np.array(evidences)[:, k]))
        assert math.isclose(step.log_evidence, math.log(z), rel_tol=1e-12)
        assert step.resampled == (k == 0) and step.proposal_paths == pytest.approx(2.0 * (16 + 9 + 9) / 10)
    # the final trajectory: all islands' ancestral paths under the final weights
    _, _, trajectory, trajectory_cov = pooled(runs, BEST)
    weights = np.concatenate([np.full(n, a / n) for a, n in zip(np.exp(lam[-1]), sizes, strict=True)])
    paths = np.concatenate([r.paths for r in runs], axis=1)
    for k in range(3):
        mean, cov = weighted_estimate(paths[k], weights)
        assert np.allclose(trajectory[k], mean, rtol=1e-12) and np.allclose(
            trajectory_cov[k], cov, rtol=1e-12
        )


def test_island_weights_restart_uniform_when_every_evidence_vanishes():
    rng = np.random.default_rng(4)
    runs = [
        _fake_island(rng, 2, [-1.0, -math.inf, 0.0], 0, degenerate=(1,)),
        _fake_island(rng, 2, [0.0, -math.inf, -math.inf], 1, degenerate=(1, 2)),
    ]
    lam = np.exp(island_log_weights(runs))
    e = math.exp(-1.0)
    assert np.allclose(lam, [[e / (1 + e), 1 / (1 + e)], [0.5, 0.5], [1.0, 0.0]])
    steps = pooled(runs, BEST)[0]
    assert [s.degenerate for s in steps] == [False, True, False]


def test_pooled_hypotheses_merge_equal_associations_across_islands():
    rng = np.random.default_rng(5)
    runs = [_fake_island(rng, 2, [0.0, 0.0], 0), _fake_island(rng, 2, [0.0, math.log(3.0)], 1)]
    lam = island_log_weights(runs)[-1]  # 1/4, 3/4
    chosen = pooled_hypotheses(runs, lam, Selection(None))
    assert [h.bs for h in chosen] == [((1, 1),), ((1, 0),), ((1, "shared"),)]
    assert math.isclose(chosen[0].log_weight, math.log(0.75) - 0.1, rel_tol=1e-12)
    shared = chosen[2]
    assert shared.copies == 6 and math.isclose(shared.log_weight, math.log(0.75) - 2.0, rel_tol=1e-12)
    assert math.isclose(
        shared.log_mass, math.log(0.25 * math.exp(-1.5) + 0.75 * math.exp(-1.5)), rel_tol=1e-12
    )
    assert [h.bs for h in pooled_hypotheses(runs, lam, Selection(2))] == [((1, 1),), ((1, 0),)]


def _measurements(steps=5):
    scenario = load_scenario("paper").truncated(steps)
    return scenario.estimator, simulate(scenario, seed_stream(2, SIMULATOR_STREAM))


def test_one_island_pools_to_its_own_run():
    estimator, m = _measurements()
    params = PmbmParams.from_config(estimator, "all-paths")
    particles = ParticleParams(particles=30)
    every = run_island(m, estimator, params, particles, np.random.default_rng(7), Selection(None))
    best = run_island(m, estimator, params, particles, np.random.default_rng(7), BEST)
    steps, chosen, trajectory, trajectory_cov = pooled([every], BEST)
    for a, b in zip(steps, every.steps, strict=True):
        assert np.allclose(a.mean, b.mean, rtol=0, atol=1e-12) and np.allclose(
            a.cov, b.cov, rtol=0, atol=1e-15
        )
        assert a.map == b.map and a.best.structure() == b.best.structure()
        assert math.isclose(a.ess, b.ess, rel_tol=1e-12) and a.log_evidence == b.log_evidence
    assert np.allclose(trajectory, every.trajectory, rtol=0, atol=1e-12)
    assert np.allclose(trajectory_cov, every.trajectory_cov, rtol=0, atol=1e-15)
    (h,), (g,) = chosen, best.hypotheses
    assert h.structure() == g.structure() and h.copies == g.copies
    assert math.isclose(h.log_weight, g.log_weight, abs_tol=1e-12)
    assert math.isclose(h.log_mass, g.log_mass, abs_tol=1e-12)


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="islands run in processes by fork")
def test_islands_give_the_same_estimate_in_processes_and_in_turn():
    estimator, m = _measurements()
    params = PmbmParams.from_config(estimator, "specular")

    def estimate(islands, processes):
        particles = ParticleParams(particles=40, islands=islands)
        return filter_slam(m, estimator, params, particles, np.random.default_rng(8), processes=processes)

    one, turn, parallel = estimate(1, 1), estimate(2, 1), estimate(2, 2)
    for a, b in zip(turn.steps, parallel.steps, strict=True):
        assert np.array_equal(a.vehicle, b.vehicle) and np.array_equal(a.vehicle_cov, b.vehicle_cov)
        assert [e.type for e in a.map] == [e.type for e in b.map]
        assert all(np.array_equal(e.position, f.position) for e, f in zip(a.map, b.map, strict=True))
    assert np.array_equal(turn.final.trajectory, parallel.final.trajectory)
    assert turn.filter_run.selected[0].structure() == parallel.filter_run.selected[0].structure()
    assert turn.config["islands"] == 2 and "islands" not in one.config
    # two islands are another estimator than one filter: not the same draws
    assert not np.array_equal(one.final.trajectory, turn.final.trajectory)
