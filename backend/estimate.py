"""The estimate both backends return and ``slam5g evaluate`` scores (SPEC §8 "Result")."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from slam5g.model.measurements import Truth

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class MapEntry:
    """An estimated landmark: type, position (VA or scatter point) [m], covariance, existence."""

    type: str
    position: Array
    cov: Array
    existence: float


@dataclass(frozen=True, eq=False)
class StepEstimate:
    """The online estimate at step k (data up to k).

    Attributes
    ----------
    vehicle : (7,) state [x, y, z, heading, speed, turn_rate, clock_bias].
    vehicle_cov : (4, 4) covariance of [x, y, heading, clock_bias].
    map : the map estimate.
    time_s : wall time of the estimator's work for the step [s].
    """

    k: int
    vehicle: Array
    vehicle_cov: Array
    map: tuple[MapEntry, ...]
    time_s: float


@dataclass(frozen=True, eq=False)
class FinalEstimate:
    """The estimate given all data: trajectory (K, 7), its covariances (K, 4, 4) and the map."""

    trajectory: Array
    trajectory_cov: Array
    map: tuple[MapEntry, ...]


@dataclass(frozen=True, eq=False)
class Bound:
    """Cramér–Rao bound: standard deviations of [x, y, heading, B] per step (K, 4) and of each
    true landmark's position (L, 3) (inf where it is never detected)."""

    vehicle_std: Array
    landmark_std: Array


@dataclass(frozen=True)
class Runtime:
    total_s: float
    peak_memory_mb: float


@dataclass(frozen=True, eq=False)
class Estimate:
    """One backend's answer for one likelihood variant."""

    backend: str
    likelihood: str
    config: dict[str, Any]
    steps: tuple[StepEstimate, ...]
    final: FinalEstimate
    runtime: Runtime
    bound: Bound | None = None
    truth: Truth | None = None
    extra: dict[str, Any] = field(default_factory=dict)
