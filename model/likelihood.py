"""The cluster likelihood of paper §IV (eq. ``likelihoodfunction_final``, Table I) as data.

.. math::
    \\ell(\\mathcal Z \\mid x_{LM}, s, m) = p(|\\mathcal Z| \\mid m)\\;
        \\mathcal N(z^0;\\, h(x_{LM}, s) + \\beta_m,\\, \\Sigma_m)\\;
        \\prod_{l \\ge 1} \\mathcal N(\\hat d^l(z^l, s, x_{LM});\\, \\mu_{d,m},\\, \\sigma_{d,m}^2)

with |Z| - min_paths ~ Geo(p) (failures before the first success).  The specular variant keeps
only the first-path term.  Clutter produces one-path clusters with intensity c(z) = λ_c / V, and
the receiver's *fragments* (false clusters of several paths: pieces its clustering split off a
source, or clutter paths it grouped) have an intensity of their own, c_f(Z) (:class:`FragmentModel`,
docs/likelihood.md §Fragments).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.channel import channel
from slam5g.model.geometry import total, wrap_channel
from slam5g.model.inverse import diffuse_distance

Array = NDArray[np.float64]

Variant = Literal["all-paths", "specular"]
VARIANTS: tuple[str, ...] = ("all-paths", "specular")
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class TypeLikelihood:
    """One row of Table I: the likelihood of a cluster from a landmark of one type.

    Attributes
    ----------
    min_paths : the fewest paths a cluster of this type has.
    geometric_p : |Z| - min_paths ~ Geo(geometric_p), P(n) = p (1 - p)^n, n >= 0; 1 means exactly
        min_paths.
    first_path_bias : (5,) mean of z0 - h(x_LM, s) [m, rad] (the delay shift of interpath
        interference).
    first_path_std : (5,) standard deviations of the first path [m, rad].
    diffuse_mean, diffuse_std : N(mean, std^2) of d̂ [m]; only for types with diffuse paths.
    excess_delay_mean : μ_e [m] of a point source's cluster of several paths (the BS: other
        sources' paths inside its resolution cell, docs/likelihood.md §A BS cluster of several
        paths): each later path's excess delay τ^l − τ^0 ~ Exp(μ_e), its angles free.  A
        multi-path row has either the d̂ law or this, never both.
    """

    min_paths: int
    geometric_p: float
    first_path_bias: tuple[float, ...]
    first_path_std: tuple[float, ...]
    diffuse_mean: float | None = None
    diffuse_std: float | None = None
    excess_delay_mean: float | None = None

    def __post_init__(self) -> None:
        if self.min_paths < 1 or not 0.0 < self.geometric_p <= 1.0:
            raise ValueError(f"TypeLikelihood: min_paths {self.min_paths}, geometric_p {self.geometric_p}")
        if len(self.first_path_bias) != 5 or len(self.first_path_std) != 5:
            raise ValueError("TypeLikelihood: first_path_bias and first_path_std need 5 entries")
        if min(self.first_path_std) <= 0.0:
            raise ValueError(f"TypeLikelihood: first_path_std {self.first_path_std} must be positive")
        diffuse = self.diffuse_mean is not None or self.diffuse_std is not None
        excess = self.excess_delay_mean is not None
        if excess and (diffuse or not self.multipath or not self.excess_delay_mean > 0):
            raise ValueError(
                f"TypeLikelihood: excess_delay_mean {self.excess_delay_mean} needs a multi-path row without "
                "a d̂ law and a value > 0"
            )
        if (
            self.multipath
            and not excess
            and (self.diffuse_mean is None or self.diffuse_std is None or self.diffuse_std <= 0)
        ):
            raise ValueError(
                "TypeLikelihood: a type with diffuse paths needs diffuse_mean and diffuse_std > 0"
            )

    @property
    def multipath(self) -> bool:
        """Whether clusters of this type can have diffuse paths."""
        return self.min_paths > 1 or self.geometric_p < 1.0

    @property
    def bias(self) -> Array:
        return np.asarray(self.first_path_bias, dtype=float)

    @property
    def std(self) -> Array:
        return np.asarray(self.first_path_std, dtype=float)

    @property
    def mean_size(self) -> float:
        """E|Z| = min_paths + (1 - p)/p."""
        return self.min_paths + (1.0 - self.geometric_p) / self.geometric_p

    def log_size(self, size: ArrayLike) -> Array:
        """log p(|Z| | m) for cluster sizes ``size`` (-inf where impossible)."""
        n = np.asarray(size) - self.min_paths
        if self.geometric_p == 1.0:
            return np.where(n == 0, 0.0, -np.inf)
        with np.errstate(invalid="ignore"):
            logp = math.log(self.geometric_p) + n * math.log1p(-self.geometric_p)
        return np.where(n >= 0, logp, -np.inf)

    def sample_size(self, rng: np.random.Generator) -> int:
        """|Z| ~ p(|Z| | m); numpy's geometric counts trials (>= 1), so |Z| = min + g - 1."""
        if self.geometric_p == 1.0:
            return self.min_paths
        return self.min_paths + int(rng.geometric(self.geometric_p)) - 1

    def log_first_path(self, z0: ArrayLike, h: ArrayLike) -> Array:
        """log N(z0; h + bias, diag(std)^2), the azimuth residuals wrapped."""
        r = wrap_channel(np.asarray(z0, dtype=float) - h - self.bias) / self.std
        return -0.5 * total(r**2) - np.sum(np.log(self.std)) - 2.5 * _LOG_2PI

    def log_later(self, excess_delay: ArrayLike, later: ArrayLike) -> Array:
        """log Π_l Exp(τ^l − τ^0; μ_e) of clusters whose ``later`` (…) paths after the first have
        excess delays summing to ``excess_delay`` (…) [m] (``excess_delay_mean``; 0 without it)."""
        if self.excess_delay_mean is None:
            return np.zeros(np.broadcast_shapes(np.shape(excess_delay), np.shape(later)))
        return log_excess_delays(excess_delay, later, self.excess_delay_mean)

    def log_diffuse(self, d: ArrayLike) -> Array:
        """log N(d; diffuse_mean, diffuse_std^2) of diffuse distances d̂ [m]."""
        if self.diffuse_mean is None or self.diffuse_std is None:
            raise ValueError("log_diffuse: this type has no diffuse paths")
        r = (np.asarray(d, dtype=float) - self.diffuse_mean) / self.diffuse_std
        return -0.5 * r**2 - math.log(self.diffuse_std) - 0.5 * _LOG_2PI

    def to_table(self) -> dict[str, object]:
        """The row as the fields of a ``[likelihood.TYPE]`` TOML table."""
        out: dict[str, object] = {
            "min_paths": self.min_paths,
            "geometric_p": self.geometric_p,
            "first_path_bias": list(self.first_path_bias),
            "first_path_std": list(self.first_path_std),
        }
        if self.diffuse_mean is not None and self.diffuse_std is not None:
            out["diffuse_mean"] = self.diffuse_mean
            out["diffuse_std"] = self.diffuse_std
        if self.excess_delay_mean is not None:
            out["excess_delay_mean"] = self.excess_delay_mean
        return out


