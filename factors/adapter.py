"""One adapter from pure residual functions to ``gtsam.CustomFactor``.

A residual function takes the variables' float vectors and returns the (unwhitened) residual
(m,) and one Jacobian (m, d_i) per variable.  The adapter checks every shape and value before
GTSAM sees them (an unassigned or mis-shaped Jacobian would crash the solver or corrupt it
silently) and raises a Python exception instead.  Its callback closes over the keys, the
dimensions, the residual function and a one-entry cache only — plain data, never a graph or a
bound method of an object holding one — so factors are freed with their graph.

The residual functions return the Jacobians with the residual at no extra cost, so the
callback keeps the last evaluation: Levenberg–Marquardt asks for the error and then the
linearisation at the same values (and the error twice at the end), so half of its calls are
answered from the cache.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from slam5g.factors.kernels import ROBUST_DEFAULTS

Array = NDArray[np.float64]
Residual = Callable[..., tuple[Array, Sequence[Array]]]

#: GTSAM's M-estimators by the names of :data:`~slam5g.factors.kernels.ROBUST_DEFAULTS`.
ROBUST_KERNELS = {name: getattr(gtsam.noiseModel.mEstimator, name.capitalize()) for name in ROBUST_DEFAULTS}


class FactorShapeError(ValueError):
    """A residual function returned something of the wrong shape, or non-finite values."""


def noise_model(sigmas: Array, robust: tuple[str, float] | None = None) -> gtsam.noiseModel.Base:
    """Diagonal Gaussian noise of standard deviations ``sigmas``, optionally robust.

    ``robust`` is (kernel, parameter): ("huber", 1.345), ("cauchy", 2.3849) or ("tukey", 4.6851)
    (:func:`~slam5g.factors.kernels.parse_robust`), with the parameter in whitened units.
    """
    sigmas = np.asarray(sigmas, dtype=float)
    if sigmas.ndim != 1 or not np.all(np.isfinite(sigmas)) or np.any(sigmas <= 0):
        raise ValueError(f"noise sigmas {sigmas}: expected positive finite numbers")
    base = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    if robust is None:
        return base
    kernel, parameter = robust
    if kernel not in ROBUST_KERNELS:
        raise ValueError(f"robust kernel {kernel!r}: expected one of {', '.join(ROBUST_KERNELS)}")
    return gtsam.noiseModel.Robust.Create(ROBUST_KERNELS[kernel].Create(float(parameter)), base)


def custom_factor(
    name: str,
    keys: Sequence[int],
    dims: Sequence[int],
    residual: Residual,
    sigmas: Array,
    robust: tuple[str, float] | None = None,
) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` over vector variables ``keys`` of sizes ``dims``.

    Parameters
    ----------
    name : used in error messages.
    residual : ``residual(*vectors) -> (r, [J_0, J_1, ...])``, r of shape (m,), J_i (m, d_i).
    sigmas : (m,) standard deviations of the residual.
    """
    keys = [int(k) for k in keys]
    dims = [int(d) for d in dims]
    m = len(np.atleast_1d(sigmas))
    if len(keys) != len(dims):
        raise ValueError(f"{name}: {len(keys)} keys and {len(dims)} dimensions")

    def evaluate(vectors: list[Array]) -> tuple[Array, Sequence[Array]]:
        r, jac = residual(*vectors)
        r = np.asarray(r, dtype=float)
        if r.shape != (m,) or not np.all(np.isfinite(r)):
            raise FactorShapeError(f"{name}: residual of shape {r.shape} {r}, expected ({m},) finite values")
        return r, jac

    def checked(jac: Sequence[Array]) -> list[Array]:
        if len(jac) != len(keys):
            raise FactorShapeError(f"{name}: {len(jac)} Jacobians for {len(keys)} variables")
        out = []
        for i, (j, dim) in enumerate(zip(jac, dims, strict=True)):
            j = np.asarray(j, dtype=float)
            if j.shape != (m, dim) or not np.all(np.isfinite(j)):
                raise FactorShapeError(
                    f"{name}: Jacobian {i} of shape {j.shape}, expected ({m}, {dim}) finite"
                )
            out.append(j)
        return out

    # the last variable vectors, their residual, their Jacobians as returned and once checked
    cache: dict[str, Any] = {"vectors": None}

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> Array:
        vectors = []
        for key, dim in zip(keys, dims, strict=True):
            v = np.asarray(values.atVector(key), dtype=float)
            if v.shape != (dim,):
                raise FactorShapeError(f"{name}: variable {key} has shape {v.shape}, expected ({dim},)")
            vectors.append(v)
        last = cache["vectors"]
        if last is None or not all(np.array_equal(a, b) for a, b in zip(last, vectors, strict=True)):
            r, jac = evaluate(vectors)  # raises before the cache changes
            cache.update(vectors=vectors, residual=r, jacobians=jac, checked=None)
        if jacobians is not None:
            if cache["checked"] is None:  # checked when asked for, as before the cache
                cache["checked"] = checked(cache["jacobians"])
            for i, j in enumerate(cache["checked"]):
                jacobians[i] = j.copy()
        return cache["residual"].copy()

    return gtsam.CustomFactor(noise_model(sigmas, robust), keys, error)
