import numpy as np
from scipy import stats

from slam5g.frontend.gaussian import mahalanobis, row_sums, update


def test_information_update_equals_the_kalman_update(rng):
    for rows in (1, 3, 5, 11):
        mean = rng.normal(0, 10, 3)
        a = rng.normal(size=(3, 3))
        cov = a @ a.T + 0.1 * np.eye(3)
        h = rng.normal(size=(rows, 3))
        var = rng.uniform(0.01, 2, rows)
        e = rng.normal(size=rows)
        s = h @ cov @ h.T + np.diag(var)
        gain = cov @ h.T @ np.linalg.inv(s)
        sums = row_sums(e, h, var)
        m_post, p_post, log_l = update(mean, cov, sums)
        np.testing.assert_allclose(m_post, mean + gain @ e, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(p_post, cov - gain @ h @ cov, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(log_l, stats.multivariate_normal(np.zeros(rows), s).logpdf(e), rtol=1e-10)
        np.testing.assert_allclose(mahalanobis(cov, sums), e @ np.linalg.solve(s, e), rtol=1e-9)


def test_sums_add_like_stacked_rows(rng):
    h = rng.normal(size=(7, 3))
    var = rng.uniform(0.1, 1, 7)
    e = rng.normal(size=7)
    both = row_sums(e[:4], h[:4], var[:4]) + row_sums(e[4:], h[4:], var[4:])
    full = row_sums(e, h, var)
    for name in ("info", "vector", "quadratic", "log_var", "rows"):
        np.testing.assert_allclose(getattr(both, name), getattr(full, name))


def test_batched_update(rng):
    mean = rng.normal(size=(4, 6, 3))
    cov = np.broadcast_to(np.eye(3) * 2, (4, 6, 3, 3))
    h = rng.normal(size=(4, 6, 5, 3))
    e = rng.normal(size=(4, 6, 5))
    var = np.full((4, 6, 5), 0.3)
    m, p, log_l = update(mean, cov, row_sums(e, h, var))
    for i, j in [(0, 0), (3, 5), (2, 1)]:
        m1, p1, l1 = update(mean[i, j], cov[i, j], row_sums(e[i, j], h[i, j], var[i, j]))
        np.testing.assert_allclose(m[i, j], m1)
        np.testing.assert_allclose(p[i, j], p1)
        np.testing.assert_allclose(log_l[i, j], l1)
