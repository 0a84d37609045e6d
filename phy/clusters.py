"""Grouping estimated paths into clusters, one per source (docs/phy.md §Clusters; paper §II-D:
"the estimator output is already grouped into clusters based on different sources").

Both groupings work on the distance

.. math:: D(l, l') = \\max\\Big(\\frac{\\|\\nu_{R,l} - \\nu_{R,l'}\\|}{\\delta_u},
          \\frac{\\|\\nu_{T,l} - \\nu_{T,l'}\\|}{\\delta_u},
          \\frac{|\\tau_l - \\tau_{l'}|}{\\delta_\\tau}\\Big).

``modes`` (the default) and ``single`` group; the Fermat rule then splits off early paths, and
the LOS rule the paths beyond the first path's resolution cell.

``single``: single-linkage clustering cut at D = 1: two paths share a cluster when a chain of
paths links them with every link within δ_u in spatial frequency at both arrays and within δ_τ
in delay.  Once a rough wall's weak diffuse paths are resolved, a few of them bridge two walls
(at a corner, or where their delays and angles overlap) and the chain merges the walls.

``modes``: mode seeking on the power density (quick shift, Vedaldi & Soatto 2008).  Each path's
density is ρ_l = Σ_l' |g_l'|² max(0, 1 − D(l, l')); each path links to its nearest neighbour
within D ≤ 1 of higher density, and each tree of links, climbing to one mode, is a cluster.  A
wall's diffuse power peaks near its specular point, so its paths climb to one mode; a bridge of
weak paths between two walls is split at the density's valley instead of merging them, and a
path can join only one tree.  The estimator's output alone decides (no truth).

``fermat`` (after either grouping; default k = 3, ``None``: off): a cluster whose strongest
path holds at least ``specular_share`` of its power is a specular reflection, and by Fermat's
principle its specular path is the earliest path off its plane; its diffuse paths come later.
A path of such a cluster earlier than the strongest one by more than k = ``fermat`` combined
delay bounds, Δτ > k √(σ_τ,l² + σ_τ,s²) with σ_τ the single-path bound at each path's
integrated SNR (:func:`~slam5g.phy.crb.delay_std`), is another source's or a spurious path: it
leaves the cluster as a one-path cluster.  A diffuse field without a specular path (a very rough wall)
has no dominant path, and its clusters are left as they are.

``los_cell`` (after the Fermat rule; default ``None``: off; c = 1 turns it on): the LOS is a point
source.  Take the cluster holding the step's earliest path l₀.  If l₀ is its dominant path (stronger than each
of the others, or holding at least ``specular_share`` of its power), the cluster keeps only the
paths within c resolution cells of l₀,

.. math:: C(l) = \\max\\Big(\\frac{|\\tau_l - \\tau_{l_0}|}{c/B},\\;
          \\max_k M_{R,k} s_R |\\nu_{R,l,k} - \\nu_{R,l_0,k}|,\\;
          \\max_k M_{T,k} s_T |\\nu_{T,l,k} - \\nu_{T,l_0,k}|\\Big) \\le c,

with B = N Δf the bandwidth, M_k the elements along axis k and s the spacing [wavelengths]: c/B
[m] is the delay's Rayleigh resolution (the first null of the delay response, P/N) and 1/(M_k s)
the spatial frequency's along axis k (the first null of the array factor, where the next DFT
beam peaks), the same construct; the -3 dB full width 0.886/(M s) is narrower than the spacing
two paths need to be told apart.  A URA's array factor is a product over its axes, so its main
lobe is the rectangle |Δν_k| < 1/(M_k s): the maximum over the axes, not a norm.  The rest leave
the cluster and are grouped again among themselves by the same grouping and Fermat rule: the
ground's specular and diffuse paths, and a close façade's diffuse paths chained into the LOS,
become their own clusters.  A cluster whose earliest path is not
dominant (a rough wall's diffuse field) is left alone.

The default δ_u = 0.5 is about twice the -3 dB beamwidth 0.886/(M s) of an 8-element
half-wavelength axis in ν (0.22): the diffuse points of one rough wall, tens of metres apart and
100-300 m away, spread over more than a beam, and a beamwidth splits them into several clusters
(docs/phy.md §Clusters); δ_τ [m] is the extent of a rough surface's diffuse excess delays.
Inside a cluster the paths are sorted by TOA (stable), so path 0 is z⁰ (docs/conventions.md
§Clusters); clusters are ordered by their path 0's TOA.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components

from slam5g.phy.config import SPEED_OF_LIGHT, ArrayConfig, PhyConfig
from slam5g.phy.crb import delay_std, integrated_snr
from slam5g.phy.estimator import EstimatedPaths

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: The groupings of :func:`cluster_paths` (module docstring).
LINKAGES = ("single", "modes")


@dataclass(frozen=True)
class ClusterParams:
    """Scales of the clustering distance (docs/phy.md §Clusters).

    Attributes
    ----------
    delta_u : δ_u, the spatial-frequency scale at both arrays [1].
    delta_tau : δ_τ, the delay scale [m].
    linkage : "modes" (trees climbing to the modes of the power density, module docstring; the
        default) or "single" (chains of links D ≤ 1).
    fermat : k of the Fermat rule (module docstring), in combined delay bounds; ``None``: off.
    specular_share : the share of a cluster's power its strongest path must hold for the Fermat
        rule to treat it as specular, or the step's earliest path for the LOS rule to treat it as
        dominant.
    los_cell : c of the LOS rule (module docstring), in resolution cells (c/B in delay, 1/(M s)
        in spatial frequency); ``None``: off.
    """

    delta_u: float = 0.5
    delta_tau: float = 60.0
    linkage: str = "modes"
    fermat: float | None = 3.0
    specular_share: float = 0.5
    los_cell: float | None = None

    def __post_init__(self) -> None:
        for name in ("delta_u", "delta_tau"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ClusterParams: {name} {value}, expected a number > 0")
        if self.fermat is not None and not (np.isfinite(self.fermat) and self.fermat >= 0):
            raise ValueError(f"ClusterParams: fermat {self.fermat}, expected a number of bounds >= 0")
        if self.los_cell is not None and not (np.isfinite(self.los_cell) and self.los_cell > 0):
            raise ValueError(f"ClusterParams: los_cell {self.los_cell}, expected a number of cells > 0")
        if not 0.0 < self.specular_share <= 1.0:
            raise ValueError(f"ClusterParams: specular_share {self.specular_share}, expected in (0, 1]")
        if self.linkage not in LINKAGES:
            raise ValueError(
                f"ClusterParams: linkage {self.linkage!r}, expected one of {', '.join(LINKAGES)}"
            )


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


def mode_labels(distance: Array, power: Array) -> Index:
    """Cluster labels 0, 1, … of K paths by climbing to the modes of their power density (module
    docstring).

    The density of path l is ρ_l = Σ_l' |g_l'|² max(0, 1 − D(l, l')) (a triangular Parzen window
    of radius D = 1, weighted by power, path l included).  Each path links to its nearest
    neighbour (smallest D ≤ 1) of higher density (ties in ρ: the higher row); a path with none is
    a mode.  The links form a forest, one tree per mode, and each tree is a cluster.

    Parameters
    ----------
    distance : (K, K) D [1], symmetric, zero diagonal.
    power : (K,) |g|² [linear].
    """
    k = len(power)
    density = np.clip(1.0 - distance, 0.0, None) @ power
    rank = np.lexsort((np.arange(k), density))  # ascending density, then row
    order = np.empty(k, dtype=np.int64)
    order[rank] = np.arange(k)
    uphill = (distance <= 1.0) & (order[None, :] > order[:, None])
    candidates = np.where(uphill, distance, np.inf)
    parent = np.argmin(candidates, axis=1)
    parent = np.where(np.isfinite(candidates[np.arange(k), parent]), parent, np.arange(k))
    forest = csr_array((np.ones(k), (np.arange(k), parent)), shape=(k, k))
    return connected_components(forest, directed=False)[1].astype(np.int64)


def single_labels(distance: Array) -> Index:
    """Cluster labels 0, 1, … of single linkage cut at D = 1: the connected components of the
    graph with an edge where D ≤ 1."""
    return connected_components(csr_array(distance <= 1.0), directed=False)[1].astype(np.int64)


def fermat_split(rows: Index, toa: Array, power: Array, std: Array, k: float, share: float) -> list[Index]:
    """The Fermat rule (module docstring) on one cluster's ``rows`` (sorted by TOA): the cluster
    without its early paths, then each early path alone.  ``toa`` [m], ``power`` |g|² and ``std``
    σ_τ [m] are per path of the step."""
    strongest = rows[np.argmax(power[rows])]
    if power[strongest] < share * power[rows].sum():
        return [rows]
    early = toa[rows] < toa[strongest] - k * np.hypot(std[rows], std[strongest])
    return [rows[~early], *(rows[i : i + 1] for i in np.flatnonzero(early))]


def frequency_cell(array: ArrayConfig) -> Array:
    """(2,) 1/(M_k s), the Rayleigh resolution in spatial frequency along each axis of a URA [1]
    (module docstring)."""
    return 1.0 / (np.array([array.rows, array.cols], dtype=float) * array.spacing)


def cell_distances(paths: EstimatedPaths, phy: PhyConfig, first: int) -> Array:
    """(K,) C(l) of the module docstring: how many resolution cells each path lies from path
    ``first``, in delay or in spatial frequency at either array, whichever is most [1]."""
    delay = np.abs(paths.toa - paths.toa[first]) * phy.bandwidth / SPEED_OF_LIGHT
    rx = np.abs(paths.nu_rx - paths.nu_rx[first]) / frequency_cell(phy.ue_array)
    tx = np.abs(paths.nu_tx - paths.nu_tx[first]) / frequency_cell(phy.bs_array)
    return np.maximum(delay, np.maximum(rx.max(axis=1), tx.max(axis=1)))


def los_split(rows: Index, power: Array, cells: Array, c: float, share: float) -> tuple[Index, Index]:
    """The LOS rule (module docstring) on the cluster ``rows`` (sorted by TOA) holding the step's
    earliest path ``rows[0]``: the paths it keeps and those that leave.  ``power`` |g|² and
    ``cells`` C(l) from ``rows[0]`` [resolution cells] are per path of the step."""
    first, others = rows[0], rows[1:]
    if not (np.all(power[first] > power[others]) or power[first] >= share * power[rows].sum()):
        return rows, rows[:0]
    inside = cells[rows] <= c
    return rows[inside], rows[~inside]


def grouped(
    rows: Index, distance: Array, power: Array, toa: Array, std: Array, params: ClusterParams
) -> list[Index]:
    """The clusters of the paths ``rows`` among themselves, each sorted by TOA: the grouping
    ``params.linkage`` on their distances D, then with ``params.fermat`` the Fermat rule.
    ``distance`` (K, K) D [1], ``power`` |g|², ``toa`` [m] and ``std`` σ_τ [m] are per path of the
    step."""
    among = distance[np.ix_(rows, rows)]
    labels = single_labels(among) if params.linkage == "single" else mode_labels(among, power[rows])
    members = []
    for label in np.unique(labels):
        part = rows[labels == label]
        members.append(part[np.argsort(toa[part], kind="stable")])
    if params.fermat is None:
        return members
    return [
        part
        for part_rows in members
        for part in fermat_split(part_rows, toa, power, std, params.fermat, params.specular_share)
    ]


def cluster_paths(paths: EstimatedPaths, phy: PhyConfig, params: ClusterParams | None = None) -> Clusters:
    """The clusters of estimated paths, by ``params.linkage``, with ``params.fermat`` the Fermat
    rule and with ``params.los_cell`` the LOS rule (module docstring).

    Parameters
    ----------
    paths : the estimator's output.
    phy : the radio configuration the paths were estimated with (σ², the grid, the arrays): the
        Fermat rule's delay bounds and the LOS rule's resolution cells.
    params : the scales, the grouping and the rules; ``None`` is the default
        :class:`ClusterParams`.

    Returns
    -------
    Clusters, each sorted by TOA, ordered by their first TOA.
    """
    params = ClusterParams() if params is None else params
    if len(paths) == 0:
        return Clusters((), ())
    distance = path_distances(paths, params)
    power = np.abs(paths.gain) ** 2
    std = delay_std(phy, integrated_snr(phy, paths.gain))
    members = grouped(np.arange(len(paths), dtype=np.int64), distance, power, paths.toa, std, params)
    if params.los_cell is not None:
        earliest = int(np.argmin(paths.toa))
        i = next(i for i, rows in enumerate(members) if earliest in rows)
        cells = cell_distances(paths, phy, earliest)
        members[i], left = los_split(members[i], power, cells, params.los_cell, params.specular_share)
        if len(left):
            members += grouped(left, distance, power, paths.toa, std, params)
    members.sort(key=lambda rows: (paths.toa[rows[0]], rows[0]))
    return Clusters(tuple(paths.z[rows] for rows in members), tuple(members))
