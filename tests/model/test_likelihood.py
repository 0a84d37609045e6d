import math

import numpy as np
import pytest
from scipy import stats
from support import BS, STATE, reference_diffuse_distance, reference_surface

from slam5g.model.channel import scatter_channel, surface_channel
from slam5g.model.environment import incidence_point
from slam5g.model.likelihood import (
    TABLE_I,
    ClutterModel,
    FragmentModel,
    TypeLikelihood,
    clutter_log_likelihood,
    landmark_log_likelihood,
)

VA = np.array([0.0, 200.0, 40.0])


def test_table_one_values():
    assert TABLE_I["MR"].mean_size == pytest.approx(2.818, abs=1e-3)
    assert TABLE_I["VR"].mean_size == pytest.approx(6.704, abs=1e-3)
    assert TABLE_I["BS"].first_path_std == (0.003, 1e-4, 1e-4, 1e-4, 1e-4)
    assert TABLE_I["VR"].first_path_bias[0] == 0.8 and TABLE_I["VR"].diffuse_mean == 0.435
    assert TABLE_I.surface_types == ("SM", "MR", "VR")
    assert not TABLE_I["SM"].multipath and TABLE_I["MR"].multipath


@pytest.mark.parametrize("kind", ["MR", "VR"])
def test_size_pmf_is_the_shifted_geometric(kind):
    row = TABLE_I[kind]
    n = np.arange(0, 200)
    pmf = np.exp(row.log_size(n))
    assert pmf.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(pmf[: row.min_paths] == 0)
    np.testing.assert_allclose(
        pmf[row.min_paths :], stats.geom.pmf(n[row.min_paths :] - row.min_paths + 1, row.geometric_p)
    )
    assert np.sum(n * pmf) == pytest.approx(row.mean_size)


def test_single_path_types_have_size_one():
    assert TABLE_I["SM"].log_size(1) == 0.0 and TABLE_I["SM"].log_size(2) == -np.inf


def test_first_path_density_matches_scipy(rng):
    row = TABLE_I["VR"]
    h = np.array([400.0, 3.1, 0.2, -3.1, -0.1])
    z = h + row.bias + rng.normal(0, row.std, (50, 5))
    expected = stats.multivariate_normal(np.zeros(5), np.diag(row.std**2)).logpdf(
        np.column_stack([z[:, 0] - h[0] - 0.8, (z[:, 1:] - h[1:] + np.pi) % (2 * np.pi) - np.pi])
    )
    np.testing.assert_allclose(row.log_first_path(z, h), expected, rtol=1e-10)


def test_cluster_log_likelihood_by_hand():
    """An MR cluster of three paths: the three factors of eq. likelihoodfunction_final."""
    z0, _, _ = surface_channel(VA, STATE, BS)
    z0 = z0 + np.array([0.12, 0.004, -0.003, 0.002, 0.01])
    x0, _, _ = incidence_point(VA, STATE[:3], BS)
    q = x0 + np.array([[3.0, 0.5, 1.0], [-2.0, 0.2, -1.5]])  # n = (0, 1, 0): 0.5 and 0.2 m behind
    zd, _, _ = scatter_channel(q, STATE, BS)
    paths = np.vstack([z0, zd])
    h = reference_surface(VA, STATE, BS)
    std = np.array([0.1, 0.008, 0.008, 0.008, 0.008])
    first = stats.multivariate_normal(h + [0.07, 0, 0, 0, 0], np.diag(std**2)).logpdf(z0)
    d = [reference_diffuse_distance(p, STATE, VA, BS) for p in zd]
    np.testing.assert_allclose(d, [0.5, 0.2], atol=1e-9)
    diffuse = stats.norm(0.435, 0.3).logpdf(d).sum()
    size = math.log(0.55 * 0.45)
    got = landmark_log_likelihood(paths, "MR", VA, STATE, BS, TABLE_I, "all-paths")
    assert got == pytest.approx(size + first + diffuse, rel=1e-12)
    spec = landmark_log_likelihood(paths, "MR", VA, STATE, BS, TABLE_I, "specular")
    assert spec == pytest.approx(first, rel=1e-12)
    # the same cluster is impossible for a smooth surface in the all-paths variant
    assert landmark_log_likelihood(paths, "SM", VA, STATE, BS, TABLE_I, "all-paths") == -np.inf


