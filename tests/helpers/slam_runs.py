"""Short particle-SLAM runs on the paper scenario, and their bit-for-bit comparison."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from slam5g.backend.filtering import step_clusters
from slam5g.catalog import load_scenario
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleSlam
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate


def run_slam(seed, particles, variant="all-paths", steps=6, **pmbm):
    """The filter after ``steps`` steps of the paper scenario, and its step outputs."""
    scenario = load_scenario("paper").truncated(steps)
    m = simulate(scenario, seed_stream(seed, SIMULATOR_STREAM))
    params = replace(PmbmParams.from_config(scenario.estimator, variant), **pmbm)
    slam = ParticleSlam.from_config(scenario.estimator, params, particles, np.random.default_rng(5))
    return slam, [slam.step(s.k, step_clusters(m, s.k)) for s in m.steps]


def assert_identical(a, b):
    """Two filters and their step outputs agree bit for bit: estimates, maps, weights, the
    Bernoulli store and every particle's hypothesis table."""
    (x_slam, x_steps), (y_slam, y_steps) = a, b
    for x, y in zip(x_steps, y_steps, strict=True):
        assert np.array_equal(x.mean, y.mean) and np.array_equal(x.cov, y.cov) and x.map == y.map
        assert x.ess == y.ess and x.proposal_paths == y.proposal_paths
        assert x.best.log_weight == y.best.log_weight and x.best.structure() == y.best.structure()
        assert np.array_equal(x.best.trajectory, y.best.trajectory)
    assert np.array_equal(x_slam.log_weights, y_slam.log_weights)
    for field in ("particle", "existence", "type_weights", "mean", "cov", "history"):
        assert np.array_equal(getattr(x_slam.map.bernoullis, field), getattr(y_slam.map.bernoullis, field))
    for h, g in zip(x_slam.map.hypotheses, y_slam.map.hypotheses, strict=True):
        assert np.array_equal(h.table, g.table) and np.array_equal(h.log_weight, g.log_weight)
        assert np.array_equal(h.bs_history, g.bs_history)
