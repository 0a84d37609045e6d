"""The physical-layer configuration: the paper's defaults, the presets and clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slam5g.model.fields import FormatError, Place
from slam5g.phy.config import NOISE_PRESETS, ArrayConfig, PhyConfig, parse_phy


def parse(table: dict) -> PhyConfig:
    return parse_phy(table, Place("s.toml").at("phy"))


def test_the_defaults_are_the_papers():
    c = parse({})
    assert c == PhyConfig()
    assert (c.carrier_frequency, c.subcarriers, c.subcarrier_spacing, c.transmit_power) == (
        28e9,
        200,
        0.5e6,
        5.05,
    )
    assert c.symbols == 640 and c.bs_array.elements == 64 and c.ue_array.elements == 64
    assert c.bs_array.boresight == (0.0, 0.0, -1.0) and c.ue_array.boresight == (0.0, 0.0, 1.0)
    assert c.unambiguous_delay == pytest.approx(599.58, abs=0.01)


def test_the_presets():
    assert NOISE_PRESETS["thermal"] == pytest.approx(-173.98, abs=0.01)
    # the printed PSD is kT in mW/GHz: 90 dB above thermal
    assert NOISE_PRESETS["paper-printed"] - NOISE_PRESETS["thermal"] == pytest.approx(90.0, abs=0.01)
    assert parse({"noise_psd": "thermal", "noise_figure": 7.0}).noise_psd == pytest.approx(-166.98, abs=0.01)
    assert parse({"noise_psd": -150.5}).noise_psd == -150.5


def test_table1_puts_the_los_of_the_paper_scenario_near_55_db():
    """Integrated SNR |g|² N N_R N_T / σ² of the LOS at 81.26 m, free-space gain (λ/4πd)²."""
    c = PhyConfig()
    gain = (c.wavelength / (4 * math.pi * 81.26)) ** 2
    assert 10 * math.log10(gain) == pytest.approx(-99.59, abs=0.01)
    snr = gain * c.subcarriers * c.ue_array.elements * c.bs_array.elements / c.noise_variance
    assert 10 * math.log10(snr) == pytest.approx(55.6, abs=0.1)
    # the noise variance is N0 Δf N / (P_T R), in W/W
    n0 = 10 ** ((-129.0 - 30) / 10)
    assert c.noise_variance == pytest.approx(n0 * 0.5e6 * 200 / (5.05 * 10), rel=1e-12)


def test_array_positions_are_centred_and_spaced():
    a = ArrayConfig(rows=4, cols=2, spacing=0.5)
    p = a.positions()
    assert p.shape == (8, 3)
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(p[1] - p[0], [0.0, 0.5, 0.0])  # row-major: j runs fastest
    np.testing.assert_allclose(p[2] - p[0], [0.5, 0.0, 0.0])


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            {"carrier_frequency": -1},
            "s.toml: phy, carrier_frequency: found -1, expected a finite number in (0, 1e+13]",
        ),
        ({"noise_psd": "loud"}, "phy, noise_psd: found 'loud', expected a number [dBm/Hz] or one of table1"),
        ({"subcarriers": 1}, "phy, subcarriers: found 1, expected a whole number in 2..8192"),
        ({"bs_array": {"rows": 0}}, "phy, bs_array, rows: found 0, expected a whole number in 1..64"),
        ({"bs_array": {"boresight": [1, 0, 0]}}, "phy, bs_array: found"),
        (
            {"ue_array": {"axes": [[1, 0, 0]]}},
            "phy, ue_array, axes: found [[1, 0, 0]], expected two 3-vectors",
        ),
        ({"beams": 64}, "phy, beams: found 'beams', expected no unknown field"),
        ({"scatterer_rcs": 0}, "phy, scatterer_rcs: found 0, expected a finite number in (0, 1e+06]"),
        (
            {"scatterer_rcs": 2e6},
            "phy, scatterer_rcs: found 2000000.0, expected a finite number in (0, 1e+06]",
        ),
        ({"scatterer_rcs": "big"}, "phy, scatterer_rcs: found 'big', expected a finite number in (0, 1e+06]"),
    ],
)
def test_bad_tables_are_refused_with_the_place(table, message):
    with pytest.raises(FormatError) as e:
        parse(table)
    assert message in str(e.value)


def test_the_scatterer_cross_section():
    assert PhyConfig().scatterer_rcs == 1.0 and parse({}).scatterer_rcs == 1.0
    assert parse({"scatterer_rcs": 2.5}).scatterer_rcs == 2.5
    assert parse({"scatterer_rcs": 1e6}).scatterer_rcs == 1e6
    with pytest.raises(ValueError, match="scatterer_rcs"):
        PhyConfig(scatterer_rcs=-1.0)
