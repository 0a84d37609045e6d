"""The sensor as the filter sees it: a step's clusters as arrays, the measurement rows they give
a landmark position (first path and diffuse distances), and the detection probability.

Rows are linearised at a point x_lin and expressed as residuals at the prior mean μ
(ẽ = y - g(x_lin) + G (x_lin - μ)), so one function serves the EKF (x_lin = μ), the iterated EKF
and the birth conditioning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from frontend.gaussian import RowSums, row_sums
from model.channel import channel
from model.environment import scatterer_visible, surface_visible
from model.geometry import wrap_channel
from model.inverse import diffuse_distance
from model.likelihood import TypeLikelihood, Variant

Array = NDArray[np.float64]

FIRST_PATH_ROWS = np.arange(5)
AOD_ROWS = np.array([3, 4])


@dataclass(frozen=True, eq=False)
class StepClusters:
    """The J clusters of one step, as arrays.

    Attributes
    ----------
    first : (J, 5) first paths z0.
    size : (J,) cluster sizes |Z|.
    diffuse : (P, 5) every diffuse path (l >= 1) of the step.
    owner : (P,) the cluster of each diffuse path.
    membership : (P, J) one-hot owner matrix, for per-cluster sums.
    """

    first: Array
    size: NDArray[np.int64]
    diffuse: Array
    owner: NDArray[np.int64]
    membership: Array

    @classmethod
    def from_paths(cls, clusters: Sequence[ArrayLike]) -> StepClusters:
        paths = [np.asarray(c, dtype=float).reshape(-1, 5) for c in clusters]
        if any(len(p) == 0 for p in paths):
            raise ValueError("StepClusters: a cluster has no path")
        first = np.array([p[0] for p in paths]).reshape(-1, 5)
        size = np.array([len(p) for p in paths], dtype=np.int64)
        diffuse = np.vstack([p[1:] for p in paths]) if paths else np.empty((0, 5))
        owner = np.repeat(np.arange(len(paths)), size - 1)
        membership = np.zeros((len(owner), len(paths)))
        membership[np.arange(len(owner)), owner] = 1.0
        return cls(first, size, diffuse.reshape(-1, 5), owner, membership)

    @property
    def count(self) -> int:
        return len(self.first)


@dataclass(frozen=True)
class ClusterSums:
    """Information sums of the first-path rows and of the diffuse rows, per cluster."""

    first: RowSums
    diffuse: RowSums | None

    @property
    def total(self) -> RowSums:
        return self.first if self.diffuse is None else self.first + self.diffuse


def cluster_sums(
    kind: str,
    row: TypeLikelihood,
    variant: Variant,
    prior_mean: Array,
    x_lin: Array,
    state: Array,
    clusters: StepClusters,
    bs: Array,
    first_rows: NDArray[np.int64] = FIRST_PATH_ROWS,
) -> ClusterSums:
    """Rows of every cluster for a landmark of type ``kind``, linearised at ``x_lin``.

    First path: ẽ = wrap(z0 - bias - h(x_lin, s)) + H (x_lin - μ), variances first_path_std²
    (the components ``first_rows`` only).  All-paths variant and a type with diffuse paths: one
    row per diffuse path, ẽ = μ_d - d̂(z^l, s, x_lin) + G (x_lin - μ), variance σ_d² (paper eq.
    ``likelihoodfunction_final``).

    Parameters
    ----------
    prior_mean, x_lin : (..., J, 3) the prior mean and the linearisation point per cluster [m].
    state : (..., 1, 7) vehicle states, broadcast over the clusters.

    Returns
    -------
    Sums with batch shape (..., J).
    """
    h, dh, _ = channel(kind, x_lin, state, bs)
    offset = x_lin - prior_mean
    e = wrap_channel(clusters.first - row.bias - h) + np.einsum("...ri,...i->...r", dh, offset)
    first = row_sums(e[..., first_rows], dh[..., first_rows, :], row.std[first_rows] ** 2)
    if variant == "specular" or not row.multipath or clusters.diffuse.shape[0] == 0:
        return ClusterSums(first, None)
    assert row.diffuse_mean is not None and row.diffuse_std is not None
    x_p = x_lin[..., clusters.owner, :]
    d, _, _, g = diffuse_distance(clusters.diffuse, state, x_p, bs)
    e_d = row.diffuse_mean - d + np.sum(g * (x_p - prior_mean[..., clusters.owner, :]), axis=-1)
    var = row.diffuse_std**2
    m = clusters.membership
    diffuse = RowSums(
        info=np.einsum("...pi,...pk,pj->...jik", g, g, m) / var,
        vector=np.einsum("...pi,...p,pj->...ji", g, e_d, m) / var,
        quadratic=np.einsum("...p,pj->...j", e_d**2, m) / var,
        log_var=np.broadcast_to((clusters.size - 1) * np.log(var), e.shape[:-1]).astype(float),
        rows=np.broadcast_to((clusters.size - 1).astype(float), e.shape[:-1]),
    )
    return ClusterSums(first, diffuse)


def detection_probability(
    kind: str, landmark: Array, state: Array, bs: Array, p_d: float, visibility_radius: float | None
) -> Array:
    """p_D(x_LM, s): ``p_d`` where the landmark is visible, 0 elsewhere (SPEC §3).

    A surface (SM/MR/VR, landmark = VA) is visible while the vehicle is on the BS side of it; a
    point scatterer (SP) within ``visibility_radius`` of the vehicle.
    """
    position = state[..., 0:3]
    if kind == "SP":
        if visibility_radius is None:
            raise ValueError("detection_probability: point scatterers need a visibility radius")
        visible = scatterer_visible(landmark, position, visibility_radius)
    else:
        visible = surface_visible(landmark, position, bs)
    return np.where(visible, p_d, 0.0)
