"""Measurements through the physical layer: paths → observed channel → estimated paths →
clusters, written as ordinary ``slam5g-measurements/1`` data (docs/phy.md §Measurements).

Per step k at the true state s_k: the geometric path set (:func:`~slam5g.phy.geometric.
geometric_paths`), its channel tensor and the noisy observation of the averaged beam sweep
(:mod:`~slam5g.phy.signal`), the cascade ESPRIT estimate (:func:`~slam5g.phy.estimator.
estimate_paths`), the clusters (:func:`~slam5g.phy.clusters.cluster_paths`), and their truth
labels (:func:`~slam5g.phy.labels.cluster_labels`).  Detection and clutter are what the
estimator makes of the signal: the scenario's ``detection_probability`` and clutter model
are not used here (they stay the table generator's and the estimators' assumptions); its
``los_blocked`` schedule removes the LOS path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from slam5g.model.measurements import Cluster, Measurements, Step, Truth
from slam5g.model.scenario import Scenario
from slam5g.model.simulate import true_trajectory
from slam5g.phy.clusters import ClusterParams, Clusters, cluster_paths
from slam5g.phy.config import PhyConfig, phy_record
from slam5g.phy.estimator import EspritParams, EstimatedPaths, estimate_paths
from slam5g.phy.geometric import geometric_paths
from slam5g.phy.labels import LabelParams, cluster_labels
from slam5g.phy.paths import PathSet
from slam5g.phy.signal import channel_tensor, observe

#: A path source: (scenario, phy, k, state, rng) -> the true paths of step k at the state (7,);
#: :func:`~slam5g.phy.geometric.geometric_paths` or a ray tracer's
#: (:func:`~slam5g.phy.raytrace.raytrace_source`).
PathSource = Callable[[Scenario, PhyConfig, int, np.ndarray, np.random.Generator], PathSet]


@dataclass(frozen=True, eq=False)
class PhyStep:
    """Everything one step of the physical layer produced: the true paths, the observation, the
    estimated paths, their clusters, labels and purities (for plots and calibration)."""

    k: int
    paths: PathSet
    observation: np.ndarray
    estimated: EstimatedPaths
    clusters: Clusters
    labels: tuple[str, ...]
    purity: tuple[float, ...]

    def step(self) -> Step:
        """The step as measurement data: each cluster's paths (sorted by TOA) and its label."""
        return Step(
            self.k, tuple(Cluster(z, label) for z, label in zip(self.clusters.z, self.labels, strict=True))
        )


def phy_step(
    scenario: Scenario,
    phy: PhyConfig,
    k: int,
    state: np.ndarray,
    rng: np.random.Generator,
    clustering: ClusterParams | None = None,
    labelling: LabelParams | None = None,
    paths_of: PathSource = geometric_paths,
    estimation: EspritParams | None = None,
) -> PhyStep:
    """One step of the physical layer at the true state (7,) of step k (1-based), with the paths
    of ``paths_of`` (default the geometric model), the estimator's options ``estimation`` and the
    grouping's ``clustering`` (``None``: their defaults)."""
    paths = paths_of(scenario, phy, k, state, rng)
    observation = observe(channel_tensor(paths, phy), phy, rng)
    estimated = estimate_paths(observation, phy, estimation)
    clusters = cluster_paths(estimated, phy, clustering)
    labels, purity = cluster_labels(clusters, estimated, paths, scenario.landmarks(), phy, labelling)
    return PhyStep(k, paths, observation, estimated, clusters, tuple(labels), tuple(purity))


def estimator_record(
    estimation: EspritParams | None = None, clustering: ClusterParams | None = None
) -> dict[str, Any]:
    """The estimator's and the grouping's options as plain data (``None``: the defaults): what a
    measurement file made by the physical layer records beside its radio, and what the
    fingerprint of a table calibrated on such measurements covers (docs/calibration.md
    §Provenance).  A table fitted to one estimator's clusters does not describe another's."""
    return {
        "estimation": asdict(estimation or EspritParams()),
        "clustering": asdict(clustering or ClusterParams()),
    }


def simulate_phy(
    scenario: Scenario,
    phy: PhyConfig,
    rng: np.random.Generator,
    on_step: Callable[[PhyStep], None] | None = None,
    paths_of: PathSource = geometric_paths,
    channel: dict[str, Any] | None = None,
) -> Measurements:
    """Measurements of a scenario through the physical layer, with truth, labels and the radio
    configuration (the ``channel`` block of the measurement file).

    ``rng`` should be the simulator stream of the seed (``seed_stream(seed, 0)``): the true
    trajectory is drawn first, as by the table generator, so both channels of a seed share it.
    ``on_step`` is called with each finished step (progress, or keeping one for a picture).
    ``paths_of`` is the path source (default the geometric model); ``channel`` the measurement
    file's ``channel`` block (default ``{"kind": "phy", "phy": <the radio record>}``), to which
    the estimator's record (:func:`estimator_record`) is added.
    """
    states = true_trajectory(scenario, rng)
    steps = []
    # the estimator's many small dense products run several times faster on one BLAS thread
    # than on threads that compete for the machine's cores
    with threadpool_limits(limits=1, user_api="blas"):
        for k in range(1, scenario.steps + 1):
            done = phy_step(scenario, phy, k, states[k - 1], rng, paths_of=paths_of)
            steps.append(done.step())
            if on_step is not None:
                on_step(done)
    truth = Truth(states, tuple((kind, x) for kind, x in scenario.landmarks()))
    channel = {**(channel or {"kind": "phy", "phy": phy_record(phy)}), "estimator": estimator_record()}
    return Measurements(scenario.dt, scenario.bs, tuple(steps), truth, channel)
