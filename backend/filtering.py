"""The filtering backend: the front end's own online estimate, as an :class:`Estimate`.

With a known vehicle (the paper's mapping experiment) the PMBM map filter runs with one particle
at the true state of every step; its estimate at step k is the map of its best global hypothesis
(SPEC §6 "Outputs"), and its final estimate the map at the last step.
"""

from __future__ import annotations

import resource
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.bound import landmark_information, landmark_std
from backend.estimate import Bound, Estimate, FinalEstimate, MapEntry, Runtime, StepEstimate
from frontend.params import PmbmParams
from frontend.pmbm import Landmark, PmbmFilter
from frontend.sensor import StepClusters
from model.measurements import Measurements

Array = NDArray[np.float64]


def map_entries(landmarks: list[Landmark]) -> tuple[MapEntry, ...]:
    """Front-end landmarks as backend map entries."""
    return tuple(
        MapEntry(lm.type, np.asarray(lm.position), np.asarray(lm.cov), lm.existence) for lm in landmarks
    )


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far [MiB] (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def step_clusters(measurements: Measurements, k: int) -> StepClusters:
    return StepClusters.from_paths([c.paths for c in measurements.steps[k - 1].clusters])


def filter_known_vehicle(
    measurements: Measurements, params: PmbmParams, config: dict[str, Any] | None = None
) -> Estimate:
    """Run the PMBM map filter along the true trajectory of ``measurements`` (``--known-vehicle``).

    The result carries the true vehicle states with zero covariance and, as its bound, the
    landmark bound of :mod:`backend.bound` (the vehicle bound is zero).
    """
    if measurements.truth is None:
        raise ValueError("--known-vehicle needs the true trajectory, and the measurements carry no truth")
    trajectory = measurements.truth.trajectory
    start = time.perf_counter()
    pmbm = PmbmFilter(params)
    steps = []
    zero = np.zeros((4, 4))
    for step in measurements.steps:
        t0 = time.perf_counter()
        pmbm.predict()
        pmbm.update(step.k, step_clusters(measurements, step.k), trajectory[step.k - 1][None])
        entries = map_entries(pmbm.landmarks())
        steps.append(StepEstimate(step.k, trajectory[step.k - 1], zero, entries, time.perf_counter() - t0))
    total = time.perf_counter() - start
    info = landmark_information(measurements, params.likelihood, params.variant)
    bound = Bound(np.zeros((len(trajectory), 4)), landmark_std(info))
    final = FinalEstimate(trajectory, np.zeros((len(trajectory), 4, 4)), steps[-1].map)
    return Estimate(
        backend="filter",
        likelihood=params.variant,
        config={**(config or {}), "known_vehicle": True, "particles": 1},
        steps=tuple(steps),
        final=final,
        runtime=Runtime(total, peak_memory_mb()),
        bound=bound,
        truth=measurements.truth,
    )
