"""Proposals for the vehicle particles (docs/particles.md §Proposal).

The LOS path is far more informative (3 mm, 1e-4 rad) than the process noise (0.2 m), so a
bootstrap proposal N(v(s), Q) leaves a handful of particles inside the likelihood.  The informed
proposal is, per particle, the linearised Gaussian posterior of [x, y, heading, B] given its
prediction N(m, C) and the paths it can already explain with confidence — the LOS path and the
first paths of its confidently mapped landmarks, each found by nearest-neighbour gating on the
first path — as in FastSLAM 2.0 (Montemerlo et al. 2003).  A particle drawn from it,
s ~ q = N(μ, P), gets the importance-weight correction log N(s; m, C) - log q(s), so that
w ∝ w_prev p(Z | s) p(s | s_prev) / q(s) stays exact whatever the proposal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.linalg import spd_cholesky, spd_inverse
from slam5g.frontend.parallel import map_slices
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.rows import geometry_groups
from slam5g.frontend.sensor import StepClusters, gated_distances
from slam5g.model.channel import channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.vehicle import with_estimated

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class MappedLandmarks:
    """Confidently mapped landmarks of each particle's best hypothesis (one row per landmark).

    Attributes
    ----------
    particle : (L,) owner; kind : (L,) index into the filter's types; mean : (L, 3); cov : (L, 3, 3)
    """

    particle: Index
    kind: Index
    mean: Array
    cov: Array

    def of(self, part: slice) -> MappedLandmarks:
        """The landmarks of the particles ``part`` (a slice of them), numbered from its start."""
        keep = (self.particle >= part.start) & (self.particle < part.stop)
        return MappedLandmarks(
            self.particle[keep] - part.start, self.kind[keep], self.mean[keep], self.cov[keep]
        )


def log_gaussian(x: Array, mean: Array, cov: Array) -> Array:
    """log N(x; mean, cov) over the last axis (batched)."""
    d = x - mean
    chol = spd_cholesky(cov)
    z = np.linalg.solve(chol, d[..., None])[..., 0]
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * (np.sum(z**2, axis=-1) + logdet + d.shape[-1] * math.log(2.0 * math.pi))


def sample_gaussian(rng: np.random.Generator, mean: Array, cov: Array) -> Array:
    """One draw from each N(mean_n, cov_n) (batched)."""
    chol = spd_cholesky(cov)
    return mean + (chol @ rng.standard_normal(mean.shape)[..., None])[..., 0]


def gaussian_posterior(
    prior_mean: Array, prior_cov: Array, residual: Array, jacobian: Array, noise: Array, owner: Index
) -> tuple[Array, Array]:
    """Posterior of N(prior_mean, prior_cov) (N, 4) given measurement blocks owned by particles.

    Block r (owner[r]) has residual e_r (R, 5) at the prior mean, Jacobian H_r (R, 5, 4) and noise
    covariance N_r (R, 5, 5): Λ = C⁻¹ + Σ_r H_rᵀ N_r⁻¹ H_r, μ = m + Λ⁻¹ Σ_r H_rᵀ N_r⁻¹ e_r.
    """
    n = len(prior_mean)
    w = np.swapaxes(jacobian, -1, -2) @ spd_inverse(noise)  # (R, 4, 5)
    info = spd_inverse(prior_cov) + _accumulate(w @ jacobian, owner, n)
    vector = _accumulate((w @ residual[..., None])[..., 0], owner, n)
    cov = spd_inverse(info)
    return prior_mean + (cov @ vector[..., None])[..., 0], cov


def _accumulate(values: Array, owner: Index, n: int) -> Array:
    """Σ of the rows of ``values`` (R, ...) by owner (R,) into (n, ...), each sum in row order."""
    width = math.prod(values.shape[1:])
    index = (owner[:, None] * width + np.arange(width)).ravel()
    return np.bincount(index, values.reshape(-1), minlength=n * width).reshape(n, *values.shape[1:])


def informed_proposal(
    params: PmbmParams,
    k: int,
    predicted: Array,
    predicted_cov: Array,
    template: Array,
    clusters: StepClusters,
    mapped: MappedLandmarks,
    gate: float,
    los_gate: float,
    iterations: int = 2,
    spread: Array | None = None,
    threads: int = 1,
) -> tuple[Array, Array, Index]:
    """The informed proposal N(μ_n, P_n) of every particle, built in two stages.

    1. The LOS path: the first path of the cluster nearest to the predicted LOS path within
       ``los_gate``, among the clusters of a size the BS row allows (one path, or any with a BS
       row of several paths, docs/likelihood.md §A BS cluster of several paths; wide: a
       particle whose map and state drifted together must still see the BS).
    2. The first paths of the confidently mapped landmarks, gated within ``gate`` against the
       stage-1 posterior, so that a landmark mapped from a wrong state cannot pull the particle
       away from the LOS.

    The posterior of the prediction given the paths of both stages is then linearised
    ``iterations`` times (Gauss-Newton).

    Parameters
    ----------
    predicted : (N, 4) predicted mean m of [x, y, heading, B]; predicted_cov : (N, 4, 4) C.
    template : (N, 7) states supplying the known inputs (z, speed, turn rate).
    clusters : the step's clusters; mapped : the particles' confident landmarks.
    gate, los_gate : first-path Mahalanobis gates (5 degrees of freedom).
    spread : (4, 4) covariance of the predictions across the particles, added to C for the LOS
        association only: Q is the noise of one step, and a cloud that drifted as a whole (say
        after a step without LOS) is farther from the LOS than Q says.
    threads : the particles are cut into this many slices, each in its own thread
        (:mod:`slam5g.frontend.parallel`; each particle's proposal is its own, so the result
        does not depend on it).

    Returns
    -------
    mean (N, 4), cov (N, 4, 4), and the number of paths used per particle (N,).
    """
    los_sizes = np.isfinite(params.likelihood["BS"].log_size(clusters.size))  # the LOS candidates
    no_los = MappedLandmarks(
        np.empty(0, np.int64), np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3, 3))
    )

    def one(part: slice) -> tuple[Array, Array, Index]:
        """The proposal of the particles ``part``."""
        m, c, known = predicted[part], predicted_cov[part], template[part]
        n = len(m)
        los = no_los
        if params.bs_detection_probability(k) > 0:
            los = MappedLandmarks(
                np.arange(n), np.full(n, -1), np.broadcast_to(params.bs, (n, 3)), np.zeros((n, 3, 3))
            )
        gate_cov = c if spread is None else c + spread
        stage1 = _associate(params, los, m, gate_cov, known, clusters, los_gate, los_sizes)
        mean1, cov1 = _posterior(params, stage1, m, c, known, iterations)
        stage2 = _associate(
            params, mapped.of(part), mean1, cov1, known, clusters, gate, np.ones(clusters.count, bool), stage1
        )
        chosen = _Chosen.concatenate(stage1, stage2)
        mean, cov = _posterior(params, chosen, m, c, known, iterations)
        return mean, cov, np.bincount(chosen.owner, minlength=n)

    mean, cov, used = zip(*map_slices(one, len(predicted), threads), strict=True)
    return np.concatenate(mean), np.concatenate(cov), np.concatenate(used)


@dataclass(frozen=True, eq=False)
class _Chosen:
    """Sources paired with clusters: owner particle, source type (-1: BS), landmark mean and
    covariance, and the cluster's first path."""

    owner: Index
    kind: Index
    mean: Array
    cov: Array
    cluster: Index
    z: Array

    @staticmethod
    def concatenate(a: _Chosen, b: _Chosen) -> _Chosen:
        return _Chosen(
            *(
                np.concatenate([getattr(a, f), getattr(b, f)])
                for f in ("owner", "kind", "mean", "cov", "cluster", "z")
            )
        )


