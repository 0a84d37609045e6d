"""Unit tests of the custom factors (the design card's "unit tests of the custom factors")."""

import gtsam
import numpy as np
import pytest
from support import BS, STATE, random_geometry

from slam5g.factors import (
    FactorShapeError,
    channel_factor,
    custom_factor,
    diffuse_factor,
    los_factor,
    motion_factor,
    prior_factor,
)
from slam5g.model.channel import channel, los_channel, scatter_channel
from slam5g.model.environment import incidence_point, surface_plane
from slam5g.model.likelihood import TABLE_I
from slam5g.model.vehicle import transition

X = STATE[[0, 1, 3, 6]]
VA = np.array([0.0, 200.0, 40.0])


def values(**vectors):
    v = gtsam.Values()
    for key, x in vectors.items():
        v.insert(int(key[1:]), np.asarray(x, dtype=float))
    return v


def numerical_whitened_jacobian(factor, v, sigmas, step=1e-6):
    """Central differences of the whitened error through Values.retract, per key."""
    out = []
    for key in factor.keys():
        dim = len(v.atVector(key))
        cols = []
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = step
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            plus.insert(key, d)
            minus.insert(key, -d)
            e_plus = factor.unwhitenedError(v.retract(plus))
            e_minus = factor.unwhitenedError(v.retract(minus))
            cols.append((e_plus - e_minus) / (2 * step) / sigmas)
        out.append(np.column_stack(cols))
    return np.hstack(out)


def mr_diffuse_path(state=STATE, depth=0.6):
    x0, _, _ = incidence_point(VA, state[:3], BS)
    _, n = surface_plane(VA, BS)
    z, _, _ = scatter_channel(x0 + np.array([4.0, 0.0, 2.0]) + depth * n, state, BS)
    return z


def factor_cases(rng, near_degenerate=False):
    """(factor, values, sigmas) of every factor type at random points."""
    bs, va, states = random_geometry(rng, 4, near_wall=near_degenerate)
    out = []
    for s, v_lm in zip(states, va, strict=True):
        x = s[[0, 1, 3, 6]]
        z, _, _ = channel("MR", v_lm, s, bs)
        z = z + rng.normal(0, 0.01, 5)
        std = TABLE_I["MR"].std
        out.append(
            (
                channel_factor(1, 2, z, "MR", bs, vehicle_height=s[2]),
                values(x1=x, x2=v_lm + rng.normal(0, 0.5, 3)),
                std,
            )
        )
        out.append(
            (
                los_factor(1, los_channel(s, bs)[0], bs, vehicle_height=s[2]),
                values(x1=x + rng.normal(0, 0.1, 4)),
                TABLE_I["BS"].std,
            )
        )
        zq, _, _ = scatter_channel(v_lm * 0.5 + rng.normal(0, 3, 3), s, bs)
        out.append(
            (diffuse_factor(1, 2, zq, "VR", bs, vehicle_height=s[2]), values(x1=x, x2=v_lm), np.array([0.3]))
        )
        cluster = np.array([scatter_channel(v_lm * 0.5 + rng.normal(0, 3, 3), s, bs)[0] for _ in range(3)])
        out.append(
            (
                diffuse_factor(1, 2, cluster, "MR", bs, vehicle_height=s[2]),
                values(x1=x, x2=v_lm + rng.normal(0, 0.5, 3)),
                np.full(3, 0.3),
            )
        )
        q = np.array([0.2, 0.2, 1e-3, 0.2])
        turn = 1e-9 if near_degenerate else float(rng.uniform(-0.5, 0.5))
        out.append((motion_factor(1, 2, 0.5, 22.22, turn, q), values(x1=x, x2=x + rng.normal(0, 1, 4)), q))
        out.append(
            (
                prior_factor(1, x, np.array([0.3, 0.3, 0.03, 0.3])),
                values(x1=x + rng.normal(0, 1, 4)),
                np.array([0.3, 0.3, 0.03, 0.3]),
            )
        )
    return out


@pytest.mark.parametrize("near_degenerate", [False, True])
def test_jacobians_against_central_differences(rng, near_degenerate):
    for factor, v, sigmas in factor_cases(rng, near_degenerate):
        a, _ = factor.linearize(v).jacobian()
        np.testing.assert_allclose(a, numerical_whitened_jacobian(factor, v, sigmas), rtol=1e-5, atol=1e-4)


def test_linearize_gives_minus_the_whitened_error(rng):
    for factor, v, sigmas in factor_cases(rng):
        _, b = factor.linearize(v).jacobian()
        np.testing.assert_allclose(b, -factor.unwhitenedError(v) / sigmas, rtol=1e-12, atol=1e-12)
        assert factor.error(v) == pytest.approx(0.5 * np.sum(b**2), rel=1e-12)


