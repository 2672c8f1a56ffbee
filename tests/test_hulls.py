"""Hulls: every point inside, half-spaces and vertices the same polygon, degenerate input handled."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from natproj_core.sets.hulls import MIN_WIDTH, convex_hull, from_halfspaces, from_vertices

coord = st.floats(-200, 200, allow_nan=False).map(lambda v: round(v, 3))


@st.composite
def clusters(draw):
    """Random planar points, often with repeats, lined-up or single points, as stopped cars give."""
    kind = draw(st.sampled_from(["random", "repeated", "collinear", "few", "mixed"]))
    n = draw(st.integers(1, 40))
    base = draw(arrays(np.float64, (n, 2), elements=coord))
    if kind == "repeated":
        base = np.repeat(base[:1], n, axis=0)
    elif kind == "collinear":
        t = draw(arrays(np.float64, n, elements=st.floats(-50, 50)))
        d = draw(st.sampled_from([(1.0, 0.0), (0.0, 1.0), (0.6, 0.8), (0.7071, -0.7071)]))
        base = base[:1] + np.outer(t, d)
    elif kind == "few":
        base = base[: min(n, 2)]
    elif kind == "mixed":
        base = np.vstack([base, base[: max(n // 2, 1)]])
    return base


def _same_polygon(a: np.ndarray, b: np.ndarray) -> bool:
    k = int(np.argmin(np.linalg.norm(b - a[0], axis=1)))
    return len(a) == len(b) and np.allclose(a, np.roll(b, -k, axis=0), atol=1e-6)


@settings(max_examples=300, deadline=None)
@given(clusters())
def test_points_inside_and_tables_agree(points):
    hull = convex_hull(points)
    assert (hull.violation(points) <= 1e-9).all()
    assert np.allclose(np.linalg.norm(hull.G, axis=1), 1.0)
    assert hull.area > 0, "counter-clockwise, positive area"
    # Every vertex lies on its two facets and inside all others.
    assert (hull.violation(hull.vertices) <= 1e-7).all()
    for i in range(len(hull.vertices)):
        on = hull.G[i] @ hull.vertices[i] - hull.h[i], hull.G[i] @ hull.vertices[(i + 1) % len(hull.h)] - hull.h[i]
        assert np.allclose(on, 0.0, atol=1e-7)
    # The half-spaces alone give back the same polygon.
    back = from_halfspaces(hull.G[::-1], hull.h[::-1])
    assert _same_polygon(hull.vertices, back.vertices)
    assert np.isclose(back.area, hull.area, rtol=1e-6, atol=1e-9)


def test_degenerate_policy_widths():
    point = convex_hull(np.array([[3.0, 4.0]] * 5))
    assert np.isclose(point.area, MIN_WIDTH**2)
    seg = convex_hull(np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 0.0], [5.0, 0.0]]))
    assert np.isclose(seg.area, 10.0 * MIN_WIDTH)
    thin = convex_hull(np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 0.01]]), min_width=0.5)
    assert np.isclose(thin.area, 10.0 * 0.5)
    two = convex_hull(np.array([[0.0, 0.0], [3.0, 4.0]]))
    assert np.isclose(two.area, 5.0 * MIN_WIDTH)


def test_distance_and_membership():
    square = from_vertices(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    assert square.distance([0.5, 0.5]) == 0.0
    assert np.isclose(square.distance([2.0, 0.5]), 1.0)
    assert np.isclose(square.distance([2.0, 2.0]), np.sqrt(2))
    assert square.violation(np.array([[0.5, 0.5], [1.5, 0.5]])).tolist() == [-0.5, 0.5]
