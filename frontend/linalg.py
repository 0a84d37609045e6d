"""Batched linear algebra of small symmetric positive-definite matrices (docs/particles.md §Speed).

The filter inverts and factors stacks of thousands of 3 x 3 to 5 x 5 covariances a step (the
landmark Gaussians, the first-path innovations, the proposal's information matrices).
``numpy.linalg`` calls LAPACK once per matrix, about 1.7 µs for a 5 x 5, most of it call
overhead.  Here the Cholesky factorisation A = L Lᵀ runs entry by entry with every entry a numpy
operation over the whole stack (n(n+1)/2 entries, each O(n) operations), which is 3-10 times
faster from a few hundred matrices on.  A stack of at most :data:`SCALAR_BATCH` matrices runs the
same operations on Python floats, matrix by matrix (the numpy calls' fixed cost would dominate):
the entry loops, traced once per size into a straight-line Python function (:func:`_program`),
take about 2 µs for a 3 x 3 inverse.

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

import functools
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from slam5g.model.geometry import total

Array = NDArray[np.float64]

#: Stacks of at most this many matrices are computed on Python floats, one matrix at a time
#: (about 2 µs a 3 x 3 inverse there, against some 150 µs for the numpy loop's calls).
SCALAR_BATCH = 24

#: A computation: the lower triangles L[i][j] (i ≥ j) it gives from a matrix's entries a[i][j]
#: and a square root, each with whether it is symmetric (mirrored) or lower triangular.
Recipe = Callable[[Sequence, Callable], list[tuple[list[list], bool]]]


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


def _factor(a: Sequence, sqrt: Callable) -> list[tuple[list[list], bool]]:
    return [(_cholesky_entries(a, sqrt), False)]


def _inverse(a: Sequence, sqrt: Callable) -> list[tuple[list[list], bool]]:
    return [(_inverse_entries(_cholesky_entries(a, sqrt)), True)]


def _factor_and_inverse(a: Sequence, sqrt: Callable) -> list[tuple[list[list], bool]]:
    low = _cholesky_entries(a, sqrt)
    return [(low, False), (_inverse_entries(low), True)]


class _Traced:
    """A value of a straight-line program being recorded: every arithmetic operation on it
    appends an assignment to the program's lines and returns the new variable."""

    def __init__(self, name: str, lines: list[str]) -> None:
        self.name, self.lines = name, lines

    def _emit(self, expression: str) -> _Traced:
        name = f"v{len(self.lines)}"
        self.lines.append(f"    {name} = {expression}")
        return _Traced(name, self.lines)

    def _binary(self, other: _Traced | float, op: str, reflected: bool = False) -> _Traced:
        other_name = other.name if isinstance(other, _Traced) else repr(float(other))
        left, right = (other_name, self.name) if reflected else (self.name, other_name)
        return self._emit(f"{left} {op} {right}")

    __add__ = functools.partialmethod(_binary, op="+")
    __radd__ = functools.partialmethod(_binary, op="+", reflected=True)
    __sub__ = functools.partialmethod(_binary, op="-")
    __rsub__ = functools.partialmethod(_binary, op="-", reflected=True)
    __mul__ = functools.partialmethod(_binary, op="*")
    __rmul__ = functools.partialmethod(_binary, op="*", reflected=True)
    __truediv__ = functools.partialmethod(_binary, op="/")
    __rtruediv__ = functools.partialmethod(_binary, op="/", reflected=True)

    def __neg__(self):
        return self._emit(f"-{self.name}")


@functools.cache
def _program(recipe: Recipe, n: int) -> tuple[Callable[[list[float]], tuple[float, ...]], int]:
    """``recipe`` for n x n matrices as one Python function of a matrix's n² entries (row-major)
    that returns its outputs' n² entries each, row-major, and the number of outputs.

    The function is the recipe's own operations, in its order, recorded on :class:`_Traced`
    values, so on Python floats it computes what the recipe computes, without the loops, lists
    and calls (a division by zero raises ``ZeroDivisionError``)."""
    lines: list[str] = []
    a = [[_Traced(f"a{i}_{j}", lines) for j in range(n)] for i in range(n)]
    outputs = recipe(a, lambda x: x._emit(f"sqrt({x.name})"))
    entries = [
        e if isinstance(e, str) else e.name
        for low, symmetric in outputs
        for e in _row_major(low, symmetric, "0.0")
    ]
    inputs = ", ".join(f"a{i}_{j}" for i in range(n) for j in range(n))
    source = "\n".join(
        ["def program(m):", f"    {inputs}, = m", *lines, f"    return ({', '.join(entries)},)"]
    )
    scope: dict = {"sqrt": _float_sqrt}
    exec(compile(source, f"<slam5g.frontend.linalg {recipe.__name__} {n}x{n}>", "exec"), scope)
    return scope["program"], len(outputs)


