"""Where a surface's estimated paths went: the breakdown of a calibration record (docs/calibration.md
§Where a wall's paths go).

A calibration record of a visible surface is the size and the first path of its largest unmerged
cluster (:mod:`slam5g.phy.statistics`).  When that cluster has one path, the surface's other
estimated paths were either never there, or went elsewhere.  Each estimated path l is *owned* by
the true source with the largest cell energy E_i(l) (:func:`~slam5g.phy.labels.source_energy`),
when that source brings at least ``min_snr`` of integrated SNR into l's cells (the labelling's
clutter rule, per path).  Per visible surface and step, the owned paths are counted by where
they are:

- ``chosen``: in the record's cluster;
- ``split``: in another unmerged cluster with the surface's label;
- ``merged``: in a cluster with the surface's label whose purity is below ``min_purity``;
- ``elsewhere``: in a cluster labelled with another source, or clutter.

A one-path record is then *unresolved* (the surface owns at most one estimated path: its diffuse
power never became a path), *split*, *merged* or *elsewhere* (by the first that holds an owned
path outside the record's cluster, in that order).  The breakdown reads truth; it is a
diagnostic for calibration, never an estimator's input.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam5g.model.channel import channel
from slam5g.model.scenario import Scenario
from slam5g.phy.config import SPEED_OF_LIGHT, PhyConfig
from slam5g.phy.labels import LabelParams, snr_scale, source_energy
from slam5g.phy.paths import DIFFUSE, SPECULAR
from slam5g.phy.simulate import PhyStep
from slam5g.phy.statistics import record_cluster, visible_sources

#: The causes of a one-path record, in the order they are tested after ``unresolved``.
PLACES = ("split", "merged", "elsewhere")
#: The owner of an estimated path that no source brings ``min_snr`` into.
NO_SOURCE = np.iinfo(np.int64).min


@dataclass(frozen=True)
class SurfaceBreakdown:
    """One visible surface at one step.

    Attributes
    ----------
    label : the source label, "TYPE:j".
    kind : its type.
    specular_snr, diffuse_snr : integrated SNR |g|² N N_R N_T / σ² of its specular path and of
        its diffuse paths summed [linear].
    owned : estimated paths it owns (module docstring).
    size : the size of its record's cluster (0: no record, the surface undetected or merged).
    chosen, split, merged, elsewhere : its owned paths by place (module docstring).
    first_excess : τ⁰ − h_τ of the record's cluster [m] (NaN without a record).
    cell_share, cell_centroid : of the surface's diffuse power, the share whose excess delay
        τ − h_τ lies in the first delay cell [0, c/B), and that part's power-weighted mean
        excess delay [m] (NaN without diffuse power there): what an estimator that resolves
        the first cell as one path would report as its delay.
    """

    label: str
    kind: str
    specular_snr: float
    diffuse_snr: float
    owned: int
    size: int
    chosen: int
    split: int
    merged: int
    elsewhere: int
    first_excess: float
    cell_share: float
    cell_centroid: float

    @property
    def cause(self) -> str | None:
        """Why a one-path record has one path (module docstring); ``None`` for other records."""
        if self.size != 1:
            return None
        if self.owned <= 1:
            return "unresolved"
        return next((p for p in PLACES if getattr(self, p) > 0), "unresolved")


def _place(cluster: int, chosen: int, pure: list[int], ours: list[int]) -> str:
    """Where an owned path's cluster is, for the surface (module docstring)."""
    if cluster == chosen:
        return "chosen"
    if cluster in pure:
        return "split"
    return "merged" if cluster in ours else "elsewhere"


def _first_cell(excess: np.ndarray, power: np.ndarray, cell: float) -> tuple[float, float]:
    """The share of the power with excess delay in [0, cell) and its power-weighted mean excess."""
    total = float(power.sum())
    inside = (excess >= 0.0) & (excess < cell)
    part = float(power[inside].sum())
    centroid = float(power[inside] @ excess[inside]) / part if part > 0 else np.nan
    return (part / total if total > 0 else 0.0), centroid


def surface_breakdown(
    scenario: Scenario,
    done: PhyStep,
    state: np.ndarray,
    phy: PhyConfig,
    labelling: LabelParams | None = None,
) -> list[SurfaceBreakdown]:
    """The breakdown (module docstring) of every surface visible at the step's true state (7,)."""
    params = labelling or LabelParams()
    est, paths, scale = done.estimated, done.paths, snr_scale(phy)
    cell = SPEED_OF_LIGHT / phy.bandwidth
    owner = np.full(len(est), NO_SOURCE, dtype=np.int64)
    place_of = np.zeros(len(est), dtype=np.int64)
    if len(est):
        sources, energy = source_energy(est, paths, phy)
        best = np.argmax(energy, axis=1)
        owner = np.where(energy[np.arange(len(est)), best] * scale >= params.min_snr, sources[best], owner)
        for c, rows in enumerate(done.clusters.index):
            place_of[rows] = c
    out = []
    for label, kind, x in visible_sources(scenario, done.k, state):
        if kind not in ("SM", "MR", "VR"):
            continue
        j = int(label.split(":")[1])
        mine = paths.source == j
        ours = [c for c, name in enumerate(done.labels) if name == label]
        pure = [c for c in ours if done.purity[c] >= params.min_purity]
        chosen = pure[record_cluster([done.clusters.z[c] for c in pure])] if pure else -1
        count = dict.fromkeys(("chosen", "split", "merged", "elsewhere"), 0)
        for c in place_of[owner == j]:
            count[_place(int(c), chosen, pure, ours)] += 1
        h, _, _ = channel(kind, x, state, scenario.bs)
        first = float(done.clusters.z[chosen][0, 0] - h[0]) if chosen >= 0 else np.nan
        diffuse = mine & (paths.kind == DIFFUSE)
        share, centroid = _first_cell(paths.toa[diffuse] - h[0], paths.power[diffuse], cell)
        out.append(
            SurfaceBreakdown(
                label,
                kind,
                float(paths.power[mine & (paths.kind == SPECULAR)].sum() * scale),
                float(paths.power[diffuse].sum() * scale),
                int(np.count_nonzero(owner == j)),
                len(done.clusters.z[chosen]) if chosen >= 0 else 0,
                first_excess=first,
                cell_share=share,
                cell_centroid=centroid,
                **count,
            )
        )
    return out
