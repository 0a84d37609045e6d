"""Cramér–Rao bounds at the ground truth with the true associations (docs/bounds.md §Batch
bound, §Filter bound, §Landmark information); the pipeline computes them, never an estimator.

The information a cluster from a landmark carries about its position, at the true vehicle state:
the first path gives Hᵀ R⁻¹ H (H = ∂h/∂x_LM, R the first-path noise of the type), and in the
all-paths variant each diffuse path l gives G_lᵀ G_l / σ_d² (G_l = ∂d̂(z^l, s, x_LM)/∂x_LM at the
measured z^l).  Summed over the detections in the data, its inverse bounds the landmark error of
an estimator that knows the vehicle states and the associations.
"""

from __future__ import annotations

import warnings

import gtsam
import numpy as np
from numpy.typing import NDArray

from slam5g.backend.estimate import Bound
from slam5g.backend.hypothesis import from_truth
from slam5g.backend.smoothing import GraphModel, build_graph, landmark_key, state_key
from slam5g.model.channel import channel, scatter_channel
from slam5g.model.environment import incidence_point, scatterer_visible, surface_plane, surface_visible
from slam5g.model.estimator import EstimatorConfig
from slam5g.model.inverse import diffuse_distance
from slam5g.model.likelihood import LikelihoodModel, Variant
from slam5g.model.measurements import Measurements, parse_source
from slam5g.model.vehicle import ESTIMATED, transition

Array = NDArray[np.float64]


def landmark_information(measurements: Measurements, likelihood: LikelihoodModel, variant: Variant) -> Array:
    """(L, 3, 3) Fisher information of every true landmark's position from its clusters.

    The associations are the clusters' ``source`` labels; unlabelled clusters carry no
    information here, and a warning says how many there were.
    """
    if measurements.truth is None:
        raise ValueError("landmark_information: the measurements carry no truth")
    unlabelled = sum(c.source is None for s in measurements.steps for c in s.clusters)
    if unlabelled:
        warnings.warn(
            f"landmark bound: {unlabelled} clusters have no source label and are left out of it",
            RuntimeWarning,
            stacklevel=2,
        )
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


def vehicle_bound(
    truth_trajectory: Array,
    landmarks: list[tuple[str, Array]],
    bs: Array,
    likelihood: LikelihoodModel,
    variant: Variant,
    detection_probability: float,
    bs_visible: list[bool],
    visibility_radius: float | None,
    dt: float,
    process_noise_std: Array,
    prior_std: Array,
) -> Array:
    """Posterior Cramér–Rao bound of [x, y, heading, B] per step with the true map (K, 4) stds.

    The recursion of Tichavský et al. (1998) for additive Gaussian process noise:
    J_1 = P_0⁻¹ + I_1, J_k = (Q + F J_{k-1}⁻¹ Fᵀ)⁻¹ + I_k, F the motion Jacobian at the true
    state.  I_k is the expected measurement information at the true state: p_D Hᵀ R⁻¹ H for the
    first path of every visible source (the BS where its line of sight is free), and in the
    all-paths variant (E|Z| - 1) p_D gᵀ g / σ_d² for the diffuse paths of a multi-path surface,
    with g = ∂d̂/∂s at a scatter point μ_d behind the incidence point.
    """
    q = np.diag(np.asarray(process_noise_std, dtype=float) ** 2)
    info = np.diag(1.0 / np.asarray(prior_std, dtype=float) ** 2)
    out = np.empty((len(truth_trajectory), 4))
    for k, state in enumerate(truth_trajectory):
        if k:
            _, f = transition(truth_trajectory[k - 1], dt)
            info = np.linalg.inv(q + f @ np.linalg.inv(info) @ f.T)
        sources = [("BS", bs)] if bs_visible[k] else []
        for kind, x in landmarks:
            visible = (
                scatterer_visible(x, state[:3], visibility_radius or 0.0)
                if kind == "SP"
                else surface_visible(x, state[:3], bs)
            )
            if visible:
                sources.append((kind, x))
        for kind, x in sources:
            row = likelihood[kind]
            _, _, dh_s = channel(kind, x, state, bs)
            info = info + detection_probability * dh_s.T @ (dh_s / row.std[:, None] ** 2)
            if variant == "all-paths" and row.multipath and row.diffuse_mean is not None and row.diffuse_std:
                x0, _, _ = incidence_point(x, state[:3], bs)
                _, n = surface_plane(x, bs)
                z, _, _ = scatter_channel(x0 + row.diffuse_mean * n, state, bs)
                _, _, g, _ = diffuse_distance(z, state, x, bs)
                info = (
                    info + detection_probability * (row.mean_size - 1) * np.outer(g, g) / row.diffuse_std**2
                )
        out[k] = np.sqrt(np.diag(np.linalg.inv(info)))
    return out


