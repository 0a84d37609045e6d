"""The likelihood table as arrays over types: each row is its type's, and a pair's update does
not depend on the pairs (of any type) batched beside it."""

import numpy as np
import pytest
from support import BS, STATE

from slam5g.frontend.rows import RowTable, geometry_groups
from slam5g.frontend.sensor import AOD_ROWS, FIRST_PATH_ROWS, StepClusters, condition, first_path_gate
from slam5g.model.channel import surface_channel
from slam5g.model.geometry import wrap_channel
from slam5g.model.likelihood import TABLE_I
from slam5g.model.simulate import diffuse_paths

TYPES = ("SM", "MR", "VR")
VA = np.array([0.0, 200.0, 40.0])


def test_each_row_is_its_types():
    table = RowTable.of(TABLE_I, TYPES)
    picked = table.take([2, 0, 0, 1])
    sizes = np.arange(0, 30)
    for i, kind in enumerate([TYPES[t] for t in (2, 0, 0, 1)]):
        row = TABLE_I[kind]
        np.testing.assert_array_equal(picked.bias[i], row.bias)
        np.testing.assert_array_equal(picked.std[i], row.std)
        assert picked.multipath[i] == row.multipath
        if row.multipath:
            assert (picked.diffuse_mean[i], picked.diffuse_std[i]) == (row.diffuse_mean, row.diffuse_std)
        else:
            assert np.isnan(picked.diffuse_mean[i]) and np.isnan(picked.diffuse_std[i])
        # bit for bit the row's own log p(|Z| | m), -inf included
        mixed = picked.take(np.full(len(sizes), i)).log_size(sizes)
        np.testing.assert_array_equal(mixed, row.log_size(sizes))
    assert len(picked) == 4


def test_the_geometry_groups_split_surfaces_from_point_scatterers():
    groups = geometry_groups(("SM", "SP", "VR"))
    assert [(kind, group.tolist()) for kind, group in groups] == [("SM", [0, 2]), ("SP", [1])]
    assert [kind for kind, _ in geometry_groups(("MR",))] == ["MR"]


def _pairs(rng, count):
    """``count`` pairs of landmarks of random types and clusters of 1 to 7 paths."""
    z0, _, _ = surface_channel(VA, STATE, BS)
    clusters = [
        np.vstack([z0, diffuse_paths(VA, STATE, BS, z0[0], n - 1, TABLE_I["VR"], 5.0, rng)])
        for n in (1, 3, 7, 5)
    ]
    step = StepClusters.from_paths(clusters)
    cluster = rng.integers(0, step.count, count)
    types = rng.integers(0, 3, count)
    mean = VA + rng.normal(0.0, 1.0, (count, 3))
    a = rng.normal(0.0, 0.5, (count, 3, 3))
    cov = a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(3)
    state = STATE + np.column_stack(
        [rng.normal(0, 0.5, (count, 2)), np.zeros((count, 4)), rng.normal(0, 1, count)]
    )
    return step, cluster, types, mean, cov, state


@pytest.mark.parametrize("variant", ["all-paths", "specular"])
@pytest.mark.parametrize("linearisation", ["slr", "ekf"])
@pytest.mark.parametrize("first_rows", [FIRST_PATH_ROWS, AOD_ROWS])
def test_a_pairs_update_is_that_of_the_pair_alone_bit_for_bit(rng, variant, linearisation, first_rows):
    """Thirteen pairs of mixed types (SM without diffuse rows, MR, VR) in one batch, against
    each alone and against the batch of its type alone: every posterior, covariance and
    marginal the same bit for bit (whatever the stack size, the memory layout of the rows)."""
    step, cluster, types, mean, cov, state = _pairs(rng, 13)
    rows = RowTable.of(TABLE_I, TYPES)

    def run(index):
        return condition(
            "VR",
            rows.take(types[index]),
            variant,
            mean[index],
            cov[index],
            state[index],
            step.pairs(cluster[index]),
            BS,
            iterations=2,
            linearisation=linearisation,
            first_rows=first_rows,
        )

    together = run(np.arange(13))
    subsets = [[i] for i in range(13)] + [np.flatnonzero(types == t).tolist() for t in range(3)]
    for index in subsets:
        part = run(np.array(index, dtype=np.int64))
        for field in ("mean", "cov", "log_marginal"):
            np.testing.assert_array_equal(getattr(part, field), getattr(together, field)[index])


def test_the_gate_of_mixed_types_is_each_types_gate(rng):
    step, _, types, mean, cov, state = _pairs(rng, 12)
    table = RowTable.of(TABLE_I, TYPES)
    together = first_path_gate("SM", table.take(types), mean, cov, state, step, BS, 60.0)
    for t, kind in enumerate(TYPES):
        index = np.flatnonzero(types == t)
        alone = first_path_gate(
            kind, table.take(types[index]), mean[index], cov[index], state[index], step, BS, 60.0
        )
        np.testing.assert_array_equal(alone.distance, together.distance[index])
        # against the type's row as written in Table I: e = wrap(z0 - β - h), S = H P Hᵀ + diag(σ²)
        row = TABLE_I[kind]
        e = wrap_channel(step.first[None] - row.bias - alone.h[:, None])
        s = alone.dh @ cov[index] @ np.swapaxes(alone.dh, -1, -2) + np.diag(row.std**2)
        full = np.einsum("sji,sik,sjk->sj", e, np.linalg.inv(s), e)
        finite = np.isfinite(alone.distance)
        np.testing.assert_allclose(alone.distance[finite], full[finite], rtol=1e-9)
        assert np.all(full[~finite] > 60.0)
