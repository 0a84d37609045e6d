"""The batched small-matrix linear algebra against numpy.linalg, and its slicing invariance."""

import numpy as np
import pytest

from slam5g.frontend.linalg import (
    SCALAR_BATCH,
    spd_cholesky,
    spd_cholesky_inverse,
    spd_inverse,
    spd_inverse_logdet,
    spd_logdet,
)


def _spd(rng, shape, n, floor=0.05):
    a = rng.standard_normal((*shape, n, n))
    return a @ np.swapaxes(a, -1, -2) + floor * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("shape", [(), (1,), (3,), (200,), (7, 40)])
def test_against_numpy(rng, n, shape):
    a = _spd(rng, shape, n)
    inverse = spd_inverse(a)
    assert inverse.shape == a.shape
    np.testing.assert_allclose(inverse @ a, np.broadcast_to(np.eye(n), a.shape), atol=1e-9)
    np.testing.assert_array_equal(inverse, np.swapaxes(inverse, -1, -2))
    low = spd_cholesky(a)
    np.testing.assert_allclose(low, np.linalg.cholesky(a), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(np.triu(low, 1), 0.0)
    np.testing.assert_allclose(spd_logdet(a), np.linalg.slogdet(a)[1], rtol=1e-12, atol=1e-12)
    assert spd_logdet(a).shape == shape
    both = spd_inverse_logdet(a)
    np.testing.assert_array_equal(both[0], inverse)
    np.testing.assert_array_equal(both[1], spd_logdet(a))
    fused = spd_cholesky_inverse(a)
    np.testing.assert_array_equal(fused[0], low)
    np.testing.assert_array_equal(fused[1], inverse)


@pytest.mark.parametrize("n", [3, 4, 5])
def test_a_result_does_not_depend_on_the_stack_it_is_in(rng, n):
    """Python floats for small stacks, numpy loops for large ones: the same operations, so a
    matrix's result is bit for bit the same alone, in a small stack or in a large one."""
    a = _spd(rng, (300,), n, floor=1e-3)
    for f in (
        spd_inverse,
        spd_cholesky,
        spd_logdet,
        lambda m: spd_inverse_logdet(m)[1],
        lambda m: spd_cholesky_inverse(m)[1],
    ):
        whole = f(a)
        alone = np.concatenate([f(a[i : i + 1]) for i in range(len(a))])
        small = np.concatenate([f(a[i : i + SCALAR_BATCH]) for i in range(0, len(a), SCALAR_BATCH)])
        np.testing.assert_array_equal(whole, alone)
        np.testing.assert_array_equal(whole, small)


@pytest.mark.parametrize("count", [1, 200])
def test_matrices_that_are_not_positive_definite_get_numpy_results(rng, count):
    a = _spd(rng, (count,), 3)
    indefinite = np.diag([2.0, -1.0, 0.5])
    a[0] = indefinite
    inverse = spd_inverse(a)
    np.testing.assert_allclose(inverse[0], np.linalg.inv(indefinite), rtol=1e-14)
    np.testing.assert_allclose(inverse[1:] @ a[1:], np.broadcast_to(np.eye(3), a[1:].shape), atol=1e-9)
    np.testing.assert_allclose(spd_logdet(a)[0], np.log(1.0), atol=1e-14)  # log |det| = log 1
    np.testing.assert_array_equal(spd_inverse_logdet(a)[0], inverse)
    with pytest.raises(np.linalg.LinAlgError):
        spd_cholesky(a)
    with pytest.raises(np.linalg.LinAlgError):
        spd_cholesky_inverse(a)
    singular = a.copy()
    singular[0] = np.zeros((3, 3))
    with pytest.raises(np.linalg.LinAlgError):
        spd_inverse(singular)


def test_empty_stacks():
    empty = np.empty((0, 4, 4))
    assert spd_inverse(empty).shape == (0, 4, 4)
    assert spd_cholesky(empty).shape == (0, 4, 4)
    assert spd_logdet(empty).shape == (0,)
