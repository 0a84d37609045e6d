"""The particle layer of SLAM: weights, resampling, the circular mean, the proposal's weight
correction, degeneracy, and the one-particle limit that is the mapping filter."""

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats
from support import BS, STATE

from slam5g.catalog import load_scenario
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import (
    ParticleParams,
    ParticleSlam,
    normalise_log_weights,
    systematic_resample,
    weighted_estimate,
)
from slam5g.frontend.pmbm import PmbmFilter
from slam5g.frontend.proposal import gaussian_posterior, log_gaussian, sample_gaussian
from slam5g.frontend.sensor import StepClusters
from slam5g.model.channel import los_channel, surface_channel
from slam5g.model.likelihood import TABLE_I, ClutterModel
from slam5g.model.simulate import seed_stream, simulate


def test_one_particle_at_the_truth_is_the_mapping_filter():
    scenario = load_scenario("paper")
    m = simulate(scenario, seed_stream(4, 0))
    params = PmbmParams.from_config(scenario.estimator, "all-paths")
    slam = ParticleSlam(
        params,
        ParticleParams(particles=1),
        np.asarray(scenario.vehicle.initial_state),
        np.zeros(4),
        np.zeros(4),
        scenario.dt,
        np.random.default_rng(0),
    )
    mapping = PmbmFilter(params)
    for step in m.steps:
        clusters = StepClusters.from_paths([c.paths for c in step.clusters])
        out = slam.step(step.k, clusters)
        mapping.predict()
        mapping.update(step.k, clusters, m.truth.trajectory[step.k - 1][None])
        np.testing.assert_array_equal(out.mean, m.truth.trajectory[step.k - 1])
        assert slam.map.landmarks(0) == mapping.landmarks(0)
        np.testing.assert_array_equal(slam.map.bernoullis.mean, mapping.bernoullis.mean)
        np.testing.assert_array_equal(slam.map.hypotheses[0].log_weight, mapping.hypotheses[0].log_weight)


def test_weights_do_not_depend_on_a_constant_added_to_every_log_likelihood(rng):
    log_w = rng.normal(0, 3, 500)
    log_l = rng.normal(-40, 10, 500)
    base, _ = normalise_log_weights(log_w + log_l)
    for c in (-1e5, -745.0, 0.0, 700.0, 1e5):
        shifted, degenerate = normalise_log_weights(log_w + log_l + c)
        assert not degenerate
        np.testing.assert_allclose(shifted, base, atol=1e-9)
    assert np.exp(base).sum() == pytest.approx(1.0)


def test_no_nan_when_every_likelihood_underflows():
    log_w, degenerate = normalise_log_weights(np.array([-np.inf, np.nan, -np.inf]))
    assert degenerate and np.all(np.isfinite(log_w)) and np.exp(log_w).sum() == pytest.approx(1.0)
    log_w, degenerate = normalise_log_weights(np.array([np.nan, -1e308, -np.inf]))
    assert not degenerate and np.exp(log_w)[1] == pytest.approx(1.0)


