"""The hybrid smoother: landmark types (and outlier clusters) as discrete variables."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from slam5g.backend.hybrid import HybridModel, smooth_hybrid, solve, type_domain
from slam5g.backend.hypothesis import from_truth
from slam5g.backend.smoothing import GraphModel, batch, smooth
from slam5g.catalog import load_scenario
from slam5g.frontend.hypotheses import Hypothesis, Track
from slam5g.model.channel import channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.inverse import diffuse_distance, virtual_anchor_from_path
from slam5g.model.measurements import Cluster, Measurements, Step
from slam5g.model.simulate import seed_stream, simulate
from slam5g.model.vehicle import ESTIMATED

SCENARIO = load_scenario("paper").truncated(10)
WRONG = {"SM": "MR", "MR": "VR", "VR": "MR"}


@pytest.fixture(scope="module")
def data():
    return simulate(SCENARIO, seed_stream(3, 0))


@pytest.mark.parametrize(("variant", "max_joint"), [("all-paths", 256), ("specular", 256), ("specular", 1)])
def test_wrong_filter_types_are_overturned_to_the_fixed_type_optimum(data, variant, max_joint):
    """Two landmarks (MR:1 and VR:2) handed over with the wrong types: the hybrid smoother
    returns the true types, and its estimate is the fixed-type smoother's given them (types
    decided jointly, or one landmark at a time when the joint space exceeds ``max_joint``)."""
    truth = from_truth(data, SCENARIO.likelihood, data.truth.trajectory + 0.05)
    right = replace(truth, tracks=tuple(t for t in truth.tracks if t.label in ("MR:1", "VR:2")))
    wrong = replace(right, tracks=tuple(replace(t, type=WRONG[t.type]) for t in right.tracks))
    model = replace(HybridModel.from_config(SCENARIO.estimator, variant), max_joint=max_joint)
    estimate = smooth_hybrid(model, wrong, None, data)
    assert [e.type for e in estimate.final.map] == ["MR", "VR"]
    reference = smooth(model.graph, right, None, data)
    np.testing.assert_allclose(estimate.final.trajectory, reference.final.trajectory, atol=1e-6)
    np.testing.assert_allclose(estimate.final.trajectory_cov, reference.final.trajectory_cov, atol=1e-9)
    for e, r in zip(estimate.final.map, reference.final.map, strict=True):
        np.testing.assert_allclose(e.position, r.position, atol=1e-6)
        np.testing.assert_allclose(e.cov, r.cov, atol=1e-9)
        assert e.type_posterior[e.type] > 0.99
    # the wrong types are a different optimum, farther than the tolerance
    fixed_wrong = smooth(model.graph, wrong, None, data)
    assert np.max(np.abs(fixed_wrong.final.map[1].position - reference.final.map[1].position)) > 1e-3
    assert estimate.backend == "smoother-hybrid" and estimate.config["hybrid"]["filter_types"] == {
        "MR:1": "VR",
        "VR:2": "MR",
    }


def one_cluster_problem(n_paths: int):
    """One vehicle state with its prior and one surface seen once: a cluster of ``n_paths`` paths
    of the VR wall, its diffuse paths from the simulator, its first path h(x_LM, s) with a TOA
    bias between the MR and VR ones and angle noise within both types' (so that they compete)."""
    scenario = SCENARIO.truncated(1)
    rng = np.random.default_rng(11)
    for seed in range(200):
        m = simulate(scenario, seed_stream(seed, 0))
        clusters = [c for c in m.steps[0].clusters if c.source == "VR:2" and len(c.paths) >= n_paths]
        if clusters:
            break
    paths = clusters[0].paths[:n_paths].copy()
    va = m.truth.landmarks[2][1]
    h, _, _ = channel("VR", va, m.truth.trajectory[0], m.base_station)
    paths[0] = h + np.array([0.4, 0.0, 0.0, 0.0, 0.0]) + rng.normal(0.0, [0.05, 0.004, 0.004, 0.004, 0.004])
    m = replace(m, steps=(Step(1, (Cluster(paths, "VR:2"),)),))
    state = m.truth.trajectory[0]
    mean = virtual_anchor_from_path(paths[0] - scenario.likelihood["MR"].bias, state)[0]
    hyp = Hypothesis(0.0, m.truth.trajectory[:1].copy(), (Track("VR:2", "MR", mean, 1.0, ((1, 0),)),), ())
    return scenario, m, hyp


