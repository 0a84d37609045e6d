"""The environment: landmark types, surfaces as virtual anchors, incidence points and visibility.

A surface is represented by its virtual anchor (VA) v, the mirror image of the base station b in
the surface (paper §II-B).  The surface plane is the perpendicular bisector of b and v:

.. math:: x_e = (b + v) / 2, \\quad n = (v - b) / \\|v - b\\|,

with the normal n pointing from the BS side *through* the surface (docs/conventions.md §Surface
normal and d̂ sign; the paper writes e = -n, which only flips the sign of the distance d̂).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.geometry import inner, norm

Array = NDArray[np.float64]

SurfaceType = Literal["SM", "MR", "VR"]
LandmarkType = Literal["BS", "SM", "MR", "VR", "SP"]
#: Surface roughness types (paper §IV-A): smooth, medium rough, very rough.
SURFACE_TYPES: tuple[str, ...] = ("SM", "MR", "VR")
#: Every landmark type of the likelihood table: the BS, the surfaces and point scatterers.
LANDMARK_TYPES: tuple[str, ...] = ("BS", "SM", "MR", "VR", "SP")


Vector3 = tuple[float, float, float]


@dataclass(frozen=True)
class Surface:
    """A reflecting surface: its roughness type and virtual anchor [m], and optionally its physics.

    The optional fields describe the rough surface to the physical layer's path source
    (``slam5g.phy.geometric``); ``None`` takes the default there (the type's roughness, a
    rectangle around the BS's foot on the plane, the configured number of diffuse points).  The
    estimators see only ``type`` and ``virtual_anchor``.

    Attributes
    ----------
    type : the roughness type, SM, MR or VR (paper §IV-A).
    virtual_anchor : v, the mirror image of the BS in the surface [m].
    roughness : (S, R, alpha_R): the scattered and the specularly reflected *power* fractions of the
        incident power (S, R >= 0, S + R <= 1, the rest absorbed) and the width parameter
        alpha_R >= 0 of the scattering lobe, larger is narrower (paper §II-B).
    extent : (corner, edge_1, edge_2) [m]: the finite rectangle {corner + a edge_1 + c edge_2 :
        a, c in [0, 1]} of the surface plane; edge_1 and edge_2 orthogonal, both in the plane.
    diffuse_points : how many diffuse scatter points represent the surface per step.
    """

    type: str
    virtual_anchor: Vector3
    roughness: Vector3 | None = None
    extent: tuple[Vector3, Vector3, Vector3] | None = None
    diffuse_points: int | None = None


@dataclass(frozen=True)
class Scatterer:
    """A point scatterer (type SP) at ``position`` [m]."""

    position: tuple[float, float, float]


def surface_plane(va: ArrayLike, bs: ArrayLike) -> tuple[Array, Array]:
    """A point on the surface and its unit normal: x_e = (b + v)/2, n = (v - b)/||v - b||.

    Parameters
    ----------
    va : (..., 3) virtual anchor [m].
    bs : (3,) base station [m].

    Returns
    -------
    x_e : (..., 3) [m]
    n : (..., 3) unit normal, pointing from the BS side through the surface.
    """
    va = np.asarray(va, dtype=float)
    bs = np.asarray(bs, dtype=float)
    d = va - bs
    return 0.5 * (va + bs), d / norm(d)[..., None]


def virtual_anchor_from_plane(point: ArrayLike, normal: ArrayLike, bs: ArrayLike) -> Array:
    """The VA of the plane through ``point`` with normal ``normal``: the mirror image of b.

    .. math:: v = b - 2\\,(\\hat n^T (b - x))\\,\\hat n, \\quad \\hat n = n / \\|n\\|.

    The inverse of :func:`surface_plane` (up to the choice of point and normal sign).
    """
    point = np.asarray(point, dtype=float)
    normal = np.asarray(normal, dtype=float)
    bs = np.asarray(bs, dtype=float)
    n = normal / norm(normal)[..., None]
    offset = inner(n, bs - point)[..., None]
    return bs - 2.0 * offset * n


def signed_distance(point: ArrayLike, va: ArrayLike, bs: ArrayLike) -> Array:
    """n^T (x - x_e): negative on the BS side of the surface, positive behind it [m]."""
    x_e, n = surface_plane(va, bs)
    return inner(n, np.asarray(point, dtype=float) - x_e)


def incidence_point(
    va: ArrayLike, position: ArrayLike, bs: ArrayLike, wrt_position: bool = True
) -> tuple[Array, Array, Array | None]:
    """Incidence point of the specular path and its Jacobians (paper eq. ``reflection point``).

    .. math:: x_0 = v + t\\,(p - v), \\quad
              t = \\frac{(x_e - v)^T n}{(p - v)^T n} = -\\frac{\\|v - b\\|}{2\\,(p - v)^T n}.

    x_0 is where the line from the vehicle p to the VA v crosses the surface.  The ratio does not
    depend on the sign of n.  Degenerate when p lies on the surface plane extended through v
    ((p - v)^T n = 0, i.e. p as far behind the surface as v): callers check visibility first.

    Parameters
    ----------
    va : (..., 3) virtual anchor [m].
    position : (..., 3) vehicle position [m].
    bs : (3,) base station [m].
    wrt_position : also the Jacobian w.r.t. the position (else None).

    Returns
    -------
    x0 : (..., 3) [m]
    dx0_dva : (..., 3, 3)
    dx0_dposition : (..., 3, 3), or None
    """
    va = np.asarray(va, dtype=float)
    p = np.asarray(position, dtype=float)
    bs = np.asarray(bs, dtype=float)
    d = va - bs
    length = norm(d)
    n = d / length[..., None]
    w = p - va
    a = inner(w, n)
    t = -0.5 * length / a
    x0 = va + t[..., None] * w
    eye = np.eye(3)
    # dt/dp = L / (2 a^2) n^T ;  dt/dv = -n^T / (2a) + L / (2 a^2) da/dv,
    # da/dv = -n^T + w^T (I - n n^T) / L.
    coef = (0.5 * length / a**2)[..., None]
    proj_w = w - a[..., None] * n
    da_dv = -n + proj_w / length[..., None]
    dt_dv = -n / (2.0 * a[..., None]) + coef * da_dv
    dx0_dv = (1.0 - t)[..., None, None] * eye + w[..., :, None] * dt_dv[..., None, :]
    if not wrt_position:
        return x0, dx0_dv, None
    dt_dp = coef * n
    dx0_dp = t[..., None, None] * eye + w[..., :, None] * dt_dp[..., None, :]
    return x0, dx0_dv, dx0_dp


def surface_visible(va: ArrayLike, position: ArrayLike, bs: ArrayLike) -> NDArray[np.bool_]:
    """Whether a surface reflects to the vehicle: the vehicle is on the BS side, n^T(p - x_e) < 0."""
    return signed_distance(position, va, bs) < 0.0


def scatterer_visible(scatterer: ArrayLike, position: ArrayLike, radius: float) -> NDArray[np.bool_]:
    """Whether a point scatterer is visible: within ``radius`` of the vehicle (3-D distance) [m]."""
    d = np.asarray(scatterer, dtype=float) - np.asarray(position, dtype=float)
    return inner(d, d) <= radius**2


def second_order_anchor(va_first: ArrayLike, va_second: ArrayLike, bs: ArrayLike) -> Array:
    """The second-order virtual anchor v_ij of the path BS -> surface i -> surface j -> vehicle.

    The image method: v_ij is the mirror image of the first surface's VA v_i in the plane of the
    second, (x_j, n_j) = :func:`surface_plane` (v_j, b),

    .. math:: v_{ij} = v_i - 2\\,\\big(n_j^T (v_i - x_j)\\big)\\,n_j,

    so that the unfolded path has length ||v_ij - p|| and the path's TOA is ||v_ij - p|| + B, a
    point fixed by the map (the VA of a VA).  Not symmetric: v_ji is the image of v_j in plane i
    (equal to v_ij only for perpendicular planes).

    Parameters
    ----------
    va_first : (..., 3) v_i, the VA of the surface of the first bounce [m].
    va_second : (..., 3) v_j, the VA of the surface of the second bounce [m].
    bs : (3,) or (..., 3) base station b [m].

    Returns
    -------
    v_ij : (..., 3) [m]
    """
    x_e, n = surface_plane(va_second, bs)
    return virtual_anchor_from_plane(x_e, n, va_first)


def second_order_points(
    va_first: ArrayLike, va_second: ArrayLike, position: ArrayLike, bs: ArrayLike
) -> tuple[Array, Array]:
    """The reflection points x_1 (on surface i) and x_2 (on surface j) of the double-specular path.

    Unfolding backwards from the vehicle p: x_2 is where the line from p to v_ij crosses plane j,
    and x_1 where the line from x_2 to v_i crosses plane i.  Plane j is also the perpendicular
    bisector of v_i and v_ij, so both are :func:`incidence_point` crossings:

    .. math:: x_2 = x_0(v_{ij}, p; v_i), \\quad x_1 = x_0(v_i, x_2; b).

    The channel parameters of the path b -> x_1 -> x_2 -> p follow: TOA ||v_ij - p|| + B (the
    unfolded length), AOD az/el(x_1 - b), AOA az/el(x_2 - p) less the heading.  Meaningful where
    :func:`second_order_visible` holds (elsewhere the crossings lie off the segments, or are
    degenerate).

    Parameters
    ----------
    va_first : (..., 3) v_i [m].
    va_second : (..., 3) v_j [m].
    position : (..., 3) vehicle position p [m].
    bs : (3,) or (..., 3) base station b [m].

    Returns
    -------
    x_1 : (..., 3) [m]
    x_2 : (..., 3) [m]
    """
    va_first = np.asarray(va_first, dtype=float)
    v_ij = second_order_anchor(va_first, va_second, bs)
    x_2, _, _ = incidence_point(v_ij, position, va_first, wrt_position=False)
    x_1, _, _ = incidence_point(va_first, x_2, bs, wrt_position=False)
    return x_1, x_2


def second_order_visible(
    va_first: ArrayLike, va_second: ArrayLike, position: ArrayLike, bs: ArrayLike
) -> NDArray[np.bool_]:
    """Whether the double-specular path b -> surface i -> surface j -> p exists for infinite planes.

    With d_k(x) = :func:`signed_distance` (x, v_k, b) (negative on the BS side of plane k), the
    path exists, every leg on the reflecting side of both planes, if and only if

    1. d_j(v_i) < 0: v_i lies on the BS side of plane j, so v_ij lies behind it;
    2. d_j(p) < 0 and d_i(p) < 0: the vehicle is on the BS side of both planes, so the segment
       p -> v_ij crosses plane j at x_2 (:func:`second_order_points`), and the last leg crosses
       neither plane;
    3. d_i(x_2) < 0: x_2 is on the BS side of plane i, so the segment x_2 -> v_i (v_i is behind
       plane i) crosses plane i at x_1.

    The rest follows: x_1 lies between x_2 (on plane j) and v_i, hence d_j(x_1) < 0 by 1, and
    the legs b -> x_1 and x_1 -> x_2 join points on the BS side of both planes.  For i = j
    (v_ii = b) condition 1 fails.  For perpendicular planes v_ij = v_ji, and at most one order
    holds: the plane that the segment p -> v_ij crosses first is that of the last bounce.

    Parameters
    ----------
    va_first, va_second, position, bs : as for :func:`second_order_points`.

    Returns
    -------
    (...,) bool
    """
    p = np.asarray(position, dtype=float)
    order = signed_distance(va_first, va_second, bs) < 0.0
    front = (signed_distance(p, va_second, bs) < 0.0) & (signed_distance(p, va_first, bs) < 0.0)
    ok = order & front
    # the crossings of an impossible path may be degenerate (v_i on plane j: 0/0); ok is False there
    with np.errstate(divide="ignore", invalid="ignore"):
        _, x_2 = second_order_points(va_first, va_second, p, bs)
        return ok & (signed_distance(x_2, va_first, bs) < 0.0)
