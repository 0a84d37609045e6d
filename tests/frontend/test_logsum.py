"""The filter's logsumexp against scipy's, with the infinities and empty rows of the filter."""

import numpy as np
import pytest
from scipy.special import logsumexp as scipy_logsumexp

from slam5g.frontend.logsum import logsumexp


@pytest.mark.parametrize("axis", [None, 0, -1])
@pytest.mark.parametrize("keepdims", [False, True])
def test_against_scipy(rng, axis, keepdims):
    a = rng.normal(0.0, 300.0, (40, 7, 3))
    a[rng.random(a.shape) < 0.6] = -np.inf
    a[3] = -np.inf  # whole rows of -inf: no association possible
    a[5, 2, 1] = np.inf
    ours = logsumexp(a, axis=axis, keepdims=keepdims)
    theirs = scipy_logsumexp(a, axis=axis, keepdims=keepdims)
    assert np.shape(ours) == np.shape(theirs)
    np.testing.assert_allclose(ours, theirs, rtol=1e-14, atol=1e-12)
    np.testing.assert_array_equal(np.isneginf(ours), np.isneginf(theirs))


def test_small_cases_by_hand():
    assert logsumexp([0.0, 0.0]) == pytest.approx(np.log(2.0), abs=1e-15)
    assert logsumexp([1000.0, 1000.0]) == pytest.approx(1000.0 + np.log(2.0), abs=1e-12)  # no overflow
    assert logsumexp([-np.inf, -np.inf]) == -np.inf
    assert logsumexp([]) == -np.inf
    assert np.isnan(logsumexp([np.nan, 1.0]))
    np.testing.assert_array_equal(logsumexp(np.zeros((2, 0)), axis=-1), [-np.inf, -np.inf])


def test_the_short_last_axis_path_is_the_general_one_bit_for_bit(rng):
    a = rng.normal(0.0, 50.0, (300, 4, 3))
    a[rng.random(a.shape) < 0.5] = -np.inf
    general = logsumexp(np.moveaxis(a, -1, 0), axis=0)  # an axis that is not the last
    np.testing.assert_array_equal(logsumexp(a, axis=-1), general)
    np.testing.assert_array_equal(logsumexp(a, axis=2, keepdims=True)[..., 0], general)
