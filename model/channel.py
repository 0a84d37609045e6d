"""The measurement function h: channel parameters of a path and their Jacobians (docs/model.md §LOS,
§Surface, §Point scatterer).

z = [tau, aoa_az, aoa_el, aod_az, aod_el]: TOA expressed in metres (clock bias added), AOA in the
vehicle frame (azimuth relative to the heading), AOD in the BS (world) frame.  Every function takes
leading batch dimensions and returns the Jacobians w.r.t. the landmark position (..., 5, 3) and the
estimated state [x, y, heading, clock_bias] (..., 5, 4).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.environment import incidence_point
from slam5g.model.geometry import az_el, azimuth_elevation, norm, norm_and_gradient, wrap
from slam5g.model.vehicle import CLOCK_BIAS, HEADING

Array = NDArray[np.float64]

CHANNEL_SIZE = 5
CHANNEL_FIELDS = ("tau", "aoa_az", "aoa_el", "aod_az", "aod_el")


def _chain(d_angles_dw: Array, dw: Array | float) -> Array:
    """d_angles/dw · dw, where ``dw`` is a Jacobian (..., 3, 3) or a scalar s for s I."""
    return d_angles_dw @ dw if isinstance(dw, np.ndarray) else d_angles_dw * dw


def _assemble(
    state: Array,
    path_length: Array,
    dlength_dlm: Array,
    dlength_dp: Array,
    w_arrival: Array,
    dwa_dlm: Array | float,
    dwa_dp: Array | float,
    w_departure: Array,
    dwd_dlm: Array | float,
    dwd_dp: Array | float | None,
    wrt_state: bool = True,
) -> tuple[Array, Array, Array | None]:
    """Stack TOA, AOA and AOD of a path from its geometry, with the chain rule.

    ``w_arrival`` is the world-frame direction the path arrives from (vehicle towards its last
    bounce), ``w_departure`` the direction it leaves the BS in.  Derivatives are w.r.t. the
    landmark (``*_dlm``) and the vehicle position p = [x, y, z] (``*_dp``); a direction's
    derivative is a (..., 3, 3) Jacobian or a scalar s for s I (the identity's multiples need
    no matrix product).  Without ``wrt_state`` the state Jacobian is None (not computed).
    """
    shape = np.broadcast_shapes(state.shape[:-1], path_length.shape)
    aoa, daoa_dw = az_el(w_arrival)
    aod, daod_dw = az_el(w_departure)
    z = _parameters(state, path_length, aoa, aod, shape)
    dz_dlm = np.empty(shape + (5, 3))
    dz_dlm[..., 0, :] = dlength_dlm
    dz_dlm[..., 1:3, :] = _chain(daoa_dw, dwa_dlm)
    dz_dlm[..., 3:5, :] = _chain(daod_dw, dwd_dlm)
    if not wrt_state:
        return z, dz_dlm, None
    dz_dstate = np.zeros(shape + (5, 4))
    # the height z is known: only d/dx and d/dy of the vehicle position
    dz_dstate[..., 0, 0:2] = dlength_dp[..., 0:2]
    dz_dstate[..., 1:3, 0:2] = _chain(daoa_dw, dwa_dp)[..., 0:2]
    dz_dstate[..., 3:5, 0:2] = _chain(daod_dw, dwd_dp)[..., 0:2]
    dz_dstate[..., 1, 2] = -1.0  # aoa_az = az(w) - heading
    dz_dstate[..., 0, 3] = 1.0  # tau includes the clock bias
    return z, dz_dlm, dz_dstate


def _parameters(state: Array, path_length: Array, aoa: Array, aod: Array, shape: tuple[int, ...]) -> Array:
    """z (shape + (5,)) of a path of ``path_length`` [m] with world-frame arrival and departure
    angles ``aoa``, ``aod`` (..., 2): the TOA with the clock bias, the AOA relative to the heading."""
    z = np.empty(shape + (5,))
    z[..., 0] = path_length + state[..., CLOCK_BIAS]
    z[..., 1] = wrap(aoa[..., 0] - state[..., HEADING])
    z[..., 2] = aoa[..., 1]
    z[..., 3:5] = aod
    return z


def los_channel(state: ArrayLike, bs: ArrayLike, wrt_state: bool = True) -> tuple[Array, Array, Array | None]:
    """Channel parameters of the line-of-sight path (type BS).

    tau = ||b - p|| + B; AOD = az/el(p - b); AOA = az/el(R_z(alpha)^T (b - p)).

    Parameters
    ----------
    state : (..., 7) vehicle state.
    bs : (..., 3) base-station position [m].
    wrt_state : also the Jacobian w.r.t. the state (else None: the map update needs only the
        landmark's).

    Returns
    -------
    z : (..., 5); dz_dbs : (..., 5, 3); dz_dstate : (..., 5, 4).
    """
    s = np.asarray(state, dtype=float)
    b = np.asarray(bs, dtype=float)
    w = b - s[..., 0:3]
    length, grad = norm_and_gradient(w)
    return _assemble(s, length, grad, -grad, w, 1.0, -1.0, -w, -1.0, 1.0, wrt_state)


def los_path(state: ArrayLike, bs: ArrayLike) -> Array:
    """The channel parameters z (..., 5) of :func:`los_channel` alone, without the Jacobians
    (the same operations on the same values)."""
    s = np.asarray(state, dtype=float)
    w = np.asarray(bs, dtype=float) - s[..., 0:3]
    length = norm(w)
    shape = np.broadcast_shapes(s.shape[:-1], length.shape)
    return _parameters(s, length, azimuth_elevation(w), azimuth_elevation(-w), shape)


def surface_channel(
    va: ArrayLike, state: ArrayLike, bs: ArrayLike, wrt_state: bool = True
) -> tuple[Array, Array, Array | None]:
    """Channel parameters of the specular path off a surface (types SM, MR, VR).

    Paper §II-D and eq. ``reflection point``: with x0 the incidence point,
    tau = ||v - p|| + B, AOA = az/el(R_z(alpha)^T (v - p)), AOD = az/el(x0 - b).

    Parameters
    ----------
    va : (..., 3) virtual anchor [m].
    state : (..., 7) vehicle state [x, y, z, heading, speed, turn_rate, clock_bias].
    bs : (3,) base-station position [m].
    wrt_state : also the Jacobian w.r.t. the state (else None: the map update needs only the
        landmark's).

    Returns
    -------
    z : (..., 5) [tau, aoa_az, aoa_el, aod_az, aod_el] (m, rad).
    dz_dva : (..., 5, 3)
    dz_dstate : (..., 5, 4) w.r.t. the estimated part [x, y, heading, clock_bias].
    """
    s = np.asarray(state, dtype=float)
    v = np.asarray(va, dtype=float)
    b = np.asarray(bs, dtype=float)
    p = s[..., 0:3]
    w = v - p
    length, grad = norm_and_gradient(w)
    x0, dx0_dv, dx0_dp = incidence_point(v, p, b, wrt_state)
    return _assemble(s, length, grad, -grad, w, 1.0, -1.0, x0 - b, dx0_dv, dx0_dp, wrt_state)


def scatter_channel(
    point: ArrayLike, state: ArrayLike, bs: ArrayLike, wrt_state: bool = True
) -> tuple[Array, Array, Array | None]:
    """Channel parameters of a single-bounce path off a point scatterer q (type SP).

    tau = ||q - b|| + ||q - p|| + B; AOD = az/el(q - b); AOA = az/el(R_z(alpha)^T (q - p)).
    Also the noise-free channel of a diffuse path off a scatter point of a rough surface.

    Parameters
    ----------
    point : (..., 3) scatter point [m].
    state : (..., 7) vehicle state.
    bs : (3,) base-station position [m].
    wrt_state : also the Jacobian w.r.t. the state (else None: the map update needs only the
        landmark's).

    Returns
    -------
    z : (..., 5); dz_dpoint : (..., 5, 3); dz_dstate : (..., 5, 4).
    """
    s = np.asarray(state, dtype=float)
    q = np.asarray(point, dtype=float)
    b = np.asarray(bs, dtype=float)
    w_a = q - s[..., 0:3]
    w_d = q - b
    len_a, grad_a = norm_and_gradient(w_a)
    len_d, grad_d = norm_and_gradient(w_d)
    return _assemble(s, len_a + len_d, grad_a + grad_d, -grad_a, w_a, 1.0, -1.0, w_d, 1.0, 0.0, wrt_state)


def channel(
    landmark_type: str, landmark: ArrayLike, state: ArrayLike, bs: ArrayLike, wrt_state: bool = True
) -> tuple[Array, Array, Array | None]:
    """h(x_LM, s) of the first (specular) path of a landmark of any type, with Jacobians (the
    state's only with ``wrt_state``).

    ``landmark`` is the BS position for type BS, the VA for SM/MR/VR, the point for SP.
    """
    if landmark_type == "BS":
        return los_channel(state, landmark, wrt_state)
    if landmark_type in ("SM", "MR", "VR"):
        return surface_channel(landmark, state, bs, wrt_state)
    if landmark_type == "SP":
        return scatter_channel(landmark, state, bs, wrt_state)
    raise ValueError(f"channel: landmark type {landmark_type!r}, expected one of BS, SM, MR, VR, SP")
