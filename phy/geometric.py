"""The geometric rough-surface path source (docs/phy.md §Paths; paper §II-B, §II-C, §IV-A).

One call gives the propagation paths of one step as a :class:`~slam5g.phy.paths.PathSet`:

- the LOS path, |g|² = (λ / (4π d))², d = ‖b − p‖;
- per visible surface, the specular path off its incidence point x_0 (when x_0 lies on the
  surface's extent), |g|² = R (λ / (4π ‖v − p‖))²;
- per visible rough surface (S > 0), N_d diffuse paths off random points x_k of the extent, each
  a surface element of area ΔA_k seen through the bistatic radar equation with the
  effective-roughness scattering pattern f_s (Degli-Esposti et al., IEEE TAP 2007):

  .. math:: |g_k|^2 = S\\, f_s(k_i, k_s) \\cos\\theta_i\\, \\Delta A_k\\,
            \\frac{\\lambda^2}{(4\\pi)^2 d_{1k}^2 d_{2k}^2},
            \\quad d_{1k} = \\|x_k - b\\|, \\; d_{2k} = \\|p - x_k\\|;

- per visible point scatterer, |g|² = σ λ² / ((4π)³ d_1² d_2²), σ the radar cross-section.

Powers are relative to the transmit power, for isotropic unit-gain elements; the array gains
belong to the signal model.  Channel parameters come from :mod:`slam5g.model.channel` (the LOS,
surface and scatter-point h), so the path source and the filter share one geometry.

S and R are *power* fractions of the incident power (S + R <= 1, the rest absorbed); in the
amplitude form of the effective-roughness model that is S_a² = S / (S + R), |Γ|² = S + R.  Every
gain has a uniform random phase drawn afresh at each call, and the diffuse points are redrawn at
each call ("scatter points are generated independently", paper §IV-A).  Neglected: multiple
bounces, diffraction (the specular path ends sharply at the extent's edge, with no Fresnel-zone
taper), polarisation (the scalar power of the model is used, i.e. both receive polarisations
summed), shadowing of one surface by another, the ground, element patterns, and the near field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr, ndtri, roots_legendre

from slam5g.model.channel import los_channel, scatter_channel, surface_channel
from slam5g.model.environment import (
    Surface,
    incidence_point,
    scatterer_visible,
    surface_plane,
    surface_visible,
)
from slam5g.model.scenario import Scenario
from slam5g.phy.config import PhyConfig
from slam5g.phy.paths import BS_SOURCE, DIFFUSE, LOS, SCATTERED, SPECULAR, PathSet

Array = NDArray[np.float64]
Vector3 = tuple[float, float, float]
Extent = tuple[Vector3, Vector3, Vector3]

#: The paper's roughness per surface type (§IV-A): (S, R, alpha_R), S and R power fractions.
DEFAULT_ROUGHNESS: Mapping[str, Vector3] = MappingProxyType(
    {"SM": (0.0, 0.8, 100.0), "MR": (0.4, 0.6, 4.0), "VR": (0.8, 0.0, 0.0)}
)
#: Width along the plane's horizontal direction and height [m] of the default extent.
DEFAULT_EXTENT_SIZE = (200.0, 80.0)
#: Share of a surface's diffuse points drawn uniformly on the extent; the rest come from the
#: truncated Gaussian around the incidence point.  It bounds every weight: ΔA_k <= A / (share N_d).
UNIFORM_SHARE = 0.2
#: Nodes of the tabulated directive normalisation F_alpha(θ_i), uniform in θ_i on [0, π/2], and of
#: the Gauss–Legendre rule that computes each value.
NORMALISATION_NODES = 1025
QUADRATURE_NODES = 256
#: log(1e-300): a lobe value below it is taken as zero.
LOG_TINY = math.log(1e-300)
#: Floor on the distances of the radar equation [m]: keeps a diffuse point right under a vehicle
#: that touches the surface plane finite.
MIN_DISTANCE = 1e-9


def surface_roughness(surface: Surface) -> Vector3:
    """(S, R, alpha_R) of a surface: its own ``roughness``, else :data:`DEFAULT_ROUGHNESS` of its type."""
    return surface.roughness if surface.roughness is not None else DEFAULT_ROUGHNESS[surface.type]


def default_extent(va: ArrayLike, bs: ArrayLike) -> Extent:
    """The extent of a surface that gives none: a 200 m x 80 m rectangle centred on x_e.

    With x_e = (b + v)/2 (the foot of the BS on the plane) and n the plane's normal,

    .. math:: e_1 = \\frac{\\hat z \\times n}{\\|\\hat z \\times n\\|}, \\quad e_2 = n \\times e_1,
              \\quad \\text{corner} = x_e - 100\\,e_1 - 40\\,e_2,

    edges 200 e_1 and 80 e_2: e_1 is the plane's horizontal direction, e_2 the in-plane direction
    orthogonal to it (straight up for a vertical wall, so the paper's walls span 200 m along the
    wall and heights 0 … 80 m around the BS at 40 m).  A horizontal plane (n = ±ẑ) takes e_1 = x̂.
    The paper does not give the size of its walls; the diffuse power depends on it.

    Parameters
    ----------
    va : (3,) virtual anchor [m].
    bs : (3,) base station [m].

    Returns
    -------
    (corner, edge_1, edge_2) [m].
    """
    try:
        return _default_extent(va, bs)  # type: ignore[arg-type]
    except TypeError:  # arrays and lists do not hash
        return _default_extent(_vector3(va), _vector3(bs))


def _vector3(x: ArrayLike) -> Vector3:
    a, b, c = (float(v) for v in np.asarray(x, dtype=float).reshape(3))
    return (a, b, c)


@lru_cache(maxsize=256)
def _default_extent(va: Vector3, bs: Vector3) -> Extent:
    x_e, n = surface_plane(va, bs)
    e1 = np.cross([0.0, 0.0, 1.0], n)
    if np.linalg.norm(e1) < 1e-9:
        e1 = np.array([1.0, 0.0, 0.0])
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    width, height = DEFAULT_EXTENT_SIZE
    corner = x_e - 0.5 * width * e1 - 0.5 * height * e2
    return (_vector3(corner), _vector3(width * e1), _vector3(height * e2))


def surface_extent(surface: Surface, bs: ArrayLike) -> Extent:
    """The surface's own ``extent``, else :func:`default_extent`."""
    if surface.extent is not None:
        return surface.extent
    return default_extent(surface.virtual_anchor, bs)


