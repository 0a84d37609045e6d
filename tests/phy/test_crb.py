"""The single-path CRB: the closed form against the brute-force Fisher information, and the
brute force against numerical derivatives of the signal model itself."""

from __future__ import annotations

import numpy as np
import pytest

from slam5g.phy.array import frequencies_of_angles
from slam5g.phy.config import ArrayConfig, PhyConfig
from slam5g.phy.crb import fisher_information, integrated_snr, single_path_crb
from slam5g.phy.paths import PathSet
from slam5g.phy.signal import channel_tensor

CONFIGS = {
    "half-wavelength": PhyConfig(
        subcarriers=16,
        ue_array=ArrayConfig(rows=3, cols=4),
        bs_array=ArrayConfig(rows=4, cols=2, boresight=(0.0, 0.0, -1.0)),
    ),
    "other-spacings": PhyConfig(
        subcarriers=17,
        subcarrier_spacing=1.2e6,
        noise_psd=-140.0,
        ue_array=ArrayConfig(rows=4, cols=3, spacing=0.35),
        bs_array=ArrayConfig(
            rows=2, cols=4, spacing=0.8, axes=((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), boresight=(1.0, 0.0, 0.0)
        ),
    ),
}


def random_case(rng: np.random.Generator, phy: PhyConfig) -> dict:
    """A path of SNR_int between 20 and 60 dB, angles inside the facing hemispheres."""
    cells = phy.subcarriers * phy.ue_array.elements * phy.bs_array.elements
    snr = 10 ** rng.uniform(2, 6)
    gain = np.sqrt(snr * phy.noise_variance / cells) * np.exp(2j * np.pi * rng.uniform())
    rx = (rng.uniform(-np.pi, np.pi), rng.uniform(0.2, 1.3))
    b = np.asarray(phy.bs_array.boresight)
    tx = (
        (rng.uniform(-1.0, 1.0), rng.uniform(-0.6, 0.6))
        if b[0] > 0
        else (rng.uniform(-3, 3), -rng.uniform(0.2, 1.3))
    )
    return {"gain": gain, "toa": rng.uniform(100, 900), "rx": rx, "tx": tx}


def frequency_pair(array: ArrayConfig, az: float, el: float) -> tuple[float, float]:
    nu, _ = frequencies_of_angles(array, az, el)
    return float(nu[0]), float(nu[1])


@pytest.mark.parametrize("name", list(CONFIGS))
def test_closed_form_equals_the_brute_force_fisher_information(rng, name):
    phy = CONFIGS[name]
    for _ in range(5):
        case = random_case(rng, phy)
        rx = frequency_pair(phy.ue_array, *case["rx"])
        tx = frequency_pair(phy.bs_array, *case["tx"])
        crb = np.linalg.inv(fisher_information(phy, case["gain"], case["toa"], rx, tx))
        bound = single_path_crb(phy, case["gain"], *case["rx"], *case["tx"])
        closed = np.diag(np.r_[bound.toa, bound.nu_rx, bound.nu_tx, bound.gain, bound.gain])
        scale = np.sqrt(np.outer(np.diag(closed), np.diag(closed)))
        np.testing.assert_allclose(crb / scale, closed / scale, rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_angle_bounds_equal_the_brute_force_in_angles(rng, name):
    phy = CONFIGS[name]
    for _ in range(5):
        case = random_case(rng, phy)
        crb = np.linalg.inv(
            fisher_information(phy, case["gain"], case["toa"], case["rx"], case["tx"], parameters="angles")
        )
        bound = single_path_crb(phy, case["gain"], *case["rx"], *case["tx"])
        np.testing.assert_allclose(crb[0, 0], bound.toa, rtol=1e-6)
        np.testing.assert_allclose(crb[1:3, 1:3], bound.aoa, rtol=1e-6, atol=1e-6 * np.abs(bound.aoa).max())
        np.testing.assert_allclose(crb[3:5, 3:5], bound.aod, rtol=1e-6, atol=1e-6 * np.abs(bound.aod).max())
        np.testing.assert_allclose(bound.std_z[[1, 2, 3, 4]] ** 2, np.diag(crb)[1:5], rtol=1e-6)


def test_the_brute_force_is_the_information_of_the_signal_model(rng):
    """F from central differences of channel_tensor in (τ, az, el, az, el, Re g, Im g)."""
    phy = CONFIGS["half-wavelength"]
    case = random_case(rng, phy)
    theta = np.r_[case["toa"], case["rx"], case["tx"], case["gain"].real, case["gain"].imag]

    def model(t: np.ndarray) -> np.ndarray:
        paths = PathSet.from_z([t[5] + 1j * t[6]], t[:5], [0], [0], [[0.0, 0.0, 0.0]])
        return channel_tensor(paths, phy).ravel()

    steps = np.r_[1e-4, 1e-6 * np.ones(4), 1e-6 * abs(case["gain"]) * np.ones(2)]
    jac = np.stack(
        [
            (model(theta + h * e) - model(theta - h * e)) / (2 * h)
            for h, e in zip(steps, np.eye(7), strict=True)
        ],
        axis=-1,
    )
    numerical = 2.0 / phy.noise_variance * np.real(jac.conj().T @ jac)
    analytic = fisher_information(phy, case["gain"], case["toa"], case["rx"], case["tx"], parameters="angles")
    scale = np.sqrt(np.outer(np.diag(analytic), np.diag(analytic)))
    np.testing.assert_allclose(numerical / scale, analytic / scale, atol=1e-6)


def test_the_textbook_half_wavelength_forms():
    phy = PhyConfig(subcarriers=200)
    gain = np.sqrt(1e5 * phy.noise_variance / (200 * 64 * 64))
    bound = single_path_crb(phy, gain, 0.3, 0.5, -1.0, -0.7)
    assert integrated_snr(phy, gain) == pytest.approx(1e5)
    assert bound.toa == pytest.approx((phy.unambiguous_delay / (2 * np.pi)) ** 2 * 6 / (1e5 * (200**2 - 1)))
    np.testing.assert_allclose(bound.nu_rx, 6 / (np.pi**2 * 1e5 * 63), rtol=1e-12)
    # horizontal URA: var(az) = var(ν)/cos² el, var(el) = var(ν)/sin² el, uncorrelated
    np.testing.assert_allclose(
        bound.aoa,
        np.diag([1 / np.cos(0.5) ** 2, 1 / np.sin(0.5) ** 2]) * bound.nu_rx[0],
        rtol=1e-10,
        atol=1e-20,
    )


def test_bounds_broadcast_and_a_single_element_axis_is_unidentifiable(rng):
    phy = PhyConfig(subcarriers=32, ue_array=ArrayConfig(rows=1, cols=4))
    gain = rng.uniform(1e-6, 1e-5, (3, 4))
    bound = single_path_crb(phy, gain, 0.1, 0.7, rng.uniform(-3, 3, (3, 4)), -0.8)
    assert bound.toa.shape == (3, 4) and bound.nu_rx.shape == (3, 4, 2) and bound.aod.shape == (3, 4, 2, 2)
    assert np.all(np.isinf(bound.nu_rx[..., 0])) and np.all(np.isfinite(bound.nu_rx[..., 1]))
    assert np.all(np.isinf(bound.aoa))
    np.testing.assert_allclose(
        bound.toa * integrated_snr(phy, gain), bound.toa[0, 0] * integrated_snr(phy, gain[0, 0])
    )


def test_the_delay_bound_is_the_closed_forms_and_delay_snr_inverts_it(rng):
    from slam5g.phy.crb import delay_snr, delay_std

    phy = PhyConfig()
    snr = 10 ** rng.uniform(0.0, 6.0, 50)
    gain = np.sqrt(snr * phy.noise_variance / (phy.subcarriers * 64 * 64))
    bound = single_path_crb(phy, gain, 0.1, 0.2, 0.3, -0.4)
    np.testing.assert_allclose(delay_std(phy, snr), np.sqrt(bound.toa), rtol=1e-12)
    # (599.6 m / 2π) √(6 / (SNR (200² − 1))) = 1.1688 m / √SNR for the default grid
    np.testing.assert_allclose(delay_std(phy, snr) * np.sqrt(snr), 1.16875, rtol=1e-5)
    assert delay_snr(phy, float(delay_std(phy, 15.2))) == pytest.approx(15.2, rel=1e-12)
    assert np.isinf(delay_std(phy, 0.0))
