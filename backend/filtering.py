"""The filtering backend: the front end's own online estimate, as an :class:`Estimate`.

Full SLAM runs the Rao-Blackwellised particle filter (:func:`filter_slam`).  With a known
vehicle (the paper's mapping experiment) the PMBM map filter runs with one particle
at the true state of every step; its estimate at step k is the map of its best global hypothesis
(SPEC §6 "Outputs"), and its final estimate the map at the last step.
"""

from __future__ import annotations

import resource
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from slam5g.backend.bound import landmark_information, landmark_std, vehicle_bound
from slam5g.backend.estimate import Bound, Estimate, FinalEstimate, MapEntry, Runtime, StepEstimate
from slam5g.backend.hypothesis import BEST, Hypothesis, Selection, best_from_filter, best_pair, from_filter
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams, ParticleSlam
from slam5g.frontend.pmbm import Landmark, PmbmFilter
from slam5g.frontend.sensor import StepClusters
from slam5g.model.measurements import Measurements
from slam5g.model.scenario import Scenario
from tqdm import tqdm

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
    landmark bound of :mod:`slam5g.backend.bound` (the vehicle bound is zero).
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


def filter_slam(
    measurements: Measurements,
    scenario: Scenario,
    params: PmbmParams,
    particles: ParticleParams,
    rng: np.random.Generator,
    config: dict[str, Any] | None = None,
    progress: bool = False,
    selection: Selection = BEST,
) -> Estimate:
    """Run the Rao-Blackwellised particle SLAM filter on ``measurements``.

    The prior on the state of step 1 is N(initial_state + prior_offset, diag(prior_std)²) of the
    scenario (SPEC §8), the process noise its ``process_noise_std``.  The online estimate at step k
    is the weighted mean of the particles (before resampling) and the map of the best global
    hypothesis of the heaviest particle (both taken before resampling);
    the final estimate the weighted ancestral trajectories of
    the final particles and the final map.  ``extra["hypotheses"]`` holds each step's heaviest
    (particle, global hypothesis) pair as plain data, for the online smoother, and
    ``extra["selected"]`` the pairs of the last step that ``selection`` asks the smoother to refine
    (heaviest first; the first is the last step's best pair).  With truth, the
    bound is the posterior Cramér–Rao bound of the vehicle with the true map
    (:func:`slam5g.backend.bound.vehicle_bound`) and the landmark bound of
    :func:`slam5g.backend.bound.landmark_information`.
    """
    vehicle = scenario.vehicle
    if not np.isclose(measurements.dt, scenario.dt, rtol=0, atol=1e-12):
        raise ValueError(f"measurements: dt {measurements.dt} s, expected the scenario's {scenario.dt} s")
    start = time.perf_counter()
    slam = ParticleSlam.from_scenario(scenario, params, particles, rng)
    steps = []
    diagnostics = []
    per_step = []
    selected: list[Hypothesis] = []
    for step in tqdm(
        measurements.steps, desc=f"SLAM {params.variant}", unit="step", disable=not progress, leave=False
    ):
        t0 = time.perf_counter()
        out = slam.update(step.k, step_clusters(measurements, step.k))
        # the heaviest particle and the best pair are read before resampling makes the weights 1/N
        heaviest = int(np.argmax(slam.log_weights))
        entries = map_entries(slam.map.landmarks(heaviest))
        elapsed = time.perf_counter() - t0
        weight, particle, hypothesis = best_pair(slam)
        per_step.append(from_filter(slam, particle, hypothesis, weight))
        if step.k == measurements.steps[-1].k:
            selected = best_from_filter(slam, selection)
        t1 = time.perf_counter()
        resampled = slam.resample()
        elapsed += time.perf_counter() - t1
        steps.append(StepEstimate(step.k, out.mean, out.cov, entries, elapsed))
        diagnostics.append(
            {
                "k": step.k,
                "ess": out.ess,
                "resampled": resampled,
                "degenerate": out.degenerate,
                "proposal_paths": out.proposal_paths,
            }
        )
    trajectory, trajectory_cov = slam.trajectory()
    total = time.perf_counter() - start
    bound = None
    if measurements.truth is not None:
        truth = measurements.truth
        vehicle_std = vehicle_bound(
            truth.trajectory,
            list(truth.landmarks),
            measurements.base_station,
            params.likelihood,
            params.variant,
            params.detection_probability,
            [params.bs_detection_probability(k) > 0 for k in range(1, len(steps) + 1)],
            params.visibility_radius,
            measurements.dt,
            np.asarray(vehicle.process_noise_std),
            np.asarray(vehicle.prior_std),
        )
        bound = Bound(
            vehicle_std, landmark_std(landmark_information(measurements, params.likelihood, params.variant))
        )
    return Estimate(
        backend="filter",
        likelihood=params.variant,
        config={
            **(config or {}),
            "known_vehicle": False,
            "particles": particles.particles,
            "proposal": particles.proposal,
        },
        steps=tuple(steps),
        final=FinalEstimate(trajectory, trajectory_cov, steps[-1].map),
        runtime=Runtime(total, peak_memory_mb()),
        bound=bound,
        truth=measurements.truth,
        extra={"diagnostics": diagnostics, "slam": slam, "hypotheses": per_step, "selected": selected},
    )