def _rectangle(extent: Extent) -> tuple[Array, Array, Array]:
    """corner (3,), the unit edge directions (2, 3) and the edge lengths (2,) of an extent."""
    try:
        return _rectangle_of(extent)
    except TypeError:  # arrays and lists do not hash
        return _rectangle_of(tuple(_vector3(v) for v in extent))  # type: ignore[arg-type]


@lru_cache(maxsize=256)
def _rectangle_of(extent: Extent) -> tuple[Array, Array, Array]:
    corner, e1, e2 = (np.asarray(v, dtype=float) for v in extent)
    size = np.array([np.linalg.norm(e1), np.linalg.norm(e2)])
    basis = np.stack([e1 / size[0], e2 / size[1]])
    for a in (corner, basis, size):
        a.flags.writeable = False
    return corner, basis, size


def extent_coordinates(points: ArrayLike, extent: Extent) -> Array:
    """In-plane coordinates of points on an extent: (a, c) = ((x − corner)ᵀ ê_1, (x − corner)ᵀ ê_2).

    Parameters
    ----------
    points : (..., 3) [m].
    extent : (corner, edge_1, edge_2) [m].

    Returns
    -------
    (..., 2) [m]; a point of the rectangle has 0 <= a <= ‖edge_1‖ and 0 <= c <= ‖edge_2‖.
    """
    corner, basis, _ = _rectangle(extent)
    return (np.asarray(points, dtype=float) - corner) @ basis.T


def inside_extent(points: ArrayLike, extent: Extent) -> NDArray[np.bool_]:
    """Whether points (..., 3) of the plane lie on the rectangle (edges included, to 1e-9 relative)."""
    _, _, size = _rectangle(extent)
    ac = extent_coordinates(points, extent)
    tol = 1e-9 * size
    return np.all((ac >= -tol) & (ac <= size + tol), axis=-1)


def _lobe(cos_psi: Array, alpha: float) -> Array:
    """((1 + cos ψ)/2)^α as exp(α log(·)), set to 0 below 1e-300 (no subnormal numbers)."""
    log = alpha * np.log(np.maximum((1.0 + np.clip(cos_psi, -1.0, 1.0)) / 2.0, 1e-300))
    return np.where(log > LOG_TINY, np.exp(np.maximum(log, LOG_TINY)), 0.0)


