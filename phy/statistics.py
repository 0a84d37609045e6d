"""What labelled clusters say about the likelihood: the per-run records that calibration fits
(docs/calibration.md §Records; ``../shared/PHY.md`` §3.1).

For each step of a run, at the true state s and with the true landmarks:

- every source the geometry makes visible (the BS unless its LOS is blocked, a surface with the
  vehicle on the BS side, a scatterer within the visibility radius) is *detected* when a cluster
  carries its label;
- a cluster that merges sources (its purity, the labelled source's share of its energy, below
  :class:`~slam5g.phy.labels.LabelParams` ``min_purity``; the physical layer knows it) is
  *merged*: counted per type and not fitted, since the model's cluster comes from one source;
- a detected source's cluster is its largest unmerged one (ties: the earliest first path);
  further unmerged clusters with the same label are *splits* (to an estimator they are clutter);
- of that cluster: the size n = |Z|, the first-path residual r = wrap_channel(z⁰ − h(x, s)) and,
  for a surface, the diffuse distance d̂ = diffuse_distance(z^l, s, v, b) of every later path;
- clusters labelled ``clutter`` are counted;
- every false cluster of two paths or more, a split or a clutter cluster, is a *fragment*
  (docs/likelihood.md §Fragments): its size, its first path's TOA and its later paths' excess
  delays τ^l − τ^0 are recorded.

The records are plain arrays, so a run's records travel as JSON from a worker and many runs
concatenate into one sample.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.model.channel import channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.inverse import diffuse_distance
from slam5g.model.measurements import Step
from slam5g.model.scenario import Scenario

Array = NDArray[np.float64]

#: Types in the order of the records (the BS first, then the landmark types).
TYPES = ("BS", "SM", "MR", "VR", "SP")
_SURFACES = ("SM", "MR", "VR")


@dataclass(frozen=True, eq=False)
class TypeRecords:
    """The records of one type over one or more runs.

    Attributes
    ----------
    size : (C,) cluster sizes |Z|.
    first : (C, 5) first-path residuals r = wrap_channel(z⁰ − h) [m, rad].
    diffuse : (D,) diffuse distances d̂ of every path after the first [m] (surfaces only).
    visible, detected : source-steps at which a source of this type was visible, and detected.
    merged : clusters of this type that merged sources (not in the records above).
    fragments : its sources' split clusters of two paths or more (fragments of a landmark,
        docs/likelihood.md §Fragments of a landmark).
    excess : (E,) the excess delays τ^l − τ^0 of every later path of the BS's clusters [m]
        (docs/likelihood.md §A BS cluster of several paths; empty for the other types).
    """

    size: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    first: Array = field(default_factory=lambda: np.zeros((0, 5)))
    diffuse: Array = field(default_factory=lambda: np.zeros(0))
    visible: int = 0
    detected: int = 0
    merged: int = 0
    fragments: int = 0
    excess: Array = field(default_factory=lambda: np.zeros(0))

    def to_dict(self) -> dict[str, Any]:
        return {
            "size": self.size.tolist(),
            "first": self.first.tolist(),
            "diffuse": self.diffuse.tolist(),
            "visible": self.visible,
            "detected": self.detected,
            "merged": self.merged,
            "fragments": self.fragments,
            "excess": self.excess.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TypeRecords:
        return cls(
            np.asarray(data["size"], dtype=np.int64),
            np.asarray(data["first"], dtype=float).reshape(-1, 5),
            np.asarray(data["diffuse"], dtype=float),
            int(data["visible"]),
            int(data["detected"]),
            int(data["merged"]),
            int(data["fragments"]),
            np.asarray(data["excess"], dtype=float),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[TypeRecords]) -> TypeRecords:
        if not parts:
            return cls()
        return cls(
            np.concatenate([p.size for p in parts]),
            np.concatenate([p.first for p in parts]),
            np.concatenate([p.diffuse for p in parts]),
            sum(p.visible for p in parts),
            sum(p.detected for p in parts),
            sum(p.merged for p in parts),
            sum(p.fragments for p in parts),
            np.concatenate([p.excess for p in parts]),
        )


@dataclass(frozen=True, eq=False)
class FragmentRecords:
    """The false clusters of two paths or more (module docstring) over one or more runs.

    Attributes
    ----------
    size : (F,) their sizes |Z|.
    first_toa : (F,) their first paths' TOA τ^0 [m].
    excess : (E,) the excess delays τ^l − τ^0 of every later path [m], E = Σ (|Z| − 1).
    """

    size: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    first_toa: Array = field(default_factory=lambda: np.zeros(0))
    excess: Array = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def of(cls, clusters: Sequence[np.ndarray]) -> FragmentRecords:
        """The records of clusters (L_i, 5), each sorted by TOA with L_i ≥ 2."""
        return cls(
            np.array([len(z) for z in clusters], dtype=np.int64),
            np.array([z[0, 0] for z in clusters], dtype=float),
            np.concatenate([z[1:, 0] - z[0, 0] for z in clusters]) if clusters else np.zeros(0),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "size": self.size.tolist(),
            "first_toa": self.first_toa.tolist(),
            "excess": self.excess.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FragmentRecords:
        return cls(
            np.asarray(data["size"], dtype=np.int64),
            np.asarray(data["first_toa"], dtype=float),
            np.asarray(data["excess"], dtype=float),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[FragmentRecords]) -> FragmentRecords:
        if not parts:
            return cls()
        return cls(
            np.concatenate([p.size for p in parts]),
            np.concatenate([p.first_toa for p in parts]),
            np.concatenate([p.excess for p in parts]),
        )


@dataclass(frozen=True, eq=False)
class RunRecords:
    """One run's records: per type, the counts of steps, clutter clusters and splits, and the
    fragments."""

    types: Mapping[str, TypeRecords]
    steps: int
    clutter: int
    splits: int
    fragments: FragmentRecords = field(default_factory=FragmentRecords)

    def to_dict(self) -> dict[str, Any]:
        return {
            "types": {t: r.to_dict() for t, r in self.types.items()},
            "steps": self.steps,
            "clutter": self.clutter,
            "splits": self.splits,
            "fragments": self.fragments.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunRecords:
        types = {t: TypeRecords.from_dict(data["types"][t]) for t in TYPES if t in data["types"]}
        fragments = FragmentRecords.from_dict(data["fragments"])
        return cls(types, int(data["steps"]), int(data["clutter"]), int(data["splits"]), fragments)

    @classmethod
    def concatenate(cls, runs: Sequence[RunRecords]) -> RunRecords:
        """The records of several runs as one sample."""
        types = {t: TypeRecords.concatenate([r.types[t] for r in runs if t in r.types]) for t in TYPES}
        return cls(
            types,
            sum(r.steps for r in runs),
            sum(r.clutter for r in runs),
            sum(r.splits for r in runs),
            FragmentRecords.concatenate([r.fragments for r in runs]),
        )


def visible_sources(scenario: Scenario, k: int, state: Array) -> list[tuple[str, str, Array]]:
    """(label, type, position) of every source visible at step k from ``state``."""
    sensor = scenario.sensor
    out = []
    if sensor.los_visible(k):
        out.append(("BS", "BS", np.asarray(scenario.bs, dtype=float)))
    for j, (kind, x) in enumerate(scenario.landmarks()):
        if scenario.landmark_visible(kind, x, state[0:3]):
            out.append((f"{kind}:{j}", kind, np.asarray(x, dtype=float)))
    return out


def record_cluster(clusters: Sequence[np.ndarray]) -> int:
    """Which of a source's unmerged clusters (each (L_i, 5), sorted by TOA) is its record: the
    largest, ties to the earliest first path (module docstring)."""
    return min(range(len(clusters)), key=lambda i: (-len(clusters[i]), float(clusters[i][0, 0])))


def step_records(
    scenario: Scenario, step: Step, state: Array, pure: Sequence[bool] | None = None
) -> tuple[dict[str, list[Any]], int, int, list[np.ndarray]]:
    """The records of one labelled step at the true state (7,) (module docstring); ``pure`` says
    per cluster whether it is one source's (default: all are).

    Returns
    -------
    per type: lists of (size, r, d̂ array, the BS's excess delays) of its detected sources'
    clusters, and the keys
    ``"visible:TYPE"``, ``"detected:TYPE"``, ``"merged:TYPE"`` and ``"fragments:TYPE"`` counted; the number of
    clutter clusters; of splits; the fragments' paths.
    """
    pure = [True] * len(step.clusters) if pure is None else list(pure)
    if len(pure) != len(step.clusters):
        raise ValueError(f"step {step.k}: {len(pure)} purity flags for {len(step.clusters)} clusters")
    by_label: dict[str, list[tuple[np.ndarray, bool]]] = {}
    clutter = 0
    false: list[np.ndarray] = []
    for cluster, one_source in zip(step.clusters, pure, strict=True):
        if cluster.source is None:
            raise ValueError(f"step {step.k}: a cluster without a source label cannot be calibrated on")
        if cluster.source == "clutter":
            clutter += 1
            false.append(cluster.paths)
        else:
            by_label.setdefault(cluster.source, []).append((cluster.paths, one_source))
    out: dict[str, list[Any]] = {}
    splits = 0
    visible = visible_sources(scenario, step.k, state)
    for label, kind, x in visible:
        out.setdefault(f"visible:{kind}", []).append(1)
        found = by_label.pop(label, [])
        if not found:
            continue
        out.setdefault(f"detected:{kind}", []).append(1)
        clusters = [z for z, one_source in found if one_source]
        out.setdefault(f"merged:{kind}", []).extend([1] * (len(found) - len(clusters)))
        if not clusters:
            continue
        splits += len(clusters) - 1
        chosen = record_cluster(clusters)
        false.extend(c for i, c in enumerate(clusters) if i != chosen)
        out.setdefault(f"fragments:{kind}", []).extend(
            1 for i, c in enumerate(clusters) if i != chosen and len(c) >= 2
        )
        z = clusters[chosen]
        h, _, _ = channel(kind, x, state, scenario.bs)
        d, e = np.zeros(0), np.zeros(0)
        if kind in _SURFACES and len(z) > 1:
            d = diffuse_distance(z[1:], np.broadcast_to(state, (len(z) - 1, 7)), x, scenario.bs)[0]
        elif kind == "BS":
            e = z[1:, 0] - z[0, 0]
        out.setdefault(kind, []).append((len(z), wrap_channel(z[0] - h), d, e))
    if by_label:
        label = next(iter(by_label))
        raise ValueError(f"step {step.k}: a cluster labelled {label!r}, a source that is not visible then")
    return out, clutter, splits, [z for z in false if len(z) >= 2]


def run_records(
    scenario: Scenario, steps: Iterable[tuple[Step, Array] | tuple[Step, Array, Sequence[bool]]]
) -> RunRecords:
    """The records of one run: its labelled steps, each with its true state (7,) and optionally
    its clusters' purity flags (:func:`step_records`)."""
    parts: dict[str, list[Any]] = {}
    n_steps = clutter = splits = 0
    fragments: list[np.ndarray] = []
    for item in steps:
        step, state = item[0], item[1]
        pure = item[2] if len(item) > 2 else None
        records, c, s, f = step_records(scenario, step, np.asarray(state, dtype=float), pure)
        for key, items in records.items():
            parts.setdefault(key, []).extend(items)
        n_steps += 1
        clutter += c
        splits += s
        fragments.extend(f)
    types = {}
    for kind in TYPES:
        items = parts.get(kind, [])
        types[kind] = TypeRecords(
            np.array([n for n, *_ in items], dtype=np.int64),
            np.array([r for _, r, *_ in items], dtype=float).reshape(-1, 5),
            np.concatenate([d for _, _, d, _ in items]) if items else np.zeros(0),
            len(parts.get(f"visible:{kind}", [])),
            len(parts.get(f"detected:{kind}", [])),
            len(parts.get(f"merged:{kind}", [])),
            len(parts.get(f"fragments:{kind}", [])),
            np.concatenate([e for *_, e in items]) if items else np.zeros(0),
        )
    return RunRecords(types, n_steps, clutter, splits, FragmentRecords.of(fragments))
