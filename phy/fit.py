"""Fitting a likelihood row to records of labelled clusters, with intervals by a bootstrap over
runs (docs/calibration.md §Fits; paper §V-B; ``../shared/PHY.md`` §3.1-3.2).

Per type m, from the records of :mod:`slam5g.phy.statistics`:

- **cluster size**: ``min_paths`` = the smallest n whose empirical frequency is at least
  ``floor`` (1 %); x = n − min_paths over the clusters with n ≥ min_paths is Geo(p),
  P(x) = p (1 − p)^x, with the maximum-likelihood p̂ = 1 / (1 + x̄), standard error
  p̂ √((1 − p̂) / N), and a χ² goodness of fit over the bins 0, 1, …, ≥ b (bins merged from the
  tail until every expected count is at least 5; dof = bins − 2);
- **first path**: bias = mean r and std = std(r, ddof = 1) per component of r = z⁰ − h, with the
  robust pair (median, 1.4826 MAD) and the full 5 × 5 covariance (Table I is diagonal, so a
  correlation is a finding); standard errors s / √N and s / √(2 (N − 1));
- **diffuse distance**: mean and std of d̂ (and the robust pair) with skewness and the
  Kolmogorov–Smirnov distance to the fitted Gaussian (a Lilliefors situation: the parameters
  come from the same sample, so the distance is a description, not a test at the textbook
  level);
- **detection**: p_D = detected / visible source-steps.

The fragments (false clusters of two paths or more, docs/likelihood.md §Fragments), from F of
them over K steps: the rate λ̂_f = F / K (standard error √F / K); |Z| − 2 ~ Geo(p) with the
maximum-likelihood p̂ = 1 / (1 + x̄) and the χ² above; the excess delays' exponential mean
μ̂_e = their mean (the maximum-likelihood estimate) with the Kolmogorov–Smirnov distance to it;
the first path's TOA box [min − w/(F − 1), max + w/(F − 1)], w = max − min, the unbiased
estimate of a uniform law's ends (± μ̂_e around the one TOA when F = 1 or w = 0).

Consecutive steps of a run are correlated, so intervals come from a bootstrap that resamples
whole runs (seeds) with replacement: the percentile interval of each quantity over the
resamples.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.stats
from numpy.typing import NDArray

from slam5g.model.likelihood import FRAGMENT_MIN_PATHS, FragmentModel, TypeLikelihood
from slam5g.model.limits import MIN_DIFFUSE_STD
from slam5g.phy.statistics import FragmentRecords, RunRecords, TypeRecords

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SizeFit:
    """The cluster-size fit (module docstring).

    Attributes
    ----------
    count : clusters.
    min_paths, geometric_p, se : the fit and the standard error of p̂.
    below : the fraction of clusters with fewer than ``min_paths`` paths (impossible under the fit).
    multipath : the fraction of clusters with more than one path.
    mean, maximum : the mean and the largest cluster size.
    chi2, dof, p_value : the goodness of fit (dof 0: nothing to test, p_value NaN).
    """

    count: int
    min_paths: int
    geometric_p: float
    se: float
    below: float
    multipath: float
    mean: float
    maximum: int
    chi2: float
    dof: int
    p_value: float


def fit_size(size: NDArray[np.int64], floor: float = 0.01) -> SizeFit:
    """The cluster-size fit of sizes ``size`` (C,) ≥ 1 (module docstring)."""
    size = np.asarray(size, dtype=np.int64)
    if size.size == 0:
        raise ValueError("fit_size: no clusters")
    values, counts = np.unique(size, return_counts=True)
    min_paths = int(values[np.argmax(counts / size.size >= floor)])
    x = size[size >= min_paths] - min_paths
    n = x.size
    p = 1.0 / (1.0 + float(x.mean()))
    se = p * math.sqrt((1.0 - p) / n)
    chi2, dof, p_value = _geometric_chi2(x, p)
    return SizeFit(
        count=int(size.size),
        min_paths=min_paths,
        geometric_p=p,
        se=se,
        below=float(np.mean(size < min_paths)),
        multipath=float(np.mean(size > 1)),
        mean=float(size.mean()),
        maximum=int(size.max()),
        chi2=chi2,
        dof=dof,
        p_value=p_value,
    )


def _geometric_chi2(x: NDArray[np.int64], p: float) -> tuple[float, int, float]:
    """Pearson's χ² of counts of x against Geo(p) on bins 0, 1, …, ≥ b, merged from the tail until
    every expected count is at least 5; dof = bins − 2 (one fitted parameter)."""
    n = x.size
    if p >= 1.0:
        return 0.0, 0, math.nan
    top = int(x.max()) + 1
    expected = n * p * (1.0 - p) ** np.arange(top)
    expected = np.append(expected, n - expected.sum())  # the tail ≥ top
    observed = np.append(np.bincount(x, minlength=top).astype(float), 0.0)
    while len(expected) > 1 and expected[-1] < 5.0:  # merge the last bin into the one before
        expected[-2] += expected[-1]
        observed[-2] += observed[-1]
        expected, observed = expected[:-1], observed[:-1]
    dof = len(expected) - 2
    if dof < 1:
        return 0.0, 0, math.nan
    chi2 = float(np.sum((observed - expected) ** 2 / expected))
    return chi2, dof, float(scipy.stats.chi2.sf(chi2, dof))


@dataclass(frozen=True)
class FirstPathFit:
    """The first-path fit over r = wrap_channel(z⁰ − h) [m, rad] (module docstring); (5,) each."""

    count: int
    bias: Array
    std: Array
    bias_se: Array
    std_se: Array
    median: Array
    robust_std: Array
    covariance: Array


def standard_errors(std: Array | float, n: int) -> tuple[Array | float, Array | float]:
    """The standard errors of a sample mean and of a sample std (ddof 1) of n Gaussian draws:
    s / √n and s / √(2 (n − 1))."""
    return std / math.sqrt(n), std / math.sqrt(2.0 * (n - 1))


def fit_first_path(r: Array) -> FirstPathFit:
    """The first-path fit of residuals ``r`` (C, 5), C ≥ 2."""
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != 5 or len(r) < 2:
        raise ValueError(f"fit_first_path: residuals of shape {r.shape}, expected (C >= 2, 5)")
    std = r.std(axis=0, ddof=1)
    median = np.median(r, axis=0)
    bias_se, std_se = standard_errors(std, len(r))
    return FirstPathFit(
        count=len(r),
        bias=r.mean(axis=0),
        std=std,
        bias_se=bias_se,
        std_se=std_se,
        median=median,
        robust_std=1.4826 * np.median(np.abs(r - median), axis=0),
        covariance=np.cov(r, rowvar=False),
    )


@dataclass(frozen=True)
class DiffuseFit:
    """The diffuse-distance fit over d̂ [m] (module docstring)."""

    count: int
    mean: float
    std: float
    mean_se: float
    std_se: float
    median: float
    robust_std: float
    skewness: float
    ks: float


def fit_diffuse(d: Array) -> DiffuseFit:
    """The Gaussian fit of diffuse distances ``d`` (D,), D ≥ 2."""
    d = np.asarray(d, dtype=float)
    if d.ndim != 1 or len(d) < 2:
        raise ValueError(f"fit_diffuse: {d.size} diffuse distances, expected at least 2")
    mean, std = float(d.mean()), float(d.std(ddof=1))
    ks = float(scipy.stats.kstest(d, "norm", args=(mean, std)).statistic) if std > 0 else 1.0
    mean_se, std_se = standard_errors(std, len(d))
    median = float(np.median(d))
    return DiffuseFit(
        count=len(d),
        mean=mean,
        std=std,
        mean_se=float(mean_se),
        std_se=float(std_se),
        median=median,
        robust_std=float(1.4826 * np.median(np.abs(d - median))),
        skewness=float(scipy.stats.skew(d)) if std > 0 else 0.0,
        ks=ks,
    )


@dataclass(frozen=True)
class ExcessFit:
    """The BS's later paths (docs/likelihood.md §A BS cluster of several paths): their count,
    the mean excess delay τ^l − τ^0 (the exponential's maximum-likelihood μ̂_e) and its median
    (μ ln 2 for an exponential: the robust estimate is median / ln 2) [m], and the
    Kolmogorov–Smirnov distance to Exp(μ̂_e)."""

    count: int
    mean: float
    median: float
    ks: float


def fit_excess(excess: Array) -> ExcessFit:
    """The exponential fit of excess delays ``excess`` (E,) [m], E ≥ 2."""
    mean = max(float(np.mean(excess)), MIN_DIFFUSE_STD)
    median = max(float(np.median(excess)), MIN_DIFFUSE_STD)
    ks = float(scipy.stats.kstest(excess, scipy.stats.expon(scale=mean).cdf).statistic)
    return ExcessFit(len(excess), mean, median, ks)


#: The location and scale estimates a row's Gaussians can take (:meth:`TypeFit.row`).
ESTIMATES = ("moments", "robust")


@dataclass(frozen=True)
class TypeFit:
    """Every fit of one type, and the row they make; ``visible`` source-steps and ``merged``
    clusters (left out of the fits) beside them."""

    size: SizeFit
    first: FirstPathFit
    diffuse: DiffuseFit | None
    detection: float
    visible: int
    merged: int = 0
    excess: ExcessFit | None = None

    def row(self, one_path: bool = False, estimate: str = "moments") -> TypeLikelihood:
        """The likelihood row.  A one-path type (min_paths = 1, p̂ = 1) carries no d̂ fields;
        ``one_path`` makes the row one-path whatever the sizes were (point scatterers, whose
        clusters the model defines as single paths; the fraction that were not is
        ``size.multipath``).  The BS's row has several paths where its clusters had them: the LOS
        first (min_paths 1, p̂ = 1 / mean |Z|), the later paths' excess delays Exp(μ̂_e)
        (docs/likelihood.md §A BS cluster of several paths).  A type with fewer than two d̂ (no
        diffuse fit, :func:`fit_type`) also gets a one-path row.  ``estimate`` says which
        location and scale the Gaussians get: ``moments`` (mean and std, the paper's) or
        ``robust`` (median and 1.4826 MAD: the core of a heavy-tailed sample,
        docs/calibration.md §Fits)."""
        if estimate not in ESTIMATES:
            raise ValueError(f"TypeFit.row: estimate {estimate!r}, expected one of {', '.join(ESTIMATES)}")
        robust = estimate == "robust"
        bias = tuple(float(x) for x in (self.first.median if robust else self.first.bias))
        std = tuple(float(x) for x in (self.first.robust_std if robust else self.first.std))
        multipath = not one_path and (self.size.min_paths > 1 or self.size.geometric_p < 1.0)
        if multipath and self.excess is not None and self.diffuse is None:
            # the BS: its cluster is the LOS, min_paths 1, |Z| - 1 ~ Geo(p), p̂ = 1 / mean |Z|
            mean = self.excess.median / math.log(2.0) if robust else self.excess.mean
            return TypeLikelihood(1, 1.0 / self.size.mean, bias, std, excess_delay_mean=mean)
        if multipath and self.diffuse is None:
            if self.size.min_paths > 1:
                raise ValueError("TypeFit: a type with diffuse paths needs a diffuse fit")
            multipath = False  # one two-path cluster among one-path ones: one d̂, no Gaussian (fit_type)
        diffuse = self.diffuse if multipath else None
        return TypeLikelihood(
            min_paths=self.size.min_paths if multipath else 1,
            geometric_p=self.size.geometric_p if multipath else 1.0,
            first_path_bias=bias,
            first_path_std=std,
            diffuse_mean=None if diffuse is None else (diffuse.median if robust else diffuse.mean),
            diffuse_std=None if diffuse is None else (diffuse.robust_std if robust else diffuse.std),
        )


def fit_type(records: TypeRecords, floor: float = 0.01) -> TypeFit:
    """All fits of one type's records.  The d̂ Gaussian needs at least two d̂; with fewer there
    is no diffuse fit (``diffuse`` None) and :meth:`TypeFit.row` makes the row one-path.  The BS
    and point scatterers record no d̂ (their rows are one-path).  A surface has fewer than two
    only when one of its C ≥ 2 clusters has two paths and every other one has one (min_paths = 1
    then, and p̂ = C / (C + 1)): a one-path type (SM) with one stray two-path cluster, which its
    size fit and ``size.multipath`` still report."""
    size = fit_size(records.size, floor)
    first = fit_first_path(records.first)
    diffuse = fit_diffuse(records.diffuse) if len(records.diffuse) >= 2 else None
    excess = fit_excess(records.excess) if len(records.excess) >= 2 else None
    detection = records.detected / records.visible if records.visible else math.nan
    return TypeFit(size, first, diffuse, detection, records.visible, records.merged, excess)


def type_quantities(fit: TypeFit, estimate: str = "moments") -> dict[str, float]:
    """The quantities of a type fit that get intervals, flattened to scalars by name (the row's
    fields as :meth:`TypeFit.row` makes them with ``estimate``)."""
    out = {
        "min_paths": float(fit.size.min_paths),
        "geometric_p": fit.size.geometric_p,
        "detection": fit.detection,
    }
    names = ("toa", "aoa_az", "aoa_el", "aod_az", "aod_el")
    robust = estimate == "robust"
    for i, name in enumerate(names):
        out[f"first_path_bias.{name}"] = float((fit.first.median if robust else fit.first.bias)[i])
        out[f"first_path_std.{name}"] = float((fit.first.robust_std if robust else fit.first.std)[i])
    if fit.diffuse is not None:
        out["diffuse_mean"] = fit.diffuse.median if robust else fit.diffuse.mean
        out["diffuse_std"] = fit.diffuse.robust_std if robust else fit.diffuse.std
    if fit.excess is not None and fit.diffuse is None:  # the BS of several paths (TypeFit.row)
        out["min_paths"], out["geometric_p"] = 1.0, 1.0 / fit.size.mean
        out["excess_delay_mean"] = fit.excess.median / math.log(2.0) if robust else fit.excess.mean
    return out


@dataclass(frozen=True)
class FragmentFit:
    """The fragments' fit (module docstring).

    Attributes
    ----------
    count : fragments F; steps : K.
    rate, rate_se : λ̂_f = F / K and √F / K.
    geometric_p, chi2, dof, p_value : p̂ of |Z| − 2 ~ Geo(p) and its goodness of fit.
    mean_size, maximum : the mean and the largest fragment size.
    excess_delay_mean, ks : μ̂_e [m] and the KS distance of the excess delays to Exp(μ̂_e).
    toa_range : the first path's box [m] (None without fragments).
    landmark_rate : ((type, λ̂_m), ...): per surface type with diffuse paths, its sources'
        fragments over their visible source-steps (docs/likelihood.md §Fragments of a landmark).
    """

    count: int
    steps: int
    rate: float
    rate_se: float
    geometric_p: float
    chi2: float
    dof: int
    p_value: float
    mean_size: float
    maximum: int
    excess_delay_mean: float
    ks: float
    toa_range: tuple[float, float] | None
    landmark_rate: tuple[tuple[str, float], ...] = ()

    @property
    def model(self) -> FragmentModel:
        """The ``[likelihood.fragments]`` row of the fit (none without fragments)."""
        if self.count == 0:
            return FragmentModel()
        rates = tuple((kind, rate) for kind, rate in self.landmark_rate if rate > 0)
        return FragmentModel(self.rate, self.geometric_p, self.excess_delay_mean, self.toa_range, rates)


def fit_fragments(
    records: FragmentRecords, steps: int, sources: Mapping[str, TypeRecords] | None = None
) -> FragmentFit:
    """The fragments' fit of ``records`` over ``steps`` steps (module docstring), with the
    fragments of a landmark of each type of ``sources`` (the surface types with diffuse paths):
    λ̂_m = its fragments / its visible source-steps."""
    if steps < 1:
        raise ValueError(f"fit_fragments: {steps} steps, expected at least 1")
    count = len(records.size)
    landmark_rate = tuple(
        (kind, r.fragments / r.visible) for kind, r in sorted((sources or {}).items()) if r.visible > 0
    )
    if count == 0:
        nan = math.nan
        return FragmentFit(0, steps, 0.0, 0.0, 1.0, 0.0, 0, nan, nan, 0, nan, nan, None, landmark_rate)
    x = records.size - FRAGMENT_MIN_PATHS
    p = 1.0 / (1.0 + float(x.mean()))
    chi2, dof, p_value = _geometric_chi2(x, p)
    mean = max(float(records.excess.mean()), MIN_DIFFUSE_STD)
    ks = float(scipy.stats.kstest(records.excess, scipy.stats.expon(scale=mean).cdf).statistic)
    low, high = float(records.first_toa.min()), float(records.first_toa.max())
    margin = (high - low) / (count - 1) if count > 1 and high > low else mean
    return FragmentFit(
        count=count,
        steps=steps,
        rate=count / steps,
        rate_se=math.sqrt(count) / steps,
        geometric_p=p,
        chi2=chi2,
        dof=dof,
        p_value=p_value,
        mean_size=float(records.size.mean()),
        maximum=int(records.size.max()),
        excess_delay_mean=mean,
        ks=ks,
        toa_range=(low - margin, high + margin),
        landmark_rate=landmark_rate,
    )


def fragment_quantities(fit: FragmentFit) -> dict[str, float]:
    """The fragment fit's quantities that get intervals (the rate always; the laws where there
    are fragments)."""
    out = {"rate": fit.rate, **{f"landmark_rate.{kind}": rate for kind, rate in fit.landmark_rate}}
    if fit.count:
        out["geometric_p"] = fit.geometric_p
        out["excess_delay_mean"] = fit.excess_delay_mean
    return out


def bootstrap_intervals(
    runs: Sequence[RunRecords],
    quantities: Callable[[RunRecords], dict[str, float]],
    resamples: int,
    rng: np.random.Generator,
    level: float = 0.95,
) -> dict[str, tuple[float, float]]:
    """Percentile intervals of ``quantities`` over ``resamples`` resamples of whole runs, drawn
    with replacement (module docstring).  A resample on which a quantity cannot be fitted (too
    few records of a type) is left out of that quantity's interval; a quantity fitted on fewer
    than half of the resamples gets (NaN, NaN)."""
    if len(runs) < 2:
        raise ValueError(f"bootstrap_intervals: {len(runs)} runs, expected at least 2 to resample")
    draws: dict[str, list[float]] = {}
    for _ in range(resamples):
        pick = rng.integers(0, len(runs), len(runs))
        try:
            values = quantities(RunRecords.concatenate([runs[i] for i in pick]))
        except ValueError:
            continue
        for key, value in values.items():
            draws.setdefault(key, []).append(value)
    tail = 50.0 * (1.0 - level)
    out = {}
    for key, values in draws.items():
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        if len(v) < resamples / 2:
            out[key] = (math.nan, math.nan)
        else:
            lo, hi = np.percentile(v, [tail, 100.0 - tail])
            out[key] = (float(lo), float(hi))
    return out


def as_plain(value: Any) -> Any:
    """A fit (dataclass, arrays, NaN) as JSON-ready data: arrays to lists, NaN to None."""
    if hasattr(value, "__dataclass_fields__"):
        return {k: as_plain(getattr(value, k)) for k in value.__dataclass_fields__}
    if isinstance(value, np.ndarray):
        return as_plain(value.tolist())
    if isinstance(value, dict):
        return {k: as_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [as_plain(v) for v in value]
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value
