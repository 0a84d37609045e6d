"""Fragments of a landmark: a cluster that a mapped rough wall emitted beside its own
(docs/likelihood.md §Fragments of a landmark; docs/pmbm.md §Hypotheses).

A receiver's clustering splits a rough wall's paths over several clusters.  The likelihood
table's ``landmark_rate`` says how many such fragments a visible landmark of type m emits a step,
λ_m, and each has the density

.. math::
    f_m(\\mathcal Z \\mid x) = \\frac{\\lambda_m}{(2\\pi \\cdot \\pi)^2}\\; p_f(|\\mathcal Z|)
        \\prod_{l \\ge 0} \\mathcal N(\\hat d^l(z^l, s, x);\\, \\mu_{d,m},\\, \\sigma_{d,m}^2)

(:class:`~slam5g.model.likelihood.FragmentModel`).  In the association every Bernoulli s of a
hypothesis gets one more column, "a fragment of s", that any cluster of two paths or more may
take besides s's own detection.  A fragment *explains* its cluster and leaves the Bernoulli as it
is (no state update: its d̂ rows would repeat what s's own cluster says; docs/realism.md
§Fragments of a landmark measures what it buys).  Its weight, against the prior, is

.. math::
    l_F(s, \\mathcal Z) = \\frac{r_s\\, e^{-\\bar\\lambda_s}}{1 - r_s + r_s e^{-\\bar\\lambda_s}}
        \\sum_m w_{s,m}\\, f_m(\\mathcal Z \\mid \\mu_{s,m})\\, [p_{D,s,m} > 0],
    \\qquad \\bar\\lambda_s = \\sum_m w_{s,m} \\lambda_m [p_{D,s,m} > 0],

with d̂ at the prior mean μ_{s,m} of each type (the landmark's uncertainty, below σ_d for a mapped
wall, is left out), and every hypothesis's weight carries the probability that its Bernoullis
emitted no fragment, Π_s (1 − r_s + r_s e^{−λ̄_s}) (:func:`void_log_weights`).  The existence
factor of a fragment is taken against the prior, as are the other columns' (a Bernoulli that
takes a fragment and misses its own cluster keeps its misdetection update): exact for a
confirmed landmark (r = 1), the case it is for.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.logsum import logsumexp
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.sensor import StepClusters, segment_sum, surface_distance
from slam5g.model.inverse import scatter_position

Array = NDArray[np.float64]
Index = NDArray[np.int64]


def fragments_modelled(params: PmbmParams) -> bool:
    """Whether the filter has fragment columns: the all-paths variant and a landmark type with
    λ_m > 0 among its types."""
    fragments = params.likelihood.fragments
    return params.variant == "all-paths" and any(fragments.rate_of(t) > 0 for t in params.types)


def _emitted(params: PmbmParams, type_weights: Array, p_d: Array) -> Array:
    """(S, M) w_{s,m} λ_m [p_D,s,m > 0]."""
    rates = np.array([params.likelihood.fragments.rate_of(t) for t in params.types])
    return type_weights * rates * (p_d > 0)


def void_log_weights(params: PmbmParams, existence: Array, type_weights: Array, p_d: Array) -> Array:
    """(S,) log(1 − r_s + r_s e^{−λ̄_s}): that Bernoulli s emitted no fragment this step."""
    mean = _emitted(params, type_weights, p_d).sum(axis=1)
    return np.log1p(existence * np.expm1(-mean))


def fragment_log_weights(
    params: PmbmParams,
    existence: Array,
    type_weights: Array,
    mean: Array,
    p_d: Array,
    states: Array,
    clusters: StepClusters,
    particle: Index,
    void: Array,
    scatter: Array | None = None,
) -> Array:
    """log l_F(s, Z_j) (module docstring) of every Bernoulli (S) and cluster (J) -> (S, J);
    -inf for one-path clusters and Bernoullis that emit no fragments.

    Parameters
    ----------
    existence : (S,); type_weights : (S, M); mean : (S, M, 3) [m]; p_d : (S, M).
    states : (N, 7) the particles' states; particle : (S,) each Bernoulli's particle.
    void : (S,) the no-fragment log probabilities (:func:`void_log_weights`).
    scatter : the scatter points of the step's diffuse paths at the particles' states (N, P, 3)
        (:meth:`StepClusters.scatter_points`), computed here when absent.
    """
    s, j = len(existence), clusters.count
    terms = np.full((s, j, len(params.types)), -math.inf)
    if s == 0 or j == 0:
        return np.full((s, j), -math.inf)
    bs = params.bs
    if scatter is None:
        scatter = clusters.scatter_points(states, bs)
    first = scatter_position(clusters.first[None], states[:, None, :], bs)  # (N, J, 3)
    owner = np.repeat(np.arange(j), clusters.size - 1)  # the diffuse paths' clusters, grouped
    fragments = params.likelihood.fragments
    emitted = _emitted(params, type_weights, p_d)
    for m, kind in enumerate(params.types):
        rows = np.flatnonzero((emitted[:, m] > 0) & (type_weights[:, m] > params.min_type_weight))
        if rows.size == 0:
            continue
        law = params.likelihood[kind]
        va = mean[rows, m][:, None, :]
        d_first, _ = surface_distance(first[particle[rows]], va, bs)  # (R, J)
        d_later, _ = surface_distance(scatter[particle[rows]], va, bs)  # (R, P)
        log_d = law.log_diffuse(d_first) + segment_sum(law.log_diffuse(d_later).T, owner, j).T
        size_term = fragments.log_of_landmark(kind, clusters.size)
        terms[rows, :, m] = np.log(type_weights[rows, m])[:, None] + size_term + log_d
    with np.errstate(divide="ignore"):
        log_r = np.log(existence)
    log_norm = log_r - emitted.sum(axis=1) - void
    return logsumexp(terms, axis=-1) + log_norm[:, None]
