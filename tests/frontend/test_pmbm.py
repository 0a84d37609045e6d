"""The PMBM front end against hand-derived single-target cases (docs/pmbm.md)."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats
from support import BS, STATE, reference_diffuse_distance

from slam5g.frontend.params import PmbmParams
from slam5g.frontend.pmbm import PmbmFilter
from slam5g.frontend.sensor import StepClusters
from slam5g.frontend.update import detect, detection_probabilities
from slam5g.model.channel import los_channel, surface_channel
from slam5g.model.inverse import virtual_anchor_from_path
from slam5g.model.likelihood import TABLE_I, ClutterModel, FragmentModel
from slam5g.model.simulate import diffuse_paths

CLUTTER = ClutterModel(1.0, (0.0, 600.0))
C = 1.0 / (600 * 4 * np.pi**4)  # clutter intensity
ODDS = 0.1 / 0.9
SM_VA = np.array([200.0, 0, 40])  # wall x = 100
MR_VA = np.array([0.0, 200, 40])  # wall y = 100


def params(variant="all-paths", likelihood=TABLE_I, **kw):
    return PmbmParams(tuple(BS), likelihood, CLUTTER, 0.9, variant=variant, **kw)


def first_path(kind, va, state=STATE):
    z, _, _ = surface_channel(va, state, BS)
    return z + TABLE_I[kind].bias


def mr_cluster(n_paths, rng, kind="MR", va=MR_VA):
    z0 = first_path(kind, va)
    rest = diffuse_paths(va, STATE, BS, z0[0], n_paths - 1, TABLE_I[kind], 2.0, rng)
    return np.vstack([z0, rest[np.argsort(rest[:, 0])]])


def run_one(filter_, clusters, state=STATE, k=1):
    filter_.predict()
    return filter_.update(k, StepClusters.from_paths(clusters), state[None])


def only_bernoullis(f):
    rows = f.hypotheses[0].table[f.hypotheses[0].best]
    return rows[rows >= 0]


def test_specular_newborn_by_hand():
    f = PmbmFilter(params("specular"))
    log_l = run_one(f, [first_path("SM", SM_VA)])
    (row,) = only_bernoullis(f)
    b = f.bernoullis
    assert b.existence[row] == pytest.approx(0.1, rel=1e-12)  # r = r_new
    np.testing.assert_allclose(b.type_weights[row], 1 / 3)
    # the only hypothesis: BS missed (1 - p_D), cluster -> new landmark (c + rho_U = c (1 + o))
    assert log_l[0] == pytest.approx(math.log(0.1) + math.log(C) + math.log(1 + ODDS), rel=1e-12)
    assert f.landmarks() == []  # r = 0.1 < 0.4


def test_specular_newborn_gaussian_by_hand():
    """μ_b = VA of the first path; P_b = J diag(σ²) Jᵀ over TOA, AOA, then the Kalman update on
    the AOD (closed form, 2 x 2 innovation)."""
    f = PmbmFilter(params("specular"))
    z = first_path("SM", SM_VA)
    run_one(f, [z])
    (row,) = only_bernoullis(f)
    t = f.params.types.index("SM")
    std = np.array(TABLE_I["SM"].first_path_std)
    _, dv_dz, _ = virtual_anchor_from_path(z, STATE)
    p = dv_dz[:, :3] @ np.diag(std[:3] ** 2) @ dv_dz[:, :3].T
    _, dh, _ = surface_channel(SM_VA, STATE, BS)
    h = dh[3:5]
    s = h @ p @ h.T + np.diag(std[3:5] ** 2)
    gain = p @ h.T @ np.linalg.inv(s)
    expected = p - gain @ h @ p
    np.testing.assert_allclose(f.bernoullis.mean[row, t], SM_VA, atol=1e-9)
    np.testing.assert_allclose(f.bernoullis.cov[row, t], expected, rtol=2e-3, atol=1e-12)


def test_all_paths_one_path_newborn():
    f = PmbmFilter(params("all-paths"))
    run_one(f, [first_path("SM", SM_VA)])
    (row,) = only_bernoullis(f)
    r = (ODDS / 3) / (1 + ODDS / 3)  # pi_SM o / (1 + pi_SM o)
    assert f.bernoullis.existence[row] == pytest.approx(r, rel=1e-12)
    assert r == pytest.approx(0.036, abs=5e-4)
    np.testing.assert_allclose(f.bernoullis.type_weights[row], [1, 0, 0])  # MR, VR need >= 2, 4 paths


def test_all_paths_multipath_newborn_is_mapped_at_once(rng):
    f = PmbmFilter(params("all-paths"))
    run_one(f, [mr_cluster(3, rng)])
    (row,) = only_bernoullis(f)
    assert f.bernoullis.existence[row] == 1.0  # a multi-path cluster cannot be clutter
    np.testing.assert_allclose(f.bernoullis.type_weights[row], [0, 1, 0])  # 3 paths: only MR
    (lm,) = f.landmarks()
    assert lm.type == "MR" and np.linalg.norm(np.array(lm.position) - MR_VA) < 1.0


FRAGMENTS = FragmentModel(rate=0.7, geometric_p=0.2, excess_delay_mean=12.0, toa_range=(100.0, 400.0))


def test_a_multipath_newborn_needs_confirmation_where_fragments_exist(rng):
    """With fragments a 5-path cluster's newborn has r = ρ_U / (c_f(Z) + ρ_U) < 1: ρ_U read off
    the run without fragments (its likelihood is (1 - p_D) ρ_U, r = 1), c_f(Z) by hand; the
    newborn's types and Gaussian are those without fragments."""
    paths = mr_cluster(5, rng, "VR")
    plain, with_fragments = (
        PmbmFilter(params()),
        PmbmFilter(params(likelihood=TABLE_I.with_fragments(FRAGMENTS))),
    )
    log_rho = float(run_one(plain, [paths])[0]) - math.log(0.1)
    log_l = float(run_one(with_fragments, [paths])[0])
    excess = float(np.sum(paths[1:, 0] - paths[0, 0]))
    log_cf = math.log(0.7 / (300 * 4 * math.pi**4)) + math.log(0.2) + 3 * math.log(0.8)
    log_cf += -excess / 12.0 - 4 * math.log(12.0)
    assert log_l == pytest.approx(math.log(0.1) + np.logaddexp(log_cf, log_rho), rel=1e-12)
    (row,) = only_bernoullis(with_fragments)
    (plain_row,) = only_bernoullis(plain)
    r = 1.0 / (1.0 + math.exp(log_cf - log_rho))
    assert with_fragments.bernoullis.existence[row] == pytest.approx(r, rel=1e-9)
    assert 0.0 < r < 1.0 and plain.bernoullis.existence[plain_row] == 1.0
    np.testing.assert_array_equal(
        with_fragments.bernoullis.type_weights[row], plain.bernoullis.type_weights[plain_row]
    )
    np.testing.assert_array_equal(with_fragments.bernoullis.mean[row], plain.bernoullis.mean[plain_row])


