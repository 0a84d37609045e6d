"""The cascade ESPRIT and the clustering: accuracy against the CRB, resolution, false alarms,
unwrapping, clusters.  A reduced configuration (64 subcarriers, 4 x 4 arrays) by default; the
paper's configuration under ``slow``."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from slam5g.model.geometry import az_el
from slam5g.phy.array import direction, spatial_frequencies, steering_from_frequencies
from slam5g.phy.clusters import LINKAGES, ClusterParams, cluster_paths
from slam5g.phy.config import ArrayConfig, PhyConfig
from slam5g.phy.crb import single_path_crb
from slam5g.phy.estimator import (
    EspritParams,
    EstimatedPaths,
    calibrate_threshold,
    compressed_columns,
    covariance_eigh,
    detection_threshold,
    duplicates,
    estimate_paths,
    gram_matrix,
    hankel_covariance,
    kept_column_statistics,
    merge_delays,
    noise_level,
    noise_only_statistics,
    refine_frequency,
    unwrap_delays,
)
from slam5g.phy.paths import PathSet
from slam5g.phy.signal import channel_tensor, observe

REDUCED = PhyConfig(
    subcarriers=64,
    ue_array=ArrayConfig(rows=4, cols=4),
    bs_array=ArrayConfig(rows=4, cols=4, boresight=(0.0, 0.0, -1.0)),
)
FULL = PhyConfig()
#: Single linkage alone (no Fermat rule), at a tight angle scale.
SINGLE = ClusterParams(delta_u=0.22, linkage="single", fermat=None)


def rayleigh(phy: PhyConfig) -> float:
    """c/B [m]."""
    return phy.unambiguous_delay / phy.subcarriers


def gain_of(phy: PhyConfig, snr_db: float, phase: float | np.ndarray = 0.0) -> np.ndarray:
    """|g| giving an integrated SNR |g|² N N_R N_T / σ² of ``snr_db``."""
    cells = phy.subcarriers * phy.ue_array.elements * phy.bs_array.elements
    return np.sqrt(10 ** (snr_db / 10) * phy.noise_variance / cells) * np.exp(1j * np.asarray(phase))


def paths_of(phy: PhyConfig, toa, nu_rx, nu_tx, gain) -> PathSet:
    """Paths with given TOAs [m] and spatial frequencies at the UE (vehicle frame) and the BS."""
    toa = np.atleast_1d(np.asarray(toa, dtype=float))
    n = len(toa)
    rx, _ = az_el(direction(phy.ue_array, np.reshape(nu_rx, (n, 2))))
    tx, _ = az_el(direction(phy.bs_array, np.reshape(nu_tx, (n, 2))))
    z = np.column_stack([toa, rx, tx])
    return PathSet.from_z(
        np.atleast_1d(gain), z, np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros((n, 3))
    )


def observed(phy: PhyConfig, paths: PathSet, rng: np.random.Generator) -> np.ndarray:
    return observe(channel_tensor(paths, phy), phy, rng)


def single_path_errors(phy: PhyConfig, snr_db: float, trials: int, rng: np.random.Generator) -> dict:
    """Errors of the strongest estimated path against one true path, with their bounds."""
    err, norm_angles, gains = [], [], []
    for _ in range(trials):
        nu_r, nu_t = rng.uniform(-0.55, 0.55, 2), rng.uniform(-0.55, 0.55, 2)
        toa = rng.uniform(300.0, 590.0)
        g = gain_of(phy, snr_db, rng.uniform(0, 2 * np.pi))
        paths = paths_of(phy, toa, nu_r, nu_t, g)
        est = estimate_paths(observed(phy, paths, rng), phy)
        assert len(est) >= 1
        i = int(np.argmax(np.abs(est.gain)))
        err.append(np.r_[est.toa[i] - toa, est.nu_rx[i] - nu_r, est.nu_tx[i] - nu_t])
        bound = single_path_crb(phy, g, paths.aoa_az, paths.aoa_el, paths.aod_az, paths.aod_el)
        dz = est.z[i] - paths.z[0]
        dz[[1, 3]] = (dz[[1, 3]] + np.pi) % (2 * np.pi) - np.pi
        norm_angles.append(dz[1:] / bound.std_z[0, 1:])
        gains.append(est.gain[i] - g)
    bound = single_path_crb(phy, gain_of(phy, snr_db), 0.0, 0.5, 0.0, -0.5)
    crb = np.sqrt(np.r_[bound.toa, bound.nu_rx, bound.nu_tx])
    return {
        "ratio": np.sqrt(np.mean(np.square(err), axis=0)) / crb,
        "angles": np.sqrt(np.mean(np.square(norm_angles), axis=0)),
        "gain": np.sqrt(np.mean(np.abs(gains) ** 2) / (2 * bound.gain)),
    }


@pytest.mark.parametrize("snr_db", [40.0, 60.0])
def test_a_single_path_is_estimated_within_twice_the_crb(snr_db):
    """RMSE of τ and of the four spatial frequencies, 200 trials (relative s.e. of an RMSE ≈ 5 %),
    an independent stream per SNR."""
    out = single_path_errors(REDUCED, snr_db, 200, np.random.default_rng((20201207, int(snr_db))))
    assert np.all(out["ratio"] <= 2.0), out
    assert np.all(out["ratio"] >= 0.7), out  # an error-free "estimator" would be a bug too
    assert np.all(out["angles"] <= 2.0), out  # the same in az/el, each trial against its own bound
    assert out["gain"] <= 2.0, out


@pytest.mark.slow
@pytest.mark.parametrize("snr_db", [40.0, 60.0])
def test_a_single_path_is_estimated_within_twice_the_crb_at_full_size(snr_db):
    out = single_path_errors(FULL, snr_db, 200, np.random.default_rng((20201207, int(snr_db))))
    assert np.all(out["ratio"] <= 2.0) and np.all(out["ratio"] >= 0.7), out
    assert np.all(out["angles"] <= 2.0) and out["gain"] <= 2.0, out


def pair_trials(
    phy: PhyConfig,
    rng: np.random.Generator,
    separation: float,
    dnu: float,
    trials: int,
    params: EspritParams | None = None,
) -> tuple[float, float]:
    """Two paths at 50 dB each, ``separation`` c/B apart in delay and ``dnu`` apart in ν_1 at both
    arrays, random phases.  Returns the fraction with both found (within c/(4B) in delay and a
    tenth of a Rayleigh width in ν at both ends) and the fraction with one estimate near them."""
    both = one = 0
    width = 1.0 / (phy.ue_array.rows * phy.ue_array.spacing)
    for _ in range(trials):
        nu_r, nu_t = rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.3, 0.3, 2)
        toa = rng.uniform(300.0, 500.0) + np.array([0.0, separation * rayleigh(phy)])
        step = np.array([dnu / 2, 0.0])
        rx, tx = np.stack([nu_r - step, nu_r + step]), np.stack([nu_t + step, nu_t - step])
        paths = paths_of(phy, toa, rx, tx, gain_of(phy, 50.0, rng.uniform(0, 2 * np.pi, 2)))
        est = estimate_paths(observed(phy, paths, rng), phy, params, reference=250.0)
        near = np.abs(est.toa - toa.mean()) < separation * rayleigh(phy) / 2 + rayleigh(phy)
        one += int(np.count_nonzero(near) == 1)
        found = [
            np.any(
                (np.abs(est.toa - toa[k]) < rayleigh(phy) / 4)
                & (np.max(np.abs(est.nu_rx - rx[k]), axis=1) < 0.1 * width)
                & (np.max(np.abs(est.nu_tx - tx[k]), axis=1) < 0.1 * width)
            )
            for k in range(2)
        ]
        both += int(all(found))
    return both / trials, one / trials


def test_two_equal_angle_paths_two_rayleigh_cells_apart_are_resolved(rng):
    both, _ = pair_trials(REDUCED, rng, separation=2.0, dnu=0.0, trials=200)
    assert both >= 0.95


def test_two_same_delay_paths_twice_the_beamwidth_apart_are_split_by_the_rank_test(rng):
    width = 1.0 / (REDUCED.ue_array.rows * REDUCED.ue_array.spacing)
    both, _ = pair_trials(REDUCED, rng, separation=0.0, dnu=2 * width, trials=100)
    assert both >= 0.95


def test_equal_angle_paths_a_quarter_cell_apart_come_out_as_one(rng):
    """The documented limit: delays closer than ``resolution`` c/B (0.5) are one delay; with the
    limit lowered, ESPRIT's own super-resolution separates the pair at this SNR."""
    _, one = pair_trials(REDUCED, rng, separation=0.25, dnu=0.0, trials=100)
    assert one >= 0.95
    both, _ = pair_trials(
        REDUCED, rng, separation=0.25, dnu=0.0, trials=100, params=EspritParams(resolution=0.05)
    )
    assert both >= 0.8


