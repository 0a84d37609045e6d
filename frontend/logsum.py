"""log Σ exp over an axis, for the log-domain weights of the filter (docs/pmbm.md §Cost).

.. math:: \\log \\sum_i e^{a_i} = m + \\log \\sum_i e^{a_i - m}, \\quad m = \\max_i a_i

(m = 0 where the maximum is not finite, so that a row of -inf gives -inf and a +inf gives
+inf).  The same value as ``scipy.special.logsumexp`` to rounding, without its array-API
dispatch and its second pass (log1p of the sum without the maximum), which cost twice this
on the filter's (S, J, M) association terms.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.geometry import total

Array = NDArray[np.float64]


def logsumexp(a: ArrayLike, axis: int | None = None, keepdims: bool = False) -> Array:
    """log Σ exp(a) over ``axis`` (all of ``a`` when None), as ``scipy.special.logsumexp``.

    Over a last axis shorter than 8 (the filter's surface types) the maximum and the sum run term
    by term (:func:`slam5g.model.geometry.total`: the same value as numpy's reductions, which
    cost ten times more over so short an axis)."""
    a = np.asarray(a, dtype=float)
    short = a.ndim > 0 and axis in (-1, a.ndim - 1) and 0 < a.shape[-1] < 8
    if short:
        m = a[..., :1].copy()
        for i in range(1, a.shape[-1]):
            m = np.maximum(m, a[..., i : i + 1])
    else:
        m = np.max(a, axis=axis, keepdims=True) if a.size else np.zeros([1] * a.ndim)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        terms = np.exp(a - m)
        out = np.log(total(terms)[..., None] if short else np.sum(terms, axis=axis, keepdims=True)) + m
    return out if keepdims else (np.squeeze(out, axis) if axis is not None else out.reshape(()))
