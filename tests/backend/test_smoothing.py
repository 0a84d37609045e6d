"""The smoothing backend: graphs of hypotheses, batch and online smoothing, the bound."""

import pickle
from dataclasses import replace

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from slam5g.backend.bound import cramer_rao
from slam5g.backend.filtering import filter_slam
from slam5g.backend.hypothesis import from_truth
from slam5g.backend.smoothing import (
    GraphModel,
    batch,
    build_graph,
    landmark_key,
    online,
    state_key,
)
from slam5g.catalog import load_scenario
from slam5g.frontend.hypotheses import Selection, from_filter, select
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.model.channel import channel
from slam5g.model.geometry import wrap
from slam5g.model.measurements import Cluster, Measurements, Step, parse_source
from slam5g.model.simulate import seed_stream, simulate
from slam5g.model.vehicle import ESTIMATED

SCENARIO = load_scenario("paper").truncated(10)


@pytest.fixture(scope="module")
def data():
    return simulate(SCENARIO, seed_stream(3, 0))


def noise_free(m: Measurements) -> Measurements:
    """The measurements with every first path replaced by h(truth) + bias."""
    steps = []
    for step in m.steps:
        clusters = []
        for c in step.clusters:
            kind, j = parse_source(c.source)
            paths = c.paths.copy()
            if kind != "clutter":
                x = m.base_station if kind == "BS" else m.truth.landmarks[j][1]
                paths[0] = (
                    channel(kind, x, m.truth.trajectory[step.k - 1], m.base_station)[0]
                    + SCENARIO.likelihood[kind].bias
                )
            clusters.append(Cluster(paths, c.source))
        steps.append(Step(step.k, tuple(clusters)))
    return replace(m, steps=tuple(steps))


def truth_values(m, hyp, landmarks):
    v = gtsam.Values()
    for k, s in enumerate(m.truth.trajectory, start=1):
        v.insert(state_key(k), s[ESTIMATED].astype(float))
    for t in hyp.tracks:
        v.insert(
            landmark_key(landmarks[t.label]), m.truth.landmarks[int(t.label.split(":")[1])][1].astype(float)
        )
    return v


def test_the_true_graph_has_no_measurement_error_at_the_truth(data):
    m = noise_free(data)
    model = GraphModel.from_config(SCENARIO.estimator, "specular")
    model = replace(model, prior_mean=tuple(m.truth.trajectory[0][ESTIMATED]))
    hyp = from_truth(m, SCENARIO.likelihood)
    graph, _, landmarks = build_graph(model, hyp, m)
    assert graph.error(truth_values(m, hyp, landmarks)) < 1e-12
    # from the filter's perturbed start, LM returns to the truth
    start = from_truth(m, SCENARIO.likelihood, m.truth.trajectory + np.array([0.5, -0.4, 0, 0.01, 0, 0, 0.3]))
    trajectory, _, entries, _ = batch(model, start, m)
    np.testing.assert_allclose(trajectory[:, ESTIMATED], m.truth.trajectory[:, ESTIMATED], atol=1e-5)
    for e, t in zip(entries, hyp.tracks, strict=True):
        np.testing.assert_allclose(e.position, m.truth.landmarks[int(t.label.split(":")[1])][1], atol=1e-4)


def test_the_bound_is_the_inverse_information_at_the_truth(data):
    model = GraphModel.from_config(SCENARIO.estimator, "all-paths")
    bound = cramer_rao(model, data)
    hyp = from_truth(data, SCENARIO.likelihood)
    graph, _, landmarks = build_graph(model, hyp, data)
    values = truth_values(data, hyp, landmarks)
    lin = graph.linearize(values)
    ordering = gtsam.Ordering()
    keys = [state_key(k) for k in range(1, 11)] + [landmark_key(i) for i in range(len(landmarks))]
    for key in keys:
        ordering.push_back(key)
    info, _ = lin.hessian(ordering)
    cov = np.linalg.inv(info)
    std = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(bound.vehicle_std.ravel(), std[:40], rtol=1e-6)
    for t in hyp.tracks:
        i = landmarks[t.label]
        np.testing.assert_allclose(
            bound.landmark_std[int(t.label.split(":")[1])], std[40 + 3 * i : 43 + 3 * i], rtol=1e-6
        )


