"""The island particle filter: W independent sub-filters pooled by their evidence
(docs/particles.md §Islands).

Vergé, Dubarry, Del Moral & Moulines, "On parallel implementation of sequential Monte Carlo
methods: the island particle model", Stat. Comput. 25 (2015) 243–260.  The N particles are cut
into W islands of N_i particles; each island is a complete :class:`~slam5g.frontend.particles.ParticleSlam`
on its own seed stream, resampling within itself only (their "no interaction" model), so the
islands share no data while they run and can run in separate processes.  Island i carries the
weight

    Λ_i^k ∝ (N_i / N) Π_{t <= k} Ẑ_i^t,        Ẑ_i^t = Σ_n ω̄_{i,n}^{t-1} g_{i,n}^t

(Ẑ_i^t the island's estimate of p(Z_t | Z_{1:t-1}), :attr:`SlamStep.log_evidence`), and the
pooled particle system {(s_{i,n}, Λ_i ω_{i,n})} is an estimate of the posterior like one
filter's: the step's estimate is its weighted mean and covariance, its best pair the heaviest
(island, particle, global hypothesis), the smoother's hypotheses the heaviest distinct pairs of
all islands.  With one island every function here returns that island's own result.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.hypotheses import Hypothesis, Selection
from slam5g.frontend.logsum import logsumexp
from slam5g.frontend.particles import SlamStep, normalise_log_weights, weighted_estimate

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class IslandRun:
    """One island's whole run as plain data (it pickles: islands run in worker processes).

    Attributes
    ----------
    steps : the island's :class:`SlamStep` per step.
    states : per step the (N_i, 7) particle states; log_weights : per step their normalised log
        weights (both before the step's resampling).
    hypotheses : every distinct (particle, global hypothesis) pair of the last step that the
        selection's ``every_particle`` admits, heaviest first (``Selection(None, every_particle)``).
    paths : (K, N_i, 7) the ancestral trajectories after the last resampling;
        final_log_weights : (N_i,) their log weights; trajectory (K, 7), trajectory_cov
        (K, 4, 4): the island's own weighted mean and covariance of them
        (:meth:`~slam5g.frontend.particles.ParticleSlam.trajectory`).
    seconds : per step the island's wall time [s]; cpu_seconds : the CPU time of the whole
        island run in its process [s].
    """

    steps: tuple[SlamStep, ...]
    states: tuple[Array, ...]
    log_weights: tuple[Array, ...]
    hypotheses: tuple[Hypothesis, ...]
    paths: Array
    final_log_weights: Array
    trajectory: Array
    trajectory_cov: Array
    seconds: tuple[float, ...]
    cpu_seconds: float

    @property
    def particles(self) -> int:
        return len(self.final_log_weights)


def island_sizes(particles: int, islands: int) -> list[int]:
    """N cut into W islands of ⌊N/W⌋ or ⌈N/W⌉ particles (the larger first)."""
    if not 1 <= islands <= particles:
        raise ValueError(f"island_sizes: {islands} islands of {particles} particles, expected 1 <= W <= N")
    return [len(part) for part in np.array_split(np.arange(particles), islands)]


def island_log_weights(runs: list[IslandRun]) -> Array:
    """(K, W) normalised log island weights log Λ_i^k after each step (module docstring);
    when every island's evidence vanishes at a step the weights restart uniform, as a filter's
    particle weights do (:func:`~slam5g.frontend.particles.normalise_log_weights`)."""
    sizes = np.array([r.particles for r in runs], dtype=float)
    log_w = np.log(sizes / sizes.sum())
    out = []
    for k in range(len(runs[0].steps)):
        log_w, _ = normalise_log_weights(log_w + np.array([r.steps[k].log_evidence for r in runs]))
        out.append(log_w)
    return np.array(out)


def pooled_step(runs: list[IslandRun], k: int, island_log_w: Array, previous_log_w: Array) -> SlamStep:
    """Step k (0-based) of the pooled particle system: the weighted estimate and ESS of all
    particles under the weights Λ_i ω_{i,n}, the map of the heaviest particle, the heaviest
    pair (its log weight log Λ_i + its island's), the combined evidence
    log Σ_i Λ_i^{k-1} Ẑ_i^k; resampled when any island resamples, degenerate when all are."""
    steps = [r.steps[k] for r in runs]
    log_w = np.concatenate([lam + r.log_weights[k] for lam, r in zip(island_log_w, runs, strict=True)])
    weights = np.exp(log_w)
    mean, cov = weighted_estimate(np.concatenate([r.states[k] for r in runs]), weights)
    heaviest = int(
        np.argmax([lam + r.log_weights[k].max() for lam, r in zip(island_log_w, runs, strict=True)])
    )
    best = int(np.argmax(island_log_w + [s.best.log_weight for s in steps]))
    sizes = np.array([r.particles for r in runs])
    return SlamStep(
        steps[0].k,
        mean,
        cov,
        steps[heaviest].map,
        replace(steps[best].best, log_weight=float(island_log_w[best] + steps[best].best.log_weight)),
        float(1.0 / np.sum(weights**2)),
        any(s.resampled for s in steps),
        all(s.degenerate for s in steps),
        float(sizes @ [s.proposal_paths for s in steps] / sizes.sum()),
        float(logsumexp(previous_log_w + [s.log_evidence for s in steps])),
    )


def pooled_hypotheses(runs: list[IslandRun], island_log_w: Array, selection: Selection) -> list[Hypothesis]:
    """The ``selection`` of all islands' pairs: each island's distinct hypotheses with its log
    weight log Λ_i added, those with the same associations (:meth:`Hypothesis.structure`) merged
    (the heaviest represents them; ``copies`` and ``log_mass`` summed), heaviest first."""
    ranked = sorted(
        (
            replace(
                h,
                log_weight=h.log_weight + lam,
                log_mass=_log_mass(h) + lam,
            )
            for lam, r in zip(island_log_w, runs, strict=True)
            for h in r.hypotheses
        ),
        key=lambda h: -h.log_weight,
    )
    groups: dict[frozenset, list[Hypothesis]] = {}
    for h in ranked:
        groups.setdefault(h.structure(), []).append(h)
    merged = [
        replace(g[0], copies=sum(h.copies for h in g), log_mass=float(logsumexp([_log_mass(h) for h in g])))
        for g in groups.values()
    ]
    return merged[: selection.top]


def _log_mass(h: Hypothesis) -> float:
    return h.log_weight if h.log_mass is None else h.log_mass


def pooled_trajectory(runs: list[IslandRun], island_log_w: Array) -> tuple[Array, Array]:
    """The weighted ancestral trajectories of all final particles (their log weight log Λ_i^K +
    the island's): mean (K, 7) and covariance (K, 4, 4) per step."""
    weights = np.exp(
        np.concatenate([lam + r.final_log_weights for lam, r in zip(island_log_w, runs, strict=True)])
    )
    paths = np.concatenate([r.paths for r in runs], axis=1)
    out = [weighted_estimate(states, weights) for states in paths]
    return np.array([m for m, _ in out]), np.array([c for _, c in out])


def pooled(
    runs: list[IslandRun], selection: Selection
) -> tuple[list[SlamStep], list[Hypothesis], Array, Array]:
    """The pooled run: its steps, the selected hypotheses of the last step, and the final
    trajectory's mean and covariance."""
    island_log_w = island_log_weights(runs)
    start = np.log(np.array([r.particles for r in runs], dtype=float) / sum(r.particles for r in runs))
    previous = np.vstack([start, island_log_w[:-1]])
    steps = [pooled_step(runs, k, island_log_w[k], previous[k]) for k in range(len(island_log_w))]
    trajectory, trajectory_cov = pooled_trajectory(runs, island_log_w[-1])
    return steps, pooled_hypotheses(runs, island_log_w[-1], selection), trajectory, trajectory_cov
