"""The likelihood table as arrays over types, so that pairs of every landmark type share one batch
(docs/pmbm.md §Cost).

Table I gives each type a row: the first path's bias β_m and std σ_m, the cluster size's
distribution p(|Z| | m) and, for a type with diffuse paths, N(μ_d,m, σ_d,m²) of d̂.  A
:class:`RowTable` holds those fields stacked over the filter's types (M rows); ``take`` gives the
rows of a batch of pairs (T rows), each of its own type, and every function of
:mod:`slam5g.frontend.sensor` and :mod:`slam5g.frontend.birth` reads its row entry by entry.
Element for element the arithmetic is that of the type's own row, so a pair's result does not
depend on the types batched beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.likelihood import LikelihoodModel

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class RowTable:
    """Rows of Table I for a batch of R pairs (or for the M types themselves).

    Attributes
    ----------
    bias, std : (R, 5) first-path bias β and std σ [m, rad].
    multipath : (R,) whether clusters of the row's type can have diffuse paths.
    diffuse_mean, diffuse_std : (R,) μ_d and σ_d of d̂ [m] (NaN where ``multipath`` is False).
    min_paths : (R,) the fewest paths of a cluster.
    log_p, log_q : (R,) log p and log(1 - p) of |Z| - min_paths ~ Geo(p).
    exact : (R,) p = 1 (|Z| = min_paths exactly).
    """

    bias: Array
    std: Array
    multipath: NDArray[np.bool_]
    diffuse_mean: Array
    diffuse_std: Array
    min_paths: Index
    log_p: Array
    log_q: Array
    exact: NDArray[np.bool_]

    @classmethod
    def of(cls, likelihood: LikelihoodModel, types: tuple[str, ...]) -> RowTable:
        """The rows of ``types`` (M), in that order."""
        rows = [likelihood[kind] for kind in types]
        nan = math.nan
        return cls(
            bias=np.array([r.bias for r in rows]).reshape(-1, 5),
            std=np.array([r.std for r in rows]).reshape(-1, 5),
            multipath=np.array([r.multipath for r in rows], dtype=bool),
            diffuse_mean=np.array([r.diffuse_mean if r.multipath else nan for r in rows], dtype=float),
            diffuse_std=np.array([r.diffuse_std if r.multipath else nan for r in rows], dtype=float),
            min_paths=np.array([r.min_paths for r in rows], dtype=np.int64),
            # the scalars of TypeLikelihood.log_size, computed the same way
            log_p=np.array([math.log(r.geometric_p) for r in rows]),
            log_q=np.array([-math.inf if r.geometric_p == 1.0 else math.log1p(-r.geometric_p) for r in rows]),
            exact=np.array([r.geometric_p == 1.0 for r in rows], dtype=bool),
        )

    def __len__(self) -> int:
        return len(self.bias)

    def take(self, index: ArrayLike) -> RowTable:
        """The rows ``index`` (T,): a pair's row is that of its type."""
        i = np.asarray(index, dtype=np.int64)
        return RowTable(
            self.bias[i],
            self.std[i],
            self.multipath[i],
            self.diffuse_mean[i],
            self.diffuse_std[i],
            self.min_paths[i],
            self.log_p[i],
            self.log_q[i],
            self.exact[i],
        )

    def reads_diffuse(self, variant: str) -> NDArray[np.bool_]:
        """Whether each row's update reads its cluster's diffuse paths: a type with diffuse
        paths, in the all-paths variant."""
        return self.multipath & (variant == "all-paths")

    def log_size(self, size: ArrayLike) -> Array:
        """log p(|Z| | m) of each row's cluster size (R,) (-inf where impossible): the value of
        :meth:`slam5g.model.likelihood.TypeLikelihood.log_size` bit for bit."""
        n = np.asarray(size) - self.min_paths
        with np.errstate(invalid="ignore"):
            logp = self.log_p + n * self.log_q
        return np.where(self.exact, np.where(n == 0, 0.0, -np.inf), np.where(n >= 0, logp, -np.inf))


def geometry_groups(types: tuple[str, ...]) -> tuple[tuple[str, Index], ...]:
    """The types that share a measurement function h, as (the type the channel is called with,
    their indices in ``types``): the surfaces SM, MR and VR (a VA each) and the point scatterer
    SP."""
    surfaces = [i for i, kind in enumerate(types) if kind != "SP"]
    points = [i for i, kind in enumerate(types) if kind == "SP"]
    return tuple((types[group[0]], np.array(group, dtype=np.int64)) for group in (surfaces, points) if group)
