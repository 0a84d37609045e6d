"""Measurement-driven birth (docs/pmbm.md §Birth): every cluster offers a new-landmark hypothesis.

For cluster Z and vehicle state s, type m gets the Gaussian N(μ_b,m, P_b,m): μ_b,m is the VA seen
by the first path with the type's TOA bias (:func:`slam5g.model.inverse.virtual_anchor_from_path`; the
scatter point x̂ for SP), P_b,m the unscented propagation of the type's first-path noise through
that inverse (the TOA and AOA for a VA, all five parameters for x̂).  The inverse ignores the AOD
and the diffuse paths, so the Gaussian is then conditioned on them (the AOD rows and, all-paths,
every d̂ row, linearised at μ_b,m) — the posterior under a flat prior on the position.

.. math::
    \\rho_U(Z) = p_D\\, w_B \\sum_m \\pi_m\\, v_m\\, p(|Z| \\mid m) \\prod_{l \\ge 1}
                 p(\\hat d^l(z^l, s, \\mu_{b,m}) \\mid m)

(all-paths; p_D w_B Σ_m π_m v_m in the specular variant), with π_m zero for a type whose VA
lies within ``min_bs_distance`` of the BS.  v_m is the probability that the landmark is visible:
for a surface, that its path is longer than the LOS under the type's TOA noise
(:func:`log_visibility`); for SP, 0 or 1 at x̂.  The newborn's
existence is r = ρ_U / (c(Z) + ρ_U), its hypothesis weight c(Z) + ρ_U, its type weights
∝ π_m v_m p(|Z| | m) Π p(d̂ | m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import log_ndtr, ndtr

from slam5g.frontend.logsum import logsumexp
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.rows import RowTable, geometry_groups
from slam5g.frontend.sensor import (
    AOD_ROWS,
    PairPaths,
    StepClusters,
    condition,
    detection_probability,
    diffuse_sums,
)
from slam5g.model.geometry import norm
from slam5g.model.inverse import scatter_position, virtual_anchor

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Newborns:
    """The new-landmark hypothesis of every (particle, cluster), batch shape (N, J).

    The Gaussians are computed only for the newborns that some global hypothesis keeps
    (:func:`newborn_gaussians`); the weights need the VA inverse alone.

    Attributes
    ----------
    log_weight : (N, J) log(c(Z) + ρ_U(Z)), the weight of the new-landmark hypothesis.
    existence : (N, J) r = ρ_U / (c + ρ_U).
    type_weights : (N, J, M)
    """

    log_weight: Array
    existence: Array
    type_weights: Array

    @staticmethod
    def concatenate(parts: list[Newborns]) -> Newborns:
        """The newborns of consecutive slices of the particles as one."""
        if len(parts) == 1:
            return parts[0]
        return Newborns(
            np.concatenate([b.log_weight for b in parts]),
            np.concatenate([b.existence for b in parts]),
            np.concatenate([b.type_weights for b in parts]),
        )


def _inverse(kind: str, z: Array, state: Array, bs: Array) -> Array:
    if kind == "SP":
        return scatter_position(z, state, bs)
    return virtual_anchor(z, state)


def log_visibility(
    params: PmbmParams, kind: str, rows: RowTable, first: Array, state: Array, mean: Array
) -> Array:
    """log v_m of newborns with first paths ``first`` (T, 5) at states (T, 7), each of the type
    whose row is in ``rows`` (T,) and whose geometry is ``kind``'s; ``mean`` (T, 3) the inverse
    of the first path.

    A surface at VA v is visible from p when ‖p − v‖ > ‖p − x_BS‖ (docs/conventions.md
    §Visibility: the vehicle on the BS side of the bisector plane), and the VA of a first path
    is at ‖p − v‖ = r = τ⁰ − B − β_τ,m.  Evaluated at μ_b that is a hard cut on the measured
    TOA, which the model does not have: under z⁰ = h + β + N(0, σ²) the true path length is
    N(r, σ_τ,m²), so

    .. math:: v_m = \\Phi\\big((r - \\lVert p - x_{BS} \\rVert) / \\sigma_{\\tau,m}\\big)

    (exactly 1 in double precision once r exceeds the LOS by 8.3 σ_τ, and > 0 however far
    below it).  A point scatterer's v_m is
    that of x̂: 1 within ``visibility_radius`` of p, else 0.
    """
    if kind == "SP":
        p_d = detection_probability(
            kind, mean, state, params.bs, params.detection_probability, params.visibility_radius
        )
        with np.errstate(divide="ignore"):
            return np.log(p_d / params.detection_probability)
    r = first[:, 0] - rows.bias[:, 0] - state[:, 6]
    los = norm(state[:, 0:3] - params.bs)
    x = (r - los) / rows.std[:, 0]
    # log Φ: exactly 0 where Φ rounds to 1 (x > 8.3), and finite far below the LOS (log_ndtr)
    return np.where(x > 0.0, np.log(ndtr(np.maximum(x, 0.0))), log_ndtr(np.minimum(x, 0.0)))


@dataclass(frozen=True, eq=False)
class BirthTerms:
    """The factors of the type terms of ρ_U for T (particle, cluster, type) triples, each (T,)
    in the log domain (-inf: the factor is 0): the VA at least ``min_bs_distance`` from the BS,
    the visibility v_m, p(|Z| | m) and the d̂ product (both 0 in the specular variant)."""

    away: Array
    visibility: Array
    size: Array
    diffuse: Array

    def total(self, log_prior: Array) -> Array:
        """log π_m (T,) + the factors, summed in the order of the module docstring's product."""
        return log_prior + self.away + self.visibility + self.size + self.diffuse


