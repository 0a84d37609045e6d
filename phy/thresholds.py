"""Tabulated detection thresholds: κ of the default radio and estimator, computed once and shipped
(docs/phy.md §Estimator, "Threshold calibration").

:func:`~slam5g.phy.estimator.detection_threshold` calibrates κ by Monte Carlo once per process
and configuration.  With κ for the kept columns (the default) that is one calibration per
distinct kept column count r_c, 5–10 s each on one BLAS thread; a paper-scenario run meets
about twenty counts, so every new process (a ``simulate --channel phy``, each sweep or
calibration worker) spent about two minutes on them.  ``thresholds.json`` beside this module
holds the values of the default configuration (``PhyConfig()``, ``EspritParams()``) for
r_c = 1 … 64 and for the noise-only observation, each computed exactly as the estimator would
(the same seed, draws and single BLAS thread), so a run gives the same κ, to the bit, with or
without the table; a configuration it does not hold is calibrated as before.  The file::

    {"format": "slam5g-thresholds/1",
     "entries": [{"subcarriers": 200, "columns": 4096, "window": 100, "compression": 1.0,
                  "false_alarm": 0.01, "trials": 4000, "seed": 20201207, "kept": 1,
                  "threshold": 24.63...}, ...]}

``kept`` is null for the noise-only observation's κ.  ``python -m slam5g.phy.thresholds --kept
1:65 --workers 2`` writes it anew (5 min 18 s on two cores); ``tests/phy/test_estimator.py``
recomputes two of its entries and compares them to the bit.
"""

from __future__ import annotations

import argparse
import json
from functools import lru_cache
from pathlib import Path
from typing import Any

from slam5g.model.documents import load_json, write_atomic

#: The shipped table.
TABLE = Path(__file__).with_name("thresholds.json")
FORMAT = "slam5g-thresholds/1"
#: The fields of a key, in the order of :func:`~slam5g.phy.estimator.detection_threshold`'s.
KEY_FIELDS = ("subcarriers", "columns", "window", "compression", "false_alarm", "trials", "seed", "kept")

Key = tuple[int, int, int, float, float, int, int, int | None]


@lru_cache(maxsize=1)
def shipped_thresholds() -> dict[Key, float]:
    """The shipped table's κ by key (read once per process)."""
    return parse_thresholds(load_json(TABLE), str(TABLE))


def parse_thresholds(document: Any, name: str) -> dict[Key, float]:
    """The entries of a ``slam5g-thresholds/1`` document by key; ``name`` (the file) for errors."""
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise ValueError(f"{name}: format {found!r}, expected {FORMAT!r}")
    out: dict[Key, float] = {}
    for i, entry in enumerate(document.get("entries", [])):
        if not isinstance(entry, dict) or set(entry) != {*KEY_FIELDS, "threshold"}:
            raise ValueError(f"{name}: entries[{i}]: expected the fields {', '.join(KEY_FIELDS)}, threshold")
        threshold = entry["threshold"]
        if not isinstance(threshold, float) or not threshold > 0:
            raise ValueError(f"{name}: entries[{i}].threshold: found {threshold!r}, expected a number > 0")
        key = tuple(entry[k] for k in KEY_FIELDS)
        out[key] = threshold  # type: ignore[index]
    return out


def tabulated_threshold(key: Key) -> float | None:
    """κ of ``key`` from the shipped table, or None when it does not hold the key."""
    return shipped_thresholds().get(key)


def _entry(kept: int | None) -> dict[str, Any]:
    from threadpoolctl import threadpool_limits

    from slam5g.phy.config import PhyConfig
    from slam5g.phy.estimator import EspritParams, threshold_key, untabulated_threshold

    phy, params = PhyConfig(), EspritParams(kept_columns=kept is not None)
    key = threshold_key(phy, params, kept)
    with threadpool_limits(limits=1, user_api="blas"):  # as the physical layer runs it
        threshold = untabulated_threshold(key, params)
    return {**dict(zip(KEY_FIELDS, key, strict=True)), "threshold": threshold}


def main(argv: list[str] | None = None) -> None:
    """Write the table of the default configuration for ``--kept A:B`` and the noise-only κ."""
    parser = argparse.ArgumentParser(description="tabulate κ of the default radio and estimator")
    parser.add_argument("--kept", default="1:65", help="kept column counts A:B (half-open)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=TABLE)
    args = parser.parse_args(argv)
    start, stop = (int(x) for x in args.kept.split(":"))
    kept: list[int | None] = [None, *range(start, stop)]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(args.workers) as pool:
        entries = list(pool.map(_entry, kept))
    write_atomic(args.out, json.dumps({"format": FORMAT, "entries": entries}, indent=1) + "\n")
    print(f"{args.out}: {len(entries)} thresholds")


if __name__ == "__main__":
    main()
