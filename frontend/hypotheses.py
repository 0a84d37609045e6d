"""A global hypothesis as plain data: what the smoother needs from the front end
(docs/smoother.md §Which hypothesis).

A :class:`Hypothesis` holds a vehicle trajectory (initial values), the landmarks with their types,
means and association histories, and the BS detections.  It is read from the filter's
(particle, global hypothesis) pairs here, or built from the measurements' ``source`` labels
by the pipeline (:func:`slam5g.backend.hypothesis.from_truth`: ``--associations truth`` and the
Cramér–Rao bound); it pickles, so graphs can be built from it in worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from slam5g.frontend.logsum import logsumexp
from slam5g.model.fields import UsageError

if TYPE_CHECKING:
    from slam5g.frontend.bernoulli import HistoryCache
    from slam5g.frontend.particles import ParticleSlam

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Track:
    """A landmark of a hypothesis: type, mean (initial value) [m], existence and its detections
    ((step, cluster index) oldest first).  ``label`` identifies it across steps (the filter's
    birth node, or the truth label)."""

    label: str
    type: str
    mean: Array
    existence: float
    history: tuple[tuple[int, int], ...]


@dataclass(frozen=True, eq=False)
class Hypothesis:
    """A data-association hypothesis over steps 1..K with initial values.

    Attributes
    ----------
    log_weight : log posterior weight (particle x global hypothesis) in the filter.
    trajectory : (K, 7) vehicle states (the particle's ancestral trajectory).
    tracks : the landmarks.
    bs : (step, cluster index) of every LOS path.
    copies : how many of the filter's pairs carry these associations (:func:`select`).
    log_mass : log of their summed posterior weight (``log_weight`` is the heaviest one's).
    """

    log_weight: float
    trajectory: Array
    tracks: tuple[Track, ...]
    bs: tuple[tuple[int, int], ...]
    copies: int = 1
    log_mass: float | None = None

    def structure(self, up_to: int | None = None) -> frozenset:
        """The associations (label, type, step, cluster) up to step ``up_to``, for comparing
        hypotheses of consecutive steps."""
        return structure(self.tracks, self.bs, up_to)


def structure(
    tracks: tuple[Track, ...], bs: tuple[tuple[int, int], ...], up_to: int | None = None
) -> frozenset:
    """The associations (label, type, step, cluster) of tracks and BS detections up to ``up_to``:
    equal structures give the same factor graph."""
    out = {("BS", "BS", k, j) for k, j in bs if up_to is None or k <= up_to}
    for t in tracks:
        out |= {(t.label, t.type, k, j) for k, j in t.history if up_to is None or k <= up_to}
    return frozenset(out)


def ranked_pairs(slam: ParticleSlam, every_particle: bool = False) -> list[tuple[float, int, int]]:
    """Every (log posterior weight, particle, global hypothesis), heaviest first; with
    ``every_particle`` only each particle's best global hypothesis."""
    out = []
    for n, hyp in enumerate(slam.map.hypotheses):
        rows = [hyp.best] if every_particle else range(len(hyp.log_weight))
        for h in rows:
            out.append((float(slam.log_weights[n] + hyp.log_weight[h]), n, int(h)))
    return sorted(out, key=lambda x: -x[0])


@dataclass(frozen=True)
class Selection:
    """Which (particle, global hypothesis) pairs the smoother refines (docs/smoother.md §Which hypothesis).

    ``top`` heaviest pairs (``None``: all of them), each particle's best only when
    ``every_particle``.  Pairs whose associations and types are the same (:meth:`Hypothesis.
    structure`) define the same factor graph — after resampling, copies of a particle carry the
    same map — so only the heaviest of them is kept: the result is the ``top`` heaviest
    *distinct* hypotheses.  The default is the single best pair.
    """

    top: int | None = 1
    every_particle: bool = False

    def __post_init__(self) -> None:
        if self.top is not None and self.top < 1:
            raise ValueError(f"Selection: top {self.top}, expected a positive number or None (all)")

    @classmethod
    def parse(cls, text: str) -> Selection:
        """``K`` (the K heaviest distinct pairs) or ``particles`` (every particle's best pair)."""
        if text == "particles":
            return cls(None, True)
        if text.isascii() and text.isdigit() and int(text) > 0:
            return cls(int(text))
        raise UsageError(f"--hypotheses: found {text!r}, expected a positive integer or 'particles'")

    def __str__(self) -> str:
        """The ``--hypotheses`` text of the selection (what :meth:`parse` reads back), or a
        description of a selection that the flag cannot express."""
        if self.every_particle:
            return "particles" if self.top is None else f"the {self.top} heaviest particles' best pairs"
        return "every pair" if self.top is None else str(self.top)


#: The default selection: the single heaviest pair.
BEST = Selection()


def select(slam: ParticleSlam, selection: Selection = BEST) -> list[Hypothesis]:
    """The selected pairs as hypotheses, heaviest first (read them after
    :meth:`ParticleSlam.step` and before the next one, like :func:`best_pair`).

    Every candidate pair is scanned: pairs with the same associations are one hypothesis,
    represented by its heaviest pair (its trajectory and means), with ``copies`` and ``log_mass``
    counting them all.  The ranking is by the heaviest pair's weight (docs/smoother.md §Which hypothesis).
    """
    groups: dict[tuple, tuple[Hypothesis, int, list[float]]] = {}
    # every node a pair can ask for, walked together (resampled copies share their nodes)
    histories = slam.map.log.cache(
        np.concatenate([slam.map.bernoullis.history] + [h.bs_history for h in slam.map.hypotheses])
    )
    for w, n, h in ranked_pairs(slam, selection.every_particle):
        tracks, bs = _map_of(slam, n, h, histories)
        key = _group_key(tracks, bs)
        if key in groups:
            groups[key][2].append(w)
        else:  # the heaviest pair of its group: its trajectory is only built here
            groups[key] = (Hypothesis(w, _trajectory(slam, n), tracks, bs), n, [w])
    chosen = list(groups.values())[: selection.top]  # dicts keep the heaviest-first order
    return [replace(hyp, copies=len(ws), log_mass=float(logsumexp(ws))) for hyp, _, ws in chosen]


def _group_key(tracks: tuple[Track, ...], bs: tuple[tuple[int, int], ...]) -> tuple:
    """A key equal for two pairs exactly when their :func:`structure` is: each track is its type
    and history (its label is its first detection, and no two tracks of a hypothesis start at
    one cluster), and the BS its detections; cheaper to build than the set of associations."""
    return frozenset((t.type, t.history) for t in tracks), bs


def _map_of(
    slam: ParticleSlam,
    particle: int,
    hypothesis: int,
    histories: HistoryCache | None = None,
) -> tuple[tuple[Track, ...], tuple[tuple[int, int], ...]]:
    """The tracks (Bernoullis with existence >= ``estimate_existence``) and BS detections of a
    (particle, global hypothesis) pair; ``histories`` caches the association history of each
    node of the log across calls of one step."""
    pmbm = slam.map
    b = pmbm.bernoullis
    tracks = []
    for row in pmbm.hypotheses[particle].table[hypothesis]:
        if row < 0 or b.existence[row] < pmbm.params.estimate_existence:
            continue
        t = int(np.argmax(b.type_weights[row]))
        history = pmbm.log.history(int(b.history[row]), histories)
        tracks.append(
            Track(
                f"{history[0][0]}:{history[0][1]}",
                pmbm.params.types[t],
                b.mean[row, t].copy(),
                float(b.existence[row]),
                history,
            )
        )
    return tuple(tracks), pmbm.bs_detections(particle, hypothesis, histories)


def from_filter(slam: ParticleSlam, particle: int, hypothesis: int, log_weight: float) -> Hypothesis:
    """The hypothesis of one (particle, global hypothesis) pair: the particle's ancestral
    trajectory, and the Bernoullis of the global hypothesis that form its map (existence >=
    ``estimate_existence``)."""
    tracks, bs = _map_of(slam, particle, hypothesis)
    return Hypothesis(log_weight, _trajectory(slam, particle), tracks, bs)


def _trajectory(slam: ParticleSlam, particle: int) -> Array:
    """The (K, 7) ancestral trajectory of a particle."""
    return np.array([states[particle] for states in slam.paths])


def best_pair(slam: ParticleSlam) -> tuple[float, int, int]:
    """The heaviest (log posterior weight, particle, global hypothesis) of the last step, before
    its resampling (after which every particle weighs 1/N)."""
    # a particle has one hypothesis almost always: index it rather than pay a reduction each
    best = np.array([w[0] if len(w) == 1 else w.max() for w in (h.log_weight for h in slam.map.hypotheses)])
    best += slam.log_weights
    n = int(np.argmax(best))
    return float(best[n]), n, slam.map.hypotheses[n].best