@lru_cache(maxsize=1)
def _nodes() -> tuple[Array, Array]:
    """The Gauss–Legendre nodes and weights of QUADRATURE_NODES points on [0, π] (computed once)."""
    x, w = roots_legendre(QUADRATURE_NODES)  # no eigensolver: threaded BLAS is slow under load
    return 0.5 * math.pi * (x + 1.0), 0.5 * math.pi * w


@lru_cache(maxsize=64)
def _normalisation_table(alpha: float) -> tuple[Array, Array]:
    """θ_i nodes and F_alpha(θ_i) on them (see :func:`directive_normalisation`)."""
    theta = np.linspace(0.0, 0.5 * math.pi, NORMALISATION_NODES)
    phi, w = _nodes()
    s = np.sin(theta)[:, None]
    cos_i = np.cos(theta)[:, None]
    cos_phi, sin_phi = np.cos(phi), np.sin(phi)
    u = s * cos_phi
    c = cos_phi * cos_i / np.sqrt(np.maximum(1.0 - u**2, 1e-300))
    inside = 1.0 - np.arccos(np.clip(c, -1.0, 1.0)) / math.pi
    band = (_lobe(u, alpha) * inside * s * sin_phi) @ w
    cap = 2.0 / (alpha + 1.0) * (1.0 - ((1.0 + s[:, 0]) / 2.0) ** (alpha + 1.0))
    values = 2.0 * math.pi * (cap + band)
    theta.flags.writeable = False
    values.flags.writeable = False
    return theta, values


def directive_normalisation(cos_theta_i: ArrayLike, alpha: float) -> Array:
    """F_alpha(θ_i) [sr]: the directive lobe integrated over the hemisphere it scatters into.

    .. math:: F_\\alpha(\\theta_i) = \\int_{k_s^T \\nu > 0}
              \\Big(\\frac{1 + k_s^T k_r}{2}\\Big)^{\\alpha} d\\Omega(k_s),

    with ν the unit normal on the incidence side and k_r the specular direction, at θ_i from ν.
    On the cone k_sᵀk_r = u the fraction of the circle above the plane is 1 for u >= sin θ_i,
    0 for u <= −sin θ_i and 1 − arccos(γ)/π between, γ = u cot θ_i / √(1 − u²), so with
    s = sin θ_i

    .. math:: F_\\alpha(\\theta_i) = 2\\pi \\Big[\\frac{2}{\\alpha + 1}
              \\Big(1 - \\big(\\tfrac{1 + s}{2}\\big)^{\\alpha + 1}\\Big)
              + \\int_{-s}^{s} \\Big(\\frac{1 + u}{2}\\Big)^{\\alpha}
              \\Big(1 - \\frac{\\arccos \\gamma(u)}{\\pi}\\Big) du\\Big].

    The band integral is computed with u = s cos ϑ (which makes the integrand smooth at ±s) and
    a QUADRATURE_NODES-point Gauss–Legendre rule in ϑ on [0, π], at NORMALISATION_NODES values of
    θ_i, once per alpha; values in between are interpolated linearly in θ_i.  Checks: θ_i = 0
    gives 4π (1 − 2^{−α−1}) / (α + 1); alpha = 0 gives 2π; grazing incidence keeps exactly half
    of the full-sphere value 4π / (α + 1); integer alpha gives the closed form of Degli-Esposti
    et al. (2007).

    Parameters
    ----------
    cos_theta_i : (...) cosine of the incidence angle (clipped to [0, 1]).
    alpha : alpha_R >= 0.

    Returns
    -------
    (...) F_alpha [sr], > 0.
    """
    theta, values = _normalisation_table(float(alpha))
    angle = np.arccos(np.clip(np.asarray(cos_theta_i, dtype=float), 0.0, 1.0))
    return np.interp(angle, theta, values)


def _pattern(cos_i: Array, cos_s: Array, cos_psi: Array, alpha: float) -> Array:
    if alpha == 0.0:
        return np.maximum(cos_s, 0.0) / math.pi
    lobe = _lobe(cos_psi, alpha)
    return np.where(cos_s > 0.0, lobe / directive_normalisation(cos_i, alpha), 0.0)