@pytest.mark.parametrize("kept_columns", [False, True])
def test_the_false_alarm_rate_is_the_design_rate(rng, kept_columns):
    """P(≥ 1 path | noise only) of the order rule over fresh noise tensors (not the calibration's
    shortcut), within three standard errors of the design (binomial, the calibration's own
    sampling included); the delay floor (off here) only removes paths."""
    params = EspritParams(
        false_alarm=0.05, calibration_trials=4000, kept_columns=kept_columns, delay_crb=None
    )
    detection_threshold(REDUCED, params)
    trials = 600
    zero = np.zeros((REDUCED.subcarriers, REDUCED.ue_array.elements, REDUCED.bs_array.elements), complex)
    with threadpool_limits(limits=1, user_api="blas"):
        alarms = sum(
            len(estimate_paths(observe(zero, REDUCED, rng), REDUCED, params)) > 0 for _ in range(trials)
        )
    rate, alpha = alarms / trials, params.false_alarm
    se = math.sqrt(alpha * (1 - alpha) * (1 / trials + 1 / params.calibration_trials))
    assert abs(rate - alpha) < 3 * se, (rate, alpha, se)


def model_order(phy: PhyConfig, params: EspritParams, paths: PathSet, rng) -> tuple[int, int]:
    """Steps 1-3 of the estimator on one observation of the paths: (d before the cap, r_c)."""
    h_m = observed(phy, paths, rng).reshape(phy.subcarriers, -1)
    lam_g, vec_g = np.linalg.eigh(gram_matrix(h_m))
    y = compressed_columns(lam_g, vec_g, phy.noise_variance, h_m.shape[1], params.compression)
    lam, _ = covariance_eigh(hankel_covariance(y, params.window_for(phy.subcarriers)), vectors=False)
    kappa = detection_threshold(phy, params, y.shape[1])
    return int(np.count_nonzero(lam > kappa * noise_level(lam))), y.shape[1]


