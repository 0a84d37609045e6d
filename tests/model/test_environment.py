"""Second-order virtual anchors (double bounces) against an independent image-method construction:
walls given as planes, images by reflection matrices, reflection points by line-plane
intersection, the law of reflection at each point (docs/raytrace.md §Second-order virtual anchors)."""

from __future__ import annotations

import numpy as np
import pytest

from slam5g.model.environment import (
    second_order_anchor,
    second_order_points,
    second_order_visible,
)

TOL = 1e-9  # [m], and for unit directions


def mirror(x: np.ndarray, n: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The image of x in the plane {y : n^T y = c} (n unit), as (I - 2 n n^T) x + 2 c n."""
    householder = np.eye(3) - 2.0 * n[..., :, None] * n[..., None, :]
    return np.einsum("...ij,...j->...i", householder, x) + 2.0 * c[..., None] * n


def crossing(a: np.ndarray, e: np.ndarray, n: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the line a + t (e - a) meets the plane n^T y = c: the point and t."""
    t = (c - np.sum(n * a, -1)) / np.sum(n * (e - a), -1)
    return a + t[..., None] * (e - a), t


def unit(w: np.ndarray) -> np.ndarray:
    return w / np.linalg.norm(w, axis=-1, keepdims=True)


def traced(b, p, n_i, c_i, n_j, c_j):
    """The double-specular path b -> plane i -> plane j -> p traced from the planes alone.

    Planes {y : n^T y = c} with n pointing away from the BS (n^T b < c).  Returns the images
    v_i, v_ij, the reflection points x_1, x_2 and whether the path exists: both crossings inside
    their segments and every point of the chain b, x_1, x_2, p on the BS side of both planes."""
    v_i = mirror(b, n_i, c_i)
    v_ij = mirror(v_i, n_j, c_j)
    x_2, t_2 = crossing(p, v_ij, n_j, c_j)
    x_1, t_1 = crossing(x_2, v_i, n_i, c_i)
    inside = (t_2 > 0) & (t_2 < 1) & (t_1 > 0) & (t_1 < 1)
    front = np.ones(inside.shape, dtype=bool)
    for x, on in ((b, None), (x_1, "i"), (x_2, "j"), (p, None)):
        if on != "i":
            front &= np.sum(n_i * x, -1) - c_i < 0
        if on != "j":
            front &= np.sum(n_j * x, -1) - c_j < 0
    return v_i, v_ij, x_1, x_2, inside & front


def assert_reflection_law(b, x_1, x_2, p, n_i, n_j):
    """Equal angles at each bounce: the outgoing direction is the incoming one mirrored."""
    for before, at, after, n in ((b, x_1, x_2, n_i), (x_1, x_2, p, n_j)):
        u_in, u_out = unit(at - before), unit(after - at)
        mirrored = u_in - 2.0 * np.sum(n * u_in, -1, keepdims=True) * n
        np.testing.assert_allclose(u_out, mirrored, atol=TOL)


def random_corners(rng, count):
    """Random pairs of planes in 3-D, each 5-100 m in front of a random BS, and vehicles around."""
    b = rng.uniform([-50, -50, 5], [50, 50, 40], (count, 3))
    n_i, n_j = unit(rng.normal(size=(count, 3))), unit(rng.normal(size=(count, 3)))
    c_i = np.sum(n_i * b, -1) + rng.uniform(5, 100, count)
    c_j = np.sum(n_j * b, -1) + rng.uniform(5, 100, count)
    p = b + rng.uniform(-120, 120, (count, 3))
    return b, p, n_i, c_i, n_j, c_j


def test_second_order_anchor_on_an_axis_corner():
    # walls x = 100 (i) and y = 60 (j), BS (10, -20, 30): images by hand
    b = np.array([10.0, -20.0, 30.0])
    v_i, v_j = np.array([190.0, -20.0, 30.0]), np.array([10.0, 140.0, 30.0])
    np.testing.assert_allclose(second_order_anchor(v_i, v_j, b), [190.0, 140.0, 30.0], atol=TOL)
    np.testing.assert_allclose(second_order_anchor(v_j, v_i, b), [190.0, 140.0, 30.0], atol=TOL)
    # parallel walls y = 60 and y = -50: the order matters
    v_k = np.array([10.0, -80.0, 30.0])
    np.testing.assert_allclose(second_order_anchor(v_j, v_k, b), [10.0, -240.0, 30.0], atol=TOL)
    np.testing.assert_allclose(second_order_anchor(v_k, v_j, b), [10.0, 200.0, 30.0], atol=TOL)


def test_second_order_visibility_on_an_axis_corner():
    b = np.array([10.0, -20.0, 30.0])
    v_x, v_y, v_y2 = np.array([190.0, -20, 30]), np.array([10.0, 140, 30]), np.array([10.0, -80, 30])
    # p -> v_ij = (190, 140, 30) crosses y = 60 first from (0, 50, 0), x = 100 first from (90, 0, 0)
    y_last, x_last = np.array([0.0, 50, 0]), np.array([90.0, 0, 0])
    assert second_order_visible(v_x, v_y, y_last, b) and not second_order_visible(v_y, v_x, y_last, b)
    assert second_order_visible(v_y, v_x, x_last, b) and not second_order_visible(v_x, v_y, x_last, b)
    # the vehicle behind a wall: no path in either order
    for behind in ([120.0, 0, 0], [0.0, 70, 0]):
        assert not second_order_visible(v_x, v_y, behind, b) and not second_order_visible(v_y, v_x, behind, b)
    # parallel walls: both orders exist everywhere between them; a wall with itself never
    assert second_order_visible(v_y, v_y2, y_last, b) and second_order_visible(v_y2, v_y, y_last, b)
    assert not second_order_visible(v_x, v_x, y_last, b)
    # a wall behind the other (v_i behind plane j): x = 100 seen from behind y = 60 is impossible
    v_far = np.array([10.0, 260.0, 30.0])  # wall y = 120, behind y = 60
    assert not second_order_visible(v_far, v_y, y_last, b)


@pytest.mark.parametrize("opening", [60.0, 90.0, 110.0])
def test_second_order_paths_of_a_vertical_corner_obey_the_image_method(rng, opening):
    # wall i: x = 100; wall j: through the apex (100, 80, 0) with normal (-cos phi, sin phi, 0):
    # a vertical wedge of opening phi (90: the corner of x = 100 and y = 80), the BS on its
    # bisector, the vehicles anywhere inside it
    phi, apex = np.radians(opening), np.array([100.0, 80.0, 0.0])
    n_i, c_i = np.array([1.0, 0.0, 0.0]), np.array(100.0)
    n_j = np.array([-np.cos(phi), np.sin(phi), 0.0])
    c_j = np.array(n_j @ apex)
    polar = -np.pi / 2 - phi / 2
    b = apex + [60.0 * np.cos(polar), 60.0 * np.sin(polar), 25.0]
    polar, r = rng.uniform(-np.pi / 2 - phi, -np.pi / 2, 400), rng.uniform(5.0, 150.0, 400)
    p = apex + np.stack([r * np.cos(polar), r * np.sin(polar), rng.uniform(0.0, 3.0, 400)], -1)
    v_i, v_j = mirror(b, n_i, c_i), mirror(b, n_j, c_j)
    both = []
    for first, second, planes in ((v_i, v_j, (n_i, c_i, n_j, c_j)), (v_j, v_i, (n_j, c_j, n_i, c_i))):
        _, v_ij, x_1, x_2, exists = traced(b, p, *planes)
        assert exists.sum() >= 40
        np.testing.assert_allclose(second_order_anchor(first, second, b), v_ij, atol=TOL)
        np.testing.assert_array_equal(second_order_visible(first, second, p, b), exists)
        y_1, y_2 = second_order_points(first, second, p[exists], b)
        np.testing.assert_allclose(np.stack([y_1, y_2]), np.stack([x_1[exists], x_2[exists]]), atol=TOL)
        assert_reflection_law(b, y_1, y_2, p[exists], planes[0], planes[2])
        both.append(exists)
    # a right-angle corner: one v_ij = v_ji, and exactly one order at each vehicle position
    if opening == 90.0:
        np.testing.assert_array_equal(both[0], ~both[1])


def test_second_order_paths_of_random_plane_pairs(rng):
    b, p, n_i, c_i, n_j, c_j = random_corners(rng, 4000)
    v_i, v_ij, x_1, x_2, exists = traced(b, p, n_i, c_i, n_j, c_j)
    v_j = mirror(b, n_j, c_j)
    assert 0.05 < exists.mean() < 0.5
    np.testing.assert_allclose(second_order_anchor(v_i, v_j, b), v_ij, atol=TOL)
    np.testing.assert_array_equal(second_order_visible(v_i, v_j, p, b), exists)
    y_1, y_2 = second_order_points(v_i[exists], v_j[exists], p[exists], b[exists])
    np.testing.assert_allclose(np.stack([y_1, y_2]), np.stack([x_1[exists], x_2[exists]]), atol=TOL)
    np.testing.assert_allclose(np.sum(n_i[exists] * y_1, -1), c_i[exists], atol=TOL)
    np.testing.assert_allclose(np.sum(n_j[exists] * y_2, -1), c_j[exists], atol=TOL)
    assert_reflection_law(b[exists], y_1, y_2, p[exists], n_i[exists], n_j[exists])
    # the unfolded length: TOA - B = ||v_ij - p||
    legs = (
        np.linalg.norm(y_1 - b[exists], axis=-1)
        + np.linalg.norm(y_2 - y_1, axis=-1)
        + np.linalg.norm(p[exists] - y_2, axis=-1)
    )
    np.testing.assert_allclose(legs, np.linalg.norm(v_ij[exists] - p[exists], axis=-1), atol=TOL)