def scattering_pattern(incident: ArrayLike, scattered: ArrayLike, normal: ArrayLike, alpha: float) -> Array:
    """f_s(k_i, k_s) [1/sr]: the effective-roughness scattering pattern, ∫_hemisphere f_s dΩ = 1.

    .. math:: f_s = \\begin{cases}
              \\cos\\theta_s / \\pi & \\alpha = 0 \\text{ (Lambertian)} \\\\
              \\big((1 + \\cos\\psi_R)/2\\big)^{\\alpha} / F_\\alpha(\\theta_i) & \\alpha > 0
              \\text{ (directive)}
              \\end{cases}

    with cos θ_i = −k_iᵀν, cos θ_s = k_sᵀν, the specular direction k_r = k_i + 2 cos θ_i ν and
    cos ψ_R = k_sᵀk_r; zero below the surface (cos θ_s <= 0).  Normalised to one over the
    scattering hemisphere, so that S is the fraction of the intercepted power that is scattered
    (energy conservation); F_alpha is :func:`directive_normalisation`.  alpha = 0 is the
    Lambertian pattern, not the directive one with alpha = 0 (which would be uniform, 1/(2π)), as
    PHY's table maps the paper's VR (alpha_R = 0) to Lambertian scattering.

    Parameters
    ----------
    incident : (..., 3) unit propagation direction of the incident wave k_i (from the source).
    scattered : (..., 3) unit direction of the scattered wave k_s (towards the receiver).
    normal : (..., 3) unit normal ν on the side the wave comes from.
    alpha : alpha_R >= 0.

    Returns
    -------
    (...) f_s [1/sr].
    """
    k_i = np.asarray(incident, dtype=float)
    k_s = np.asarray(scattered, dtype=float)
    nu = np.asarray(normal, dtype=float)
    cos_i = -np.sum(k_i * nu, axis=-1)
    cos_s = np.sum(k_s * nu, axis=-1)
    k_r = k_i + 2.0 * cos_i[..., None] * nu
    return _pattern(np.clip(cos_i, 0.0, 1.0), cos_s, np.sum(k_s * k_r, axis=-1), alpha)


def diffuse_intensity(
    points: ArrayLike,
    va: ArrayLike,
    position: ArrayLike,
    bs: ArrayLike,
    scattered_fraction: float,
    alpha: float,
    wavelength: float,
) -> Array:
    """The diffuse power per unit surface area I(x) [1/m²], the integrand of the diffuse power.

    .. math:: I(x) = S\\, f_s(k_i, k_s) \\cos\\theta_i\\, \\frac{\\lambda^2}{(4\\pi)^2 d_1^2 d_2^2},
              \\quad k_i = (x - b)/d_1, \\; k_s = (p - x)/d_2,

    the bistatic radar equation of a surface element dA: incident power density 1/(4π d_1²),
    intercepted cos θ_i dA, a fraction S re-radiated with f_s per steradian, received at d_2 by
    the isotropic aperture λ²/(4π).  ν = −n faces the BS; θ_i and θ_s are measured from it.  A
    point at grazing incidence (cos θ_i = 0) gives 0; distances are floored at MIN_DISTANCE.

    Parameters
    ----------
    points : (..., 3) points of the surface plane [m].
    va : (3,) virtual anchor [m].
    position : (3,) vehicle position p [m], on the BS side of the plane.
    bs : (3,) base station b [m].
    scattered_fraction : S.
    alpha : alpha_R (0: Lambertian).
    wavelength : λ [m].

    Returns
    -------
    (...) I [1/m²].
    """
    x = np.asarray(points, dtype=float)
    b = np.asarray(bs, dtype=float)
    _, n = surface_plane(va, b)
    nu = -n
    w1 = x - b
    d1 = np.maximum(np.linalg.norm(w1, axis=-1), MIN_DISTANCE)
    w2 = np.asarray(position, dtype=float) - x
    d2 = np.maximum(np.linalg.norm(w2, axis=-1), MIN_DISTANCE)
    k_i = w1 / d1[..., None]
    k_s = w2 / d2[..., None]
    cos_i = np.clip(-(k_i @ nu), 0.0, 1.0)
    cos_s = k_s @ nu
    k_r = k_i + 2.0 * cos_i[..., None] * nu
    f_s = _pattern(cos_i, cos_s, np.sum(k_s * k_r, axis=-1), alpha)
    return scattered_fraction * f_s * cos_i * wavelength**2 / ((4.0 * math.pi) ** 2 * d1**2 * d2**2)