def four_strong_paths(rng, weak_db: float | None = None) -> PathSet:
    """Four paths of 40 dB 3 c/B apart in delay, each with its own angles (so r_c = 4 columns keep
    them), and optionally a fifth of ``weak_db`` 3 c/B behind the last, with the first one's
    angles (inside the kept columns: only the order rule decides whether it is found)."""
    count = 4 if weak_db is None else 5
    toa = 200.0 + 3.0 * rayleigh(REDUCED) * np.arange(count)
    nu_r, nu_t = rng.uniform(-0.5, 0.5, (count, 2)), rng.uniform(-0.5, 0.5, (count, 2))
    gain = gain_of(REDUCED, 40.0, rng.uniform(0, 2 * np.pi, count))
    if weak_db is not None:
        nu_r[4], nu_t[4], gain[4] = nu_r[0], nu_t[0], gain_of(REDUCED, weak_db, 0.3)
    return paths_of(REDUCED, toa, nu_r, nu_t, gain)


def test_the_threshold_for_the_kept_columns_holds_the_design_rate_and_finds_weak_paths(rng):
    """With r_c = 4 columns kept because of signal, κ(r_c) gives a spurious fifth delay at most at
    the design rate (α + 3 s.e.; the signal takes the top of R's spectrum, so the rate is below
    α), and finds an 18 dB path inside the kept columns almost always, which the noise-only
    observation's κ (one kept column's) misses almost always (docs/phy.md §Estimator)."""
    alpha, trials = 0.05, 200
    kept = EspritParams(false_alarm=alpha, calibration_trials=1000, kept_columns=True)
    one_column = EspritParams(false_alarm=alpha, calibration_trials=1000, kept_columns=False)
    with threadpool_limits(limits=1, user_api="blas"):
        runs = [model_order(REDUCED, kept, four_strong_paths(rng), rng) for _ in range(trials)]
        weak = [
            model_order(REDUCED, p, four_strong_paths(rng, 18.0), rng)[0]
            for p in (kept, one_column)
            for _ in range(40)
        ]
    d, columns = np.array(runs).T
    assert np.mean(columns == 4) >= 0.95
    se = math.sqrt(alpha * (1 - alpha) * (1 / trials + 1 / kept.calibration_trials))
    assert np.mean(d > 4) <= alpha + 3 * se
    found = np.array(weak).reshape(2, -1) >= 5
    assert found[0].mean() >= 0.9 and found[1].mean() <= 0.1, found.mean(axis=1)


def test_the_kept_column_threshold_is_the_noise_only_one_for_one_column_and_falls_with_more(rng):
    """For r_c = 1 the white-column model is the noise-only observation given one kept column (T is
    scale-free; a Gaussian column is a Haar direction times a norm): the same quantiles within the
    Monte Carlo error; κ(r_c) falls with r_c as the noise eigenvalues of R concentrate."""
    params = EspritParams(false_alarm=0.05, calibration_trials=800)
    with threadpool_limits(limits=1, user_api="blas"):
        one = kept_column_statistics(64, 1, params, 800, np.random.default_rng(3))
        observation = noise_only_statistics(64, 256, params, 800, np.random.default_rng(4))
        kappa = [calibrate_threshold(64, 256, params, np.random.default_rng(5), kept=r) for r in (1, 4, 16)]
    for q in (0.5, 0.9):
        assert np.quantile(one, q) == pytest.approx(np.quantile(observation, q), rel=0.1), q
    assert kappa[0] > kappa[1] > kappa[2] and kappa[2] < kappa[0] / 3, kappa
    with pytest.raises(ValueError, match="kept 0, expected at least 1"):
        kept_column_statistics(64, 0, params, 10, rng)


def test_the_shipped_thresholds_are_the_calibrations_of_the_default_configuration():
    """``phy/thresholds.json`` holds κ of the default radio and estimator: two entries (the
    noise-only κ and r_c = 13, inside the paper scenario's 12-25) recomputed on one BLAS thread
    are equal to rounding (the Monte Carlo draws are seeded; another BLAS or CPU sums them in
    another order, 3e-14 apart on two machines), the table covers r_c = 1..64, and
    ``detection_threshold`` takes it."""
    from slam5g.phy.estimator import threshold_key, untabulated_threshold
    from slam5g.phy.thresholds import shipped_thresholds

    phy, params = PhyConfig(), EspritParams()
    table = shipped_thresholds()
    assert {threshold_key(phy, params, r) for r in range(1, 65)} <= set(table)
    noise_only = EspritParams(kept_columns=False)
    with threadpool_limits(limits=1, user_api="blas"):
        for p, kept in ((noise_only, None), (params, 13)):
            key = threshold_key(phy, p, kept)
            assert detection_threshold(phy, p, kept) == table[key]
            assert untabulated_threshold(key, p) == pytest.approx(table[key], rel=1e-12, abs=0)
    kappa = [table[threshold_key(phy, params, r)] for r in range(1, 65)]
    # 24.8 for one column, falling with r_c (beyond r_c = 16 by less than the Monte Carlo noise)
    assert 24 < kappa[0] < 26 and np.all(np.diff(kappa[:16]) < 0) and kappa[63] < kappa[15]


