"""The estimator configuration: what the filter and the smoothers assume (docs/estimator.md §What it is).

It is separate from the simulated world: an estimator reads measurements and this
configuration, never the scenario's truth.  In a scenario it is the optional ``[estimator]``
table, every field defaulting from the world (so the paper's settings need no table); for real
measurements it is a standalone ``slam5g-estimator/1`` file::

    format = "slam5g-estimator/1"
    dt = 0.5                                   # [s]
    base_station = [0.0, 0.0, 40.0]            # [m], known
    height = 0.0                               # known inputs: [m], [m/s], [rad/s]
    speed = 22.22
    turn_rate = 0.3141592653589793
    prior_mean = [71.6285, 0.9, 1.6607963267948966, 300.9]   # [x, y, heading, clock_bias]
    prior_std = [0.3, 0.3, 0.03, 0.3]
    process_noise_std = [0.2, 0.2, 0.001, 0.2]
    detection_probability = 0.9
    clutter_rate = 1.0                         # optional, 0
    toa_range = [0.0, 600.0]                   # required when clutter_rate > 0
    types = ["SM", "MR", "VR"]                 # optional; "SP" needs visibility_radius
    visibility_radius = 50.0                   # optional
    known_los_blocked = []                     # optional oracle: steps known to have no LOS
    [likelihood.MR]                            # optional overrides of Table I
    geometric_p = 0.5

In a scenario's ``[estimator]`` table ``dt`` and ``base_station`` are the world's and may not
be given, and the likelihood overrides (``[estimator.likelihood.TYPE]``) apply on top of the
scenario's own table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.model.documents import load_toml, write_atomic
from slam5g.model.environment import LANDMARK_TYPES
from slam5g.model.fields import Place, entry, format_field, integer, number, sequence, table, text, vector
from slam5g.model.likelihood import TABLE_I, ClutterModel, LikelihoodModel
from slam5g.model.likelihood_file import overrides_to_tables, parse_likelihood_tables
from slam5g.model.limits import (
    MAX_CLOCK_BIAS,
    MAX_CLUTTER_RATE,
    MAX_COORDINATE,
    MAX_DT,
    MAX_HEADING,
    MAX_SPEED,
    MAX_TURN_RATE,
    MIN_DETECTION_PROBABILITY,
    MIN_PRIOR_STD,
    bounded,
    position,
    state_std,
    toa_range,
)
from slam5g.model.toml_writer import dumps
from slam5g.model.vehicle import ESTIMATED, ESTIMATED_FIELDS, SPEED, TURN_RATE, Z

Array = NDArray[np.float64]

ESTIMATOR_FORMAT = "slam5g-estimator/1"
#: The fields of an estimator configuration that a scenario's ``[estimator]`` table may set.
TABLE_FIELDS = (
    "height",
    "speed",
    "turn_rate",
    "prior_mean",
    "prior_std",
    "process_noise_std",
    "detection_probability",
    "clutter_rate",
    "toa_range",
    "types",
    "visibility_radius",
    "known_los_blocked",
    "likelihood",
)
#: A standalone file adds what a scenario takes from its world.
FILE_FIELDS = ("format", "dt", "base_station", *TABLE_FIELDS)


@dataclass(frozen=True)
class EstimatorConfig:
    """What the estimators assume about the vehicle, the sensor and the map.

    Attributes
    ----------
    dt : time step [s].
    base_station : (3,) known BS position [m].
    height, speed, turn_rate : the known inputs z [m], ζ [m/s] and ω [rad/s].
    prior_mean : (4,) prior mean of [x, y, heading, clock_bias] at step 1 (m, m, rad, m).
    prior_std : (4,) prior standard deviations (all > 0).
    process_noise_std : (4,) std of the process noise Q on [x, y, heading, clock_bias].
    detection_probability : p_D of a visible landmark and of the BS.
    clutter : clutter rate per step and TOA box; c(z) = rate / V.
    visibility_radius : [m] a point scatterer is visible within this 3-D distance.
    types : the landmark types a Bernoulli mixes over (SM, MR, VR; SP only when configured).
    likelihood : the likelihood table.
    known_los_blocked : inclusive step ranges known to the estimator to have no line of sight
        (p_D of the BS is 0 there).  An oracle option: by default the estimator is not told and
        must cope with a missing LOS.
    """

    dt: float
    base_station: tuple[float, float, float]
    height: float
    speed: float
    turn_rate: float
    prior_mean: tuple[float, ...]
    prior_std: tuple[float, ...]
    process_noise_std: tuple[float, ...]
    detection_probability: float
    clutter: ClutterModel = field(default_factory=ClutterModel)
    visibility_radius: float | None = None
    types: tuple[str, ...] = ("SM", "MR", "VR")
    likelihood: LikelihoodModel = TABLE_I
    known_los_blocked: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        def fail(name: str, value: Any, expected: str) -> None:
            raise ValueError(f"EstimatorConfig: {name} is {value!r}, expected {expected}")

        if not (math.isfinite(self.dt) and self.dt > 0):
            fail("dt", self.dt, "a finite number > 0")
        bs = np.asarray(self.base_station, dtype=float)
        if bs.shape != (3,) or not np.all(np.isfinite(bs)):
            fail("base_station", self.base_station, "3 finite numbers")
        for name in ("height", "speed", "turn_rate"):
            if not math.isfinite(getattr(self, name)):
                fail(name, getattr(self, name), "a finite number")
        if self.visibility_radius is not None and not (
            math.isfinite(self.visibility_radius) and self.visibility_radius > 0
        ):
            fail("visibility_radius", self.visibility_radius, "a finite radius > 0")
        for name, length in (("prior_mean", 4), ("prior_std", 4), ("process_noise_std", 4)):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (length,) or not np.all(np.isfinite(values)):
                fail(name, getattr(self, name), f"{length} finite numbers")
        if min(self.prior_std) <= 0:
            fail("prior_std", self.prior_std, "standard deviations > 0")
        if min(self.process_noise_std) < 0:
            fail("process_noise_std", self.process_noise_std, "standard deviations >= 0")
        if not 0.0 < self.detection_probability <= 1.0:
            fail("detection_probability", self.detection_probability, "a probability in (0, 1]")
        if not self.types or len(set(self.types)) != len(self.types):
            fail("types", self.types, "distinct landmark types")
        for kind in self.types:
            if kind not in LANDMARK_TYPES or kind == "BS":
                fail("types", self.types, "some of SM, MR, VR, SP")
        if "SP" in self.types and self.visibility_radius is None:
            fail("visibility_radius", None, "a radius when the types include SP")
        for a, b in self.known_los_blocked:
            if not 1 <= a <= b:
                fail("known_los_blocked", self.known_los_blocked, "step ranges [a, b] with 1 <= a <= b")

    @property
    def bs(self) -> Array:
        return np.asarray(self.base_station, dtype=float)

    @property
    def prior_state(self) -> Array:
        """(7,) the prior mean as a full state: ``prior_mean`` with the known inputs."""
        state = np.empty(7)
        state[ESTIMATED] = self.prior_mean
        state[Z], state[SPEED], state[TURN_RATE] = self.height, self.speed, self.turn_rate
        return state

    def los_known_blocked(self, k: int) -> bool:
        """Whether the estimator is told that step k (1-based) has no line of sight."""
        return in_step_ranges(k, self.known_los_blocked)


def in_step_ranges(k: int, ranges: tuple[tuple[int, int], ...]) -> bool:
    """Whether step k lies in one of the inclusive step ranges [a, b]."""
    return any(a <= k <= b for a, b in ranges)


def step_ranges(value: Any, place: Place, last: int | None = None) -> tuple[tuple[int, int], ...]:
    """A list of inclusive step ranges [a, b], 1 <= a <= b (<= ``last`` when given), validated."""
    out = []
    for i, item in enumerate(sequence(value, place)):
        where = place.at(i)
        pair = sequence(item, where, length=2)
        a = integer(pair[0], where.at(0), low=1, high=last)
        b = integer(pair[1], where.at(1), low=a, high=last)
        out.append((a, b))
    return tuple(out)


def parse_fields(data: Any, place: Place, base: EstimatorConfig, allowed: tuple[str, ...]) -> EstimatorConfig:
    """An estimator table merged over ``base``: every field given replaces ``base``'s, validated.

    ``clutter_rate`` and ``toa_range`` replace the clutter model's rate and box; the likelihood
    tables override rows of ``base.likelihood``.
    """
    data = table(data, place, allowed)
    fields: dict[str, Any] = {}

    for key, limit in (("height", MAX_COORDINATE), ("speed", MAX_SPEED), ("turn_rate", MAX_TURN_RATE)):
        if key in data:
            fields[key] = bounded(data[key], place.at(key), limit)
    if "dt" in data:
        fields["dt"] = number(data["dt"], place.at("dt"), low=0, high=MAX_DT, low_open=True)
    if "base_station" in data:
        x, y, z = position(data["base_station"], place.at("base_station"))
        fields["base_station"] = (float(x), float(y), float(z))
    if "prior_mean" in data:
        mean = vector(data["prior_mean"], place.at("prior_mean"), 4, names=ESTIMATED_FIELDS)
        limits = (MAX_COORDINATE, MAX_COORDINATE, MAX_HEADING, MAX_CLOCK_BIAS)
        for name, x, limit in zip(ESTIMATED_FIELDS, mean, limits, strict=True):
            bounded(x, place.at("prior_mean").at(name), limit)
        fields["prior_mean"] = tuple(float(x) for x in mean)
    for key, low in (("prior_std", MIN_PRIOR_STD), ("process_noise_std", 0.0)):
        if key in data:
            fields[key] = tuple(
                float(x) for x in state_std(data[key], place.at(key), ESTIMATED_FIELDS, low=low)
            )
    if "detection_probability" in data:
        fields["detection_probability"] = number(
            data["detection_probability"],
            place.at("detection_probability"),
            low=MIN_DETECTION_PROBABILITY,
            high=1,
        )
    rate = base.clutter.rate
    if "clutter_rate" in data:
        rate = number(data["clutter_rate"], place.at("clutter_rate"), low=0, high=MAX_CLUTTER_RATE)
    box = (
        toa_range(data["toa_range"], place.at("toa_range")) if "toa_range" in data else base.clutter.toa_range
    )
    if rate > 0 and box is None:
        place.at("toa_range").fail(None, "a TOA range [min, max] when clutter_rate > 0")
    fields["clutter"] = ClutterModel(rate, box)
    if "visibility_radius" in data:
        fields["visibility_radius"] = number(
            data["visibility_radius"],
            place.at("visibility_radius"),
            low=0,
            high=2 * MAX_COORDINATE,
            low_open=True,
        )
    if "types" in data:
        where = place.at("types")
        kinds = tuple(
            text(t, where.at(i), ("SM", "MR", "VR", "SP"))
            for i, t in enumerate(sequence(data["types"], where, min_length=1))
        )
        if len(set(kinds)) != len(kinds):
            where.fail(data["types"], "distinct landmark types")
        if "SP" in kinds and fields.get("visibility_radius", base.visibility_radius) is None:
            place.at("visibility_radius").fail(None, "a visibility radius when the types include SP")
        fields["types"] = kinds
    if "known_los_blocked" in data:
        fields["known_los_blocked"] = step_ranges(data["known_los_blocked"], place.at("known_los_blocked"))
    if "likelihood" in data:
        fields["likelihood"] = parse_likelihood_tables(
            data["likelihood"], place.at("likelihood"), base.likelihood
        )
    return EstimatorConfig(**{**base.__dict__, **fields})


def parse_estimator(data: Any, file: str) -> EstimatorConfig:
    """A standalone ``slam5g-estimator/1`` document (a dict from TOML), validated."""
    top = Place(file)
    format_field(data, top, ESTIMATOR_FORMAT)
    table(data, top, FILE_FIELDS)
    required = ("dt", "base_station", "height", "speed", "turn_rate", "prior_mean", "prior_std")
    for key in (*required, "process_noise_std", "detection_probability"):
        entry(data, key, top)  # fails on a missing field
    placeholder = EstimatorConfig(
        dt=1.0,
        base_station=(0.0, 0.0, 0.0),
        height=0.0,
        speed=0.0,
        turn_rate=0.0,
        prior_mean=(0.0,) * 4,
        prior_std=(1.0,) * 4,
        process_noise_std=(0.0,) * 4,
        detection_probability=1.0,
    )
    return parse_fields({k: v for k, v in data.items() if k != "format"}, top, placeholder, FILE_FIELDS[1:])


def read_estimator(path: str | Path) -> EstimatorConfig:
    """Read and validate a ``slam5g-estimator/1`` TOML file."""
    return parse_estimator(load_toml(path), str(path))


def explicit_fields(data: Any, config: EstimatorConfig, base: EstimatorConfig) -> dict[str, Any]:
    """The fields that a table ``data`` sets, as ``config`` (parsed from it over ``base``) has
    them: normalised values (floats, lists), likelihood overrides relative to ``base``'s table.

    A scenario keeps this form of its ``[estimator]`` table, so that equal tables compare equal
    and a written scenario reads back equal (fields equal to the world's are kept: the table
    said them, and they stay fixed when the world changes).
    """
    full = estimator_to_dict(config)
    out = {key: full[key] for key in data if key in full and key != "likelihood"}
    if "likelihood" in data:
        out["likelihood"] = overrides_to_tables(config.likelihood, base.likelihood)
    return out


def write_estimator(config: EstimatorConfig, path: str | Path) -> Path:
    """Write a standalone ``slam5g-estimator/1`` TOML file; returns the path."""
    return write_atomic(path, dumps(estimator_to_dict(config)))


def estimator_to_dict(config: EstimatorConfig, base: EstimatorConfig | None = None) -> dict[str, Any]:
    """The fields of ``config`` as TOML data: all of them (a standalone file, with ``format``),
    or with ``base`` only those that differ from it (a scenario's ``[estimator]`` table)."""
    full: dict[str, Any] = {
        "dt": config.dt,
        "base_station": list(config.base_station),
        "height": config.height,
        "speed": config.speed,
        "turn_rate": config.turn_rate,
        "prior_mean": list(config.prior_mean),
        "prior_std": list(config.prior_std),
        "process_noise_std": list(config.process_noise_std),
        "detection_probability": config.detection_probability,
        "clutter_rate": config.clutter.rate,
        "types": list(config.types),
        "known_los_blocked": [list(r) for r in config.known_los_blocked],
    }
    if config.clutter.toa_range is not None:
        full["toa_range"] = list(config.clutter.toa_range)
    if config.visibility_radius is not None:
        full["visibility_radius"] = config.visibility_radius
    if base is None:
        likelihood = overrides_to_tables(config.likelihood)
        return {"format": ESTIMATOR_FORMAT, **full, **({"likelihood": likelihood} if likelihood else {})}
    reference = estimator_to_dict(base)
    out = {k: v for k, v in full.items() if k not in ("dt", "base_station") and reference.get(k) != v}
    likelihood = overrides_to_tables(config.likelihood, base.likelihood)
    return {**out, **({"likelihood": likelihood} if likelihood else {})}