def proposal_width(x0: ArrayLike, position: ArrayLike, bs: ArrayLike, alpha: float) -> float:
    """σ [m] of the Gaussian part of the proposal: the footprint of the scattering lobe.

    .. math:: \\sigma = \\frac{d_1 d_2}{d_1 + d_2} \\min\\big(1, \\sqrt{2/\\alpha}\\big),
              \\quad d_1 = \\|x_0 - b\\|, \\; d_2 = \\|p - x_0\\|

    (the second factor 1 for the Lambertian alpha = 0).  Moving a point by ρ across the specular
    ray turns the scattered direction away from the specular one by ψ ≈ ρ (1/d_1 + 1/d_2), and the
    directive lobe ((1 + cos ψ)/2)^α ≈ exp(−α ψ² / 4) has angular std √(2/α); a wide lobe is
    limited by the 1/(d_1² d_2²) of the radar equation instead, on the same scale d_1 d_2/(d_1 + d_2).
    """
    x0 = np.asarray(x0, dtype=float)
    d1 = max(float(np.linalg.norm(x0 - np.asarray(bs, dtype=float))), MIN_DISTANCE)
    d2 = max(float(np.linalg.norm(np.asarray(position, dtype=float) - x0)), MIN_DISTANCE)
    lobe = 1.0 if alpha == 0.0 else min(1.0, math.sqrt(2.0 / alpha))
    return d1 * d2 / (d1 + d2) * lobe


def _truncation(centre: Array, sigma: float, size: Array) -> tuple[Array, Array]:
    """Φ at the rectangle's edges, per axis, for N(centre, σ²)."""
    low = ndtr((0.0 - centre) / sigma)
    high = ndtr((size - centre) / sigma)
    return low, high


def proposal_density(
    points: ArrayLike, extent: Extent, centre: ArrayLike, sigma: float, uniform_share: float
) -> Array:
    """q(x) [1/m²]: the mixture β/A + (1 − β) N_T(x; x_c, σ² I) on the extent.

    N_T is the isotropic in-plane Gaussian around the centre x_c (a point of the rectangle),
    truncated to the rectangle: in extent coordinates (a, c) (:func:`extent_coordinates`) it is
    the product φ((a − a_c)/σ) φ((c − c_c)/σ) / (σ² Z_a Z_c), Z = Φ((L − m)/σ) − Φ(−m/σ) per
    axis.  A is the rectangle's area and β = ``uniform_share``.

    Parameters
    ----------
    points : (..., 3) points of the rectangle [m].
    extent : (corner, edge_1, edge_2) [m].
    centre : (3,) x_c [m], on the rectangle.
    sigma : σ [m] > 0.
    uniform_share : β in [0, 1].

    Returns
    -------
    (...) q [1/m²].
    """
    _, _, size = _rectangle(extent)
    m = extent_coordinates(centre, extent)
    return _density(extent_coordinates(points, extent), m, sigma, size, uniform_share)


def _density(ac: Array, m: Array, sigma: float, size: Array, uniform_share: float) -> Array:
    low, high = _truncation(m, sigma, size)
    r2 = np.sum(((ac - m) / sigma) ** 2, axis=-1)
    gauss = np.exp(-0.5 * r2) / (2.0 * math.pi * sigma**2 * np.prod(high - low))
    return uniform_share / np.prod(size) + (1.0 - uniform_share) * gauss


