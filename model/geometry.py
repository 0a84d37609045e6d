"""Angles and directions: wrapping, azimuth/elevation of a vector, and unit vectors.

Every function takes leading batch dimensions (``...``) and returns analytic Jacobians where the
filter or the smoother needs them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

#: Indices of the angle components of a channel-parameter vector [tau, aoa_az, aoa_el, aod_az,
#: aod_el]; the azimuths are the ones that wrap.
AZIMUTHS = (1, 3)
ELEVATIONS = (2, 4)


def wrap(angle: ArrayLike) -> Array:
    """Wrap angles into (-pi, pi] (docs/conventions.md §Angles): ``wrap(a) = pi - mod(pi - a, 2 pi)``.

    Angles already in (-pi, pi] are returned unchanged (the formula would move them by an ulp),
    so wrapping is idempotent and files round-trip exactly.
    """
    a = np.asarray(angle, dtype=float)
    inside = (a > -np.pi) & (a <= np.pi)
    return np.where(inside, a, np.pi - np.mod(np.pi - a, 2.0 * np.pi))


def wrap_channel(dz: ArrayLike) -> Array:
    """Wrap the azimuth components of channel-parameter vectors or differences (..., 5).

    Used for every angle residual: ``wrap_channel(z - h)`` is the residual of a measurement ``z``
    against a prediction ``h``.  Elevations lie in [-pi/2, pi/2], so their differences need no
    wrapping.
    """
    out = np.array(dz, dtype=float, copy=True)
    out[..., AZIMUTHS] = wrap(out[..., AZIMUTHS])
    return out


def az_el(w: ArrayLike) -> tuple[Array, Array]:
    """Azimuth and elevation of a direction vector, and their Jacobian.

    .. math:: \\mathrm{az} = \\operatorname{atan2}(w_y, w_x), \\quad
              \\mathrm{el} = \\arcsin(w_z / \\|w\\|) = \\operatorname{atan2}(w_z, \\rho),
              \\quad \\rho = \\sqrt{w_x^2 + w_y^2}.

    Parameters
    ----------
    w : (..., 3) direction (any length, not zero) [m].

    Returns
    -------
    angles : (..., 2) [az, el] (rad), az in (-pi, pi], el in [-pi/2, pi/2].
    d_angles_dw : (..., 2, 3) Jacobian [rad/m].  Singular on the vertical axis (rho = 0), where
        the azimuth is undefined; rho is floored at 1e-12 m there to keep it finite.
    """
    w = np.asarray(w, dtype=float)
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    rho2 = np.maximum(wx**2 + wy**2, 1e-24)
    rho = np.sqrt(rho2)
    r2 = rho2 + wz**2
    angles = _angles(wx, wy, wz, rho)
    jac = np.zeros(w.shape[:-1] + (2, 3))
    jac[..., 0, 0] = -wy / rho2
    jac[..., 0, 1] = wx / rho2
    jac[..., 1, 0] = -wx * wz / (r2 * rho)
    jac[..., 1, 1] = -wy * wz / (r2 * rho)
    jac[..., 1, 2] = rho / r2
    return angles, jac


def azimuth_elevation(w: ArrayLike) -> Array:
    """The angles of :func:`az_el` alone (..., 2), without their Jacobian."""
    w = np.asarray(w, dtype=float)
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    return _angles(wx, wy, wz, np.sqrt(np.maximum(wx**2 + wy**2, 1e-24)))


def _angles(wx: Array, wy: Array, wz: Array, rho: Array) -> Array:
    """[atan2(w_y, w_x), atan2(w_z, ρ)] (..., 2)."""
    angles = np.empty(wx.shape + (2,))
    angles[..., 0] = np.arctan2(wy, wx)
    angles[..., 1] = np.arctan2(wz, rho)
    return angles


def unit_vector(az: ArrayLike, el: ArrayLike) -> tuple[Array, Array]:
    """Unit vector of an azimuth/elevation pair and its Jacobian.

    .. math:: u(\\mathrm{az}, \\mathrm{el}) = [\\cos\\mathrm{el}\\cos\\mathrm{az},
              \\cos\\mathrm{el}\\sin\\mathrm{az}, \\sin\\mathrm{el}].

    Returns
    -------
    u : (..., 3)
    du : (..., 3, 2) derivative w.r.t. [az, el] [1/rad].
    """
    az, el = np.broadcast_arrays(np.asarray(az, dtype=float), np.asarray(el, dtype=float))
    ca, sa, ce, se = np.cos(az), np.sin(az), np.cos(el), np.sin(el)
    u = _unit(ca, sa, ce, se)
    du = np.empty(az.shape + (3, 2))
    du[..., 0, 0] = -ce * sa
    du[..., 0, 1] = -se * ca
    du[..., 1, 0] = u[..., 0]
    du[..., 1, 1] = -se * sa
    du[..., 2, 0] = 0.0
    du[..., 2, 1] = ce
    return u, du


def direction(az: ArrayLike, el: ArrayLike) -> Array:
    """The unit vector of :func:`unit_vector` alone (..., 3), without its Jacobian."""
    az, el = np.broadcast_arrays(np.asarray(az, dtype=float), np.asarray(el, dtype=float))
    return _unit(np.cos(az), np.sin(az), np.cos(el), np.sin(el))


def _unit(ca: Array, sa: Array, ce: Array, se: Array) -> Array:
    """[cos el cos az, cos el sin az, sin el] from the four (...) cosines and sines."""
    u = np.empty(ca.shape + (3,))
    u[..., 0] = ce * ca
    u[..., 1] = ce * sa
    u[..., 2] = se
    return u


def total(a: ArrayLike) -> Array:
    """Σ_i a_i over the last axis (..., n) -> (...), term by term in index order.

    ``np.sum(a, axis=-1)`` adds in the same order for n < 8 (its pairwise summation starts at
    blocks of eight), so this is bit for bit its value (up to the sign of a zero sum) for the
    short axes of 3-vectors and channel parameters, where numpy's reduction costs about ten times
    the additions."""
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64):
        a = np.asarray(a, dtype=float)
    n = a.shape[-1]
    if n < 2:
        return a[..., 0].copy() if n else np.zeros(a.shape[:-1])
    out = a[..., 0] + a[..., 1]
    for i in range(2, n):
        out += a[..., i]
    return out


def inner(a: ArrayLike, b: ArrayLike) -> Array:
    """Σ_i a_i b_i over the last axis of (..., n) arrays (broadcast) -> (...) (:func:`total`)."""
    return total(np.multiply(a, b))


def norm(a: ArrayLike) -> Array:
    """Euclidean norm over the last axis, √(Σ_i a_i²) (:func:`inner`; ``np.linalg.norm``'s value)."""
    return np.sqrt(inner(a, a))


def norm_and_gradient(w: ArrayLike) -> tuple[Array, Array]:
    """Euclidean norm of (..., 3) vectors and its gradient w / ||w|| (floored at 1e-12 m)."""
    w = np.asarray(w, dtype=float)
    length = norm(w)
    return length, w / np.maximum(length, 1e-12)[..., None]
