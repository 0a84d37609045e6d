"""The estimate every backend returns and ``slam5g evaluate`` scores (docs/files.md §Result).

An estimator fills in its estimate and a typed record of its run; the truth and the bound are
attached by the pipeline (:func:`attach_truth`), never by the estimator (docs/conventions.md
§Estimators never read truth).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.hypotheses import Hypothesis
from slam5g.model.measurements import Truth

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class MapEntry:
    """An estimated landmark: type, position (VA or scatter point) [m], covariance, existence;
    the hybrid smoother adds the posterior P(type | Z) over the types it considered."""

    type: str
    position: Array
    cov: Array
    existence: float
    type_posterior: dict[str, float] | None = None


@dataclass(frozen=True, eq=False)
class StepEstimate:
    """The online estimate at step k (data up to k).

    Attributes
    ----------
    vehicle : (7,) state [x, y, z, heading, speed, turn_rate, clock_bias].
    vehicle_cov : (4, 4) covariance of [x, y, heading, clock_bias].
    map : the map estimate.
    time_s : wall time of the estimator's work for the step [s].
    clutter_only : the step's clusters that only a false cluster (clutter or a fragment) could
        explain (:class:`~slam5g.frontend.pmbm.UpdateStats`); recorded by the known-vehicle map
        filter, None elsewhere and in result files.
    """

    k: int
    vehicle: Array
    vehicle_cov: Array
    map: tuple[MapEntry, ...]
    time_s: float
    clutter_only: float | None = None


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


@dataclass(frozen=True)
class StepDiagnostics:
    """The particle filter at one step: effective sample size (before resampling), whether it
    resampled, whether every particle's likelihood vanished, and the mean number of paths its
    proposal used."""

    k: int
    ess: float
    resampled: bool
    degenerate: bool
    proposal_paths: float


@dataclass(frozen=True, eq=False)
class FilterRun:
    """What a particle-filter run hands to the smoother, as plain data.

    Attributes
    ----------
    best : each step's heaviest (particle, global hypothesis) pair, read before its resampling
        (the online smoother follows them).
    selected : the last step's pairs that the run's selection asked for, heaviest first (the
        first is the last step's best pair).
    diagnostics : per step.
    """

    best: tuple[Hypothesis, ...]
    selected: tuple[Hypothesis, ...]
    diagnostics: tuple[StepDiagnostics, ...]


@dataclass(frozen=True)
class SmootherRun:
    """What a smoother run did: Levenberg–Marquardt iterations, final graph error and factor
    count of the batch solve; iSAM2 rebuilds and the per-step time of the marginals [s]."""

    iterations: int
    error: float
    factors: int
    rebuilds: int = 0
    marginal_s: tuple[float, ...] = ()


@dataclass(frozen=True, eq=False)
class Estimate:
    """One backend's answer for one likelihood variant.

    Attributes
    ----------
    backend : "filter", "smoother" or "smoother-hybrid".
    likelihood : "all-paths" or "specular".
    config : what produced it (scenario, seed, options, version), written to the result file.
    steps, final, runtime : the online and final estimates and the cost.
    known_vehicle : a map-only run along a known trajectory (zero vehicle covariance).
    rank : of the smoothed hypothesis among the filter's (1 the heaviest); None for a filter.
    bound, truth : attached by the pipeline when the truth is known.
    filter_run, smoother_run : the typed record of the run that produced it (not written to
        the result file).
    """

    backend: str
    likelihood: str
    config: dict[str, Any]
    steps: tuple[StepEstimate, ...]
    final: FinalEstimate
    runtime: Runtime
    known_vehicle: bool = False
    rank: int | None = None
    bound: Bound | None = None
    truth: Truth | None = None
    filter_run: FilterRun | None = None
    smoother_run: SmootherRun | None = None


def attach_truth(estimate: Estimate, truth: Truth | None, bound: Bound | None) -> Estimate:
    """The estimate with the truth and the bound that the pipeline computed for it."""
    return replace(estimate, truth=truth, bound=bound)
