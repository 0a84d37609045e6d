"""The filtering backend: the front end's own online estimate, as an :class:`Estimate`.

Full SLAM runs the Rao-Blackwellised particle filter (:func:`filter_slam`), a loop over
:meth:`~slam5g.frontend.particles.ParticleSlam.step`.  With a known vehicle (the paper's mapping
experiment) the PMBM map filter runs along the trajectory it is given; its estimate at step k is
the map of its best global hypothesis (docs/pmbm.md §Outputs), its final estimate the map at the
last step.  Neither reads the measurements' truth or source labels: the pipeline attaches the
truth and the bounds (docs/bounds.md §Who computes bounds).
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import signal
import time
from dataclasses import replace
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
from slam5g.frontend.islands import IslandRun, island_sizes, pooled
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
        elapsed = time.perf_counter() - t0
        steps.append(
            StepEstimate(step.k, trajectory[step.k - 1], zero, entries, elapsed, pmbm.last.clutter_only)
        )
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
    processes: int = 1,
) -> Estimate:
    """Run the Rao-Blackwellised particle SLAM filter on ``measurements``.

    The prior on the state of step 1 is N(prior_mean, diag(prior_std)²) of the estimator
    configuration, the process noise its ``process_noise_std``.  The online estimate at step k
    is the weighted mean of the particles and the map of the best global hypothesis of the
    heaviest particle (both before the step's resampling); the final estimate the weighted
    ancestral trajectories of the final particles and the final map.  ``filter_run`` holds each
    step's heaviest (particle, global hypothesis) pair, for the online smoother, and the pairs of
    the last step that ``selection`` asks the smoother to refine (heaviest first).

    With ``particles.islands`` W > 1 the particles form W islands (:mod:`slam5g.frontend.islands`)
    on the seed streams ``rng.spawn(W)``, run in up to ``processes`` forked processes (one
    after another with 1, where fork is unavailable, or inside a daemonic worker process); the
    estimates are the same for every ``processes``.  A step's time is then the longest island's
    when they run in processes, else their sum.
    """
    check_measurements(measurements, estimator)
    start = time.perf_counter()
    if particles.islands == 1:
        run = run_island(measurements, estimator, params, particles, rng, selection, progress)
        steps, selected = run.steps, list(run.hypotheses)
        trajectory, trajectory_cov, seconds = run.trajectory, run.trajectory_cov, run.seconds
    else:
        runs, parallel = run_islands(
            measurements, estimator, params, particles, rng, selection, progress, processes
        )
        steps, selected, trajectory, trajectory_cov = pooled(runs, selection)
        seconds = tuple((np.max if parallel else np.sum)([r.seconds for r in runs], axis=0).tolist())
    total = time.perf_counter() - start
    extra = {"islands": particles.islands} if particles.islands > 1 else {}
    return Estimate(
        backend="filter",
        likelihood=params.variant,
        config={**(config or {}), "particles": particles.particles, "proposal": particles.proposal, **extra},
        steps=tuple(
            StepEstimate(out.k, out.mean, out.cov, map_entries(out.map), dt)
            for out, dt in zip(steps, seconds, strict=True)
        ),
        final=FinalEstimate(trajectory, trajectory_cov, map_entries(steps[-1].map)),
        runtime=Runtime(total, peak_memory_mb()),
        filter_run=FilterRun(
            tuple(out.best for out in steps),
            tuple(selected),
            tuple(
                StepDiagnostics(out.k, out.ess, out.resampled, out.degenerate, out.proposal_paths)
                for out in steps
            ),
        ),
    )


def run_island(
    measurements: Measurements,
    estimator: EstimatorConfig,
    params: PmbmParams,
    particles: ParticleParams,
    rng: np.random.Generator,
    selection: Selection = BEST,
    progress: bool = False,
) -> IslandRun:
    """One :class:`~slam5g.frontend.particles.ParticleSlam` over all steps, as plain data; its
    ``hypotheses`` are the ``selection`` of the last step."""
    cpu = time.process_time()
    slam = ParticleSlam.from_config(estimator, params, particles, rng)
    steps, states, log_weights, seconds = [], [], [], []
    for step in tqdm(
        measurements.steps, desc=f"SLAM {params.variant}", unit="step", disable=not progress, leave=False
    ):
        t0 = time.perf_counter()
        steps.append(slam.step(step.k, step_clusters(measurements, step.k)))
        seconds.append(time.perf_counter() - t0)
        states.append(slam.states)
        log_weights.append(slam.log_weights)
    hypotheses = slam.hypotheses(selection)
    trajectory, trajectory_cov = slam.trajectory()
    return IslandRun(
        tuple(steps),
        tuple(states),
        tuple(log_weights),
        tuple(hypotheses),
        np.array(slam.paths),
        slam.log_weights,
        trajectory,
        trajectory_cov,
        tuple(seconds),
        time.process_time() - cpu,
    )


def run_islands(
    measurements: Measurements,
    estimator: EstimatorConfig,
    params: PmbmParams,
    particles: ParticleParams,
    rng: np.random.Generator,
    selection: Selection,
    progress: bool,
    processes: int,
) -> tuple[list[IslandRun], bool]:
    """The islands of :func:`filter_slam` (each with every distinct pair of the last step that
    ``selection.every_particle`` admits, for the pooled selection), and whether they ran in
    processes.  The inputs reach the workers by fork (the likelihood table does not pickle)."""
    sizes = island_sizes(particles.particles, particles.islands)
    jobs = [
        (replace(particles, particles=n, islands=1), stream, progress and i == 0)
        for i, (n, stream) in enumerate(zip(sizes, rng.spawn(len(sizes)), strict=True))
    ]
    inputs = (measurements, estimator, params, Selection(None, selection.every_particle))
    count = min(processes, len(jobs))
    if count <= 1 or "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return [run_island(*inputs[:3], p, stream, inputs[3], show) for p, stream, show in jobs], False
    pool = mp.get_context("fork").Pool(count, initializer=_inherit, initargs=(inputs,))
    try:  # a Ctrl-C (or an error) stops the workers at once
        return pool.map(_island_inherited, jobs, chunksize=1), True
    finally:
        pool.terminate()
        pool.join()


#: The inputs of :func:`run_islands`' worker processes (set by :func:`_inherit` in each).
_INHERITED: list[tuple[Measurements, EstimatorConfig, PmbmParams, Selection]] = []


def _inherit(inputs: tuple[Measurements, EstimatorConfig, PmbmParams, Selection]) -> None:
    """A worker's start: its inputs, and SIGINT ignored (the parent handles a Ctrl-C)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _INHERITED[:] = [inputs]


def _island_inherited(job: tuple[ParticleParams, np.random.Generator, bool]) -> IslandRun:
    measurements, estimator, params, selection = _INHERITED[0]
    particles, rng, progress = job
    return run_island(measurements, estimator, params, particles, rng, selection, progress)