def _single(std: tuple[float, ...], bias: tuple[float, ...] = (0.0,) * 5) -> TypeLikelihood:
    return TypeLikelihood(min_paths=1, geometric_p=1.0, first_path_bias=bias, first_path_std=std)


def _clutter_box(toa_range: tuple[float, float] | None) -> float:
    """The volume (τ_max − τ_min) (2π)² π² [m rad⁴] of a clutter box: the TOA range times every
    azimuth and elevation at both ends; NaN without a range."""
    if toa_range is None:
        return math.nan
    return (toa_range[1] - toa_range[0]) * (2 * math.pi) ** 2 * math.pi**2


def uniform_paths(toa_range: tuple[float, float], rng: np.random.Generator, n: int) -> Array:
    """(n, 5) paths uniform in the clutter box of ``toa_range``."""
    low = [toa_range[0], -math.pi, -math.pi / 2, -math.pi, -math.pi / 2]
    high = [toa_range[1], math.pi, math.pi / 2, math.pi, math.pi / 2]
    return rng.uniform(low, high, size=(n, 5))


def log_excess_delays(excess_delay: ArrayLike, later: ArrayLike, mean: float) -> Array:
    """log Π_l Exp(τ^l − τ^0; μ_e) of clusters whose ``later`` paths after the first have excess
    delays summing to ``excess_delay`` [m]: the later paths of a fragment and of a BS cluster of
    several paths (their angles free)."""
    return -np.asarray(excess_delay, dtype=float) / mean - np.asarray(later) * math.log(mean)


