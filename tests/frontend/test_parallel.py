"""Threads over slices of the particle batch (slam5g.frontend.parallel, docs/particles.md §Speed)."""

import threading

import numpy as np
import pytest
from slam_runs import assert_identical, run_slam

from slam5g.frontend import parallel
from slam5g.frontend.parallel import map_slices, slices
from slam5g.frontend.particles import ParticleParams


def test_slices_cut_the_batch_in_order_into_large_enough_pieces():
    for n in range(0, 70):
        for threads in (1, 2, 3, 5):
            for minimum in (1, 4, 16):
                parts = slices(n, threads, minimum)
                assert [i for p in parts for i in range(p.start, p.stop)] == list(range(n))
                assert 1 <= len(parts) <= threads
                assert len(parts) == 1 or min(p.stop - p.start for p in parts) >= minimum
                sizes = [p.stop - p.start for p in parts]
                assert max(sizes) - min(sizes) <= 1
    assert len(slices(1000, 2, 256)) == 2 and len(slices(300, 2, 256)) == 1
    with pytest.raises(ValueError, match="threads is 0"):
        slices(10, 0)


def test_map_slices_runs_the_pieces_in_threads_and_keeps_their_order():
    seen = set()

    def piece(part):
        seen.add(threading.current_thread().name)
        return np.arange(part.start, part.stop) ** 2

    out = map_slices(piece, 1000, 2, minimum=10)
    assert np.array_equal(np.concatenate(out), np.arange(1000) ** 2) and len(out) == 2
    assert all(name.startswith("slam5g") for name in seen)
    assert map_slices(piece, 5, 2, minimum=10)[0].tolist() == [0, 1, 4, 9, 16]


@pytest.mark.parametrize("variant", ["all-paths", "specular"])
def test_threads_give_the_one_thread_result_bit_for_bit(variant, monkeypatch):
    # slices of 4 rows: every batched stage (scatter points, detection, newborns and their
    # Gaussians, proposal) is split, including its small pieces
    monkeypatch.setattr(parallel, "MIN_SLICE", 4)
    calls = []
    inner = parallel.slices
    monkeypatch.setattr(
        parallel, "slices", lambda *a, **k: calls.append(len(inner(*a, **k))) or inner(*a, **k)
    )
    one = run_slam(4, ParticleParams(particles=30, threads=1), variant)
    assert set(calls) == {1}
    calls.clear()
    three = run_slam(4, ParticleParams(particles=30, threads=3), variant)
    assert max(calls) == 3
    assert_identical(one, three)


def test_bad_thread_counts_are_rejected():
    with pytest.raises(ValueError, match="threads is 0, expected >= 1"):
        ParticleParams(threads=0)
