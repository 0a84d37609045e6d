"""Measurement factors: a path's channel parameters and a diffuse path's distance d̂.

Residuals are the ``model`` functions with their analytic Jacobians (docs/smoother.md §Factor
graph): nothing here redoes geometry.  Noise comes from the likelihood table (Table I by default).
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from slam5g.factors.adapter import custom_factor
from slam5g.model.channel import channel, los_channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.inverse import diffuse_distance
from slam5g.model.likelihood import TABLE_I, LikelihoodModel


def _state(x: np.ndarray, height: float) -> np.ndarray:
    """The full state of a vehicle variable [x, y, heading, B] (speed and turn rate unused)."""
    return np.array([x[0], x[1], height, x[2], 0.0, 0.0, x[3]])


def channel_factor(
    state_key: int,
    landmark_key: int,
    z: ArrayLike,
    surface_type: str,
    base_station: ArrayLike,
    *,
    vehicle_height: float = 0.0,
    likelihood: LikelihoodModel | None = None,
    robust: tuple[str, float] | None = None,
) -> gtsam.CustomFactor:
    """First path of a landmark: residual h(x_LM, s) + bias_m - z0 (angles wrapped), noise the
    type's first-path std (SM, MR, VR: the VA; SP: the scatter point)."""
    row = (likelihood or TABLE_I)[surface_type]
    z = np.asarray(z, dtype=float)
    bs = np.asarray(base_station, dtype=float)

    def residual(x, lm):
        h, d_lm, d_s = channel(surface_type, lm, _state(x, vehicle_height), bs)
        return wrap_channel(h + row.bias - z), [d_s, d_lm]

    return custom_factor(
        f"{surface_type} channel factor", [state_key, landmark_key], [4, 3], residual, row.std, robust
    )


def los_factor(
    state_key: int,
    z: ArrayLike,
    base_station: ArrayLike,
    *,
    vehicle_height: float = 0.0,
    likelihood: LikelihoodModel | None = None,
    robust: tuple[str, float] | None = None,
) -> gtsam.CustomFactor:
    """The LOS path (unary, the BS is known): residual h_BS(s) + bias - z0, angles wrapped."""
    row = (likelihood or TABLE_I)["BS"]
    z = np.asarray(z, dtype=float)
    bs = np.asarray(base_station, dtype=float)

    def residual(x):
        h, _, d_s = los_channel(_state(x, vehicle_height), bs)
        return wrap_channel(h + row.bias - z), [d_s]

    return custom_factor("LOS factor", [state_key], [4], residual, row.std, robust)


def diffuse_factor(
    state_key: int,
    landmark_key: int,
    z: ArrayLike,
    surface_type: str,
    base_station: ArrayLike,
    *,
    vehicle_height: float = 0.0,
    likelihood: LikelihoodModel | None = None,
    robust: tuple[str, float] | None = None,
) -> gtsam.CustomFactor:
    """Diffuse paths of a rough surface: residual d̂(z, s, x_LM) - μ_d per path, noise σ_d (paper
    eq. ``likelihoodfunction_final``; d̂ with the sign of docs/conventions.md §Surface normal and d̂ sign).

    ``z`` is one path (5,) or the n diffuse paths of a cluster (n, 5): one factor with n
    independent rows is the product of the n one-path factors (the same cost and the same linear
    system) for a fraction of the Python callbacks.  A robust kernel acts on a factor's whole
    whitened error, so robust smoothing gives each path its own factor.
    """
    row = (likelihood or TABLE_I)[surface_type]
    if not row.multipath or row.diffuse_mean is None or row.diffuse_std is None:
        raise ValueError(f"diffuse_factor: type {surface_type} has no diffuse paths in the likelihood table")
    z = np.atleast_2d(np.asarray(z, dtype=float))
    if z.ndim != 2 or z.shape[1] != 5 or len(z) == 0:
        raise ValueError(f"diffuse_factor: paths of shape {z.shape}, expected (5,) or (n, 5) with n >= 1")
    bs = np.asarray(base_station, dtype=float)
    mean = row.diffuse_mean

    def residual(x, lm):
        d, _, d_s, d_lm = diffuse_distance(z, _state(x, vehicle_height), lm, bs)
        return d - mean, [d_s, d_lm]

    return custom_factor(
        f"{surface_type} diffuse factor",
        [state_key, landmark_key],
        [4, 3],
        residual,
        np.full(len(z), row.diffuse_std),
        robust,
    )
