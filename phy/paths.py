"""Path sets: the propagation paths of one step as a struct of arrays (docs/phy.md §Paths).

Every path source (the geometric rough-surface model here, a ray tracer later) produces a
:class:`PathSet`; the signal model (:mod:`slam5g.phy.signal`) and the labelling of estimated
clusters are its only consumers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Index = NDArray[np.int64]

#: Path kinds.
LOS, SPECULAR, DIFFUSE, SCATTERED, MULTI = 0, 1, 2, 3, 4
KIND_NAMES = ("LOS", "specular", "diffuse", "scattered", "multi-bounce")
#: ``source`` of the LOS path (the BS); other paths carry the index of their landmark in
#: :meth:`slam5g.model.scenario.Scenario.landmarks` order.
BS_SOURCE = -1


@dataclass(frozen=True, eq=False)
class PathSet:
    """L propagation paths.

    Attributes
    ----------
    gain : (L,) complex baseband gain g_l (amplitude [1], carrier and random phase included).
    toa : (L,) time of arrival as a delay [m], clock bias included (not wrapped).
    aoa_az, aoa_el : (L,) angle of arrival in the vehicle frame [rad].
    aod_az, aod_el : (L,) angle of departure in the world frame [rad].
    source : (L,) the BS (-1) or the landmark's index in the scenario's landmark order.
    kind : (L,) LOS, SPECULAR, DIFFUSE, SCATTERED (a point scatterer's path) or MULTI (two bounces
        or more, from a ray tracer).
    point : (L, 3) the true interaction point [m] (the BS for the LOS path).
    """

    gain: NDArray[np.complex128]
    toa: Array
    aoa_az: Array
    aoa_el: Array
    aod_az: Array
    aod_el: Array
    source: Index
    kind: Index
    point: Array

    def __post_init__(self) -> None:
        n = len(self.toa)
        for name in ("gain", "aoa_az", "aoa_el", "aod_az", "aod_el", "source", "kind"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(
                    f"PathSet: {name} has shape {np.shape(getattr(self, name))}, expected ({n},)"
                )
        if np.shape(self.point) != (n, 3):
            raise ValueError(f"PathSet: point has shape {np.shape(self.point)}, expected ({n}, 3)")

    def __len__(self) -> int:
        return len(self.toa)

    @property
    def z(self) -> Array:
        """(L, 5) channel parameters [τ, θ_az, θ_el, φ_az, φ_el] (docs/conventions.md §Measurement)."""
        return np.column_stack([self.toa, self.aoa_az, self.aoa_el, self.aod_az, self.aod_el])

    @property
    def power(self) -> Array:
        """(L,) |g_l|²."""
        return np.abs(self.gain) ** 2

    def select(self, mask: NDArray[np.bool_] | Index) -> PathSet:
        """The paths of a boolean mask or an index array."""
        return PathSet(*(getattr(self, f)[mask] for f in _FIELDS))

    @classmethod
    def from_z(
        cls, gain: NDArray[np.complex128], z: Array, source: Index, kind: Index, point: Array
    ) -> PathSet:
        """Paths from their (L, 5) channel parameters."""
        z = np.asarray(z, dtype=float).reshape(-1, 5)
        return cls(
            np.asarray(gain, dtype=complex),
            z[:, 0].copy(),
            z[:, 1].copy(),
            z[:, 2].copy(),
            z[:, 3].copy(),
            z[:, 4].copy(),
            np.asarray(source, dtype=np.int64),
            np.asarray(kind, dtype=np.int64),
            np.asarray(point, dtype=float).reshape(-1, 3),
        )

    @classmethod
    def concatenate(cls, sets: list[PathSet]) -> PathSet:
        if not sets:
            return cls.empty()
        return cls(*(np.concatenate([getattr(s, f) for s in sets]) for f in _FIELDS))

    @classmethod
    def empty(cls) -> PathSet:
        e = np.empty(0)
        i = np.empty(0, np.int64)
        return cls(np.empty(0, complex), e, e, e, e, e, i, i, np.empty((0, 3)))


_FIELDS = ("gain", "toa", "aoa_az", "aoa_el", "aod_az", "aod_el", "source", "kind", "point")
