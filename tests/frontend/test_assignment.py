import itertools

import numpy as np
import pytest

import slam5g.frontend.assignment as assignment_module
from slam5g.frontend.assignment import blocks, kbest


def brute_force(cost):
    n, m = cost.shape
    out = []
    for cols in itertools.permutations(range(m), n):
        total = cost[np.arange(n), cols].sum()
        if np.isfinite(total):
            out.append((np.array(cols), total))
    return sorted(out, key=lambda x: x[1])


def random_cost(rng, n, m, forbidden, block_diagonal=False):
    cost = rng.normal(0, 3, (n, m))
    cost[rng.random((n, m)) < forbidden] = np.inf
    if block_diagonal:  # two independent groups of rows and columns
        r, c = n // 2, m // 2
        cost[:r, c:] = np.inf
        cost[r:, :c] = np.inf
    return cost


@pytest.mark.parametrize("direct", [True, False], ids=["whole", "blocks"])
@pytest.mark.parametrize("block_diagonal", [False, True])
def test_kbest_against_brute_force(rng, block_diagonal, direct, monkeypatch):
    """Both the whole-matrix Murty and the block split with merged streams."""
    monkeypatch.setattr(assignment_module, "DIRECT_SIZE", 10_000 if direct else 0)
    checked = 0
    for _ in range(300):
        n = int(rng.integers(1, 5))
        m = int(rng.integers(n, 7))
        cost = random_cost(rng, n, m, rng.uniform(0, 0.6), block_diagonal and n >= 2 and m >= 4)
        expected = brute_force(cost)
        got = kbest(cost, 1000)
        assert len(got) == len(expected)
        np.testing.assert_allclose([t for _, t in got], [t for _, t in expected], atol=1e-9)
        for assignment, total in got:
            assert len(set(assignment)) == n
            assert cost[np.arange(n), assignment].sum() == pytest.approx(total)
        assert {tuple(a) for a, _ in got} == {tuple(a) for a, _ in expected}
        checked += len(expected)
    assert checked > 1000


def test_kbest_truncates_and_handles_edges(rng):
    cost = random_cost(rng, 3, 5, 0.2)
    full = kbest(cost, 100)
    assert [t for _, t in kbest(cost, 4)] == [t for _, t in full[:4]]
    assert kbest(cost, 0) == []
    assert kbest(np.full((2, 3), np.inf), 5) == []
    empty = kbest(np.zeros((0, 3)), 5)
    assert len(empty) == 1 and empty[0][1] == 0.0
    with pytest.raises(ValueError, match="rows <= columns"):
        kbest(np.zeros((3, 2)), 1)


def test_blocks_split_independent_rows():
    inf = np.inf
    cost = np.array([[1, inf, inf, 4], [inf, 2, 3, inf], [5, inf, inf, inf]])
    parts = blocks(cost)
    assert sorted((tuple(r), tuple(c)) for r, c in parts) == [((0, 2), (0, 3)), ((1,), (1, 2))]
