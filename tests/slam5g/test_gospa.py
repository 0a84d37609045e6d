import itertools

import numpy as np
import pytest

from slam5g.gospa import gospa


def brute_force(x, y, c, p):
    """min over all partial assignments of the GOSPA sum (alpha = 2), by enumeration."""
    n, m = len(x), len(y)
    best = np.inf
    for k in range(min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                d = np.array([np.linalg.norm(x[i] - y[j]) for i, j in zip(rows, cols, strict=True)])
                best = min(best, np.sum(np.minimum(d, c) ** p) + c**p / 2 * (n + m - 2 * k))
    return best ** (1 / p)


def test_gospa_against_brute_force(rng):
    for _ in range(200):
        n, m = int(rng.integers(0, 5)), int(rng.integers(0, 5))
        x = rng.uniform(0, 40, (n, 3))
        y = rng.uniform(0, 40, (m, 3))
        c, p = float(rng.choice([5.0, 20.0])), float(rng.choice([1.0, 2.0]))
        g = gospa(x, y, c, p)
        assert g.total == pytest.approx(brute_force(x, y, c, p), rel=1e-9)
        assert g.total**p == pytest.approx(g.localisation + g.missed + g.false, rel=1e-9)


def test_gospa_parts_by_hand():
    x = np.array([[0.0, 0, 0], [100, 0, 0]])
    y = np.array([[3.0, 4, 0], [130, 0, 0], [500, 0, 0]])
    g = gospa(x, y, c=20, p=2)
    assert g.localisation == pytest.approx(25.0)
    assert g.missed == pytest.approx(200.0)  # the truth at 100 has no estimate within c
    assert g.false == pytest.approx(400.0)
    assert g.total == pytest.approx(np.sqrt(625.0))
    assert g.pairs.tolist() == [[0, 0]]


def test_gospa_empty_sets_and_alpha():
    assert gospa(np.empty((0, 3)), np.empty((0, 3))).total == 0.0
    assert gospa(np.zeros((2, 3)), np.empty((0, 3)), c=20).total == pytest.approx(np.sqrt(400.0))
    with pytest.raises(ValueError, match="alpha"):
        gospa(np.zeros((1, 3)), np.zeros((1, 3)), alpha=1.0)