def test_cluster_log_likelihood_batches_over_landmarks_and_states(rng):
    states = np.tile(STATE, (20, 1))
    states[:, :2] += rng.normal(0, 0.5, (20, 2))
    vas = VA + rng.normal(0, 1, (20, 3))
    z0, _, _ = surface_channel(VA, STATE, BS)
    zd, _, _ = scatter_channel(VA / 2 + [[1, 0.4, 0], [0, 0.3, 2], [4, 0.1, 1]], STATE, BS)
    paths = np.vstack([z0, zd])
    batch = landmark_log_likelihood(paths, "VR", vas, states, BS, TABLE_I)
    single = [landmark_log_likelihood(paths, "VR", vas[i], states[i], BS, TABLE_I) for i in range(20)]
    np.testing.assert_allclose(batch, single, rtol=1e-12)


def test_clutter_intensity():
    clutter = ClutterModel(1.0, (0.0, 600.0))
    assert clutter.volume == pytest.approx(600 * 4 * np.pi**4)
    assert clutter.log_intensity == pytest.approx(-math.log(600 * 4 * np.pi**4))
    one, two = np.zeros((1, 5)), np.zeros((2, 5))
    assert clutter_log_likelihood(one, clutter, FragmentModel(), "all-paths") == clutter.log_intensity
    assert clutter_log_likelihood(two, clutter, FragmentModel(), "all-paths") == -np.inf
    assert clutter_log_likelihood(two, clutter, FragmentModel(), "specular") == clutter.log_intensity
    assert ClutterModel().log_intensity == -np.inf


def test_clutter_samples_fill_the_box(rng):
    clutter = ClutterModel(3.0, (100.0, 200.0))
    z = np.vstack([clutter.sample(rng) for _ in range(3000)])
    low = [100, -np.pi, -np.pi / 2, -np.pi, -np.pi / 2]
    high = [200, np.pi, np.pi / 2, np.pi, np.pi / 2]
    for j in range(5):
        assert stats.kstest(z[:, j], stats.uniform(low[j], high[j] - low[j]).cdf).pvalue > 1e-3


