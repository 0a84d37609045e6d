"""Truth labels of estimated clusters: the energy association of docs/phy.md §Labels.

An estimated path l collects, from each true source i (the BS, a landmark), the energy of that
source's paths inside l's resolution cell:

.. math::
    E_i(l) = \\sum_{p \\in i} |g_p|^2\\, K_\\tau(\\hat\\tau_l - \\tau_p)\\,
             K_R(\\hat\\nu_{R,l} - \\nu_{R,p})\\, K_T(\\hat\\nu_{T,l} - \\nu_{T,p}),

with K the normalised Fejér kernels of the subcarrier grid and of each array axis
(K(0) = 1; the first zeros one resolution cell away):
K_τ(Δ) = |Σ_n e^{-j2π n' Δf Δ / c}|² / N² and, per axis with M elements and spacing s,
K(Δν) = |Σ_i e^{j2π s i' Δν}|² / M².  A cluster is labelled with the source that holds the
largest share of Σ_{l ∈ cluster} E_i(l); a cluster whose best source brings less than
``min_snr`` of integrated SNR into its cells (E · N N_R N_T / σ²) is clutter.  A cluster's
*purity* is its source's share of Σ_i E_i over all sources: below ``min_purity`` the cluster
merges sources (calibration counts it apart, docs/calibration.md §Records).

These labels are truth: they go to metrics and bounds only, never to an estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slam5g.model.geometry import unit_vector
from slam5g.phy.array import spatial_frequencies
from slam5g.phy.clusters import Clusters
from slam5g.phy.config import SPEED_OF_LIGHT, ArrayConfig, PhyConfig
from slam5g.phy.estimator import EstimatedPaths
from slam5g.phy.paths import BS_SOURCE, PathSet

Array = NDArray[np.float64]
Index = NDArray[np.int64]

CLUTTER = "clutter"


@dataclass(frozen=True)
class LabelParams:
    """min_snr : the integrated SNR [linear] a source must bring into a cluster's cells for the
    cluster to be that source's rather than clutter.
    min_purity : the share of a cluster's energy its source must hold for the cluster to be that
    source's alone (below it, the cluster merges sources)."""

    min_snr: float = 10.0
    min_purity: float = 0.9

    def __post_init__(self) -> None:
        if not (np.isfinite(self.min_snr) and self.min_snr > 0):
            raise ValueError(f"LabelParams: min_snr {self.min_snr}, expected a number > 0")
        if not 0.5 <= self.min_purity <= 1.0:
            raise ValueError(f"LabelParams: min_purity {self.min_purity}, expected a share in [0.5, 1]")


def fejer(x: Array, count: int) -> Array:
    """|Σ_{i'} e^{j2π i' x}|² / count² over centred indices i' (count of them), = 1 at x = 0.

    ``x`` is the phase step in cycles; the kernel is periodic with period 1.
    """
    x = np.asarray(x, dtype=float)
    den = count * np.sin(np.pi * x)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(np.abs(den) > 1e-12, (np.sin(np.pi * count * x) / den) ** 2, 1.0)
    return k


def _array_kernel(array: ArrayConfig, dnu: Array) -> Array:
    """Product over the two axes of the array's Fejér kernels for frequency offsets (..., 2)."""
    return fejer(array.spacing * dnu[..., 0], array.rows) * fejer(array.spacing * dnu[..., 1], array.cols)


def cell_energy(estimated: EstimatedPaths, truth: PathSet, phy: PhyConfig) -> Array:
    """(K, L) |g_p|² K_τ K_R K_T of every true path p in the cell of every estimated path l."""
    nu_r = spatial_frequencies(phy.ue_array, unit_vector(truth.aoa_az, truth.aoa_el)[0])
    nu_t = spatial_frequencies(phy.bs_array, unit_vector(truth.aod_az, truth.aod_el)[0])
    step = phy.subcarrier_spacing / SPEED_OF_LIGHT  # cycles per metre of delay and subcarrier
    k_tau = fejer((estimated.toa[:, None] - truth.toa[None, :]) * step, phy.subcarriers)
    k_r = _array_kernel(phy.ue_array, estimated.nu_rx[:, None, :] - nu_r[None, :, :])
    k_t = _array_kernel(phy.bs_array, estimated.nu_tx[:, None, :] - nu_t[None, :, :])
    return truth.power[None, :] * k_tau * k_r * k_t


def source_energy(estimated: EstimatedPaths, truth: PathSet, phy: PhyConfig) -> tuple[Index, Array]:
    """The true sources (S,) (ascending: the BS's −1 first) and E_i(l) (K, S), each source's energy
    in each estimated path's cells (module docstring)."""
    sources = np.unique(truth.source)
    energy = cell_energy(estimated, truth, phy)  # (K, L)
    per_source = np.stack([energy[:, truth.source == s].sum(axis=1) for s in sources], axis=-1)
    return sources, per_source.reshape(len(estimated), len(sources))


def snr_scale(phy: PhyConfig) -> float:
    """N N_R N_T / σ²: the factor from a power |g|² (or an energy E) to integrated SNR [linear]."""
    return phy.subcarriers * phy.ue_array.elements * phy.bs_array.elements / phy.noise_variance


def cluster_labels(
    clusters: Clusters,
    estimated: EstimatedPaths,
    truth: PathSet,
    landmarks: list[tuple[str, Array]],
    phy: PhyConfig,
    params: LabelParams | None = None,
) -> tuple[list[str], list[float]]:
    """The ``source`` label of each cluster: "BS", "TYPE:j" (landmark j of ``landmarks``, the
    scenario's order) or "clutter", and its purity (module docstring; 1 for clutter).  A cluster
    whose strongest source is negative but not the BS's (−1), a ray tracer's unmodelled paths
    (docs/raytrace.md §Labels), is clutter too."""
    params = params or LabelParams()
    if not len(clusters):
        return [], []
    sources, per_source = source_energy(estimated, truth, phy)
    scale = snr_scale(phy)
    labels, purity = [], []
    for rows in clusters.index:
        totals = per_source[rows].sum(axis=0) if len(sources) else np.zeros(0)
        if not len(totals) or totals.max() * scale < params.min_snr:
            labels.append(CLUTTER)
            purity.append(1.0)
            continue
        source = int(sources[int(np.argmax(totals))])
        if source == BS_SOURCE:
            labels.append("BS")
        else:  # a negative source other than the BS is no landmark (a ray tracer's multi-bounce paths)
            labels.append(CLUTTER if source < 0 else f"{landmarks[source][0]}:{source}")
        purity.append(float(totals.max() / totals.sum()))
    return labels, purity