def with_later_paths(first: Array, count: int, mean: float, rng: np.random.Generator) -> Array:
    """The cluster (1 + count, 5) sorted by TOA: ``first`` and ``count`` later paths of delay
    τ^0 + Exp(``mean``) and uniform angles (the law of :func:`log_excess_delays`)."""
    later = uniform_paths((0.0, 1.0), rng, count)
    later[:, 0] = first[0] + rng.exponential(mean, count)
    paths = np.vstack([first, later])
    return paths[np.argsort(paths[:, 0], kind="stable")]


#: The fewest paths of a fragment: a one-path false cluster is clutter (:class:`ClutterModel`).
FRAGMENT_MIN_PATHS = 2


@dataclass(frozen=True)
class FragmentModel:
    """False clusters of several paths ("fragments", docs/likelihood.md §Fragments).

    A receiver's clustering splits one source's paths over several clusters, or groups clutter
    paths: to the filter every such cluster but the source's own is false.  Fragments are a
    Poisson(``rate``) number of clusters per step, independent of the map (the arbitrary-clutter
    PMBM of García-Fernández, Xia & Svensson, IEEE TSP 2023, with one more Poisson component):

    .. math::
        c_f(\\mathcal Z) = \\frac{\\lambda_f}{V_f}\\; p_f(|\\mathcal Z|)
            \\prod_{l \\ge 1} \\frac{1}{\\mu_e} e^{-(\\tau^l - \\tau^0)/\\mu_e},
        \\qquad |\\mathcal Z| - 2 \\sim \\mathrm{Geo}(p_f),

    with the first path uniform in the box of ``toa_range`` (volume V_f [m rad⁴], as
    :class:`ClutterModel`'s) and each later path's excess delay τ^l − τ^0 ≥ 0 exponential with
    mean μ_e = ``excess_delay_mean`` [m].  Each later path thus contributes one density in a
    delay [1/m], as it contributes N(d̂^l) [1/m] to a landmark's likelihood: the two explanations
    of a cluster are densities of the same dimension.  The later paths' angles are not modelled
    (nor are they in the landmark likelihood).  The specular variant scores first paths only:
    c_f(Z) = λ_f / V_f for every cluster of two paths or more.

    *Fragments of a landmark* (``landmark_rate``, docs/likelihood.md §Fragments of a landmark):
    besides its own cluster, a mapped rough wall of type m emits Poisson(λ_m) fragments a step,
    each of the same size law, every path's scatter point off the wall's plane by
    d̂ ~ N(μ_d,m, σ_d,m²) (the type's diffuse row) and the first path's angles free:

    .. math::
        f_m(\\mathcal Z \\mid x) = \\frac{\\lambda_m}{(2\\pi \\cdot \\pi)^2}\\; p_f(|\\mathcal Z|)
            \\prod_{l \\ge 0} \\mathcal N(\\hat d^l(z^l, s, x);\\, \\mu_{d,m},\\, \\sigma_{d,m}^2),

    a density of the dimension of c_f(Z) (the first path's d̂ takes the place of its uniform TOA).

    Attributes
    ----------
    rate : λ_f, fragments per step (0: none, the paper's model).
    geometric_p : p_f of |Z| − 2 ~ Geo(p_f), P(n) = p_f (1 − p_f)^n.
    excess_delay_mean : μ_e [m].
    toa_range : the TOA range of the first path's box [m]; needed when ``rate`` > 0.
    landmark_rate : ((type, λ_m), ...) fragments a step of one visible landmark of a surface
        type with diffuse paths (sorted by type; absent: 0).
    """

    rate: float = 0.0
    geometric_p: float = 1.0
    excess_delay_mean: float = 1.0
    toa_range: tuple[float, float] | None = None
    landmark_rate: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate >= 0):
            raise ValueError(f"FragmentModel: rate {self.rate} must be >= 0")
        if not 0.0 < self.geometric_p <= 1.0:
            raise ValueError(f"FragmentModel: geometric_p {self.geometric_p}, expected in (0, 1]")
        if not (math.isfinite(self.excess_delay_mean) and self.excess_delay_mean > 0):
            raise ValueError(f"FragmentModel: excess_delay_mean {self.excess_delay_mean} must be > 0")
        if self.rate > 0 and (self.toa_range is None or self.toa_range[1] <= self.toa_range[0]):
            raise ValueError(f"FragmentModel: rate {self.rate} needs a TOA range, got {self.toa_range}")
        object.__setattr__(
            self, "landmark_rate", tuple(sorted((str(t), float(r)) for t, r in self.landmark_rate))
        )
        kinds = [t for t, _ in self.landmark_rate]
        for kind, rate in self.landmark_rate:
            if kind not in ("SM", "MR", "VR") or kinds.count(kind) > 1:
                raise ValueError(
                    f"FragmentModel: landmark_rate of {kind!r}, expected each of SM, MR, VR once"
                )
            if not (math.isfinite(rate) and rate >= 0):
                raise ValueError(f"FragmentModel: landmark_rate of {kind} {rate} must be >= 0")

    @property
    def volume(self) -> float:
        return _clutter_box(self.toa_range)

    def log_intensity(
        self, size: ArrayLike, excess_delay: ArrayLike, variant: Variant = "all-paths"
    ) -> Array:
        """log c_f(Z) of clusters of sizes ``size`` whose later paths' excess delays sum to
        ``excess_delay`` [m] (class docstring); -inf for one-path clusters and without fragments."""
        n = np.asarray(size)
        if self.rate == 0:
            return np.full(n.shape, -math.inf)
        log_c = np.full(n.shape, math.log(self.rate / self.volume))
        if variant == "all-paths":
            log_c = log_c + self.log_size(n) + log_excess_delays(excess_delay, n - 1, self.excess_delay_mean)
        return np.where(n >= FRAGMENT_MIN_PATHS, log_c, -math.inf)

    def log_size(self, size: ArrayLike) -> Array:
        """log p_f(|Z|) of |Z| − 2 ~ Geo(p_f) (-inf below two paths)."""
        extra = np.asarray(size) - FRAGMENT_MIN_PATHS
        if self.geometric_p < 1.0:
            with np.errstate(invalid="ignore"):
                log_p = math.log(self.geometric_p) + extra * math.log1p(-self.geometric_p)
        else:
            log_p = np.where(extra == 0, 0.0, -math.inf)
        return np.where(extra >= 0, log_p, -math.inf)

    def rate_of(self, landmark_type: str) -> float:
        """λ_m of ``landmark_rate`` (0 for a type it does not list)."""
        return dict(self.landmark_rate).get(landmark_type, 0.0)

    def log_of_landmark(self, landmark_type: str, size: ArrayLike) -> Array:
        """log λ_m p_f(|Z|) / (2π·π)² of f_m(Z | x) (class docstring) without its d̂ terms;
        -inf below two paths and where λ_m = 0."""
        rate = self.rate_of(landmark_type)
        n = np.asarray(size)
        if rate == 0:
            return np.full(n.shape, -math.inf)
        return math.log(rate) - 2.0 * math.log(2.0 * math.pi**2) + self.log_size(n)

    def sample(self, rng: np.random.Generator) -> list[Array]:
        """One step's fragments, each (L, 5) sorted by TOA: the first path uniform in the box,
        L − 2 ~ Geo(p_f), the later paths τ^0 + Exp(μ_e) in delay and uniform in angle (the
        model leaves their angles free).  No draw at all without fragments."""
        if self.rate == 0 or self.toa_range is None:
            return []
        out = []
        for _ in range(int(rng.poisson(self.rate))):
            size = FRAGMENT_MIN_PATHS + int(rng.geometric(self.geometric_p)) - 1
            first = uniform_paths(self.toa_range, rng, 1)[0]
            out.append(with_later_paths(first, size - 1, self.excess_delay_mean, rng))
        return out

    def to_table(self) -> dict[str, object]:
        """The model as the fields of a ``[likelihood.fragments]`` TOML table."""
        out: dict[str, object] = {
            "rate": self.rate,
            "geometric_p": self.geometric_p,
            "excess_delay_mean": self.excess_delay_mean,
        }
        if self.toa_range is not None:
            out["toa_range"] = list(self.toa_range)
        if self.landmark_rate:
            out["landmark_rate"] = dict(self.landmark_rate)
        return out


