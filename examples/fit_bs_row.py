"""Fit a likelihood table's BS row to the labelled LOS clusters of measurement files.

A table calibrated where the LOS is one point source (the paper scenario) has a one-path BS row
with the LOS's first-path precision there.  Where the ground's reflection falls inside the LOS's
resolution cell (the street canyon on Sionna, docs/realism.md §Street canyon on Sionna) the LOS
clusters hold several paths and their first path is perturbed by the paths beside it.  This
script fits the BS row alone, as ``slam5g calibrate`` fits it (docs/calibration.md §Fits;
:meth:`slam5g.phy.fit.TypeFit.row`: the first path's bias and std, and for LOS clusters of several
paths |Z| − 1 ~ Geo(p̂) and the later paths' excess delays Exp(μ̂_e), docs/likelihood.md §A BS
cluster of several paths), from the clusters labelled ``BS`` of measurement files that carry
their truth (``slam5g simulate``, ``examples/ray_traced.py``), and writes a copy of the base table
with that row.  Labels and truth are read for the fit only, as calibration does.

    python examples/fit_bs_row.py MEASUREMENTS.json [...] [--table paper] [--estimate moments]
        --out TABLE.toml
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from slam5g.catalog import load_likelihood_table
from slam5g.model.channel import los_path
from slam5g.model.geometry import wrap_channel
from slam5g.model.likelihood_file import LIKELIHOOD_FORMAT, overrides_to_tables
from slam5g.model.measurements import read_measurements
from slam5g.model.toml_writer import dumps
from slam5g.phy.fit import ESTIMATES, fit_type
from slam5g.phy.statistics import TypeRecords


def bs_records(files: list[str]) -> TypeRecords:
    """The BS's records of the files: sizes, first-path residuals at the true states (the LOS
    from each file's base station) and the later paths' excess delays of every cluster labelled
    ``BS``."""
    sizes, first, excess = [], [], []
    visible = detected = 0
    for name in files:
        m = read_measurements(name)
        if m.truth is None:
            raise SystemExit(f"fit_bs_row: {name} carries no truth; the fit needs the true states")
        bs = np.asarray(m.base_station, dtype=float)
        for step in m.steps:
            state = m.truth.trajectory[step.k - 1]
            los = [c for c in step.clusters if c.source == "BS"]
            visible += 1
            detected += bool(los)
            for c in los:
                sizes.append(len(c.paths))
                first.append(wrap_channel(c.paths[0] - los_path(state, bs)))
                excess.extend(c.paths[1:, 0] - c.paths[0, 0])
    if len(sizes) < 2:
        raise SystemExit(
            f"fit_bs_row: {len(sizes)} clusters labelled BS in {len(files)} files, expected >= 2"
        )
    return TypeRecords(
        np.asarray(sizes, dtype=np.int64),
        np.asarray(first, dtype=float).reshape(-1, 5),
        np.zeros(0),
        visible,
        detected,
        excess=np.asarray(excess, dtype=float),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("measurements", nargs="+")
    parser.add_argument("--table", default="paper", help="the base table: a shipped name or a file")
    parser.add_argument("--estimate", choices=ESTIMATES, default="moments")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    base = load_likelihood_table(args.table)
    records = bs_records(args.measurements)
    fit = fit_type(records)
    row = fit.row(estimate=args.estimate)
    model = base.model.with_rows({"BS": row})
    head = (
        f"# The table {args.table!r} with its BS row fitted ({args.estimate}) to {fit.size.count} LOS "
        f"clusters of {len(args.measurements)} measurement files by examples/fit_bs_row.py\n"
    )
    document = {"format": LIKELIHOOD_FORMAT, "likelihood": overrides_to_tables(model)}
    Path(args.out).write_text(head + dumps(document))
    print(head.strip())
    print(f"BS row: {row.to_table()}; LOS clusters of several paths: {fit.size.multipath:.0%}")


if __name__ == "__main__":
    main()