def _associate(
    params: PmbmParams,
    sources: MappedLandmarks,
    mean: Array,
    cov: Array,
    template: Array,
    clusters: StepClusters,
    gate: float,
    allowed: NDArray[np.bool_],
    taken: _Chosen | None = None,
) -> _Chosen:
    """Nearest-neighbour pairs of sources and clusters under ``gate`` against N(mean, cov) of the
    sources' particles; each source and cluster used once per particle (clusters in ``taken``
    excluded), only clusters in ``allowed``."""
    owner, kind = sources.particle, sources.kind
    if len(owner) == 0 or clusters.count == 0:
        return _Chosen(owner[:0], kind[:0], sources.mean[:0], sources.cov[:0], owner[:0], np.empty((0, 5)))
    h, dh_lm, dh_s, std = _first_paths(params, kind, sources.mean, with_estimated(template, mean)[owner])
    s_cov = _sandwich(dh_s, cov[owner]) + _sandwich(dh_lm, sources.cov) + _diag(std**2)
    d2 = gated_distances(clusters.first, h, s_cov, gate)
    d2[:, ~allowed] = np.inf
    if taken is not None and len(taken.owner):
        d2[
            np.isin(
                owner[:, None] * clusters.count + np.arange(clusters.count)[None, :],
                taken.owner * clusters.count + taken.cluster,
            )
        ] = np.inf
    rows, cols = _greedy(owner, d2, gate)
    return _Chosen(owner[rows], kind[rows], sources.mean[rows], sources.cov[rows], cols, clusters.first[cols])


