"""Shared test helpers: numerical Jacobians and an independent, loop-based channel model."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from slam5g.model.environment import virtual_anchor_from_plane

# The paper scenario's geometry, used by many tests.
BS = np.array([0.0, 0.0, 40.0])
STATE = np.array([70.7285, 0.0, 0.0, np.pi / 2, 22.22, np.pi / 10, 300.0])
ESTIMATED = [0, 1, 3, 6]


def numerical_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, step: float = 1e-6
) -> np.ndarray:
    """Central differences of ``f`` (batched, (..., n) -> (..., m)) w.r.t. its last axis.

    Returns (..., m, n); a scalar-valued f ((..., n) -> (...)) gives (..., n).
    """
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.shape[-1]):
        dx = np.zeros(x.shape[-1])
        dx[i] = step
        cols.append((np.asarray(f(x + dx)) - np.asarray(f(x - dx))) / (2 * step))
    return np.stack(cols, axis=-1)


def in_state(state: np.ndarray, estimated: np.ndarray) -> np.ndarray:
    """A copy of ``state`` (7,) or (..., 7) with its estimated part replaced."""
    out = np.broadcast_to(state, estimated.shape[:-1] + (7,)).copy()
    out[..., ESTIMATED] = estimated
    return out


# --- An independent reference: scalar loops, rotation matrices, the mirror-image construction. ---


def _azel(w: np.ndarray) -> tuple[float, float]:
    return math.atan2(w[1], w[0]), math.asin(w[2] / np.linalg.norm(w))


def _to_vehicle(w: np.ndarray, heading: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz.T @ w


def reference_los(state: np.ndarray, bs: np.ndarray) -> np.ndarray:
    p, heading, bias = state[0:3], state[3], state[6]
    aoa = _azel(_to_vehicle(bs - p, heading))
    aod = _azel(p - bs)
    return np.array([np.linalg.norm(bs - p) + bias, *aoa, *aod])


def reference_surface(va: np.ndarray, state: np.ndarray, bs: np.ndarray) -> np.ndarray:
    """Specular path by mirroring the vehicle in the wall (not through the incidence point)."""
    p, heading, bias = state[0:3], state[3], state[6]
    n = (va - bs) / np.linalg.norm(va - bs)
    mid = (va + bs) / 2
    p_mirror = p - 2 * np.dot(p - mid, n) * n
    aoa = _azel(_to_vehicle(va - p, heading))
    aod = _azel(p_mirror - bs)
    return np.array([np.linalg.norm(p_mirror - bs) + bias, *aoa, *aod])


def reference_scatter(q: np.ndarray, state: np.ndarray, bs: np.ndarray) -> np.ndarray:
    p, heading, bias = state[0:3], state[3], state[6]
    aoa = _azel(_to_vehicle(q - p, heading))
    aod = _azel(q - bs)
    return np.array([np.linalg.norm(q - bs) + np.linalg.norm(q - p) + bias, *aoa, *aod])


def reference_scatter_point(z: np.ndarray, state: np.ndarray, bs: np.ndarray) -> np.ndarray:
    """x̂ by a generic least-squares solve of b + d1 u_D = p + (r - d1) u_A."""
    p, heading, bias = state[0:3], state[3], state[6]
    r = z[0] - bias

    def u(az: float, el: float) -> np.ndarray:
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    u_a, u_d = u(z[1] + heading, z[2]), u(z[3], z[4])
    d1 = np.linalg.lstsq((u_d + u_a)[:, None], p + r * u_a - bs, rcond=None)[0][0]
    return ((bs + d1 * u_d) + (p + (r - d1) * u_a)) / 2


def reference_diffuse_distance(z, state, va, bs) -> float:
    n = (va - bs) / np.linalg.norm(va - bs)
    return float(np.dot(n, reference_scatter_point(z, state, bs) - (va + bs) / 2))


def random_geometry(rng, n, near_wall=False):
    """Random BS, walls at arbitrary angles and vehicles on the BS side of them."""
    bs = rng.uniform(-30, 30, 3)
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    wall_point = bs + normal * rng.uniform(3, 150, (n, 1))
    va = virtual_anchor_from_plane(wall_point, normal, bs)
    depth = rng.uniform(0.01, 0.05, (n, 1)) if near_wall else rng.uniform(1, 100, (n, 1))
    lateral = rng.normal(size=(n, 3)) * 40
    lateral -= np.sum(lateral * normal, axis=1, keepdims=True) * normal
    p = wall_point + lateral - depth * normal
    states = np.tile(STATE, (n, 1))
    states[:, 0:3] = p
    states[:, 3] = rng.uniform(-np.pi, np.pi, n)
    states[:, 6] = rng.uniform(-300, 300, n)
    return bs, va, states
