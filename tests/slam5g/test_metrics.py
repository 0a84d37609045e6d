"""Mapping metrics by hand (docs/metrics.md)."""

import itertools

import numpy as np
import pytest

from slam5g.backend.estimate import MapEntry
from slam5g.metrics import map_metrics, type_accuracy

TRUTH = [("SM", np.array([200.0, 0, 40])), ("MR", np.array([0.0, 200, 40])), ("SP", np.array([65.0, 65, 10]))]


def entry(kind, position):
    return MapEntry(kind, np.asarray(position, dtype=float), np.eye(3), 1.0)


def test_time_to_map_dropouts_and_type_accuracy():
    steps = [
        (),
        (entry("SM", [203.0, 0, 40]),),  # SM matched (3 m)
        (entry("MR", [203.0, 0, 40]), entry("SP", [65, 66, 10])),  # SM paired with the wrong type; SP matched
        (entry("SM", [200.0, 1, 40]), entry("MR", [0, 195, 40]), entry("SP", [80, 65, 10])),  # SP 15 m > c/2
    ]
    overall, per_type, matched, paired = map_metrics(steps, TRUTH, 20.0, 2.0)
    np.testing.assert_array_equal(matched, [[0, 1, 0, 1], [0, 0, 0, 1], [0, 0, 1, 0]])
    assert overall[0] == pytest.approx(np.sqrt(2 * 200.0))  # two surfaces missed, c^p/2 each
    assert overall[1] == pytest.approx(np.sqrt(9 + 200.0))
    assert per_type["SM"][2] == pytest.approx(np.sqrt(200.0))  # no SM estimate at step 3
    assert per_type["SP"][3] == pytest.approx(np.sqrt(225.0))  # paired, 15 m apart, but > c/2 for matching
    assert type_accuracy(paired[2], TRUTH) == pytest.approx(0.5)  # SM paired as MR, SP right
    assert type_accuracy(paired[3], TRUTH) == 1.0
    assert type_accuracy(paired[0], TRUTH) is None


def test_ranked_smoother_results_are_labelled_and_shaded_apart():
    import matplotlib.colors

    from slam5g.metrics import estimator_label
    from slam5g.plots import BACKEND_COLOUR, _colour

    assert estimator_label("smoother", None) == estimator_label("smoother", 1) == "smoother"
    assert estimator_label("smoother", 3) == "smoother #3"
    base = matplotlib.colors.to_rgb(BACKEND_COLOUR["smoother"])
    shades = [_colour("smoother", r) for r in (1, 2, 3, 4)]
    assert shades[0] == pytest.approx(base) and _colour("filter") != shades[0]
    assert len(set(shades)) == 4
    assert all(np.all(np.array(b) >= np.array(a) - 1e-12) for a, b in itertools.pairwise(shades))  # paler
