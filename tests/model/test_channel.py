import numpy as np
import pytest
from support import (
    BS,
    ESTIMATED,
    STATE,
    in_state,
    numerical_jacobian,
    random_geometry,
    reference_los,
    reference_scatter,
    reference_surface,
)

from slam5g.model.channel import channel, los_channel, scatter_channel, surface_channel
from slam5g.model.environment import (
    incidence_point,
    signed_distance,
    surface_plane,
    surface_visible,
    virtual_anchor_from_plane,
)
from slam5g.model.geometry import wrap_channel


def test_virtual_anchor_plane_round_trip(rng):
    bs, va, _ = random_geometry(rng, 200)
    x_e, n = surface_plane(va, bs)
    np.testing.assert_allclose(virtual_anchor_from_plane(x_e, n, bs), va, atol=1e-9)
    np.testing.assert_allclose(virtual_anchor_from_plane(x_e, -n, bs), va, atol=1e-9)
    assert np.all(signed_distance(bs, va, bs) < 0) and np.all(signed_distance(va, va, bs) > 0)


@pytest.mark.parametrize("near_wall", [False, True])
def test_incidence_point_on_surface_with_equal_angles(rng, near_wall):
    bs, va, states = random_geometry(rng, 300, near_wall)
    p = states[:, 0:3]
    x0, _, _ = incidence_point(va, p, bs)
    np.testing.assert_allclose(signed_distance(x0, va, bs), 0.0, atol=1e-9)
    _, n = surface_plane(va, bs)
    to_bs = (bs - x0) / np.linalg.norm(bs - x0, axis=1, keepdims=True)
    to_p = (p - x0) / np.linalg.norm(p - x0, axis=1, keepdims=True)
    # equal angles of incidence and reflection, in the plane of incidence
    np.testing.assert_allclose(np.sum(to_bs * n, 1), np.sum(to_p * n, 1), atol=1e-9)
    np.testing.assert_allclose(np.sum(np.cross(to_bs + to_p, n) * np.cross(to_bs, to_p), 1), 0, atol=1e-6)


@pytest.mark.parametrize("near_wall", [False, True])
def test_incidence_point_jacobians(rng, near_wall):
    bs, va, states = random_geometry(rng, 100, near_wall)
    p = states[:, 0:3]
    _, dv, dp = incidence_point(va, p, bs)
    np.testing.assert_allclose(
        dv, numerical_jacobian(lambda v: incidence_point(v, p, bs)[0], va), rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(
        dp, numerical_jacobian(lambda x: incidence_point(va, x, bs)[0], p), rtol=1e-5, atol=1e-5
    )
    x0, dv_only, none = incidence_point(va, p, bs, wrt_position=False)
    np.testing.assert_array_equal(x0, incidence_point(va, p, bs)[0])
    np.testing.assert_array_equal(dv_only, dv)
    assert none is None


def test_channels_match_independent_reference(rng):
    bs, va, states = random_geometry(rng, 200)
    q = va * rng.uniform(0.2, 0.9, (200, 1))
    z_s, _, _ = surface_channel(va, states, bs)
    z_q, _, _ = scatter_channel(q, states, bs)
    z_l, _, _ = los_channel(states, bs)
    for i in range(200):
        np.testing.assert_allclose(
            wrap_channel(z_s[i] - reference_surface(va[i], states[i], bs)), 0, atol=1e-9
        )
        np.testing.assert_allclose(
            wrap_channel(z_q[i] - reference_scatter(q[i], states[i], bs)), 0, atol=1e-9
        )
        np.testing.assert_allclose(wrap_channel(z_l[i] - reference_los(states[i], bs)), 0, atol=1e-9)


def test_specular_path_equals_scatter_path_off_incidence_point(rng):
    bs, va, states = random_geometry(rng, 200)
    x0, _, _ = incidence_point(va, states[:, :3], bs)
    np.testing.assert_allclose(
        wrap_channel(surface_channel(va, states, bs)[0] - scatter_channel(x0, states, bs)[0]), 0, atol=1e-8
    )


@pytest.mark.parametrize("kind", ["BS", "SM", "SP"])
@pytest.mark.parametrize("near_wall", [False, True])
def test_channel_jacobians(rng, kind, near_wall):
    bs, va, states = random_geometry(rng, 100, near_wall)
    landmark = {"BS": np.tile(bs, (100, 1)), "SM": va, "SP": va * 0.5 + rng.normal(0, 5, (100, 3))}[kind]
    _, d_lm, d_s = channel(kind, landmark, states, bs)

    def f_lm(x):
        return channel(kind, x, states, bs)[0]

    def f_s(e):
        return channel(kind, landmark, in_state(states, e), bs)[0]

    # wrap differences so that a 2 pi jump across the cut does not show up as a huge derivative
    num_lm = numerical_jacobian(f_lm, landmark)
    num_s = numerical_jacobian(f_s, states[:, ESTIMATED])
    np.testing.assert_allclose(d_lm, num_lm, rtol=1e-5, atol=2e-7)
    np.testing.assert_allclose(d_s, num_s, rtol=1e-5, atol=2e-7)
    # without the state Jacobian: the same channel and landmark Jacobian bit for bit
    z, d_lm_only, none = channel(kind, landmark, states, bs, wrt_state=False)
    np.testing.assert_array_equal(z, channel(kind, landmark, states, bs)[0])
    np.testing.assert_array_equal(d_lm_only, d_lm)
    assert none is None


def test_paper_geometry_by_hand():
    """A hand-computed case: vehicle at (70.7285, 0, 0) heading north, the SM wall at x = 100."""
    z, _, _ = surface_channel(np.array([200.0, 0, 40]), STATE, BS)
    dist = np.hypot(200 - 70.7285, 40)
    # x0 where the line p -> v crosses x = 100, AOD from the BS towards it
    t = (100 - 70.7285) / (200 - 70.7285)
    x0 = np.array([100.0, 0.0, 40 * t])
    np.testing.assert_allclose(z[0], dist + 300, atol=1e-9)
    np.testing.assert_allclose(
        z[1], -np.pi / 2, atol=1e-12
    )  # the wall is to the right of a car heading north
    np.testing.assert_allclose(z[2], np.arctan2(40, 200 - 70.7285), atol=1e-12)
    np.testing.assert_allclose(z[3], 0.0, atol=1e-12)
    np.testing.assert_allclose(z[4], np.arctan2(x0[2] - 40, 100), atol=1e-12)


def test_visibility_behind_wall():
    va = np.array([200.0, 0, 40])
    assert surface_visible(va, np.array([99.0, 5, 0]), BS)
    assert not surface_visible(va, np.array([101.0, 5, 0]), BS)


def test_unknown_landmark_type():
    with pytest.raises(ValueError, match="expected one of"):
        channel("XX", BS, STATE, BS)
