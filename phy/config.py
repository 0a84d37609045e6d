"""The physical-layer configuration: carrier, OFDM grid, arrays, beam sweep, power and noise
(docs/phy.md §Configuration; paper §V-A).

In a scenario it is the optional ``[phy]`` table, every field defaulting to the paper's setup::

    [phy]
    carrier_frequency = 28e9          # [Hz]
    subcarriers = 200
    subcarrier_spacing = 0.5e6        # [Hz]
    transmit_power = 5.05             # [W]
    noise_psd = "table1"              # [dBm/Hz] or a preset: "table1", "thermal", "paper-printed"
    noise_figure = 0.0                # [dB], added to the "thermal" preset only
    repetitions = 10                  # sweeps of the BS's DFT beams (one beam per OFDM symbol)
    diffuse_points = 256              # per rough surface, unless the surface gives its own
    scatterer_rcs = 1.0               # [m²] radar cross-section of a point scatterer
    [phy.bs_array]                    # in the world frame
    rows = 8
    cols = 8
    spacing = 0.5                     # [wavelengths]
    axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    boresight = [0.0, 0.0, -1.0]      # facing down
    [phy.ue_array]                    # in the vehicle frame (it turns with the heading)
    boresight = [0.0, 0.0, 1.0]       # facing up

The BS sweeps the ``rows * cols`` orthonormal 2-D DFT beams of its array, one per OFDM symbol,
``repetitions`` times (the paper's 10 x 64 = 640 symbols); the vehicle's array is fully
digital.  The observation is the averaged channel tensor (docs/phy.md §Signal).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.model.fields import Place, integer, number, table, vector
from slam5g.model.scenario import Scenario

Array = NDArray[np.float64]

#: Speed of light [m/s].
SPEED_OF_LIGHT = 299_792_458.0
#: Boltzmann's constant [J/K] and the reference temperature of thermal noise [K].
BOLTZMANN = 1.380649e-23
REFERENCE_TEMPERATURE = 290.0
#: kT at 290 K [dBm/Hz] (-173.98).
THERMAL_DBM_HZ = 10.0 * math.log10(BOLTZMANN * REFERENCE_TEMPERATURE * 1e3)
#: The noise PSD presets [dBm/Hz] (docs/phy.md §Configuration): ``table1`` puts the LOS of the paper
#: scenario near the integrated SNR that Table I's BS row implies (about 55 dB); ``paper-printed``
#: is the paper's printed 4.0049e-9 mW/Hz, which is kT in mW/GHz, 90 dB above thermal.
NOISE_PRESETS = {
    "table1": -129.0,
    "thermal": THERMAL_DBM_HZ,
    "paper-printed": 10.0 * math.log10(4.0049e-9),
}
FIELDS = (
    "carrier_frequency",
    "subcarriers",
    "subcarrier_spacing",
    "transmit_power",
    "noise_psd",
    "noise_figure",
    "repetitions",
    "diffuse_points",
    "scatterer_rcs",
    "bs_array",
    "ue_array",
)
ARRAY_FIELDS = ("rows", "cols", "spacing", "axes", "boresight")


@dataclass(frozen=True)
class ArrayConfig:
    """A uniform rectangular array (URA) of ``rows`` x ``cols`` isotropic elements.

    Element (i, j) sits at ((i - (rows - 1)/2) a_1 + (j - (cols - 1)/2) a_2) * spacing * λ in
    its device's frame (the world for the BS, the vehicle for the UE), centred on the array's
    centroid; a_1, a_2 are ``axes``.  ``boresight`` is the side the array faces: paths arrive
    from (or leave into) that hemisphere, which resolves the sign that the in-plane spatial
    frequencies cannot.

    Attributes
    ----------
    rows, cols : elements along a_1 and a_2.
    spacing : element spacing [wavelengths].
    axes : two orthonormal 3-vectors a_1, a_2.
    boresight : the unit normal of the array plane on its facing side.
    """

    rows: int = 8
    cols: int = 8
    spacing: float = 0.5
    axes: tuple[tuple[float, float, float], tuple[float, float, float]] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    boresight: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        a = np.asarray(self.axes, dtype=float)
        b = np.asarray(self.boresight, dtype=float)
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"ArrayConfig: {self.rows} x {self.cols} elements, expected at least 1 x 1")
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise ValueError(f"ArrayConfig: spacing {self.spacing}, expected a number of wavelengths > 0")
        if a.shape != (2, 3) or not np.allclose(a @ a.T, np.eye(2), atol=1e-9):
            raise ValueError(f"ArrayConfig: axes {self.axes}, expected two orthonormal 3-vectors")
        if b.shape != (3,) or not np.isclose(b @ b, 1.0, atol=1e-9) or not np.allclose(a @ b, 0.0, atol=1e-9):
            raise ValueError(f"ArrayConfig: boresight {self.boresight}, expected a unit normal of the axes")

    @property
    def elements(self) -> int:
        return self.rows * self.cols

    def positions(self) -> Array:
        """(rows * cols, 3) element positions [wavelengths], row-major in (i, j)."""
        a = np.asarray(self.axes, dtype=float)
        i, j = np.meshgrid(
            np.arange(self.rows) - (self.rows - 1) / 2, np.arange(self.cols) - (self.cols - 1) / 2
        )
        grid = np.stack([i.T.ravel(), j.T.ravel()], axis=-1)
        return self.spacing * grid @ a


def _bs_array() -> ArrayConfig:
    return ArrayConfig(boresight=(0.0, 0.0, -1.0))


@dataclass(frozen=True)
class PhyConfig:
    """The radio configuration of the physical layer (defaults: the paper's, §V-A).

    Attributes
    ----------
    carrier_frequency : f_c [Hz].
    subcarriers : N.
    subcarrier_spacing : Δf [Hz]; delays are ambiguous modulo c / Δf.
    transmit_power : P_T [W], spread evenly over the subcarriers.
    noise_psd : N_0 [dBm/Hz] (a preset already resolved).
    repetitions : sweeps of the BS's DFT beams that the observation averages.
    diffuse_points : diffuse points per rough surface (a surface may give its own).
    scatterer_rcs : σ [m²], the radar cross-section of every point scatterer (bistatic, isotropic).
    bs_array : the BS's array, world frame.
    ue_array : the vehicle's array, vehicle frame.
    """

    carrier_frequency: float = 28e9
    subcarriers: int = 200
    subcarrier_spacing: float = 0.5e6
    transmit_power: float = 5.05
    noise_psd: float = NOISE_PRESETS["table1"]
    repetitions: int = 10
    diffuse_points: int = 256
    scatterer_rcs: float = 1.0
    bs_array: ArrayConfig = field(default_factory=_bs_array)
    ue_array: ArrayConfig = field(default_factory=ArrayConfig)

    def __post_init__(self) -> None:
        for name in ("carrier_frequency", "subcarrier_spacing", "transmit_power", "scatterer_rcs"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PhyConfig: {name} is {value}, expected a finite number > 0")
        if not math.isfinite(self.noise_psd):
            raise ValueError(f"PhyConfig: noise_psd is {self.noise_psd}, expected a finite number [dBm/Hz]")
        if self.subcarriers < 2 or self.repetitions < 1 or self.diffuse_points < 1:
            raise ValueError(
                f"PhyConfig: subcarriers {self.subcarriers}, repetitions {self.repetitions}, diffuse_points "
                f"{self.diffuse_points}, expected at least 2, 1 and 1"
            )

    @property
    def wavelength(self) -> float:
        """λ = c / f_c [m]."""
        return SPEED_OF_LIGHT / self.carrier_frequency

    @property
    def bandwidth(self) -> float:
        """N Δf [Hz]."""
        return self.subcarriers * self.subcarrier_spacing

    @property
    def unambiguous_delay(self) -> float:
        """c / Δf [m]: the period of the delay's phase ramp over the subcarriers."""
        return SPEED_OF_LIGHT / self.subcarrier_spacing

    @property
    def symbols(self) -> int:
        """OFDM symbols of the sweep: one per BS beam, ``repetitions`` times."""
        return self.bs_array.elements * self.repetitions

    @property
    def noise_variance(self) -> float:
        """σ² of each entry of the observed channel tensor [linear, per unit channel gain].

        The per-subcarrier noise N_0 Δf against the per-subcarrier power P_T / N, averaged over
        the ``repetitions`` sweeps of a unitary beam codebook: σ² = N_0 Δf N / (P_T R).
        """
        n0 = 10.0 ** (self.noise_psd / 10.0) * 1e-3  # W/Hz
        return n0 * self.subcarrier_spacing * self.subcarriers / (self.transmit_power * self.repetitions)


def phy_config(scenario: Scenario, file: str | None = None) -> PhyConfig:
    """The physical-layer configuration of a scenario: its ``[phy]`` table over the paper's
    defaults, validated (errors name ``file``, default the scenario's name)."""
    return parse_phy(scenario.phy_table, Place(file or f"scenario {scenario.name!r}").at("phy"))


def _parse_array(value: Any, place: Place, base: ArrayConfig) -> ArrayConfig:
    data = table(value, place, ARRAY_FIELDS)
    rows = integer(data.get("rows", base.rows), place.at("rows"), low=1, high=64)
    cols = integer(data.get("cols", base.cols), place.at("cols"), low=1, high=64)
    spacing = number(data.get("spacing", base.spacing), place.at("spacing"), low=0, high=16, low_open=True)
    axes = base.axes
    if "axes" in data:
        where = place.at("axes")
        if not isinstance(data["axes"], list) or len(data["axes"]) != 2:
            where.fail(data["axes"], "two 3-vectors")
        a1, a2 = (tuple(float(x) for x in vector(v, where.at(i), 3)) for i, v in enumerate(data["axes"]))
        axes = (a1, a2)  # type: ignore[assignment]
    boresight = base.boresight
    if "boresight" in data:
        x, y, z = vector(data["boresight"], place.at("boresight"), 3)
        boresight = (float(x), float(y), float(z))
    try:
        return ArrayConfig(rows, cols, spacing, axes, boresight)
    except ValueError as e:
        place.fail(
            {"axes": [list(a) for a in axes], "boresight": list(boresight)}, str(e).split("expected ")[-1]
        )


def parse_phy(value: Any, place: Place) -> PhyConfig:
    """A scenario's ``[phy]`` table over the paper's defaults, validated (the errors name the
    file and the field, as every reader's)."""
    base = PhyConfig()
    data = table(value, place, FIELDS)

    def positive(key: str, high: float = math.inf) -> float:
        return number(data.get(key, getattr(base, key)), place.at(key), low=0, high=high, low_open=True)

    psd = data.get("noise_psd", "table1")
    if isinstance(psd, str):
        if psd not in NOISE_PRESETS:
            place.at("noise_psd").fail(psd, "a number [dBm/Hz] or one of " + ", ".join(NOISE_PRESETS))
        figure = number(data.get("noise_figure", 0.0), place.at("noise_figure"), low=0, high=30)
        noise_psd = NOISE_PRESETS[psd] + (figure if psd == "thermal" else 0.0)
    else:
        noise_psd = number(psd, place.at("noise_psd"), low=-250, high=0)
    return PhyConfig(
        carrier_frequency=positive("carrier_frequency", 1e13),
        subcarriers=integer(
            data.get("subcarriers", base.subcarriers), place.at("subcarriers"), low=2, high=8192
        ),
        subcarrier_spacing=positive("subcarrier_spacing", 1e10),
        transmit_power=positive("transmit_power", 1e6),
        noise_psd=noise_psd,
        repetitions=integer(
            data.get("repetitions", base.repetitions), place.at("repetitions"), low=1, high=10_000
        ),
        diffuse_points=integer(
            data.get("diffuse_points", base.diffuse_points), place.at("diffuse_points"), low=1, high=100_000
        ),
        scatterer_rcs=positive("scatterer_rcs", 1e6),
        bs_array=_parse_array(data.get("bs_array", {}), place.at("bs_array"), base.bs_array),
        ue_array=_parse_array(data.get("ue_array", {}), place.at("ue_array"), base.ue_array),
    )


def phy_record(phy: PhyConfig) -> dict[str, Any]:
    """The configuration as plain data: every field, the noise preset resolved to its number
    [dBm/Hz]; :func:`parse_phy` reads it back equal."""
    record = asdict(phy)
    for key in ("bs_array", "ue_array"):
        record[key]["axes"] = [list(a) for a in record[key]["axes"]]
        record[key]["boresight"] = list(record[key]["boresight"])
    return record


def phy_fingerprint(phy: PhyConfig, estimator: Mapping[str, Any] | None = None) -> str:
    """16 hex digits of the SHA-256 of :func:`phy_record` (sorted keys, JSON) or, with the
    estimator's record (:func:`~slam5g.phy.simulate.estimator_record`), of both: what a table
    calibrated on physical-layer measurements records, and what a run computes from a
    measurement file's ``channel`` block, so that it can tell when the two came from different
    radios or estimators (docs/calibration.md §Provenance).  A file without an estimator record
    (made before it was recorded) gets the radio's fingerprint alone."""
    record = (
        phy_record(phy) if estimator is None else {"radio": phy_record(phy), "estimator": dict(estimator)}
    )
    text = json.dumps(record, sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
