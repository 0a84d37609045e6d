"""Vehicle state and its constant-turn-rate motion (paper eq. ``dynamicmodel``;
docs/conventions.md §Vehicle state, docs/model.md §Motion).

The full state is s = [x, y, z, heading, speed, turn_rate, clock_bias]; height, speed and turn rate
are known inputs, the *estimated part* is the 4-vector [x, y, heading, clock_bias].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

X, Y, Z, HEADING, SPEED, TURN_RATE, CLOCK_BIAS = range(7)
#: Indices of the estimated part [x, y, heading, clock_bias] inside the 7-vector state.
ESTIMATED = np.array([X, Y, HEADING, CLOCK_BIAS])
STATE_SIZE = 7
ESTIMATED_SIZE = 4
STATE_FIELDS = ("x", "y", "z", "heading", "speed", "turn_rate", "clock_bias")
ESTIMATED_FIELDS = ("x", "y", "heading", "clock_bias")


def _sinc(x: Array) -> Array:
    """sin(x) / x, exact at x = 0."""
    return np.sinc(x / np.pi)


def transition(state: ArrayLike, dt: float) -> tuple[Array, Array]:
    """Noise-free constant-turn-rate transition v(s) and its Jacobian.

    .. math::
        x' = x + \\frac{\\zeta}{\\omega}(\\sin(\\alpha + \\omega\\Delta t) - \\sin\\alpha)
           = x + \\zeta\\Delta t \\cos(\\alpha + \\tfrac{\\omega\\Delta t}{2})
             \\operatorname{sinc}(\\tfrac{\\omega\\Delta t}{2}),

        y' = y + \\frac{\\zeta}{\\omega}(\\cos\\alpha - \\cos(\\alpha + \\omega\\Delta t))
           = y + \\zeta\\Delta t \\sin(\\alpha + \\tfrac{\\omega\\Delta t}{2})
             \\operatorname{sinc}(\\tfrac{\\omega\\Delta t}{2}),

        \\alpha' = \\alpha + \\omega\\Delta t,

    with z, speed, turn rate and clock bias unchanged.  The sinc form is algebraically identical
    and has the straight-line limit x' = x + ζΔt cos α at ω = 0 without a division by zero.
    The heading is not wrapped (docs/conventions.md §Vehicle state).

    Parameters
    ----------
    state : (..., 7) [x, y, z, heading, speed, turn_rate, clock_bias] (m, rad, m/s, rad/s, m).
    dt : time step [s].

    Returns
    -------
    next_state : (..., 7)
    jacobian : (..., 4, 4) d next[x, y, heading, B] / d state[x, y, heading, B].
    """
    s = np.asarray(state, dtype=float)
    heading, speed, turn = s[..., HEADING], s[..., SPEED], s[..., TURN_RATE]
    half = 0.5 * turn * dt
    mid = heading + half
    arc = speed * dt * _sinc(half)
    nxt = s.copy()
    nxt[..., X] += arc * np.cos(mid)
    nxt[..., Y] += arc * np.sin(mid)
    nxt[..., HEADING] += turn * dt
    jac = np.broadcast_to(np.eye(ESTIMATED_SIZE), s.shape[:-1] + (4, 4)).copy()
    jac[..., 0, 2] = -arc * np.sin(mid)
    jac[..., 1, 2] = arc * np.cos(mid)
    return nxt, jac


def estimated_part(state: ArrayLike) -> Array:
    """The estimated 4-vector [x, y, heading, clock_bias] of (..., 7) states."""
    return np.asarray(state, dtype=float)[..., ESTIMATED]


def with_estimated(state: ArrayLike, estimated: ArrayLike) -> Array:
    """Full states (..., 7) whose estimated part is replaced by ``estimated`` (..., 4).

    The known inputs (z, speed, turn rate) are taken from ``state``, broadcast against
    ``estimated``.
    """
    est = np.asarray(estimated, dtype=float)
    full = np.broadcast_to(np.asarray(state, dtype=float), est.shape[:-1] + (STATE_SIZE,)).copy()
    full[..., ESTIMATED] = est
    return full


def trajectory(
    initial_state: ArrayLike,
    dt: float,
    steps: int,
    process_noise_std: ArrayLike | None = None,
    rng: np.random.Generator | None = None,
) -> Array:
    """States of steps 1 … K: s_0, v(s_0), …, v^{K-1}(s_0) (docs/conventions.md §Time).

    With ``process_noise_std`` (4 stds on [x, y, heading, clock_bias]) and ``rng``, each transition
    adds Gaussian process noise q ~ N(0, diag(std)²) (eq. ``dynamicmodel``).

    Returns
    -------
    (steps, 7) array; row i is the state of step i + 1.
    """
    if steps < 1:
        raise ValueError(f"trajectory: steps is {steps}, expected at least 1")
    noisy = process_noise_std is not None
    if noisy and rng is None:
        raise ValueError("trajectory: process noise needs a random generator")
    states = np.empty((steps, STATE_SIZE))
    states[0] = np.asarray(initial_state, dtype=float)
    for k in range(1, steps):
        states[k], _ = transition(states[k - 1], dt)
        if noisy:
            states[k, ESTIMATED] += rng.normal(0.0, np.asarray(process_noise_std, float))
    return states
