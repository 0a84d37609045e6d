"""Scenarios: everything needed to simulate measurements and to start the filter (docs/files.md §Scenario).

A scenario is a ``slam5g-scenario/1`` TOML file::

    format = "slam5g-scenario/1"
    name = "example"
    steps = 40
    dt = 0.5
    [base_station]
    position = [0.0, 0.0, 40.0]
    [vehicle]
    initial_state = [70.7285, 0.0, 0.0, 1.5707963267948966, 22.22, 0.3141592653589793, 300.0]
    process_noise_std = [0.2, 0.2, 0.001, 0.2]
    truth_process_noise = false        # optional
    prior_offset = [0.9, 0.9, 0.09, 0.9]  # optional, zeros
    prior_std = [0.3, 0.3, 0.03, 0.3]
    [sensor]
    detection_probability = 0.9
    clutter_rate = 1.0                 # optional, 0
    toa_range = [0.0, 600.0]           # required when clutter_rate > 0
    visibility_radius = 50.0           # required with [[scatterers]]
    los_blocked = [[15, 25]]           # optional, inclusive step ranges
    [[surfaces]]
    type = "SM"
    virtual_anchor = [200.0, 0.0, 40.0]
    roughness = {S = 0.0, R = 0.8, alpha_R = 100}  # optional physics, for the physical layer
    extent = {corner = [100.0, -100.0, 0.0], edges = [[0.0, 200.0, 0.0], [0.0, 0.0, 80.0]]}
    diffuse_points = 256                           # optional
    [[scatterers]]
    position = [65.0, 65.0, 12.0]
    [likelihood.SM]                    # optional overrides of Table I
    first_path_std = [0.01, 0.002, 0.002, 0.002, 0.002]
    [estimator]                        # optional: what the estimators assume
    detection_probability = 0.8        # every field defaults from the world above

A surface's ``roughness``, ``extent`` and ``diffuse_points`` are the world's physics, read by the
physical layer's path source only (:class:`~slam5g.model.environment.Surface`); the estimators
know a surface by its type and VA.

``[vehicle]``'s prior and process noise and ``[sensor]``'s detection probability, clutter and
visibility radius are the defaults of the estimator configuration (docs/estimator.md §In a
scenario); ``los_blocked`` is part of the simulated world only (the estimators are told of it
only through the estimator table's ``known_los_blocked``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.model.documents import load_toml
from slam5g.model.environment import (
    SURFACE_TYPES,
    Scatterer,
    Surface,
    scatterer_visible,
    surface_plane,
    surface_visible,
)
from slam5g.model.estimator import (
    TABLE_FIELDS,
    EstimatorConfig,
    explicit_fields,
    in_step_ranges,
    parse_fields,
    step_ranges,
)
from slam5g.model.fields import (
    Place,
    UsageError,
    boolean,
    entry,
    format_field,
    integer,
    number,
    sequence,
    table,
    text,
    vector,
)
from slam5g.model.likelihood import TABLE_I, ClutterModel, LikelihoodModel
from slam5g.model.likelihood_file import overrides_to_tables, parse_likelihood_tables
from slam5g.model.limits import (
    MAX_CLUTTER_RATE,
    MAX_COORDINATE,
    MAX_DT,
    MAX_HEADING,
    MAX_LANDMARKS,
    MAX_STATE_STD,
    MIN_DETECTION_PROBABILITY,
    MIN_PRIOR_STD,
    bounded,
    distinct,
    position,
    state,
    state_std,
    toa_range,
)
from slam5g.model.toml_writer import dumps
from slam5g.model.vehicle import ESTIMATED, ESTIMATED_FIELDS, SPEED, TURN_RATE, Z

Array = NDArray[np.float64]

SCENARIO_FORMAT = "slam5g-scenario/1"
#: No surface may have its VA closer than this to the BS: its wall would pass through the BS.
MIN_VA_DISTANCE = 1.0
#: A sanity bound on a scenario's length (a typo like steps = 4e9 should not allocate).
MAX_STEPS = 1_000_000
#: Bounds of a surface's optional physics: the lobe width alpha_R, the diffuse points per step,
#: the shortest and the longest extent edge [m] (an edge must not be zero, and a typo like 1e30
#: should not pass), and the relative tolerance of "in the surface plane" and "orthogonal" for an
#: extent.
MAX_ALPHA_R = 1000.0
MAX_DIFFUSE_POINTS = 100_000
MIN_EDGE = 1e-3
MAX_EDGE = 1e7
PLANE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class VehicleSetup:
    """The vehicle of a scenario: its initial state, process noise and the filter's prior.

    Attributes
    ----------
    initial_state : (7,) state of step 1 [x, y, z, heading, speed, turn_rate, clock_bias].
    process_noise_std : (4,) std of Q on [x, y, heading, clock_bias] (m, rad, m).
    truth_process_noise : whether the true trajectory gets the same noise.
    prior_offset : (4,) prior mean minus the true state of step 1.
    prior_std : (4,) prior standard deviations.
    """

    initial_state: tuple[float, ...]
    process_noise_std: tuple[float, ...]
    prior_std: tuple[float, ...]
    truth_process_noise: bool = False
    prior_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    @property
    def prior_mean(self) -> Array:
        """(7,) the filter's prior mean of the state of step 1: the initial state with
        ``prior_offset`` added to [x, y, heading, clock_bias] (known inputs unchanged)."""
        mean = np.asarray(self.initial_state, dtype=float).copy()
        mean[ESTIMATED] += np.asarray(self.prior_offset, dtype=float)
        return mean


@dataclass(frozen=True)
class Sensor:
    """Detection, clutter and visibility (docs/conventions.md §Visibility, docs/likelihood.md §Clutter).

    Attributes
    ----------
    detection_probability : p_D of a visible source.
    clutter : the clutter model (rate per step and TOA box).
    visibility_radius : [m] a point scatterer is visible within this 3-D distance.
    los_blocked : inclusive step ranges during which the line of sight is blocked.
    """

    detection_probability: float
    clutter: ClutterModel = field(default_factory=ClutterModel)
    visibility_radius: float | None = None
    los_blocked: tuple[tuple[int, int], ...] = ()

    def los_visible(self, k: int) -> bool:
        """Whether the BS is visible at step k (1-based)."""
        return not in_step_ranges(k, self.los_blocked)


@dataclass(frozen=True)
class Scenario:
    """A complete scenario: geometry, vehicle, sensor and likelihood table.

    ``estimator_table`` is the ``[estimator]`` table in the normalised form of
    :func:`~slam5g.model.estimator.explicit_fields` (:attr:`estimator` resolves it over the
    world's defaults); ``phy_table`` is the ``[phy]`` table as read, which the physical layer
    validates and resolves (:func:`slam5g.phy.config.phy_config`): this floor cannot import it;
    ``raytrace_table``, the ``[raytrace]`` table as read, likewise
    (:func:`slam5g.phy.raytrace.raytrace_config`); ``file``, the TOML file the scenario was read
    from (None when made in code), from whose folder a relative ``[raytrace] scene`` resolves.
    """

    name: str
    steps: int
    dt: float
    base_station: tuple[float, float, float]
    vehicle: VehicleSetup
    sensor: Sensor
    surfaces: tuple[Surface, ...] = ()
    scatterers: tuple[Scatterer, ...] = ()
    likelihood: LikelihoodModel = TABLE_I
    estimator_table: dict[str, Any] = field(default_factory=dict, hash=False)
    phy_table: dict[str, Any] = field(default_factory=dict, hash=False)
    raytrace_table: dict[str, Any] = field(default_factory=dict, hash=False)
    file: str | None = field(default=None, compare=False, hash=False)

    @property
    def bs(self) -> Array:
        return np.asarray(self.base_station, dtype=float)

    @property
    def world_estimator(self) -> EstimatorConfig:
        """The estimator configuration the world implies: the scenario's prior and process noise,
        its sensor's detection probability, clutter and visibility, its likelihood table, the
        types SM, MR, VR (and SP when it has scatterers), and no known LOS blockage."""
        v, s = self.vehicle, self.sensor
        types = self.likelihood.surface_types + (("SP",) if self.scatterers else ())
        return EstimatorConfig(
            dt=self.dt,
            base_station=self.base_station,
            height=float(v.initial_state[Z]),
            speed=float(v.initial_state[SPEED]),
            turn_rate=float(v.initial_state[TURN_RATE]),
            prior_mean=tuple(float(x) for x in v.prior_mean[ESTIMATED]),
            prior_std=v.prior_std,
            process_noise_std=v.process_noise_std,
            detection_probability=s.detection_probability,
            clutter=s.clutter,
            visibility_radius=s.visibility_radius,
            types=types,
            likelihood=self.likelihood,
        )

    @property
    def estimator(self) -> EstimatorConfig:
        """The estimator configuration: the ``[estimator]`` table over :attr:`world_estimator`."""
        return parse_fields(
            self.estimator_table, Place(self.name).at("estimator"), self.world_estimator, TABLE_FIELDS
        )

    def landmarks(self) -> list[tuple[str, Array]]:
        """The true landmarks in truth order: surfaces (type, VA), then scatterers ("SP", point)."""
        out = [(s.type, np.asarray(s.virtual_anchor, float)) for s in self.surfaces]
        out += [("SP", np.asarray(s.position, float)) for s in self.scatterers]
        return out

    def landmark_visible(self, kind: str, landmark: Array, position: Array) -> bool:
        """Whether a true landmark of :meth:`landmarks` is visible from ``position`` (3,)
        (docs/conventions.md §Visibility): a scatterer within the visibility radius, a surface
        with the vehicle on the BS side."""
        if kind == "SP":
            return bool(scatterer_visible(landmark, position, self.sensor.visibility_radius or 0.0))
        return bool(surface_visible(landmark, position, self.bs))

    def truncated(self, steps: int) -> Scenario:
        """The first ``steps`` steps of the scenario (``--steps``)."""
        if not 1 <= steps <= self.steps:
            raise UsageError(f"--steps is {steps}, expected 1..{self.steps} for scenario {self.name!r}")
        return replace(self, steps=steps)


def _vector3(value: Any, place: Place) -> tuple[float, float, float]:
    """A position, within ±MAX_COORDINATE (docs/files.md §Ranges)."""
    x, y, z = position(value, place)
    return (float(x), float(y), float(z))


def _parse_vehicle(value: Any, place: Place) -> VehicleSetup:
    data = table(
        value,
        place,
        ("initial_state", "process_noise_std", "truth_process_noise", "prior_offset", "prior_std"),
    )

    def vec(key: str, names: tuple[str, ...], low: float = -math.inf, low_open: bool = False, **default: Any):
        raw = entry(data, key, place, *default.values())
        values = vector(raw, place.at(key), len(names), names=names, low=low, low_open=low_open)
        return tuple(float(x) for x in values)

    def std(key: str, low: float) -> tuple[float, ...]:
        values = state_std(entry(data, key, place), place.at(key), ESTIMATED_FIELDS, low=low)
        return tuple(float(x) for x in values)

    raw = entry(data, "initial_state", place)
    initial = tuple(float(x) for x in state(raw, place.at("initial_state"), heading=MAX_HEADING))
    offset = vec("prior_offset", ESTIMATED_FIELDS, default=[0.0, 0.0, 0.0, 0.0])
    for name, x, limit in zip(ESTIMATED_FIELDS, offset, MAX_STATE_STD, strict=True):
        bounded(x, place.at("prior_offset").at(name), limit)
    return VehicleSetup(
        initial_state=initial,
        process_noise_std=std("process_noise_std", low=0.0),
        prior_std=std("prior_std", low=MIN_PRIOR_STD),
        truth_process_noise=boolean(
            entry(data, "truth_process_noise", place, False), place.at("truth_process_noise")
        ),
        prior_offset=offset,
    )


def _parse_sensor(value: Any, place: Place, steps: int, has_scatterers: bool) -> Sensor:
    data = table(
        value,
        place,
        ("detection_probability", "clutter_rate", "toa_range", "visibility_radius", "los_blocked"),
    )
    p_d = number(
        entry(data, "detection_probability", place),
        place.at("detection_probability"),
        low=MIN_DETECTION_PROBABILITY,
        high=1,
    )
    rate = number(
        entry(data, "clutter_rate", place, 0.0), place.at("clutter_rate"), low=0, high=MAX_CLUTTER_RATE
    )
    box = None
    if "toa_range" in data:
        box = toa_range(data["toa_range"], place.at("toa_range"))
    elif rate > 0:
        place.at("toa_range").fail(None, "a TOA range [min, max] when clutter_rate > 0")
    radius = None
    if "visibility_radius" in data:
        radius = number(
            data["visibility_radius"],
            place.at("visibility_radius"),
            low=0,
            high=2 * MAX_COORDINATE,
            low_open=True,
        )
    elif has_scatterers:
        place.at("visibility_radius").fail(None, "a visibility radius when the scenario has scatterers")
    blocked = step_ranges(entry(data, "los_blocked", place, []), place.at("los_blocked"), steps)
    return Sensor(p_d, ClutterModel(rate, box), radius, blocked)


def _parse_roughness(value: Any, place: Place) -> tuple[float, float, float]:
    """``roughness = {S, R, alpha_R}``: power fractions S, R in [0, 1] with S + R <= 1, and the
    lobe width alpha_R in [0, MAX_ALPHA_R]."""
    data = table(value, place, ("S", "R", "alpha_R"))
    s = number(entry(data, "S", place), place.at("S"), low=0, high=1)
    r = number(entry(data, "R", place), place.at("R"), low=0, high=1)
    alpha = number(entry(data, "alpha_R", place), place.at("alpha_R"), low=0, high=MAX_ALPHA_R)
    if s + r > 1.0 + 1e-12:  # room for the rounding of decimal fractions
        place.fail(dict(data), "power fractions with S + R <= 1")
    return (s, r, alpha)


def _parse_extent(
    value: Any, place: Place, va: Array, bs: Array
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """``extent = {corner, edges}``: a rectangle in the surface plane (x_e, n of
    :func:`~slam5g.model.environment.surface_plane`).  With ε = PLANE_TOLERANCE and ‖·‖_∞ the
    largest absolute component: the corner c has |nᵀ(c − x_e)| <= ε max(‖c − b‖_∞, ‖v − b‖_∞);
    each edge e has MIN_EDGE <= ‖e‖ <= MAX_EDGE and |nᵀe| <= ε‖e‖; and |e_1ᵀe_2| <= ε‖e_1‖‖e_2‖."""
    data = table(value, place, ("corner", "edges"))
    corner = _vector3(entry(data, "corner", place), place.at("corner"))
    x_e, n = surface_plane(va, bs)
    c = np.asarray(corner)
    scale = max(float(np.max(np.abs(c - bs))), float(np.max(np.abs(va - bs))))
    residual = abs(float(n @ (c - x_e)))
    if not (math.isfinite(residual) and residual <= PLANE_TOLERANCE * scale):
        place.at("corner").fail(list(corner), "a point on the surface plane (within 1e-6 relative)")
    where = place.at("edges")
    edges = []
    for j, item in enumerate(sequence(entry(data, "edges", place), where, length=2)):
        edge = _vector3(item, where.at(j))
        e = np.asarray(edge)
        length = float(np.linalg.norm(e))
        if not MIN_EDGE <= length <= MAX_EDGE:
            where.at(j).fail(list(edge), f"an edge {MIN_EDGE:g} m to {MAX_EDGE:g} m long")
        if not abs(float(n @ e)) <= PLANE_TOLERANCE * length:
            where.at(j).fail(list(edge), "an edge in the surface plane (within 1e-6 relative)")
        edges.append(edge)
    e1, e2 = np.asarray(edges[0]), np.asarray(edges[1])
    if not abs(float(e1 @ e2)) <= PLANE_TOLERANCE * float(np.linalg.norm(e1) * np.linalg.norm(e2)):
        where.fail([list(e) for e in edges], "two orthogonal edges (within 1e-6 relative)")
    return (corner, edges[0], edges[1])


def _parse_surfaces(value: Any, place: Place, bs: Array) -> tuple[Surface, ...]:
    out = []
    for i, item in enumerate(sequence(value, place)):
        where = place.at(i)
        data = table(item, where, ("type", "virtual_anchor", "roughness", "extent", "diffuse_points"))
        kind = text(entry(data, "type", where), where.at("type"), SURFACE_TYPES)
        va = _vector3(entry(data, "virtual_anchor", where), where.at("virtual_anchor"))
        if np.linalg.norm(np.asarray(va) - bs) < MIN_VA_DISTANCE:
            where.at("virtual_anchor").fail(
                list(va), f"a virtual anchor at least {MIN_VA_DISTANCE:g} m from the base station"
            )
        roughness = None
        if "roughness" in data:
            roughness = _parse_roughness(data["roughness"], where.at("roughness"))
        extent = None
        if "extent" in data:
            extent = _parse_extent(data["extent"], where.at("extent"), np.asarray(va), bs)
        points = None
        if "diffuse_points" in data:
            points = integer(
                data["diffuse_points"], where.at("diffuse_points"), low=1, high=MAX_DIFFUSE_POINTS
            )
        out.append(Surface(kind, va, roughness, extent, points))
    distinct([np.asarray(s.virtual_anchor) for s in out], place, "virtual_anchor", "virtual anchor")
    return tuple(out)


def _parse_scatterers(value: Any, place: Place, bs: Array) -> tuple[Scatterer, ...]:
    out = []
    for i, item in enumerate(sequence(value, place)):
        where = place.at(i)
        data = table(item, where, ("position",))
        point = _vector3(entry(data, "position", where), where.at("position"))
        if np.linalg.norm(np.asarray(point) - bs) < MIN_VA_DISTANCE:
            where.at("position").fail(
                list(point), f"a scatterer at least {MIN_VA_DISTANCE:g} m from the base station"
            )
        out.append(Scatterer(point))
    distinct([np.asarray(s.position) for s in out], place, "position", "scatterer")
    return tuple(out)


_TOP_FIELDS = (
    "format",
    "name",
    "steps",
    "dt",
    "base_station",
    "vehicle",
    "sensor",
    "surfaces",
    "scatterers",
    "likelihood",
    "estimator",
    "phy",
    "raytrace",
)


def parse_scenario(data: Any, file: str) -> Scenario:
    """A parsed ``slam5g-scenario/1`` document (a dict from TOML), validated (docs/files.md §Scenario)."""
    top = Place(file)
    format_field(data, top, SCENARIO_FORMAT)
    table(data, top, _TOP_FIELDS)
    name = text(entry(data, "name", top), top.at("name"))
    steps = integer(entry(data, "steps", top), top.at("steps"), low=1, high=MAX_STEPS)
    dt = number(entry(data, "dt", top), top.at("dt"), low=0, high=MAX_DT, low_open=True)
    bs_table = table(entry(data, "base_station", top), top.at("base_station"), ("position",))
    bs = _vector3(entry(bs_table, "position", top.at("base_station")), top.at("base_station").at("position"))
    count = len(sequence(data.get("surfaces", []), top.at("surfaces"))) + len(
        sequence(data.get("scatterers", []), top.at("scatterers"))
    )
    if count > MAX_LANDMARKS:
        top.at("surfaces").fail(f"{count} surfaces and scatterers", f"at most {MAX_LANDMARKS} landmarks")
    scatterers = _parse_scatterers(data.get("scatterers", []), top.at("scatterers"), np.asarray(bs))
    scenario = Scenario(
        name=name,
        steps=steps,
        dt=dt,
        base_station=bs,
        vehicle=_parse_vehicle(entry(data, "vehicle", top), top.at("vehicle")),
        sensor=_parse_sensor(entry(data, "sensor", top), top.at("sensor"), steps, bool(scatterers)),
        surfaces=_parse_surfaces(data.get("surfaces", []), top.at("surfaces"), np.asarray(bs)),
        scatterers=scatterers,
        likelihood=parse_likelihood_tables(data.get("likelihood", {}), top.at("likelihood")),
        phy_table=dict(table(data.get("phy", {}), top.at("phy"))),
        raytrace_table=dict(table(data.get("raytrace", {}), top.at("raytrace"))),
    )
    raw = table(data.get("estimator", {}), top.at("estimator"), TABLE_FIELDS)
    world = scenario.world_estimator
    config = parse_fields(raw, top.at("estimator"), world, TABLE_FIELDS)
    return replace(scenario, estimator_table=explicit_fields(raw, config, world))


def read_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    return replace(parse_scenario(load_toml(path), str(path)), file=str(path))


def _surface_to_dict(surface: Surface) -> dict[str, Any]:
    """A ``[[surfaces]]`` entry; the optional physics only where it is set."""
    out: dict[str, Any] = {"type": surface.type, "virtual_anchor": list(surface.virtual_anchor)}
    if surface.roughness is not None:
        s, r, alpha = surface.roughness
        out["roughness"] = {"S": s, "R": r, "alpha_R": alpha}
    if surface.extent is not None:
        corner, e1, e2 = surface.extent
        out["extent"] = {"corner": list(corner), "edges": [list(e1), list(e2)]}
    if surface.diffuse_points is not None:
        out["diffuse_points"] = surface.diffuse_points
    return out


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The TOML document of a scenario (only the likelihood rows that differ from Table I)."""
    v, s = scenario.vehicle, scenario.sensor
    sensor: dict[str, Any] = {
        "detection_probability": s.detection_probability,
        "clutter_rate": s.clutter.rate,
    }
    if s.clutter.toa_range is not None:
        sensor["toa_range"] = list(s.clutter.toa_range)
    if s.visibility_radius is not None:
        sensor["visibility_radius"] = s.visibility_radius
    sensor["los_blocked"] = [list(r) for r in s.los_blocked]
    doc: dict[str, Any] = {
        "format": SCENARIO_FORMAT,
        "name": scenario.name,
        "steps": scenario.steps,
        "dt": scenario.dt,
        "base_station": {"position": list(scenario.base_station)},
        "vehicle": {
            "initial_state": list(v.initial_state),
            "process_noise_std": list(v.process_noise_std),
            "truth_process_noise": v.truth_process_noise,
            "prior_offset": list(v.prior_offset),
            "prior_std": list(v.prior_std),
        },
        "sensor": sensor,
    }
    if scenario.surfaces:
        doc["surfaces"] = [_surface_to_dict(x) for x in scenario.surfaces]
    if scenario.scatterers:
        doc["scatterers"] = [{"position": list(x.position)} for x in scenario.scatterers]
    overrides = overrides_to_tables(scenario.likelihood)
    if overrides:
        doc["likelihood"] = overrides
    if scenario.estimator_table:
        doc["estimator"] = scenario.estimator_table
    if scenario.phy_table:
        doc["phy"] = scenario.phy_table
    if scenario.raytrace_table:
        doc["raytrace"] = scenario.raytrace_table
    return doc


def write_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write a scenario as ``slam5g-scenario/1`` TOML."""
    Path(path).write_text(dumps(scenario_to_dict(scenario)))