def test_fragments_of_rate_zero_change_nothing(rng):
    """A fragment row of rate 0 (whatever its other fields) is the paper's model, bit for bit."""
    paths = [mr_cluster(5, rng, "VR"), first_path("SM", SM_VA), mr_cluster(3, rng)]
    idle = TABLE_I.with_fragments(FragmentModel(0.0, 0.3, 5.0, (0.0, 10.0)))
    a, b = PmbmFilter(params()), PmbmFilter(params(likelihood=idle))
    assert run_one(a, paths)[0] == run_one(b, paths)[0]
    np.testing.assert_array_equal(a.bernoullis.existence, b.bernoullis.existence)
    np.testing.assert_array_equal(a.bernoullis.mean, b.bernoullis.mean)


def test_all_paths_type_weights_by_hand(rng):
    """A 5-path cluster can be MR or VR: w ∝ π p(|Z| | m) Π N(d̂(z^l, s, μ_b,m); 0.435, 0.3²)."""
    paths = mr_cluster(5, rng, "VR")
    f = PmbmFilter(params("all-paths"))
    run_one(f, [paths])
    (row,) = only_bernoullis(f)
    log_w = []
    for kind in ("MR", "VR"):
        lik = TABLE_I[kind]
        mu = virtual_anchor_from_path(paths[0] - lik.bias, STATE)[0]
        d = [reference_diffuse_distance(z, STATE, mu, BS) for z in paths[1:]]
        size = math.log(lik.geometric_p) + (5 - lik.min_paths) * math.log(1 - lik.geometric_p)
        log_w.append(size + stats.norm(0.435, 0.3).logpdf(d).sum())
    w = np.exp(np.array(log_w) - np.logaddexp(*log_w))
    np.testing.assert_allclose(f.bernoullis.type_weights[row], [0, *w], rtol=1e-9)


def test_second_detection_maps_a_one_path_newborn():
    for variant in ("specular", "all-paths"):
        f = PmbmFilter(params(variant))
        run_one(f, [first_path("SM", SM_VA)])
        assert f.landmarks() == []
        run_one(f, [first_path("SM", SM_VA)], k=2)
        (lm,) = f.landmarks()
        assert lm.type == "SM" and lm.existence == 1.0 and lm.history == ((1, 0), (2, 0))