def test_invalid_rows_are_rejected():
    with pytest.raises(ValueError, match="diffuse"):
        TypeLikelihood(2, 0.5, (0.0,) * 5, (0.1,) * 5)
    with pytest.raises(ValueError, match="positive"):
        TypeLikelihood(1, 1.0, (0.0,) * 5, (0.1, 0, 0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="TOA range"):
        ClutterModel(1.0)


FRAGMENTS = FragmentModel(rate=0.7, geometric_p=0.2, excess_delay_mean=12.0, toa_range=(150.0, 450.0))


def test_fragment_intensity_by_hand():
    """c_f(Z) = λ_f / V_f · p_f (1 - p_f)^(|Z| - 2) · Π (1/μ_e) exp(-(τ^l - τ^0)/μ_e), written out
    for a 4-path cluster, beside clutter's c(z0) in both variants."""
    paths = np.zeros((4, 5))
    paths[:, 0] = [200.0, 203.0, 210.5, 231.0]
    volume = 300.0 * 4 * math.pi**4
    expected = (
        math.log(0.7 / volume)
        + math.log(0.2)
        + 2 * math.log(0.8)
        + sum(-(t - 200.0) / 12.0 - math.log(12.0) for t in (203.0, 210.5, 231.0))
    )
    assert FRAGMENTS.volume == pytest.approx(volume)
    assert clutter_log_likelihood(paths, ClutterModel(), FRAGMENTS) == pytest.approx(expected, rel=1e-12)
    clutter = ClutterModel(2.0, (0.0, 600.0))
    both = np.logaddexp(clutter.log_intensity, math.log(0.7 / volume))
    assert clutter_log_likelihood(paths, clutter, FRAGMENTS, "specular") == pytest.approx(both, rel=1e-12)
    # one-path clusters are clutter's alone; no fragments, no intensity
    assert clutter_log_likelihood(paths[:1], clutter, FRAGMENTS) == clutter.log_intensity
    assert clutter_log_likelihood(paths, clutter, FragmentModel()) == -np.inf
    sizes, excess = np.array([1, 2, 3]), np.array([0.0, 1.0, 5.0])
    log_c = FRAGMENTS.log_intensity(sizes, excess)
    assert log_c[0] == -np.inf and np.all(np.isfinite(log_c[1:]))


def test_fragment_intensity_is_a_density_over_sizes_and_delays():
    """Σ_|Z| ∫ c_f = λ_f over the first path's box and the L - 1 excess delays: c_f depends on the
    delays through their sum E only, and the orthant's slices of constant E have measure
    E^(L-2) / (L-2)!, so ∫ c_f = V_f Σ_L ∫_0^∞ c_f(L, E) E^(L-2) / (L-2)! dE (midpoint rule)."""
    de = 0.01
    e = np.arange(0.0, 3000.0, de) + de / 2
    total = 0.0
    for size in range(2, 80):
        log_measure = (size - 2) * np.log(e) - math.lgamma(size - 1)
        log_c = FRAGMENTS.log_intensity(np.full(e.shape, size), e)
        total += float(np.sum(np.exp(log_c + log_measure)) * de) * FRAGMENTS.volume
    assert total == pytest.approx(FRAGMENTS.rate * (1 - 0.8**78), rel=1e-4)


def test_fragment_sampler_matches_its_laws():
    """Sizes, excess delays and first-path TOAs of many sampled fragments against the laws the
    intensity claims (fixed seed; KS and χ² tests, and the Poisson count)."""
    rng = np.random.default_rng(7)
    steps = [FRAGMENTS.sample(rng) for _ in range(4000)]
    counts = np.array([len(s) for s in steps])
    assert counts.mean() == pytest.approx(0.7, abs=3 * math.sqrt(0.7 / 4000))
    fragments = [f for s in steps for f in s]
    sizes = np.array([len(f) for f in fragments])
    assert sizes.min() == 2
    observed = np.bincount(np.minimum(sizes - 2, 10), minlength=11)
    law = 0.2 * 0.8 ** np.arange(10)
    expected = len(sizes) * np.append(law, 1 - law.sum())
    assert stats.chisquare(observed, expected).pvalue > 0.01
    assert np.all([np.all(np.diff(f[:, 0]) >= 0) for f in fragments])
    excess = np.concatenate([f[1:, 0] - f[0, 0] for f in fragments])
    assert stats.kstest(excess, stats.expon(scale=12.0).cdf).pvalue > 0.01
    first = np.array([f[0, 0] for f in fragments])
    assert stats.kstest(first, stats.uniform(150.0, 300.0).cdf).pvalue > 0.01
    assert FragmentModel().sample(rng) == []


def test_fragment_model_refuses_nonsense():
    with pytest.raises(ValueError, match="needs a TOA range"):
        FragmentModel(rate=1.0)
    with pytest.raises(ValueError, match="geometric_p"):
        FragmentModel(geometric_p=0.0)
    with pytest.raises(ValueError, match="excess_delay_mean"):
        FragmentModel(excess_delay_mean=0.0)


#: A BS row of several paths (docs/likelihood.md §A BS cluster of several paths).
BS_ROW = TypeLikelihood(1, 0.6, (0.0,) * 5, (0.003, 1e-4, 1e-4, 1e-4, 1e-4), excess_delay_mean=2.0)


def test_a_bs_cluster_of_several_paths_by_hand():
    """log ℓ = log N(z0; h) + log p(|Z|) + Σ_l (−(τ^l − τ^0)/μ_e − log μ_e); one path: the
    one-path row's first-path term plus log p."""
    from slam5g.model.channel import los_path

    model = TABLE_I.with_rows({"BS": BS_ROW})
    h = los_path(STATE, BS)
    z0 = h + np.array([0.002, 1e-4, 0.0, -1e-4, 0.0])
    later = np.array([[z0[0] + 0.5, 1.0, 0.2, 0.3, -0.1], [z0[0] + 3.0, -2.0, 0.1, 1.0, 0.4]])
    paths = np.vstack([z0, later])
    got = landmark_log_likelihood(paths, "BS", BS, STATE, BS, model)
    first = float(np.sum(stats.norm.logpdf(z0 - h, 0.0, BS_ROW.std)))
    expected = first + math.log(0.6) + 2 * math.log(0.4) - (0.5 + 3.0) / 2.0 - 2 * math.log(2.0)
    assert got == pytest.approx(expected, rel=1e-12)
    alone = landmark_log_likelihood(z0[None], "BS", BS, STATE, BS, model)
    assert alone == pytest.approx(first + math.log(0.6), rel=1e-12)
    assert landmark_log_likelihood(paths, "BS", BS, STATE, BS, TABLE_I) == -np.inf  # Table I: one path
    assert BS_ROW.multipath and BS_ROW.to_table()["excess_delay_mean"] == 2.0


def test_a_bs_row_has_the_excess_law_or_none():
    with pytest.raises(ValueError, match="excess_delay_mean"):
        TypeLikelihood(1, 1.0, (0.0,) * 5, (1.0,) * 5, excess_delay_mean=2.0)  # one path
    with pytest.raises(ValueError, match="excess_delay_mean"):
        TypeLikelihood(1, 0.5, (0.0,) * 5, (1.0,) * 5, 0.0, 1.0, excess_delay_mean=2.0)  # and a d̂ law
    with pytest.raises(ValueError, match="excess_delay_mean"):
        TypeLikelihood(1, 0.5, (0.0,) * 5, (1.0,) * 5, excess_delay_mean=0.0)
