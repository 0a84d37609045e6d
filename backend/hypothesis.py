"""The hypothesis of the true associations (the ``source`` labels): the oracle of
``--associations truth`` and the associations of the Cramér–Rao bound (docs/bounds.md §Batch bound).
Only the pipeline and the bounds call it; the estimators never read the labels."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.hypotheses import Hypothesis, Track
from slam5g.model.fields import UsageError
from slam5g.model.inverse import scatter_position, virtual_anchor
from slam5g.model.likelihood import LikelihoodModel
from slam5g.model.measurements import Measurements, parse_source

Array = NDArray[np.float64]


def from_truth(
    measurements: Measurements, likelihood: LikelihoodModel, trajectory: Array | None = None
) -> Hypothesis:
    """The hypothesis of the ``source`` labels: every true landmark that is detected, with the
    true trajectory (or ``trajectory``, e.g. the filter's, as initial values) and landmark means
    from the first detection's inverse (VA of the first path, x̂ for SP) at that trajectory."""
    if measurements.truth is None:
        raise UsageError("the true associations need the measurements' truth and source labels")
    traj = measurements.truth.trajectory if trajectory is None else trajectory
    histories: dict[int, list[tuple[int, int]]] = {}
    bs = []
    for step in measurements.steps:
        for j, cluster in enumerate(step.clusters):
            if cluster.source is None:
                raise UsageError(f"step {step.k}, cluster {j}: no source label for the true associations")
            kind, index = parse_source(cluster.source)
            if kind == "BS":
                bs.append((step.k, j))
            elif index is not None:
                histories.setdefault(index, []).append((step.k, j))
    tracks = []
    for index in sorted(histories):
        kind, _ = measurements.truth.landmarks[index]
        k, j = histories[index][0]
        z = measurements.steps[k - 1].clusters[j].paths[0] - likelihood[kind].bias
        if kind == "SP":
            mean = scatter_position(z, traj[k - 1], measurements.base_station)
        else:
            mean = virtual_anchor(z, traj[k - 1])
        tracks.append(Track(f"{kind}:{index}", kind, mean, 1.0, tuple(histories[index])))
    return Hypothesis(0.0, np.asarray(traj, dtype=float), tuple(tracks), tuple(bs))
