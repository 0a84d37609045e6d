"""A newborn's visibility v_m under the first path's TOA noise, and the error that names the
cluster nothing can explain (docs/pmbm.md §Birth, §Hypotheses)."""

import math

import numpy as np
import pytest
from scipy import stats
from support import BS, STATE

from slam5g.frontend.birth import log_visibility
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.pmbm import FilterError, PmbmFilter
from slam5g.frontend.sensor import StepClusters
from slam5g.model.channel import los_channel, surface_channel
from slam5g.model.likelihood import TABLE_I, ClutterModel, FragmentModel

CLUTTER = ClutterModel(1.0, (0.0, 600.0))
C = 1.0 / (600 * 4 * np.pi**4)  # clutter intensity
ODDS = 0.1 / 0.9
SM_VA = np.array([200.0, 0, 40])  # wall x = 100
LOS = float(np.linalg.norm(STATE[0:3] - BS))


def run_one(clusters, variant="all-paths", likelihood=TABLE_I):
    f = PmbmFilter(PmbmParams(tuple(BS), likelihood, CLUTTER, 0.9, variant=variant))
    f.predict()
    return f, f.update(1, StepClusters.from_paths(clusters), STATE[None])


def shortened(z, excess):
    """The path z with its TOA set to the LOS's plus ``excess`` [m]."""
    z = np.array(z, dtype=float)
    z[0] = LOS + STATE[6] + excess
    return z


def test_a_first_path_shorter_than_the_los_is_a_surface_with_probability_phi():
    """A one-path cluster in the SM wall's direction whose TOA is one σ_τ,SM shorter than the LOS:
    its VA at μ_b is not visible (the hard cut gave ρ_U = 0), but its path is longer than the
    LOS with probability Φ(−1).  Only SM allows |Z| = 1, so ρ_U = c o Φ(−1) / 3 and the step's
    likelihood is (1 − p_D) (c + ρ_U) (the BS is missed: the AOA is 90° off the LOS)."""
    sigma = TABLE_I["SM"].first_path_std[0]
    z, _, _ = surface_channel(SM_VA, STATE, BS)
    _, log_l = run_one([shortened(z, -sigma)])
    rho = C * ODDS * stats.norm.cdf(-1.0) / 3
    assert log_l[0] == pytest.approx(math.log(0.1) + math.log(C + rho), rel=1e-12)


def test_far_longer_paths_keep_a_visibility_of_one():
    """8.3 σ_τ beyond the LOS, Φ is 1 in double precision, so walls well behind the LOS weigh
    what the hard cut gave them; 8 σ_τ short of it, v is below 1e-15, and 60 σ_τ short still
    finite (no underflow to an impossible cluster)."""
    params = PmbmParams(tuple(BS), TABLE_I, CLUTTER, 0.9)
    z, _, _ = surface_channel(SM_VA, STATE, BS)
    for t, kind in enumerate(params.types):
        row = TABLE_I[kind]
        excess = np.array([8.3, -8.0, -60.0])[:, None] * row.first_path_std[0]
        first = np.array([shortened(z, row.first_path_bias[0] + e) for e in excess[:, 0]])
        rows = params.rows.take([t] * 3)
        log_v = log_visibility(params, kind, rows, first, np.repeat(STATE[None], 3, axis=0), SM_VA[None])
        assert log_v[0] == 0.0 and log_v[1] < math.log(1e-15)
        assert log_v[2] == pytest.approx(stats.norm.logcdf(-60.0), rel=1e-9)
    _, log_l = run_one([shortened(z, 8.3 * TABLE_I["SM"].first_path_std[0])])
    assert log_l[0] == pytest.approx(math.log(0.1) + math.log(C * (1 + ODDS / 3)), rel=1e-15)


def test_a_multipath_cluster_shorter_than_the_los_is_born():
    """A 3-path cluster (only MR allows it) with a first path 0.4 m shorter than the LOS (the
    street canyon's 51-path wall cluster at step 1) is a newborn MR with r = 1, not an error."""
    z, _, _ = surface_channel(SM_VA, STATE, BS)
    first = shortened(z, -0.4)
    cluster = np.vstack([first, first + [1.0, 0.01, 0, 0.01, 0], first + [2.0, -0.01, 0, -0.01, 0]])
    f, log_l = run_one([cluster])
    assert np.isfinite(log_l[0])
    rows = f.hypotheses[0].table[f.hypotheses[0].best]
    (row,) = rows[rows >= 0]
    assert f.bernoullis.existence[row] == 1.0
    np.testing.assert_allclose(f.bernoullis.type_weights[row], [0, 1, 0])


def test_the_error_names_the_cluster_and_what_cannot_explain_it():
    """A 2-path cluster at the LOS (the LOS and a ground bounce merged by the clustering): the BS
    row has one path, a multi-path cluster is not clutter, SM has one path, VR four, and every
    type's VA of the LOS lies at the BS."""
    z, _, _ = los_channel(STATE, BS)
    cluster = np.vstack([z, z + [2.0, 0, 0.05, 0, -0.05]])
    with pytest.raises(FilterError) as e:
        run_one([cluster])
    message = str(e.value)
    assert message.startswith("step 1: no association of its 1 clusters is possible (sizes [2]): cluster 0 ")
    assert "(2 paths, first TOA" in message and "not the BS (the BS row has 1 path)" in message
    assert "not clutter (it has several paths and the likelihood table has no fragments)" in message
    assert "(SM: its VA is at the BS, |Z| = 2 impossible; MR: its VA is at the BS; VR:" in message
    assert len(message.splitlines()) == 1


def test_fragments_explain_the_cluster_nothing_else_can():
    """The same LOS cluster with a fragment row: the run goes on, the cluster is a fragment (no
    landmark), and the step's likelihood is (1 - p_D) c_f(Z), BS missed, computed by hand."""
    z, _, _ = los_channel(STATE, BS)
    cluster = np.vstack([z, z + [2.0, 0, 0.05, 0, -0.05]])
    fragments = FragmentModel(rate=0.5, geometric_p=0.3, excess_delay_mean=8.0, toa_range=(0.0, 600.0))
    f, log_l = run_one([cluster], likelihood=TABLE_I.with_fragments(fragments))
    log_cf = math.log(0.5 / (600 * 4 * math.pi**4)) + math.log(0.3) - 2.0 / 8.0 - math.log(8.0)
    assert log_l[0] == pytest.approx(math.log(0.1) + log_cf, rel=1e-12)
    assert f.landmarks() == [] and f.last.clutter_only == 1.0
    g, _ = run_one(
        [cluster, shortened(surface_channel(SM_VA, STATE, BS)[0], 50.0)], likelihood=f.params.likelihood
    )
    assert g.last.clutter_only == 1.0  # the SM path has a newborn
