"""The breakdown of calibration records: where a surface's estimated paths went
(docs/calibration.md §Where a wall's paths go)."""

from __future__ import annotations

import numpy as np
import pytest

from slam5g.catalog import load_scenario
from slam5g.model.geometry import unit_vector
from slam5g.model.simulate import seed_stream
from slam5g.phy.array import spatial_frequencies
from slam5g.phy.breakdown import surface_breakdown
from slam5g.phy.clusters import Clusters
from slam5g.phy.config import SPEED_OF_LIGHT, phy_config
from slam5g.phy.estimator import EstimatedPaths
from slam5g.phy.geometric import geometric_paths
from slam5g.phy.labels import snr_scale
from slam5g.phy.paths import DIFFUSE, LOS, SPECULAR
from slam5g.phy.simulate import PhyStep

PAPER = load_scenario("paper")
PHY = phy_config(PAPER)
STATE = np.asarray(PAPER.vehicle.initial_state, dtype=float)
PATHS = geometric_paths(PAPER, PHY, 1, STATE, seed_stream(0, 0))
MR1, VR2 = 1, 2


def _strongest_diffuse(source: int, count: int, away_from: float) -> list[int]:
    """The ``count`` strongest diffuse paths of a source more than two delay cells from a delay
    and from each other (so that each is its own estimated path's owner)."""
    cell = SPEED_OF_LIGHT / PHY.bandwidth
    rows = np.flatnonzero((PATHS.source == source) & (PATHS.kind == DIFFUSE))
    picked: list[int] = []
    for i in rows[np.argsort(-PATHS.power[rows])]:
        if all(abs(PATHS.toa[i] - t) > 2 * cell for t in [away_from, *PATHS.toa[picked]]):
            picked.append(int(i))
        if len(picked) == count:
            return picked
    raise AssertionError("not enough separated diffuse paths")


(LOS_ROW,) = np.flatnonzero(PATHS.kind == LOS)
(SPEC_ROW,) = np.flatnonzero((PATHS.kind == SPECULAR) & (PATHS.source == MR1))
D1, D2 = _strongest_diffuse(MR1, 2, PATHS.toa[SPEC_ROW])
(VR_ROW,) = _strongest_diffuse(VR2, 1, -1e9)
#: The estimated paths: exactly these true paths, named.
ROWS = {"los": LOS_ROW, "spec": SPEC_ROW, "d1": D1, "d2": D2, "vr": VR_ROW}


def _step(groups: list[tuple[list[str], str, float]]) -> PhyStep:
    """A step whose estimated paths are the named true paths, grouped and labelled by hand."""
    names = sorted(ROWS, key=lambda n: PATHS.toa[ROWS[n]])
    true = PATHS.select(np.array([ROWS[n] for n in names]))
    nu_r = spatial_frequencies(PHY.ue_array, unit_vector(true.aoa_az, true.aoa_el)[0])
    nu_t = spatial_frequencies(PHY.bs_array, unit_vector(true.aod_az, true.aod_el)[0])
    est = EstimatedPaths(true.toa, true.aoa_az, true.aoa_el, true.aod_az, true.aod_el, true.gain, nu_r, nu_t)
    index = [np.array(sorted(names.index(n) for n in members), dtype=np.int64) for members, _, _ in groups]
    clusters = Clusters(tuple(est.z[i] for i in index), tuple(index))
    labels = tuple(label for _, label, _ in groups)
    return PhyStep(1, PATHS, np.zeros(0), est, clusters, labels, tuple(p for _, _, p in groups))


def _by_label(groups):
    return {b.label: b for b in surface_breakdown(PAPER, _step(groups), STATE, PHY)}


def test_a_wall_split_over_clusters_is_told_from_one_never_resolved():
    out = _by_label(
        [
            (["los"], "BS", 1.0),
            (["spec"], "MR:1", 1.0),
            (["d1"], "MR:1", 1.0),
            (["d2"], "clutter", 1.0),
            (["vr"], "VR:2", 1.0),
        ]
    )
    assert set(out) == {"SM:0", "MR:1", "VR:2", "MR:3"}  # every visible surface, the BS not
    mr = out["MR:1"]
    # the tie between two one-path clusters goes to the earliest first path: the specular one
    assert (mr.owned, mr.size, mr.chosen, mr.split, mr.merged, mr.elsewhere) == (3, 1, 1, 1, 0, 1)
    assert mr.cause == "split" and mr.first_excess == pytest.approx(0.0, abs=1e-9)
    scale = snr_scale(PHY)
    assert mr.specular_snr == pytest.approx(PATHS.power[SPEC_ROW] * scale)
    diffuse = (PATHS.source == MR1) & (PATHS.kind == DIFFUSE)
    assert mr.diffuse_snr == pytest.approx(PATHS.power[diffuse].sum() * scale)
    # the first delay cell of the wall's diffuse power, by hand
    cell = SPEED_OF_LIGHT / PHY.bandwidth
    excess = PATHS.toa[diffuse] - PATHS.toa[SPEC_ROW]
    inside = (excess >= 0) & (excess < cell)
    power = PATHS.power[diffuse]
    assert mr.cell_share == pytest.approx(power[inside].sum() / power.sum())
    assert mr.cell_centroid == pytest.approx(np.average(excess[inside], weights=power[inside]))
    assert 0 < mr.cell_share < 1 and 0 < mr.cell_centroid < cell
    vr = out["VR:2"]
    assert (vr.owned, vr.size, vr.cause) == (1, 1, "unresolved") and vr.first_excess > 0
    for name in ("SM:0", "MR:3"):  # visible, owning no estimated path: no record
        assert (out[name].owned, out[name].size, out[name].cause) == (0, 0, None)
        assert np.isnan(out[name].first_excess)


def test_paths_in_a_merged_cluster_or_under_another_label_are_named():
    merged = _by_label(
        [(["los"], "BS", 1.0), (["spec", "d1"], "MR:1", 0.5), (["d2"], "MR:1", 1.0), (["vr"], "VR:2", 1.0)]
    )["MR:1"]
    assert (merged.size, merged.chosen, merged.merged, merged.cause) == (1, 1, 2, "merged")
    elsewhere = _by_label([(["los", "d1"], "BS", 1.0), (["spec"], "MR:1", 1.0), (["d2", "vr"], "VR:2", 1.0)])
    assert (elsewhere["MR:1"].elsewhere, elsewhere["MR:1"].cause) == (2, "elsewhere")
    # a record with more than one path has no cause, wherever the rest went
    two = _by_label([(["los"], "BS", 1.0), (["spec", "d1"], "MR:1", 1.0), (["d2", "vr"], "VR:2", 1.0)])
    assert (two["MR:1"].size, two["MR:1"].elsewhere, two["MR:1"].cause) == (2, 1, None)
