"""The association log: histories by walking the parents, with and without a cache."""

import numpy as np
import pytest

from slam5g.frontend.bernoulli import AssociationLog


def _random_log(rng, steps=12, width=30):
    """A log where each step's detections extend random earlier nodes or start new landmarks."""
    log = AssociationLog()
    for k in range(steps):
        parent = np.where(rng.random(width) < 0.2, -1, rng.integers(-1, max(len(log), 1), width))
        parent = np.minimum(parent, len(log) - 1)
        log.extend(k, rng.integers(0, 5, width), parent)
    return log


def _walk(log, node):
    out = []
    while node >= 0:
        out.append((int(log.step[node]), int(log.cluster[node])))
        node = int(log.parent[node])
    return tuple(out[::-1])


def test_histories_with_a_shared_cache_are_the_walks(rng):
    log = _random_log(rng)
    cache = log.cache()
    nodes = rng.permutation(len(log))
    for node in nodes:
        assert log.history(int(node), cache) == _walk(log, int(node))
        assert log.history(int(node)) == _walk(log, int(node))
    assert set(cache.built) == set(range(len(log)))  # every node visited is cached with its history
    assert all(cache.built[n] == _walk(log, n) for n in cache.built)
    assert log.history(-1, cache) == ()


def test_a_cache_built_for_many_nodes_holds_their_walks(rng):
    log = _random_log(rng)
    nodes = rng.choice(len(log), 60, replace=False)
    cache = log.cache(np.r_[nodes, nodes[:5], -1])
    assert set(cache.built) == set(nodes.tolist()) | {-1}
    for node in nodes.tolist():
        assert cache.built[node] == _walk(log, node)
    assert cache.built[-1] == ()
    assert log.history(int(nodes[0]), cache) == _walk(log, int(nodes[0]))
    assert log.cache(np.empty(0, np.int64)).built == {}
    assert log.cache(np.array([-1, -1])).built == {}


def test_a_cache_of_a_log_that_changed_is_refused(rng):
    log = _random_log(rng)
    cache = log.cache(np.arange(5))
    log.extend(99, np.array([0]), np.array([3]))
    with pytest.raises(ValueError, match="the cache is of another log, or of this one before it changed"):
        log.history(0, cache)
    with pytest.raises(ValueError, match="another log"):
        _random_log(rng).history(0, log.cache())


def test_the_logs_own_store_of_histories_survives_appends_and_not_a_compaction(rng):
    """Histories asked for without a cache are kept by the log: still the walks after more
    detections are appended (extending a stored one), and rebuilt after a compaction renumbers
    the nodes."""
    log = _random_log(rng, steps=6)
    first = rng.permutation(len(log))[:40]
    assert all(log.history(int(n)) == _walk(log, int(n)) for n in first)
    assert set(first.tolist()) <= set(log.built)
    new = log.extend(6, rng.integers(0, 5, 20), rng.choice(first, 20))
    assert all(log.history(int(n)) == _walk(log, int(n)) for n in new)
    keep = rng.choice(len(log), 25, replace=False)
    before = [_walk(log, int(n)) for n in keep]
    renumbered = log.compact(keep)
    assert log.built == {}
    assert [log.history(int(n)) for n in renumbered] == before
