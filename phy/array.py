"""The uniform rectangular array (URA) manifold: steering vectors, spatial frequencies and their
inverse (docs/phy.md §Arrays).

Convention.  A direction d is a unit 3-vector in the device's frame (the world for the BS, the
vehicle for the UE) pointing from the array **towards the other end of the path**: for the BS
the departure direction, for the UE the direction the path arrives from.  These are exactly the
directions whose azimuth/elevation (:func:`slam5g.model.geometry.az_el`) are the AOD and the AOA
of docs/conventions.md §Measurement, so ``unit_vector(aod_az, aod_el)`` and
``unit_vector(aoa_az, aoa_el)`` are used as they are.

With p_r the element positions in wavelengths (:meth:`ArrayConfig.positions`, centred), the
steering vector and the spatial frequencies are

.. math:: a(d)[r] = \\exp(j 2\\pi\\, p_r^\\top d), \\qquad \\nu = (a_1^\\top d,\\; a_2^\\top d),

so that a(d)[(i, j)] = exp(j2π s (i' ν_1 + j' ν_2)) with s the spacing and i', j' the centred
element indices along a_1 and a_2.  The boresight component of d does not enter a(d) (the
elements lie in the array plane); the facing side resolves it in :func:`direction`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.geometry import az_el, unit_vector
from slam5g.phy.config import ArrayConfig

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]


def element_coordinates(array: ArrayConfig) -> Array:
    """(M, 2) element coordinates s·(i', j') along (a_1, a_2) [wavelengths], row-major in (i, j).

    These are p_r projected on the axes: p_r = s (i' a_1 + j' a_2), with centred indices
    i' = i - (rows - 1)/2 and j' = j - (cols - 1)/2.
    """
    return array.positions() @ np.asarray(array.axes, dtype=float).T


def steering(array: ArrayConfig, directions: ArrayLike) -> CArray:
    """Steering vectors a(d)[r] = exp(j 2π p_rᵀ d) of unit directions in the device frame.

    Parameters
    ----------
    array : the URA.
    directions : (..., 3) unit directions from the array towards the other end of the path.

    Returns
    -------
    a : (..., M) complex, M = rows * cols, element order row-major in (i, j).
    """
    d = np.asarray(directions, dtype=float)
    return np.exp(2j * np.pi * (d @ array.positions().T))


def steering_from_frequencies(array: ArrayConfig, nu: ArrayLike) -> CArray:
    """Steering vectors of spatial frequencies: a[(i, j)] = exp(j 2π s (i' ν_1 + j' ν_2)).

    Equal to ``steering(array, direction(array, nu))`` for |ν| ≤ 1, and defined for any ν.

    Parameters
    ----------
    nu : (..., 2) spatial frequencies [cycles per wavelength of aperture].

    Returns
    -------
    a : (..., M) complex.
    """
    nu = np.asarray(nu, dtype=float)
    return np.exp(2j * np.pi * (nu @ element_coordinates(array).T))


def spatial_frequencies(array: ArrayConfig, directions: ArrayLike) -> Array:
    """ν = (a_1ᵀ d, a_2ᵀ d) of directions in the device frame.

    Parameters
    ----------
    directions : (..., 3) unit directions.

    Returns
    -------
    nu : (..., 2) [1]; |ν| ≤ 1, with equality for directions in the array plane.
    """
    return np.asarray(directions, dtype=float) @ np.asarray(array.axes, dtype=float).T


def direction(array: ArrayConfig, nu: ArrayLike) -> Array:
    """The unit direction on the array's facing side with spatial frequencies ν.

    .. math:: d = \\nu_1 a_1 + \\nu_2 a_2 + \\sqrt{1 - |\\nu|^2}\\, b,

    with b the boresight.  ν outside the unit disc (an estimate beyond endfire) is first scaled
    onto the circle |ν| = 1, giving a direction in the array plane.

    Parameters
    ----------
    nu : (..., 2) spatial frequencies.

    Returns
    -------
    d : (..., 3) unit directions.
    """
    nu = np.asarray(nu, dtype=float)
    norm = np.linalg.norm(nu, axis=-1, keepdims=True)
    outside = norm >= 1.0
    nu = np.where(outside, nu / np.maximum(norm, 1e-300), nu)
    w = np.where(outside, 0.0, np.sqrt(np.maximum(0.0, 1.0 - np.sum(nu**2, axis=-1, keepdims=True))))
    a = np.asarray(array.axes, dtype=float)
    return nu @ a + w * np.asarray(array.boresight, dtype=float)


def angles(array: ArrayConfig, nu: ArrayLike) -> tuple[Array, Array]:
    """Azimuth and elevation [rad] of :func:`direction` (``model.geometry.az_el``).

    Returns
    -------
    az : (...) in (-π, π].
    el : (...) in [-π/2, π/2].
    """
    ae, _ = az_el(direction(array, nu))
    return ae[..., 0], ae[..., 1]


def frequencies_of_angles(array: ArrayConfig, az: ArrayLike, el: ArrayLike) -> tuple[Array, Array]:
    """ν(az, el) = A u(az, el) and its Jacobian ∂ν/∂(az, el), with A = [a_1; a_2].

    Returns
    -------
    nu : (..., 2) [1].
    jac : (..., 2, 2) [1/rad], columns ∂/∂az and ∂/∂el.
    """
    u, du = unit_vector(az, el)
    a = np.asarray(array.axes, dtype=float)
    return u @ a.T, a @ du