def test_zero_residual_at_noise_free_truth():
    for kind, va in (("SM", np.array([200.0, 0, 40])), ("MR", VA), ("VR", np.array([-200.0, 0, 40]))):
        z, _, _ = channel(kind, va, STATE, BS)
        f = channel_factor(1, 2, z + TABLE_I[kind].bias, kind, BS)
        np.testing.assert_allclose(f.unwhitenedError(values(x1=X, x2=va)), 0, atol=1e-9)
    f = los_factor(1, los_channel(STATE, BS)[0], BS)
    np.testing.assert_allclose(f.unwhitenedError(values(x1=X)), 0, atol=1e-9)
    f = diffuse_factor(1, 2, mr_diffuse_path(depth=0.435), "MR", BS)
    np.testing.assert_allclose(f.unwhitenedError(values(x1=X, x2=VA)), 0, atol=1e-7)
    nxt, _ = transition(STATE, 0.5)
    f = motion_factor(1, 2, 0.5, 22.22, np.pi / 10, [0.2, 0.2, 1e-3, 0.2])
    np.testing.assert_allclose(f.unwhitenedError(values(x1=X, x2=nxt[[0, 1, 3, 6]])), 0, atol=1e-12)


def test_angle_wrap_across_pi():
    state = STATE.copy()
    state[3] = 0.0
    bs = np.array([-100.0, 1e-9, 40.0])  # the AOA azimuth of the LOS is +pi (just)
    z, _, _ = los_channel(state, bs)
    z[1] = -np.pi + 1e-4  # the same direction, measured across the cut
    r = los_factor(1, z, bs).unwhitenedError(values(x1=state[[0, 1, 3, 6]]))
    assert abs(r[1]) < 2e-4
    f = prior_factor(1, [0, 0, np.pi - 0.01, 0], [1, 1, 1, 1])
    assert abs(f.unwhitenedError(values(x1=[0, 0, -np.pi + 0.01, 0]))[2]) == pytest.approx(0.02)


