"""Estimators never read truth: with the truth and the source labels stripped from the
measurements (or replaced by nonsense) every estimator returns bit-identical estimates, and
none of them attaches a truth or a bound (docs/conventions.md §Estimators never read truth)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from slam5g.backend.estimate import Estimate
from slam5g.backend.filtering import filter_known_vehicle, filter_slam
from slam5g.backend.smoothing import GraphModel, smooth
from slam5g.catalog import load_scenario
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.model.measurements import Cluster, Measurements, Step, Truth
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate

SCENARIO = load_scenario("paper").truncated(8)


@pytest.fixture(scope="module")
def data() -> Measurements:
    return simulate(SCENARIO, seed_stream(4, SIMULATOR_STREAM))


def stripped(m: Measurements) -> Measurements:
    steps = tuple(Step(s.k, tuple(Cluster(c.paths) for c in s.clusters)) for s in m.steps)
    return Measurements(m.dt, m.base_station, steps)


def poisoned(m: Measurements) -> Measurements:
    """Labels and truth that are wrong in every way a reader could notice."""
    rng = np.random.default_rng(0)
    labels = ["BS", "SM:0", "MR:1", "VR:2", "MR:3", "clutter"]
    steps = tuple(
        Step(s.k, tuple(Cluster(c.paths, str(rng.choice(labels))) for c in s.clusters)) for s in m.steps
    )
    assert m.truth is not None
    truth = Truth(m.truth.trajectory + 50.0, tuple((t, x + 30.0) for t, x in m.truth.landmarks))
    return Measurements(m.dt, m.base_station, steps, truth)


def assert_identical(a: Estimate, b: Estimate) -> None:
    assert a.truth is None and b.truth is None and a.bound is None and b.bound is None
    for sa, sb in zip(a.steps, b.steps, strict=True):
        np.testing.assert_array_equal(sa.vehicle, sb.vehicle)
        np.testing.assert_array_equal(sa.vehicle_cov, sb.vehicle_cov)
        assert len(sa.map) == len(sb.map)
        for ea, eb in zip(sa.map, sb.map, strict=True):
            assert ea.type == eb.type and ea.existence == eb.existence
            np.testing.assert_array_equal(ea.position, eb.position)
            np.testing.assert_array_equal(ea.cov, eb.cov)
    np.testing.assert_array_equal(a.final.trajectory, b.final.trajectory)
    np.testing.assert_array_equal(a.final.trajectory_cov, b.final.trajectory_cov)
    for ea, eb in zip(a.final.map, b.final.map, strict=True):
        np.testing.assert_array_equal(ea.position, eb.position)


@pytest.mark.parametrize("variant", ["all-paths", "specular"])
def test_particle_slam_and_its_smoother_do_not_read_truth(data, variant):
    estimator = SCENARIO.estimator
    params = PmbmParams.from_config(estimator, variant)

    def run(m: Measurements) -> tuple[Estimate, Estimate]:
        filtered = filter_slam(m, estimator, params, ParticleParams(particles=30), seed_stream(4, 1))
        assert filtered.filter_run is not None
        model = GraphModel.from_config(estimator, variant)
        run_ = filtered.filter_run
        return filtered, smooth(model, run_.selected[0], run_.best, m)

    reference = run(data)
    for other in (stripped(data), poisoned(data)):
        for a, b in zip(reference, run(other), strict=True):
            assert_identical(a, b)
    assert reference[0].final.map  # something was mapped: the comparison is not of empty maps


def test_the_known_vehicle_filter_takes_its_trajectory_as_an_argument(data):
    params = PmbmParams.from_config(SCENARIO.estimator, "all-paths")
    assert data.truth is not None
    trajectory = data.truth.trajectory
    reference = filter_known_vehicle(data, params, trajectory)
    for other in (stripped(data), poisoned(data)):
        assert_identical(reference, filter_known_vehicle(other, params, trajectory))
    assert reference.known_vehicle and reference.final.map
    np.testing.assert_array_equal(reference.final.trajectory, trajectory)
    with pytest.raises(ValueError, match=r"trajectory of shape \(7, 7\), expected \(8, 7\)"):
        filter_known_vehicle(data, params, trajectory[:7])


def test_the_filter_is_not_told_of_a_los_blockage_unless_configured():
    blocked = replace(SCENARIO, sensor=replace(SCENARIO.sensor, los_blocked=((3, 5),)))
    honest = PmbmParams.from_config(blocked.estimator)
    assert [honest.bs_detection_probability(k) for k in (2, 3, 5, 6)] == [0.9] * 4
    oracle = PmbmParams.from_config(replace(blocked.estimator, known_los_blocked=((3, 5),)))
    assert [oracle.bs_detection_probability(k) for k in (2, 3, 5, 6)] == [0.9, 0.0, 0.0, 0.9]
