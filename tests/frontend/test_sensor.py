"""The measurement rows of a cluster: analytic and regression linearisations, iteration."""

import numpy as np
import pytest
from support import BS, STATE

from slam5g.frontend.rows import RowTable
from slam5g.frontend.sensor import StepClusters, _regression, cluster_sums, condition, surface_distance
from slam5g.model.channel import surface_channel
from slam5g.model.inverse import diffuse_distance, scatter_point
from slam5g.model.likelihood import TABLE_I
from slam5g.model.simulate import diffuse_paths

VA = np.array([0.0, 200.0, 40.0])


def vr(pairs: int) -> RowTable:
    """The VR row of Table I for each of ``pairs`` pairs."""
    return RowTable.of(TABLE_I, ("VR",)).take(np.zeros(pairs, np.int64))


def cluster(rng, n=6):
    z0, _, _ = surface_channel(VA, STATE, BS)
    z0 = z0 + TABLE_I["VR"].bias
    return np.vstack([z0, diffuse_paths(VA, STATE, BS, z0[0], n - 1, TABLE_I["VR"], 5.0, rng)])


def test_regression_tends_to_the_jacobian_as_the_covariance_shrinks(rng):
    paths = cluster(rng)[1:]
    mean = (VA + [0.5, -1.0, 2.0])[None]
    cov = np.diag([1e-6, 2e-6, 1e-6])[None]
    pair = np.zeros(len(paths), np.int64)
    d, g, omega = _regression(scatter_point(paths, STATE, BS)[0], pair, mean, cov, BS)
    d0, _, _, g0 = diffuse_distance(paths, STATE, mean[pair], BS)
    np.testing.assert_allclose(d, d0, atol=1e-9)
    np.testing.assert_allclose(g, g0, atol=1e-5)
    assert np.all(omega >= 0) and np.all(omega < 1e-10)


def test_regression_of_pairs_is_that_of_each_pair_alone(rng):
    """Paths of three pairs (Gaussians), interleaved: each path's regression is that of its
    pair's Gaussian alone."""
    paths = cluster(rng, 10)[1:]
    points = scatter_point(paths, STATE, BS)[0]
    mean = VA + rng.normal(0.0, 2.0, (3, 3))
    a = rng.normal(0.0, 1.0, (3, 3, 3))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(3)
    pair = np.array([2, 0, 1, 0, 2, 2, 1, 0, 1])
    together = _regression(points, pair, mean, cov, BS)
    for p in range(3):
        rows = np.flatnonzero(pair == p)
        alone = _regression(points[rows], np.zeros(len(rows), np.int64), mean[p : p + 1], cov[p : p + 1], BS)
        for x, y in zip(together, alone, strict=True):
            np.testing.assert_allclose(x[rows], y, rtol=1e-13, atol=1e-13)


def test_regression_against_monte_carlo(rng):
    """Slope and mean of the regression against a least-squares fit to 40 000 samples."""
    paths = cluster(rng)[1:]
    mean = VA + np.array([0.3, 0.0, -1.0])
    cov = np.diag([0.5, 4.0, 3.0]) ** 2
    d, g, omega = _regression(
        scatter_point(paths, STATE, BS)[0], np.zeros(len(paths), np.int64), mean[None], cov[None], BS
    )
    x = rng.multivariate_normal(mean, cov, 40000)
    samples, *_ = diffuse_distance(paths[None], STATE, x[:, None, :], BS)
    design = np.column_stack([np.ones(len(x)), x - mean])
    coef, *_ = np.linalg.lstsq(design, samples, rcond=None)
    np.testing.assert_allclose(d, coef[0], atol=0.02)
    np.testing.assert_allclose(g, coef[1:].T, atol=0.01)
    residual = samples - design @ coef
    assert np.all(omega <= residual.var(axis=0) + 1e-3)  # the 6-point rule misses cross terms


