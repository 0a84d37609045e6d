"""The URA manifold and the observation model: closed forms entry by entry, the noise statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from slam5g.model.geometry import az_el, unit_vector
from slam5g.phy.array import (
    angles,
    direction,
    frequencies_of_angles,
    spatial_frequencies,
    steering,
    steering_from_frequencies,
)
from slam5g.phy.config import SPEED_OF_LIGHT, ArrayConfig, PhyConfig
from slam5g.phy.paths import PathSet
from slam5g.phy.signal import channel_tensor, observe

SMALL = PhyConfig(
    subcarriers=16,
    ue_array=ArrayConfig(rows=3, cols=4),
    bs_array=ArrayConfig(rows=4, cols=2, spacing=0.4, boresight=(0.0, 0.0, -1.0)),
)
# a vertical array facing +x, axes y and z (a wall-mounted panel)
VERTICAL = ArrayConfig(rows=3, cols=2, axes=((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), boresight=(1.0, 0.0, 0.0))
ARRAYS = [SMALL.ue_array, SMALL.bs_array, VERTICAL]


def random_paths(rng: np.random.Generator, n: int, phy: PhyConfig = SMALL) -> PathSet:
    """Paths from the UE's upper and the BS's lower hemisphere, random gains and TOAs."""
    z = np.column_stack(
        [
            rng.uniform(300.0, 900.0, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(0.1, 1.4, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-1.4, -0.1, n),
        ]
    )
    gain = rng.uniform(0.5, 2.0, n) * np.exp(2j * np.pi * rng.uniform(size=n))
    return PathSet.from_z(gain, z, np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros((n, 3)))


def facing_directions(rng: np.random.Generator, array: ArrayConfig, n: int) -> np.ndarray:
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = np.asarray(array.boresight)
    return np.where((d @ b)[:, None] < 0, d - 2 * (d @ b)[:, None] * b, d)


@pytest.mark.parametrize("array", ARRAYS, ids=["ue-up", "bs-down", "vertical"])
def test_steering_is_the_phase_of_each_element(rng, array):
    d = facing_directions(rng, array, 50)
    a1, a2 = (np.asarray(v) for v in array.axes)
    expected = np.empty((50, array.elements), complex)
    for r, (i, j) in enumerate((i, j) for i in range(array.rows) for j in range(array.cols)):
        p = array.spacing * ((i - (array.rows - 1) / 2) * a1 + (j - (array.cols - 1) / 2) * a2)
        expected[:, r] = np.exp(2j * np.pi * d @ p)
    np.testing.assert_allclose(steering(array, d), expected, atol=1e-12)
    nu = spatial_frequencies(array, d)
    np.testing.assert_allclose(nu, np.column_stack([d @ a1, d @ a2]), atol=1e-15)
    np.testing.assert_allclose(steering_from_frequencies(array, nu), expected, atol=1e-12)


@pytest.mark.parametrize("array", ARRAYS, ids=["ue-up", "bs-down", "vertical"])
def test_direction_inverts_the_frequencies_on_the_facing_side(rng, array):
    d = facing_directions(rng, array, 200)
    np.testing.assert_allclose(direction(array, spatial_frequencies(array, d)), d, atol=1e-12)
    az, el = angles(array, spatial_frequencies(array, d))
    ae, _ = az_el(d)
    np.testing.assert_allclose(np.column_stack([az, el]), ae, atol=1e-12)


def test_the_bs_departs_downwards_and_the_ue_receives_from_above():
    nu = np.array([0.3, -0.2])
    assert direction(SMALL.bs_array, nu)[2] < 0 < direction(SMALL.ue_array, nu)[2]
    _, el = angles(SMALL.bs_array, nu)
    assert el == pytest.approx(-math.acos(math.hypot(0.3, 0.2)))


def test_frequencies_beyond_endfire_are_clipped_into_the_array_plane():
    d = direction(SMALL.ue_array, np.array([1.2, 0.9]))
    np.testing.assert_allclose(d, [0.8, 0.6, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(d), 1.0, rtol=1e-15)


@pytest.mark.parametrize("array", ARRAYS, ids=["ue-up", "bs-down", "vertical"])
def test_frequency_jacobian_is_the_derivative(rng, array):
    az, el = rng.uniform(-3, 3, 20), rng.uniform(-1.2, 1.2, 20)
    _, jac = frequencies_of_angles(array, az, el)
    h = 1e-6
    num_az = (frequencies_of_angles(array, az + h, el)[0] - frequencies_of_angles(array, az - h, el)[0]) / (
        2 * h
    )
    num_el = (frequencies_of_angles(array, az, el + h)[0] - frequencies_of_angles(array, az, el - h)[0]) / (
        2 * h
    )
    np.testing.assert_allclose(jac, np.stack([num_az, num_el], axis=-1), atol=1e-9)


def test_one_path_equals_the_closed_form_entry_by_entry(rng):
    paths = random_paths(rng, 1)
    h = channel_tensor(paths, SMALL)
    g, tau = paths.gain[0], paths.toa[0]
    d_r, _ = unit_vector(paths.aoa_az[0], paths.aoa_el[0])
    d_t, _ = unit_vector(paths.aod_az[0], paths.aod_el[0])
    n_sub, ue, bs = SMALL.subcarriers, SMALL.ue_array, SMALL.bs_array

    def element(array: ArrayConfig, r: int) -> np.ndarray:
        i, j = divmod(r, array.cols)
        a1, a2 = (np.asarray(v) for v in array.axes)
        return array.spacing * ((i - (array.rows - 1) / 2) * a1 + (j - (array.cols - 1) / 2) * a2)

    expected = np.empty(h.shape, complex)
    for n in range(n_sub):
        delay = np.exp(-2j * np.pi * (n - (n_sub - 1) / 2) * SMALL.subcarrier_spacing * tau / SPEED_OF_LIGHT)
        for r in range(ue.elements):
            for t in range(bs.elements):
                phase = 2 * np.pi * (element(ue, r) @ d_r - element(bs, t) @ d_t)
                expected[n, r, t] = g * delay * np.exp(1j * phase)
    np.testing.assert_allclose(h, expected, rtol=0, atol=1e-12 * abs(g))


def test_paths_superpose_across_chunks(rng):
    paths = random_paths(rng, 37)
    h = channel_tensor(paths, SMALL)
    single = sum(channel_tensor(paths.select(np.array([i])), SMALL) for i in range(len(paths)))
    np.testing.assert_allclose(h, single, atol=1e-12)
    np.testing.assert_allclose(channel_tensor(paths, SMALL, chunk_bytes=1), h, atol=1e-12)
    assert not np.any(channel_tensor(PathSet.empty(), SMALL))


def test_a_los_like_path_has_magnitude_g_in_every_entry(rng):
    paths = random_paths(rng, 1)
    np.testing.assert_allclose(np.abs(channel_tensor(paths, SMALL)), abs(paths.gain[0]), rtol=1e-12)


@pytest.mark.parametrize("subcarriers", [16, 15])
def test_a_delay_one_period_later_flips_the_sign_for_even_n(rng, subcarriers):
    phy = PhyConfig(subcarriers=subcarriers, ue_array=SMALL.ue_array, bs_array=SMALL.bs_array)
    paths = random_paths(rng, 1)
    later = PathSet.from_z(paths.gain, paths.z + [phy.unambiguous_delay, 0, 0, 0, 0], [0], [0], [[0, 0, 0]])
    sign = (-1.0) ** (subcarriers - 1)
    np.testing.assert_allclose(channel_tensor(later, phy), sign * channel_tensor(paths, phy), atol=1e-9)


def test_noise_has_the_configured_variance_and_is_circular(rng):
    phy = PhyConfig(subcarriers=64, noise_psd=-150.0)
    sigma2 = phy.noise_variance
    h = channel_tensor(random_paths(rng, 3, phy), phy)
    w = observe(h, phy, rng) - h
    n = w.size
    # 2|w|²/σ² summed is χ² with 2n degrees of freedom; Re and Im separately χ² with n each
    total = 2.0 * np.sum(np.abs(w) ** 2) / sigma2
    assert stats.chi2.ppf(5e-4, 2 * n) < total < stats.chi2.ppf(1 - 5e-4, 2 * n)
    for part in (w.real, w.imag):
        s = 2.0 * np.sum(part**2) / sigma2
        assert stats.chi2.ppf(5e-4, n) < s < stats.chi2.ppf(1 - 5e-4, n)
    # circular: the pseudo-variance E[w²] vanishes (its estimate has std σ²/√n)
    assert abs(np.mean(w**2)) < 4.0 * sigma2 / math.sqrt(n)
    assert abs(np.mean(w)) < 4.0 * math.sqrt(sigma2 / n)
