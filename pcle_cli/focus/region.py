"""The registration region: the polygon of the registration scan's perimeter (paper §II).

Algorithm 2 uses the prior model only "inside the registration region". The scan (and
the task path) run on the polygon's perimeter, so :meth:`Region.contains` takes a
margin that widens the polygon by a distance (points within ``margin_m`` of an edge
count as inside).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pcle_cli.errors import ModelError


class Region:
    """A simple polygon in the base frame's lateral (x, y) plane, metres.

    Parameters
    ----------
    vertices_m
        (N, 2) vertices, N >= 3, in order (either orientation); a repeated closing
        vertex is dropped.
    """

    def __init__(self, vertices_m: np.ndarray) -> None:
        v = np.asarray(vertices_m, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ModelError(f"region: vertices must be an (N, 2) array of x, y in metres, got shape {v.shape}")
        if len(v) > 1 and np.allclose(v[0], v[-1]):
            v = v[:-1]
        if len(v) < 3:
            raise ModelError(f"region: a polygon needs at least 3 vertices, got {len(v)}")
        if not np.all(np.isfinite(v)):
            raise ModelError("region: vertices must be finite numbers")
        if self._area(v) <= 1e-18:
            raise ModelError("region: the polygon has zero area (vertices on a line or repeated)")
        self.vertices_m = v
        self._verts_l: list[tuple[float, float]] = [(float(a), float(b)) for a, b in v]
        self._path: Any = None  # matplotlib's Path of the polygon, made by the first array query

    def _polygon_path(self) -> Any:
        """matplotlib's closed ``Path`` of the polygon, for :meth:`contains` on arrays.

        Made on first use: importing matplotlib costs about 0.2-0.3 s, and a run with a prior
        asks only the one-point question of every control tick (:meth:`_contains_point`).
        """
        if self._path is None:
            from matplotlib.path import Path

            v = self.vertices_m
            self._path = Path(np.vstack([v, v[:1]]), closed=True)
        return self._path

    @staticmethod
    def _area(v: np.ndarray) -> float:
        x, y = v[:, 0], v[:, 1]
        return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    @classmethod
    def equilateral_triangle(cls, side_m: float = 3e-3, center_xy_m: tuple[float, float] = (0.0, 0.0), rotation_rad: float = 0.0) -> Region:
        """The default task region: an equilateral triangle (side 3 mm, DESIGN §5.7) about its centroid.

        With ``rotation_rad = 0`` the first vertex points along +y.
        """
        if not side_m > 0:
            raise ModelError(f"region: triangle side must be > 0, got {side_m}")
        r = side_m / math.sqrt(3.0)
        ang = rotation_rad + math.pi / 2 + np.arange(3) * 2 * math.pi / 3
        pts = np.column_stack([center_xy_m[0] + r * np.cos(ang), center_xy_m[1] + r * np.sin(ang)])
        return cls(pts)

    @classmethod
    def convex_hull(cls, points_xy_m: np.ndarray) -> Region:
        """The convex hull of lateral points (a region for a scan given without its polygon)."""
        from scipy.spatial import ConvexHull, QhullError

        pts = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
        try:
            hull = ConvexHull(pts)
        except (QhullError, ValueError):
            raise ModelError(f"region: cannot build a polygon from {len(pts)} scan points (all on a line or too few)") from None
        return cls(pts[hull.vertices])

    @property
    def perimeter_m(self) -> float:
        """Length of the closed boundary."""
        return float(np.linalg.norm(np.diff(np.vstack([self.vertices_m, self.vertices_m[:1]]), axis=0), axis=1).sum())

    @property
    def area_m2(self) -> float:
        """Enclosed area."""
        return self._area(self.vertices_m)

    def boundary_distance_m(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Distance of each point to the nearest edge (vectorised)."""
        p = np.stack(np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float)), axis=-1)
        a = self.vertices_m
        b = np.roll(a, -1, axis=0)
        ab = b - a
        rel = p[..., None, :] - a
        t = np.clip(np.einsum("...ki,ki->...k", rel, ab) / np.einsum("ki,ki->k", ab, ab), 0.0, 1.0)
        d = np.linalg.norm(rel - t[..., None] * ab, axis=-1)
        return d.min(axis=-1)

    def contains(self, x_m: np.ndarray | float, y_m: np.ndarray | float, margin_m: float = 0.0) -> np.ndarray | bool:
        """Whether (x, y) lies inside the polygon or within ``margin_m`` of its boundary.

        Scalars in give a bool; arrays give a bool array of the broadcast shape. Two Python
        floats with a positive margin (Algorithm 2's check, every control tick) take
        :meth:`_contains_point`, the same decision on floats.
        """
        if type(x_m) is float and type(y_m) is float and margin_m > 0 and math.isfinite(x_m + y_m):
            return self._contains_point(x_m, y_m, margin_m)
        xa, ya = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        pts = np.column_stack([xa.ravel(), ya.ravel()])
        inside = self._polygon_path().contains_points(pts)
        if margin_m > 0:
            inside |= self.boundary_distance_m(pts[:, 0], pts[:, 1]) <= margin_m
        out = inside.reshape(xa.shape)
        return bool(out) if out.ndim == 0 else out

    def _contains_point(self, x: float, y: float, margin_m: float) -> bool:
        """:meth:`contains` of one finite point with ``margin_m > 0``, on Python floats.

        Within the margin of an edge (the distance as :meth:`boundary_distance_m` computes it,
        per edge on floats) the point is inside whatever the polygon test says; farther from
        every edge than the margin, the crossing-number test cannot meet a tie and gives the
        true answer, which is matplotlib's ``contains_points`` for such a point.
        """
        verts = self._verts_l
        inside = False
        n = len(verts)
        for i in range(n):
            ax, ay = verts[i]
            bx, by = verts[(i + 1) % n]
            abx, aby = bx - ax, by - ay
            rx, ry = x - ax, y - ay
            t = (rx * abx + ry * aby) / (abx * abx + aby * aby)
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            dx, dy = rx - t * abx, ry - t * aby
            if math.sqrt(dx * dx + dy * dy) <= margin_m:
                return True
            if (ay > y) != (by > y) and x < ax + (y - ay) * abx / aby:
                inside = not inside
        return inside

    def to_list(self) -> list[list[float]]:
        """Vertices as nested lists (for YAML/JSON)."""
        return self.vertices_m.tolist()

    def __repr__(self) -> str:
        return f"Region({len(self.vertices_m)} vertices, perimeter {self.perimeter_m * 1e3:.3f} mm)"
