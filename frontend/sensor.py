"""The sensor as the filter sees it: a step's clusters as arrays, the measurement rows they give
a landmark position (first path and diffuse distances), and the detection probability.

The rows are computed for a flat batch of T *pairs* (a landmark Gaussian, a vehicle state, a
cluster): the filter gates first and then updates only the pairs that can associate, and a
newborn is a pair of a particle and a cluster.  Rows are linearised at a point x_lin and
expressed as residuals at the prior mean μ (ẽ = y - g(x_lin) + G (x_lin - μ)), so one function
serves the EKF, the iterated updates and the birth conditioning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.frontend.gaussian import RowSums, row_sums, update
from slam5g.frontend.linalg import spd_cholesky_inverse, spd_inverse, spd_inverse_logdet
from slam5g.frontend.parallel import map_slices
from slam5g.frontend.rows import RowTable
from slam5g.model.channel import channel
from slam5g.model.environment import scatterer_visible, surface_plane, surface_visible
from slam5g.model.geometry import inner, norm, total, wrap_channel
from slam5g.model.inverse import scatter_position
from slam5g.model.likelihood import Variant

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: The first path's components a cluster's rows use: all five, or the AOD alone (the rows a
#: newborn's Gaussian is conditioned on); slices, so that the rows are views of one layout
#: whatever the batch (numpy's matrix product takes another path for another layout).
FIRST_PATH_ROWS = slice(0, 5)
AOD_ROWS = slice(3, 5)

#: Particles per block when the scatter points of a step are computed (bounds the temporaries).
SCATTER_BLOCK = 256


@dataclass(frozen=True, eq=False)
class StepClusters:
    """The J clusters of one step, as arrays.

    Attributes
    ----------
    first : (J, 5) first paths z0.
    size : (J,) cluster sizes |Z|.
    diffuse : (P, 5) every diffuse path (l >= 1) of the step, grouped by cluster.
    start : (J,) index in ``diffuse`` of each cluster's first diffuse path.
    """

    first: Array
    size: Index
    diffuse: Array
    start: Index

    @classmethod
    def from_paths(cls, clusters: Sequence[ArrayLike]) -> StepClusters:
        paths = [np.asarray(c, dtype=float).reshape(-1, 5) for c in clusters]
        if any(len(p) == 0 for p in paths):
            raise ValueError("StepClusters: a cluster has no path")
        first = np.array([p[0] for p in paths]).reshape(-1, 5)
        size = np.array([len(p) for p in paths], dtype=np.int64)
        diffuse = np.vstack([p[1:] for p in paths]).reshape(-1, 5) if paths else np.empty((0, 5))
        start = (
            np.concatenate([[0], np.cumsum(size - 1)[:-1]]).astype(np.int64)
            if paths
            else np.empty(0, np.int64)
        )
        return cls(first, size, diffuse, start)

    @property
    def count(self) -> int:
        return len(self.first)

    @property
    def excess_delay(self) -> Array:
        """(J,) Σ_{l≥1} (τ^l − τ^0) per cluster [m], the later paths' delays after the first."""
        owner = np.repeat(np.arange(self.count), self.size - 1)
        excess = self.diffuse[:, 0] - self.first[owner, 0]
        return np.bincount(owner, weights=excess, minlength=self.count)

    def scatter_points(self, states: Array, bs: Array, threads: int = 1) -> Array:
        """The scatter point x̂(z^l, s) of every diffuse path of the step at every state (N, 7)
        -> (N, P, 3) (:func:`slam5g.model.inverse.scatter_position`), in blocks of
        :data:`SCATTER_BLOCK` states shared by ``threads`` threads.

        x̂ depends on the path and the vehicle state only, so one particle's landmarks, types,
        linearisations and newborns share it (:meth:`pairs` hands it to :func:`cluster_sums`).
        """
        out = np.empty((len(states), len(self.diffuse), 3))

        def fill(part: slice) -> None:
            for start in range(part.start, part.stop, SCATTER_BLOCK):
                stop = min(start + SCATTER_BLOCK, part.stop)
                out[start:stop] = scatter_position(self.diffuse[None], states[start:stop, None, :], bs)

        map_slices(fill, len(states), threads)
        return out

    def pairs(
        self,
        cluster: Index,
        particle: Index | None = None,
        scatter: Array | None = None,
        diffuse: NDArray[np.bool_] | bool = True,
    ) -> PairPaths:
        """The paths of pairs whose clusters are ``cluster`` (T,); with the scatter points of
        the step (:meth:`scatter_points`) and each pair's particle (T,), also those of its
        diffuse paths.  ``diffuse`` (T,) or one for all: the pairs whose diffuse paths are
        listed (the others' rows need none: a type without diffuse paths, the specular
        variant)."""
        cluster = np.asarray(cluster, dtype=np.int64)
        counts = np.where(diffuse, self.size[cluster] - 1, 0)
        pair = np.repeat(np.arange(len(cluster)), counts)
        within = np.arange(len(pair)) - np.repeat(np.cumsum(counts) - counts, counts)
        path = self.start[cluster][pair] + within
        points = None if scatter is None or particle is None else scatter[np.asarray(particle)[pair], path]
        return PairPaths(self.first[cluster], self.size[cluster], self.diffuse[path], pair, points)