def birth_terms(
    params: PmbmParams, kind: str, rows: RowTable, paths: PairPaths, pair_state: Array
) -> BirthTerms:
    """The factors of the type terms of ρ_U (module docstring) for the triples ``paths`` at
    their states (T, 7), each of the type whose row is in ``rows`` (T,) and whose geometry is
    ``kind``'s; the d̂ terms point-evaluated at μ_b (docs/pmbm.md §Birth)."""
    bs = params.bs
    mean = _inverse(kind, paths.first - rows.bias, pair_state, bs)
    away = np.where(norm(mean - bs) >= params.birth.min_bs_distance, 0.0, -math.inf)
    zero = np.zeros(len(paths))
    size, diffuse = zero, zero
    if params.variant == "all-paths":
        size = rows.log_size(paths.size)
        dif = diffuse_sums(rows, mean, mean, pair_state, paths, bs)
        if dif is not None:  # a type with diffuse paths, and some cluster has them
            diffuse = -0.5 * (dif.quadratic + dif.log_var + dif.rows * math.log(2 * math.pi))
    return BirthTerms(away, log_visibility(params, kind, rows, paths.first, pair_state, mean), size, diffuse)


def birth_gaussian(kind: str, first: Array, std: Array, state: Array, bs: Array) -> tuple[Array, Array]:
    """μ_b and P_b of first paths ``first`` (T, 5) (bias removed) with stds ``std`` (T, 5) at
    states (T, 7).

    Symmetric sigma points z0 ± sqrt(d) σ_i e_i over the d parameters the inverse uses; the
    covariance is taken about the inverse of z0 itself, which is the mean.
    """
    used = np.arange(5) if kind == "SP" else np.arange(3)
    d = used.size
    mean = _inverse(kind, first, state, bs)
    offsets = np.zeros((len(first), 2 * d, 5))
    offsets[:, np.arange(d), used] = math.sqrt(d) * std[:, used]
    offsets[:, d + np.arange(d), used] = -math.sqrt(d) * std[:, used]
    sigma = first[:, None, :] + offsets  # (T, 2d, 5)
    points = _inverse(kind, sigma, state[:, None, :], bs)  # (T, 2d, 3)
    dev = points - mean[:, None, :]
    cov = np.einsum("tsi,tsk->tik", dev, dev) / (2 * d)
    return mean, cov


