"""Fragments of a landmark (slam5g.frontend.fragments; docs/likelihood.md §Fragments of a
landmark) against hand-derived cases: the column's weight, and two clusters of one wall scored
as one landmark and its fragment, and as a landmark plus a newborn."""

import math

import numpy as np
import pytest
from scipy import stats
from support import BS, STATE, reference_diffuse_distance

from slam5g.frontend.fragments import fragment_log_weights, fragments_modelled, void_log_weights
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.pmbm import PmbmFilter
from slam5g.frontend.sensor import StepClusters
from slam5g.frontend.update import detection_probabilities
from slam5g.model.channel import surface_channel
from slam5g.model.likelihood import TABLE_I, ClutterModel, FragmentModel
from slam5g.model.simulate import diffuse_paths

VR_VA = np.array([-200.0, 0.0, 40.0])  # the wall x = -100
RATES = (("MR", 0.1), ("VR", 0.4))
FRAGMENTS = FragmentModel(0.7, 0.2, 12.0, (100.0, 400.0), RATES)
NO_LANDMARK_RATE = FragmentModel(0.7, 0.2, 12.0, (100.0, 400.0))


def params(fragments=FRAGMENTS, variant="all-paths"):
    return PmbmParams(
        tuple(BS), TABLE_I.with_fragments(fragments), ClutterModel(1.0, (0.0, 600.0)), 0.9, variant=variant
    )


def wall_cluster(rng, n_paths):
    z, _, _ = surface_channel(VR_VA, STATE, BS)
    z0 = z + TABLE_I["VR"].bias
    rest = diffuse_paths(VR_VA, STATE, BS, z0[0], n_paths - 1, TABLE_I["VR"], 2.0, rng)
    return np.vstack([z0, rest[np.argsort(rest[:, 0])]])


def fragment(rng, n_paths, after):
    """Paths of the wall's diffuse field all at least ``after`` [m] behind its specular delay."""
    z, _, _ = surface_channel(VR_VA, STATE, BS)
    paths = diffuse_paths(VR_VA, STATE, BS, z[0] + after, n_paths, TABLE_I["VR"], 6.0, rng)
    return paths[np.argsort(paths[:, 0])]


def mapped(rng, steps=3, copies=1):
    """Filters that have mapped the wall (one confirmed landmark), from the same clusters."""
    clusters = [StepClusters.from_paths([wall_cluster(rng, 8)]) for _ in range(steps)]
    filters = [PmbmFilter(params()) for _ in range(copies)]
    for f in filters:
        for k, step in enumerate(clusters, start=1):
            f.predict()
            f.update(k, step, STATE[None])
    return filters if copies > 1 else filters[0]


def fragment_columns(f, clusters):
    """log l_F (S, J) and the no-fragment terms (S,) of the filter's Bernoullis at STATE."""
    store = f.bernoullis
    p_d = detection_probabilities(f.params, store.mean, STATE[None].repeat(len(store), 0))
    void = void_log_weights(f.params, store.existence, store.type_weights, p_d)
    l_f = fragment_log_weights(
        f.params,
        store.existence,
        store.type_weights,
        store.mean,
        p_d,
        STATE[None],
        clusters,
        store.particle,
        void,
    )
    return l_f, void


