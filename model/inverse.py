"""Inverses of the measurement function: a VA from a first path, a scatter point from one path,
and the diffuse distance d̂ (docs/model.md §Diffuse distance; paper §IV-B).

Every function takes leading batch dimensions.  :func:`virtual_anchor_from_path`,
:func:`scatter_point` and :func:`diffuse_distance` return analytic Jacobians w.r.t. the channel
parameters z = [tau, aoa_az, aoa_el, aod_az, aod_el] (..., k, 5) and the estimated state
[x, y, heading, clock_bias] (..., k, 4), d̂ also w.r.t. the VA; :func:`virtual_anchor` and
:func:`scatter_position` the same points without them (the filter's births and d̂ rows need
no Jacobian of the inverse), bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.environment import surface_plane
from slam5g.model.geometry import direction, inner, norm, unit_vector
from slam5g.model.vehicle import CLOCK_BIAS, HEADING

Array = NDArray[np.float64]

#: ||u_D + u_A||^2 is floored here in the scatter-point solve (a LOS-like path has u_D = -u_A).
MIN_DIRECTION_SUM2 = 1e-12

# Columns of the primitive Jacobians: the 5 channel parameters, then x, y, heading, clock bias.
_TAU, _AOA_AZ, _AOA_EL, _AOD_AZ, _AOD_EL, _X, _Y, _HEADING, _BIAS = range(9)


@dataclass(frozen=True)
class _Rays:
    """The rays of one path: world-frame arrival and departure directions and the path length.

    Each ``d*`` is the Jacobian w.r.t. the 9 primitive variables [z (5), x, y, heading, B].
    """

    position: Array
    dposition: Array
    arrival: Array
    darrival: Array
    departure: Array
    ddeparture: Array
    length: Array
    dlength: Array


def _directions(z: Array, s: Array) -> tuple[Array, Array, Array, Array]:
    """World-frame arrival and departure unit vectors u_A, u_D and their derivatives (..., 3, 2)."""
    u_a, du_a = unit_vector(_arrival_azimuth(z, s), z[..., 2])
    u_d, du_d = unit_vector(z[..., 3], z[..., 4])
    return u_a, du_a, u_d, du_d


def _arrival_azimuth(z: Array, s: Array) -> Array:
    """The world-frame azimuth of the arrival: the AOA's plus the heading."""
    return z[..., 1] + s[..., HEADING]


def _rays(z: ArrayLike, state: ArrayLike) -> _Rays:
    z = np.asarray(z, dtype=float)
    s = np.asarray(state, dtype=float)
    shape = np.broadcast_shapes(z.shape[:-1], s.shape[:-1])
    u_a, du_a, u_d, du_d = _directions(z, s)
    darrival = np.zeros(shape + (3, 9))
    darrival[..., _AOA_AZ] = du_a[..., 0]
    darrival[..., _AOA_EL] = du_a[..., 1]
    darrival[..., _HEADING] = du_a[..., 0]
    ddeparture = np.zeros(shape + (3, 9))
    ddeparture[..., _AOD_AZ] = du_d[..., 0]
    ddeparture[..., _AOD_EL] = du_d[..., 1]
    dposition = np.zeros(shape + (3, 9))
    dposition[..., 0, _X] = 1.0
    dposition[..., 1, _Y] = 1.0
    dlength = np.zeros(shape + (9,))
    dlength[..., _TAU] = 1.0
    dlength[..., _BIAS] = -1.0
    return _Rays(
        position=np.broadcast_to(s[..., 0:3], shape + (3,)),
        dposition=dposition,
        arrival=np.broadcast_to(u_a, shape + (3,)),
        darrival=darrival,
        departure=np.broadcast_to(u_d, shape + (3,)),
        ddeparture=ddeparture,
        length=np.broadcast_to(z[..., 0] - s[..., CLOCK_BIAS], shape),
        dlength=dlength,
    )


def _split(jac: Array) -> tuple[Array, Array]:
    """Split a (..., 9) primitive Jacobian into (..., 5) w.r.t. z and (..., 4) w.r.t. the state."""
    return jac[..., :5], jac[..., 5:]


