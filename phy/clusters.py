"""Grouping estimated paths into clusters, one per source (docs/phy.md §Clusters; paper §II-D:
"the estimator output is already grouped into clusters based on different sources").

Single-linkage agglomerative clustering on the distance

.. math:: D(l, l') = \\max\\Big(\\frac{\\|\\nu_{R,l} - \\nu_{R,l'}\\|}{\\delta_u},
          \\frac{\\|\\nu_{T,l} - \\nu_{T,l'}\\|}{\\delta_u},
          \\frac{|\\tau_l - \\tau_{l'}|}{\\delta_\\tau}\\Big),

cut at D = 1: two paths share a cluster when a chain of paths links them with every link within
δ_u in spatial frequency at both arrays and within δ_τ in delay.  The default δ_u = 0.5 is about
twice the -3 dB beamwidth 0.886/(M s) of an 8-element half-wavelength axis in ν (0.22): the
diffuse points of one rough wall, tens of metres apart and 100-300 m away, spread over more
than a beam, and a beamwidth splits them into several clusters (docs/phy.md §Clusters); δ_τ
[m] is the extent of a rough surface's diffuse excess delays.  Inside a cluster the paths are
sorted by TOA (stable), so path 0 is z⁰ (docs/conventions.md §Clusters); clusters are ordered by
their path 0's TOA.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from slam5g.phy.estimator import EstimatedPaths

Array = NDArray[np.float64]
Index = NDArray[np.int64]


@dataclass(frozen=True)
class ClusterParams:
    """Scales of the clustering distance (docs/phy.md §Clusters).

    Attributes
    ----------
    delta_u : δ_u, the spatial-frequency scale at both arrays [1].
    delta_tau : δ_τ, the delay scale [m].
    """

    delta_u: float = 0.5
    delta_tau: float = 60.0

    def __post_init__(self) -> None:
        for name in ("delta_u", "delta_tau"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ClusterParams: {name} {value}, expected a number > 0")


@dataclass(frozen=True, eq=False)
class Clusters:
    """The clusters of one step.

    Attributes
    ----------
    z : per cluster, (L_i, 5) [τ, θ_az, θ_el, φ_az, φ_el] sorted by TOA.
    index : per cluster, (L_i,) the rows of the estimated paths in the same order (for the gains).
    """

    z: tuple[Array, ...]
    index: tuple[Index, ...]

    def __len__(self) -> int:
        return len(self.z)


def path_distances(paths: EstimatedPaths, params: ClusterParams) -> Array:
    """(K, K) the distance D(l, l') of the module docstring [1]."""
    rx = np.linalg.norm(paths.nu_rx[:, None, :] - paths.nu_rx[None, :, :], axis=-1) / params.delta_u
    tx = np.linalg.norm(paths.nu_tx[:, None, :] - paths.nu_tx[None, :, :], axis=-1) / params.delta_u
    tau = np.abs(paths.toa[:, None] - paths.toa[None, :]) / params.delta_tau
    return np.maximum(np.maximum(rx, tx), tau)


def cluster_paths(paths: EstimatedPaths, params: ClusterParams | None = None) -> Clusters:
    """Single-linkage clusters of estimated paths, cut at D = 1 (module docstring).

    Parameters
    ----------
    paths : the estimator's output.
    params : the scales; ``None`` is the default :class:`ClusterParams`.

    Returns
    -------
    Clusters, each sorted by TOA, ordered by their first TOA.
    """
    params = ClusterParams() if params is None else params
    k = len(paths)
    if k == 0:
        return Clusters((), ())
    if k == 1:
        labels = np.zeros(1, dtype=np.int64)
    else:
        condensed = squareform(path_distances(paths, params), checks=False)
        labels = fcluster(linkage(condensed, method="single"), t=1.0, criterion="distance") - 1
    z = paths.z
    members = []
    for label in np.unique(labels):
        rows = np.flatnonzero(labels == label)
        members.append(rows[np.argsort(paths.toa[rows], kind="stable")].astype(np.int64))
    members.sort(key=lambda rows: (paths.toa[rows[0]], rows[0]))
    return Clusters(tuple(z[rows] for rows in members), tuple(members))