@dataclass(frozen=True, eq=False)
class PairPaths:
    """The paths of T pairs: first paths (T, 5), sizes (T,), and the diffuse paths (Q, 5) with the
    pair each belongs to (Q,), grouped by pair; optionally their scatter points x̂ (Q, 3) at the
    pairs' states (computed by :func:`cluster_sums` when absent)."""

    first: Array
    size: Index
    diffuse: Array
    pair: Index
    scatter: Array | None = None

    def __len__(self) -> int:
        return len(self.first)

    def copies(self, diffuse: NDArray[np.bool_]) -> PairPaths:
        """``len(diffuse)`` copies of these T pairs one after another (pair c T + i of the result
        is pair i of copy c), copy c with the pairs' diffuse paths where ``diffuse[c]``."""
        count, t = len(diffuse), len(self)
        kept = np.flatnonzero(diffuse).tolist()
        if count == 1 and kept:
            return self
        return PairPaths(
            np.concatenate([self.first] * count),
            np.concatenate([self.size] * count),
            np.concatenate([self.diffuse[:0]] + [self.diffuse] * len(kept)),
            np.concatenate([self.pair[:0]] + [self.pair + c * t for c in kept]),
            None if self.scatter is None else np.concatenate([self.scatter[:0]] + [self.scatter] * len(kept)),
        )


def segment_sum(values: Array, pair: Index, n: int) -> Array:
    """Sum ``values`` (Q, ...) over runs of equal, non-decreasing ``pair`` into (n, ...)."""
    out = np.zeros((n, *values.shape[1:]))
    if len(pair):
        starts = np.flatnonzero(np.concatenate(([True], pair[1:] != pair[:-1])))
        out[pair[starts]] = np.add.reduceat(values, starts, axis=0)
    return out


@dataclass(frozen=True)
class ClusterSums:
    """Information sums of the first-path rows and of the diffuse rows, per pair."""

    first: RowSums
    diffuse: RowSums | None

    @property
    def total(self) -> RowSums:
        return self.first if self.diffuse is None else self.first + self.diffuse