def test_online_isam2_ends_where_the_batch_ends(data):
    model = GraphModel.from_config(SCENARIO.estimator, "all-paths")
    hyp = from_truth(data, SCENARIO.likelihood, data.truth.trajectory + 0.05)
    trajectory, covs, entries, _ = batch(model, hyp, data)
    steps, rebuilds, _ = online(model, [hyp] * 10, data)
    assert rebuilds == 1
    np.testing.assert_allclose(steps[-1].vehicle[ESTIMATED], trajectory[-1, ESTIMATED], atol=1e-3)
    np.testing.assert_allclose(steps[-1].vehicle_cov, covs[-1], rtol=0.05, atol=1e-8)
    for a, b in zip(steps[-1].map, entries, strict=True):
        # iSAM2 takes one Gauss-Newton step per update: within 0.6 standard deviations
        assert np.all(np.abs(a.position - b.position) < 0.6 * np.sqrt(np.diag(b.cov)))
    # each online step only uses the data up to it: step 1 sees the prior and step 1's paths
    assert np.linalg.norm(steps[0].vehicle[:2] - data.truth.trajectory[0, :2]) < 0.1


def test_online_isam2_numbers_landmarks_in_the_order_they_appear(data):
    """Tracks listed out of first-detection order (a late landmark first) once collided on a key."""
    model = GraphModel.from_config(SCENARIO.estimator, "specular")
    hyp = from_truth(data, SCENARIO.likelihood, data.truth.trajectory + 0.05)
    first, *others = hyp.tracks
    late = replace(first, history=tuple(h for h in first.history if h[0] >= 3))  # first seen at 3
    late_first = replace(hyp, tracks=(late, *others))
    assert late.history[0][0] >= 3 and all(t.history[0][0] == 1 for t in others)
    steps, rebuilds, _ = online(model, [late_first] * 10, data)
    trajectory, _, entries, _ = batch(model, late_first, data)
    assert rebuilds == 1
    np.testing.assert_allclose(steps[-1].vehicle[ESTIMATED], trajectory[-1, ESTIMATED], atol=1e-3)
    assert sorted(e.type for e in steps[-1].map) == sorted(e.type for e in entries)


def test_online_rebuilds_when_the_followed_associations_change(data):
    model = GraphModel.from_config(SCENARIO.estimator, "specular")
    hyp = from_truth(data, SCENARIO.likelihood)
    changed = replace(
        hyp, tracks=tuple(replace(t, label=t.label + "'") if i == 0 else t for i, t in enumerate(hyp.tracks))
    )
    _, rebuilds, _ = online(model, [hyp] * 4 + [changed] * 6, data)
    assert rebuilds == 2