def test_the_filter_recovers_when_no_particle_can_explain_a_step():
    """A two-path cluster that no type, no clutter and not the BS can explain (all-paths)."""
    likelihood = TABLE_I.with_fields("MR", min_paths=5).with_fields("VR", min_paths=6)
    params = PmbmParams(tuple(BS), likelihood, ClutterModel(1.0, (0.0, 600.0)), 0.9)
    slam = ParticleSlam(
        params,
        ParticleParams(particles=50),
        STATE,
        np.full(4, 0.1),
        np.full(4, 0.1),
        0.5,
        np.random.default_rng(1),
    )
    z, _, _ = surface_channel(np.array([0.0, 200.0, 40.0]), STATE, BS)
    with pytest.warns(RuntimeWarning, match="every particle's likelihood vanished"):
        out = slam.step(1, StepClusters.from_paths([np.vstack([z, z + [1.0, 0, 0, 0, 0]])]))
    assert out.degenerate and np.all(np.isfinite(out.mean)) and np.all(np.isfinite(out.cov))
    assert np.all(np.isfinite(slam.log_weights))
    z_los, _, _ = los_channel(STATE, BS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        later = slam.step(2, StepClusters.from_paths([z_los[None]]))
    assert not later.degenerate


def test_systematic_resampling_is_unbiased(rng):
    n = 50
    weights = rng.dirichlet(np.full(n, 0.5))
    trials = 4000
    counts = np.array([np.bincount(systematic_resample(weights, rng), minlength=n) for _ in range(trials)])
    # each count is floor(N w) or ceil(N w): the low-variance property of systematic resampling
    assert np.all(counts >= np.floor(n * weights) - 1e-9) and np.all(counts <= np.ceil(n * weights) + 1e-9)
    # and its mean is N w (a z-test per index with the binomial-like spread of floor/ceil)
    frac = n * weights - np.floor(n * weights)
    se = np.sqrt(np.maximum(frac * (1 - frac), 1e-12) / trials)
    z = (counts.mean(axis=0) - n * weights) / se
    assert np.max(np.abs(z[frac > 0.01])) < 4.5


def test_circular_mean_across_plus_minus_pi():
    states = np.tile(STATE, (4, 1))
    states[:, 3] = [np.pi - 0.01, -np.pi + 0.01, np.pi - 0.03, -np.pi + 0.03]
    mean, cov = weighted_estimate(states, np.full(4, 0.25))
    assert abs(np.cos(mean[3]) + 1) < 1e-9 and abs(np.sin(mean[3])) < 1e-9  # ±π, not 0
    assert cov[2, 2] == pytest.approx(np.mean(np.array([0.01, 0.01, 0.03, 0.03]) ** 2))
    states[:, 3] += 6 * np.pi  # unwrapped headings keep their turn count
    mean, _ = weighted_estimate(states, np.full(4, 0.25))
    assert abs(mean[3] - 7 * np.pi) < 0.05


def test_informed_proposal_weight_correction_in_a_linear_gaussian_case(rng):
    """With a linear measurement the proposal is the exact posterior, and the corrected weight
    p(z | s) N(s; m, C) / q(s) equals the predictive likelihood N(z; H m, H C Hᵀ + R) for every
    draw."""
    m = np.array([1.0, -2.0, 0.3, 5.0])
    a = rng.normal(size=(4, 4))
    c = a @ a.T + 0.1 * np.eye(4)
    h = rng.normal(size=(5, 4))
    r = np.diag(rng.uniform(0.1, 1.0, 5))
    z = h @ m + rng.normal(size=5)
    mu, p = gaussian_posterior(m[None], c[None], (z - h @ m)[None], h[None], r[None], np.array([0]))
    gain = c @ h.T @ np.linalg.inv(h @ c @ h.T + r)
    np.testing.assert_allclose(mu[0], m + gain @ (z - h @ m), atol=1e-9)
    np.testing.assert_allclose(p[0], c - gain @ h @ c, atol=1e-9)
    s = sample_gaussian(rng, np.repeat(mu, 200, 0), np.repeat(p, 200, 0))
    log_lik = stats.multivariate_normal(np.zeros(5), r).logpdf(z - s @ h.T)
    corrected = log_lik + log_gaussian(s, m, c) - log_gaussian(s, mu, p)
    np.testing.assert_allclose(
        corrected, stats.multivariate_normal(h @ m, h @ c @ h.T + r).logpdf(z), atol=1e-8
    )
    assert np.std(log_gaussian(s, m, c) - log_gaussian(s, mu, p)) > 0.1  # the correction is not constant


def test_resampling_copies_maps_per_particle():
    scenario = load_scenario("paper")
    m = simulate(scenario, seed_stream(1, 0))
    slam = ParticleSlam(
        PmbmParams.from_config(scenario.estimator),
        ParticleParams(particles=3),
        np.asarray(scenario.vehicle.initial_state),
        np.full(4, 0.01),
        np.full(4, 0.01),
        scenario.dt,
        np.random.default_rng(0),
    )
    for step in m.steps[:2]:
        slam.step(step.k, StepClusters.from_paths([c.paths for c in step.clusters]))
    before = [slam.map.landmarks(i) for i in range(3)]
    slam.map.select(np.array([2, 2, 0]))
    after = [slam.map.landmarks(i) for i in range(3)]
    assert after == [before[2], before[2], before[0]]
    b = slam.map.bernoullis
    for p in range(3):
        rows = slam.map.hypotheses[p].table
        assert np.all(b.particle[rows[rows >= 0]] == p)


def test_particle_params_are_validated():
    with pytest.raises(ValueError, match="proposal"):
        ParticleParams(proposal="optimal")
    with pytest.raises(ValueError, match="resampling"):
        replace(ParticleParams(), resampling="multinomial")
    assert math.isclose(ParticleParams().proposal_gate, stats.chi2.ppf(1 - 1e-9, 5), rel_tol=0.01)


def test_a_step_is_read_before_its_resampling_and_not_after():
    """step() leaves the posterior of its step readable (the resampling it decides waits for the
    next step); trajectory() applies it, after which the step's hypotheses are gone."""
    scenario = load_scenario("paper").truncated(3)
    m = simulate(scenario, seed_stream(1, 0))
    config = scenario.estimator
    slam = ParticleSlam.from_config(
        config,
        PmbmParams.from_config(config),
        ParticleParams(particles=30, resampling="redraw"),
        seed_stream(1, 1),
    )
    with pytest.raises(RuntimeError, match="no step has been processed"):
        slam.hypotheses()
    for step in m.steps:
        out = slam.step(step.k, StepClusters.from_paths([c.paths for c in step.clusters]))
        assert out.resampled  # redraw resamples every step
        weights = slam.weights.copy()
        (best,) = slam.hypotheses()
        assert best.structure() == out.best.structure() and best.log_weight == out.best.log_weight
        np.testing.assert_array_equal(slam.weights, weights)  # reading resamples nothing
        assert not np.allclose(weights, 1 / 30)  # the step's weights, not the resampled ones
    slam.trajectory()
    with pytest.raises(RuntimeError, match="resampled by trajectory"):
        slam.hypotheses()


def test_when_the_association_log_is_compacted_does_not_change_the_estimate(monkeypatch):
    """The log's compaction renumbers its nodes in their order, so compacting at every step and
    only once the log has doubled give the same SLAM estimate bit for bit (60 particles, the
    paper's first 12 steps: the lazy rule compacts four times)."""
    import slam5g.frontend.pmbm as pmbm
    from slam5g.backend.filtering import filter_slam

    scenario = load_scenario("paper").truncated(12)
    m = simulate(scenario, seed_stream(2, 0))
    params = PmbmParams.from_config(scenario.estimator, "all-paths")
    runs = []
    for slack, floor in ((0, 0), (2, 64)):
        monkeypatch.setattr(pmbm, "LOG_SLACK", slack)
        monkeypatch.setattr(pmbm, "LOG_MIN_NODES", floor)
        est = filter_slam(
            m, scenario.estimator, params, ParticleParams(particles=60), np.random.default_rng(3)
        )
        runs.append(est)
    eager, lazy = runs
    np.testing.assert_array_equal(eager.final.trajectory, lazy.final.trajectory)
    for a, b in zip(eager.steps, lazy.steps, strict=True):
        np.testing.assert_array_equal(a.vehicle, b.vehicle)
        assert [(e.type, e.position.tolist()) for e in a.map] == [
            (e.type, e.position.tolist()) for e in b.map
        ]


def test_the_proposal_takes_the_los_in_a_cluster_the_bs_row_allows(rng):
    """The LOS candidates of the informed proposal are the clusters of a size the BS row allows:
    with the one-path row a two-path LOS cluster (the LOS and a ground path in its cell) is
    skipped and a one-path cluster 4 m later is taken as the LOS (the proposal moves decimetres);
    with a BS row of several paths (docs/likelihood.md §A BS cluster of several paths) the
    proposal takes the LOS and stays within centimetres of the true state."""
    from slam5g.frontend.proposal import MappedLandmarks, informed_proposal
    from slam5g.model.channel import los_path
    from slam5g.model.likelihood import TypeLikelihood

    h = los_path(STATE, BS)
    los = np.vstack([h, h + [0.3, 0.05, -0.2, 0.02, 0.1]])
    decoy = (h + [4.0, 0.02, 0.0, 0.01, 0.0])[None]
    clusters = StepClusters.from_paths([los, decoy])
    predicted = np.array([STATE[0] + 0.1, STATE[1] - 0.1, STATE[3], STATE[6] + 0.1])[None]
    cov = np.diag([0.2, 0.2, 0.001, 0.2]) ** 2
    nothing = MappedLandmarks(
        np.empty(0, np.int64), np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3, 3))
    )
    several = TypeLikelihood(1, 0.5, (0.0,) * 5, TABLE_I["BS"].first_path_std, excess_delay_mean=1.0)
    truth = STATE[[0, 1, 3, 6]]
    errors = {}
    for name, table in (("one path", TABLE_I), ("several", TABLE_I.with_rows({"BS": several}))):
        params = PmbmParams(tuple(BS), table, ClutterModel(1.0, (0.0, 600.0)), 0.9)
        mean, _, used = informed_proposal(
            params, 1, predicted, cov[None], STATE[None], clusters, nothing, 50.7, 1e4
        )
        assert used[0] == 1
        errors[name] = float(np.linalg.norm(mean[0, :2] - truth[:2]))
    assert errors["several"] < 0.05 and errors["one path"] > 0.5, errors
