"""Robust kernels by name (``--robust KERNEL[:K]``)."""

import numpy as np
import pytest

from slam5g.factors.adapter import ROBUST_KERNELS, noise_model
from slam5g.factors.kernels import ROBUST_DEFAULTS, parse_robust


def test_a_kernel_without_a_parameter_takes_its_95_percent_efficiency_constant():
    assert parse_robust("huber") == ("huber", 1.345)
    assert parse_robust("cauchy") == ("cauchy", 2.3849)
    assert parse_robust("tukey") == ("tukey", 4.6851)
    assert parse_robust("cauchy:0.5") == ("cauchy", 0.5)
    assert set(ROBUST_KERNELS) == set(ROBUST_DEFAULTS)


@pytest.mark.parametrize(
    "text, message",
    [
        ("welsch", "KERNEL one of huber, cauchy, tukey"),
        ("", "KERNEL one of"),
        ("huber:", "expected a number after 'huber:'"),
        ("huber:x", "expected a number after 'huber:'"),
        ("huber:0", "positive finite"),
        ("tukey:-2", "positive finite"),
        ("cauchy:inf", "positive finite"),
        ("cauchy:nan", "positive finite"),
    ],
)
def test_a_bad_kernel_is_refused_with_what_was_found(text, message):
    with pytest.raises(ValueError, match=message) as e:
        parse_robust(text)
    assert repr(text) in str(e.value)


@pytest.mark.parametrize("name", sorted(ROBUST_DEFAULTS))
def test_each_named_kernel_weighs_a_large_error_below_the_gaussian(name):
    gaussian = noise_model(np.array([1.0]))
    robust = noise_model(np.array([1.0]), parse_robust(name))
    big = np.array([10.0])
    assert robust.loss(robust.squaredMahalanobisDistance(big)) < gaussian.loss(
        gaussian.squaredMahalanobisDistance(big)
    )
