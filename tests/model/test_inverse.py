import numpy as np
import pytest
from support import ESTIMATED, in_state, numerical_jacobian, random_geometry, reference_diffuse_distance

from slam5g.model.channel import scatter_channel, surface_channel
from slam5g.model.environment import incidence_point, surface_plane
from slam5g.model.inverse import (
    diffuse_distance,
    scatter_point,
    scatter_position,
    virtual_anchor,
    virtual_anchor_from_path,
)


def test_scatter_point_inverts_channel(rng):
    bs, _, states = random_geometry(rng, 300)
    q = rng.uniform([-50, -50, 0], [50, 50, 30], size=(300, 3))
    z, *_ = scatter_channel(q, states, bs)
    np.testing.assert_allclose(scatter_point(z, states, bs)[0], q, atol=1e-7)
    # without the Jacobians: the same point bit for bit, also broadcast (paths x states)
    np.testing.assert_array_equal(scatter_position(z, states, bs), scatter_point(z, states, bs)[0])
    grid = scatter_position(z[None, :40], states[:30, None], bs)
    np.testing.assert_array_equal(grid, scatter_point(z[None, :40], states[:30, None], bs)[0])


def test_virtual_anchor_inverts_first_path(rng):
    bs, va, states = random_geometry(rng, 300)
    bias = rng.uniform(0, 1, 300)
    z, *_ = surface_channel(va, states, bs)
    z[:, 0] += bias
    np.testing.assert_allclose(virtual_anchor_from_path(z, states, bias)[0], va, atol=1e-8)
    full = virtual_anchor_from_path(z, states, bias)[0]
    np.testing.assert_array_equal(virtual_anchor(z, states, bias), full)
    grid = virtual_anchor(z[None, :40], states[:30, None])
    np.testing.assert_array_equal(grid, virtual_anchor_from_path(z[None, :40], states[:30, None])[0])


def test_diffuse_distance_zero_for_specular_positive_behind(rng):
    bs, va, states = random_geometry(rng, 300)
    z, *_ = surface_channel(va, states, bs)
    np.testing.assert_allclose(diffuse_distance(z, states, va, bs)[0], 0.0, atol=1e-7)
    x0, _, _ = incidence_point(va, states[:, :3], bs)
    _, n = surface_plane(va, bs)
    depth = rng.uniform(-2, 2, 300)
    zq, *_ = scatter_channel(x0 + 7 * np.cross(n, [0, 0, 1]) + depth[:, None] * n, states, bs)
    d = diffuse_distance(zq, states, va, bs)[0]
    np.testing.assert_allclose(d, depth, atol=1e-7)
    # a delay that is too long puts the point behind the surface
    zq[:, 0] += 1.0
    assert np.all(diffuse_distance(zq, states, va, bs)[0] > depth)


def test_diffuse_distance_matches_independent_reference(rng):
    bs, va, states = random_geometry(rng, 100)
    z, *_ = scatter_channel(va * 0.5 + rng.normal(0, 3, (100, 3)), states, bs)
    z += rng.normal(0, [0.3, 0.01, 0.01, 0.01, 0.01], (100, 5))
    d = diffuse_distance(z, states, va, bs)[0]
    ref = [reference_diffuse_distance(z[i], states[i], va[i], bs) for i in range(100)]
    np.testing.assert_allclose(d, ref, atol=1e-8)


def _paths(rng, near_los=False):
    bs, va, states = random_geometry(rng, 100)
    if near_los:
        # scatter points a few cm off the BS-vehicle line: u_D + u_A is nearly zero
        frac = rng.uniform(0.2, 0.8, (100, 1))
        q = bs + frac * (states[:, :3] - bs) + rng.normal(0, 0.05, (100, 3))
    else:
        q = va * 0.5 + rng.normal(0, 5, (100, 3))
    z, *_ = scatter_channel(q, states, bs)
    return bs, va, states, z + rng.normal(0, [0.2, 0.01, 0.01, 0.01, 0.01], (100, 5))


@pytest.mark.parametrize("near_los", [False, True])
def test_scatter_point_jacobians(rng, near_los):
    bs, _, states, z = _paths(rng, near_los)
    _, dz, ds = scatter_point(z, states, bs)
    num_z = numerical_jacobian(lambda x: scatter_point(x, states, bs)[0], z, 1e-7)
    num_s = numerical_jacobian(
        lambda e: scatter_point(z, in_state(states, e), bs)[0], states[:, ESTIMATED], 1e-7
    )
    np.testing.assert_allclose(dz, num_z, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ds, num_s, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("near_los", [False, True])
def test_diffuse_distance_jacobians(rng, near_los):
    bs, va, states, z = _paths(rng, near_los)
    _, dz, ds, dv = diffuse_distance(z, states, va, bs)
    np.testing.assert_allclose(
        dz,
        numerical_jacobian(lambda x: diffuse_distance(x, states, va, bs)[0], z, 1e-7),
        rtol=1e-4,
        atol=1e-4,
    )
    np.testing.assert_allclose(
        ds,
        numerical_jacobian(
            lambda e: diffuse_distance(z, in_state(states, e), va, bs)[0], states[:, ESTIMATED], 1e-7
        ),
        rtol=1e-4,
        atol=1e-4,
    )
    np.testing.assert_allclose(
        dv, numerical_jacobian(lambda v: diffuse_distance(z, states, v, bs)[0], va), rtol=1e-5, atol=1e-7
    )


def test_virtual_anchor_jacobians(rng):
    bs, va, states = random_geometry(rng, 100)
    z, *_ = surface_channel(va, states, bs)
    _, dz, ds = virtual_anchor_from_path(z, states, 0.07)
    np.testing.assert_allclose(
        dz,
        numerical_jacobian(lambda x: virtual_anchor_from_path(x, states, 0.07)[0], z),
        rtol=1e-5,
        atol=1e-6,
    )
    np.testing.assert_allclose(
        ds,
        numerical_jacobian(
            lambda e: virtual_anchor_from_path(z, in_state(states, e), 0.07)[0], states[:, ESTIMATED]
        ),
        rtol=1e-5,
        atol=1e-6,
    )


def test_los_path_scatter_point_is_finite():
    bs = np.array([0.0, 0, 40])
    state = np.array([70.0, 0, 0, 1.0, 22.22, 0.3, 300.0])
    from slam5g.model.channel import los_channel

    z, _, _ = los_channel(state, bs)
    x, dz, ds = scatter_point(z, state, bs)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(dz)) and np.all(np.isfinite(ds))