def test_clutter_never_enters_the_map():
    """A lone one-path cluster that is never seen again decays and is pruned."""
    for variant in ("specular", "all-paths"):
        f = PmbmFilter(params(variant))
        run_one(f, [first_path("SM", SM_VA)])
        for k in range(2, 12):
            run_one(f, [], k=k)
            assert f.landmarks() == []
        assert len(f.bernoullis) == 0


def test_misdetection_behind_the_surface_leaves_existence_unchanged(rng):
    f = PmbmFilter(params("all-paths"))
    run_one(f, [mr_cluster(3, rng)])
    behind = STATE.copy()
    behind[1] = 120.0  # beyond the wall y = 100
    f.predict()
    (row,) = only_bernoullis(f)
    r_predicted = f.bernoullis.existence[row]
    assert r_predicted == pytest.approx(0.99)
    f.update(2, StepClusters.from_paths([]), behind[None])
    (row,) = only_bernoullis(f)
    assert f.bernoullis.existence[row] == r_predicted
    # visible and missed: r (1 - p_D) / (1 - r p_D)
    f.predict()
    r = f.bernoullis.existence[only_bernoullis(f)[0]]
    f.update(3, StepClusters.from_paths([]), STATE[None])
    assert f.bernoullis.existence[only_bernoullis(f)[0]] == pytest.approx(r * 0.1 / (1 - 0.9 * r))


def closed_form(kind, mean, cov, paths, prior_weight):
    """Stacked Kalman update of the first path and the d̂ rows (numerical d̂ Jacobian)."""
    lik = TABLE_I[kind]
    h, dh, _ = surface_channel(mean, STATE, BS)
    e = paths[0] - lik.bias - h
    e[[1, 3]] = (e[[1, 3]] + np.pi) % (2 * np.pi) - np.pi
    res, rows, var = [e], [dh], list(lik.std**2)
    if lik.multipath:
        for z in paths[1:]:
            grad = [
                reference_diffuse_distance(z, STATE, mean + dx, BS)
                - reference_diffuse_distance(z, STATE, mean - dx, BS)
                for dx in np.eye(3) * 1e-6
            ]
            res.append(np.array([0.435 - reference_diffuse_distance(z, STATE, mean, BS)]))
            rows.append(np.array(grad)[None] / 2e-6)
            var.append(0.09)
    e, hh = np.concatenate(res), np.vstack(rows)
    s = hh @ cov @ hh.T + np.diag(var)
    gain = cov @ hh.T @ np.linalg.inv(s)
    log_rho = (
        math.log(prior_weight)
        + lik.log_size(len(paths))
        + stats.multivariate_normal(np.zeros(len(e)), s).logpdf(e)
    )
    return mean + gain @ e, cov - gain @ hh @ cov, log_rho