def virtual_anchor_from_path(
    z: ArrayLike, state: ArrayLike, toa_bias: ArrayLike = 0.0
) -> tuple[Array, Array, Array]:
    """The VA seen by a first path: v = p + (tau - B - bias) u_A (docs/model.md §VA from a first path).

    u_A = u(aoa_az + heading, aoa_el) is the world-frame arrival direction.  Exact for a
    noise-free specular path of :func:`slam5g.model.channel.surface_channel` when ``toa_bias`` is that
    path's TOA bias (the first-path bias of its type, docs/likelihood.md §Table I).

    Parameters
    ----------
    z : (..., 5) first path.
    state : (..., 7) vehicle state.
    toa_bias : (...) TOA bias of the surface type [m].

    Returns
    -------
    va : (..., 3) [m]; dva_dz : (..., 3, 5); dva_dstate : (..., 3, 4).
    """
    rays = _rays(z, state)
    r = rays.length - np.asarray(toa_bias, dtype=float)
    va = _along_arrival(rays.position, r, rays.arrival)
    jac = (
        rays.dposition
        + rays.arrival[..., :, None] * rays.dlength[..., None, :]
        + r[..., None, None] * rays.darrival
    )
    return (va, *_split(jac))


def _along_arrival(position: Array, r: Array, u_a: Array) -> Array:
    """p + r u_A."""
    return position + r[..., None] * u_a


def virtual_anchor(z: ArrayLike, state: ArrayLike, toa_bias: ArrayLike = 0.0) -> Array:
    """The VA of :func:`virtual_anchor_from_path` (..., 3) [m], without the Jacobians."""
    z = np.asarray(z, dtype=float)
    s = np.asarray(state, dtype=float)
    u_a = direction(_arrival_azimuth(z, s), z[..., 2])
    r = z[..., 0] - s[..., CLOCK_BIAS] - np.asarray(toa_bias, dtype=float)
    shape = np.broadcast_shapes(z.shape[:-1], s.shape[:-1])
    return _along_arrival(np.broadcast_to(s[..., 0:3], shape + (3,)), r, u_a)


@dataclass(frozen=True)
class _Solve:
    """The least-squares solve of :func:`scatter_point`: g, c, the floored gᵀg, whether it is
    above the floor, gᵀc, d_1 and x̂."""

    g: Array
    c: Array
    den: Array
    free: Array
    gc: Array
    d1: Array
    x_hat: Array


def _solve(position: Array, r: Array, u_a: Array, u_d: Array, b: Array) -> _Solve:
    """The least-squares scatter point of :func:`scatter_point`: g = u_D + u_A,
    c = p - b + r u_A, d_1 = gᵀc / max(gᵀg, ε), x̂ = ½ (b + p + d_1 u_D + (r - d_1) u_A)."""
    g = u_d + u_a
    c = position - b + r[..., None] * u_a
    g2 = inner(g, g)
    free = g2 > MIN_DIRECTION_SUM2
    den = np.where(free, g2, MIN_DIRECTION_SUM2)
    gc = inner(g, c)
    d1 = gc / den
    x_hat = 0.5 * (b + position + d1[..., None] * u_d + (r - d1)[..., None] * u_a)
    return _Solve(g, c, den, free, gc, d1, x_hat)


def scatter_position(z: ArrayLike, state: ArrayLike, bs: ArrayLike) -> Array:
    """The scatter point x̂ of :func:`scatter_point` (..., 3) [m], without the Jacobians."""
    z = np.asarray(z, dtype=float)
    s = np.asarray(state, dtype=float)
    u_a, u_d = direction(_arrival_azimuth(z, s), z[..., 2]), direction(z[..., 3], z[..., 4])
    shape = np.broadcast_shapes(z.shape[:-1], s.shape[:-1])
    r = np.broadcast_to(z[..., 0] - s[..., CLOCK_BIAS], shape)
    return _solve(np.broadcast_to(s[..., 0:3], shape + (3,)), r, u_a, u_d, np.asarray(bs, dtype=float)).x_hat