def test_sums_of_a_cluster_count_its_rows(rng):
    paths = cluster(rng, 5)
    clusters = StepClusters.from_paths([paths, paths[:1], paths[:3]])
    pairs = clusters.pairs(np.array([2, 0, 1, 0]))
    mean = np.broadcast_to(VA, (4, 3))
    state = np.tile(STATE, (4, 1))
    sums = cluster_sums("VR", vr(4), "all-paths", mean, mean, state, pairs, BS)
    np.testing.assert_array_equal(sums.total.rows, [7, 9, 5, 9])
    np.testing.assert_array_equal(pairs.diffuse[pairs.pair == 1], paths[1:])
    np.testing.assert_array_equal(pairs.diffuse[pairs.pair == 0], paths[1:3])
    # the sums of a pair do not depend on the other pairs of the batch
    alone = cluster_sums(
        "VR", vr(1), "all-paths", mean[:1], mean[:1], state[:1], clusters.pairs(np.array([0])), BS
    )
    np.testing.assert_allclose(alone.total.info[0], sums.total.info[1])
    np.testing.assert_allclose(alone.total.quadratic[0], sums.total.quadratic[3])
    assert cluster_sums("VR", vr(4), "specular", mean, mean, state, pairs, BS).diffuse is None


@pytest.mark.parametrize("linearisation", ["ekf", "slr"])
def test_iterations_converge_towards_the_truth(rng, linearisation):
    paths = cluster(rng)
    pairs = StepClusters.from_paths([paths]).pairs(np.array([0]))
    cov = np.diag([2.0, 3.0, 3.0]) ** 2
    prior = VA + np.array([1.0, -2.0, 2.5])
    posts = [
        condition(
            "VR",
            vr(1),
            "all-paths",
            prior[None],
            cov[None],
            STATE[None],
            pairs,
            BS,
            iterations=i,
            linearisation=linearisation,
        )
        for i in (1, 2, 6, 7)
    ]
    np.testing.assert_allclose(posts[2].mean, posts[3].mean, atol=1e-3)  # converged
    assert np.linalg.norm(posts[2].mean[0] - VA) < np.linalg.norm(prior - VA)
    assert np.all(np.linalg.eigvalsh(posts[2].cov[0]) > 0)


@pytest.mark.parametrize("variant", ["all-paths", "specular"])
def test_the_gates_linearisation_gives_the_update_bit_for_bit(rng, variant):
    """condition(at_prior=h, dh at the prior means) is condition() bit for bit; another row's
    linearisation changes it (the rows must line up)."""
    from slam5g.model.channel import channel

    clusters = StepClusters.from_paths([cluster(rng, 4), cluster(rng, 1), cluster(rng, 6)])
    pairs = clusters.pairs(np.array([2, 0, 1, 0]))
    mean = VA + rng.normal(0, 1, (4, 3))
    cov = np.broadcast_to(np.diag([0.3, 0.5, 0.2]), (4, 3, 3))
    state = STATE + np.column_stack([rng.normal(0, 0.5, (4, 2)), np.zeros((4, 4)), rng.normal(0, 1, 4)])
    h, dh, _ = channel("VR", mean, state, BS, wrt_state=False)
    args = ("VR", vr(4), variant, mean, cov, state, pairs, BS)
    plain = condition(*args, iterations=2)
    reused = condition(*args, iterations=2, at_prior=(h, dh))
    for a, b in (
        (plain.mean, reused.mean),
        (plain.cov, reused.cov),
        (plain.log_marginal, reused.log_marginal),
    ):
        np.testing.assert_array_equal(a, b)
    shuffled = condition(*args, iterations=2, at_prior=(h[::-1], dh[::-1]))
    assert not np.allclose(shuffled.mean, plain.mean)


