"""The geometric rough-surface path source: free-space powers, the model's channel geometry, the
scattering patterns' normalisation, and the Monte-Carlo diffuse power against an independent
quadrature of the same integral."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from slam5g.catalog import load_scenario
from slam5g.model.channel import los_channel, scatter_channel, surface_channel
from slam5g.model.environment import incidence_point, signed_distance
from slam5g.model.vehicle import trajectory
from slam5g.phy.config import PhyConfig
from slam5g.phy.geometric import (
    DEFAULT_ROUGHNESS,
    default_extent,
    diffuse_intensity,
    directive_normalisation,
    extent_coordinates,
    geometric_paths,
    inside_extent,
    proposal_density,
    sample_proposal,
    scattering_pattern,
)
from slam5g.phy.paths import BS_SOURCE, DIFFUSE, LOS, SCATTERED, SPECULAR, PathSet

PAPER = load_scenario("paper")
KIM = load_scenario("kim2020")
STATE = np.asarray(PAPER.vehicle.initial_state)
PHY = PhyConfig()
LAM = PHY.wavelength


def paths_of(scenario=PAPER, state=STATE, seed=0, phy=PHY, k=1) -> PathSet:
    return geometric_paths(scenario, phy, k, state, np.random.default_rng(seed))


def with_surface(j: int, scenario=PAPER, **fields):
    surfaces = list(scenario.surfaces)
    surfaces[j] = replace(surfaces[j], **fields)
    return replace(scenario, surfaces=tuple(surfaces))


def free_space(d):
    return (LAM / (4 * math.pi * d)) ** 2


# -- LOS, specular, labels -------------------------------------------------------------------------


def test_the_los_power_at_81_26_m_is_free_space(rng):
    paths = geometric_paths(PAPER, PHY, 1, STATE, rng)
    los = paths.select(paths.kind == LOS)
    assert len(los) == 1 and los.source[0] == BS_SOURCE
    assert np.linalg.norm(PAPER.bs - STATE[:3]) == pytest.approx(81.26, abs=0.005)
    assert 10 * math.log10(los.power[0]) == pytest.approx(-99.59, abs=0.005)
    np.testing.assert_array_equal(los.z[0], los_channel(STATE, PAPER.bs)[0])
    np.testing.assert_array_equal(los.point[0], PAPER.bs)


def test_a_blocked_los_has_no_path():
    blocked = replace(PAPER, sensor=replace(PAPER.sensor, los_blocked=((1, 1),)))
    assert not np.any(paths_of(blocked, k=1).kind == LOS)
    assert np.sum(paths_of(blocked, k=2).kind == LOS) == 1


def test_the_paper_scenario_at_step_one_has_every_source():
    """BS, SM (specular only), MR, VR, MR (specular and 256 diffuse each), labelled by landmark."""
    paths = paths_of()
    found = {}
    for s, k in zip(paths.source, paths.kind, strict=True):
        found[(int(s), int(k))] = found.get((int(s), int(k)), 0) + 1
    assert found == {
        (BS_SOURCE, LOS): 1,
        (0, SPECULAR): 1,
        (1, SPECULAR): 1,
        (1, DIFFUSE): 256,
        (2, SPECULAR): 1,
        (2, DIFFUSE): 256,
        (3, SPECULAR): 1,
        (3, DIFFUSE): 256,
    }
    assert [x.type for x in PAPER.surfaces] == ["SM", "MR", "VR", "MR"]
    assert paths.kind[0] == LOS and np.all(np.diff(paths.kind) >= 0), "LOS, specular, diffuse"


def test_specular_paths_are_the_models_and_carry_r():
    paths = paths_of()
    spec = paths.select(paths.kind == SPECULAR)
    for j, surface in enumerate(PAPER.surfaces):
        (i,) = np.flatnonzero(spec.source == j)
        va = np.asarray(surface.virtual_anchor)
        np.testing.assert_array_equal(spec.z[i], surface_channel(va, STATE, PAPER.bs)[0])
        np.testing.assert_array_equal(spec.point[i], incidence_point(va, STATE[:3], PAPER.bs)[0])
        r = DEFAULT_ROUGHNESS[surface.type][1]
        assert spec.power[i] == pytest.approx(r * free_space(np.linalg.norm(va - STATE[:3])), rel=1e-12)
    # SM at 135.3 m with R = 0.8, MR at 215.9 m with R = 0.6; VR has R = 0 (zero gain)
    assert 10 * math.log10(spec.power[spec.source == 0][0]) == pytest.approx(-104.02 - 0.97, abs=0.01)
    assert 10 * math.log10(spec.power[spec.source == 1][0]) == pytest.approx(-108.08 - 2.22, abs=0.01)
    assert spec.power[spec.source == 2][0] == 0.0


def test_diffuse_paths_are_the_scatter_geometry_of_points_on_the_extent():
    paths = paths_of()
    for j in (1, 2, 3):
        d = paths.select((paths.source == j) & (paths.kind == DIFFUSE))
        np.testing.assert_array_equal(d.z, scatter_channel(d.point, STATE, PAPER.bs)[0])
        va = PAPER.surfaces[j].virtual_anchor
        np.testing.assert_allclose(signed_distance(d.point, va, PAPER.bs), 0.0, atol=1e-9)
        assert np.all(inside_extent(d.point, default_extent(va, PAPER.bs)))
        assert np.all(np.isfinite(d.power)) and np.all(d.power > 0)
    # one point on its own, outside a batch
    i = np.flatnonzero(paths.kind == DIFFUSE)[0]
    np.testing.assert_allclose(
        paths.z[i], scatter_channel(paths.point[i], STATE, PAPER.bs)[0], rtol=0, atol=1e-12
    )


def test_an_incidence_point_off_the_extent_has_no_specular_path():
    """x_0 of the MR wall y = 100 is at x = 35.4 m; an extent x in [50, 100] leaves it out."""
    x0 = incidence_point(PAPER.surfaces[1].virtual_anchor, STATE[:3], PAPER.bs)[0]
    assert x0[0] == pytest.approx(35.36, abs=0.01)
    extent = ((50.0, 100.0, 0.0), (50.0, 0.0, 0.0), (0.0, 0.0, 80.0))
    paths = paths_of(with_surface(1, extent=extent))
    mine = paths.select(paths.source == 1)
    assert not np.any(mine.kind == SPECULAR)
    assert np.sum(mine.kind == DIFFUSE) == 256 and np.all(inside_extent(mine.point, extent))
    assert np.all(mine.point[:, 0] >= 50.0 - 1e-9)
    # with x_0 on it the path is back
    paths = paths_of(with_surface(1, extent=((0.0, 100.0, 0.0), (50.0, 0.0, 0.0), (0.0, 0.0, 80.0))))
    assert np.sum((paths.source == 1) & (paths.kind == SPECULAR)) == 1


def test_invisible_surfaces_give_nothing():
    """At (150, 150) the vehicle is behind the SM wall x = 100 and the MR wall y = 100."""
    state = STATE.copy()
    state[:2] = [150.0, 150.0]
    paths = paths_of(state=state)
    assert set(np.unique(paths.source)) == {BS_SOURCE, 2, 3}
    assert np.sum(paths.source == 2) == 257 and np.sum(paths.source == 3) == 257


def test_smooth_surfaces_have_no_diffuse_paths_and_roughness_can_be_given():
    paths = paths_of(KIM)
    assert not np.any(paths.kind == DIFFUSE)
    rough = with_surface(0, roughness=(0.5, 0.3, 10.0), diffuse_points=32)
    paths = paths_of(rough)
    mine = paths.select(paths.source == 0)
    assert np.sum(mine.kind == DIFFUSE) == 32
    va = np.asarray(PAPER.surfaces[0].virtual_anchor)
    spec = mine.power[mine.kind == SPECULAR][0]
    assert spec == pytest.approx(0.3 * free_space(np.linalg.norm(va - STATE[:3])), rel=1e-12)
    # phy.diffuse_points applies to surfaces without their own
    paths = paths_of(rough, phy=replace(PHY, diffuse_points=7))
    assert np.sum(paths.kind == DIFFUSE) == 32 + 3 * 7


def test_scatterers_within_the_radius_only():
    phy = replace(PHY, scatterer_rcs=2.5)
    states = trajectory(KIM.vehicle.initial_state, KIM.dt, KIM.steps)
    q = np.array([x.position for x in KIM.scatterers])
    seen_any = seen_none = False
    for k, state in enumerate(states, start=1):
        paths = paths_of(KIM, state=state, phy=phy, k=k, seed=k)
        sp = paths.select(paths.kind == SCATTERED)
        near = np.flatnonzero(np.linalg.norm(q - state[:3], axis=1) <= KIM.sensor.visibility_radius)
        np.testing.assert_array_equal(sp.source, len(KIM.surfaces) + near)
        np.testing.assert_array_equal(sp.point, q[near])
        np.testing.assert_array_equal(sp.z, scatter_channel(q[near], state, KIM.bs)[0].reshape(-1, 5))
        d1 = np.linalg.norm(q[near] - KIM.bs, axis=1)
        d2 = np.linalg.norm(q[near] - state[:3], axis=1)
        np.testing.assert_allclose(sp.power, 2.5 * LAM**2 / ((4 * math.pi) ** 3 * d1**2 * d2**2), rtol=1e-12)
        seen_any |= bool(near.size)
        seen_none |= not near.size
    assert seen_any and seen_none


# -- randomness ------------------------------------------------------------------------------------


def test_phases_are_uniform_and_everything_random_is_redrawn():
    rng = np.random.default_rng(5)
    a = geometric_paths(PAPER, PHY, 1, STATE, rng)
    b = geometric_paths(PAPER, PHY, 1, STATE, rng)
    live = a.power > 0
    psi = np.mod(np.angle(a.gain[live]) + 2 * math.pi * a.toa[live] / LAM, 2 * math.pi)
    assert stats.kstest(psi / (2 * math.pi), "uniform").pvalue > 1e-3
    assert np.all(np.abs(a.gain[live] - b.gain[live]) > 0)  # LOS and specular phases redrawn
    np.testing.assert_allclose(np.abs(a.gain[:5]), np.abs(b.gain[:5]), rtol=1e-12)
    assert not np.any(np.all(a.point[a.kind == DIFFUSE] == b.point[b.kind == DIFFUSE], axis=1))
    again = paths_of(seed=11)
    same = paths_of(seed=11)
    for field in ("gain", "toa", "aoa_az", "aoa_el", "aod_az", "aod_el", "source", "kind", "point"):
        np.testing.assert_array_equal(getattr(again, field), getattr(same, field))


# -- scattering patterns ---------------------------------------------------------------------------


def degli_esposti(theta_i, alpha: int):
    """The closed-form hemispherical normalisation of the directive pattern for integer alpha
    (Degli-Esposti et al., IEEE TAP 55(1) 2007)."""
    c, s = np.cos(theta_i), np.sin(theta_i)
    total = 0.0
    for j in range(alpha + 1):
        if j % 2 == 0:
            term = 2 * math.pi / (j + 1)
        else:
            series = sum(math.comb(2 * w, w) * s ** (2 * w) / 4**w for w in range((j - 1) // 2 + 1))
            term = 2 * math.pi / (j + 1) * c * series
        total = total + math.comb(alpha, j) * term
    return total / 2**alpha


HEMISPHERE = 400, 800


def hemisphere():
    n_t, n_p = HEMISPHERE
    t = (np.arange(n_t) + 0.5) * (math.pi / 2) / n_t
    p = (np.arange(n_p) + 0.5) * 2 * math.pi / n_p
    t, p = np.meshgrid(t, p, indexing="ij")
    k_s = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)
    return k_s, np.sin(t) * (math.pi / 2 / n_t) * (2 * math.pi / n_p)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 4.0, 20.0])
def test_the_patterns_integrate_to_one_over_the_hemisphere(alpha):
    k_s, d_omega = hemisphere()
    nu = np.array([0.0, 0.0, 1.0])
    for theta_i in (0.0, 0.6, 1.2, 1.5, math.pi / 2):
        k_i = np.array([math.sin(theta_i), 0.0, -math.cos(theta_i)])
        f = scattering_pattern(k_i, k_s, nu, alpha)
        assert np.all(f >= 0)
        assert np.sum(f * d_omega) == pytest.approx(1.0, abs=1e-4), theta_i
    # nothing goes below the surface
    assert np.all(scattering_pattern(k_i, -k_s, nu, alpha) == 0.0)


def test_the_directive_normalisation_is_the_closed_form():
    theta = np.linspace(0.0, math.pi / 2, 37)
    for alpha in (1, 2, 4, 9, 30):
        np.testing.assert_allclose(
            directive_normalisation(np.cos(theta), alpha), degli_esposti(theta, alpha), rtol=2e-6
        )
    assert directive_normalisation(1.0, 4.0) == pytest.approx(4 * math.pi * (1 - 2.0**-5) / 5, rel=1e-12)
    assert directive_normalisation(0.3, 0.0) == pytest.approx(2 * math.pi, rel=1e-12)


def test_grazing_geometry_is_finite():
    nu = np.array([0.0, 0.0, 1.0])
    along = np.array([1.0, 0.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    for alpha in (0.0, 4.0, 1000.0):
        assert scattering_pattern(along, along, nu, alpha) == 0.0  # grazing scattering, cos θ_s = 0
        assert np.isfinite(scattering_pattern(along, up, nu, alpha))  # grazing incidence
    for alpha in (4.0, 1000.0):  # at grazing incidence half the lobe stays above the surface
        assert directive_normalisation(0.0, alpha) == pytest.approx(2 * math.pi / (alpha + 1), rel=1e-9)
    # a vehicle a nanometre in front of the VR wall x = -100
    state = STATE.copy()
    state[:3] = [-100.0 + 1e-9, 0.0, 0.0]
    paths = paths_of(state=state)
    assert np.all(np.isfinite(paths.gain)) and np.all(np.isfinite(paths.z))
    assert np.sum((paths.source == 2) & (paths.kind == DIFFUSE)) == 256
    # and a point of the plane seen at grazing incidence from the BS contributes nothing
    va = np.array([0.0, 0.0, -40.0])  # the ground z = 0 under the BS at 40 m
    i = diffuse_intensity(np.array([1e9, 0.0, 0.0]), va, [10.0, 0.0, 1.0], PAPER.bs, 0.5, 4.0, LAM)
    assert np.isfinite(i) and i >= 0


# -- the diffuse power: Monte Carlo against quadrature ---------------------------------------------


def quadrature(j: int, grid: float = 0.5) -> float:
    """∫ S f_s cos θ_i λ² / ((4π)² d_1² d_2²) dA over the default 200 m x 80 m extent of surface j of
    the paper scenario, a midpoint rule on a ``grid`` [m] lattice, written from the equations."""
    s_frac, _, alpha = DEFAULT_ROUGHNESS[PAPER.surfaces[j].type]
    b, p = PAPER.bs, STATE[:3]
    va = np.asarray(PAPER.surfaces[j].virtual_anchor)
    n = (va - b) / np.linalg.norm(va - b)
    x_e = (va + b) / 2
    e1 = np.cross([0.0, 0.0, 1.0], n)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a = np.arange(-100.0 + grid / 2, 100.0, grid)
    c = np.arange(-40.0 + grid / 2, 40.0, grid)
    x = x_e + a[:, None, None] * e1 + c[None, :, None] * e2
    d1 = np.linalg.norm(x - b, axis=-1)
    d2 = np.linalg.norm(p - x, axis=-1)
    cos_i = ((x - b) @ n) / d1  # n points away from the BS side
    cos_s = -((p - x) @ n) / d2
    if alpha == 0:
        f = cos_s / math.pi
    else:
        k_i = (x - b) / d1[..., None]
        k_r = k_i - 2 * (k_i @ n)[..., None] * n
        cos_psi = np.sum((p - x) / d2[..., None] * k_r, axis=-1)
        f = ((1 + cos_psi) / 2) ** alpha / degli_esposti(np.arccos(cos_i), int(alpha))
    return float(np.sum(s_frac * f * cos_i * LAM**2 / ((4 * math.pi) ** 2 * d1**2 * d2**2)) * grid**2)


def monte_carlo(j: int, count: int, seed: int) -> tuple[float, float]:
    """The total diffuse power of surface j and its standard error from the points' spread."""
    paths = paths_of(with_surface(j, diffuse_points=count), seed=seed)
    power = paths.power[(paths.source == j) & (paths.kind == DIFFUSE)]
    assert len(power) == count
    return float(power.sum()), float(np.std(count * power, ddof=1) / math.sqrt(count))


