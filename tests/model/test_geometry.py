import numpy as np
import pytest
from support import numerical_jacobian

from slam5g.model.geometry import az_el, inner, norm, total, unit_vector, wrap, wrap_channel


def test_wrap_range_and_identity(rng):
    a = rng.uniform(-50, 50, 10000)
    w = wrap(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert wrap(np.pi) == np.pi and wrap(-np.pi) == np.pi and wrap(3 * np.pi) == np.pi
    np.testing.assert_array_equal(wrap(w), w)  # idempotent, to the bit


def test_wrap_channel_wraps_only_azimuths():
    dz = np.array([7.0, 2 * np.pi - 0.1, 0.3, -2 * np.pi + 0.2, -0.4])
    np.testing.assert_allclose(wrap_channel(dz), [7.0, -0.1, 0.3, 0.2, -0.4], atol=1e-12)


def test_az_el_inverts_unit_vector(rng):
    az = rng.uniform(-np.pi, np.pi, 500)
    el = rng.uniform(-1.5, 1.5, 500)
    u, _ = unit_vector(az, el)
    scale = rng.uniform(0.1, 300, (500, 1))
    angles, _ = az_el(u * scale)
    np.testing.assert_allclose(angles[:, 0], az, atol=1e-12)
    np.testing.assert_allclose(angles[:, 1], el, atol=1e-12)


def test_az_el_jacobian(rng):
    w = rng.normal(size=(300, 3)) * rng.uniform(0.5, 100, (300, 1))
    _, jac = az_el(w)
    np.testing.assert_allclose(jac, numerical_jacobian(lambda x: az_el(x)[0], w), atol=1e-6)


def test_unit_vector_jacobian(rng):
    ang = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-1.5, 1.5, 200)])
    _, du = unit_vector(ang[:, 0], ang[:, 1])
    num = numerical_jacobian(lambda a: unit_vector(a[..., 0], a[..., 1])[0], ang)
    np.testing.assert_allclose(du, num, atol=1e-8)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 5, 7])
def test_total_and_inner_are_numpys_sums_bit_for_bit(rng, n):
    a = rng.normal(0.0, 100.0, (40, 6, n))
    b = rng.normal(0.0, 1.0, (6, n))  # broadcast
    np.testing.assert_array_equal(total(a), np.sum(a, axis=-1))
    np.testing.assert_array_equal(inner(a, b), np.sum(a * b, axis=-1))
    np.testing.assert_array_equal(norm(a), np.linalg.norm(a, axis=-1))
    assert total(a).shape == (40, 6)
    one = np.ones((2, 1))
    out = total(one)
    out[0] = 5.0  # a new array, not a view of the input
    assert one[0, 0] == 1.0