def cluster_sums(
    kind: str,
    rows: RowTable,
    variant: Variant,
    prior_mean: Array,
    x_lin: Array,
    state: Array,
    paths: PairPaths,
    bs: Array,
    first_rows: slice = FIRST_PATH_ROWS,
    lin_cov: Array | None = None,
    linearised: tuple[Array, Array] | None = None,
) -> ClusterSums:
    """Rows of each pair's cluster for a landmark of the pair's type, linearised at ``x_lin``.

    First path: ẽ = wrap(z0 - β_m - h(x_lin, s)) + H (x_lin - μ), variances σ_m² (the components
    ``first_rows`` only).  All-paths variant and a type with diffuse paths: one row per diffuse
    path (paper eq. ``likelihoodfunction_final``), linearised

    - analytically at x_lin (``lin_cov`` None): ẽ = μ_d - d̂(x_lin) + G (x_lin - μ), variance σ_d²;
    - by statistical linear regression over N(x_lin, lin_cov) (sigma points x_lin ± √3 L e_i):
      d̂(x) ≈ ḡ + G (x - x_lin) + ε with G = Cov(d̂, x) lin_cov⁻¹, ε of variance
      Ω = Var(d̂) - G lin_cov Gᵀ; ẽ = μ_d - ḡ + G (x_lin - μ), variance σ_d² + Ω.

    d̂ is far from linear in the VA where the scatter points lie far from x_e (the tilt of the
    plane moves them), and the regression keeps the update honest there.

    Parameters
    ----------
    kind : a type whose measurement function every pair's type shares (surfaces, or SP).
    rows : (T,) each pair's row of the likelihood table (:meth:`RowTable.take`).
    prior_mean, x_lin : (T, 3) the prior mean and the linearisation point of each pair [m].
    state : (T, 7) the vehicle state of each pair.
    paths : the pairs' clusters.
    lin_cov : (T, 3, 3) covariance of the regression density, or None for the analytic rows.
    linearised : h(x_lin, s) (T, 5) and ∂h/∂x (T, 5, 3) when the caller has them (the gate's).

    Returns
    -------
    Sums with batch shape (T,); the diffuse sums are zero for pairs of a type without diffuse
    paths.
    """
    h, dh = channel(kind, x_lin, state, bs, wrt_state=False)[:2] if linearised is None else linearised
    e = wrap_channel(paths.first - rows.bias - h) + (dh @ (x_lin - prior_mean)[..., None])[..., 0]
    first = row_sums(e[:, first_rows], dh[:, first_rows, :], rows.std[:, first_rows] ** 2)
    if variant == "specular":
        return ClusterSums(first, None)
    return ClusterSums(first, diffuse_sums(rows, prior_mean, x_lin, state, paths, bs, lin_cov))


def diffuse_sums(
    rows: RowTable,
    prior_mean: Array,
    x_lin: Array,
    state: Array,
    paths: PairPaths,
    bs: Array,
    lin_cov: Array | None = None,
) -> RowSums | None:
    """The d̂ rows of :func:`cluster_sums` alone: zero for the pairs of a type without diffuse
    paths, None when no pair has diffuse rows."""
    used = rows.multipath[paths.pair]
    if not used.any():
        return None
    pairs = np.flatnonzero(rows.multipath)  # the pairs whose rows are computed, and their paths'
    local = np.cumsum(rows.multipath) - 1  # index among them
    q = paths.pair[used]
    x_q = x_lin[q]
    points = (
        scatter_position(paths.diffuse[used], state[q], bs) if paths.scatter is None else paths.scatter[used]
    )
    if lin_cov is None:
        d, g = surface_distance(points, x_q, bs)
        var = rows.diffuse_std[q] ** 2
    else:
        d, g, omega = _regression(points, local[q], x_lin[pairs], lin_cov[pairs], bs)
        var = rows.diffuse_std[q] ** 2 + omega
    e_d = rows.diffuse_mean[q] - d + inner(g, x_q - prior_mean[q])
    w = g / var[:, None]
    # the four sums of every pair in one pass: columns info (9), vector (3), quadratic, log_var
    terms = np.concatenate(
        [
            (w[:, :, None] * g[:, None, :]).reshape(-1, 9),
            w * e_d[:, None],
            (e_d**2 / var)[:, None],
            np.log(var)[:, None],
        ],
        axis=1,
    )
    sums = segment_sum(terms, q, len(paths))
    return RowSums(
        info=sums[:, :9].reshape(-1, 3, 3),
        vector=sums[:, 9:12],
        quadratic=sums[:, 12],
        log_var=sums[:, 13],
        rows=np.where(rows.multipath, paths.size - 1, 0).astype(float),
    )