def test_shared_scatter_points_give_the_same_distances_bit_for_bit(rng):
    """d̂ and ∂d̂/∂v from the step's shared scatter points equal diffuse_distance's exactly, and
    the rows of a pair are the same with and without them."""
    clusters = StepClusters.from_paths([cluster(rng, 4), cluster(rng, 1), cluster(rng, 6)])
    states = STATE + np.column_stack([rng.normal(0, 0.5, (5, 2)), np.zeros((5, 4)), rng.normal(0, 1, 5)])
    scatter = clusters.scatter_points(states, BS)
    particle = np.array([4, 0, 2, 2])
    pairs = clusters.pairs(np.array([2, 0, 1, 0]), particle, scatter)
    va = VA + rng.normal(0, 1, (len(pairs.pair), 3))
    d, g = surface_distance(pairs.scatter, va, BS)
    d0, _, _, g0 = diffuse_distance(pairs.diffuse, states[particle][pairs.pair], va, BS)
    assert np.array_equal(d, d0) and np.array_equal(g, g0)
    mean = VA + rng.normal(0, 1, (4, 3))
    cov = np.broadcast_to(np.diag([0.3, 0.5, 0.2]), (4, 3, 3))
    plain = clusters.pairs(np.array([2, 0, 1, 0]))
    for lin_cov in (None, cov):
        a = cluster_sums("VR", vr(4), "all-paths", mean, mean, states[particle], pairs, BS, lin_cov=lin_cov)
        b = cluster_sums("VR", vr(4), "all-paths", mean, mean, states[particle], plain, BS, lin_cov=lin_cov)
        for field in ("info", "vector", "quadratic", "log_var", "rows"):
            assert np.array_equal(getattr(a.diffuse, field), getattr(b.diffuse, field))


def test_the_toa_pre_gate_loses_no_pair_within_the_gate(rng):
    """gated_distances against the full Mahalanobis distance of every pair: equal within the
    gate, inf only beyond it (the TOA's term bounds the distance)."""
    from slam5g.frontend.sensor import gated_distances
    from slam5g.model.geometry import wrap_channel

    first = rng.normal(0.0, 1.0, (7, 5)) * [30.0, 2.0, 0.5, 2.0, 0.5]
    h = first[rng.integers(0, 7, 300)] + rng.normal(0.0, 1.0, (300, 5)) * [3.0, 0.1, 0.05, 0.1, 0.05]
    a = rng.normal(0.0, 1.0, (300, 5, 5)) * [1.0, 0.05, 0.05, 0.05, 0.05]
    innovation = a @ np.swapaxes(a, -1, -2) + np.diag([0.5, 1e-3, 1e-3, 1e-3, 1e-3])
    e = wrap_channel(first[None] - h[:, None])
    full = np.einsum("sji,sik,sjk->sj", e, np.linalg.inv(innovation), e)
    for gate in (5.0, 60.0, 1e4):
        got = gated_distances(first, h, innovation, gate)
        inside = full <= gate
        assert 0 < inside.sum() < inside.size or gate == 1e4
        np.testing.assert_allclose(got[inside], full[inside], rtol=1e-9)
        assert np.all(np.isinf(got) <= ~inside)  # inf only for pairs beyond the gate
        assert np.all((got <= gate) == inside)


def test_a_pair_on_the_gate_whose_distance_is_its_toa_alone_is_kept():
    """e along S's first column: eᵀS⁻¹e = e_τ²/S_ττ, the TOA bound is tight, and with an
    ill-conditioned S (cond 1e10) the computed distance falls below the bound by rounding; a
    pair exactly on the gate must be kept (with a margin of 1e-9 half of these seeds fail)."""
    from slam5g.frontend.sensor import gated_distances

    for seed in range(40):
        rng = np.random.default_rng(seed)
        q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
        innovation = (q * np.logspace(0, -10, 5)) @ q.T
        innovation = 0.5 * (innovation + innovation.T)
        first, h = 0.05 * innovation[:1, :], np.zeros((1, 5))
        own = gated_distances(first, h, innovation[None], np.inf)[0, 0]
        assert gated_distances(first, h, innovation[None], own)[0, 0] == own
