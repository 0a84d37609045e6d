"""slam5g: 5G mmWave SLAM exploiting diffuse multipath.

One import root: the repository's folders ``model/``, ``phy/``, ``frontend/``, ``factors/`` and
``backend/`` are installed as ``slam5g.model``, ``slam5g.phy``, ``slam5g.frontend``,
``slam5g.factors`` and ``slam5g.backend`` (docs/conventions.md §Layout and import root).
"""

from pathlib import Path


def _source_tree_path() -> list[str]:
    """The repository root, when this package is the source folder ``slam5g/`` of a checkout.

    A Python started in the repository root (pytest, a REPL, ``python -m``) imports this folder
    before any installed copy, and the folder lacks the mapped sub-packages: they are its
    siblings.  Searching the root too finds them there, the same files an editable install maps.
    An installed copy has its sub-packages inside it and searches nothing else.
    """
    here = Path(__file__).resolve().parent
    root = here.parent
    if (here / "model").is_dir() or not (root / "pyproject.toml").is_file():
        return []
    siblings = ("model", "phy", "frontend", "factors", "backend")
    return [str(root)] if all((root / s / "__init__.py").is_file() for s in siblings) else []


__path__ += _source_tree_path()

#: The working set, re-exported here: name -> the module that defines it.  Imported on first use
#: (PEP 562), so that ``slam5g check`` does not pay for GTSAM and matplotlib.
_API = {
    # scenarios and measurements
    "Scenario": "slam5g.model.scenario",
    "load_scenario": "slam5g.catalog",
    "read_scenario": "slam5g.model.scenario",
    "simulate": "slam5g.model.simulate",
    "seed_stream": "slam5g.model.simulate",
    "Measurements": "slam5g.model.measurements",
    "read_measurements": "slam5g.model.measurements",
    "write_measurements": "slam5g.model.measurements",
    # what the estimators assume
    "EstimatorConfig": "slam5g.model.estimator",
    "read_estimator": "slam5g.model.estimator",
    "PmbmParams": "slam5g.frontend.params",
    "ParticleParams": "slam5g.frontend.particles",
    "Selection": "slam5g.frontend.hypotheses",
    # the filter, stepped or run whole
    "StepClusters": "slam5g.frontend.sensor",
    "PmbmFilter": "slam5g.frontend.pmbm",
    "ParticleSlam": "slam5g.frontend.particles",
    "filter_slam": "slam5g.backend.filtering",
    "filter_known_vehicle": "slam5g.backend.filtering",
    # the smoother
    "GraphModel": "slam5g.backend.smoothing",
    "smooth": "slam5g.backend.smoothing",
    # results, truth, bounds and metrics
    "Estimate": "slam5g.backend.estimate",
    "with_truth": "slam5g.pipeline",
    "evaluate": "slam5g.metrics",
    "gospa": "slam5g.gospa",
    "read_result": "slam5g.results",
    "write_result": "slam5g.results",
}
__all__ = ["__version__", *_API]


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("slam5g")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "0+unknown"


def __getattr__(name: str) -> object:
    if name == "__version__":  # looked up on first use, so that importing slam5g costs nothing
        globals()[name] = _version()
        return globals()[name]
    if name not in _API:
        raise AttributeError(f"module 'slam5g' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
