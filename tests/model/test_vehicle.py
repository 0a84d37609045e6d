import numpy as np
import pytest
from support import ESTIMATED, STATE, in_state, numerical_jacobian

from slam5g.model.vehicle import trajectory, transition


def test_transition_matches_closed_form(rng):
    s = np.tile(STATE, (100, 1))
    s[:, 3] = rng.uniform(-4, 4, 100)
    s[:, 5] = rng.uniform(-1, 1, 100)
    nxt, _ = transition(s, 0.5)
    a, v, w = s[:, 3], s[:, 4], s[:, 5]
    np.testing.assert_allclose(nxt[:, 0], s[:, 0] + v / w * (np.sin(a + w * 0.5) - np.sin(a)), atol=1e-9)
    np.testing.assert_allclose(nxt[:, 1], s[:, 1] + v / w * (np.cos(a) - np.cos(a + w * 0.5)), atol=1e-9)
    np.testing.assert_allclose(nxt[:, 3], a + w * 0.5)
    np.testing.assert_array_equal(nxt[:, [2, 4, 5, 6]], s[:, [2, 4, 5, 6]])


@pytest.mark.parametrize("turn_rate", [np.pi / 10, -0.7, 1e-9, 0.0])
def test_transition_jacobian(rng, turn_rate):
    s = np.tile(STATE, (50, 1))
    s[:, ESTIMATED] += rng.normal(0, 1, (50, 4))
    s[:, 5] = turn_rate
    _, jac = transition(s, 0.5)
    num = numerical_jacobian(lambda e: transition(in_state(s, e), 0.5)[0][..., ESTIMATED], s[:, ESTIMATED])
    np.testing.assert_allclose(jac, num, atol=1e-7)


def test_straight_line_limit():
    s = STATE.copy()
    s[5] = 0.0
    nxt, _ = transition(s, 0.5)
    np.testing.assert_allclose(
        nxt[:2], s[:2] + 22.22 * 0.5 * np.array([np.cos(s[3]), np.sin(s[3])]), atol=1e-12
    )
    s_small = s.copy()
    s_small[5] = 1e-7
    np.testing.assert_allclose(transition(s_small, 0.5)[0][:2], nxt[:2], atol=1e-6)
    assert np.all(np.isfinite(nxt))


def test_paper_trajectory_is_one_lap():
    states = trajectory(STATE, 0.5, 41)
    radius = 22.22 / (np.pi / 10)
    np.testing.assert_allclose(np.hypot(states[:, 0], states[:, 1]), radius, rtol=1e-4)
    np.testing.assert_allclose(states[40, :2], STATE[:2], atol=1e-9)
    np.testing.assert_array_equal(states[0], STATE)


def test_noisy_trajectory_statistics(rng):
    std = np.array([0.2, 0.2, 0.001, 0.2])
    runs = np.stack([trajectory(STATE, 0.5, 2, std, rng) for _ in range(4000)])
    clean = trajectory(STATE, 0.5, 2)
    err = runs[:, 1, ESTIMATED] - clean[1, ESTIMATED]
    np.testing.assert_allclose(err.std(axis=0) / std, 1.0, atol=0.05)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * std / np.sqrt(4000))
