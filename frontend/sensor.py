"""The sensor as the filter sees it: a step's clusters as arrays, the measurement rows they give
a landmark position (first path and diffuse distances), and the detection probability.

Rows are linearised at a point x_lin and expressed as residuals at the prior mean μ
(ẽ = y - g(x_lin) + G (x_lin - μ)), so one function serves the EKF (x_lin = μ), the iterated EKF
and the birth conditioning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontend.gaussian import RowSums, inverse, mahalanobis, row_sums, update
from model.channel import channel
from model.environment import scatterer_visible, surface_visible
from model.geometry import wrap_channel
from model.inverse import diffuse_distance
from model.likelihood import TypeLikelihood, Variant

Array = NDArray[np.float64]

FIRST_PATH_ROWS = np.arange(5)
AOD_ROWS = np.array([3, 4])


@dataclass(frozen=True, eq=False)
class StepClusters:
    """The J clusters of one step, as arrays.

    Attributes
    ----------
    first : (J, 5) first paths z0.
    size : (J,) cluster sizes |Z|.
    diffuse : (P, 5) every diffuse path (l >= 1) of the step.
    owner : (P,) the cluster of each diffuse path.
    membership : (P, J) one-hot owner matrix, for per-cluster sums.
    """

    first: Array
    size: NDArray[np.int64]
    diffuse: Array
    owner: NDArray[np.int64]
    membership: Array

    @classmethod
    def from_paths(cls, clusters: Sequence[ArrayLike]) -> StepClusters:
        paths = [np.asarray(c, dtype=float).reshape(-1, 5) for c in clusters]
        if any(len(p) == 0 for p in paths):
            raise ValueError("StepClusters: a cluster has no path")
        first = np.array([p[0] for p in paths]).reshape(-1, 5)
        size = np.array([len(p) for p in paths], dtype=np.int64)
        diffuse = np.vstack([p[1:] for p in paths]) if paths else np.empty((0, 5))
        owner = np.repeat(np.arange(len(paths)), size - 1)
        membership = np.zeros((len(owner), len(paths)))
        membership[np.arange(len(owner)), owner] = 1.0
        return cls(first, size, diffuse.reshape(-1, 5), owner, membership)

    @property
    def count(self) -> int:
        return len(self.first)


@dataclass(frozen=True)
class ClusterSums:
    """Information sums of the first-path rows and of the diffuse rows, per cluster."""

    first: RowSums
    diffuse: RowSums | None

    @property
    def total(self) -> RowSums:
        return self.first if self.diffuse is None else self.first + self.diffuse


def cluster_sums(
    kind: str,
    row: TypeLikelihood,
    variant: Variant,
    prior_mean: Array,
    x_lin: Array,
    state: Array,
    clusters: StepClusters,
    bs: Array,
    first_rows: NDArray[np.int64] = FIRST_PATH_ROWS,
    lin_cov: Array | None = None,
) -> ClusterSums:
    """Rows of every cluster for a landmark of type ``kind``, linearised at ``x_lin``.

    First path: ẽ = wrap(z0 - bias - h(x_lin, s)) + H (x_lin - μ), variances first_path_std²
    (the components ``first_rows`` only).  All-paths variant and a type with diffuse paths: one
    row per diffuse path (paper eq. ``likelihoodfunction_final``), linearised

    - analytically at x_lin (``lin_cov`` None): ẽ = μ_d - d̂(x_lin) + G (x_lin - μ), variance σ_d²;
    - by statistical linear regression over N(x_lin, lin_cov) (sigma points x_lin ± √3 L e_i):
      d̂(x) ≈ ḡ + G (x - x_lin) + ε with G = Cov(d̂, x) lin_cov⁻¹, ε of variance
      Ω = Var(d̂) - G lin_cov Gᵀ; ẽ = μ_d - ḡ + G (x_lin - μ), variance σ_d² + Ω.

    d̂ is far from linear in the VA where the scatter points lie far from x_e (the tilt of the
    plane moves them), and the regression keeps the update honest there.

    Parameters
    ----------
    prior_mean, x_lin : (..., J, 3) the prior mean and the linearisation point per cluster [m].
    state : (..., 1, 7) vehicle states, broadcast over the clusters.
    lin_cov : (..., J, 3, 3) covariance of the regression density, or None for the EKF rows.

    Returns
    -------
    Sums with batch shape (..., J).
    """
    h, dh, _ = channel(kind, x_lin, state, bs)
    offset = x_lin - prior_mean
    e = wrap_channel(clusters.first - row.bias - h) + np.einsum("...ri,...i->...r", dh, offset)
    first = row_sums(e[..., first_rows], dh[..., first_rows, :], row.std[first_rows] ** 2)
    if variant == "specular" or not row.multipath or clusters.diffuse.shape[0] == 0:
        return ClusterSums(first, None)
    assert row.diffuse_mean is not None and row.diffuse_std is not None
    owner = clusters.owner
    x_p = x_lin[..., owner, :]
    if lin_cov is None:
        d, _, _, g = diffuse_distance(clusters.diffuse, state, x_p, bs)
        var = np.full(d.shape, row.diffuse_std**2)
    else:
        d, g, omega = _regression(clusters.diffuse, state, x_p, lin_cov[..., owner, :, :], bs)
        var = row.diffuse_std**2 + omega
    e_d = row.diffuse_mean - d + np.sum(g * (x_p - prior_mean[..., owner, :]), axis=-1)
    m = clusters.membership
    w = g / var[..., None]
    diffuse = RowSums(
        info=np.einsum("...pi,...pk,pj->...jik", w, g, m),
        vector=np.einsum("...pi,...p,pj->...ji", w, e_d, m),
        quadratic=np.einsum("...p,pj->...j", e_d**2 / var, m),
        log_var=np.einsum("...p,pj->...j", np.log(var), m),
        rows=np.broadcast_to((clusters.size - 1).astype(float), e.shape[:-1]),
    )
    return ClusterSums(first, diffuse)


def _regression(paths: Array, state: Array, mean: Array, cov: Array, bs: Array) -> tuple[Array, Array, Array]:
    """Statistical linear regression of d̂(z^l, s, x) over x ~ N(mean, cov), per diffuse path.

    Returns the mean ḡ (..., P), the regression Jacobian G (..., P, 3) and the residual variance Ω
    (..., P), from the six symmetric sigma points mean ± √3 L e_i (L L^T = cov).
    """
    chol = np.linalg.cholesky(cov + 1e-12 * np.eye(3))
    offsets = np.sqrt(3.0) * np.concatenate([chol, -chol], axis=-1)  # (..., P, 3, 6)
    points = mean[..., :, None] + offsets  # (..., P, 3, 6)
    d, *_ = diffuse_distance(paths[..., None, :], state[..., None, :], np.swapaxes(points, -1, -2), bs)
    mean_d = d.mean(axis=-1)
    dev = d - mean_d[..., None]
    cross = np.einsum("...is,...s->...i", offsets, dev) / 6.0
    g = np.linalg.solve(cov + 1e-12 * np.eye(3), cross[..., None])[..., 0]
    omega = np.maximum(np.mean(dev**2, axis=-1) - np.einsum("...i,...i->...", g, cross), 0.0)
    return mean_d, g, omega


@dataclass(frozen=True, eq=False)
class Conditioned:
    """A Gaussian conditioned on clusters: posterior (..., J, 3) and (..., J, 3, 3), the log
    marginal likelihood of the rows used (..., J) and the first-path Mahalanobis distance about
    the prior (..., J), for gating."""

    mean: Array
    cov: Array
    log_marginal: Array
    first_mahalanobis: Array


def condition(
    kind: str,
    row: TypeLikelihood,
    variant: Variant,
    mean: Array,
    cov: Array,
    state: Array,
    clusters: StepClusters,
    bs: Array,
    *,
    iterations: int = 1,
    linearisation: str = "slr",
    first_rows: NDArray[np.int64] = FIRST_PATH_ROWS,
) -> Conditioned:
    """Condition N(mean, cov) (..., J, 3) on each cluster's rows (:func:`cluster_sums`).

    The first pass linearises about the prior; each further pass about the latest posterior
    (iterated EKF, or iterated posterior linearisation with ``linearisation = "slr"``), always
    updating the prior.  The marginal likelihood is that of the last linearisation.
    """
    prior_info = inverse(cov)
    x_lin, lin_cov = mean, (cov if linearisation == "slr" else None)
    for it in range(iterations):
        sums = cluster_sums(kind, row, variant, mean, x_lin, state, clusters, bs, first_rows, lin_cov)
        if it == 0:
            gate = mahalanobis(cov, sums.first, prior_info)
        x_lin, post_cov, log_marginal = update(mean, cov, sums.total, prior_info)
        if lin_cov is not None:
            lin_cov = post_cov
    return Conditioned(x_lin, post_cov, log_marginal, gate)


def detection_probability(
    kind: str, landmark: Array, state: Array, bs: Array, p_d: float, visibility_radius: float | None
) -> Array:
    """p_D(x_LM, s): ``p_d`` where the landmark is visible, 0 elsewhere (SPEC §3).

    A surface (SM/MR/VR, landmark = VA) is visible while the vehicle is on the BS side of it; a
    point scatterer (SP) within ``visibility_radius`` of the vehicle.
    """
    position = state[..., 0:3]
    if kind == "SP":
        if visibility_radius is None:
            raise ValueError("detection_probability: point scatterers need a visibility radius")
        visible = scatterer_visible(landmark, position, visibility_radius)
    else:
        visible = surface_visible(landmark, position, bs)
    return np.where(visible, p_d, 0.0)