def test_a_thresholds_file_is_checked():
    from slam5g.phy.thresholds import KEY_FIELDS, parse_thresholds

    entry = dict.fromkeys(KEY_FIELDS, 1) | {"threshold": 2.5}
    assert parse_thresholds({"format": "slam5g-thresholds/1", "entries": [entry]}, "t") == {
        (1,) * len(KEY_FIELDS): 2.5
    }
    with pytest.raises(ValueError, match="t: format 'x', expected 'slam5g-thresholds/1'"):
        parse_thresholds({"format": "x"}, "t")
    with pytest.raises(ValueError, match=r"t: entries\[0\].threshold: found -1.0"):
        parse_thresholds({"format": "slam5g-thresholds/1", "entries": [entry | {"threshold": -1.0}]}, "t")
    with pytest.raises(ValueError, match=r"t: entries\[0\]: expected the fields"):
        parse_thresholds({"format": "slam5g-thresholds/1", "entries": [{"threshold": 2.5}]}, "t")


def test_the_calibration_is_scale_free_reproducible_and_cached(rng):
    params = EspritParams(false_alarm=0.1, calibration_trials=300, calibration_seed=7)
    a = calibrate_threshold(64, 256, params, np.random.default_rng(7))
    assert a == calibrate_threshold(64, 256, params, np.random.default_rng(7))
    louder = PhyConfig(subcarriers=64, noise_psd=-100.0, ue_array=REDUCED.ue_array, bs_array=REDUCED.bs_array)
    assert detection_threshold(REDUCED, params) == detection_threshold(louder, params) == a
    t = noise_only_statistics(64, 256, params, 300, rng)
    assert np.mean(t > a) == pytest.approx(0.1, abs=0.06)
    assert detection_threshold(REDUCED, EspritParams(threshold=12.5)) == 12.5


def test_a_wrapped_delay_comes_back_unwrapped(rng):
    """Clock bias 300 m: a path 330 m long has TOA 630 m, observed modulo c/Δf as 30.4 m."""
    bias = 300.0
    far = paths_of(REDUCED, bias + 330.0, [0.2, -0.1], [-0.3, 0.2], gain_of(REDUCED, 50.0, 0.7))
    est = estimate_paths(observed(REDUCED, far, rng), REDUCED, reference=bias)
    assert len(est) == 1
    assert est.toa[0] == pytest.approx(630.0, abs=0.05)
    assert abs(est.gain[0] / far.gain[0] - 1) < 0.05  # the centred phase's sign is undone
    without = estimate_paths(observed(REDUCED, far, rng), REDUCED)
    assert without.toa[0] == pytest.approx(630.0 - REDUCED.unambiguous_delay, abs=0.05)
    # against the strongest path (a LOS at 81 m) instead of a given reference
    los = paths_of(REDUCED, bias + 81.0, [0.5, 0.3], [0.1, -0.6], gain_of(REDUCED, 60.0, 0.2))
    est = estimate_paths(observed(REDUCED, PathSet.concatenate([los, far]), rng), REDUCED)
    np.testing.assert_allclose(est.toa, [381.0, 630.0], atol=0.05)
    assert abs(est.gain[1] / far.gain[0] - 1) < 0.05


def test_unwrapping_and_merging_rules():
    period = 600.0
    toa, k = unwrap_delays(np.array([30.0, 295.0, 580.0, 1230.0]), 300.0, 10.0, period)
    np.testing.assert_allclose(toa, [630.0, 295.0, 580.0, 630.0])
    np.testing.assert_array_equal(k, [1, 0, 0, -1])
    # runs spanning at most the tolerance, no chaining, across the wrap
    np.testing.assert_allclose(
        merge_delays(np.array([10.0, 10.4, 10.8, 11.2, 11.6]), 0.5, period), [10.2, 11.0, 11.6]
    )
    np.testing.assert_allclose(
        merge_delays(np.array([599.9, 0.1, 300.0]), 0.5, period), [0.0, 300.0], atol=1e-9
    )


@pytest.mark.parametrize(("window", "columns"), [(7, 3), (8, 12)])
def test_the_hankel_covariance_and_its_real_eigendecomposition(rng, window, columns):
    y = rng.standard_normal((2 * window + 3, columns)) + 1j * rng.standard_normal((2 * window + 3, columns))
    shifts = y.shape[0] - window + 1
    r = sum(
        np.outer(y[k : k + window, c], y[k : k + window, c].conj())
        for k in range(shifts)
        for c in range(columns)
    )
    r = 0.5 * (r + r.conj()[::-1, ::-1])
    np.testing.assert_allclose(hankel_covariance(y, window), r, atol=1e-12 * np.abs(r).max())
    lam, vec = covariance_eigh(r)
    np.testing.assert_allclose(lam, np.linalg.eigvalsh(r), atol=1e-12 * lam.max())
    np.testing.assert_allclose(r @ vec, vec * lam, atol=1e-12 * lam.max())
    np.testing.assert_allclose(vec.conj().T @ vec, np.eye(window), atol=1e-12)


def test_the_newton_step_converges_on_a_steering_vector(rng):
    for array in (REDUCED.ue_array, ArrayConfig(rows=1, cols=5, spacing=0.4)):
        truth = rng.uniform(-0.5, 0.5, (20, 2)) * [array.rows > 1, 1]
        x = steering_from_frequencies(array, truth) * np.exp(2j * np.pi * rng.uniform(size=(20, 1)))
        nu = truth + rng.uniform(-0.04, 0.04, (20, 2)) * [array.rows > 1, 1]
        for _ in range(4):
            nu = refine_frequency(array, x, nu)
        np.testing.assert_allclose(nu, truth, atol=1e-9)


