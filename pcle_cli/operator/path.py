"""The scanning task path: lateral (x, y) waypoints in the robot base frame.

The default task is the user study's triangle (paper §V; DESIGN §5.7: a 3 mm side for every
task), an equilateral triangle centred on the posterior pole and closed back to its first
vertex. A waypoints file (CSV or YAML of ``x_mm, y_mm`` relative to the pole) can replace it.
The world gives the pole's lateral position; this module knows nothing of the eye.
"""

from __future__ import annotations

import csv
import io
import math
from bisect import bisect_left, bisect_right
from pathlib import Path

import numpy as np
import yaml

from pcle_cli.errors import PcleInputError
from pcle_cli.jit import kernel
from pcle_cli.profile import TaskConfig, load_yaml

#: Largest |x|, |y| of a waypoint relative to the pole [mm]: inside the phantom's 10 mm opening.
MAX_WAYPOINT_MM = 5.0
#: Shortest segment kept [m]; shorter ones (repeated points) are refused.
MIN_SEGMENT_M = 1e-6


class PathError(PcleInputError):
    """A waypoints file cannot be read or does not describe a usable path."""


class TaskPath:
    """A polyline in the base frame's x-y plane, parameterised by arc length.

    Parameters
    ----------
    waypoints_xy_m : (N, 2) array
        Waypoints in the base frame [m], in the order they are to be visited.
    closed : bool
        Append the first waypoint at the end (go back to the start).
    """

    def __init__(self, waypoints_xy_m: np.ndarray, closed: bool = True) -> None:
        wp = np.asarray(waypoints_xy_m, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 2:
            raise PathError(f"a path needs at least 2 (x, y) waypoints, got shape {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise PathError("path waypoints must be finite numbers")
        if closed and np.linalg.norm(wp[-1] - wp[0]) < MIN_SEGMENT_M:
            wp = wp[:-1]
        if closed and wp.shape[0] < 3:
            raise PathError("a closed path needs at least 3 distinct waypoints")
        pts = np.vstack([wp, wp[:1]]) if closed else wp
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        if np.any(seg_len < MIN_SEGMENT_M):
            k = int(np.argmin(seg_len))
            raise PathError(f"waypoints {k + 1} and {k + 2} coincide; remove the repeated point")
        self._vertices = wp.copy()
        self._points = pts
        self._seg = seg
        self._seg_len = seg_len
        self._s = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.closed = closed
        # The same geometry as Python floats for the per-tick queries (closest point, point
        # at an arc length): on a handful of segments plain float arithmetic is much cheaper
        # than numpy dispatch, and each expression below is evaluated in the same order as
        # the array formulas, so the results are bit-identical.
        self._s_list = self._s.tolist()
        #: Per segment: (x0, y0, dx, dy, length, length^2, s_start, s_end).
        self._segments = list(zip(pts[:-1, 0].tolist(), pts[:-1, 1].tolist(), seg[:, 0].tolist(), seg[:, 1].tolist(),
                                  seg_len.tolist(), (seg_len**2).tolist(), self._s_list[:-1], self._s_list[1:]))
        self._length = self._s_list[-1]
        self._end_x, self._end_y = pts[-1].tolist()
        #: The same table as an (n, 8) float64 array, for the kernels.
        self._segment_table = np.array(self._segments, dtype=np.float64).reshape(-1, 8)

    # ------------------------------------------------------------------ builders

    @classmethod
    def triangle(cls, center_xy_m: np.ndarray, side_m: float = 3e-3, rotation_rad: float = 0.0) -> TaskPath:
        """An equilateral triangle of side ``side_m`` centred on ``center_xy_m``, counter-clockwise.

        The first vertex is at +y from the centre (rotated by ``rotation_rad``).
        """
        if not side_m > 0:
            raise PathError(f"triangle side must be positive, got {side_m}")
        r = side_m / math.sqrt(3.0)
        ang = rotation_rad + math.pi / 2 + np.array([0.0, 2.0, 4.0]) * math.pi / 3
        c = np.asarray(center_xy_m, dtype=float).reshape(2)
        return cls(c + r * np.column_stack([np.cos(ang), np.sin(ang)]), closed=True)

    @classmethod
    def from_file(cls, path: str | Path, center_xy_m: np.ndarray, closed: bool = True) -> TaskPath:
        """Read ``x_mm, y_mm`` waypoints relative to the pole from a CSV or YAML file."""
        wp_mm = read_waypoints_mm(path)
        c = np.asarray(center_xy_m, dtype=float).reshape(2)
        return cls(c + wp_mm * 1e-3, closed=closed)

    @classmethod
    def from_config(cls, cfg: TaskConfig, center_xy_m: np.ndarray, path_file: str | Path | None = None) -> TaskPath:
        """The task's path: ``path_file`` if given, else ``cfg.path`` (``"triangle"`` or a file)."""
        source = str(path_file) if path_file is not None else cfg.path
        if source == "triangle":
            return cls.triangle(center_xy_m, cfg.side_mm * 1e-3)
        return cls.from_file(source, center_xy_m, closed=cfg.closed)

    def scaled(self, factor: float) -> TaskPath:
        """The same shape scaled by ``factor`` about the centroid of its vertices (short test tasks)."""
        if not factor > 0:
            raise PathError(f"scale factor must be positive, got {factor}")
        c = self._vertices.mean(axis=0)
        return TaskPath(c + factor * (self._vertices - c), closed=self.closed)

    # ------------------------------------------------------------------ geometry

    @property
    def vertices(self) -> np.ndarray:
        """The distinct waypoints (N, 2) [m], without the closing repeat (registration region)."""
        return self._vertices.copy()

    @property
    def points(self) -> np.ndarray:
        """The polyline (M, 2) [m], ending at the start when closed."""
        return self._points.copy()

    @property
    def length_m(self) -> float:
        """Total arc length [m]."""
        return self._length

    @property
    def point_s_m(self) -> np.ndarray:
        """Arc length at each polyline point [m]."""
        return self._s.copy()

    @property
    def start_xy_m(self) -> np.ndarray:
        return self._points[0].copy()

    @property
    def end_xy_m(self) -> np.ndarray:
        return self._points[-1].copy()

    def point_at(self, s_m: float) -> np.ndarray:
        """The point at arc length ``s_m`` (clipped to [0, length]) [m]."""
        return np.array(self.point_at_xy(s_m))

    def point_at_xy(self, s_m: float) -> tuple[float, float]:
        """:meth:`point_at` as a tuple of floats (x, y) [m]."""
        s = min(max(float(s_m), 0.0), self._length)
        k = min(bisect_right(self._s_list, s) - 1, len(self._segments) - 1)
        x0, y0, sx, sy, seg_len, _, s0, _ = self._segments[k]
        u = (s - s0) / seg_len
        return x0 + u * sx, y0 + u * sy

    def tangent_at(self, s_m: float) -> np.ndarray:
        """Unit direction of the path at arc length ``s_m``."""
        s = min(max(float(s_m), 0.0), self.length_m)
        k = min(int(np.searchsorted(self._s, s, side="right")) - 1, len(self._seg) - 1)
        return self._seg[k] / self._seg_len[k]

    def closest(self, p_xy_m: np.ndarray, s_min_m: float = 0.0, s_max_m: float | None = None) -> tuple[float, np.ndarray, float]:
        """Closest point of the path to ``p_xy_m`` with arc length in [s_min, s_max].

        Returns
        -------
        (s_m, point (2,), distance_m)
        """
        px, py = np.asarray(p_xy_m, dtype=float).reshape(-1)[:2].tolist()
        s, qx, qy, d = self.closest_xy(px, py, s_min_m, s_max_m)
        return s, np.array([qx, qy]), d

    def closest_xy(self, px: float, py: float, s_min_m: float = 0.0, s_max_m: float | None = None) -> tuple[float, float, float, float]:
        """:meth:`closest` on floats: ``(s_m, x_m, y_m, distance_m)``.

        Each segment overlapping the window gives its projection of the point, clipped to
        the segment and to the window; the first nearest one wins (infinite or no distance:
        the first segment's candidate, as an argmin over all segments would pick).
        """
        s_hi = self._length if s_max_m is None else min(float(s_max_m), self._length)
        s_lo = max(float(s_min_m), 0.0)
        s_lo = min(s_lo, s_hi)
        s = self._s_list
        n = len(self._segments)
        best: tuple[float, float, float, float] | None = None
        # Segments k with s[k + 1] >= s_lo and s[k] <= s_hi, in order.
        for k in range(bisect_left(s, s_lo, 1) - 1, n):
            if s[k] > s_hi:
                break
            cand = self._candidate(k, px, py, s_lo, s_hi)
            d = cand[3]
            if d != d:  # NaN: argmin takes the first one
                return cand
            if best is None or d < best[3]:
                best = cand
        if best is None or best[3] == math.inf:
            cand = self._candidate(0, px, py, s_lo, s_hi)
            valid = s[1] >= s_lo and s[0] <= s_hi
            return cand if valid else (cand[0], cand[1], cand[2], math.inf)
        return best

    def _candidate(self, k: int, px: float, py: float, s_lo: float, s_hi: float) -> tuple[float, float, float, float]:
        """Segment ``k``'s projection of (px, py), clipped to it and to [s_lo, s_hi]: (s, x, y, distance)."""
        x0, y0, sx, sy, seg_len, seg_len_sq, s0, s1 = self._segments[k]
        u = ((px - x0) * sx + (py - y0) * sy) / seg_len_sq
        s_c = s0 + min(max(u, 0.0), 1.0) * seg_len
        s_c = min(max(s_c, max(s0, s_lo)), min(s1, s_hi))
        u_c = (s_c - s0) / seg_len
        qx, qy = x0 + u_c * sx, y0 + u_c * sy
        dx, dy = qx - px, qy - py
        return s_c, qx, qy, math.sqrt(dx * dx + dy * dy)

    def progress_of(self, p_xy_m: np.ndarray) -> float:
        """Arc length of the closest path point to ``p_xy_m`` [m] (global search)."""
        return self.closest(p_xy_m)[0]

    def tracker(self, tolerance_m: float, window_m: float = 5e-4) -> PathTracker:
        """A fresh progress tracker for one traversal."""
        return PathTracker(self, tolerance_m, window_m)

    def coverage(self, tolerance_m: float) -> PathCoverage:
        """A fresh coverage record for one trial (the progress shown to people)."""
        return PathCoverage(self, tolerance_m)


class PathTracker:
    """Monotone progress along a :class:`TaskPath` and the task's done-ness.

    Progress only moves forward, searching the closest point within ``window_m`` ahead of the
    current progress (so a closed path's end is not mistaken for its start). Vertex k counts
    as visited once progress has come within ``tolerance_m`` of it, in order; the task is done
    when every vertex has been visited and the position is within ``tolerance_m`` of the
    final point.
    """

    def __init__(self, path: TaskPath, tolerance_m: float, window_m: float = 5e-4) -> None:
        if not tolerance_m > 0:
            raise PathError(f"path tolerance must be positive, got {tolerance_m}")
        self.path = path
        self.tolerance_m = float(tolerance_m)
        self.window_m = max(float(window_m), 2.0 * self.tolerance_m)
        #: Progress [m], vertices visited (the start point counts once tracking begins there) and
        #: done (0/1), in one array that the tracking kernel (:func:`_track`) updates in place.
        self._state = np.array([0.0, 1.0, 0.0])

    @property
    def s_m(self) -> float:
        """Progress along the path [m] (monotone)."""
        return float(self._state[0])

    @s_m.setter
    def s_m(self, value: float) -> None:
        self._state[0] = value

    @property
    def visited(self) -> int:
        """Vertices visited so far, in order (the start counts)."""
        return int(self._state[1])

    @visited.setter
    def visited(self, value: int) -> None:
        self._state[1] = value

    @property
    def done(self) -> bool:
        """Every vertex visited and the position within ``tolerance_m`` of the final point."""
        return bool(self._state[2])

    @done.setter
    def done(self, value: bool) -> None:
        self._state[2] = 1.0 if value else 0.0

    def update(self, p_xy_m: np.ndarray) -> float:
        """Advance with a new position; return the progress [m]."""
        px, py = np.asarray(p_xy_m, dtype=float).reshape(-1)[:2].tolist()
        return self.update_xy(px, py)

    def update_xy(self, px: float, py: float) -> float:
        """:meth:`update` with the position as floats [m]."""
        self.look_ahead_xy(px, py, 0.0)
        return self.s_m

    def look_ahead_xy(self, px: float, py: float, lookahead_m: float) -> tuple[float, float]:
        """:meth:`update_xy`, then the path point ``lookahead_m`` ahead of the new progress (x, y) [m].

        One kernel call (:func:`_track`) for both; the path's geometry is read from its tables.
        """
        path = self.path
        return _track(px, py, self._state, self.window_m, self.tolerance_m, path._segment_table, path._s,
                      path._end_x, path._end_y, path._length, lookahead_m)

    @property
    def remaining_m(self) -> float:
        return self.path._length - self.s_m


@kernel
def _closest(px: float, py: float, segments: np.ndarray, s: np.ndarray, length: float, s_min_m: float,
             s_max_m: float) -> tuple[float, float, float, float]:
    """:meth:`TaskPath.closest_xy` on the path's tables: ``(s_m, x_m, y_m, distance_m)``, the same arithmetic."""
    s_hi = min(s_max_m, length)
    s_lo = max(s_min_m, 0.0)
    s_lo = min(s_lo, s_hi)
    n = segments.shape[0]
    k0 = 1
    while k0 < s.shape[0] and s[k0] < s_lo:  # bisect_left(s, s_lo, 1)
        k0 += 1
    found = False
    b_s, b_x, b_y, b_d = 0.0, 0.0, 0.0, math.inf
    for k in range(k0 - 1, n):
        if s[k] > s_hi:
            break
        c_s, c_x, c_y, c_d = _candidate(segments, k, px, py, s_lo, s_hi)
        if c_d != c_d:  # NaN: argmin takes the first one
            return c_s, c_x, c_y, c_d
        if not found or c_d < b_d:
            b_s, b_x, b_y, b_d = c_s, c_x, c_y, c_d
            found = True
    if not found or b_d == math.inf:
        c_s, c_x, c_y, c_d = _candidate(segments, 0, px, py, s_lo, s_hi)
        if s[1] >= s_lo and s[0] <= s_hi:
            return c_s, c_x, c_y, c_d
        return c_s, c_x, c_y, math.inf
    return b_s, b_x, b_y, b_d


@kernel
def _candidate(segments: np.ndarray, k: int, px: float, py: float, s_lo: float,
               s_hi: float) -> tuple[float, float, float, float]:
    """:meth:`TaskPath._candidate` on the segment table."""
    x0, y0, sx, sy = segments[k, 0], segments[k, 1], segments[k, 2], segments[k, 3]
    seg_len, seg_len_sq, s0, s1 = segments[k, 4], segments[k, 5], segments[k, 6], segments[k, 7]
    u = ((px - x0) * sx + (py - y0) * sy) / seg_len_sq
    s_c = s0 + min(max(u, 0.0), 1.0) * seg_len
    s_c = min(max(s_c, max(s0, s_lo)), min(s1, s_hi))
    u_c = (s_c - s0) / seg_len
    qx, qy = x0 + u_c * sx, y0 + u_c * sy
    dx, dy = qx - px, qy - py
    return s_c, qx, qy, math.sqrt(dx * dx + dy * dy)


@kernel
def _point_at(segments: np.ndarray, s: np.ndarray, length: float, s_m: float) -> tuple[float, float]:
    """:meth:`TaskPath.point_at_xy` on the path's tables."""
    s_c = min(max(s_m, 0.0), length)
    i = 0
    while i < s.shape[0] and s[i] <= s_c:  # bisect_right(s, s_c)
        i += 1
    k = min(i - 1, segments.shape[0] - 1)
    u = (s_c - segments[k, 6]) / segments[k, 4]
    return segments[k, 0] + u * segments[k, 2], segments[k, 1] + u * segments[k, 3]


@kernel
def _track(px: float, py: float, state: np.ndarray, window_m: float, tol: float, segments: np.ndarray, s: np.ndarray,
           end_x: float, end_y: float, length: float, lookahead_m: float) -> tuple[float, float]:
    """One :class:`PathTracker` update of ``state`` (s_m, visited, done) in place; the point ``lookahead_m`` ahead."""
    s_m = state[0]
    s_new = _closest(px, py, segments, s, length, s_m, s_m + window_m)[0]
    s_m = max(s_m, s_new)
    visited = int(state[1])
    n = s.shape[0]
    while visited < n and s_m >= s[visited] - tol:
        visited += 1
    if visited == n:
        dx, dy = px - end_x, py - end_y
        if math.sqrt(dx * dx + dy * dy) <= tol:
            state[2] = 1.0
    state[0] = s_m
    state[1] = visited
    return _point_at(segments, s, length, s_m + lookahead_m)


#: Arc-length bin of :class:`PathCoverage` [m] (a fraction of the 1e-4 m done tolerance).
COVERAGE_BIN_M = 5e-6
#: Positions :meth:`PathCoverage.add_xy` keeps before counting them in one kernel call.
_COVERAGE_PENDING = 256


class PathCoverage:
    """Monotone arc-length coverage of a :class:`TaskPath`: the progress of a trial.

    A point of the path counts as covered once the lens has come within ``tolerance_m`` of
    it (laterally); :attr:`fraction` is the covered share of the path's arc length, on bins
    of :data:`COVERAGE_BIN_M`. It never decreases, it grows only where the lens has been, and
    it does not depend on who drives (the simulated operator, a person at the keyboard): a
    lens resting at the start covers the path within the tolerance of it (about 2 % of the
    3 mm triangle), never the whole closing segment that a nearest-point parameter gives.
    :attr:`complete` is every bin covered with the lens back within ``tolerance_m`` of the
    path's end: the path was completed.
    """

    def __init__(self, path: TaskPath, tolerance_m: float, bin_m: float = COVERAGE_BIN_M) -> None:
        if not tolerance_m > 0:
            raise PathError(f"path tolerance must be positive, got {tolerance_m}")
        self.path = path
        self.tolerance_m = float(tolerance_m)
        self._n = max(1, math.ceil(path.length_m / bin_m))
        self._bin_m = path.length_m / self._n
        self._covered = np.zeros(self._n, dtype=np.uint8)
        self._count = 0
        self._complete = False
        #: Positions given to :meth:`add_xy` and not yet counted (x, y, x, y, ...) [m].
        self._pending: list[float] = []
        self._one = np.zeros(2)  # update_xy's position, for the kernel

    @property
    def complete(self) -> bool:
        """Every bin covered, with the lens back within ``tolerance_m`` of the path's end."""
        if self._pending:
            self._flush()
        return self._complete

    @property
    def fraction(self) -> float:
        """Covered share of the path's arc length, in [0, 1]."""
        if self._pending:
            self._flush()
        return self._count / self._n

    @property
    def covered_m(self) -> float:
        """Covered arc length [m]."""
        if self._pending:
            self._flush()
        return self._count * self._bin_m

    def update(self, p_xy_m: np.ndarray) -> float:
        """Add the lens position (x, y) [m]; return :attr:`fraction`."""
        px, py = np.asarray(p_xy_m, dtype=float).reshape(-1)[:2].tolist()
        return self.update_xy(px, py)

    def update_xy(self, px: float, py: float) -> float:
        """:meth:`update` on floats."""
        if self._pending:
            self._flush()
        one = self._one
        one[0], one[1] = px, py
        path = self.path
        self._count, self._complete = _cover(one, path._segment_table, self.tolerance_m, self._bin_m, self._covered,
                                             self._count, self._complete, path._end_x, path._end_y)
        return self._count / self._n

    def add_xy(self, px: float, py: float) -> None:
        """Add the lens position (x, y) [m] without reading the coverage back.

        The positions are counted in order, ``_COVERAGE_PENDING`` at a time in one kernel call
        or as soon as :attr:`fraction`, :attr:`covered_m` or :attr:`complete` is read: the same
        coverage as :meth:`update_xy` at every position, for a loop that reads it rarely.
        """
        pending = self._pending
        pending.append(px)
        pending.append(py)
        if len(pending) >= 2 * _COVERAGE_PENDING:
            self._flush()

    def _flush(self) -> None:
        path = self.path
        self._count, self._complete = _cover(np.array(self._pending), path._segment_table, self.tolerance_m,
                                             self._bin_m, self._covered, self._count, self._complete,
                                             path._end_x, path._end_y)
        self._pending.clear()


@kernel
def _cover(points_xy: np.ndarray, segments: np.ndarray, tol: float, bin_m: float, covered: np.ndarray, count: int,
           complete: bool, end_x: float, end_y: float) -> tuple[int, bool]:
    """Count the positions ``points_xy`` (x, y, x, y, ...) in order: mark the bins of ``covered`` within
    ``tol`` of each on each segment; return the new count of covered bins and completeness.

    ``segments`` rows are (x0, y0, dx, dy, length, length^2, s_start, s_end) (``TaskPath._segments``).
    """
    tol2 = tol * tol
    n = covered.shape[0]
    for m in range(points_xy.shape[0] // 2):
        px, py = points_xy[2 * m], points_xy[2 * m + 1]
        for k in range(segments.shape[0]):
            x0, y0, sx, sy = segments[k, 0], segments[k, 1], segments[k, 2], segments[k, 3]
            seg_len, s0 = segments[k, 4], segments[k, 6]
            dx, dy = px - x0, py - y0
            u = (dx * sx + dy * sy) / seg_len  # along the segment [m]
            if u < -tol or u > seg_len + tol:
                continue
            h2 = dx * dx + dy * dy - u * u  # squared distance from the segment's line
            if h2 > tol2:
                continue
            half = math.sqrt(max(tol2 - h2, 0.0))
            lo, hi = s0 + max(u - half, 0.0), s0 + min(u + half, seg_len)
            i0 = max(0, math.ceil(lo / bin_m - 0.5))
            i1 = min(n - 1, math.floor(hi / bin_m - 0.5))
            for i in range(i0, i1 + 1):
                if covered[i] == 0:
                    covered[i] = 1
                    count += 1
        if count == n and not complete:
            ex, ey = px - end_x, py - end_y
            complete = ex * ex + ey * ey <= tol2
    return count, complete


def read_waypoints_mm(path: str | Path) -> np.ndarray:
    """Read a waypoints file into an (N, 2) array of ``x_mm, y_mm``.

    CSV: two columns, optionally with a header ``x_mm,y_mm``. YAML: a list of
    ``{x_mm, y_mm}`` mappings or ``[x, y]`` pairs, optionally under a ``waypoints`` key.
    """
    p = Path(path)
    if not p.is_file():
        raise PathError(f"waypoints file {str(path)!r} not found; give a CSV or YAML file of x_mm, y_mm, or use 'triangle'")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PathError(f"waypoints file {p}: cannot read ({exc})") from None
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        rows = _rows_from_yaml(p, text)
    elif suffix in (".csv", ".txt", ""):
        rows = _rows_from_csv(p, text)
    else:
        raise PathError(f"waypoints file {p}: unknown type {suffix!r}; use .csv or .yaml")
    wp = np.array(rows, dtype=float).reshape(-1, 2)
    if wp.shape[0] < 2:
        raise PathError(f"waypoints file {p}: needs at least 2 waypoints, found {wp.shape[0]}")
    if not np.all(np.isfinite(wp)):
        raise PathError(f"waypoints file {p}: waypoints must be finite numbers")
    far = np.abs(wp).max()
    if far > MAX_WAYPOINT_MM:
        raise PathError(f"waypoints file {p}: a waypoint is {far:.3g} mm from the pole; keep |x|, |y| <= {MAX_WAYPOINT_MM} mm (mm, relative to the pole)")
    return wp


def _number(p: Path, where: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise PathError(f"waypoints file {p}: {where}: expected a number, got {value!r}")
    try:
        return float(value)
    except ValueError:
        raise PathError(f"waypoints file {p}: {where}: expected a number, got {value!r}") from None


def _rows_from_csv(p: Path, text: str) -> list[tuple[float, float]]:
    rows: list[tuple[float, float]] = []
    reader = csv.reader(io.StringIO(text))
    first = True
    for lineno, rec in enumerate(reader, start=1):
        cells = [c.strip() for c in rec if c.strip() != ""]
        if not cells or cells[0].startswith("#"):
            continue
        if first:
            first = False
            if [c.lower() for c in cells] == ["x_mm", "y_mm"]:
                continue
        if len(cells) != 2:
            raise PathError(f"waypoints file {p}: line {lineno}: expected 2 columns x_mm,y_mm, got {len(cells)}")
        rows.append((_number(p, f"line {lineno}", cells[0]), _number(p, f"line {lineno}", cells[1])))
    return rows


def _rows_from_yaml(p: Path, text: str) -> list[tuple[float, float]]:
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise PathError(f"waypoints file {p}: malformed YAML{where}") from None
    if isinstance(data, dict):
        if "waypoints" not in data:
            raise PathError(f"waypoints file {p}: expected a list of waypoints or a 'waypoints' key")
        data = data["waypoints"]
    if not isinstance(data, list):
        raise PathError(f"waypoints file {p}: expected a list of {{x_mm, y_mm}} waypoints")
    rows: list[tuple[float, float]] = []
    for i, item in enumerate(data, start=1):
        if isinstance(item, dict):
            missing = {"x_mm", "y_mm"} - set(item)
            if missing:
                raise PathError(f"waypoints file {p}: waypoint {i}: missing {', '.join(sorted(missing))}")
            extra = set(item) - {"x_mm", "y_mm"}
            if extra:
                raise PathError(f"waypoints file {p}: waypoint {i}: unknown key {sorted(extra)[0]!r}; use x_mm, y_mm")
            rows.append((_number(p, f"waypoint {i}", item["x_mm"]), _number(p, f"waypoint {i}", item["y_mm"])))
        elif isinstance(item, (list, tuple)) and len(item) == 2:
            rows.append((_number(p, f"waypoint {i}", item[0]), _number(p, f"waypoint {i}", item[1])))
        else:
            raise PathError(f"waypoints file {p}: waypoint {i}: expected {{x_mm, y_mm}} or [x, y], got {item!r}")
    return rows
