"""Rao-Blackwellised particle SLAM (paper §III.B "Vehicle prediction/update", docs/particles.md §Step).

Particles carry the estimated part [x, y, heading, B] of the vehicle state (height, speed and
turn rate are known inputs); each particle carries its own PMBM map, all held by one
:class:`~slam5g.frontend.pmbm.PmbmFilter` whose updates are batched over the particles.  A step:

1. prediction N(m, C): the prior at step 1, v(s) with Q afterwards (eq. ``dynamicmodel``);
2. a draw from the proposal q (informed by default, :mod:`slam5g.frontend.proposal`; or the bootstrap
   q = N(m, C)), with the importance correction log N(s; m, C) - log q(s);
3. the map prediction and update at the drawn states, giving log Σ_h l^{n,h} per particle;
4. log-domain weights ω ∝ ω Σ_h l^{n,h} N(s; m, C) / q(s), normalised;
5. the weighted-mean estimate (circular mean for the heading) and the weighted covariance;
6. systematic resampling when the effective sample size falls below ``ess_threshold`` N, with
   optional roughening; or, as in the authors' code, every particle redrawn around the weighted
   mean each step (``resampling = "redraw"``; each particle keeps its map).

Each particle's ancestral trajectory is kept through resampling (the smoother needs it).

:meth:`ParticleSlam.step` runs 1–5 and returns the step's estimate; the resampling it decides
(6) is applied at the start of the next step, or when :meth:`ParticleSlam.trajectory` is read,
so that until then the step's weights, its best pair and its hypotheses
(:meth:`ParticleSlam.hypotheses`) can be read.  The random draws happen in the same order as
with an immediate resampling.  docs/particles.md §Stepping has the maths.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.hypotheses import BEST, Hypothesis, Selection, best_pair, from_filter, select
from slam5g.frontend.logsum import logsumexp
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.pmbm import Landmark, PmbmFilter
from slam5g.frontend.proposal import MappedLandmarks, informed_proposal, log_gaussian, sample_gaussian
from slam5g.frontend.sensor import StepClusters
from slam5g.model.estimator import EstimatorConfig
from slam5g.model.geometry import wrap
from slam5g.model.vehicle import ESTIMATED, estimated_part, transition, with_estimated

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: Variance added to exactly-known components of a prediction so that it can be sampled.
MIN_VARIANCE = 1e-18


@dataclass(frozen=True)
class ParticleParams:
    """Particle-filter parameters (docs/particles.md §Proposal, §Resampling; docs/parameters.md §Defaults).

    Attributes
    ----------
    particles : N.
    proposal : "informed" (FastSLAM-2.0 style, the default) or "bootstrap".
    resampling : "systematic" (when ESS < ess_threshold N) or "redraw" (the authors' redraw of
        every particle around the weighted mean each step).
    ess_threshold : resample when the effective sample size falls below this fraction of N.
    roughening : after resampling, jitter each component by N(0, (roughening σ_j N^(-1/4))²),
        σ_j the weighted standard deviation of component j (0: off).
    proposal_gate : first-path Mahalanobis gate (5 dof) of the paths the proposal uses; 50.7 is the
        1 - 1e-9 quantile, wide enough for the paper's prior offset of 3 sigma in every component.
    proposal_los_gate : the (wide) gate of the LOS path: a particle whose state and map drifted
        together must still see the BS; a clutter cluster of the paper scenario's box rarely
        falls this close to the LOS path (the volume of the gate against the box's).
    proposal_min_existence, proposal_min_type_weight : a landmark is used by the proposal when
        its existence and its dominant type weight reach these.
    proposal_iterations : Gauss-Newton linearisations of the proposal.
    threads : the batched maths of a step (proposal, map update) runs on slices of the
        particles in this many threads (docs/particles.md §Speed); the result does not depend
        on it.  1 by default: on the shared two-core machine two threads showed no consistent
        gain over one (docs/particles.md §Speed), and sweeps run one trial per core.
    islands : W: the particles form W independent sub-filters on their own seed streams, pooled
        by their evidence (:mod:`slam5g.frontend.islands`, docs/particles.md §Islands), which can
        run in W processes (:func:`slam5g.backend.filtering.filter_slam`).  1 (the default):
        one filter, the estimates of the code before islands bit for bit.
    """

    particles: int = 2000
    proposal: str = "informed"
    resampling: str = "systematic"
    ess_threshold: float = 0.5
    roughening: float = 0.0
    proposal_gate: float = 50.7
    proposal_los_gate: float = 1e4
    proposal_min_existence: float = 0.99
    proposal_min_type_weight: float = 0.99
    proposal_iterations: int = 2
    threads: int = 1
    islands: int = 1

    def __post_init__(self) -> None:
        if self.particles < 1:
            raise ValueError(f"ParticleParams: particles is {self.particles}, expected >= 1")
        if not 1 <= self.islands <= self.particles:
            raise ValueError(
                f"ParticleParams: islands is {self.islands}, expected 1 <= islands <= particles "
                f"({self.particles})"
            )
        if self.threads < 1:
            raise ValueError(f"ParticleParams: threads is {self.threads}, expected >= 1")
        if self.proposal not in ("informed", "bootstrap"):
            raise ValueError(f"ParticleParams: proposal {self.proposal!r}, expected informed or bootstrap")
        if self.resampling not in ("systematic", "redraw"):
            raise ValueError(f"ParticleParams: resampling {self.resampling!r}, expected systematic or redraw")


@dataclass(frozen=True, eq=False)
class SlamStep:
    """What step k produced, read before its resampling.

    Attributes
    ----------
    mean : (7,) weighted-mean state; cov : (4, 4) weighted covariance of [x, y, heading, B].
    map : the map of the best global hypothesis of the heaviest particle.
    best : the heaviest (particle, global hypothesis) pair as plain data.
    ess : effective sample size; resampled : whether the step resamples (applied at the start
        of the next step); degenerate : whether every particle's likelihood vanished (the
        weights were then reset); proposal_paths : mean number of paths the proposal used.
    log_evidence : log Ẑ_k = log Σ_n ω̄_n^{k-1} Σ_h l^{n,h} N(s_n; m_n, C_n) / q(s_n), the step's
        estimate of log p(Z_k | Z_{1:k-1}) (ω̄ the normalised weights after the last resampling;
        -inf when degenerate): what weighs an island (docs/particles.md §Islands).
    """

    k: int
    mean: Array
    cov: Array
    map: tuple[Landmark, ...]
    best: Hypothesis
    ess: float
    resampled: bool
    degenerate: bool
    proposal_paths: float
    log_evidence: float = -math.inf


def log_total(log_weights: Array) -> float:
    """log Σ_n exp(log_weights_n), NaNs counting as -inf; -inf when no weight is finite."""
    log_w = np.where(np.isnan(log_weights), -np.inf, log_weights)
    return float(logsumexp(log_w)) if np.any(np.isfinite(log_w)) else -math.inf


def normalise_log_weights(log_weights: Array) -> tuple[Array, bool]:
    """Normalised log weights (log-sum-exp 0) and whether they were degenerate.

    NaNs count as -inf; when every weight is -inf (every particle's likelihood vanished) the
    weights are reset to uniform and ``True`` is returned, so that nothing downstream sees NaN.
    """
    total = log_total(log_weights)
    if total == -math.inf:
        return np.full(len(log_weights), -math.log(len(log_weights))), True
    return np.where(np.isnan(log_weights), -np.inf, log_weights) - total, False


def systematic_resample(weights: Array, rng: np.random.Generator) -> Index:
    """Systematic resampling: indices i with u_j = (U + j) / N, U ~ U[0, 1), in the CDF of the weights."""
    n = len(weights)
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0
    return np.searchsorted(cdf, (rng.random() + np.arange(n)) / n, side="right").clip(0, n - 1)


def weighted_estimate(states: Array, weights: Array) -> tuple[Array, Array]:
    """Weighted mean state (7,) (circular mean of the heading, unwrapped next to the heaviest
    particle) and the weighted covariance (4, 4) of [x, y, heading, B] (heading deviations
    wrapped)."""
    est = estimated_part(states)
    reference = est[np.argmax(weights), 2]
    dev_heading = wrap(est[:, 2] - reference)
    circular = math.atan2(float(weights @ np.sin(dev_heading)), float(weights @ np.cos(dev_heading)))
    mean_est = weights @ est
    mean_est[2] = reference + circular
    dev = est - mean_est
    dev[:, 2] = wrap(est[:, 2] - mean_est[2])
    cov = np.einsum("n,ni,nj->ij", weights, dev, dev)
    mean = states[np.argmax(weights)].copy()
    mean[ESTIMATED] = mean_est
    return mean, 0.5 * (cov + cov.T)


class ParticleSlam:
    """The Rao-Blackwellised particle SLAM filter.

    Parameters
    ----------
    pmbm : map-filter parameters.
    particles : particle-filter parameters.
    prior_state : (7,) prior mean of the state of step 1 (known inputs included).
    prior_std : (4,) prior standard deviations of [x, y, heading, B].
    process_noise_std : (4,) Q.
    dt : time step [s].
    rng : the run's random generator.
    """

    def __init__(
        self,
        pmbm: PmbmParams,
        particles: ParticleParams,
        prior_state: Array,
        prior_std: Array,
        process_noise_std: Array,
        dt: float,
        rng: np.random.Generator,
    ) -> None:
        self.params = particles
        self.map = PmbmFilter(pmbm, particles.particles, particles.threads)
        self.prior_state = np.asarray(prior_state, dtype=float)
        self.prior_cov = np.diag(np.asarray(prior_std, dtype=float) ** 2)
        self.process_cov = np.diag(np.asarray(process_noise_std, dtype=float) ** 2)
        self.dt = dt
        self.rng = rng
        n = particles.particles
        self.states: Array | None = None
        self.log_weights = np.full(n, -math.log(n))
        self.paths: list[Array] = []  # per step the (N, 7) states of the current particles' ancestors
        self._pending: Array | None = None  # the covariance to resample with, decided by the last step
        self._mean = self.prior_state  # the last step's weighted mean (the redraw's centre)
        self._stale = False  # whether the last step's resampling was applied by trajectory()

    @classmethod
    def from_config(
        cls, config: EstimatorConfig, pmbm: PmbmParams, particles: ParticleParams, rng: np.random.Generator
    ) -> ParticleSlam:
        """The filter of an estimator configuration: its prior, process noise and time step."""
        return cls(
            pmbm,
            particles,
            config.prior_state,
            np.asarray(config.prior_std),
            np.asarray(config.process_noise_std),
            config.dt,
            rng,
        )

    @property
    def weights(self) -> Array:
        return np.exp(self.log_weights)

    def _mapped(self) -> MappedLandmarks:
        p = self.params
        particle, rows = self.map.best_rows()
        b = self.map.bernoullis
        w = b.type_weights[rows]
        kind = np.argmax(w, axis=1)
        keep = (b.existence[rows] >= p.proposal_min_existence) & (w.max(axis=1) >= p.proposal_min_type_weight)
        rows, kind = rows[keep], kind[keep]
        return MappedLandmarks(particle[keep], kind, b.mean[rows, kind], b.cov[rows, kind])

    def step(self, k: int, clusters: StepClusters) -> SlamStep:
        """Process the clusters of step k and return its estimate.

        The previous step's resampling is applied first; then the prediction, the proposal, the
        map update and the weights.  The estimate and everything that depends on the weights
        (the heaviest particle's map, the best pair, :meth:`hypotheses`) are of this step's
        posterior, before its own resampling, which waits for the next step.
        """
        self._apply_resampling()
        self._stale = False
        n = self.params.particles
        if self.states is None:
            template = np.tile(self.prior_state, (n, 1))
            cov = self.prior_cov
        else:
            template, _ = transition(self.states, self.dt)
            cov = self.process_cov
        predicted = estimated_part(template)
        deterministic = not np.any(np.diag(cov) > 0)
        cov = np.broadcast_to(cov + MIN_VARIANCE * np.diag(np.diag(cov) == 0), (n, 4, 4))
        used = np.zeros(n)
        if deterministic:
            drawn, correction = predicted, np.zeros(n)
        else:
            mean, q_cov = predicted, cov
            if self.params.proposal == "informed":
                mean, q_cov, used = informed_proposal(
                    self.map.params,
                    k,
                    predicted,
                    cov,
                    template,
                    clusters,
                    self._mapped(),
                    self.params.proposal_gate,
                    self.params.proposal_los_gate,
                    self.params.proposal_iterations,
                    spread=weighted_estimate(template, self.weights)[1],
                    threads=self.params.threads,
                )
            drawn = sample_gaussian(self.rng, mean, q_cov)
            correction = log_gaussian(drawn, predicted, cov) - log_gaussian(drawn, mean, q_cov)
        states = with_estimated(template, drawn)
        self.map.predict()
        log_likelihood = self.map.update(k, clusters, states)
        unnormalised = self.log_weights + log_likelihood + correction
        self.log_weights, degenerate = normalise_log_weights(unnormalised)
        log_evidence = log_total(unnormalised)
        if degenerate:
            warnings.warn(
                f"step {k}: every particle's likelihood vanished; weights reset to uniform",
                RuntimeWarning,
                stacklevel=2,
            )
        self.states = states
        self.paths.append(states)
        weights = self.weights
        mean_state, est_cov = weighted_estimate(states, weights)
        ess = float(1.0 / np.sum(weights**2))
        heaviest = int(np.argmax(self.log_weights))
        weight, particle, hypothesis = best_pair(self)
        resample = self.params.resampling == "redraw" or ess < self.params.ess_threshold * n
        self._pending = est_cov if resample else None
        self._mean = mean_state
        return SlamStep(
            k,
            mean_state,
            est_cov,
            tuple(self.map.landmarks(heaviest)),
            from_filter(self, particle, hypothesis, weight),
            ess,
            resample,
            degenerate,
            float(np.mean(used)),
            log_evidence,
        )

    def hypotheses(self, selection: Selection = BEST) -> list[Hypothesis]:
        """The (particle, global hypothesis) pairs of the last step that ``selection`` asks for,
        heaviest first, as plain data (:func:`slam5g.frontend.hypotheses.select`).  Read them
        before the next :meth:`step` or :meth:`trajectory`."""
        if self.states is None:
            raise RuntimeError("ParticleSlam.hypotheses: no step has been processed yet")
        if self._stale:
            raise RuntimeError(
                "ParticleSlam.hypotheses: the last step was resampled by trajectory(); read the "
                "hypotheses before it"
            )
        return select(self, selection)

    def _apply_resampling(self) -> None:
        """The resampling the last step decided, if any."""
        if self._pending is None:
            return
        est_cov, self._pending = self._pending, None
        self._stale = True  # the weights and maps are no longer the last step's posterior
        if self.params.resampling == "redraw":
            self._redraw(self._mean, est_cov)
        else:
            self._resample(est_cov)

    def _resample(self, est_cov: Array) -> None:
        if self.states is None:
            raise RuntimeError("ParticleSlam: resampling before the first step")
        n = self.params.particles
        idx = systematic_resample(self.weights, self.rng)
        self.map.select(idx)
        self.states = self.states[idx]
        if self.params.roughening > 0:
            std = self.params.roughening * np.sqrt(np.diag(est_cov)) * n ** (-1 / 4)
            est = estimated_part(self.states) + self.rng.normal(0.0, std, (n, 4))
            self.states = with_estimated(self.states, est)
        self.paths = [p[idx] for p in self.paths]
        self.paths[-1] = self.states
        self.log_weights = np.full(n, -math.log(n))

    def _redraw(self, mean_state: Array, est_cov: Array) -> None:
        """The authors' scheme: every particle redrawn from N(weighted mean, weighted covariance)."""
        n = self.params.particles
        cov = est_cov + MIN_VARIANCE * np.eye(4)
        est = sample_gaussian(
            self.rng, np.broadcast_to(mean_state[ESTIMATED], (n, 4)), np.broadcast_to(cov, (n, 4, 4))
        )
        self.states = with_estimated(mean_state, est)
        self.paths[-1] = self.states
        self.log_weights = np.full(n, -math.log(n))

    def trajectory(self) -> tuple[Array, Array]:
        """The weighted ancestral trajectories of the particles after the last step's
        resampling (applied here): mean (K, 7) and covariance (K, 4, 4) per step (the filter's
        ``final`` estimate, docs/files.md §Result)."""
        self._apply_resampling()
        weights = self.weights
        out = [weighted_estimate(states, weights) for states in self.paths]
        return np.array([m for m, _ in out]), np.array([c for _, c in out])