def test_duplicates_keep_the_stronger_of_one_path_described_twice():
    width = 1.0 / (4 * 0.5)  # the reduced arrays' Rayleigh width in ν
    toa = np.array([400.0, 400.0 + 0.2 * rayleigh(REDUCED), 400.0, 470.0])
    nu_rx = np.array([[0.1, 0.1], [0.1 + 0.2 * width, 0.1], [0.1 + 0.8 * width, 0.1], [0.1, 0.1]])
    nu_tx = np.zeros((4, 2))
    gain = np.array([0.5, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(duplicates(toa, nu_rx, nu_tx, gain, REDUCED, 0.5), [1, 2, 3])


def test_noise_only_and_malformed_inputs():
    zero = np.zeros((REDUCED.subcarriers, 16, 16), complex)
    assert len(estimate_paths(zero, REDUCED)) == 0
    assert estimate_paths(zero, REDUCED).z.shape == (0, 5)
    with pytest.raises(ValueError, match="expected"):
        estimate_paths(zero[:, :8], REDUCED)
    with pytest.raises(ValueError, match="false_alarm"):
        EspritParams(false_alarm=1.5)
    with pytest.raises(ValueError, match="window"):
        EspritParams(window=80).window_for(64)


# --- clusters --------------------------------------------------------------------------------------


def estimated(toa, nu_rx, nu_tx, gain=None) -> EstimatedPaths:
    toa = np.asarray(toa, dtype=float)
    zeros = np.zeros(len(toa))
    return EstimatedPaths(
        toa,
        zeros,
        zeros,
        zeros,
        zeros,
        np.ones(len(toa), complex) if gain is None else np.asarray(gain, complex),
        np.asarray(nu_rx, float),
        np.asarray(nu_tx, float),
    )


def test_single_linkage_chains_and_sorts_by_toa():
    # 0-1-2 chain in delay (50 m links) though 0 and 2 are 100 m apart; 3 is far in angle at the BS
    paths = estimated(
        [480.0, 430.0, 380.0, 400.0], [[0.1, 0.1]] * 4, [[0.0, 0.0], [0.05, 0.0], [0.1, 0.0], [0.6, 0.0]]
    )
    clusters = cluster_paths(paths, REDUCED, SINGLE)  # 3 is 0.5 away: beyond 0.22
    assert len(clusters) == 2
    np.testing.assert_array_equal(clusters.index[0], [2, 1, 0])
    np.testing.assert_array_equal(clusters.index[1], [3])
    np.testing.assert_allclose(clusters.z[0][:, 0], [380.0, 430.0, 480.0])
    # a tighter delay scale breaks the chain
    assert len(cluster_paths(paths, REDUCED, replace(SINGLE, delta_tau=40.0))) == 4
    # the default delta_u = 0.5 links 3 (0.5 away) too
    assert len(cluster_paths(paths, REDUCED, replace(SINGLE, delta_u=0.5))) == 1
    assert len(cluster_paths(estimated([], np.empty((0, 2)), np.empty((0, 2))), REDUCED)) == 0
    assert len(cluster_paths(estimated([5.0], [[0.0, 0.0]], [[0.0, 0.0]]), REDUCED)) == 1


def test_paths_from_two_sources_land_in_two_clusters_sorted_by_toa(rng):
    """Two walls' worth of paths: a strong specular and weaker diffuse ones around it, far apart
    in angle; estimated, then clustered (without the LOS rule: with no LOS, the first wall's
    specular path would keep only its resolution cell)."""
    phy = REDUCED
    groups = [
        (
            [401.0, 415.0, 432.0],
            [[0.45, 0.1], [0.5, 0.18], [0.42, 0.2]],
            [[-0.4, 0.2], [-0.35, 0.15], [-0.45, 0.1]],
        ),
        ([520.0, 538.0], [[-0.5, -0.3], [-0.45, -0.35]], [[0.35, -0.4], [0.45, -0.35]]),
    ]
    sets = []
    for toa, nu_r, nu_t in groups:
        snr = [50.0] + [42.0] * (len(toa) - 1)
        sets.append(
            paths_of(phy, toa, nu_r, nu_t, np.array([gain_of(phy, s, rng.uniform(0, 6.3)) for s in snr]))
        )
    est = estimate_paths(observed(phy, PathSet.concatenate(sets), rng), phy, reference=300.0)
    clusters = cluster_paths(est, phy, ClusterParams(delta_u=0.25, delta_tau=60.0, los_cell=None))
    assert len(clusters) == 2
    for cluster, rows, (toa, _, _) in zip(clusters.z, clusters.index, groups, strict=True):
        np.testing.assert_allclose(cluster, est.z[rows])
        assert np.all(np.diff(cluster[:, 0]) >= 0)
        np.testing.assert_allclose(cluster[:, 0], toa, atol=0.3)
    np.testing.assert_array_equal(np.sort(np.concatenate(clusters.index)), np.arange(len(est)))


def test_single_linkage_is_scipys_cut_at_one(rng):
    """The connected components of D ≤ 1 are scipy's single-linkage clusters cut at D = 1."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    from slam5g.phy.clusters import single_labels

    for _ in range(50):
        x = rng.uniform(0.0, 4.0, (int(rng.integers(2, 30)), 3))
        d = np.max(np.abs(x[:, None] - x[None]), axis=-1)
        theirs = fcluster(linkage(squareform(d, checks=False), "single"), t=1.0, criterion="distance")
        ours = single_labels(d)
        assert len(set(zip(theirs, ours, strict=True))) == len(set(theirs)) == len(set(ours))


def two_walls_and_a_bridge() -> EstimatedPaths:
    """Two walls 0.85 apart in ν_1 at both arrays, each a strong path (|g| = 1) and two satellites
    (|g| = 0.3) 0.1 and 0.15 off, and a bridge of two weak paths (|g| = 0.05) at ν_1 = 0.3 and
    0.55: every link of the chain A - bridge - B is within δ_u = 0.5 and δ_τ = 60 m."""
    nu = np.column_stack([[0.0, 0.1, -0.15, 0.3, 0.55, 0.85, 0.75, 1.0], np.zeros(8)])
    toa = [200.0, 210.0, 215.0, 225.0, 240.0, 255.0, 262.0, 270.0]
    return estimated(toa, nu, nu, [1.0, 0.3, 0.3, 0.05, 0.05, 1.0, 0.3, 0.3])


def test_modes_keep_two_walls_apart_that_a_weak_bridge_chains():
    """Hand-derived: single linkage chains the walls through the bridge.  The densities
    ρ = Σ |g|² max(0, 1 − D) are 1.136 at both strong paths, 0.937 at the inner satellites (0.1
    and 0.75) and 0.476 at both bridge paths; each bridge path's nearest denser neighbour is its
    wall's inner satellite (D = 0.4), which climbs to its strong path (D = 0.2)."""
    paths = two_walls_and_a_bridge()
    assert len(cluster_paths(paths, REDUCED, ClusterParams(linkage="single", fermat=None))) == 1
    modes = cluster_paths(paths, REDUCED, ClusterParams(linkage="modes", fermat=None, los_cell=None))
    assert [rows.tolist() for rows in modes.index] == [[0, 1, 2, 3], [4, 5, 6, 7]]
    # isolated paths are modes of their own, as single linkage has them
    far = estimated([100.0, 300.0, 500.0], np.zeros((3, 2)), np.zeros((3, 2)), [1.0, 0.1, 0.5])
    assert len(cluster_paths(far, REDUCED, ClusterParams(linkage="modes", fermat=None))) == 3
    with pytest.raises(ValueError, match="linkage 'ward', expected one of single, modes"):
        ClusterParams(linkage="ward")


def test_the_delay_floor_drops_the_paths_whose_delay_bound_exceeds_its_share_of_a_cell(rng):
    """Two paths far apart at integrated SNR 40 dB and 28 dB.  Their delay bounds are
    (P/2π) √(6/(SNR (N² − 1))) = 0.0039 and 0.0155 c/B for N = 64: ``delay_crb`` 0.1 keeps both,
    0.008 (a floor of 33.8 dB) only the first, 0.002 (45.8 dB) neither."""
    phy = REDUCED
    paths = paths_of(
        phy,
        [350.0, 480.0],
        [[0.2, -0.1], [-0.3, 0.25]],
        [[-0.2, 0.3], [0.1, -0.4]],
        np.r_[gain_of(phy, 40.0, 0.3), gain_of(phy, 28.0, 1.1)],
    )
    h = observed(phy, paths, rng)
    bound = phy.unambiguous_delay / (2 * np.pi) * np.sqrt(6 / (10 ** np.r_[4.0, 2.8] * (64**2 - 1)))
    np.testing.assert_allclose(bound / rayleigh(phy), [0.00389, 0.0155], rtol=0.01)
    every = estimate_paths(h, phy, reference=300.0)
    assert len(every) == 2
    np.testing.assert_allclose(every.toa, [350.0, 480.0], atol=0.3)
    for share, toa in ((0.1, [350.0, 480.0]), (0.008, [350.0]), (0.002, [])):
        kept = estimate_paths(h, phy, EspritParams(delay_crb=share), reference=300.0)
        np.testing.assert_allclose(kept.toa, toa, atol=0.3)
        np.testing.assert_array_equal(kept.gain, every.gain[np.isin(every.toa, kept.toa)])
    with pytest.raises(ValueError, match="delay_crb"):
        EspritParams(delay_crb=0.0)


def fermat_case(phy: PhyConfig) -> tuple[EstimatedPaths, float]:
    """One wall's paths at one angle: a specular path at 300 m (40 dB), two diffuse paths after
    it (25 dB), and two before it at 25 dB, 2.9 and 3.1 combined delay bounds early; and the
    combined bound σ = √(σ_25² + σ_40²) [m]."""
    std = [
        phy.unambiguous_delay / (2 * np.pi) * math.sqrt(6 / (10 ** (s / 10) * (phy.subcarriers**2 - 1)))
        for s in (25, 40)
    ]
    sigma = math.hypot(*std)
    toa = [300.0 - 3.1 * sigma, 300.0 - 2.9 * sigma, 300.0, 301.5, 303.0]
    gain = gain_of(phy, np.r_[25.0, 25.0, 40.0, 25.0, 25.0])
    return estimated(toa, np.zeros((5, 2)), np.zeros((5, 2)), gain), sigma


def test_the_fermat_rule_splits_off_the_paths_well_before_a_specular_path():
    """Hand-derived (fermat_case): the specular path holds 10⁴ / (10⁴ + 4·10^2.5) = 0.89 of the
    cluster's power, so with k = 3 the path 3.1 σ early leaves as a one-path cluster and the one
    2.9 σ early stays.  Without a dominant path (five paths of equal power: a share of 0.2) the
    rule leaves the cluster alone, and with k = 3.2 it keeps both early paths."""
    phy = REDUCED
    paths, sigma = fermat_case(phy)
    assert sigma == pytest.approx(0.2086, rel=0.01)  # 0.205 m at 25 dB, 0.037 m at 40 dB
    assert [rows.tolist() for rows in cluster_paths(paths, phy, ClusterParams(fermat=None)).index] == [
        [0, 1, 2, 3, 4]
    ]
    for linkage in ("single", "modes"):
        clusters = cluster_paths(paths, phy, ClusterParams(linkage=linkage, fermat=3.0))
        assert [rows.tolist() for rows in clusters.index] == [[0], [1, 2, 3, 4]], linkage
        np.testing.assert_allclose(clusters.z[1], paths.z[1:])
    loose = cluster_paths(paths, phy, ClusterParams(fermat=3.2))
    assert [rows.tolist() for rows in loose.index] == [[0, 1, 2, 3, 4]]
    diffuse = estimated(paths.toa, np.zeros((5, 2)), np.zeros((5, 2)), gain_of(phy, np.full(5, 25.0)))
    assert len(cluster_paths(diffuse, phy, ClusterParams(fermat=3.0))) == 1
    # a specular share above the strongest path's 0.89 turns the rule off
    assert len(cluster_paths(paths, phy, ClusterParams(fermat=3.0, specular_share=0.9))) == 1
    assert [rows.tolist() for rows in cluster_paths(paths, phy).index] == [[0], [1, 2, 3, 4]]  # the default
    with pytest.raises(ValueError, match="fermat"):
        ClusterParams(fermat=-1.0)
    with pytest.raises(ValueError, match="specular_share"):
        ClusterParams(specular_share=0.0)


#: The LOS rule on at one resolution cell (it is off by default).
ON = ClusterParams(los_cell=1.0)

#: A vehicle array with a vertical axis (facing the BS), which resolves elevation, and the paper's.
VERTICAL = PhyConfig(
    ue_array=ArrayConfig(axes=((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), boresight=(-1.0, 0.0, 0.0))
)


def ground_case(phy: PhyConfig) -> EstimatedPaths:
    """The canyon's LOS at 40 m (BS at 20 m, vehicle at 1.5 m, heading 0): the LOS (|g| = 1,
    AOA elevation +24.8°), the ground's specular path (|g| = 0.8, 1.34 m later, -28.3°) and six
    ground-diffuse paths off points around the specular point (|g| = 0.15, 1.46-1.59 m later,
    -17° to -56°), with the ν of ``phy``'s arrays."""
    bs, ue = np.array([0.0, 0.0, 20.0]), np.array([40.0, 0.0, 1.5])
    ground = [
        (40.0 * 20.0 / 21.5, 0.0),
        (36.0, 0.8),
        (36.0, -0.8),
        (38.5, 0.8),
        (38.5, -0.8),
        (35.0, 0.0),
        (39.0, 0.0),
    ]
    points = np.array([[x, y, 0.0] for x, y in ground])
    toa = np.r_[
        np.linalg.norm(ue - bs), np.linalg.norm(points - bs, axis=1) + np.linalg.norm(points - ue, axis=1)
    ]
    at_ue = np.vstack([bs, points]) - ue
    at_bs = np.vstack([ue, points]) - bs
    nu_rx = spatial_frequencies(phy.ue_array, at_ue / np.linalg.norm(at_ue, axis=1, keepdims=True))
    nu_tx = spatial_frequencies(phy.bs_array, at_bs / np.linalg.norm(at_bs, axis=1, keepdims=True))
    return estimated(toa, nu_rx, nu_tx, np.r_[1.0, 0.8, np.full(6, 0.15)])


def test_the_los_rule_regroups_the_ground_paths_of_a_los_cluster():
    """ground_case with a vertical axis at the vehicle: the ground paths are 2.8-5.0 beams
    (1/(M s) = 0.25) from the LOS in ν_R,2 = sin el, so a grouping coarse enough to take them in
    (δ_u = 1) makes one cluster of eight, and the rule leaves the LOS alone and regroups the
    seven into the ground's cluster; every path is in exactly one cluster.  With the paper's
    horizontal vehicle array ±el have nearly the same ν (0.908 against 0.881): the ground's
    specular path is 0.45 c/B and 0.11 beams from the LOS, inside its cell, and stays, with the
    three diffuse paths within a cell; the three 1.41 beams off in ν_R leave."""
    coarse = ClusterParams(delta_u=1.0, los_cell=1.0)
    paths = ground_case(VERTICAL)
    assert [
        rows.tolist() for rows in cluster_paths(paths, VERTICAL, replace(coarse, los_cell=None)).index
    ] == [[0, 1, 6, 2, 3, 7, 4, 5]]
    clusters = cluster_paths(paths, VERTICAL, coarse)
    assert [rows.tolist() for rows in clusters.index] == [[0], [1, 6, 2, 3, 7, 4, 5]]
    np.testing.assert_array_equal(np.sort(np.concatenate(clusters.index)), np.arange(8))
    for z, rows in zip(clusters.z, clusters.index, strict=True):
        np.testing.assert_array_equal(z, paths.z[rows])
    # the default δ_u = 0.5 keeps the ground apart already
    vertical = cluster_paths(paths, VERTICAL, ON)
    assert [rows.tolist() for rows in vertical.index] == [[0], [1, 6, 2, 3, 7, 4, 5]]
    horizontal = ground_case(FULL)
    flat = cluster_paths(horizontal, FULL, ON)
    assert [rows.tolist() for rows in flat.index] == [[0, 1, 6, 2, 3], [7, 4, 5]]


def test_the_los_rule_leaves_a_cluster_whose_first_path_is_not_dominant():
    """fermat_case without its path 3.1 σ early, and two diffuse paths 1.6 and 2.7 delay cells
    (c/B = 9.37 m) after the specular path: the first path (25 dB, 2.9 σ early) is neither the
    strongest nor holds half the power, so the cluster of six stays whole.  Without that path
    the specular path is first and dominant, and the two beyond its cell leave."""
    phy = REDUCED
    fermat, _ = fermat_case(phy)
    toa = np.r_[fermat.toa[1:], 315.0, 325.0]
    paths = estimated(toa, np.zeros((6, 2)), np.zeros((6, 2)), np.r_[fermat.gain[1:], fermat.gain[3:5]])
    assert rayleigh(phy) == pytest.approx(9.37, rel=1e-3)
    for linkage in ("single", "modes"):
        params = ClusterParams(linkage=linkage, los_cell=1.0)
        assert [rows.tolist() for rows in cluster_paths(paths, phy, params).index] == [[0, 1, 2, 3, 4, 5]]
        specular_first = estimated(toa[1:], np.zeros((5, 2)), np.zeros((5, 2)), paths.gain[1:])
        assert [rows.tolist() for rows in cluster_paths(specular_first, phy, params).index] == [
            [0, 1, 2],
            [3, 4],
        ]


@pytest.mark.parametrize(
    ("cells", "kept"),
    [
        ((0.5, 0.0, 0.0), True),
        ((1.5, 0.0, 0.0), False),
        ((0.0, 0.9, 0.0), True),
        ((0.0, 1.1, 0.0), False),
        ((0.0, 0.0, 0.9), True),
        ((0.0, 0.0, 1.1), False),
    ],
)
def test_the_los_rule_keeps_the_paths_within_one_resolution_cell(cells, kept):
    """The LOS (|g| = 1) and a weaker path (|g| = 0.3) offset by ``cells`` resolution cells in
    delay (c/B = 3.0 m), in ν_R,1 and in ν_T,2 (1/(M s) = 0.25 at 8 half-wavelength elements):
    it stays in the LOS's cluster within one cell, leaves beyond, and stays at ``los_cell`` 2."""
    phy = FULL
    delay, rx, tx = cells
    paths = estimated(
        [100.0, 100.0 + delay * rayleigh(phy)],
        [[0.2, 0.1], [0.2 + rx * 0.25, 0.1]],
        [[-0.3, 0.2], [-0.3, 0.2 + tx * 0.25]],
        [1.0, 0.3],
    )
    assert len(cluster_paths(paths, phy, ClusterParams(los_cell=None))) == 1
    trimmed = cluster_paths(paths, phy, ON)
    assert [rows.tolist() for rows in trimmed.index] == ([[0, 1]] if kept else [[0], [1]])
    assert len(cluster_paths(paths, phy, ClusterParams(los_cell=2.0))) == 1
    with pytest.raises(ValueError, match="los_cell"):
        ClusterParams(los_cell=0.0)


def test_without_the_los_rule_the_clusters_are_the_grouping_and_the_fermat_rule(rng):
    """``los_cell = None``: the clusters are those of the grouping and the Fermat rule alone, to the
    bit, on random steps (written out from their parts) and on ground_case, where the rule acts."""
    from slam5g.phy.clusters import fermat_split, mode_labels, path_distances, single_labels
    from slam5g.phy.crb import delay_std, integrated_snr

    phy = FULL
    for _ in range(30):
        k = int(rng.integers(1, 40))
        paths = estimated(
            rng.uniform(100.0, 200.0, k),
            rng.uniform(-0.7, 0.7, (k, 2)),
            rng.uniform(-0.7, 0.7, (k, 2)),
            rng.normal(size=k) + 1j * rng.normal(size=k),
        )
        power, std = np.abs(paths.gain) ** 2, delay_std(phy, integrated_snr(phy, paths.gain))
        for linkage in LINKAGES:
            params = ClusterParams(linkage=linkage, los_cell=None)
            d = path_distances(paths, params)
            labels = single_labels(d) if linkage == "single" else mode_labels(d, power)
            parts = [
                part
                for label in np.unique(labels)
                for part in fermat_split(
                    np.flatnonzero(labels == label)[np.argsort(paths.toa[labels == label], kind="stable")],
                    paths.toa,
                    power,
                    std,
                    params.fermat,
                    params.specular_share,
                )
            ]
            parts.sort(key=lambda rows: (paths.toa[rows[0]], rows[0]))
            clusters = cluster_paths(paths, phy, params)
            assert len(clusters) == len(parts)
            for z, rows, theirs in zip(clusters.z, clusters.index, parts, strict=True):
                np.testing.assert_array_equal(rows, theirs)
                np.testing.assert_array_equal(z, paths.z[theirs])
    coarse = ClusterParams(delta_u=1.0, los_cell=None)
    assert len(cluster_paths(ground_case(VERTICAL), VERTICAL, coarse)) == 1
