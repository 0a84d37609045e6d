"""The ranges every input is held to (docs/files.md §Ranges).

A reader refuses a value outside its range with the one-line error of docs/files.md §Common
rules.  The physical ranges are wide (a 5G cell is at most a few km, a road vehicle slower than
150 m/s) and exist so that nonsense (``dt = 1e300``, a virtual anchor at 1e300 m, a detection
probability of 1e-300) is refused where it is read instead of overflowing, looping or
allocating later.  The work ranges bound what one step may hold; what a whole run would need in
memory is estimated before it starts (:mod:`slam5g.frontend.memory`, docs/particles.md §Memory).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from slam5g.model.fields import Array, Place, number, vector
from slam5g.model.vehicle import STATE_FIELDS

#: |coordinate| of any position (BS, virtual anchors, scatterers, the vehicle, estimates) [m].
MAX_COORDINATE = 1e6
#: |TOA| of a path, and of a clutter box's ends [m] (distance plus clock bias).
MAX_TOA = 1e7
#: |first-path bias|, first-path std, |diffuse mean| and diffuse std of a likelihood table's
#: delay [m]: beyond a cell's size.
MAX_DELAY_SPREAD = 1e4
#: |azimuth| of a path as a file may give it (it is wrapped to (−π, π] when read) [rad].
MAX_AZIMUTH = 4 * math.pi
#: Time step [s].
MAX_DT = 3600.0
#: |speed| [m/s] and |turn rate| [rad/s] of the vehicle.
MAX_SPEED = 150.0
MAX_TURN_RATE = 10.0
#: |clock bias| [m].
MAX_CLOCK_BIAS = 1e6
#: Standard deviations of [x, y, heading, clock bias] (process noise per step, prior) [m, m, rad, m].
MAX_STATE_STD = (1e4, 1e4, 2 * math.pi, 1e5)
#: The smallest prior standard deviation [m or rad]: a prior tighter than a micrometre is a
#: known value, and its information (1/σ²) would overflow.
MIN_PRIOR_STD = 1e-6
#: |heading| of an initial state or a prior mean [rad] (two turns; estimates are not wrapped).
MAX_HEADING = 4 * math.pi
#: The smallest first-path std of a likelihood table [m or rad] and diffuse std [m].
MIN_CHANNEL_STD = 1e-9
MIN_DIFFUSE_STD = 1e-6
#: The smallest detection probability: below it a landmark is never seen in a run.
MIN_DETECTION_PROBABILITY = 1e-3
#: Mean number of clutter clusters per step.
MAX_CLUTTER_RATE = 100.0
#: The geometric law of the number of paths per cluster: its p (mean 1/p paths) and its floor.
MIN_GEOMETRIC_P = 1e-3
MAX_MIN_PATHS = 1000
#: Surfaces plus point scatterers of a world, clusters of a step, paths of a cluster.
MAX_LANDMARKS = 1000
MAX_CLUSTERS_PER_STEP = 1000
MAX_PATHS_PER_CLUSTER = 10_000
#: The closest the vehicle may come to the base station: the angles of the LOS path are
#: undefined at the BS, and their Jacobians blow up near it [m].
MIN_BS_DISTANCE = 0.1
#: Distinct surfaces: virtual anchors closer than this are one surface given twice [m].
MIN_LANDMARK_SEPARATION = 1e-3


def position(value: Any, place: Place) -> Array:
    """Three finite coordinates, each within ±MAX_COORDINATE [m]."""
    return _coordinates(vector(value, place, 3), value, place)


def _coordinates(p: Array, value: Any, place: Place) -> Array:
    if np.abs(p).max() > MAX_COORDINATE:
        place.fail(value, f"a position with coordinates within ±{MAX_COORDINATE:g} m")
    return p


def state(value: Any, place: Place, heading: float = math.inf) -> Array:
    """A vehicle state [x, y, z, heading, speed, turn rate, clock bias] within the ranges above
    (|heading| <= ``heading``: an initial state's, not an estimate's, which is not wrapped)."""
    x = vector(value, place, 7, names=STATE_FIELDS)
    _coordinates(x[0:3], value, place)
    bounded(x[3], place.at("heading"), heading)
    for name, limit in (("speed", MAX_SPEED), ("turn_rate", MAX_TURN_RATE), ("clock_bias", MAX_CLOCK_BIAS)):
        bounded(x[STATE_FIELDS.index(name)], place.at(name), limit)
    return x


def bounded(value: Any, place: Place, limit: float) -> float:
    """A finite number with |x| <= ``limit``."""
    value = value.item() if isinstance(value, np.generic) else value  # rendered as the plain number
    return number(value, place, low=-limit, high=limit)


def state_std(value: Any, place: Place, names: tuple[str, ...], *, low: float) -> Array:
    """Standard deviations of [x, y, heading, clock bias], each in [low, MAX_STATE_STD]."""
    std = vector(value, place, 4, names=names, low=low)
    for i, (s, top) in enumerate(zip(std, MAX_STATE_STD, strict=True)):
        if s > top:
            place.at(names[i]).fail(float(s), f"a standard deviation of at most {top:g}")
    return std


def distinct(points: list[Array], place: Place, field: str, what: str) -> None:
    """Refuse two of ``points`` (the ``field`` of each item of a list) closer than
    MIN_LANDMARK_SEPARATION: one surface (or scatterer) given twice."""
    if len(points) < 2:
        return
    p = np.asarray(points, dtype=float)
    gaps = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    gaps[np.diag_indices(len(p))] = np.inf
    i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
    if gaps[i, j] < MIN_LANDMARK_SEPARATION:
        a, b = sorted((int(i), int(j)))
        expected = f"a {what} at least {MIN_LANDMARK_SEPARATION:g} m from {what} {a} (the same one twice)"
        place.at(b).at(field).fail(p[b].tolist(), expected)


def toa_range(value: Any, place: Place) -> tuple[float, float]:
    """A clutter box's TOA range [min, max] with max > min [m], validated."""
    low, high = vector(value, place, 2)
    if high <= low:
        place.fail(value, "[min, max] with max > min")
    if max(abs(low), abs(high)) > MAX_TOA:
        place.fail(value, f"[min, max] within ±{MAX_TOA:g} m")
    return (float(low), float(high))
