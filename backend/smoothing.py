"""The smoothing backend: a data-association hypothesis as a GTSAM factor graph (docs/smoother.md
§Factor graph).

Variables: one float 4-vector [x, y, heading, B] per step (key ``x k``) and one 3-vector per
landmark (key ``l i``).  Factors: the filter's prior on the first state, a motion factor between
consecutive states, a LOS factor per BS detection, a channel factor per landmark detection (its
first path) and, all-paths only, the diffuse-distance residual of every diffuse path (one factor
per cluster with a row per path, or one per path when robust); optionally robust.

- **batch**: Levenberg–Marquardt on the final hypothesis, marginal covariances of every state
  and landmark (the result's ``final`` block);
- **online**: iSAM2 following each step's best hypothesis (the result's ``steps`` block): the
  step's factors are added incrementally while that hypothesis continues the previous one (same
  associations and types up to the previous step), and the graph is rebuilt when it does not.

The bound of the batch problem (the same graph at the truth with the true associations) is
:func:`slam5g.backend.bound.cramer_rao`: this module reads the measurements' paths only.
Everything is built from plain data (:class:`~slam5g.frontend.hypotheses.Hypothesis`, the
measurements, :class:`GraphModel`), so graphs can be built inside worker processes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from slam5g.backend.estimate import (
    Estimate,
    FinalEstimate,
    MapEntry,
    Runtime,
    SmootherRun,
    StepEstimate,
)
from slam5g.backend.filtering import peak_memory_mb
from slam5g.factors import channel_factor, diffuse_factor, los_factor, motion_factor, prior_factor
from slam5g.frontend.hypotheses import Hypothesis
from slam5g.model.estimator import EstimatorConfig
from slam5g.model.likelihood import LikelihoodModel, Variant
from slam5g.model.measurements import Measurements
from slam5g.model.vehicle import ESTIMATED, SPEED, TURN_RATE, Z, with_estimated

Array = NDArray[np.float64]


def state_key(k: int) -> int:
    """Key of the vehicle state of step k (1-based)."""
    return gtsam.symbol("x", k)


def landmark_key(i: int) -> int:
    return gtsam.symbol("l", i)


@dataclass(frozen=True)
class GraphModel:
    """Everything a graph needs besides the hypothesis and the measurements (plain data).

    Attributes
    ----------
    base_station : (3,) [m]; likelihood : the likelihood table; variant : all-paths or specular.
    dt : [s]; known_inputs : (7,) a state whose height, speed and turn rate are the known inputs.
    prior_mean, prior_std : (4,) the filter's prior on the state of step 1.
    process_noise_std : (4,) Q.
    robust : optional (kernel, parameter) for the measurement factors.
    """

    base_station: tuple[float, float, float]
    likelihood: LikelihoodModel
    variant: Variant
    dt: float
    known_inputs: tuple[float, ...]
    prior_mean: tuple[float, ...]
    prior_std: tuple[float, ...]
    process_noise_std: tuple[float, ...]
    robust: tuple[str, float] | None = None

    @classmethod
    def from_config(
        cls, estimator: EstimatorConfig, variant: Variant, robust: tuple[str, float] | None = None
    ) -> GraphModel:
        """The graph an estimator configuration implies for one likelihood variant."""
        return cls(
            estimator.base_station,
            estimator.likelihood,
            variant,
            estimator.dt,
            tuple(float(x) for x in estimator.prior_state),
            estimator.prior_mean,
            estimator.prior_std,
            estimator.process_noise_std,
            robust,
        )


def vehicle_factors(model: GraphModel, hyp: Hypothesis, m: Measurements, k: int) -> list:
    """The vehicle factors that step k adds: its motion factor (k > 1, the prior at k = 1) and its
    LOS factor."""
    bs = np.asarray(model.base_station)
    inputs = model.known_inputs
    height = float(inputs[Z])
    out: list = []
    if k == 1:
        out.append(prior_factor(state_key(1), model.prior_mean, model.prior_std))
    else:
        out.append(
            motion_factor(
                state_key(k - 1),
                state_key(k),
                model.dt,
                float(inputs[SPEED]),
                float(inputs[TURN_RATE]),
                model.process_noise_std,
                height,
            )
        )
    clusters = m.steps[k - 1].clusters
    for step, j in hyp.bs:
        if step == k:
            out.append(
                los_factor(
                    state_key(k),
                    clusters[j].paths[0],
                    bs,
                    vehicle_height=height,
                    likelihood=model.likelihood,
                    robust=model.robust,
                )
            )
    return out


def detection_factors(model: GraphModel, k: int, key: int, paths: Array, surface_type: str) -> list:
    """The factors of one detection of the landmark ``key`` at step k as a landmark of type
    ``surface_type``: the channel factor of its first path and, all-paths and a rough type, the
    diffuse-distance factor of its other paths (one per path when robust)."""
    bs = np.asarray(model.base_station)
    height = float(model.known_inputs[Z])
    out = [
        channel_factor(
            state_key(k),
            key,
            paths[0],
            surface_type,
            bs,
            vehicle_height=height,
            likelihood=model.likelihood,
            robust=model.robust,
        )
    ]
    if model.variant == "all-paths" and model.likelihood[surface_type].multipath and len(paths) > 1:
        # one factor for the cluster's diffuse paths; one per path when robust (the kernel then
        # weighs each path on its own)
        groups = [paths[1:]] if model.robust is None else list(paths[1:])
        for z in groups:
            out.append(
                diffuse_factor(
                    state_key(k),
                    key,
                    z,
                    surface_type,
                    bs,
                    vehicle_height=height,
                    likelihood=model.likelihood,
                    robust=model.robust,
                )
            )
    return out


def step_factors(
    model: GraphModel, hyp: Hypothesis, m: Measurements, k: int, landmarks: dict[str, int]
) -> list:
    """The factors that step k adds: its vehicle factors (:func:`vehicle_factors`) and every
    detection of the step's landmarks (:func:`detection_factors`)."""
    out = vehicle_factors(model, hyp, m, k)
    clusters = m.steps[k - 1].clusters
    for track in hyp.tracks:
        for step, j in track.history:
            if step == k:
                key = landmark_key(landmarks[track.label])
                out.extend(detection_factors(model, k, key, clusters[j].paths, track.type))
    return out