@pytest.mark.parametrize("j", [1, 2], ids=["MR directive", "VR Lambertian"])
def test_the_diffuse_power_converges_to_the_quadrature(j):
    truth = quadrature(j)
    p1, e1 = monte_carlo(j, 256, seed=1)
    p2, e2 = monte_carlo(j, 256, seed=2)
    p4, e4 = monte_carlo(j, 1024, seed=3)
    assert abs(p1 - p2) <= 4 * math.hypot(e1, e2)
    assert abs(p1 - p4) <= 4 * math.hypot(e1, e4)
    assert e1 / p1 < 0.05, "the proposal keeps the Monte-Carlo error of 256 points below 5 %"
    assert e4 < e1 and e4 / p4 == pytest.approx(e1 / p1 / 2, rel=0.5)
    big, e_big = monte_carlo(j, 16384, seed=4)
    assert abs(big - truth) <= 4 * e_big + 0.005 * truth
    assert big == pytest.approx(truth, rel=0.02)
    for p, e in ((p1, e1), (p2, e2), (p4, e4)):
        assert abs(p - truth) <= 4 * e + 0.005 * truth


def test_the_proposal_density_integrates_to_one_and_its_weights_to_the_area(rng):
    extent = ((-100.0, 100.0, 0.0), (200.0, 0.0, 0.0), (0.0, 0.0, 80.0))
    grid = 0.25
    a = np.arange(grid / 2, 200.0, grid)
    c = np.arange(grid / 2, 80.0, grid)
    x = (
        np.array(extent[0])
        + a[:, None, None] * np.array([1.0, 0, 0])
        + c[None, :, None] * np.array([0, 0, 1.0])
    )
    for centre, sigma in (
        ((0.0, 100.0, 40.0), 20.0),
        ((-99.0, 100.0, 1.0), 5.0),
        ((100.0, 100.0, 80.0), 300.0),
    ):
        q = proposal_density(x, extent, centre, sigma, 0.2)
        assert np.sum(q) * grid**2 == pytest.approx(1.0, abs=2e-3)
        points, density = sample_proposal(extent, centre, sigma, 4000, rng)
        assert np.all(inside_extent(points, extent))
        # E_q[1/q] is the area, and q is the density that drew the points
        area = np.mean(1 / density)
        assert area == pytest.approx(16000.0, rel=0.05)
        np.testing.assert_allclose(density, proposal_density(points, extent, centre, sigma, 0.2), rtol=1e-12)
    ac = extent_coordinates(points, extent)
    assert ac.min() >= 0 and ac[:, 0].max() <= 200 and ac[:, 1].max() <= 80