def test_hypotheses_from_the_filter_and_their_smoothing(data):
    est = filter_slam(
        data,
        SCENARIO.estimator,
        PmbmParams.from_config(SCENARIO.estimator),
        ParticleParams(particles=40),
        seed_stream(3, 1),
    )
    hyp = est.filter_run.best[-1]
    # the best pair of the last step, read before resampling: its map is the reported final map
    assert sorted(t.type for t in hyp.tracks) == sorted(e.type for e in est.final.map)
    for t in hyp.tracks:
        assert min(np.linalg.norm(t.mean - e.position) for e in est.final.map) < 1e-9
    assert all(data.steps[k - 1].clusters[j].source == "BS" for k, j in hyp.bs)
    assert len(est.filter_run.best) == 10 and len(est.filter_run.best[4].trajectory) == 5
    assert pickle.loads(pickle.dumps(hyp)).structure() == hyp.structure()
    model = GraphModel.from_config(SCENARIO.estimator, "all-paths")
    trajectory, covs, _, _ = batch(model, hyp, data)
    err = np.linalg.norm(trajectory[2:, :2] - data.truth.trajectory[2:, :2], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert np.all(np.linalg.eigvalsh(covs) > 0)


def test_the_reported_map_is_the_heaviest_particles_before_resampling(data):
    """Replaying the filter step by step: the map is read before the step's resampling."""
    from slam5g.backend.filtering import map_entries, step_clusters
    from slam5g.frontend.particles import ParticleSlam

    params = PmbmParams.from_config(SCENARIO.estimator)
    est = filter_slam(data, SCENARIO.estimator, params, ParticleParams(particles=40), seed_stream(3, 1))
    slam = ParticleSlam.from_config(
        SCENARIO.estimator, params, ParticleParams(particles=40), seed_stream(3, 1)
    )
    checked = 0
    for step, reported in zip(data.steps, est.steps, strict=True):
        out = slam.step(step.k, step_clusters(data, step.k))
        heaviest = int(np.argmax(slam.log_weights))
        expected = map_entries(slam.map.landmarks(heaviest))
        assert [e.position.tolist() for e in map_entries(out.map)] == [e.position.tolist() for e in expected]
        top = slam.hypotheses(Selection(3))  # the top K distinct pairs, heaviest first
        assert [h.log_weight for h in top] == sorted((h.log_weight for h in top), reverse=True)
        assert top[0].structure() == est.filter_run.best[step.k - 1].structure() == out.best.structure()
        if out.resampled and heaviest != 0:
            checked += 1
        assert [e.position.tolist() for e in reported.map] == [e.position.tolist() for e in expected]
    assert checked > 0  # resampling steps whose heaviest particle was not particle 0


def test_the_bound_is_the_smoothers_error_covariance_when_the_truth_follows_the_model():
    """Monte Carlo calibration of the whole chain (simulator, factors, noise models, LM, bound).

    When the truth is drawn from the model the graph assumes (prior offset drawn from the prior,
    process noise on the true trajectory), the batch MAP of the true associations is efficient:
    its errors have the bound's covariance, so the NEES of the vehicle block and of the landmark
    block, summed over seeds, are chi-squared with their dimensions.  Halving the diffuse std in
    the graph alone moves the landmark NEES to 2.0 per dimension (outside the interval).
    """
    base = load_scenario("paper").truncated(10)
    rng = np.random.default_rng(7)
    nees = {"vehicle": [0.0, 0], "landmarks": [0.0, 0]}
    for seed in range(20):
        v = base.vehicle
        vehicle = replace(v, truth_process_noise=True, prior_offset=tuple(rng.normal(0.0, v.prior_std)))
        scenario = replace(base, vehicle=vehicle)
        m = simulate(scenario, seed_stream(seed, 0))
        model = GraphModel.from_config(scenario.estimator, "all-paths")
        hyp = from_truth(m, scenario.likelihood, m.truth.trajectory + 0.02)
        trajectory, _, entries, _ = batch(model, hyp, m, marginals=False)
        graph, _, landmarks = build_graph(model, hyp, m)
        ordering = gtsam.Ordering()
        steps = len(m.steps)
        for key in [state_key(k) for k in range(1, steps + 1)] + [
            landmark_key(i) for i in range(len(landmarks))
        ]:
            ordering.push_back(key)
        info, _ = graph.linearize(truth_values(m, hyp, landmarks)).hessian(ordering)
        cov = np.linalg.inv(info)
        error = trajectory[:, ESTIMATED] - m.truth.trajectory[:, ESTIMATED]
        error[:, 2] = wrap(error[:, 2])
        lm_error = [
            e.position - m.truth.landmarks[int(t.label.split(":")[1])][1]
            for e, t in zip(entries, hyp.tracks, strict=True)
        ]
        e = np.concatenate([error.ravel(), *lm_error])
        for name, block in (("vehicle", slice(0, 4 * steps)), ("landmarks", slice(4 * steps, None))):
            eb = e[block]
            nees[name][0] += eb @ np.linalg.solve(cov[block, block], eb)
            nees[name][1] += eb.size
    for name, (total, dims) in nees.items():
        assert chi2.ppf(5e-4, dims) < total < chi2.ppf(1 - 5e-4, dims), (name, total / dims)


def test_the_selected_hypotheses_are_the_heaviest_distinct_pairs():
    """Replayed to the last step before its resampling, on ambiguous data (p_D 0.6, 20 clutter
    clusters a step), against a brute-force grouping of every pair by its associations."""
    from scipy.special import logsumexp

    from slam5g.backend.filtering import step_clusters
    from slam5g.frontend.hypotheses import best_pair, ranked_pairs
    from slam5g.frontend.particles import ParticleSlam

    scenario = load_scenario("paper").truncated(8)
    sensor = replace(
        scenario.sensor, detection_probability=0.6, clutter=replace(scenario.sensor.clutter, rate=20.0)
    )
    scenario = replace(scenario, sensor=sensor)
    m = simulate(scenario, seed_stream(2, 0))
    params = PmbmParams.from_config(scenario.estimator, "specular")
    slam = ParticleSlam.from_config(
        scenario.estimator, params, ParticleParams(particles=40), seed_stream(2, 2)
    )
    for step in m.steps:
        slam.step(step.k, step_clusters(m, step.k))
    pairs = ranked_pairs(slam)
    assert [w for w, _, _ in pairs] == sorted((w for w, _, _ in pairs), reverse=True)
    assert len(pairs) == sum(len(h.log_weight) for h in slam.map.hypotheses)
    assert pairs[0] == best_pair(slam)
    for every_particle in (False, True):
        candidates = ranked_pairs(slam, every_particle)
        groups: dict[frozenset, list] = {}
        for w, n, h in candidates:
            groups.setdefault(from_filter(slam, n, h, w).structure(), []).append((w, n))
        expected = sorted(groups.values(), key=lambda g: -max(w for w, _ in g))
        assert len(expected) >= 2  # the data are ambiguous enough to rank
        chosen = select(slam, Selection(None, every_particle))
        assert len(chosen) == len(expected)
        for hyp, group in zip(chosen, expected, strict=True):
            w, n = max(group)
            assert hyp.log_weight == w and hyp.copies == len(group)
            assert hyp.log_mass == pytest.approx(logsumexp([w for w, _ in group]))
            np.testing.assert_array_equal(hyp.trajectory, [states[n] for states in slam.paths])
        top = select(slam, Selection(2, every_particle))
        assert [h.structure() for h in top] == [h.structure() for h in chosen[:2]]
    per_particle = ranked_pairs(slam, every_particle=True)
    assert sorted(n for _, n, _ in per_particle) == list(range(40))


@pytest.mark.parametrize(
    ("text", "selection"), [("1", Selection()), ("5", Selection(5)), ("particles", Selection(None, True))]
)
def test_selections_parse(text, selection):
    assert Selection.parse(text) == selection and str(selection) == text


@pytest.mark.parametrize("text", ["0", "-2", "all", "1.5", ""])
def test_bad_selections_are_rejected(text):
    with pytest.raises(ValueError, match="expected a positive integer or 'particles'"):
        Selection.parse(text)


def test_the_filter_refuses_measurements_of_another_time_step(data):
    with pytest.raises(ValueError, match=r"dt: found 0\.25, expected 0\.5 \(the estimator's\)"):
        filter_slam(
            replace(data, dt=0.25),
            SCENARIO.estimator,
            PmbmParams.from_config(SCENARIO.estimator),
            ParticleParams(10),
            seed_stream(0, 1),
        )


def test_diffuse_paths_share_a_factor_unless_robust(data):
    """One factor per cluster's diffuse paths, one per path with a robust kernel; a Huber kernel
    whose threshold nothing reaches leaves the cost unchanged."""
    hyp = from_truth(data, SCENARIO.likelihood, data.truth.trajectory + 0.05)
    plain = GraphModel.from_config(SCENARIO.estimator, "all-paths")
    robust = GraphModel.from_config(SCENARIO.estimator, "all-paths", robust=("huber", 1e9))
    g_plain, values, _ = build_graph(plain, hyp, data)
    g_robust, _, _ = build_graph(robust, hyp, data)
    clusters = [data.steps[k - 1].clusters[j] for t in hyp.tracks for k, j in t.history]
    rows = SCENARIO.likelihood
    diffuse = [len(c.paths) - 1 for c in clusters if rows[parse_source(c.source)[0]].multipath]
    assert g_robust.size() - g_plain.size() == sum(n - 1 for n in diffuse if n > 0)
    assert g_plain.error(values) == pytest.approx(g_robust.error(values), rel=1e-9)


def _merged(m: Measurements, k: int) -> Measurements:
    """The measurements with step k's first MR cluster merged into its VR cluster, as the channel
    estimator does when two walls' paths overlap (docs/smoother.md §Robust kernels)."""
    step = m.steps[k - 1]
    clusters = list(step.clusters)
    vr = next(j for j, c in enumerate(clusters) if c.source.startswith("VR"))
    mr = next(j for j, c in enumerate(clusters) if c.source.startswith("MR"))
    clusters[vr] = Cluster(np.vstack([clusters[vr].paths, clusters[mr].paths]), clusters[vr].source)
    steps = list(m.steps)
    steps[k - 1] = Step(step.k, tuple(clusters))
    return replace(m, steps=tuple(steps))


@pytest.mark.parametrize("robust, tolerance", [(("huber", 1.345), 5.0), (("cauchy", 2.3849), 0.2)])
def test_a_robust_kernel_keeps_a_merged_cluster_from_pulling_its_landmark(data, robust, tolerance):
    """One VR detection whose cluster also holds an MR wall's paths: their diffuse distances to the
    VR wall are tens of σ_d off, and the Gaussian smoother moves the VR landmark by ~100 m to
    explain them; with a robust kernel each of those paths is down-weighted and the landmark stays
    within ``tolerance`` [m] of its estimate from the clean measurements."""
    hyp = from_truth(data, SCENARIO.likelihood, data.truth.trajectory)
    merged = _merged(data, 5)

    def vr(model: GraphModel, m: Measurements) -> np.ndarray:
        _, _, entries, _ = batch(model, hyp, m, marginals=False)
        return next(e.position for e in entries if e.type == "VR")

    plain = GraphModel.from_config(SCENARIO.estimator, "all-paths")
    kernel = GraphModel.from_config(SCENARIO.estimator, "all-paths", robust)
    assert np.linalg.norm(vr(plain, merged) - vr(plain, data)) > 20.0
    assert np.linalg.norm(vr(kernel, merged) - vr(kernel, data)) < tolerance
    truth = next(x for t, x in data.truth.landmarks if t == "VR")
    assert np.linalg.norm(vr(kernel, data) - truth) < 1.0  # and it costs nothing on clean data