def build_graph(
    model: GraphModel, hyp: Hypothesis, m: Measurements, steps: int | None = None
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, dict[str, int]]:
    """The factor graph of ``hyp`` over steps 1..``steps`` (default all), its initial values (the
    hypothesis' trajectory and landmark means) and the landmark indices by label."""
    steps = len(hyp.trajectory) if steps is None else steps
    landmarks: dict[str, int] = {}  # numbered 0, 1, ... so that online updates can append
    for t in hyp.tracks:
        if any(k <= steps for k, _ in t.history):
            landmarks[t.label] = len(landmarks)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in range(1, steps + 1):
        for f in step_factors(model, hyp, m, k, landmarks):
            graph.add(f)
        values.insert(state_key(k), np.asarray(hyp.trajectory[k - 1][ESTIMATED], dtype=float))
    for t in hyp.tracks:
        if t.label in landmarks:
            values.insert(landmark_key(landmarks[t.label]), np.asarray(t.mean, dtype=float))
    return graph, values, landmarks


def _states(values: gtsam.Values, model: GraphModel, steps: int) -> Array:
    est = np.array([values.atVector(state_key(k)) for k in range(1, steps + 1)])
    return with_estimated(np.asarray(model.known_inputs), est)


def batch(
    model: GraphModel, hyp: Hypothesis, m: Measurements, marginals: bool = True
) -> tuple[Array, Array, tuple[MapEntry, ...], SmootherRun]:
    """Levenberg–Marquardt on the whole hypothesis: trajectory (K, 7), covariances (K, 4, 4) and
    the map (with marginal covariances)."""
    graph, values, landmarks = build_graph(model, hyp, m)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = optimizer.optimize()
    steps = len(hyp.trajectory)
    covs = np.zeros((steps, 4, 4))
    lm_covs = {label: np.zeros((3, 3)) for label in landmarks}
    if marginals:
        marg = gtsam.Marginals(graph, result)
        covs = np.array([marg.marginalCovariance(state_key(k)) for k in range(1, steps + 1)])
        lm_covs = {label: marg.marginalCovariance(landmark_key(i)) for label, i in landmarks.items()}
    tracks = {t.label: t for t in hyp.tracks}
    entries = tuple(
        MapEntry(
            tracks[label].type,
            result.atVector(landmark_key(i)).copy(),
            lm_covs[label],
            tracks[label].existence,
        )
        for label, i in landmarks.items()
    )
    info = SmootherRun(optimizer.iterations(), graph.error(result), graph.size())
    return _states(result, model, steps), covs, entries, info