def test_los_factor_by_hand():
    z = np.array([372.0, 1.0, 0.5, -2.0, -0.4])
    r = los_factor(7, z, BS).unwhitenedError(values(x7=X))
    p = STATE[:3]
    d = BS - p
    tau = np.linalg.norm(d) + 300.0
    aoa_az = np.arctan2(d[1], d[0]) - np.pi / 2
    aoa_el = np.arcsin(d[2] / np.linalg.norm(d))
    aod_az = np.arctan2(-d[1], -d[0])
    aod_el = np.arcsin(-d[2] / np.linalg.norm(d))
    expected = np.array([tau, aoa_az, aoa_el, aod_az, aod_el]) - z
    expected[[1, 3]] = (expected[[1, 3]] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(r, expected, atol=1e-12)


def test_small_graph_with_a_closed_form_optimum():
    """Two priors on one state: the optimum is the precision-weighted mean."""
    m1, s1 = np.array([1.0, 2.0, 0.1, 5.0]), np.array([0.5, 1.0, 0.2, 2.0])
    m2, s2 = np.array([2.0, 0.0, 0.3, 4.0]), np.array([1.0, 0.5, 0.1, 1.0])
    g = gtsam.NonlinearFactorGraph()
    g.add(prior_factor(0, m1, s1))
    g.add(prior_factor(0, m2, s2))
    result = gtsam.LevenbergMarquardtOptimizer(
        g, values(x0=np.zeros(4)), gtsam.LevenbergMarquardtParams()
    ).optimize()
    w1, w2 = 1 / s1**2, 1 / s2**2
    np.testing.assert_allclose(result.atVector(0), (w1 * m1 + w2 * m2) / (w1 + w2), atol=1e-9)
    np.testing.assert_allclose(
        np.diag(gtsam.Marginals(g, result).marginalCovariance(0)), 1 / (w1 + w2), rtol=1e-9
    )


def test_localisation_from_the_los_converges_to_the_truth():
    g = gtsam.NonlinearFactorGraph()
    g.add(prior_factor(0, X + [0.9, 0.9, 0.09, 0.9], [0.3, 0.3, 0.03, 0.3]))
    g.add(los_factor(0, los_channel(STATE, BS)[0], BS))
    result = gtsam.LevenbergMarquardtOptimizer(
        g, values(x0=X + [0.9, 0.9, 0.09, 0.9]), gtsam.LevenbergMarquardtParams()
    ).optimize()
    np.testing.assert_allclose(result.atVector(0), X, atol=5e-3)


@pytest.mark.parametrize("robust", [None, ("cauchy", 0.5)])
def test_robust_kernel_absorbs_a_mis_association(robust):
    """A landmark seen by six correct first paths and one path of another wall."""
    sm = np.array([200.0, 0, 40])
    g = gtsam.NonlinearFactorGraph()
    states = []
    s = STATE.copy()
    for k in range(7):
        x = s[[0, 1, 3, 6]]
        states.append(x)
        g.add(prior_factor(k, x, [1e-3, 1e-3, 1e-5, 1e-3]))  # the vehicle is known here
        z, _, _ = channel("SM", sm if k != 3 else VA, s, BS)
        g.add(channel_factor(k, 100, z, "SM", BS, robust=robust))
        s, _ = transition(s, 0.5)
    v = gtsam.Values()
    for k, x in enumerate(states):
        v.insert(k, x)
    v.insert(100, sm + np.array([0.3, -0.2, 0.1]))
    result = gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
    error = np.linalg.norm(result.atVector(100) - sm)
    if robust is None:
        assert error > 1.0
    else:
        assert error < 0.05


def test_a_shape_error_raises_instead_of_crashing():
    f = custom_factor("bad factor", [0], [2], lambda x: (x, [np.eye(3)]), np.ones(2))
    with pytest.raises(FactorShapeError, match="Jacobian 0 of shape \\(3, 3\\), expected \\(2, 2\\)"):
        f.linearize(values(x0=[1.0, 2.0]))
    f = custom_factor("bad residual", [0], [2], lambda x: (np.append(x, 1.0), [np.eye(2)]), np.ones(2))
    with pytest.raises(FactorShapeError, match="residual of shape \\(3,\\)"):
        f.unwhitenedError(values(x0=[1.0, 2.0]))
    f = custom_factor("nan residual", [0], [2], lambda x: (x * np.nan, [np.eye(2)]), np.ones(2))
    g = gtsam.NonlinearFactorGraph()
    g.add(f)
    with pytest.raises(FactorShapeError):
        gtsam.LevenbergMarquardtOptimizer(
            g, values(x0=[1.0, 2.0]), gtsam.LevenbergMarquardtParams()
        ).optimize()
    with pytest.raises(ValueError, match="positive"):
        prior_factor(0, np.zeros(4), [1, 0, 1, 1])
    with pytest.raises(ValueError, match="no diffuse paths"):
        diffuse_factor(0, 1, np.zeros(5), "SM", BS)


def test_the_last_evaluation_is_reused_only_at_the_same_values():
    calls = []

    def residual(x):
        calls.append(x.copy())
        return np.array([x[0] ** 2, x[0] * x[1]]), [np.array([[2 * x[0], 0.0], [x[1], x[0]]])]

    f = custom_factor("counted", [0], [2], residual, np.ones(2))
    v1, v2 = values(x0=[1.0, 2.0]), values(x0=[3.0, -1.0])
    e = f.unwhitenedError(v1)
    a, b = f.linearize(v1).jacobian()  # LM's order: the error, then the linearisation
    assert len(calls) == 1
    np.testing.assert_allclose(a, [[2.0, 0.0], [2.0, 1.0]])
    np.testing.assert_allclose(b, -e)
    e[:] = 99.0  # the caller's copy: the cache is not touched
    np.testing.assert_allclose(f.unwhitenedError(v1), [1.0, 2.0])
    np.testing.assert_allclose(f.unwhitenedError(v2), [9.0, -3.0])
    np.testing.assert_allclose(f.unwhitenedError(v1), [1.0, 2.0])
    assert len(calls) == 3
    # a failing evaluation leaves the cache as it was
    bad = values(x0=[np.inf, 1.0])
    with pytest.raises(FactorShapeError, match="finite"):
        f.unwhitenedError(bad)
    np.testing.assert_allclose(f.unwhitenedError(v1), [1.0, 2.0])
    assert len(calls) == 4


def test_jacobians_are_checked_only_when_asked_for():
    """A finite residual with a non-finite Jacobian (an LM trial point at a degenerate geometry)
    still has an error; only its linearisation fails."""
    f = custom_factor("kinked", [0], [1], lambda x: (np.abs(x), [np.array([[np.nan]])]), np.ones(1))
    assert f.error(values(x0=[2.0])) == pytest.approx(2.0)
    with pytest.raises(FactorShapeError, match="Jacobian 0"):
        f.linearize(values(x0=[2.0]))


def test_a_clusters_diffuse_factor_is_the_product_of_its_paths_factors(rng):
    bs, va, states = random_geometry(rng, 1)
    s, v_lm = states[0], va[0]
    paths = np.array([scatter_channel(v_lm * 0.5 + rng.normal(0, 3, 3), s, bs)[0] for _ in range(4)])
    v = values(x1=s[[0, 1, 3, 6]] + rng.normal(0, 0.1, 4), x2=v_lm + rng.normal(0, 1.0, 3))
    grouped = diffuse_factor(1, 2, paths, "VR", bs, vehicle_height=s[2])
    single = [diffuse_factor(1, 2, z, "VR", bs, vehicle_height=s[2]) for z in paths]
    assert grouped.error(v) == pytest.approx(sum(f.error(v) for f in single), rel=1e-12)
    a, b = grouped.linearize(v).jacobian()
    rows = [f.linearize(v).jacobian() for f in single]
    np.testing.assert_allclose(a, np.vstack([r[0] for r in rows]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b, np.concatenate([r[1] for r in rows]), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match=r"paths of shape \(2, 4\)"):
        diffuse_factor(1, 2, np.zeros((2, 4)), "VR", bs)
