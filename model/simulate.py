"""The measurement simulator: clusters drawn from the likelihood model (docs/likelihood.md
§Simulating clusters), with the time convention and the seed streams of docs/conventions.md §Time,
§Randomness.

Per step and per visible source detected with probability p_D:

1. the cluster size |Z| ~ p(|Z| | m);
2. the first path z0 = h(x_LM, s) + bias_m + w, w ~ N(0, diag(first_path_std)^2), azimuths
   wrapped, elevations reflected at ±pi/2;
3. each of the |Z| - 1 diffuse paths: d ~ N(diffuse_mean, diffuse_std^2), an in-plane point
   y = x0 + sigma_s (a t1 + b t2), a, b ~ N(0, 1), the scatter point q = y + d n and the path
   h_SP(q, s) without noise; y is redrawn while the path's TOA is not larger than tau0, and
   sigma_s doubles after every 20 failed redraws of that path;
4. paths sorted by TOA.

Clutter adds Poisson(rate) one-path clusters uniform in the clutter box, and the likelihood
table's fragments (none unless it has a ``fragments`` row) their Poisson(λ_f) clusters of several
paths (:meth:`~slam5g.model.likelihood.FragmentModel.sample`), both labelled ``clutter``; the
clusters of a step are shuffled.  Because x̂(h_SP(q)) = q exactly and y lies on the surface, d̂
of every diffuse path is exactly the drawn d.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from slam5g.model.channel import channel, scatter_channel
from slam5g.model.environment import incidence_point, surface_plane
from slam5g.model.fields import FormatError
from slam5g.model.geometry import wrap
from slam5g.model.likelihood import TypeLikelihood, with_later_paths
from slam5g.model.limits import MAX_CLOCK_BIAS, MAX_COORDINATE, MIN_BS_DISTANCE
from slam5g.model.measurements import Cluster, Measurements, Step, Truth
from slam5g.model.scenario import Scenario
from slam5g.model.vehicle import trajectory

Array = NDArray[np.float64]

SIMULATOR_STREAM = 0
#: Redraws of one diffuse path before the generator gives up (with the spread doubling every
#: ``redraws_before_widening`` of them, 1000 redraws reach 2^50 times the initial spread).
MAX_REDRAWS = 1000


def seed_stream(seed: int, index: int) -> np.random.Generator:
    """Stream ``index`` of a seed: child ``index`` of ``SeedSequence(seed).spawn`` (docs/conventions.md
    §Randomness).

    Stream 0 is the simulator's; the estimator runs of a command take 1, 2, …  A child's key
    does not depend on how many siblings are spawned, so a seed reproduces every stream.
    """
    if seed < 0:
        raise ValueError(f"seed is {seed}, expected a non-negative integer")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


@dataclass(frozen=True)
class SimulatorParams:
    """Parameters of the cluster generator that the likelihood table does not fix.

    Attributes
    ----------
    diffuse_spread : [m] sigma_s of the in-plane scatter points per surface type (MR 2 m and VR 5
        m per docs/likelihood.md §Simulating clusters; SM 1 m is ours, used only if a likelihood override
        gives SM diffuse paths).
    redraws_before_widening : failed redraws of a diffuse path after which sigma_s doubles.
    """

    diffuse_spread: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType({"SM": 1.0, "MR": 2.0, "VR": 5.0})
    )
    redraws_before_widening: int = 20


def first_path(h: Array, row: TypeLikelihood, rng: np.random.Generator) -> Array:
    """z0 = h + bias + noise, azimuths wrapped into (-pi, pi], elevations reflected at ±pi/2."""
    z = h + row.bias + rng.normal(0.0, row.std)
    for j in (2, 4):
        if z[j] > math.pi / 2:
            z[j] = math.pi - z[j]
        elif z[j] < -math.pi / 2:
            z[j] = -math.pi - z[j]
    z[[1, 3]] = wrap(z[[1, 3]])
    return z


def plane_basis(n: Array) -> tuple[Array, Array]:
    """An orthonormal basis t1, t2 of the plane with unit normal n."""
    helper = np.eye(3)[np.argmin(np.abs(n))]
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def diffuse_paths(
    va: Array,
    state: Array,
    bs: Array,
    tau0: float,
    count: int,
    row: TypeLikelihood,
    spread: float,
    rng: np.random.Generator,
    redraws_before_widening: int = 20,
) -> Array:
    """``count`` diffuse paths off the surface with VA ``va``, each with TOA > tau0 (step 3)."""
    if row.diffuse_mean is None or row.diffuse_std is None:
        raise ValueError("diffuse_paths: the likelihood row has no diffuse distribution")
    x0, _, _ = incidence_point(va, state[0:3], bs)
    _, n = surface_plane(va, bs)
    t1, t2 = plane_basis(n)
    depth = rng.normal(row.diffuse_mean, row.diffuse_std, count)
    sigma = np.full(count, spread)
    failures = np.zeros(count, dtype=int)
    paths = np.empty((count, 5))
    todo = np.arange(count)
    if not np.isfinite(tau0):
        raise ValueError(f"diffuse_paths: the first path's TOA is {tau0}, expected a finite delay")
    while todo.size:
        if failures.max(initial=0) >= MAX_REDRAWS:
            raise ValueError(
                f"diffuse_paths: {todo.size} diffuse paths found no scatter point with a TOA above "
                f"{tau0} m in {MAX_REDRAWS} redraws (spread widened to {sigma[todo].max():g} m)"
            )
        ab = rng.normal(size=(todo.size, 2))
        y = x0 + sigma[todo, None] * (ab[:, :1] * t1 + ab[:, 1:] * t2)
        z, _, _ = scatter_channel(y + depth[todo, None] * n, state, bs)
        ok = z[:, 0] > tau0
        paths[todo[ok]] = z[ok]
        todo = todo[~ok]
        failures[todo] += 1
        widen = todo[failures[todo] % redraws_before_widening == 0]
        sigma[widen] *= 2.0
    return paths


def true_trajectory(scenario: Scenario, rng: np.random.Generator) -> Array:
    """The true states of steps 1 … K (with process noise if ``truth_process_noise``).

    Raises
    ------
    FormatError
        naming the scenario and the first step whose state is not finite or outside the ranges
        of docs/files.md §Ranges (a speed, turn rate or process noise so large that the delays
        overflow), or that is at the base station (closer than ``MIN_BS_DISTANCE``): nothing
        downstream could use it.
    """
    v = scenario.vehicle
    noise = v.process_noise_std if v.truth_process_noise else None
    with np.errstate(over="ignore", invalid="ignore"):
        states = trajectory(v.initial_state, scenario.dt, scenario.steps, noise, rng if noise else None)
    bad = np.flatnonzero(
        ~np.all(np.isfinite(states), axis=1)
        | ~(np.abs(states[:, 0:3]).max(axis=1) <= MAX_COORDINATE)
        | ~(np.abs(states[:, 6]) <= MAX_CLOCK_BIAS)
    )
    if bad.size:
        k = int(bad[0])
        raise FormatError(
            f"scenario {scenario.name!r}",
            "vehicle",
            f"a true state {states[k].tolist()} at step {k + 1}",
            f"finite states with coordinates within ±{MAX_COORDINATE:g} m and a clock bias within "
            f"±{MAX_CLOCK_BIAS:g} m along the trajectory (a smaller speed, turn rate, dt or process noise)",
        )
    near = np.linalg.norm(states[:, 0:3] - np.asarray(scenario.bs, dtype=float), axis=1) < MIN_BS_DISTANCE
    if near.any():
        k = int(np.flatnonzero(near)[0])
        raise FormatError(
            f"scenario {scenario.name!r}",
            "vehicle",
            f"a true position {states[k, 0:3].tolist()} at step {k + 1}, at the base station",
            f"a trajectory at least {MIN_BS_DISTANCE:g} m from the base station (the LOS angles are "
            "undefined there)",
        )
    return states


def _landmark_cluster(
    kind: str,
    landmark: Array,
    state: Array,
    scenario: Scenario,
    params: SimulatorParams,
    rng: np.random.Generator,
) -> Array:
    row = scenario.likelihood[kind]
    size = row.sample_size(rng)
    h, _, _ = channel(kind, landmark, state, scenario.bs)
    z0 = first_path(h, row, rng)
    if size == 1:
        return z0[None, :]
    if row.excess_delay_mean is not None:  # a point source's cluster with other paths in its cell
        return with_later_paths(z0, size - 1, row.excess_delay_mean, rng)
    if kind not in params.diffuse_spread:
        raise ValueError(f"simulate: type {kind} has diffuse paths but no diffuse_spread parameter")
    rest = diffuse_paths(
        landmark,
        state,
        scenario.bs,
        z0[0],
        size - 1,
        row,
        params.diffuse_spread[kind],
        rng,
        params.redraws_before_widening,
    )
    paths = np.vstack([z0, rest])
    return paths[np.argsort(paths[:, 0], kind="stable")]


def simulate_step(
    k: int, state: Array, scenario: Scenario, rng: np.random.Generator, params: SimulatorParams
) -> Step:
    """The shuffled clusters of step k at the true state ``state``."""
    sensor = scenario.sensor
    p_d = sensor.detection_probability
    position = state[0:3]
    clusters: list[Cluster] = []
    if sensor.los_visible(k) and rng.random() < p_d:
        clusters.append(Cluster(_landmark_cluster("BS", scenario.bs, state, scenario, params, rng), "BS"))
    for j, (kind, landmark) in enumerate(scenario.landmarks()):
        if scenario.landmark_visible(kind, landmark, position) and rng.random() < p_d:
            paths = _landmark_cluster(kind, landmark, state, scenario, params, rng)
            clusters.append(Cluster(paths, f"{kind}:{j}"))
    clusters += [Cluster(z[None, :], "clutter") for z in sensor.clutter.sample(rng)]
    clusters += [Cluster(z, "clutter") for z in scenario.likelihood.fragments.sample(rng)]
    order = rng.permutation(len(clusters))
    return Step(k, tuple(clusters[i] for i in order))


def simulate(
    scenario: Scenario, rng: np.random.Generator, params: SimulatorParams | None = None
) -> Measurements:
    """Simulate a scenario: the true trajectory, then every step's clusters, with truth labels.

    ``rng`` should be the simulator stream of the seed (``seed_stream(seed, 0)``).
    """
    params = params or SimulatorParams()
    states = true_trajectory(scenario, rng)
    steps = tuple(simulate_step(k + 1, states[k], scenario, rng, params) for k in range(scenario.steps))
    truth = Truth(states, tuple((kind, x) for kind, x in scenario.landmarks()))
    return Measurements(scenario.dt, scenario.bs, steps, truth)
