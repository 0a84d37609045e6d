"""Batched linear algebra of small symmetric positive-definite matrices (docs/particles.md §Speed).

The filter inverts and factors stacks of thousands of 3 x 3 to 5 x 5 covariances a step (the
landmark Gaussians, the first-path innovations, the proposal's information matrices).
``numpy.linalg`` calls LAPACK once per matrix, about 1.7 µs for a 5 x 5, most of it call
overhead.  Here the Cholesky factorisation A = L Lᵀ runs entry by entry with every entry a numpy
operation over the whole stack (n(n+1)/2 entries, each O(n) operations), which is 3-10 times
faster from a few hundred matrices on.  A stack of at most :data:`SCALAR_BATCH` matrices runs the
same operations on Python floats, matrix by matrix (the numpy calls' fixed cost would dominate).

.. math:: L_{jj} = \\sqrt{A_{jj} - \\sum_{k<j} L_{jk}^2}, \\quad
          L_{ij} = \\Big(A_{ij} - \\sum_{k<j} L_{ik} L_{jk}\\Big) / L_{jj} \\ (i > j),

:math:`M = L^{-1}` by forward substitution, :math:`A^{-1} = M^T M` (symmetric by
construction) and :math:`\\log\\det A = 2 \\sum_j \\log L_{jj}`.

Every matrix of a stack sees the same floating-point operations whatever the stack's size (IEEE
+, -, ×, / and the correctly rounded square root are the same on Python floats and in numpy's
loops), so a result does not depend on how a batch is sliced (docs/particles.md §Speed: threads).  The
results agree with ``numpy.linalg`` to rounding (the operations differ, so not bit for bit; and
only the lower triangle is read, where LAPACK's inverse reads the whole matrix).  A
matrix that is not positive definite gives NaN in the entry loop; its result is then
``numpy.linalg``'s (which raises ``LinAlgError`` where that fails).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from slam5g.model.geometry import total

Array = NDArray[np.float64]

#: Stacks of at most this many matrices are computed on Python floats, one matrix at a time.
SCALAR_BATCH = 4


def _float_sqrt(x: float) -> float:
    """√x of a Python float, NaN for x < 0 (as numpy's)."""
    return math.sqrt(x) if x >= 0.0 else math.nan


def _cholesky_entries(a: Sequence, sqrt: Callable) -> list[list]:
    """The lower Cholesky factor as L[i][j] (i ≥ j) of the entries a[i][j] of a matrix: numpy
    arrays over a stack, or Python floats.

    L_jj = √(A_jj - Σ_{k<j} L_jk²), L_ij = (A_ij - Σ_{k<j} L_ik L_jk) / L_jj, summed in k order."""
    n = len(a)
    low: list[list] = [[] for _ in range(n)]
    for j in range(n):
        s = a[j][j]
        for k in range(j):
            s = s - low[j][k] * low[j][k]
        low[j].append(sqrt(s))
        for i in range(j + 1, n):
            t = a[i][j]
            for k in range(j):
                t = t - low[i][k] * low[j][k]
            low[i].append(t / low[j][j])
    return low


def _inverse_entries(low: list[list]) -> list[list]:
    """(A⁻¹)_ij for i ≥ j from the Cholesky factor's entries: M = L⁻¹ by forward substitution,
    M_ii = 1 / L_ii, M_ij = -(Σ_{j≤k<i} L_ik M_kj) M_ii, then A⁻¹ = Mᵀ M."""
    n = len(low)
    inv_low: list[list] = [[] for _ in range(n)]
    for i in range(n):
        diag = 1.0 / low[i][i]
        for j in range(i):
            t = low[i][j] * inv_low[j][j]
            for k in range(j + 1, i):
                t = t + low[i][k] * inv_low[k][j]
            inv_low[i].append(-t * diag)
        inv_low[i].append(diag)
    out: list[list] = [[] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            t = inv_low[i][i] * inv_low[i][j]
            for k in range(i + 1, n):
                t = t + inv_low[k][i] * inv_low[k][j]
            out[i].append(t)
    return out


def _matrices(a: Array, entries: Callable[[Sequence, Callable], list[list]], symmetric: bool) -> Array:
    """``entries`` (the lower triangle, L[i][j] for i ≥ j) of every matrix of a stack (..., n, n)
    as matrices (B, n, n), mirrored if ``symmetric`` and zero above the diagonal otherwise:
    vectorised over the stack, or on Python floats for a small one; not finite where an entry
    would divide by zero (inf or NaN in the loop, NaN on Python floats)."""
    n = a.shape[-1]
    flat = a.reshape(-1, n, n)
    if len(flat) <= SCALAR_BATCH:
        out = []
        for matrix in flat.tolist():
            try:
                low = entries(matrix, _float_sqrt)
            except ZeroDivisionError:
                out.append([[math.nan] * n] * n)
                continue
            out.append([[_entry(low, i, j, symmetric) for j in range(n)] for i in range(n)])
        return np.array(out, dtype=float).reshape(len(flat), n, n)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        low = entries(np.ascontiguousarray(np.moveaxis(flat, 0, -1)), np.sqrt)
    out = np.zeros((len(flat), n, n))
    for i in range(n):
        for j in range(i + 1):
            out[:, i, j] = low[i][j]
            if symmetric:
                out[:, j, i] = low[i][j]
    return out


def _entry(low: list[list[float]], i: int, j: int, symmetric: bool) -> float:
    """Entry (i, j) of a matrix given by its lower triangle: mirrored or zero above it."""
    if j <= i:
        return low[i][j]
    return low[j][i] if symmetric else 0.0


def spd_inverse(a: Array) -> Array:
    """A⁻¹ of a stack of symmetric positive-definite matrices (..., n, n), symmetric, through
    the Cholesky factor (module docstring); ``numpy.linalg.inv`` (symmetrised) for a matrix that
    is not positive definite."""
    a = np.asarray(a, dtype=float)
    out = _matrices(a, lambda m, sqrt: _inverse_entries(_cholesky_entries(m, sqrt)), True)
    return _checked(out.reshape(a.shape), a, lambda m: _symmetric(np.linalg.inv(m)))


def spd_cholesky(a: Array) -> Array:
    """The lower Cholesky factor L (..., n, n) of a stack of symmetric positive-definite matrices,
    A = L Lᵀ; ``numpy.linalg.cholesky`` for a matrix that is not positive definite (which
    raises ``LinAlgError``)."""
    a = np.asarray(a, dtype=float)
    return _checked(_cholesky_or_nan(a), a, np.linalg.cholesky)


def spd_logdet(a: Array) -> Array:
    """log det A = 2 Σ_j log L_jj of a stack of symmetric positive-definite matrices (..., n, n)
    -> (...); ``numpy.linalg.slogdet``'s log |det A| for a matrix that is not positive
    definite."""
    a = np.asarray(a, dtype=float)
    return _logdet(_cholesky_or_nan(a), a)


def spd_inverse_logdet(a: Array) -> tuple[Array, Array]:
    """:func:`spd_inverse` and :func:`spd_logdet` of a stack from one Cholesky factorisation,
    each bit for bit the same as alone."""
    a = np.asarray(a, dtype=float)
    low = _cholesky_or_nan(a)
    inverse = _matrices(low, lambda m, sqrt: _inverse_entries(m), True).reshape(a.shape)
    return _checked(inverse, a, lambda m: _symmetric(np.linalg.inv(m))), _logdet(low, a)


def _logdet(low: Array, a: Array) -> Array:
    """2 Σ_j log L_jj from Cholesky factors (..., n, n) of ``a`` (NaN: not positive definite)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.asarray(2.0 * total(np.log(np.diagonal(low, axis1=-2, axis2=-1))))
    return _checked(out, a, lambda m: np.linalg.slogdet(m)[1])


def _cholesky_or_nan(a: Array) -> Array:
    """The lower Cholesky factor of :func:`spd_cholesky`, NaN for a matrix that is not positive
    definite: a pivot that is not finite or not > 0 (a singular matrix whose last pivot is 0 has
    a finite factor, which LAPACK refuses too)."""
    low = _matrices(a, _cholesky_entries, False).reshape(a.shape)
    bad = ~(np.diagonal(low, axis1=-2, axis2=-1) > 0).all(axis=-1)
    if np.any(bad):
        low[bad] = math.nan
    return low


def _checked(out: Array, a: Array, fallback: Callable[[Array], Array]) -> Array:
    """``out`` with ``fallback(a)`` in place of every matrix whose entries are not all finite
    (a matrix that is not positive definite)."""
    finite = np.isfinite(out)
    if finite.all():
        return out
    bad = ~finite.all(axis=tuple(range(a.ndim - 2, out.ndim)))
    out[bad] = fallback(a[bad])
    return out


def _symmetric(a: Array) -> Array:
    """(A + Aᵀ) / 2 over the last two axes."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))