@dataclass(frozen=True)
class LikelihoodModel:
    """The likelihood table: one :class:`TypeLikelihood` per landmark type, and the receiver's
    fragments (:class:`FragmentModel`; none by default, as in the paper)."""

    rows: Mapping[str, TypeLikelihood] = field(default_factory=dict)
    fragments: FragmentModel = field(default_factory=FragmentModel)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rows", MappingProxyType(dict(self.rows)))

    def __getitem__(self, landmark_type: str) -> TypeLikelihood:
        try:
            return self.rows[landmark_type]
        except KeyError:
            raise KeyError(f"likelihood table has no row {landmark_type!r}") from None

    def with_rows(self, rows: Mapping[str, TypeLikelihood]) -> LikelihoodModel:
        """A copy with some rows replaced."""
        return LikelihoodModel({**self.rows, **rows}, self.fragments)

    def with_fragments(self, fragments: FragmentModel) -> LikelihoodModel:
        """A copy with another fragment model."""
        return LikelihoodModel(self.rows, fragments)

    def with_fields(self, landmark_type: str, **fields: object) -> LikelihoodModel:
        """A copy with some fields of one row replaced."""
        return self.with_rows({landmark_type: replace(self[landmark_type], **fields)})

    @property
    def surface_types(self) -> tuple[str, ...]:
        """The surface types (SM, MR, VR) of the table, in that order."""
        return tuple(t for t in ("SM", "MR", "VR") if t in self.rows)

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, LikelihoodModel)
            and dict(self.rows) == dict(other.rows)
            and self.fragments == other.fragments
        )

    def __hash__(self) -> int:
        return hash((tuple(sorted(self.rows.items())), self.fragments))