def surface_distance(scatter: Array, va: Array, bs: Array) -> tuple[Array, Array]:
    """d̂ = nᵀ(x̂ - x_e) of scatter points x̂ (..., 3) from the surfaces of VAs (..., 3), and
    ∂d̂/∂v (..., 3): :func:`slam5g.model.inverse.diffuse_distance` given x̂ (the same
    expressions), for callers that share x̂ across VAs."""
    x_e, n = surface_plane(va, bs)
    offset = scatter - x_e
    d = inner(n, offset)
    length = norm(va - np.asarray(bs, dtype=float))
    return d, (offset - d[..., None] * n) / length[..., None] - 0.5 * n


def _regression(
    scatter: Array, pair: Index, mean: Array, cov: Array, bs: Array
) -> tuple[Array, Array, Array]:
    """Statistical linear regression of d̂(z^l, s, x) over x ~ N(mean, cov) of each pair (T, 3)
    and (T, 3, 3), per diffuse path with scatter point x̂ (Q, 3) of pair ``pair`` (Q,).

    Returns the mean ḡ (Q,), the regression Jacobian G (Q, 3) and the residual variance Ω (Q,),
    from the six symmetric sigma points mean ± √3 L e_i (L Lᵀ = cov).  The sigma points, their
    planes and cov⁻¹ are the pair's, computed once for all its paths.
    """
    jittered = cov + 1e-12 * np.eye(3)
    chol, inverse = spd_cholesky_inverse(jittered)
    offsets = np.sqrt(3.0) * np.concatenate([chol, -chol], axis=-1)  # (T, 3, 6)
    x_e, n = surface_plane(np.swapaxes(mean[..., :, None] + offsets, -1, -2), bs)  # (T, 6, 3)
    d = inner(n[pair], scatter[..., None, :] - x_e[pair])
    mean_d = total(d) / d.shape[-1]  # np.mean's sum and division, term by term
    dev = d - mean_d[..., None]
    cross = (offsets[pair] @ dev[..., None])[..., 0] / 6.0
    g = (inverse[pair] @ cross[..., None])[..., 0]
    omega = np.maximum(inner(dev, dev) / dev.shape[-1] - inner(g, cross), 0.0)
    return mean_d, g, omega


@dataclass(frozen=True, eq=False)
class Conditioned:
    """Gaussians conditioned on clusters: posterior (T, 3) and (T, 3, 3) and the log marginal
    likelihood of the rows used (T,)."""

    mean: Array
    cov: Array
    log_marginal: Array


def condition(
    kind: str,
    rows: RowTable,
    variant: Variant,
    mean: Array,
    cov: Array,
    state: Array,
    paths: PairPaths,
    bs: Array,
    *,
    iterations: int = 1,
    linearisation: str = "slr",
    first_rows: slice = FIRST_PATH_ROWS,
    at_prior: tuple[Array, Array] | None = None,
) -> Conditioned:
    """Condition N(mean, cov) (T, 3) on each pair's cluster rows (:func:`cluster_sums`; ``kind``
    and the pairs' ``rows`` as there).

    The first pass linearises about the prior; each further pass about the latest posterior
    (iterated EKF, or iterated posterior linearisation with ``linearisation = "slr"``), always
    updating the prior.  The marginal likelihood is that of the last linearisation.
    ``at_prior``: h and ∂h/∂x at the prior mean, when the caller has them (:class:`Gate`).
    """
    prior_info, prior_logdet = spd_inverse_logdet(cov)
    x_lin, lin_cov = mean, (cov if linearisation == "slr" else None)
    post_cov, log_marginal = cov, np.zeros(len(mean))
    for i in range(iterations):
        linearised = at_prior if i == 0 else None
        sums = cluster_sums(
            kind, rows, variant, mean, x_lin, state, paths, bs, first_rows, lin_cov, linearised
        )
        x_lin, post_cov, log_marginal = update(mean, cov, sums.total, prior_info, prior_logdet)
        if lin_cov is not None:
            lin_cov = post_cov
    return Conditioned(x_lin, post_cov, log_marginal)


