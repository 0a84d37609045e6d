"""The filtering backend: the front end's own online estimate, as an :class:`Estimate`.

Full SLAM runs the Rao-Blackwellised particle filter (:func:`filter_slam`), a loop over
:meth:`~slam5g.frontend.particles.ParticleSlam.step`.  With a known vehicle (the paper's mapping
experiment) the PMBM map filter runs along the trajectory it is given; its estimate at step k is
the map of its best global hypothesis (docs/pmbm.md §Outputs), its final estimate the map at the
last step.  Neither reads the measurements' truth or source labels: the pipeline attaches the
truth and the bounds (docs/bounds.md §Who computes bounds).
"""

from __future__ import annotations

import resource
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from slam5g.backend.estimate import (
    Estimate,
    FilterRun,
    FinalEstimate,
    MapEntry,
    Runtime,
    StepDiagnostics,
    StepEstimate,
)
from slam5g.frontend.hypotheses import BEST, Selection
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams, ParticleSlam
from slam5g.frontend.pmbm import Landmark, PmbmFilter
from slam5g.frontend.sensor import StepClusters
from slam5g.model.estimator import EstimatorConfig
from slam5g.model.fields import UsageError
from slam5g.model.measurements import Measurements

Array = NDArray[np.float64]


def map_entries(landmarks: tuple[Landmark, ...] | list[Landmark]) -> tuple[MapEntry, ...]:
    """Front-end landmarks as backend map entries."""
    return tuple(
        MapEntry(lm.type, np.asarray(lm.position), np.asarray(lm.cov), lm.existence) for lm in landmarks
    )


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far [MiB] (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def step_clusters(measurements: Measurements, k: int) -> StepClusters:
    return StepClusters.from_paths([c.paths for c in measurements.steps[k - 1].clusters])


def check_measurements(
    measurements: Measurements,
    estimator: EstimatorConfig,
    name: str = "measurements",
    whose: str = "the estimator's",
) -> None:
    """The measurements' time step and BS must be those the estimator assumes (``name`` and
    ``whose`` name the two in the error)."""
    if not np.isclose(measurements.dt, estimator.dt, rtol=0, atol=1e-12):
        raise UsageError(f"{name}: dt: found {measurements.dt}, expected {estimator.dt} ({whose})")
    if not np.allclose(measurements.base_station, estimator.bs, rtol=0, atol=1e-9):
        raise UsageError(
            f"{name}: base_station: found {measurements.base_station.tolist()}, expected "
            f"{list(estimator.base_station)} ({whose})"
        )


def filter_known_vehicle(
    measurements: Measurements, params: PmbmParams, trajectory: Array, config: dict[str, Any] | None = None
) -> Estimate:
    """Run the PMBM map filter along a known trajectory (K, 7) (``--known-vehicle``).

    The result carries that trajectory with zero covariance.
    """
    if not np.allclose(measurements.base_station, params.bs, rtol=0, atol=1e-9):
        raise UsageError(
            f"measurements: base_station: found {measurements.base_station.tolist()}, expected "
            f"{list(params.base_station)} (the filter's)"
        )
    trajectory = np.asarray(trajectory, dtype=float)
    if trajectory.shape != (len(measurements.steps), 7):
        raise ValueError(
            f"filter_known_vehicle: trajectory of shape {trajectory.shape}, expected "
            f"({len(measurements.steps)}, 7): one state per step"
        )
    start = time.perf_counter()
    pmbm = PmbmFilter(params)
    steps = []
    zero = np.zeros((4, 4))
    for step in measurements.steps:
        t0 = time.perf_counter()
        entries = map_entries(pmbm.step(step.k, step_clusters(measurements, step.k), trajectory[step.k - 1]))
        steps.append(StepEstimate(step.k, trajectory[step.k - 1], zero, entries, time.perf_counter() - t0))
    total = time.perf_counter() - start
    final = FinalEstimate(trajectory, np.zeros((len(trajectory), 4, 4)), steps[-1].map)
    return Estimate(
        backend="filter",
        likelihood=params.variant,
        config={**(config or {}), "particles": 1},
        steps=tuple(steps),
        final=final,
        runtime=Runtime(total, peak_memory_mb()),
        known_vehicle=True,
    )


def filter_slam(
    measurements: Measurements,
    estimator: EstimatorConfig,
    params: PmbmParams,
    particles: ParticleParams,
    rng: np.random.Generator,
    config: dict[str, Any] | None = None,
    progress: bool = False,
    selection: Selection = BEST,
) -> Estimate:
    """Run the Rao-Blackwellised particle SLAM filter on ``measurements``.

    The prior on the state of step 1 is N(prior_mean, diag(prior_std)²) of the estimator
    configuration, the process noise its ``process_noise_std``.  The online estimate at step k
    is the weighted mean of the particles and the map of the best global hypothesis of the
    heaviest particle (both before the step's resampling); the final estimate the weighted
    ancestral trajectories of the final particles and the final map.  ``filter_run`` holds each
    step's heaviest (particle, global hypothesis) pair, for the online smoother, and the pairs of
    the last step that ``selection`` asks the smoother to refine (heaviest first).
    """
    check_measurements(measurements, estimator)
    start = time.perf_counter()
    slam = ParticleSlam.from_config(estimator, params, particles, rng)
    steps, diagnostics, best = [], [], []
    for step in tqdm(
        measurements.steps, desc=f"SLAM {params.variant}", unit="step", disable=not progress, leave=False
    ):
        t0 = time.perf_counter()
        out = slam.step(step.k, step_clusters(measurements, step.k))
        steps.append(StepEstimate(step.k, out.mean, out.cov, map_entries(out.map), time.perf_counter() - t0))
        best.append(out.best)
        diagnostics.append(
            StepDiagnostics(step.k, out.ess, out.resampled, out.degenerate, out.proposal_paths)
        )
    selected = slam.hypotheses(selection)
    trajectory, trajectory_cov = slam.trajectory()
    total = time.perf_counter() - start
    return Estimate(
        backend="filter",
        likelihood=params.variant,
        config={**(config or {}), "particles": particles.particles, "proposal": particles.proposal},
        steps=tuple(steps),
        final=FinalEstimate(trajectory, trajectory_cov, steps[-1].map),
        runtime=Runtime(total, peak_memory_mb()),
        filter_run=FilterRun(tuple(best), tuple(selected), tuple(diagnostics)),
    )
