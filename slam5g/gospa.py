"""GOSPA, the generalised optimal sub-pattern assignment metric (Rahmathullah, García-Fernández
and Svensson 2017), with alpha = 2 (docs/metrics.md §GOSPA).

.. math::
    d^{(c)}_p(X, Y) = \\Big(\\min_{\\gamma} \\sum_{(i,j) \\in \\gamma} d(x_i, y_j)^p
        + \\frac{c^p}{2}\\,(|X| - |\\gamma|) + \\frac{c^p}{2}\\,(|Y| - |\\gamma|)\\Big)^{1/p},

the minimum over partial assignments gamma of pairs closer than c; a pair farther apart than c
is one missed and one false object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment


@dataclass(frozen=True)
class Gospa:
    """A GOSPA distance and its parts (the three terms of total^p).

    Attributes
    ----------
    total : the distance [m].
    localisation : sum of d^p over assigned pairs [m^p].
    missed : c^p / 2 per unassigned truth [m^p].
    false : c^p / 2 per unassigned estimate [m^p].
    pairs : (k, 2) assigned (truth index, estimate index) pairs, all closer than c.
    """

    total: float
    localisation: float
    missed: float
    false: float
    pairs: NDArray[np.int64]


def gospa(
    truth: ArrayLike, estimate: ArrayLike, c: float = 20.0, p: float = 2.0, alpha: float = 2.0
) -> Gospa:
    """GOSPA between (n, d) true and (m, d) estimated positions (alpha = 2 only)."""
    if alpha != 2.0:
        raise ValueError(f"gospa: alpha is {alpha}, only alpha = 2 is supported")
    if c <= 0 or p < 1:
        raise ValueError(f"gospa: c = {c} and p = {p}, expected c > 0 and p >= 1")
    x, y = np.asarray(truth, dtype=float), np.asarray(estimate, dtype=float)
    if x.ndim != 2 or y.ndim != 2:
        raise ValueError(f"gospa: truth {x.shape} and estimate {y.shape}, expected (n, d) and (m, d) arrays")
    n, m = len(x), len(y)
    half = c**p / 2.0
    pairs = np.empty((0, 2), dtype=np.int64)
    localisation = 0.0
    if n and m:
        d = np.linalg.norm(x[:, None, :] - y[None, :, :], axis=-1)
        gain = np.minimum(d**p - c**p, 0.0)  # assigning a pair closer than c saves c^p - d^p
        rows, cols = linear_sum_assignment(gain)
        keep = d[rows, cols] < c
        pairs = np.column_stack([rows[keep], cols[keep]]).astype(np.int64)
        localisation = float(np.sum(d[rows[keep], cols[keep]] ** p))
    k = len(pairs)
    missed, false = half * (n - k), half * (m - k)
    return Gospa(float((localisation + missed + false) ** (1.0 / p)), localisation, missed, false, pairs)
