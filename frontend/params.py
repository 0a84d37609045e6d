"""Parameters of the PMBM front end (docs/pmbm.md §Recursion, docs/parameters.md §Defaults), with
the sensor and likelihood of the estimator configuration (docs/estimator.md §Who reads it)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.rows import RowTable
from slam5g.frontend.sensor import StepClusters
from slam5g.model.estimator import EstimatorConfig, in_step_ranges
from slam5g.model.likelihood import ClutterModel, LikelihoodModel, Variant


@dataclass(frozen=True)
class BirthModel:
    """Measurement-driven birth (docs/pmbm.md §Birth): one newborn per cluster, a Gaussian per landmark type.

    The birth weight w_B is a density in the first path's measurement space, set from the
    existence a lone one-path cluster gets in the specular variant:
    w_B = o c / p_D with o = r_new / (1 - r_new) and c the clutter intensity.  Without clutter
    (rate 0) c is replaced by the intensity of one clutter cluster per step in the configuration's TOA
    box (or [0, 1000] m without a box); ``weight`` overrides w_B altogether.
    """

    new_existence: float = 0.1  # r of a lone one-path newborn (specular variant); sets w_B
    min_bs_distance: float = 1.0  # [m] no surface is born with its VA this close to the BS
    weight: float | None = None  # w_B [1 / (m rad^4)], overriding the rule above

    def __post_init__(self) -> None:
        if not 0.0 < self.new_existence < 1.0:
            raise ValueError(f"BirthModel: new_existence is {self.new_existence}, expected 0 < r < 1")

    def log_weight(self, clutter: ClutterModel, p_d: float) -> float:
        """log w_B."""
        if self.weight is not None:
            return math.log(self.weight)
        odds = self.new_existence / (1.0 - self.new_existence)
        reference = clutter if clutter.rate > 0 else ClutterModel(1.0, clutter.toa_range or (0.0, 1000.0))
        return math.log(odds) + reference.log_intensity - math.log(p_d)


@dataclass(frozen=True)
class PmbmParams:
    """Everything the PMBM map filter needs, with the defaults of docs/parameters.md §Defaults.

    Attributes
    ----------
    base_station : (3,) known BS position [m].
    likelihood : the likelihood table of the estimator configuration.
    clutter : clutter rate and box; c(z) = rate / V.
    detection_probability : p_D of a visible landmark (and of the BS).
    visibility_radius : [m] for point scatterers.
    known_los_blocked : inclusive step ranges known to have no line of sight (p_D of the BS is 0
        there): an oracle option of the estimator configuration, empty by default.
    types : the landmark types a Bernoulli mixes over (SM, MR, VR, and SP where configured);
        the type prior π is uniform over them.
    variant : "all-paths" (the paper's likelihood) or "specular" (first paths only).
    survival_probability : p_S, applied at every prediction.
    birth : the birth model.
    kbest : assignments enumerated per prior global hypothesis (Murty).
    max_hypotheses : global hypotheses kept after an update.
    prune_weight : assignments lighter than this times the best one are not enumerated.
    min_existence : Bernoullis below this existence are removed.
    min_type_weight : types whose weight in a Bernoulli is below this are no longer updated (their
        ρ_m counts as 0): a pruning threshold like ``min_existence``; 0 updates every type.
    estimate_existence : Bernoullis at or above this existence form the map estimate.
    gate : first-path Mahalanobis gate (5 degrees of freedom); pairs beyond it cannot associate.
    iterations : linearisations of the landmark update (1: about the prior; more: each about the
        latest posterior).
    linearisation : of the d̂ rows: "slr" (statistical linear regression with sigma points) or
        "ekf" (analytic Jacobians); the first path is always linearised analytically.
    batched : particles whose update certainly keeps one global hypothesis skip Murty and are
        updated as one batch (docs/pmbm.md §Cost); False sends every particle through Murty.
        The result is the same: False is the previous code path, for benchmarks and tests.
    """

    base_station: tuple[float, float, float]
    likelihood: LikelihoodModel
    clutter: ClutterModel
    detection_probability: float
    visibility_radius: float | None = None
    known_los_blocked: tuple[tuple[int, int], ...] = ()
    types: tuple[str, ...] = ("SM", "MR", "VR")
    variant: Variant = "all-paths"
    survival_probability: float = 0.99
    birth: BirthModel = field(default_factory=BirthModel)
    kbest: int = 20
    max_hypotheses: int = 200
    prune_weight: float = 1e-3
    min_existence: float = 1e-5
    min_type_weight: float = 1e-12
    estimate_existence: float = 0.4
    gate: float = 60.0
    iterations: int = 2
    linearisation: str = "slr"
    batched: bool = True

    def __post_init__(self) -> None:
        if self.variant not in ("all-paths", "specular"):
            raise ValueError(f"PmbmParams: variant {self.variant!r}, expected all-paths or specular")
        if not self.types or any(t not in ("SM", "MR", "VR", "SP") for t in self.types):
            raise ValueError(f"PmbmParams: types {self.types}, expected some of SM, MR, VR, SP")
        if "SP" in self.types and self.visibility_radius is None:
            raise ValueError("PmbmParams: type SP needs a visibility radius")
        if self.linearisation not in ("slr", "ekf"):
            raise ValueError(f"PmbmParams: linearisation {self.linearisation!r}, expected slr or ekf")
        if not 0.0 < self.detection_probability <= 1.0:
            raise ValueError(
                f"PmbmParams: detection_probability {self.detection_probability}, expected (0, 1]"
            )
        if self.kbest < 1 or self.max_hypotheses < 1 or self.iterations < 1:
            raise ValueError("PmbmParams: kbest, max_hypotheses and iterations must be >= 1")

    @classmethod
    def from_config(
        cls, config: EstimatorConfig, variant: Variant = "all-paths", **overrides: Any
    ) -> PmbmParams:
        """The estimator configuration's sensor, types and likelihood with the default filter
        parameters."""
        params = cls(
            base_station=config.base_station,
            likelihood=config.likelihood,
            clutter=config.clutter,
            detection_probability=config.detection_probability,
            visibility_radius=config.visibility_radius,
            known_los_blocked=config.known_los_blocked,
            types=config.types,
            variant=variant,
        )
        return replace(params, **overrides)

    @property
    def bs(self) -> NDArray[np.float64]:
        return np.asarray(self.base_station, dtype=float)

    @functools.cached_property
    def rows(self) -> RowTable:
        """The likelihood rows of ``types``, in that order, as arrays (:class:`RowTable`)."""
        return RowTable.of(self.likelihood, self.types)

    def bs_detection_probability(self, k: int) -> float:
        """p_D of the BS at step k: 0 where the line of sight is known to be blocked."""
        blocked = in_step_ranges(k, self.known_los_blocked)
        return 0.0 if blocked else self.detection_probability

    def log_type_prior(self) -> NDArray[np.float64]:
        """log π_m, uniform over ``types``."""
        return np.full(len(self.types), -math.log(len(self.types)))

    def log_clutter(self, clusters: StepClusters) -> NDArray[np.float64]:
        """log c(Z) per cluster of a step: clutter's c(z0) for one-path clusters (every cluster in
        the specular variant), plus the fragments' c_f(Z) for clusters of several paths
        (docs/likelihood.md §Clutter, §Fragments, §Specular variant)."""
        size = clusters.size
        log_c = np.full(size.shape, self.clutter.log_intensity)
        if self.variant == "all-paths":
            log_c[size > 1] = -math.inf
        fragments = self.likelihood.fragments
        if fragments.rate == 0:
            return log_c
        return np.logaddexp(log_c, fragments.log_intensity(size, clusters.excess_delay, self.variant))