def _by_type(
    params: PmbmParams, clusters: StepClusters, cluster: Index, particle: Index | None, scatter: Array | None
):
    """Each geometry group's triples (pair, type) of the pairs of clusters ``cluster`` (T,) and
    particles ``particle`` (T,), type-major: the group's channel type, its type indices (G,),
    the triples' rows (G T,) and their paths (the pairs' paths gathered once, and copied for
    each type whose rows read them)."""
    t_count = len(cluster)
    reads = params.rows.reads_diffuse(params.variant)
    pairs = clusters.pairs(cluster, particle, scatter, bool(reads.any()))
    for kind, group in geometry_groups(params.types):
        yield kind, group, params.rows.take(np.repeat(group, t_count)), pairs.copies(reads[group])


def _copies(a: NDArray, count: int) -> NDArray:
    """``count`` copies of ``a`` along its first axis, one after another (``np.tile`` of the
    first axis, without its fixed cost)."""
    return a if count == 1 else np.concatenate([a] * count)


def newborns(
    params: PmbmParams, clusters: StepClusters, states: Array, scatter: Array | None = None
) -> Newborns:
    """The newborn weights, existences and type weights of every cluster for every particle
    state (N, 7); ``scatter`` the step's scatter points at those states (N, P, 3)
    (:meth:`StepClusters.scatter_points`), computed here when absent."""
    n, j, m = len(states), clusters.count, len(params.types)
    pair_state = np.repeat(states, j, axis=0)  # pairs (particle, cluster), particle-major
    cluster, particle = _copies(np.arange(j), n), np.repeat(np.arange(n), j)
    log_terms = np.full((n * j, m), -math.inf)
    log_prior = params.log_type_prior()
    for kind, group, rows, paths in _by_type(params, clusters, cluster, particle, scatter):
        state = _copies(pair_state, len(group))
        terms = birth_terms(params, kind, rows, paths, state).total(np.repeat(log_prior[group], n * j))
        log_terms[:, group] = terms.reshape(len(group), n * j).T
    log_rho = (
        params.birth.log_weight(params.clutter, params.detection_probability)
        + math.log(params.detection_probability)
        + logsumexp(log_terms, axis=-1)
    )
    log_c = _copies(params.log_clutter(clusters), n)
    log_weight = np.logaddexp(log_c, log_rho)
    with np.errstate(invalid="ignore"):
        existence = np.where(np.isfinite(log_rho), np.exp(log_rho - log_weight), 0.0)
        type_weights = np.exp(log_terms - logsumexp(log_terms, axis=-1, keepdims=True))
    type_weights = np.where(np.isfinite(type_weights), type_weights, 1.0 / m)
    return Newborns(log_weight.reshape(n, j), existence.reshape(n, j), type_weights.reshape(n, j, m))


def newborn_gaussians(
    params: PmbmParams,
    clusters: StepClusters,
    states: Array,
    cluster: Index,
    particle: Index | None = None,
    scatter: Array | None = None,
) -> tuple[Array, Array]:
    """The Gaussians (T, M, 3) and (T, M, 3, 3) of the newborns of clusters ``cluster`` (T,) at
    states (T, 7): N(μ_b, P_b) per type, conditioned on the AOD and (all-paths) the d̂ rows.
    ``particle`` (T,) and ``scatter`` as in :func:`newborns`."""
    bs = params.bs
    t_count, m = len(cluster), len(params.types)
    means = np.empty((t_count, m, 3))
    covs = np.empty((t_count, m, 3, 3))
    for kind, group, rows, paths in _by_type(params, clusters, cluster, particle, scatter):
        state = _copies(states, len(group))
        mean, cov = birth_gaussian(kind, paths.first - rows.bias, rows.std, state, bs)
        if kind != "SP" and t_count:
            post = condition(
                kind,
                rows,
                params.variant,
                mean,
                cov,
                state,
                paths,
                bs,
                iterations=params.iterations,
                linearisation=params.linearisation,
                first_rows=AOD_ROWS,
            )
            mean, cov = post.mean, post.cov
        means[:, group] = mean.reshape(len(group), t_count, 3).swapaxes(0, 1)
        covs[:, group] = cov.reshape(len(group), t_count, 3, 3).swapaxes(0, 1)
    return means, covs