#: Table I of the paper, plus the SP row of docs/likelihood.md §Default rows (the authors' kim2020
#: point-scatterer noise).
TABLE_I = LikelihoodModel(
    {
        "BS": _single((0.003, 1e-4, 1e-4, 1e-4, 1e-4)),
        "SM": _single((0.01, 0.002, 0.002, 0.002, 0.002)),
        "MR": TypeLikelihood(2, 0.55, (0.07, 0, 0, 0, 0), (0.1, 0.008, 0.008, 0.008, 0.008), 0.435, 0.3),
        "VR": TypeLikelihood(4, 0.27, (0.8, 0, 0, 0, 0), (0.5, 0.05, 0.05, 0.05, 0.05), 0.435, 0.3),
        "SP": _single((0.1, 0.01, 0.01, 0.01, 0.01)),
    }
)


@dataclass(frozen=True)
class ClutterModel:
    """Clutter: Poisson(rate) one-path clusters per step, uniform in the clutter box.

    The box is TOA range x (-pi, pi] x [-pi/2, pi/2] x (-pi, pi] x [-pi/2, pi/2], of volume
    V = (tau_max - tau_min) (2 pi)^2 pi^2 [m rad^4]; the intensity is c(z) = rate / V.
    """

    rate: float = 0.0
    toa_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.rate < 0:
            raise ValueError(f"ClutterModel: rate {self.rate} must be >= 0")
        if self.rate > 0 and (self.toa_range is None or self.toa_range[1] <= self.toa_range[0]):
            raise ValueError(f"ClutterModel: rate {self.rate} needs a TOA range, got {self.toa_range}")

    @property
    def volume(self) -> float:
        return _clutter_box(self.toa_range)

    @property
    def log_intensity(self) -> float:
        """log c(z) = log(rate / V); -inf without clutter."""
        return math.log(self.rate / self.volume) if self.rate > 0 else -math.inf

    def sample(self, rng: np.random.Generator) -> Array:
        """One step's clutter: (n, 5) paths, n ~ Poisson(rate), uniform in the box."""
        n = int(rng.poisson(self.rate))
        if n == 0 or self.toa_range is None:
            return np.empty((0, 5))
        return uniform_paths(self.toa_range, rng, n)