def sample_proposal(
    extent: Extent,
    centre: ArrayLike,
    sigma: float,
    count: int,
    rng: np.random.Generator,
    uniform_share: float = UNIFORM_SHARE,
) -> tuple[Array, Array]:
    """``count`` points of the extent from the proposal of :func:`proposal_density`, and q there.

    Stratified: n_u = round(β_0 · count) points uniform on the rectangle and
    count − n_u from the truncated Gaussian (per axis by inversion, a = m + σ Φ⁻¹(U) with
    U ~ U(Φ(−m/σ), Φ((L − m)/σ))), with β = n_u / count in q.  With fixed counts the estimate
    Σ_k I(x_k) / (count · q(x_k)) of ∫ I dA is unbiased (the deterministic-mixture estimator) and
    has no more variance than drawing the component of each point at random.  Draws: the Gaussian
    points' (count − n_u, 2) uniforms, then the uniform points' (n_u, 2).

    Parameters
    ----------
    extent : (corner, edge_1, edge_2) [m].
    centre : (3,) x_c [m], on the rectangle.
    sigma : σ [m] > 0.
    count : N_d >= 1.
    rng : the generator.
    uniform_share : β_0 in [0, 1], the share of uniform points asked for.

    Returns
    -------
    points : (count, 3) [m].
    density : (count,) q [1/m²].
    """
    corner, basis, size = _rectangle(extent)
    n_u = round(uniform_share * count)
    m = extent_coordinates(centre, extent)
    low, high = _truncation(m, sigma, size)
    u = low + (high - low) * rng.random((count - n_u, 2))
    gauss = np.clip(m + sigma * ndtri(u), 0.0, size)
    flat = rng.random((n_u, 2)) * size
    ac = np.vstack([gauss, flat])
    return corner + ac @ basis, _density(ac, m, sigma, size, n_u / count)


def _clip_to_extent(point: Array, extent: Extent) -> Array:
    """The point of the rectangle nearest to a point of its plane."""
    corner, basis, size = _rectangle(extent)
    return corner + np.clip(extent_coordinates(point, extent), 0.0, size) @ basis


def diffuse_points(
    surface: Surface,
    position: ArrayLike,
    bs: ArrayLike,
    count: int,
    wavelength: float,
    rng: np.random.Generator,
) -> tuple[Array, Array]:
    """The diffuse scatter points of a visible surface and their powers |g_k|² = I(x_k) ΔA_k.

    x_k ~ q (:func:`sample_proposal`), centred on the incidence point x_0 clipped to the extent,
    with σ of :func:`proposal_width` at x_0; ΔA_k = 1 / (N_d q(x_k)) [m²], so Σ_k |g_k|² is an
    unbiased Monte-Carlo estimate of the surface's total diffuse power ∫ I dA
    (:func:`diffuse_intensity`).

    Parameters
    ----------
    surface : the surface (roughness S > 0), visible from ``position``.
    position : (3,) vehicle position [m].
    bs : (3,) base station [m].
    count : N_d.
    wavelength : λ [m].
    rng : the generator.

    Returns
    -------
    points : (N_d, 3) [m].
    power : (N_d,) |g_k|².
    """
    x0, _, _ = incidence_point(surface.virtual_anchor, position, bs)
    extent = surface_extent(surface, bs)
    p, b = np.asarray(position, dtype=float), np.asarray(bs, dtype=float)
    return _diffuse(surface, extent, x0, p, b, count, wavelength, rng)


def _diffuse(
    surface: Surface,
    extent: Extent,
    x0: Array,
    position: Array,
    bs: Array,
    count: int,
    wavelength: float,
    rng: np.random.Generator,
) -> tuple[Array, Array]:
    s, _, alpha = surface_roughness(surface)
    sigma = max(proposal_width(x0, position, bs, alpha), MIN_DISTANCE)
    points, q = sample_proposal(extent, _clip_to_extent(x0, extent), sigma, count, rng)
    intensity = diffuse_intensity(points, surface.virtual_anchor, position, bs, s, alpha, wavelength)
    return points, intensity / (count * q)


def _free_space(wavelength: float, distance: Array) -> Array:
    """(λ / (4π d))², d floored at MIN_DISTANCE."""
    return (wavelength / (4.0 * math.pi * np.maximum(distance, MIN_DISTANCE))) ** 2