def laplace_log_evidence(model: GraphModel, m: Measurements, hyp: Hypothesis, kind: str) -> float:
    """log ∫ p(Z, x | m) dx by the Laplace approximation at the optimum of type ``kind``, brute
    force: scipy least squares on the whitened residuals (numerical Jacobians), the Gauss–Newton
    Hessian JᵀJ of central differences at the optimum, and every Gaussian's normalisation written
    out (the landmark's flat prior is the same for every type)."""
    row = model.likelihood[kind]
    paths = m.steps[0].clusters[0].paths
    inputs = np.asarray(model.known_inputs, dtype=float)
    bs = np.asarray(model.base_station)
    prior_mean, prior_std = np.asarray(model.prior_mean), np.asarray(model.prior_std)
    diffuse = model.variant == "all-paths" and row.multipath and len(paths) > 1

    def residual(x):
        state = inputs.copy()
        state[ESTIMATED] = x[:4]
        lm = x[4:]
        h, _, _ = channel(kind, lm, state, bs)
        out = [(x[:4] - prior_mean) / prior_std, wrap_channel(h + row.bias - paths[0]) / row.std]
        if diffuse:
            d, *_ = diffuse_distance(paths[1:], state, lm, bs)
            out.append((d - row.diffuse_mean) / row.diffuse_std)
        return np.concatenate(out)

    x0 = np.concatenate([hyp.trajectory[0][ESTIMATED], hyp.tracks[0].mean])
    fit = least_squares(residual, x0, jac="3-point", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    step = 1e-5 * np.maximum(1.0, np.abs(fit.x))
    jac = np.array(
        [
            (residual(fit.x + e) - residual(fit.x - e)) / (2 * h)
            for e, h in zip(np.diag(step), step, strict=True)
        ]
    ).T
    log_norm = -np.sum(np.log(prior_std)) - np.sum(np.log(row.std)) - 4.5 * math.log(2 * math.pi)
    if diffuse:
        log_norm += (len(paths) - 1) * (-math.log(row.diffuse_std) - 0.5 * math.log(2 * math.pi))
    _, logdet = np.linalg.slogdet(jac.T @ jac)
    log_size = float(row.log_size(len(paths))) if model.variant == "all-paths" else 0.0
    return log_size + log_norm - 0.5 * fit.fun @ fit.fun + 3.5 * math.log(2 * math.pi) - 0.5 * logdet


@pytest.mark.parametrize(("variant", "n_paths"), [("specular", 1), ("all-paths", 5)])
def test_mode_probabilities_are_the_laplace_marginal_likelihoods_per_type(variant, n_paths):
    """One cluster: P(T = m | Z) from the hybrid elimination equals the brute-force Laplace
    evidence of every type, normalised (uniform type prior), within 1e-6."""
    scenario, m, hyp = one_cluster_problem(n_paths)
    model = HybridModel.from_config(scenario.estimator, variant)
    run = solve(model, hyp, m)
    domain, _ = type_domain(model, hyp.tracks[0], m)
    log_e = np.array([laplace_log_evidence(model.graph, m, hyp, kind) for kind in domain])
    expected = np.exp(log_e - log_e.max())
    expected /= expected.sum()
    posterior = run.posteriors["VR:2"]
    got = np.array([posterior[model.types.index(kind)] for kind in domain])
    assert np.sum(expected > 1e-3) >= 2  # the types compete
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert posterior.sum() == pytest.approx(1.0, abs=1e-12)
    # pruned to one leaf, the discrete posterior is the MAP type alone
    pruned = solve(replace(model, max_leaves=1), hyp, m).posteriors["VR:2"]
    np.testing.assert_array_equal(pruned, np.eye(len(model.types))[np.argmax(posterior)])


@pytest.mark.parametrize("variant", ["all-paths", "specular"])
def test_a_mis_associated_cluster_is_flagged_and_left_out(data, variant):
    """A cluster of the smooth wall SM:0 handed to MR:1 at step 5 (in place of MR:1's own): with
    the outlier mode, exactly that cluster is flagged and the map is that of the graph without
    it; without the outlier mode it bends the map."""
    hyp = from_truth(data, SCENARIO.likelihood, data.truth.trajectory + 0.05)
    tracks = {t.label: t for t in hyp.tracks}
    (sm,) = [j for k, j in tracks["SM:0"].history if k == 5]
    (mr,) = [j for k, j in tracks["MR:1"].history if k == 5]
    moved = (5, sm)
    wrong_mr = replace(tracks["MR:1"], history=tuple(sorted({*tracks["MR:1"].history} - {(5, mr)} | {moved})))
    wrong_sm = replace(tracks["SM:0"], history=tuple(h for h in tracks["SM:0"].history if h != moved))
    wrong = replace(hyp, tracks=(wrong_sm, wrong_mr, tracks["VR:2"], tracks["MR:3"]))
    without = replace(
        wrong,
        tracks=(
            wrong_sm,
            replace(wrong_mr, history=tuple(h for h in wrong_mr.history if h != moved)),
            tracks["VR:2"],
            tracks["MR:3"],
        ),
    )
    model = HybridModel.from_config(SCENARIO.estimator, variant, outliers=True)
    run = solve(model, wrong, data)
    assert run.outliers == (("MR:1", *moved),)
    assert [t.type for t in run.hypothesis.tracks] == ["SM", "MR", "VR", "MR"]
    trajectory, _, entries, _ = batch(model.graph, without, data)
    np.testing.assert_allclose(run.trajectory, trajectory, atol=1e-6)
    for a, b in zip(run.entries, entries, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-6)
    if variant == "specular":  # all-paths rules the one-path cluster out of MR:1 by its size
        bent = solve(replace(model, outliers=False), wrong, data)
        assert np.linalg.norm(bent.entries[1].position - entries[1].position) > 0.1


def truncated(hyp: Hypothesis, k: int) -> Hypothesis:
    """The hypothesis over steps 1..k (what the filter's best pair of step k looks like)."""
    tracks = tuple(
        replace(t, history=tuple(h for h in t.history if h[0] <= k))
        for t in hyp.tracks
        if t.history[0][0] <= k
    )
    return replace(hyp, trajectory=hyp.trajectory[:k], tracks=tracks)


def test_the_online_form_follows_each_steps_hypothesis_to_the_batch(data):
    """Online, from the wrong types at every step: each step's estimate is that of the data up
    to it (step 1: the prior and step 1's clusters), the types of the last steps are the true
    ones, and the last step is the batch solve of the whole hypothesis."""
    truth = from_truth(data, SCENARIO.likelihood, data.truth.trajectory + 0.05)
    wrong = replace(truth, tracks=tuple(replace(t, type=WRONG[t.type]) for t in truth.tracks))
    model = HybridModel.from_config(SCENARIO.estimator, "specular")
    per_step = [truncated(wrong, k) for k in range(1, 11)]
    estimate = smooth_hybrid(model, wrong, per_step, data)
    assert [len(s.map) for s in estimate.steps] == [len(h.tracks) for h in per_step]
    for step in estimate.steps[-3:]:
        assert sorted(e.type for e in step.map) == sorted(t.type for t in truth.tracks)
    last = estimate.steps[-1]
    np.testing.assert_allclose(last.vehicle, estimate.final.trajectory[-1], atol=1e-9)
    np.testing.assert_allclose(last.vehicle_cov, estimate.final.trajectory_cov[-1], atol=1e-12)
    for a, b in zip(last.map, estimate.final.map, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-9)
    # step 1 saw the prior and step 1's clusters only: the batch of step 1 with its types
    one = truncated(truth, 1)
    types = [e.type for e in estimate.steps[0].map]
    one = replace(one, tracks=tuple(replace(t, type=kind) for t, kind in zip(one.tracks, types, strict=True)))
    first, _, _, _ = batch(model.graph, one, data)
    np.testing.assert_allclose(estimate.steps[0].vehicle, first[0], atol=1e-9)
