"""The hybrid smoother: each landmark's type (and, optionally, each cluster's outlier mode) as a
discrete variable of the factor graph (docs/hybrid.md §Hybrid graph).

For a hypothesis' associations, landmark i gets a discrete variable T_i over the estimator's types
that its cluster sizes allow (:func:`type_domain`; none when one type is left).  Each of its
detections contributes a ``gtsam.HybridNonlinearFactor`` over T_i whose mode m is the
channel factor of type m (and, all-paths, a second one whose mode m is the diffuse-distance factor
of type m): the factors of :func:`slam5g.backend.smoothing.detection_factors`, unchanged.  GTSAM
adds each mode's Gaussian normalisation constant (``negLogConstant`` of its noise model) when it
linearises, so a mode's error is -log of a normalised density.  The type prior π_m and the
cluster-size likelihood Π_c p(|Z_c| | m) (all-paths) are one ``DecisionTreeFactor`` per landmark.

Batch solve (:func:`solve`): the fixed-type batch (:func:`slam5g.backend.smoothing.batch`) of the
current types, the hybrid graph linearised at its optimum and eliminated (continuous variables
first: ``HybridOrdering``), its MAP types the next current ones, until they repeat; the competing
modes are then relinearised at their own optima, so that the mode probabilities are Laplace
evidences per type.  The continuous answer is the fixed-type smoother's on the hypothesis with
the MAP types: where they are the filter's, the two are identical.

Outlier mode (``outliers``): a cluster that could be clutter (one path, any cluster in the
specular variant, or a cluster of several paths where the likelihood table has fragments) is an
inlier with prior p_D and clutter with prior 1 - p_D (the PMBM's detection/misdetection weights: a
clutter cluster means the landmark was missed), of likelihood c(Z).  One binary variable per
cluster would make the joint discrete space 2^(clusters); they are set instead by their
conditional mode given the continuous estimate and the MAP types (iterated conditional modes,
docs/hybrid.md §Outliers), and the graph is re-solved without the flagged clusters until the
flags stop changing.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from slam5g.backend.estimate import Estimate, FinalEstimate, MapEntry, Runtime, SmootherRun, StepEstimate
from slam5g.backend.filtering import peak_memory_mb
from slam5g.backend.smoothing import (
    GraphModel,
    batch,
    build_graph,
    detection_factors,
    landmark_key,
    state_key,
    vehicle_factors,
)
from slam5g.frontend.hypotheses import Hypothesis, Track
from slam5g.model.estimator import EstimatorConfig
from slam5g.model.likelihood import ClutterModel, clutter_log_likelihood, landmark_log_likelihood
from slam5g.model.measurements import Measurements
from slam5g.model.vehicle import ESTIMATED

Array = NDArray[np.float64]

#: The backend name of the hybrid smoother's estimates (result files, ``evaluate``, ``compare``).
BACKEND = "smoother-hybrid"


def type_key(i: int) -> int:
    """Key of the discrete type variable of landmark i."""
    return gtsam.symbol("t", i)


@dataclass(frozen=True)
class HybridModel:
    """The hybrid graph's model: the fixed-type graph's, plus what the discrete variables need.

    Attributes
    ----------
    graph : the continuous factors' model (no robust kernel: every mode is Gaussian).
    types : the types each landmark may take (the estimator's; type prior uniform over them).
    detection_probability : p_D, the outlier mode's prior odds (1 - p_D) / p_D.
    clutter : the clutter intensity c(z) of the outlier mode.
    outliers : give each cluster that could be clutter an outlier mode.
    max_leaves : prune the discrete posterior to this many leaves after each elimination
        (None: exact).
    max_joint : the largest joint type space Π_i |D_i| eliminated at once; above it, each
        landmark's type is eliminated with the others' fixed (docs/hybrid.md §Cost).
    iterations : at most this many fixed-type batches (each followed by a hybrid elimination)
        in a solve.
    """

    graph: GraphModel
    types: tuple[str, ...]
    detection_probability: float
    clutter: ClutterModel
    outliers: bool = False
    max_leaves: int | None = None
    max_joint: int = 256
    iterations: int = 10

    def __post_init__(self) -> None:
        if self.graph.robust is not None:
            raise ValueError("HybridModel: the hybrid modes are Gaussian; a robust kernel is not supported")
        if self.max_leaves is not None and self.max_leaves < 1:
            raise ValueError(f"HybridModel: max_leaves {self.max_leaves}, expected a positive number or None")

    @classmethod
    def from_config(
        cls,
        estimator: EstimatorConfig,
        variant: str,
        outliers: bool = False,
        max_leaves: int | None = None,
    ) -> HybridModel:
        """The hybrid graph an estimator configuration implies for one likelihood variant."""
        return cls(
            GraphModel.from_config(estimator, variant),  # type: ignore[arg-type]
            tuple(estimator.types),
            estimator.detection_probability,
            estimator.clutter,
            outliers,
            max_leaves,
        )


@dataclass(frozen=True, eq=False)
class HybridRun:
    """What a batch hybrid solve found.

    Attributes
    ----------
    hypothesis : the input hypothesis with the MAP types and without the flagged clusters (and
        without landmarks left with no detection).
    posteriors : per landmark label, P(T_i = m | Z) over ``types``.
    outliers : the flagged clusters (label, step, cluster index).
    iterations : fixed-type batches (and hybrid eliminations) of the solve.
    trajectory, covs, entries, info : the fixed-type batch of ``hypothesis``
        (:func:`~slam5g.backend.smoothing.batch`).
    """

    hypothesis: Hypothesis
    types: tuple[str, ...]
    posteriors: dict[str, Array]
    outliers: tuple[tuple[str, int, int], ...]
    iterations: int
    trajectory: Array
    covs: Array
    entries: tuple[MapEntry, ...]
    info: SmootherRun


def type_domain(model: HybridModel, track: Track, m: Measurements) -> tuple[tuple[str, ...], Array]:
    """The types a landmark can have and their prior weights π_m Π_c p(|Z_c| | m) (all-paths; π_m
    alone in the specular variant), scaled to a largest weight of 1.  A type under which one of
    the landmark's cluster sizes is impossible has probability 0 and is left out of the domain
    (all-paths: a one-path cluster rules out MR and VR, a larger one SM and SP)."""
    log_p = np.full(len(model.types), -math.log(len(model.types)))
    if model.graph.variant == "all-paths":
        sizes = np.array([len(m.steps[k - 1].clusters[j].paths) for k, j in track.history])
        for t, kind in enumerate(model.types):
            log_p[t] += float(np.sum(model.graph.likelihood[kind].log_size(sizes)))
    possible = np.isfinite(log_p)
    if not np.any(possible):
        raise ValueError(
            f"hybrid smoother: landmark {track.label}: no type among {', '.join(model.types)} "
            "explains the sizes of its clusters"
        )
    domain = tuple(kind for kind, ok in zip(model.types, possible, strict=True) if ok)
    return domain, np.exp(log_p[possible] - np.max(log_p[possible]))


@dataclass(frozen=True, eq=False)
class HybridParts:
    """The hybrid graph of a hypothesis, in parts.

    Attributes
    ----------
    continuous : the vehicle factors and the factors of one-type landmarks.
    discrete : π_m Π_c p(|Z_c| | m) of each landmark with two or more possible types.
    modes : per detection factor of such a landmark, (label, discrete key, one factor per type).
    landmarks, domains : landmark indices and type domains by label.
    """

    continuous: list
    discrete: list
    modes: list[tuple[str, tuple[int, int], list]]
    landmarks: dict[str, int]
    domains: dict[str, tuple[str, ...]]

    def nonlinear(self) -> gtsam.HybridNonlinearFactorGraph:
        """The ``HybridNonlinearFactorGraph``: one ``HybridNonlinearFactor`` per detection
        factor, its modes the domain's types."""
        graph = gtsam.HybridNonlinearFactorGraph()
        for f in self.continuous + self.discrete:
            graph.push_back(f)
        for _, key, factors in self.modes:
            graph.push_back(gtsam.HybridNonlinearFactor(key, [(f, 0.0) for f in factors]))
        return graph


def hybrid_parts(
    model: HybridModel, hyp: Hypothesis, m: Measurements, free: set[str] | None = None
) -> HybridParts:
    """The hybrid graph of ``hyp``: the vehicle factors, the discrete factor π_m Π_c p(|Z_c| | m)
    of each landmark over its type domain (:func:`type_domain`), and per detection a hybrid
    factor over T_i whose modes are the channel factors of the domain's types and, when the
    cluster has diffuse paths (all-paths), a second one over their diffuse-distance factors.
    With ``free``, the landmarks not in it keep their type in ``hyp`` (a one-type domain)."""
    continuous: list = []
    for k in range(1, len(hyp.trajectory) + 1):
        continuous.extend(vehicle_factors(model.graph, hyp, m, k))
    discrete: list = []
    modes: list = []
    landmarks: dict[str, int] = {}
    domains: dict[str, tuple[str, ...]] = {}
    for track in hyp.tracks:
        i = landmarks.setdefault(track.label, len(landmarks))
        domain, prior = type_domain(model, track, m)
        if free is not None and track.label not in free:
            domain, prior = (track.type,), np.ones(1)
        domains[track.label] = domain
        key = (type_key(i), len(domain))
        if len(domain) > 1:  # a one-type landmark gets no discrete variable (GTSAM needs two values)
            discrete.append(gtsam.DecisionTreeFactor(key, prior.tolist()))
        for k, j in track.history:
            paths = m.steps[k - 1].clusters[j].paths
            per_type = [detection_factors(model.graph, k, landmark_key(i), paths, t) for t in domain]
            # every type gives a cluster the same factors: a channel factor, and a diffuse one
            # when the cluster has diffuse paths (all-paths; the domain is then rough types only)
            for n in range(len(per_type[0])):
                if len(domain) == 1:
                    continuous.append(per_type[0][n])
                else:
                    modes.append((track.label, key, [f[n] for f in per_type]))
    return HybridParts(continuous, discrete, modes, landmarks, domains)


def _shifted(
    factor: gtsam.NoiseModelFactor, point: gtsam.Values, values: gtsam.Values
) -> gtsam.GaussianFactor:
    """``factor`` linearised at ``point``, in the coordinates δ = x - ``values`` of the others:
    ||A (x - x_p) - b||² = ||A δ - (b - A (x_p' ))||² with x_p' = values - point (vector variables)."""
    linear = gtsam.JacobianFactor(factor.linearize(point))
    keys = list(factor.keys())
    offset = np.concatenate([values.atVector(k) - point.atVector(k) for k in keys])
    a, b = linear.getA(), linear.getb()
    split = np.cumsum([len(values.atVector(k)) for k in keys])[:-1]
    blocks = np.split(a, split, axis=1)
    rhs = b - a @ offset
    unit = gtsam.noiseModel.Unit.Create(len(b))
    return gtsam.JacobianFactor(keys[0], blocks[0], keys[1], blocks[1], rhs, unit)


def linearize_per_mode(
    parts: HybridParts, values: gtsam.Values, points: dict[tuple[str, str], gtsam.Values]
) -> gtsam.HybridGaussianFactorGraph:
    """The hybrid graph linearised at ``values``, except that mode m of landmark i is linearised
    at ``points[(i, m)]`` where given (and moved into the common coordinates, :func:`_shifted`).
    Each mode carries its noise model's normalisation constant, as GTSAM's own linearisation."""
    linear = gtsam.HybridGaussianFactorGraph()
    for f in parts.continuous:
        linear.push_back(f.linearize(values))
    for f in parts.discrete:
        linear.push_back(f)
    for label, key, factors in parts.modes:
        domain = parts.domains[label]
        pairs = []
        for kind, f in zip(domain, factors, strict=True):
            point = points.get((label, kind))
            g = f.linearize(values) if point is None else _shifted(f, point, values)
            pairs.append((g, f.noiseModel().negLogConstant()))
        linear.push_back(gtsam.HybridGaussianFactor(key, pairs))
    return linear


def eliminate(model: HybridModel, linear: gtsam.HybridGaussianFactorGraph) -> gtsam.HybridBayesNet:
    """The hybrid Bayes net of a linearised hybrid graph (continuous variables eliminated first),
    pruned to ``max_leaves`` when set."""
    bayes_net = linear.eliminateSequential(gtsam.HybridOrdering(linear))
    if model.max_leaves is not None:
        bayes_net = bayes_net.prune(model.max_leaves)
    return bayes_net


def type_posteriors(
    bayes_net: gtsam.HybridBayesNet, landmarks: dict[str, int], domains: dict[str, tuple[str, ...]]
) -> dict[str, Array]:
    """P(T_i | Z) of every landmark over its domain: the joint discrete posterior of a hybrid
    Bayes net as a dense array over the landmarks with a discrete variable, summed over the
    others (1 for a one-type domain).

    Each conditional is evaluated at every assignment of its keys (GTSAM's discrete marginals
    fail on the empty branches that vanishing probabilities leave in its sparse tables)."""
    variable = [label for label in landmarks if len(domains[label]) > 1]
    axis = {type_key(landmarks[label]): a for a, label in enumerate(variable)}
    cardinalities = [len(domains[label]) for label in variable]
    joint = np.ones(cardinalities)
    discrete = bayes_net.discreteMarginal()
    for c in range(discrete.size()):
        conditional = discrete.at(c)
        own = [int(k) for k in conditional.keys()]
        sizes = [cardinalities[axis[k]] for k in own]
        table = np.empty(sizes)
        for index in itertools.product(*(range(s) for s in sizes)):
            values = gtsam.DiscreteValues()
            for key, value in zip(own, index, strict=True):
                values[key] = value
            table[index] = conditional.evaluate(values)
        order = sorted(range(len(own)), key=lambda a: axis[own[a]])
        shape = [1] * len(variable)
        for key, size in zip(own, sizes, strict=True):
            shape[axis[key]] = size
        joint = joint * np.transpose(table, order).reshape(shape)
    joint = joint / joint.sum()
    out = {label: np.ones(1) for label in landmarks}
    for a, label in enumerate(variable):
        # a sum of the normalised joint can exceed 1 by rounding
        out[label] = np.minimum(joint.sum(axis=tuple(b for b in range(len(variable)) if b != a)), 1.0)
    return out


def _over(types: tuple[str, ...], domain: tuple[str, ...], p: Array) -> Array:
    """A posterior over a domain as one over ``types`` (zero outside the domain)."""
    out = np.zeros(len(types))
    out[[types.index(t) for t in domain]] = p
    return out


def _retyped(hyp: Hypothesis, types: dict[str, str], dropped: set[tuple[str, int, int]]) -> Hypothesis:
    """``hyp`` with the given types and without the dropped detections (and landmarks left with
    none)."""
    tracks = []
    for t in hyp.tracks:
        history = tuple((k, j) for k, j in t.history if (t.label, k, j) not in dropped)
        if history:
            tracks.append(replace(t, type=types.get(t.label, t.type), history=history))
    return replace(hyp, tracks=tuple(tracks))


def flag_outliers(
    model: HybridModel, hyp: Hypothesis, m: Measurements, values: gtsam.Values, landmarks: dict[str, int]
) -> set[tuple[str, int, int]]:
    """The clusters whose outlier mode is more probable than their inlier mode at ``values``,
    given the landmarks' types in ``hyp``: (1 - p_D) c(Z) > p_D ℓ(Z | x_LM, s, m)."""
    g = model.graph
    p_d = model.detection_probability
    log_miss = math.log1p(-p_d) if p_d < 1 else -math.inf
    flagged = set()
    for t in hyp.tracks:
        lm = values.atVector(landmark_key(landmarks[t.label]))
        for k, j in t.history:
            paths = m.steps[k - 1].clusters[j].paths
            false = clutter_log_likelihood(paths, model.clutter, g.likelihood.fragments, g.variant)
            outlier = log_miss + false
            if not math.isfinite(outlier):
                continue
            state = np.asarray(g.known_inputs, dtype=float).copy()
            state[ESTIMATED] = values.atVector(state_key(k))
            inlier = math.log(p_d) + float(
                landmark_log_likelihood(paths, t.type, lm, state, g.base_station, g.likelihood, g.variant)
            )
            if outlier > inlier:
                flagged.add((t.label, k, j))
    return flagged


#: A mode whose posterior at the shared linearisation is below this keeps that linearisation
#: (docs/hybrid.md §Per-mode linearisation): its probability is negligible either way.
MODE_FLOOR = 1e-9
#: Convergence (relative and absolute error change) of the optima the modes are linearised at.
TIGHT = 1e-14


def _values(
    trajectory: Array, entries: tuple[MapEntry, ...], hyp: Hypothesis, landmarks: dict[str, int]
) -> gtsam.Values:
    values = gtsam.Values()
    for k, state in enumerate(trajectory, start=1):
        values.insert(state_key(k), np.asarray(state[ESTIMATED], dtype=float))
    for t, e in zip(hyp.tracks, entries, strict=True):
        values.insert(landmark_key(landmarks[t.label]), np.asarray(e.position, dtype=float))
    return values


def tight_optimum(model: HybridModel, hyp: Hypothesis, m: Measurements, start: gtsam.Values) -> gtsam.Values:
    """The fixed-type optimum of ``hyp`` from ``start``, converged to ``TIGHT`` (the batch's
    Levenberg–Marquardt stops at a relative error change of 1e-5, whose first-order offset in
    the Hessian would show in the mode probabilities)."""
    graph, _, _ = build_graph(model.graph, hyp, m)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    params.setRelativeErrorTol(TIGHT)
    params.setAbsoluteErrorTol(TIGHT)
    return gtsam.LevenbergMarquardtOptimizer(graph, start, params).optimize()


def _assignment(bayes_net: gtsam.HybridBayesNet, parts: HybridParts) -> dict[str, str]:
    """The MAP types of a hybrid Bayes net."""
    solution = bayes_net.optimize()
    return {
        label: domain[solution.atDiscrete(type_key(parts.landmarks[label]))] if len(domain) > 1 else domain[0]
        for label, domain in parts.domains.items()
    }


def competing(parts: HybridParts, hyp: Hypothesis, posteriors: dict[str, Array]) -> list[tuple[str, str]]:
    """The (landmark, type) modes other than ``hyp``'s types whose posterior reaches
    ``MODE_FLOOR``."""
    return [
        (t.label, kind)
        for t in hyp.tracks
        for kind, p in zip(parts.domains[t.label], posteriors[t.label], strict=True)
        if len(parts.domains[t.label]) > 1 and kind != t.type and p >= MODE_FLOOR
    ]


def mode_points(
    model: HybridModel, hyp: Hypothesis, m: Measurements, optimum: gtsam.Values, modes: list[tuple[str, str]]
) -> dict[tuple[str, str], gtsam.Values]:
    """The optimum of each mode (landmark i, type m): the fixed-type batch with T_i = m and the
    other landmarks' types of ``hyp``, started at ``optimum`` (that of ``hyp``)."""
    points = {}
    for label, kind in modes:
        retyped = replace(
            hyp, tracks=tuple(replace(u, type=kind) if u.label == label else u for u in hyp.tracks)
        )
        points[(label, kind)] = tight_optimum(model, retyped, m, optimum)
    return points


def impossible_sizes(model: HybridModel, hyp: Hypothesis, m: Measurements) -> set[tuple[str, int, int]]:
    """The clusters that could be clutter and whose size their landmark's type rules out (a
    one-path cluster of an MR landmark, all-paths): the outlier mode's starting flags, so that
    the landmark's other clusters decide its type domain."""
    out = set()
    for t in hyp.tracks:
        row = model.graph.likelihood[t.type]
        for k, j in t.history:
            paths = m.steps[k - 1].clusters[j].paths
            clutter = clutter_log_likelihood(
                paths, model.clutter, model.graph.likelihood.fragments, model.graph.variant
            )
            if (
                model.graph.variant == "all-paths"
                and math.isfinite(clutter)
                and not np.isfinite(row.log_size(len(paths)))
            ):
                out.add((t.label, k, j))
    return out


def decide(
    model: HybridModel,
    hyp: Hypothesis,
    m: Measurements,
    values: gtsam.Values,
    free: set[str] | None,
    per_mode: bool,
) -> tuple[dict[str, str], dict[str, Array], tuple[tuple[str, ...], ...]]:
    """The MAP types and type posteriors (over their domains) of the landmarks in ``free`` (all
    when None), the others' types kept, from the hybrid graph linearised at ``values`` (the
    fixed-type optimum of ``hyp``; GTSAM's ``HybridNonlinearFactorGraph.linearize``).  When the
    MAP types are those of ``hyp`` and ``per_mode``, the competing modes (:func:`competing`) are
    relinearised at their own optima (:func:`mode_points`, :func:`linearize_per_mode`) and the
    graph eliminated again.  Also returns the free landmarks' domains."""
    parts = hybrid_parts(model, hyp, m, free)
    bayes_net = eliminate(model, parts.nonlinear().linearize(values))
    assignment = _assignment(bayes_net, parts)
    posteriors = type_posteriors(bayes_net, parts.landmarks, parts.domains)
    modes = competing(parts, hyp, posteriors)
    if per_mode and modes and assignment == {t.label: t.type for t in hyp.tracks}:
        tight = tight_optimum(model, hyp, m, values)
        bayes_net = eliminate(
            model, linearize_per_mode(parts, tight, mode_points(model, hyp, m, tight, modes))
        )
        assignment = _assignment(bayes_net, parts)
        posteriors = type_posteriors(bayes_net, parts.landmarks, parts.domains)
    labels = list(parts.landmarks) if free is None else [label for label in parts.landmarks if label in free]
    return (
        {label: assignment[label] for label in labels},
        {label: posteriors[label] for label in labels},
        tuple((label, *parts.domains[label]) for label in labels),
    )


def solve(
    model: HybridModel, hyp: Hypothesis, m: Measurements, marginals: bool = True, per_mode: bool = True
) -> HybridRun:
    """The batch hybrid solve: the MAP types (and outlier flags) of ``hyp``, the type posteriors,
    and the continuous estimate of that assignment (docs/hybrid.md §Batch).

    Each iteration runs the fixed-type batch (:func:`~slam5g.backend.smoothing.batch`) of the
    current types and flags and decides the types at its optimum (:func:`decide`): all jointly,
    or, when the joint type space exceeds ``max_joint``, each landmark's with the others' fixed.
    The MAP types (and, with ``outliers``, the flags at the optimum) are the next iteration's; it
    stops when they repeat.  The first iteration uses the filter's types, so where they are right
    the continuous estimate is the fixed-type smoother's.  Without ``per_mode`` every mode stays
    linearised at the current types' optimum (cheaper; the online form).
    """
    types = {t.label: t.type for t in hyp.tracks}
    dropped = impossible_sizes(model, hyp, m) if model.outliers else set()
    seen: list[tuple[dict[str, str], set]] = []
    iterations = 0
    while True:
        iterations += 1
        current = _retyped(hyp, types, dropped)
        trajectory, covs, entries, info = batch(model.graph, current, m, marginals)
        if not current.tracks:
            return HybridRun(current, model.types, {}, (), iterations, trajectory, covs, entries, info)
        landmarks = {t.label: i for i, t in enumerate(current.tracks)}
        values = _values(trajectory, entries, current, landmarks)
        own = {t.label: type_domain(model, t, m)[0] for t in current.tracks}
        blocks: list[set[str] | None] = [None]
        assignment: dict[str, str] = {}
        posteriors: dict[str, Array] = {}
        domains: dict[str, tuple[str, ...]] = {}
        if math.prod(len(d) for d in own.values()) > model.max_joint:
            blocks = [{label} for label, d in own.items() if len(d) > 1]
            for label in (label for label, d in own.items() if len(d) == 1):  # decided by the sizes
                assignment[label], posteriors[label], domains[label] = own[label][0], np.ones(1), own[label]
        for free in blocks:
            a, p, d = decide(model, current, m, values, free, per_mode)
            assignment.update(a)
            posteriors.update(p)
            domains.update({row[0]: row[1:] for row in d})
        flags = dropped
        if model.outliers:
            present = _retyped(hyp, assignment, set())
            present = replace(present, tracks=tuple(t for t in present.tracks if t.label in landmarks))
            gone = {d for d in dropped if d[0] not in landmarks}  # a dropped landmark stays dropped
            flags = flag_outliers(model, present, m, values, landmarks) | gone
        state = ({**types, **assignment}, flags)
        unchanged = assignment == {t.label: t.type for t in current.tracks} and flags == dropped
        if unchanged or state in seen or iterations >= model.iterations:
            break
        seen.append(state)
        types, dropped = state
    return HybridRun(
        current,
        model.types,
        {label: _over(model.types, domains[label], posteriors[label]) for label in landmarks},
        tuple(sorted(dropped)),
        iterations,
        trajectory,
        covs,
        entries,
        info,
    )


def _entries(entries: tuple[MapEntry, ...], run: HybridRun) -> tuple[MapEntry, ...]:
    """Map entries with the type posteriors of the run attached."""
    return tuple(
        replace(e, type_posterior=dict(zip(run.types, run.posteriors[t.label].tolist(), strict=True)))
        for e, t in zip(entries, run.hypothesis.tracks, strict=True)
    )


def smooth_hybrid(
    model: HybridModel,
    final: Hypothesis,
    per_step: list[Hypothesis] | tuple[Hypothesis, ...] | None,
    m: Measurements,
    config: dict[str, Any] | None = None,
    marginals: bool = True,
) -> Estimate:
    """The hybrid smoother's estimate of one hypothesis, reported as ``smoother-hybrid``.

    ``final``: the batch hybrid solve of the whole hypothesis (:func:`solve`), then the
    fixed-type batch (:func:`slam5g.backend.smoothing.batch`) of its MAP types for the continuous
    estimate and its marginal covariances.  ``steps`` (online, when ``per_step`` is given): at
    step k the same solve of step k's best hypothesis over the data up to k (docs/hybrid.md
    §Online); without ``per_step`` the batch states stand in.  The map entries carry the type
    posteriors; the config the hybrid options and the flagged clusters.
    """
    start = time.perf_counter()
    run = solve(model, final, m, marginals)
    trajectory, covs, info = run.trajectory, run.covs, run.info
    entries = _entries(run.entries, run)
    if per_step is None:
        steps = [
            StepEstimate(k, trajectory[k - 1], covs[k - 1], entries, 0.0)
            for k in range(1, len(trajectory) + 1)
        ]
    else:
        steps = online(model, per_step, m, marginals)
    total = time.perf_counter() - start
    hybrid = {
        "types": list(model.types),
        "outlier_mode": model.outliers,
        "max_leaves": model.max_leaves,
        "iterations": run.iterations,
        "outliers": [list(o) for o in run.outliers],
        "filter_types": {t.label: t.type for t in final.tracks},
    }
    return Estimate(
        backend=BACKEND,
        likelihood=model.graph.variant,
        config={**(config or {}), "hybrid": hybrid},
        steps=tuple(steps),
        final=FinalEstimate(trajectory, covs, entries),
        runtime=Runtime(total, peak_memory_mb()),
        rank=1,
        smoother_run=info,
    )


def online(
    model: HybridModel, per_step: list[Hypothesis] | tuple[Hypothesis, ...], m: Measurements, marginals: bool
) -> list[StepEstimate]:
    """The online estimates: at step k the hybrid solve (without per-mode relinearisation) of step
    k's hypothesis over the data up to k, its landmarks starting from the types the previous
    step's solve gave them (docs/hybrid.md §Online); ``time_s`` is the whole solve."""
    out = []
    previous: dict[str, str] = {}
    for k, hyp in enumerate(per_step, start=1):
        t0 = time.perf_counter()
        start = replace(hyp, tracks=tuple(replace(t, type=previous.get(t.label, t.type)) for t in hyp.tracks))
        run = solve(model, start, m, marginals, per_mode=False)
        previous = {t.label: t.type for t in run.hypothesis.tracks}
        elapsed = time.perf_counter() - t0
        out.append(StepEstimate(k, run.trajectory[-1], run.covs[-1], _entries(run.entries, run), elapsed))
    return out