def _posterior(
    params: PmbmParams,
    chosen: _Chosen,
    predicted: Array,
    predicted_cov: Array,
    template: Array,
    iterations: int,
) -> tuple[Array, Array]:
    """Gauss-Newton posterior of the prediction given the chosen first paths."""
    if len(chosen.owner) == 0:
        return predicted, predicted_cov
    mean, cov = predicted, predicted_cov
    for _ in range(iterations):
        h, dh_lm, dh_s, std = _first_paths(
            params, chosen.kind, chosen.mean, with_estimated(template, mean)[chosen.owner]
        )
        noise = _sandwich(dh_lm, chosen.cov) + _diag(std**2)
        # linearised about the latest mean, expressed at the prediction
        residual = wrap_channel(chosen.z - h) + (dh_s @ (mean - predicted)[chosen.owner][..., None])[..., 0]
        mean, cov = gaussian_posterior(predicted, predicted_cov, residual, dh_s, noise, chosen.owner)
    return mean, cov


def _sandwich(jacobian: Array, cov: Array) -> Array:
    """J P Jᵀ over the last two axes."""
    return jacobian @ cov @ np.swapaxes(jacobian, -1, -2)


def _diag(v: Array) -> Array:
    out = np.zeros((*v.shape, v.shape[-1]))
    idx = np.arange(v.shape[-1])
    out[..., idx, idx] = v
    return out


def _first_paths(params: PmbmParams, kind: Index, landmark: Array, state: Array):
    """Predicted first path (bias added), its Jacobians and noise std of every source row."""
    r = len(kind)
    h = np.empty((r, 5))
    dh_lm = np.empty((r, 5, 3))
    dh_s = np.empty((r, 5, 4))
    bs_row = params.likelihood["BS"]
    # each row's type's bias and std: the BS's (kind -1), then the filter's types
    bias = np.vstack([bs_row.bias, params.rows.bias])[kind + 1]
    std = np.vstack([bs_row.std, params.rows.std])[kind + 1]
    for name, group in [("BS", np.array([-1])), *geometry_groups(params.types)]:
        sel = np.flatnonzero(np.isin(kind, group))
        if sel.size == 0:
            continue
        z, d_lm, d_s = channel(name, landmark[sel], state[sel], params.bs)
        h[sel], dh_lm[sel], dh_s[sel] = z + bias[sel], d_lm, d_s
    return h, dh_lm, dh_s, std


def _greedy(owner: Index, d2: Array, gate: float) -> tuple[Index, Index]:
    """Per particle, pair sources and clusters by increasing Mahalanobis distance under the gate,
    each source and each cluster at most once.

    The greedy pass over the pairs in that order accepts exactly the pairs that, in rounds, come
    first among the remaining pairs of both their source and their (particle, cluster), the pairs
    in conflict with them being dropped after each round; so the rounds run as array operations
    (a round or two in practice) and the result is listed in the order of the greedy pass.
    """
    rows, cols = np.nonzero(d2 <= gate)
    if rows.size == 0:
        return rows, cols
    order = np.lexsort((d2[rows, cols], owner[rows]))
    rows, cols = rows[order], cols[order]
    cluster = owner[rows] * d2.shape[1] + cols
    accepted = np.zeros(len(rows), bool)
    remaining = np.arange(len(rows))
    while remaining.size:
        _, first_row = np.unique(rows[remaining], return_index=True)
        _, first_cluster = np.unique(cluster[remaining], return_index=True)
        won = remaining[np.intersect1d(first_row, first_cluster, assume_unique=True)]
        accepted[won] = True
        conflict = np.isin(rows[remaining], rows[won]) | np.isin(cluster[remaining], cluster[won])
        remaining = remaining[~conflict]
    return rows[accepted], cols[accepted]