def _matrices(a: Array, recipe: Recipe) -> list[Array]:
    """The outputs of ``recipe`` for every matrix of a stack (..., n, n), each as matrices
    (B, n, n): mirrored where symmetric, zero above the diagonal otherwise; vectorised over the
    stack, or on Python floats for a small one (:func:`_program`); not finite where an entry
    would divide by zero (inf or NaN in the loop, NaN on Python floats)."""
    n = a.shape[-1]
    flat = a.reshape(-1, n, n)
    if len(flat) <= SCALAR_BATCH:
        program, count = _program(recipe, n)
        failed = (math.nan,) * (count * n * n)
        values = []
        for matrix in flat.reshape(len(flat), n * n).tolist():
            try:
                values.append(program(matrix))
            except ZeroDivisionError:
                values.append(failed)
        out = np.array(values, dtype=float).reshape(len(flat), count, n, n)
        return [out[:, i] for i in range(count)]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        outputs = recipe(flat.transpose(1, 2, 0).copy(), np.sqrt)
    zero = np.zeros(len(flat))
    return [
        np.stack(_row_major(low, symmetric, zero), axis=-1).reshape(len(flat), n, n)
        for low, symmetric in outputs
    ]


def _row_major(low: list[list], symmetric: bool, zero) -> list:
    """The n² entries of a matrix given by its lower triangle ``low``, row by row: mirrored
    above the diagonal if ``symmetric``, ``zero`` there otherwise."""
    n = len(low)
    return [low[i][j] if j <= i else (low[j][i] if symmetric else zero) for i in range(n) for j in range(n)]


def spd_inverse(a: Array) -> Array:
    """A⁻¹ of a stack of symmetric positive-definite matrices (..., n, n), symmetric, through
    the Cholesky factor (module docstring); ``numpy.linalg.inv`` (symmetrised) for a matrix that
    is not positive definite."""
    a = np.asarray(a, dtype=float)
    (inverse,) = _matrices(a, _inverse)
    return _checked_inverse(inverse.reshape(a.shape), a)


def spd_cholesky(a: Array) -> Array:
    """The lower Cholesky factor L (..., n, n) of a stack of symmetric positive-definite matrices,
    A = L Lᵀ; ``numpy.linalg.cholesky`` for a matrix that is not positive definite (which
    raises ``LinAlgError``)."""
    a = np.asarray(a, dtype=float)
    (low,) = _matrices(a, _factor)
    return _checked(_pivots_checked(low.reshape(a.shape)), a, np.linalg.cholesky)


def spd_logdet(a: Array) -> Array:
    """log det A = 2 Σ_j log L_jj of a stack of symmetric positive-definite matrices (..., n, n)
    -> (...); ``numpy.linalg.slogdet``'s log |det A| for a matrix that is not positive
    definite."""
    a = np.asarray(a, dtype=float)
    (low,) = _matrices(a, _factor)
    return _logdet(_pivots_checked(low.reshape(a.shape)), a)


def spd_inverse_logdet(a: Array) -> tuple[Array, Array]:
    """:func:`spd_inverse` and :func:`spd_logdet` of a stack from one Cholesky factorisation,
    each bit for bit the same as alone."""
    a = np.asarray(a, dtype=float)
    low, inverse = _matrices(a, _factor_and_inverse)
    return _checked_inverse(inverse.reshape(a.shape), a), _logdet(_pivots_checked(low.reshape(a.shape)), a)


def spd_cholesky_inverse(a: Array) -> tuple[Array, Array]:
    """:func:`spd_cholesky` and :func:`spd_inverse` of a stack from one Cholesky factorisation,
    each bit for bit the same as alone (``LinAlgError`` for a matrix that is not positive
    definite, as :func:`spd_cholesky`)."""
    a = np.asarray(a, dtype=float)
    low, inverse = _matrices(a, _factor_and_inverse)
    low = _checked(_pivots_checked(low.reshape(a.shape)), a, np.linalg.cholesky)
    return low, _checked_inverse(inverse.reshape(a.shape), a)


def _logdet(low: Array, a: Array) -> Array:
    """2 Σ_j log L_jj from Cholesky factors (..., n, n) of ``a`` whose pivots are checked (NaN:
    not positive definite; :func:`_pivots_checked`), so every logarithm is of a positive
    number or NaN."""
    out = np.asarray(2.0 * total(np.log(_diagonal(low))))
    return _checked(out, a, lambda m: np.linalg.slogdet(m)[1])


def _diagonal(a: Array) -> Array:
    """The diagonals (..., n) of matrices (..., n, n), a view."""
    n = a.shape[-1]
    return a.reshape(*a.shape[:-2], n * n)[..., :: n + 1]


def _pivots_checked(low: Array) -> Array:
    """Cholesky factors with NaN for a matrix that is not positive definite: a pivot that is not
    finite or not > 0 (a singular matrix whose last pivot is 0 has a finite factor, which
    LAPACK refuses too).  Its inverse needs no such check: a pivot that is not > 0 makes it
    infinite or NaN (or raises on Python floats)."""
    positive = _diagonal(low) > 0
    if not positive.all():
        low[~positive.all(axis=-1)] = math.nan
    return low


def _checked_inverse(inverse: Array, a: Array) -> Array:
    """:func:`_checked` with ``numpy.linalg.inv`` (symmetrised) as the fallback."""
    return _checked(inverse, a, lambda m: _symmetric(np.linalg.inv(m)))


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
