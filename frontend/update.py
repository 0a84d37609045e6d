"""The map-update cases of paper §III.B for Bernoullis with type mixtures, batched over every
Bernoulli of every particle and every cluster of the step.

A Bernoulli has existence r, type weights w_m and Gaussians N(μ_m, P_m).  With p_D,m the
detection probability of type m's mean and ℓ_m(Z) the (linearised) marginal likelihood of the
cluster under type m,

- misdetection (case c): l = 1 - r q with q = Σ_m w_m p_D,m; r' = r (1 - q) / (1 - r q);
  w'_m ∝ w_m (1 - p_D,m); the Gaussians are unchanged.  Where p_D = 0 nothing changes.
- detection by Z (case d): l = r ρ(Z) with ρ(Z) = Σ_m w_m p_D,m ℓ_m(Z); r' = 1;
  w'_m ∝ w_m p_D,m ℓ_m(Z); each Gaussian gets the update of its type.

ℓ_m(Z) = p(|Z| | m) N(z0 and d̂ rows) in the all-paths variant and N(z0 rows) in the specular
one.  The landmark update (docs/pmbm.md §Updates) linearises the first path analytically and the d̂ rows either
analytically (``linearisation = "ekf"``) or by statistical linear regression over the prior
(``"slr"``, the default: see :func:`slam5g.frontend.sensor.cluster_sums`); with ``iterations`` > 1 both
are redone about the latest posterior (iterated EKF, or iterated posterior linearisation).
Pairs whose first-path Mahalanobis distance exceeds the gate get ρ = 0 and are not updated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.logsum import logsumexp
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.rows import geometry_groups
from slam5g.frontend.sensor import StepClusters, condition, detection_probability, first_path_gate
from slam5g.model.channel import los_path
from slam5g.model.geometry import inner, total

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Misdetections:
    """Misdetection updates of S Bernoullis: log l (S,), existence (S,), type weights (S, M)."""

    log_weight: Array
    existence: Array
    type_weights: Array


@dataclass(frozen=True, eq=False)
class Detections:
    """Detection updates of S Bernoullis by J clusters.

    Only the U gated (Bernoulli, cluster, type) triples are updated; the Gaussians of the
    others stay the prior's, so they are stored once (:meth:`gaussians` assembles them).

    Attributes
    ----------
    log_weight : (S, J) log l = log r + log ρ(Z); -inf where the pair is gated out or impossible.
    type_weights : (S, J, M)
    prior_mean : (S, M, 3); prior_cov : (S, M, 3, 3)
    updated : (S, J, M) index of each triple's posterior in ``mean`` and ``cov`` (-1: the prior).
    mean : (U, 3); cov : (U, 3, 3) the posteriors of the updated triples.
    """

    log_weight: Array
    type_weights: Array
    prior_mean: Array
    prior_cov: Array
    updated: NDArray[np.int64]
    mean: Array
    cov: Array

    @staticmethod
    def concatenate(parts: list[Detections]) -> Detections:
        """The detections of consecutive slices of the Bernoullis as one (their posteriors
        renumbered into one list)."""
        if len(parts) == 1:
            return parts[0]
        offsets = np.cumsum([0] + [len(d.mean) for d in parts[:-1]]).tolist()
        return Detections(
            np.concatenate([d.log_weight for d in parts]),
            np.concatenate([d.type_weights for d in parts]),
            np.concatenate([d.prior_mean for d in parts]),
            np.concatenate([d.prior_cov for d in parts]),
            np.concatenate(
                [np.where(d.updated >= 0, d.updated + o, -1) for d, o in zip(parts, offsets, strict=True)]
            ),
            np.concatenate([d.mean for d in parts]),
            np.concatenate([d.cov for d in parts]),
        )

    def gaussians(self, bernoulli: Index, cluster: Index) -> tuple[Array, Array]:
        """The Gaussians (T, M, 3) and (T, M, 3, 3) of Bernoullis (T,) detected by clusters (T,)."""
        mean, cov = self.prior_mean[bernoulli], self.prior_cov[bernoulli]
        index = self.updated[bernoulli, cluster]
        t, m = np.nonzero(index >= 0)
        mean[t, m], cov[t, m] = self.mean[index[t, m]], self.cov[index[t, m]]
        return mean, cov


def detection_probabilities(params: PmbmParams, mean: Array, states: Array) -> Array:
    """p_D,m of every Bernoulli's type means (S, M, 3) at its particle's state (S, 7) -> (S, M)."""
    out = np.empty(mean.shape[:2])
    for kind, group in geometry_groups(params.types):
        out[:, group] = detection_probability(
            kind,
            mean[:, group],
            states[:, None],
            params.bs,
            params.detection_probability,
            params.visibility_radius,
        )
    return out


def misdetect(existence: Array, type_weights: Array, p_d: Array) -> Misdetections:
    """Case c) for existences (S,), type weights (S, M) and detection probabilities (S, M)."""
    q = inner(type_weights, p_d)
    miss = 1.0 - existence * q
    # a Bernoulli that cannot be missed (r = q = 1) has l = 0: its r' is irrelevant, 0 avoids 0/0
    r = np.where(miss > 0, existence * (1.0 - q) / np.where(miss > 0, miss, 1.0), 0.0)
    w = type_weights * (1.0 - p_d)
    weight = total(w)[..., None]
    w = np.where(weight > 0, w / np.where(weight > 0, weight, 1.0), type_weights)
    with np.errstate(divide="ignore"):
        return Misdetections(np.log(miss), r, w)


def detect(
    params: PmbmParams,
    existence: Array,
    type_weights: Array,
    mean: Array,
    cov: Array,
    states: Array,
    p_d: Array,
    clusters: StepClusters,
    particle: Index | None = None,
    scatter: Array | None = None,
) -> Detections:
    """Case d) for every Bernoulli (S) and cluster (J).

    Only the (Bernoulli, cluster, type) triples that pass the first-path gate, with a type weight
    above ``params.min_type_weight`` and a non-zero p_D, are updated; the others get ρ_m = 0 (and,
    where they are not updated, the prior Gaussian).

    Parameters
    ----------
    existence : (S,); type_weights : (S, M); mean : (S, M, 3); cov : (S, M, 3, 3)
    states : (S, 7) the state of each Bernoulli's particle.
    p_d : (S, M) detection probabilities of the type means.
    particle, scatter : each Bernoulli's particle (S,) and the step's scatter points at the
        particles' states (N, P, 3) (:meth:`StepClusters.scatter_points`), computed here when absent.
    """
    s, j, m = len(existence), clusters.count, len(params.types)
    log_terms = np.full((s, j, m), -math.inf)
    updated = np.full((s, j, m), -1, np.int64)
    means, covs = [np.empty((0, 3))], [np.empty((0, 3, 3))]
    count = 0
    with np.errstate(divide="ignore"):
        log_prior = np.log(type_weights * p_d) + np.log(existence)[:, None]
    live = (type_weights > params.min_type_weight) & (p_d > 0)
    for kind, group in geometry_groups(params.types) if j else ():
        # the live (Bernoulli, type) pairs of the group's types, type by type
        live_t, live_s = np.nonzero(live[:, group].T)
        if live_s.size == 0:
            continue
        types = group[live_t]
        rows = params.rows.take(types)
        prior_mean, prior_cov = mean[live_s, types], cov[live_s, types]
        gate = first_path_gate(
            kind,
            rows,
            prior_mean,
            prior_cov,
            states[live_s],
            clusters,
            params.bs,
            params.gate,
        )
        i, c = np.nonzero(gate.distance <= params.gate)
        if i.size == 0:
            continue
        b, t = live_s[i], types[i]
        pair_rows = rows.take(i)
        post = condition(
            kind,
            pair_rows,
            params.variant,
            prior_mean[i],
            prior_cov[i],
            states[b],
            clusters.pairs(
                c, None if particle is None else particle[b], scatter, pair_rows.reads_diffuse(params.variant)
            ),
            params.bs,
            iterations=params.iterations,
            linearisation=params.linearisation,
            at_prior=(gate.h[i], gate.dh[i]),
        )
        updated[b, c, t] = count + np.arange(len(b))
        count += len(b)
        means.append(post.mean)
        covs.append(post.cov)
        log_l = post.log_marginal + (
            pair_rows.log_size(clusters.size[c]) if params.variant == "all-paths" else 0.0
        )
        log_terms[b, c, t] = log_prior[b, t] + log_l
    log_weight = logsumexp(log_terms, axis=-1)
    with np.errstate(invalid="ignore"):
        w = np.exp(log_terms - log_weight[..., None])
    w = np.where(np.isfinite(log_weight)[..., None], w, type_weights[:, None, :])
    return Detections(log_weight, w, mean, cov, updated, np.concatenate(means), np.concatenate(covs))


def bs_detections(params: PmbmParams, k: int, clusters: StepClusters, states: Array) -> tuple[Array, float]:
    """The known BS: log l of its detection by each cluster (N, J) and of its misdetection.

    l = p_D N(z0; h_BS(s), R_BS) [p(|Z| | BS) Π_{l≥1} Exp(τ^l − τ^0; μ_e) in the all-paths
    variant, the product for a BS row of several paths]; 1 - p_D when missed.
    """
    p_d = params.bs_detection_probability(k)
    row = params.likelihood["BS"]
    h = los_path(states[:, None, :], params.bs)
    log_l = row.log_first_path(clusters.first, h)
    if params.variant == "all-paths":
        log_l = log_l + row.log_size(clusters.size)
        if row.excess_delay_mean is not None:
            log_l = log_l + row.log_later(clusters.excess_delay, clusters.size - 1)
    with np.errstate(divide="ignore"):
        log_miss = math.log1p(-p_d) if p_d < 1.0 else -math.inf
        return (log_l + math.log(p_d) if p_d > 0 else np.full_like(log_l, -math.inf)), log_miss
