"""Vehicle factors: a prior on a state and the constant-turn-rate motion between two states.

Vehicle variables are float 4-vectors [x, y, heading, B]; the heading is not wrapped in the
variable, only in residuals.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from slam5g.factors.adapter import custom_factor
from slam5g.model.geometry import wrap
from slam5g.model.vehicle import transition


def _wrap_heading(r: np.ndarray) -> np.ndarray:
    out = r.copy()
    out[2] = wrap(out[2])
    return out


def prior_factor(state_key: int, mean: ArrayLike, std: ArrayLike, robust=None) -> gtsam.CustomFactor:
    """Prior N(mean, diag(std)²) on a vehicle state; residual x - mean, heading wrapped."""
    mean = np.asarray(mean, dtype=float)

    def residual(x):
        return _wrap_heading(x - mean), [np.eye(4)]

    return custom_factor("prior factor", [state_key], [4], residual, np.asarray(std, dtype=float), robust)


#: Zero process-noise components (a known clock bias, say) are floored here [m, rad]: 1e-6 left
#: GTSAM's elimination indeterminate next to the 3 mm LOS noise; 1e-4 is a near-constraint it
#: solves.
MIN_PROCESS_STD = 1e-4


def motion_factor(
    prev_key: int,
    next_key: int,
    dt: float,
    speed: float,
    turn_rate: float,
    process_noise_std: ArrayLike,
    height: float = 0.0,
) -> gtsam.CustomFactor:
    """Motion factor (eq. ``dynamicmodel``): residual x_k - v(x_{k-1}), heading wrapped, with the
    known speed, turn rate and height; noise ``process_noise_std`` on [x, y, heading, B] (zero
    components floored at ``MIN_PROCESS_STD``)."""

    def residual(prev, nxt):
        state = np.array([prev[0], prev[1], height, prev[2], speed, turn_rate, prev[3]])
        predicted, jac = transition(state, dt)
        r = nxt - predicted[[0, 1, 3, 6]]
        return _wrap_heading(r), [-jac, np.eye(4)]

    sigmas = np.maximum(np.asarray(process_noise_std, dtype=float), MIN_PROCESS_STD)
    return custom_factor("motion factor", [prev_key, next_key], [4, 4], residual, sigmas)
