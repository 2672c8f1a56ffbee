"""Convex hulls of clusters as half-spaces G y <= h, counter-clockwise vertices and area.

Degenerate clusters are normal in this data (a stopped car repeats its position; cars in one lane
line up), so the policy is explicit: a cluster whose extent across its principal axis is less than
`min_width` becomes the rectangle along that axis with width `min_width` (a single point: a
square of side `min_width`). Qhull only ever sees point sets at least `min_width` thick, so it
never fails, and every point of the cluster is inside its polygon.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

MIN_WIDTH = 0.1  # m


@dataclass(frozen=True)
class Hull:
    G: np.ndarray  # (m, 2) outward unit normals, one row per facet
    h: np.ndarray  # (m,)
    vertices: np.ndarray  # (m, 2) counter-clockwise; facet i joins vertex i and i+1

    @property
    def area(self) -> float:
        x, y = self.vertices[:, 0], self.vertices[:, 1]
        return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))

    def violation(self, y: np.ndarray) -> np.ndarray:
        """max_i (G y - h)_i for each point of y (..., 2): <= 0 inside."""
        return (np.asarray(y) @ self.G.T - self.h).max(axis=-1)

    def clipped(self, normal: np.ndarray, offset: float, min_area: float = 1e-6) -> Hull | None:
        """The part of the polygon where normal . y <= offset (Sutherland-Hodgman against one
        half-plane: a convex polygon stays convex); None if less than `min_area` is left."""
        v = self.vertices
        f = v @ normal - offset
        if (f <= 0).all():
            return self
        if (f > 0).all():
            return None
        nxt, fn = np.roll(v, -1, axis=0), np.roll(f, -1)
        out = []
        for a, b, fa, fb in zip(v, nxt, f, fn):
            if fa <= 0:
                out.append(a)
            if (fa <= 0) != (fb <= 0):
                out.append(a + (fa / (fa - fb)) * (b - a))
        pts = np.array(out)
        keep = np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1) > 1e-9
        pts = pts[keep]
        if len(pts) < 3:
            return None
        hull = from_vertices(pts)
        return hull if hull.area >= min_area else None

    def distance(self, y: np.ndarray) -> float:
        """Euclidean distance from the point y to the polygon (0 inside)."""
        y = np.asarray(y, dtype=float)
        if self.violation(y) <= 0:
            return 0.0
        a, b = self.vertices, np.roll(self.vertices, -1, axis=0)
        ab = b - a
        t = np.clip(((y - a) * ab).sum(1) / np.maximum((ab**2).sum(1), 1e-300), 0.0, 1.0)
        return float(np.linalg.norm(a + t[:, None] * ab - y, axis=1).min())


def from_vertices(vertices: np.ndarray) -> Hull:
    """Half-spaces of a convex polygon given counter-clockwise vertices."""
    v = np.asarray(vertices, dtype=float)
    edge = np.roll(v, -1, axis=0) - v
    normal = np.column_stack([edge[:, 1], -edge[:, 0]])  # right of a ccw edge is outside
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return Hull(normal, (normal * v).sum(axis=1), v)


def from_halfspaces(G: np.ndarray, h: np.ndarray) -> Hull:
    """The polygon of irredundant half-spaces, in any row order (vertices by normal angle)."""
    G, h = np.asarray(G, dtype=float), np.asarray(h, dtype=float)
    order = np.argsort(np.arctan2(G[:, 1], G[:, 0]))
    G, h = G[order], h[order]
    # Vertex i is where facet i-1 meets facet i, so facet i joins vertex i and vertex i+1.
    Gp, hp = np.roll(G, 1, axis=0), np.roll(h, 1)
    det = Gp[:, 0] * G[:, 1] - Gp[:, 1] * G[:, 0]
    vx = (hp * G[:, 1] - Gp[:, 1] * h) / det
    vy = (Gp[:, 0] * h - hp * G[:, 0]) / det
    return Hull(G, h, np.column_stack([vx, vy]))


def convex_hull(points: np.ndarray, min_width: float = MIN_WIDTH) -> Hull:
    """The convex hull of `points` (n >= 1), with the thin-cluster policy of this module."""
    pts = np.unique(np.asarray(points, dtype=float), axis=0)
    center = pts.mean(axis=0)
    if len(pts) >= 2:
        _, _, axes = np.linalg.svd(pts - center, full_matrices=False)
        major = axes[0]
    else:
        major = np.array([1.0, 0.0])
    minor = np.array([-major[1], major[0]])
    along, across = (pts - center) @ major, (pts - center) @ minor
    if len(pts) < 3 or np.ptp(across) < min_width:
        pad = 0.5 * min_width if np.ptp(along) < min_width else 0.0  # a point: a square
        lo, hi = along.min() - pad, along.max() + pad
        mid, half = 0.5 * (across.min() + across.max()), 0.5 * min_width
        corners = [(lo, mid - half), (hi, mid - half), (hi, mid + half), (lo, mid + half)]
        return from_vertices(np.array([center + a * major + c * minor for a, c in corners]))
    hull = ConvexHull(pts)
    return from_vertices(pts[hull.vertices])  # scipy lists 2-D hull vertices counter-clockwise


class GeometryError(ValueError):
    """Half-spaces that do not describe a bounded polygon with an interior."""


def polygon(G: np.ndarray, h: np.ndarray, tol: float = 1e-9) -> Hull:
    """The polygon {y : G y <= h} from any half-spaces: redundant or repeated rows and unnormalised
    normals are fine; non-finite values, a zero normal, or a region that is empty, unbounded or
    without an interior raise GeometryError. Irredundant, normalised rows take the fast path."""
    G, h = np.asarray(G, dtype=float), np.asarray(h, dtype=float)
    if len(h) < 3 or not (np.isfinite(G).all() and np.isfinite(h).all()):
        raise GeometryError("needs at least 3 finite facets" if len(h) < 3 else "holds a non-finite value")
    norm = np.linalg.norm(G, axis=1)
    if (norm <= 1e-12).any():
        raise GeometryError(f"facet {int(np.argmax(norm <= 1e-12))} has a zero normal")
    G, h = G / norm[:, None], h / norm
    # Bounded iff the normals leave no angular gap of half a turn or more.
    angle = np.sort(np.arctan2(G[:, 1], G[:, 0]))
    if np.diff(np.concatenate([angle, angle[:1] + 2 * np.pi])).max() >= np.pi - 1e-12:
        raise GeometryError("is unbounded")
    with np.errstate(divide="ignore", invalid="ignore"):
        fast = from_halfspaces(G, h)
    v = fast.vertices
    if np.isfinite(v).all() and fast.area > tol and (v @ G.T - h <= 1e-7).all():
        return fast
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection

    # The Chebyshev centre: the deepest point, and how deep (the radius of the largest disc inside).
    lp = linprog([0, 0, -1], A_ub=np.column_stack([G, np.ones(len(h))]), b_ub=h, bounds=[(None, None)] * 2 + [(0, None)])
    if lp.status != 0 or lp.x[2] <= tol:
        raise GeometryError("is empty or has no interior")
    corners = HalfspaceIntersection(np.column_stack([G, -h]), lp.x[:2]).intersections
    return from_vertices(corners[ConvexHull(corners).vertices])