@pytest.mark.parametrize("n_paths", [1, 4, 6])
def test_detection_update_equals_the_closed_form_kalman_update(rng, n_paths):
    """The EKF update of a known Gaussian against the stacked Kalman update (first path + d̂ rows),
    per type; the Bernoulli's weight is r Σ_m w_m p_D ℓ_m(Z)."""
    p = params("all-paths", linearisation="ekf", iterations=1)
    mean = MR_VA + np.array([0.3, -0.2, 0.1])
    cov = np.diag([0.5, 0.2, 0.3]) ** 2
    paths = mr_cluster(n_paths, rng, "VR") if n_paths > 1 else first_path("SM", MR_VA)[None]
    m = len(p.types)
    tw = np.array([[0.2, 0.5, 0.3]])
    means = np.broadcast_to(mean, (1, m, 3)).copy()
    covs = np.broadcast_to(cov, (1, m, 3, 3)).copy()
    p_d = detection_probabilities(p, means, STATE[None])
    det = detect(p, np.array([0.8]), tw, means, covs, STATE[None], p_d, StepClusters.from_paths([paths]))
    expected = {}
    det_mean, det_cov = det.gaussians(np.array([0]), np.array([0]))
    for t, kind in enumerate(p.types):
        post_mean, post_cov, log_rho = closed_form(kind, mean, cov, paths, 0.8 * 0.9 * tw[0, t])
        expected[kind] = log_rho
        if np.isfinite(log_rho):
            np.testing.assert_allclose(det_mean[0, t], post_mean, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(det_cov[0, t], post_cov, rtol=1e-5, atol=1e-9)
    total = np.logaddexp.reduce(list(expected.values()))
    assert det.log_weight[0, 0] == pytest.approx(total, rel=1e-9)
    w = np.exp(np.array(list(expected.values())) - total)
    np.testing.assert_allclose(det.type_weights[0, 0], w, atol=1e-12)
    assert np.sum(w > 0) == (1 if n_paths < 4 else 2)


def test_the_bs_explains_the_los_path():
    f = PmbmFilter(params("all-paths"))
    z, _, _ = los_channel(STATE, BS)
    log_l = run_one(f, [z])
    expected = math.log(0.9) + TABLE_I["BS"].log_first_path(z, z)
    assert log_l[0] == pytest.approx(expected, rel=1e-9)
    assert len(f.bernoullis) == 0  # a LOS path is not a wall (VA within 1 m of the BS)


def test_hypothesis_weights_normalise_under_ambiguity(rng):
    """Two walls whose clusters are swapped in and out by missed detections and heavy clutter."""
    f = PmbmFilter(params("specular", prune_weight=1e-6))
    near = SM_VA + np.array([0.0, 3.0, 0.0])
    counts = []
    for k in range(1, 9):
        clusters = [
            first_path("SM", SM_VA) + rng.normal(0, 0.004, 5),
            first_path("SM", near) + rng.normal(0, 0.004, 5),
        ]
        clusters = [c for c in clusters if rng.random() < 0.7]
        f.predict()
        f.update(k, StepClusters.from_paths(clusters), STATE[None])
        w = f.hypotheses[0].log_weight
        assert np.exp(w).sum() == pytest.approx(1.0, abs=1e-12)
        counts.append(len(w))
    assert max(counts) > 1


def test_a_known_los_blockage_means_the_bs_cannot_be_detected():
    p = params("all-paths", known_los_blocked=((1, 1),))
    assert p.bs_detection_probability(1) == 0.0 and p.bs_detection_probability(2) == 0.9
    f = PmbmFilter(p)
    z, _, _ = los_channel(STATE, BS)
    assert run_one(f, [z])[0] == pytest.approx(math.log(C), rel=1e-12)  # only clutter remains


def test_params_from_the_estimator_configuration():
    from slam5g.catalog import load_scenario

    assert PmbmParams.from_config(load_scenario("paper").estimator).types == ("SM", "MR", "VR")
    kim = PmbmParams.from_config(load_scenario("kim2020").estimator, "specular")
    assert kim.types == ("SM", "MR", "VR", "SP") and kim.visibility_radius == 50.0
    with pytest.raises(ValueError, match="variant"):
        replace(kim, variant="both")


def test_the_best_hypothesis_records_its_bs_detections(rng):
    f = PmbmFilter(params("all-paths"))
    z_los, _, _ = los_channel(STATE, BS)
    run_one(f, [mr_cluster(3, rng), z_los], k=1)
    run_one(f, [z_los, mr_cluster(3, rng)], k=2)
    run_one(f, [mr_cluster(3, rng)], k=3)
    assert f.bs_detections() == ((1, 1), (2, 0))
    (lm,) = f.landmarks()
    assert lm.history == ((1, 0), (2, 1), (3, 0))


def test_a_bs_row_of_several_paths_takes_the_los_with_its_cell(rng):
    """With a BS row of several paths (docs/likelihood.md §A BS cluster of several paths) the BS
    explains a two-path cluster at the LOS: l = p_D N(z0; h) p(2) Exp(τ^1 − τ^0; μ_e) by hand,
    where the one-path row gives it weight 0."""
    from slam5g.frontend.update import bs_detections
    from slam5g.model.channel import los_path
    from slam5g.model.likelihood import TypeLikelihood

    row = TypeLikelihood(1, 0.6, (0.0,) * 5, TABLE_I["BS"].first_path_std, excess_delay_mean=2.0)
    h = los_path(STATE, BS)
    z0 = h + np.array([0.001, 0.0, 5e-5, 0.0, -5e-5])
    cluster = np.vstack([z0, z0 + [1.2, 0.3, 0.1, 0.2, 0.0]])
    clusters = StepClusters.from_paths([cluster, z0[None]])
    log_l, log_miss = bs_detections(
        params(likelihood=TABLE_I.with_rows({"BS": row})), 1, clusters, STATE[None]
    )
    first = float(np.sum(stats.norm.logpdf(z0 - h, 0.0, row.std)))
    expected = math.log(0.9) + first + math.log(0.6 * 0.4) - 1.2 / 2.0 - math.log(2.0)
    assert log_l[0, 0] == pytest.approx(expected, rel=1e-12)
    assert log_l[0, 1] == pytest.approx(math.log(0.9) + first + math.log(0.6), rel=1e-12)
    assert log_miss == pytest.approx(math.log(0.1))
    one_path, _ = bs_detections(params(), 1, clusters, STATE[None])
    assert one_path[0, 0] == -np.inf and np.isfinite(one_path[0, 1])