def test_the_default_extent_of_the_papers_walls():
    corner, e1, e2 = default_extent(PAPER.surfaces[0].virtual_anchor, PAPER.bs)
    np.testing.assert_allclose(corner, [100.0, -100.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(e1, [0.0, 200.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(e2, [0.0, 0.0, 80.0], atol=1e-12)
    # a tilted wall: centred on x_e, edges orthogonal, in the plane, 200 m and 80 m, e_1 horizontal
    bs = np.array([3.0, -2.0, 25.0])
    va = bs + np.array([50.0, 80.0, 30.0])
    corner, e1, e2 = (np.asarray(v) for v in default_extent(va, bs))
    n = (va - bs) / np.linalg.norm(va - bs)
    np.testing.assert_allclose(corner + e1 / 2 + e2 / 2, (va + bs) / 2, atol=1e-12)
    np.testing.assert_allclose([e1 @ n, e2 @ n, e1 @ e2, e1[2]], 0.0, atol=1e-9)
    np.testing.assert_allclose([np.linalg.norm(e1), np.linalg.norm(e2)], [200.0, 80.0])
    assert e2[2] > 0
    # the ground under the BS
    corner, e1, e2 = default_extent([0.0, 0.0, -40.0], [0.0, 0.0, 40.0])
    np.testing.assert_allclose(e1, [200.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(e2, [0.0, -80.0, 0.0], atol=1e-12)  # (e_1, e_2, n) right-handed, n = -z
    np.testing.assert_allclose(corner, [-100.0, 40.0, 0.0], atol=1e-12)


def test_surfaces_given_an_extent_use_it():
    extent = ((-10.0, 100.0, 0.0), (20.0, 0.0, 0.0), (0.0, 0.0, 20.0))
    paths = paths_of(with_surface(1, extent=extent))
    mine = paths.point[(paths.source == 1) & (paths.kind == DIFFUSE)]
    assert np.all((np.abs(mine[:, 0]) <= 10.0 + 1e-9) & (mine[:, 2] <= 20.0 + 1e-9))