def online(
    model: GraphModel, per_step: list[Hypothesis], m: Measurements, marginals: bool = True
) -> tuple[list[StepEstimate], int, tuple[float, ...]]:
    """iSAM2 following each step's best hypothesis; ``time_s`` is the incremental update (and,
    with ``marginals``, the marginal covariances are computed after it and timed apart).

    iSAM2 takes one Gauss-Newton step per update and relinearises lazily (GTSAM's defaults), so
    the online estimate of step k can sit a fraction of a standard deviation from the batch
    optimum of the data up to k; tighter relinearisation settings cost several times the time
    and do not remove that gap (the README has the measurement).
    """
    isam: gtsam.ISAM2 | None = None
    previous: frozenset | None = None
    landmarks: dict[str, int] = {}
    out: list[StepEstimate] = []
    rebuilds, marginal_times = 0, []
    for k, hyp in enumerate(per_step, start=1):
        t0 = time.perf_counter()
        continues = previous is not None and hyp.structure(k - 1) == previous and isam is not None
        if continues:
            new_labels = [
                t.label for t in hyp.tracks if t.label not in landmarks and any(s == k for s, _ in t.history)
            ]
            for label in new_labels:
                landmarks[label] = len(landmarks)
            graph = gtsam.NonlinearFactorGraph()
            for f in step_factors(model, hyp, m, k, landmarks):
                graph.add(f)
            values = gtsam.Values()
            values.insert(state_key(k), np.asarray(hyp.trajectory[k - 1][ESTIMATED], dtype=float))
            tracks = {t.label: t for t in hyp.tracks}
            for label in new_labels:
                values.insert(landmark_key(landmarks[label]), np.asarray(tracks[label].mean, dtype=float))
            isam.update(graph, values)
        else:
            graph, values, landmarks = build_graph(model, hyp, m, k)
            isam = gtsam.ISAM2(gtsam.ISAM2Params())
            isam.update(graph, values)
            rebuilds += 1
        estimate = isam.calculateEstimate()
        elapsed = time.perf_counter() - t0
        previous = hyp.structure(k)
        t1 = time.perf_counter()
        vehicle_cov = isam.marginalCovariance(state_key(k)) if marginals else np.zeros((4, 4))
        tracks = {t.label: t for t in hyp.tracks}
        entries = tuple(
            MapEntry(
                tracks[label].type,
                estimate.atVector(landmark_key(i)).copy(),
                isam.marginalCovariance(landmark_key(i)) if marginals else np.zeros((3, 3)),
                tracks[label].existence,
            )
            for label, i in landmarks.items()
            if label in tracks
        )
        marginal_times.append(time.perf_counter() - t1)
        vehicle = with_estimated(np.asarray(model.known_inputs), estimate.atVector(state_key(k)))
        out.append(StepEstimate(k, vehicle, vehicle_cov, entries, elapsed))
    return out, rebuilds, tuple(marginal_times)


def smooth(
    model: GraphModel,
    final: Hypothesis,
    per_step: list[Hypothesis] | tuple[Hypothesis, ...] | None,
    m: Measurements,
    config: dict[str, Any] | None = None,
    marginals: bool = True,
    rank: int = 1,
) -> Estimate:
    """The smoother's estimate of one hypothesis: online iSAM2 (``steps``, following
    ``per_step``; skipped without it, then the batch states stand in) and batch LM (``final``).

    It reads the measurements' paths only: the bound (:func:`cramer_rao`) and the truth are
    attached by the pipeline.
    """
    start = time.perf_counter()
    trajectory, covs, entries, info = batch(model, final, m, marginals)
    if per_step is not None:
        steps, rebuilds, marginal_s = online(model, list(per_step), m, marginals)
        info = replace(info, rebuilds=rebuilds, marginal_s=marginal_s)
    else:
        steps = [
            StepEstimate(k, trajectory[k - 1], covs[k - 1], entries, 0.0)
            for k in range(1, len(trajectory) + 1)
        ]
    total = time.perf_counter() - start
    return Estimate(
        backend="smoother",
        likelihood=model.variant,
        config={**(config or {}), "robust": list(model.robust) if model.robust else None},
        steps=tuple(steps),
        final=FinalEstimate(trajectory, covs, entries),
        runtime=Runtime(total, peak_memory_mb()),
        rank=rank,
        smoother_run=info,
    )
