"""Batched Gaussian updates of 3-D landmark positions in information form.

A cluster gives a stack of scalar measurement rows of the landmark position x: residuals e_r
(linearised at the prior mean), Jacobian rows H_r (1 x 3) and variances R_r.  Summing

.. math:: \\Lambda_z = \\sum_r H_r^T H_r / R_r, \\quad b = \\sum_r H_r^T e_r / R_r, \\quad
          q = \\sum_r e_r^2 / R_r

makes clusters of any size the same 3 x 3 problem: with Λ = P⁻¹ + Λ_z the posterior is
P⁺ = Λ⁻¹, μ⁺ = μ + P⁺ b, and the marginal likelihood N(e; 0, H P Hᵀ + R) follows from the
matrix determinant lemma and Woodbury's identity:

.. math:: \\log N = -\\tfrac12\\,(q - b^T P^+ b) - \\tfrac12\\,(n \\log 2\\pi + \\sum_r \\log R_r
          + \\log\\det P - \\log\\det P^+).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.linalg import spd_inverse, spd_inverse_logdet, spd_logdet
from slam5g.model.geometry import inner, total

Array = NDArray[np.float64]
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class RowSums:
    """Information sums of a stack of measurement rows (leading batch dimensions ``...``).

    Attributes
    ----------
    info : (..., 3, 3) sum of H^T H / R.
    vector : (..., 3) sum of H^T e / R.
    quadratic : (...) sum of e^2 / R.
    log_var : (...) sum of log R.
    rows : (...) number of rows.
    """

    info: Array
    vector: Array
    quadratic: Array
    log_var: Array
    rows: Array

    def __add__(self, other: RowSums) -> RowSums:
        return RowSums(
            self.info + other.info,
            self.vector + other.vector,
            self.quadratic + other.quadratic,
            self.log_var + other.log_var,
            self.rows + other.rows,
        )


def row_sums(residual: Array, jacobian: Array, variance: Array) -> RowSums:
    """Sums over the row axis -1 of residuals (..., R), Jacobians (..., R, 3), variances (..., R).

    The products run on C-ordered copies: numpy's matrix product takes another path (and
    rounds differently) for operands of another memory layout, and the layout of an indexed
    array can depend on the batch's size, so a stack's rows would not be bit for bit those of
    each alone."""
    jacobian = np.ascontiguousarray(jacobian)
    w = np.ascontiguousarray(np.swapaxes(jacobian / variance[..., None], -1, -2))
    return RowSums(
        info=w @ jacobian,
        vector=(w @ np.ascontiguousarray(residual)[..., None])[..., 0],
        quadratic=total(residual**2 / variance),
        log_var=np.broadcast_to(total(np.log(variance)), residual.shape[:-1]).astype(float),
        rows=np.full(residual.shape[:-1], residual.shape[-1], dtype=float),
    )


def update(
    mean: Array, cov: Array, sums: RowSums, cov_inv: Array | None = None, cov_logdet: Array | None = None
) -> tuple[Array, Array, Array]:
    """Posterior mean, covariance and log marginal likelihood of a linearised update.

    Parameters
    ----------
    mean : (..., 3) prior mean μ (the linearisation point of ``sums``' residuals).
    cov : (..., 3, 3) prior covariance P.
    sums : information sums of the measurement rows, broadcastable against ``mean``.
    cov_inv, cov_logdet : optional precomputed P⁻¹ and log det P.

    Returns
    -------
    mean_post : (..., 3); cov_post : (..., 3, 3); log_marginal : (...) log N(e; 0, H P Hᵀ + R).
    """
    prior_info = spd_inverse(cov) if cov_inv is None else cov_inv
    cov_post, info_logdet = spd_inverse_logdet(prior_info + sums.info)  # log det P⁺ = -log det Λ
    shift = (cov_post @ sums.vector[..., None])[..., 0]
    log_marginal = -0.5 * (sums.quadratic - inner(sums.vector, shift)) - 0.5 * (
        sums.rows * _LOG_2PI
        + sums.log_var
        + (spd_logdet(cov) if cov_logdet is None else cov_logdet)
        + info_logdet
    )
    return mean + shift, cov_post, log_marginal


def mahalanobis(cov: Array, sums: RowSums, cov_inv: Array | None = None) -> Array:
    """eᵀ (H P Hᵀ + R)⁻¹ e of the rows in ``sums`` (Woodbury form), for gating."""
    prior_info = spd_inverse(cov) if cov_inv is None else cov_inv
    cov_post = spd_inverse(prior_info + sums.info)
    return sums.quadratic - inner(sums.vector, (cov_post @ sums.vector[..., None])[..., 0])