def filter_bound(
    measurements: Measurements, estimator: EstimatorConfig, variant: Variant, los_visible: list[bool]
) -> Bound:
    """The bound of a particle-filter run: the posterior CRB of the vehicle with the true map
    (:func:`vehicle_bound`, with the estimator's p_D, Q and prior) where the BS is seen at the
    steps of ``los_visible`` (the world's blockage schedule), and the landmark bound of
    :func:`landmark_information`."""
    if measurements.truth is None:
        raise ValueError("filter_bound: the measurements carry no truth")
    truth = measurements.truth
    vehicle_std = vehicle_bound(
        truth.trajectory,
        list(truth.landmarks),
        measurements.base_station,
        estimator.likelihood,
        variant,
        estimator.detection_probability,
        los_visible,
        estimator.visibility_radius,
        measurements.dt,
        np.asarray(estimator.process_noise_std),
        np.asarray(estimator.prior_std),
    )
    return Bound(vehicle_std, landmark_std(landmark_information(measurements, estimator.likelihood, variant)))


def known_vehicle_bound(measurements: Measurements, likelihood: LikelihoodModel, variant: Variant) -> Bound:
    """The bound of a map-only run along the true trajectory: zero for the vehicle, the landmark
    bound of :func:`landmark_information`."""
    vehicle = np.zeros((len(measurements.steps), 4))
    return Bound(vehicle, landmark_std(landmark_information(measurements, likelihood, variant)))


def labelled(m: Measurements) -> bool:
    """Whether every cluster carries a source label (the bound needs them all)."""
    return all(c.source is not None for s in m.steps for c in s.clusters)


def cramer_rao(model: GraphModel, m: Measurements) -> Bound:
    """The bound of the batch problem: the graph at the truth with the true associations, the
    inverse of its information matrix (GTSAM's marginals at the truth).

    It is the Bayesian bound of the model the graph assumes: a first state drawn from the prior
    and a trajectory driven by the process noise Q.  When the truth does follow that model it is
    the error covariance of the batch MAP (a Monte Carlo test checks its NEES).  A scenario whose
    true trajectory has no process noise (``truth_process_noise = false``, as in the paper) is
    luckier than the bound assumes wherever the LOS is missed and the motion factors carry the
    state, so there the smoother's error lies below the bound (docs/bounds.md §Model of the
    bounds; the README has the measured ratio).
    """
    if m.truth is None or not labelled(m):
        raise ValueError("cramer_rao: the bound needs the measurements' truth and every source label")
    hyp = from_truth(m, model.likelihood)
    graph, _, landmarks = build_graph(model, hyp, m)
    truth = gtsam.Values()
    for k, state in enumerate(m.truth.trajectory, start=1):
        truth.insert(state_key(k), np.asarray(state[ESTIMATED], dtype=float))
    for t in hyp.tracks:
        index = int(t.label.split(":")[1])
        truth.insert(landmark_key(landmarks[t.label]), np.asarray(m.truth.landmarks[index][1], dtype=float))
    marg = gtsam.Marginals(graph, truth)
    vehicle = np.array(
        [np.sqrt(np.diag(marg.marginalCovariance(state_key(k)))) for k in range(1, len(m.steps) + 1)]
    )
    landmark = np.full((len(m.truth.landmarks), 3), np.inf)
    for t in hyp.tracks:
        landmark[int(t.label.split(":")[1])] = np.sqrt(
            np.diag(marg.marginalCovariance(landmark_key(landmarks[t.label])))
        )
    return Bound(vehicle, landmark)