def scatter_point(z: ArrayLike, state: ArrayLike, bs: ArrayLike) -> tuple[Array, Array, Array]:
    """Scatter point x̂(z, s) of a single-bounce path, least-squares form (docs/model.md §Scatter point).

    With r = tau - B, u_D = u(aod_az, aod_el) and u_A the world arrival direction, the scatterer
    satisfies b + d_1 u_D = p + (r - d_1) u_A.  With g = u_D + u_A and c = p - b + r u_A,

    .. math:: d_1 = \\frac{g^T c}{\\max(g^T g, \\epsilon)}, \\quad
              \\hat x = \\tfrac12\\,(b + d_1 u_D + p + (r - d_1) u_A),

    the midpoint of the two rays' points at the least-squares d_1.  Exact on noise-free
    single-bounce data; a delay that is too long moves x̂ away from the vehicle and the BS, i.e.
    behind the surface.  For a LOS-like path (u_D = -u_A, g = 0) the floor
    ``epsilon = MIN_DIRECTION_SUM2`` keeps d_1 finite.

    Parameters
    ----------
    z : (..., 5) path.
    state : (..., 7) vehicle state.
    bs : (3,) base station [m].

    Returns
    -------
    x_hat : (..., 3) [m]; dx_dz : (..., 3, 5); dx_dstate : (..., 3, 4).
    """
    rays = _rays(z, state)
    u_a, u_d, r = rays.arrival, rays.departure, rays.length
    solve = _solve(rays.position, r, u_a, u_d, np.asarray(bs, dtype=float))
    g, c, den, gc, d1 = solve.g, solve.c, solve.den, solve.gc, solve.d1
    dg = rays.ddeparture + rays.darrival
    dc = rays.dposition + u_a[..., :, None] * rays.dlength[..., None, :] + r[..., None, None] * rays.darrival
    dgc = np.einsum("...i,...ij->...j", g, dc) + np.einsum("...i,...ij->...j", c, dg)
    dg2 = 2.0 * np.einsum("...i,...ij->...j", g, dg)
    dd1 = dgc / den[..., None] - np.where(solve.free, gc / den**2, 0.0)[..., None] * dg2
    jac = 0.5 * (
        rays.dposition
        + (u_d - u_a)[..., :, None] * dd1[..., None, :]
        + d1[..., None, None] * rays.ddeparture
        + u_a[..., :, None] * rays.dlength[..., None, :]
        + (r - d1)[..., None, None] * rays.darrival
    )
    return (solve.x_hat, *_split(jac))


def diffuse_distance(
    z: ArrayLike, state: ArrayLike, va: ArrayLike, bs: ArrayLike
) -> tuple[Array, Array, Array, Array]:
    """Signed distance d̂ of a path's scatter point from a surface (paper §IV-B, docs/conventions.md §Surface
    normal and d̂ sign).

    .. math:: \\hat d(z, s, v) = n^T(\\hat x(z, s) - x_e), \\quad x_e = (b + v)/2, \\quad
              n = (v - b)/\\|v - b\\|.

    Zero for the specular path of the surface, positive for points behind it.  This is the
    paper's compressed measurement, not a density in z: the likelihood uses p(d̂ | m) without the
    Jacobian |∂d̂/∂z| (docs/likelihood.md §The d̂ term).

    Parameters
    ----------
    z : (..., 5) path.
    state : (..., 7) vehicle state.
    va : (..., 3) virtual anchor of the surface [m].
    bs : (3,) base station [m].

    Returns
    -------
    d : (...) [m]; dd_dz : (..., 5); dd_dstate : (..., 4); dd_dva : (..., 3).
    """
    x_hat, dx_dz, dx_ds = scatter_point(z, state, bs)
    v = np.asarray(va, dtype=float)
    x_e, n = surface_plane(v, bs)
    length = norm(v - np.asarray(bs, dtype=float))
    offset = x_hat - x_e
    d = inner(n, offset)
    dd_dz = np.einsum("...i,...ij->...j", n, dx_dz)
    dd_ds = np.einsum("...i,...ij->...j", n, dx_ds)
    dd_dva = (offset - d[..., None] * n) / length[..., None] - 0.5 * n
    return d, dd_dz, dd_ds, dd_dva