@dataclass(frozen=True, eq=False)
class Gate:
    """The first-path gate of S landmark Gaussians against J clusters: the Mahalanobis
    distances (S, J), and h (S, 5) and ∂h/∂x (S, 5, 3) at the means, which the update of a gated
    pair linearises about first (:func:`condition`'s ``at_prior``)."""

    distance: Array
    h: Array
    dh: Array


#: The TOA pre-gate of :func:`gated_distances` is this much wider than the gate, so that rounding
#: cannot drop a pair whose distance is the TOA's alone and on the gate: the rounding of eᵀS⁻¹e
#: grows with cond(S) (2.8e-7 relative for a 5 x 5 with cond 2.5e10).
TOA_MARGIN = 1.0 + 1e-6


def gated_distances(
    first: Array, h: Array, innovation: Array, gate: float, bias: Array | None = None
) -> Array:
    """Mahalanobis distances eᵀ S⁻¹ e (S, J), e = wrap(z0_j - β_s - h_s), of first paths (J, 5)
    against predictions h (S, 5) with innovation covariances S (S, 5, 5) and, when given, the
    bias β (S, 5) of each prediction's row; inf for the pairs whose TOA alone is beyond ``gate``.

    The TOA's term bounds the distance, e_τ² / S_ττ ≤ eᵀ S⁻¹ e (the Mahalanobis distance of a
    marginal), so the pairs it rules out are beyond the gate and no pair within it is lost
    (:data:`TOA_MARGIN`); the full distance is computed for the others alone (a landmark lies
    within the TOA gate of about one of the step's clusters)."""
    toa = first[None, :, 0] if bias is None else first[None, :, 0] - bias[:, None, 0]
    e_tau = toa - h[:, None, 0]
    s, j = np.nonzero(e_tau**2 <= (TOA_MARGIN * gate) * innovation[:, None, 0, 0])
    out = np.full((len(h), len(first)), np.inf)
    if s.size:
        e = wrap_channel((first[j] if bias is None else first[j] - bias[s]) - h[s])
        out[s, j] = inner((e[:, None, :] @ spd_inverse(innovation[s]))[:, 0], e)
    return out


def first_path_gate(
    kind: str,
    rows: RowTable,
    mean: Array,
    cov: Array,
    state: Array,
    clusters: StepClusters,
    bs: Array,
    gate: float,
) -> Gate:
    """First-path Mahalanobis distance (S, J) of every landmark Gaussian (S), each with its
    type's row ``rows`` (S,), and cluster (J): eᵀ (H P Hᵀ + R)⁻¹ e with
    e = wrap(z0 - β - h(μ, s)), H linearised at the mean; inf where the TOA alone is beyond
    ``gate`` (:func:`gated_distances`).  ``kind`` as in :func:`cluster_sums`."""
    h, dh, _ = channel(kind, mean, state, bs, wrt_state=False)
    innovation = dh @ cov @ np.swapaxes(dh, -1, -2)
    diagonal = np.arange(5)
    innovation[:, diagonal, diagonal] += rows.std**2
    return Gate(gated_distances(clusters.first, h, innovation, gate, rows.bias), h, dh)


def detection_probability(
    kind: str, landmark: Array, state: Array, bs: Array, p_d: float, visibility_radius: float | None
) -> Array:
    """p_D(x_LM, s): ``p_d`` where the landmark is visible, 0 elsewhere (docs/conventions.md §Visibility).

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
