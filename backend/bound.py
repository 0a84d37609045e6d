"""Cramér–Rao bounds at the ground truth with the true associations (SPEC §7, §8).

The information a cluster from a landmark carries about its position, at the true vehicle state:
the first path gives Hᵀ R⁻¹ H (H = ∂h/∂x_LM, R the first-path noise of the type), and in the
all-paths variant each diffuse path l gives G_lᵀ G_l / σ_d² (G_l = ∂d̂(z^l, s, x_LM)/∂x_LM at the
measured z^l).  Summed over the detections in the data, its inverse bounds the landmark error of
an estimator that knows the vehicle states and the associations.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from model.channel import channel
from model.inverse import diffuse_distance
from model.likelihood import LikelihoodModel, Variant
from model.measurements import Measurements, parse_source

Array = NDArray[np.float64]


def landmark_information(measurements: Measurements, likelihood: LikelihoodModel, variant: Variant) -> Array:
    """(L, 3, 3) Fisher information of every true landmark's position from its clusters."""
    if measurements.truth is None:
        raise ValueError("landmark_information: the measurements carry no truth")
    truth = measurements.truth
    bs = measurements.base_station
    info = np.zeros((len(truth.landmarks), 3, 3))
    for step in measurements.steps:
        state = truth.trajectory[step.k - 1]
        for cluster in step.clusters:
            if cluster.source is None:
                continue
            kind, j = parse_source(cluster.source)
            if j is None:
                continue
            position = truth.landmarks[j][1]
            row = likelihood[kind]
            _, dh, _ = channel(kind, position, state, bs)
            info[j] += dh.T @ (dh / row.std[:, None] ** 2)
            if variant == "all-paths" and row.multipath and cluster.size > 1 and row.diffuse_std:
                _, _, _, g = diffuse_distance(cluster.paths[1:], state, position, bs)
                info[j] += g.T @ g / row.diffuse_std**2
    return info


def landmark_std(information: Array) -> Array:
    """Per-axis standard deviations sqrt(diag(I⁻¹)) (L, 3); inf where I is singular."""
    out = np.full((len(information), 3), np.inf)
    for j, a in enumerate(information):
        if np.linalg.matrix_rank(a) == 3:
            out[j] = np.sqrt(np.diag(np.linalg.inv(a)))
    return out
