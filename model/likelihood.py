"""The cluster likelihood of paper §IV (eq. ``likelihoodfunction_final``, Table I) as data.

.. math::
    \\ell(\\mathcal Z \\mid x_{LM}, s, m) = p(|\\mathcal Z| \\mid m)\\;
        \\mathcal N(z^0;\\, h(x_{LM}, s) + \\beta_m,\\, \\Sigma_m)\\;
        \\prod_{l \\ge 1} \\mathcal N(\\hat d^l(z^l, s, x_{LM});\\, \\mu_{d,m},\\, \\sigma_{d,m}^2)

with |Z| - min_paths ~ Geo(p) (failures before the first success).  The specular variant keeps
only the first-path term.  Clutter produces one-path clusters with intensity c(z) = λ_c / V.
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
    """

    min_paths: int
    geometric_p: float
    first_path_bias: tuple[float, ...]
    first_path_std: tuple[float, ...]
    diffuse_mean: float | None = None
    diffuse_std: float | None = None

    def __post_init__(self) -> None:
        if self.min_paths < 1 or not 0.0 < self.geometric_p <= 1.0:
            raise ValueError(f"TypeLikelihood: min_paths {self.min_paths}, geometric_p {self.geometric_p}")
        if len(self.first_path_bias) != 5 or len(self.first_path_std) != 5:
            raise ValueError("TypeLikelihood: first_path_bias and first_path_std need 5 entries")
        if min(self.first_path_std) <= 0.0:
            raise ValueError(f"TypeLikelihood: first_path_std {self.first_path_std} must be positive")
        if self.multipath and (
            self.diffuse_mean is None or self.diffuse_std is None or self.diffuse_std <= 0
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
        return out


def _single(std: tuple[float, ...], bias: tuple[float, ...] = (0.0,) * 5) -> TypeLikelihood:
    return TypeLikelihood(min_paths=1, geometric_p=1.0, first_path_bias=bias, first_path_std=std)


@dataclass(frozen=True)
class LikelihoodModel:
    """The likelihood table: one :class:`TypeLikelihood` per landmark type."""

    rows: Mapping[str, TypeLikelihood] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rows", MappingProxyType(dict(self.rows)))

    def __getitem__(self, landmark_type: str) -> TypeLikelihood:
        try:
            return self.rows[landmark_type]
        except KeyError:
            raise KeyError(f"likelihood table has no row {landmark_type!r}") from None

    def with_rows(self, rows: Mapping[str, TypeLikelihood]) -> LikelihoodModel:
        """A copy with some rows replaced."""
        return LikelihoodModel({**self.rows, **rows})

    def with_fields(self, landmark_type: str, **fields: object) -> LikelihoodModel:
        """A copy with some fields of one row replaced."""
        return self.with_rows({landmark_type: replace(self[landmark_type], **fields)})

    @property
    def surface_types(self) -> tuple[str, ...]:
        """The surface types (SM, MR, VR) of the table, in that order."""
        return tuple(t for t in ("SM", "MR", "VR") if t in self.rows)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LikelihoodModel) and dict(self.rows) == dict(other.rows)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self.rows.items())))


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
        if self.toa_range is None:
            return math.nan
        return (self.toa_range[1] - self.toa_range[0]) * (2 * math.pi) ** 2 * math.pi**2

    @property
    def log_intensity(self) -> float:
        """log c(z) = log(rate / V); -inf without clutter."""
        return math.log(self.rate / self.volume) if self.rate > 0 else -math.inf

    def sample(self, rng: np.random.Generator) -> Array:
        """One step's clutter: (n, 5) paths, n ~ Poisson(rate), uniform in the box."""
        n = int(rng.poisson(self.rate))
        if n == 0 or self.toa_range is None:
            return np.empty((0, 5))
        low = [self.toa_range[0], -math.pi, -math.pi / 2, -math.pi, -math.pi / 2]
        high = [self.toa_range[1], math.pi, math.pi / 2, math.pi, math.pi / 2]
        return rng.uniform(low, high, size=(n, 5))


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

    All-paths: log p(|Z| | m) + log N(z0; h + bias, Σ) + Σ_{l>=1} log N(d̂^l; μ_d, σ_d²).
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
    if len(z) > 1 and row.multipath:
        lm = np.asarray(landmark, dtype=float)[..., None, :]
        s = np.asarray(state, dtype=float)[..., None, :]
        d, *_ = diffuse_distance(z[1:], s, lm, bs)
        log_l = log_l + np.sum(row.log_diffuse(d), axis=-1)
    return log_l


def clutter_log_likelihood(paths: ArrayLike, clutter: ClutterModel, variant: Variant = "all-paths") -> float:
    """log c(Z): log c(z0) for a one-path cluster, -inf for a larger one (all-paths);
    log c(z0) for every cluster in the specular variant."""
    size = len(np.asarray(paths))
    if variant == "all-paths" and size != 1:
        return -math.inf
    return clutter.log_intensity