def test_the_fragment_weight_by_hand(rng):
    """log l_F = log r e^{-λ̄}/(1 - r + r e^{-λ̄}) + log Σ_m w_m λ_m p_f(|Z|) / (2π²)² Π_l N(d̂^l)
    with d̂ of every path (the first too) at the type's prior mean."""
    f = mapped(rng)
    f.predict()
    b = f.bernoullis
    (row,) = np.flatnonzero(b.existence > 0.5)
    cluster = fragment(rng, 5, 8.0)
    clusters = StepClusters.from_paths([cluster, cluster[:1]])
    p = f.params
    p_d = detection_probabilities(p, b.mean, STATE[None].repeat(len(b), 0))
    void = void_log_weights(p, b.existence, b.type_weights, p_d)
    log_l = fragment_log_weights(
        p, b.existence, b.type_weights, b.mean, p_d, STATE[None], clusters, b.particle, void
    )
    r, w = b.existence[row], b.type_weights[row]
    terms = []
    for m, kind in enumerate(p.types):
        rate = dict(RATES).get(kind, 0.0)
        if rate == 0 or w[m] <= p.min_type_weight or p_d[row, m] == 0:
            continue
        law = TABLE_I[kind]
        d = [reference_diffuse_distance(z, STATE, b.mean[row, m], BS) for z in cluster]
        log_f = math.log(rate) - 2 * math.log(2 * math.pi**2) + math.log(0.2) + 3 * math.log(0.8)
        log_f += float(np.sum(stats.norm.logpdf(d, law.diffuse_mean, law.diffuse_std)))
        terms.append(math.log(w[m]) + log_f)
    mean = sum(w[p.types.index(k)] * v for k, v in RATES)
    log_norm = math.log(r) - mean - math.log(1 - r + r * math.exp(-mean))
    assert log_l[row, 0] == pytest.approx(float(np.logaddexp.reduce(terms)) + log_norm, rel=1e-9)
    assert log_l[row, 1] == -math.inf  # one path: clutter's, never a fragment
    assert void[row] == pytest.approx(math.log(1 - r + r * math.exp(-mean)), rel=1e-12)


def test_two_clusters_of_one_wall_are_the_landmark_and_its_fragment(rng):
    """A mapped wall's cluster A and a fragment B of its diffuse field (8 m behind, outside its
    first-path gate).  Without fragments of a landmark B can only be new, n_B = c_f(B) + ρ_U(B)
    = L([A, B]) / L([A]); with them the step's likelihood is
    L' = L([A, B]) e^{void} (1 + l_F(B) / n_B), l_F by hand (the test above), and B is explained:
    the wall's update is A's alone."""
    f, plain, alone = mapped(rng, copies=3)
    a, b_paths = wall_cluster(rng, 8), fragment(rng, 5, 8.0)
    plain.params = alone.params = params(NO_LANDMARK_RATE)
    for g in (f, plain, alone):
        g.predict()
    store = f.bernoullis
    both = StepClusters.from_paths([a, b_paths])
    l_f, void = fragment_columns(f, both)
    log_l = float(f.update(4, both, STATE[None])[0])
    log_plain = float(plain.update(4, both, STATE[None])[0])
    log_alone = float(alone.update(4, StepClusters.from_paths([a]), STATE[None])[0])
    (row,) = np.flatnonzero(store.existence > 0.5)
    log_nb = log_plain - log_alone
    expected = log_plain + void[row] + np.logaddexp(0.0, l_f[row, 1] - log_nb)
    assert l_f[row, 1] - log_nb > 5  # the fragment explanation wins
    assert log_l == pytest.approx(expected, abs=1e-6)
    (wall,) = f.landmarks()  # A detected the wall; the fragment left it as A's update made it
    (same,) = plain.landmarks()
    assert wall.history[-1] == (4, 0) and wall.position == same.position and wall.cov == same.cov


def test_a_cluster_of_another_wall_is_no_fragment(rng):
    """A cluster 30 m off the wall's plane (the next wall's field): its d̂ rows make l_F negligible
    against a newborn, and the map gets the newborn, as without fragments of a landmark."""
    f = mapped(rng)
    f.predict()
    other = fragment(rng, 5, 8.0)
    other[:, 0] += 30.0  # every path 30 m later: scatter points ~15 m behind the plane
    clusters = StepClusters.from_paths([other])
    l_f, _ = fragment_columns(f, clusters)
    assert np.nanmax(l_f) < -200


def test_without_landmark_rates_there_are_no_fragment_columns(rng):
    """No ``landmark_rate`` (or the specular variant): no fragment columns, the filter bit for bit
    the one before them."""
    assert fragments_modelled(params()) and not fragments_modelled(params(NO_LANDMARK_RATE))
    assert not fragments_modelled(params(variant="specular"))
    zero = FragmentModel(0.7, 0.2, 12.0, (100.0, 400.0), (("VR", 0.0),))
    assert not fragments_modelled(params(zero))
    with pytest.raises(ValueError, match="landmark_rate"):
        FragmentModel(landmark_rate=(("SP", 0.1),))
    with pytest.raises(ValueError, match="landmark_rate"):
        FragmentModel(landmark_rate=(("VR", -0.1),))