def landmark_log_likelihood(
    paths: ArrayLike,
    landmark_type: str,
    landmark: ArrayLike,
    state: ArrayLike,
    bs: ArrayLike,
    model: LikelihoodModel,
    variant: Variant = "all-paths",
) -> Array:
    """log ℓ(Z | x_LM, s, m) of one cluster (eq. ``likelihoodfunction_final``).

    All-paths: log p(|Z| | m) + log N(z0; h + bias, Σ) + Σ_{l>=1} log N(d̂^l; μ_d, σ_d²) (a
    point source's row of several paths: Σ_{l>=1} log Exp(τ^l − τ^0; μ_e) instead).
    Specular: log N(z0; h + bias, Σ) of the first path only (docs/likelihood.md §Specular variant).

    Parameters
    ----------
    paths : (L, 5) the cluster, sorted by TOA (path 0 is z0).
    landmark_type : BS, SM, MR, VR or SP.
    landmark : (..., 3) BS position, VA or scatter point [m].
    state : (..., 7) vehicle states.
    bs : (3,) base station [m].

    Returns
    -------
    (...) log-likelihood; -inf where the cluster size is impossible for the type.
    """
    z = np.asarray(paths, dtype=float)
    row = model[landmark_type]
    h, _, _ = channel(landmark_type, landmark, state, bs)
    log_l = row.log_first_path(z[0], h)
    if variant == "specular":
        return log_l
    log_l = log_l + row.log_size(len(z))
    if len(z) > 1 and row.excess_delay_mean is not None:
        log_l = log_l + row.log_later(np.sum(z[1:, 0] - z[0, 0]), len(z) - 1)
    elif len(z) > 1 and row.multipath:
        lm = np.asarray(landmark, dtype=float)[..., None, :]
        s = np.asarray(state, dtype=float)[..., None, :]
        d, *_ = diffuse_distance(z[1:], s, lm, bs)
        log_l = log_l + np.sum(row.log_diffuse(d), axis=-1)
    return log_l


def excess_delay(paths: ArrayLike) -> float:
    """Σ_{l≥1} (τ^l − τ^0) of a cluster sorted by TOA [m]."""
    z = np.asarray(paths, dtype=float).reshape(-1, 5)
    return float(np.sum(z[1:, 0] - z[0, 0]))


def clutter_log_likelihood(
    paths: ArrayLike, clutter: ClutterModel, fragments: FragmentModel, variant: Variant = "all-paths"
) -> float:
    """log c(Z), the intensity of false clusters at Z: clutter's c(z0) for a one-path cluster
    (for every cluster in the specular variant), plus the fragments' c_f(Z) for a cluster of two
    paths or more (:class:`FragmentModel`)."""
    z = np.asarray(paths, dtype=float).reshape(-1, 5)
    size = len(z)
    log_c = clutter.log_intensity if variant == "specular" or size == 1 else -math.inf
    if size < FRAGMENT_MIN_PATHS:
        return log_c
    return float(np.logaddexp(log_c, fragments.log_intensity(size, excess_delay(z), variant)))