def geometric_paths(
    scenario: Scenario, phy: PhyConfig, k: int, state: ArrayLike, rng: np.random.Generator
) -> PathSet:
    """The paths of step k (1-based) at the vehicle state ``state`` (7,), from the world's geometry.

    In order: the LOS path (unless the scenario blocks it at step k); the specular path of each
    visible surface (the vehicle on the BS side, :func:`~slam5g.model.environment.surface_visible`),
    in the scenario's landmark order, when its x_0 lies on its extent (kept with zero gain when
    R = 0, so that the specular geometry of every visible surface is in the set); the N_d diffuse
    paths of each visible surface with S > 0, surface by surface (N_d the surface's
    ``diffuse_points``, else ``phy.diffuse_points``); the point scatterers within
    ``visibility_radius``.  Powers are those of the module docstring, roughness from
    :func:`surface_roughness`, σ = ``phy.scatterer_rcs``.  Each gain is g = |g| exp(j(ψ − 2π τ/λ))
    with ψ ~ U[0, 2π) drawn for every path at every call (after the diffuse points) and τ the
    path's delay [m].

    Parameters
    ----------
    scenario : the world (BS, surfaces, scatterers, LOS blockage, visibility radius).
    phy : the radio configuration (λ, N_d, σ).
    k : the step, for the LOS blockage.
    state : (7,) vehicle state [x, y, z, heading, speed, turn_rate, clock_bias].
    rng : every random draw.

    Returns
    -------
    The paths; ``source`` is −1 for the LOS and the landmark's index otherwise, ``point`` the BS,
    x_0, x_k or the scatterer.
    """
    s = np.asarray(state, dtype=float)
    p = s[0:3]
    b = scenario.bs
    lam = phy.wavelength
    parts: list[tuple[Array, Array, Array, int, Array]] = []  # z, power, source, kind, point

    if scenario.sensor.los_visible(k):
        z, _, _ = los_channel(s, b)
        parts.append(
            (z[None], _free_space(lam, np.linalg.norm(b - p))[None], np.array([BS_SOURCE]), LOS, b[None])
        )

    surfaces = scenario.surfaces
    seen = np.empty(0, dtype=np.int64)
    if surfaces:
        va = np.array([x.virtual_anchor for x in surfaces], dtype=float)
        seen = np.flatnonzero(surface_visible(va, p, b))
    if seen.size:
        x0 = incidence_point(va[seen], p, b)[0]
        fractions = np.array([surface_roughness(surfaces[j])[:2] for j in seen])  # (S, R)
        extents = [surface_extent(surfaces[j], scenario.base_station) for j in seen]
        on = np.array([inside_extent(x, e) for x, e in zip(x0, extents, strict=True)])
        if on.any():
            z, _, _ = surface_channel(va[seen[on]], s, b)
            power = fractions[on, 1] * _free_space(lam, np.linalg.norm(va[seen[on]] - p, axis=-1))
            parts.append((z, power, seen[on], SPECULAR, x0[on]))
        drawn = []
        for i in np.flatnonzero(fractions[:, 0] > 0.0):
            surface = surfaces[seen[i]]
            count = surface.diffuse_points if surface.diffuse_points is not None else phy.diffuse_points
            drawn.append((seen[i], *_diffuse(surface, extents[i], x0[i], p, b, count, lam, rng)))
        if drawn:
            z_all, _, _ = scatter_channel(np.vstack([x_k for _, x_k, _ in drawn]), s, b)
            start = 0
            for j, x_k, power in drawn:
                stop = start + len(x_k)
                parts.append((z_all[start:stop], power, np.full(len(x_k), j), DIFFUSE, x_k))
                start = stop

    if scenario.scatterers:
        q = np.array([x.position for x in scenario.scatterers], dtype=float)
        seen = np.flatnonzero(scatterer_visible(q, p, scenario.sensor.visibility_radius or 0.0))
        if seen.size:
            z, _, _ = scatter_channel(q[seen], s, b)
            d1 = np.maximum(np.linalg.norm(q[seen] - b, axis=-1), MIN_DISTANCE)
            d2 = np.maximum(np.linalg.norm(p - q[seen], axis=-1), MIN_DISTANCE)
            power = phy.scatterer_rcs * lam**2 / ((4.0 * math.pi) ** 3 * d1**2 * d2**2)
            parts.append((z, power, len(surfaces) + seen, SCATTERED, q[seen]))

    if not parts:
        return PathSet.empty()
    z = np.vstack([part[0] for part in parts])
    amplitude = np.sqrt(np.concatenate([part[1] for part in parts]))
    phase = rng.uniform(0.0, 2.0 * math.pi, len(amplitude)) - 2.0 * math.pi * z[:, 0] / lam
    return PathSet.from_z(
        amplitude * np.exp(1j * phase),
        z,
        np.concatenate([part[2] for part in parts]),
        np.concatenate([np.full(len(part[1]), part[3]) for part in parts]),
        np.vstack([part[4] for part in parts]),
    )
