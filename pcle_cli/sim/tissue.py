"""The analytic retina: the inner bottom of the eye phantom with a seeded, uneven relief.

The surface is a height field in the **eye frame** (origin at the eye centre, z up, axes
parallel to the robot base frame)::

    z = f(x, y) = base(x, y) + r(x, y)

``base`` is the lower inner hemisphere of radius ``R`` (``-sqrt(R^2 - x^2 - y^2)``, held at
the equator height 0 outside the disc so that sideways rays still meet the wall) or, in
``plane`` mode, the plane ``z = -R`` through the posterior pole. The relief ``r`` is a
Gaussian random field drawn as a sum of random Fourier modes (Rahimi and Recht's random
features): ``r = s sqrt(2/N) sum_i cos(k_i . (x, y) + phi_i)`` with ``k_i ~ N(0, I / l^2)``
and ``phi_i ~ U(0, 2 pi)``, whose covariance tends to ``s^2 exp(-d^2 / (2 l^2))``; ``s`` is
half the profile amplitude, so peaks reach about +-amplitude. Everything is smooth and has
an analytic gradient, so normals and ray intersections are exact.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.profile import EyeConfig, TissueConfig
from pcle_cli.sim import tissue_kernels as tk

#: Absolute tolerance of the ray-surface root, metres (the contract asks for < 0.1 um).
RAY_XTOL_M = 1e-12

#: Largest lateral advance between two bracketing samples, as a fraction of the correlation length.
_LATERAL_STEP_FRACTION = 1.0 / 16.0

#: Largest number of bracketing samples along one ray.
_MAX_SAMPLES = 8192


class RetinaSurface:
    """The retina height field ``z = f(x, y)`` in the eye frame (metres).

    Parameters
    ----------
    radius_m
        Inner radius of the phantom (its pole lies at ``z = -radius_m`` before relief).
    amplitude_m
        Relief amplitude (about the peak value; the standard deviation is half of it).
    correlation_length_m
        Correlation length of the relief.
    rng
        Seeded generator that draws the Fourier modes.
    n_modes
        Number of Fourier modes.
    shape
        ``"sphere"`` (inner lower hemisphere) or ``"plane"`` (the plane through the pole).
    """

    def __init__(
        self,
        radius_m: float,
        amplitude_m: float,
        correlation_length_m: float,
        rng: np.random.Generator,
        n_modes: int = 48,
        shape: str = "sphere",
    ) -> None:
        if shape not in ("sphere", "plane"):
            raise ValueError(f"shape must be 'sphere' or 'plane', got {shape!r}")
        self.radius_m = float(radius_m)
        self.amplitude_m = float(amplitude_m)
        self.correlation_length_m = float(correlation_length_m)
        self.shape = shape
        k = rng.normal(0.0, 1.0 / correlation_length_m, size=(n_modes, 2))
        self._kx = np.ascontiguousarray(k[:, 0])
        self._ky = np.ascontiguousarray(k[:, 1])
        self._phi = rng.uniform(0.0, 2.0 * math.pi, size=n_modes)
        sigma_m = 0.5 * amplitude_m
        self._coef = np.full(n_modes, sigma_m * math.sqrt(2.0 / n_modes))
        #: A strict bound on |r(x, y)|: the sum of the mode amplitudes.
        self.relief_bound_m = float(np.sum(np.abs(self._coef)))
        #: The last one-point height and slope ``(x, y, (h, hx, hy))``: a vertical ray's samples
        #: and Newton steps all fall on its origin's (x, y), so most evaluations repeat the last.
        self._slope_memo: tuple[float, float, tuple[float, float, float]] = (math.nan, math.nan, (0.0, 0.0, 0.0))
        # The kernels' view of the surface (pcle_cli.sim.tissue_kernels): the modes as one array
        # (kx, ky, phi, coef) and the scalars, fixed at setup.
        self._modes = np.ascontiguousarray(np.stack([self._kx, self._ky, self._phi, self._coef]))
        self._modes.flags.writeable = False
        step = _LATERAL_STEP_FRACTION * self.correlation_length_m
        if shape == "sphere":
            step = min(step, 0.02 * self.radius_m)
        params = np.zeros(tk.P_SIZE)
        params[tk.P_RADIUS] = self.radius_m
        params[tk.P_MARGIN] = self.relief_bound_m + 1e-6
        params[tk.P_STEP] = step
        params[tk.P_SPHERE] = 1.0 if shape == "sphere" else 0.0
        params[tk.P_XTOL] = RAY_XTOL_M
        params.flags.writeable = False
        self._params = params

    @classmethod
    def from_config(cls, eye: EyeConfig, tissue: TissueConfig, rng: np.random.Generator) -> RetinaSurface:
        """Build the retina of the profile's eye phantom."""
        radius_m = 0.5e-3 * eye.outer_diameter_mm - 1e-3 * eye.wall_mm
        return cls(
            radius_m=radius_m,
            amplitude_m=tissue.relief_amplitude_um * 1e-6,
            correlation_length_m=tissue.correlation_length_mm * 1e-3,
            rng=rng,
            n_modes=tissue.n_modes,
            shape=tissue.surface,
        )

    # ------------------------------------------------------------------ height field

    def relief(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        """The relief ``r(x, y)`` alone (broadcast over arrays)."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        arg = np.multiply.outer(x, self._kx) + np.multiply.outer(y, self._ky) + self._phi
        return np.cos(arg) @ self._coef

    def _base(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Base surface height and its gradient."""
        if self.shape == "plane":
            z = np.full(np.broadcast(x, y).shape, -self.radius_m)
            return z, np.zeros_like(z), np.zeros_like(z)
        s2 = self.radius_m**2 - x * x - y * y
        inside = s2 > 0.0
        s = np.sqrt(np.where(inside, s2, 1.0))
        z = np.where(inside, -s, 0.0)
        gx = np.where(inside, x / s, 0.0)
        gy = np.where(inside, y / s, 0.0)
        return z, gx, gy

    def height(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64] | float:
        """Surface height ``z = f(x, y)`` in the eye frame (vectorised; a float for scalars)."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        z = self._base(x, y)[0] + self.relief(x, y)
        return float(z) if z.ndim == 0 else z

    def gradient(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        """``(df/dx, df/dy)`` stacked on the last axis (shape ``(..., 2)``)."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        _, gx, gy = self._base(x, y)
        arg = np.multiply.outer(x, self._kx) + np.multiply.outer(y, self._ky) + self._phi
        sn = np.sin(arg) * self._coef
        gx = gx - sn @ self._kx
        gy = gy - sn @ self._ky
        return np.stack([gx, gy], axis=-1)

    def normal(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        """Unit normal pointing out of the tissue (towards the eye centre), shape ``(..., 3)``."""
        g = self.gradient(x_m, y_m)
        n = np.concatenate([-g, np.ones(g.shape[:-1] + (1,))], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def signed_height(self, point_eye: ArrayLike) -> float:
        """``z - f(x, y)`` of a point: positive above the tissue (in the eye's free space)."""
        p = np.asarray(point_eye, dtype=float).reshape(3)
        return float(p[2]) - self._height_scalar(float(p[0]), float(p[1]))

    # ------------------------------------------------------------------ rays

    def _height_scalar(self, x: float, y: float) -> float:
        """Fast path of :meth:`height` for one point (the root finder's inner loop; compiled)."""
        mx, my, hs = self._slope_memo
        if x == mx and y == my and x != 0.0 and y != 0.0:  # the same bits (no signed zeros, no NaN)
            return hs[0]  # the same value: the kernels compute the height alike
        return tk.height(self._modes, self._params, x, y)

    def _height_slope_scalar(self, x: float, y: float) -> tuple[float, float, float]:
        """Height and its gradient at one point (for the safeguarded Newton root finder; compiled)."""
        mx, my, hs = self._slope_memo
        if x == mx and y == my and x != 0.0 and y != 0.0:  # the same bits (no signed zeros, no NaN)
            return hs
        hs = tk.height_slope(self._modes, self._params, x, y)
        self._slope_memo = (x, y, hs)
        return hs

    def _newton_root(self, o: NDArray[np.float64], d: NDArray[np.float64], t_lo: float, t_hi: float,
                     g_lo: float, slope_lo: tuple[float, float, float] | None = None) -> float:
        """Root of ``g`` in the bracket ``[t_lo, t_hi]`` by Newton steps kept inside the bracket
        (bisection when a step leaves it); converges to :data:`RAY_XTOL_M` in a few steps for
        the smooth relief, where Brent's method needs a dozen evaluations. ``slope_lo`` is
        :meth:`_height_slope_scalar` at the ray point ``t_lo``, when the caller has it."""
        ox, oy, oz = float(o[0]), float(o[1]), float(o[2])
        dx, dy, dz = float(d[0]), float(d[1]), float(d[2])
        t = t_lo + (t_hi - t_lo) * 0.5 if g_lo == 0.0 else t_lo
        # first guess: where the ray meets the tangent plane at the start point
        if slope_lo is not None and g_lo != 0.0:
            h, hx, hy = slope_lo
        else:
            h, hx, hy = self._height_slope_scalar(ox + t * dx, oy + t * dy)
        for _ in range(60):
            g = oz + t * dz - h
            dg = dz - (hx * dx + hy * dy)
            if (g > 0.0) == (g_lo > 0.0):
                t_lo = t
            else:
                t_hi = t
            if g == 0.0:
                return t
            t_new = t - g / dg if dg != 0.0 else math.nan
            if t_lo <= t_new <= t_hi and abs(t_new - t) < RAY_XTOL_M:
                return t_new
            if not (t_lo < t_new < t_hi):
                t_new = 0.5 * (t_lo + t_hi)
            if t_hi - t_lo < RAY_XTOL_M:
                return t_new
            t = t_new
            h, hx, hy = self._height_slope_scalar(ox + t * dx, oy + t * dy)
        return t

    def _g(self, t: NDArray[np.float64] | float, o: NDArray[np.float64], d: NDArray[np.float64]) -> NDArray[np.float64] | float:
        """Height of the ray point above the surface at ray parameter ``t``."""
        if np.ndim(t) == 0:
            t = float(t)
            return float(o[2]) + t * float(d[2]) - self._height_scalar(float(o[0]) + t * float(d[0]), float(o[1]) + t * float(d[1]))
        x = o[0] + t * d[0]
        y = o[1] + t * d[1]
        return o[2] + t * d[2] - self.height(x, y)

    def _t_max(self, o: NDArray[np.float64], d: NDArray[np.float64], above: bool) -> float:
        """A ray parameter beyond which the ray cannot cross the surface any more."""
        cap = float(np.hypot(o[0], o[1]) + abs(o[2]) + 4.0 * self.radius_m)
        margin = self.relief_bound_m + 1e-6
        if above and d[2] < 0.0:
            return min(cap, (o[2] - (-self.radius_m - margin)) / -d[2])
        if not above and d[2] > 0.0:
            z_top = (-self.radius_m if self.shape == "plane" else 0.0) + margin
            return min(cap, max(z_top - o[2], 0.0) / d[2])
        return cap

    def _crossing(self, o: NDArray[np.float64], d: NDArray[np.float64], above: bool,
                  start: tuple[float, tuple[float, float, float]] | None = None) -> float:
        """First ``t > 0`` where ``z_ray - f`` changes from its sign at ``t = 0``.

        ``start`` is ``(g(0), height and slope at the origin)`` when the caller has them.
        """
        t_max = self._t_max(o, d, above)
        lateral = math.hypot(d[0], d[1])
        step = _LATERAL_STEP_FRACTION * self.correlation_length_m
        if self.shape == "sphere":
            step = min(step, 0.02 * self.radius_m)
        n = 1 if lateral * t_max <= step else int(min(_MAX_SAMPLES, math.ceil(lateral * t_max / step)))
        if n == 1:
            ts = np.array([0.0, t_max])
            gs = np.array([self._g(0.0, o, d) if start is None else start[0], self._g(t_max, o, d)])
        else:
            ts = np.linspace(0.0, t_max, n + 1)
            gs = np.asarray(self._g(ts, o, d))
        crossed = np.nonzero(gs <= 0.0 if above else gs >= 0.0)[0]
        if crossed.size == 0:
            return math.inf
        j = int(crossed[0])
        if gs[j] == 0.0 or j == 0:
            return float(ts[j])
        if n == 1:  # one bracket over the whole ray: safeguarded Newton (same tolerance, fewer calls)
            return self._newton_root(o, d, float(ts[j - 1]), float(ts[j]), float(gs[j - 1]),
                                     None if start is None else start[1])
        from scipy.optimize import brentq  # rare (slanted rays); imported here for start-up cost

        return float(brentq(self._g, ts[j - 1], ts[j], args=(o, d), xtol=RAY_XTOL_M, rtol=4.0 * np.finfo(float).eps, maxiter=200))

    @staticmethod
    def _unit(direction: ArrayLike) -> NDArray[np.float64]:
        d = np.asarray(direction, dtype=float).reshape(3)
        norm = math.sqrt(d.dot(d))  # np.linalg.norm of a 1-D vector: sqrt of the same BLAS dot
        if not math.isfinite(norm) or norm == 0.0:
            raise ValueError("direction must be a non-zero finite vector")
        return d / norm

    def ray_distance(self, origin_eye: ArrayLike, direction_eye: ArrayLike) -> float:
        """Distance along the unit ``direction_eye`` from ``origin_eye`` to the surface.

        The origin should lie above the tissue (``signed_height > 0``); returns 0.0 when it
        lies on or below it and ``inf`` when the ray misses. The ray is sampled so that it
        advances at most 1/16 of a correlation length sideways between samples, the first
        sign change of ``z_ray - f`` is bracketed, and Brent's method refines the root to
        :data:`RAY_XTOL_M`.
        """
        o = np.asarray(origin_eye, dtype=float).reshape(3)
        d = self._unit(direction_eye)
        if float(self._g(0.0, o, d)) <= 0.0:
            return 0.0
        return self._crossing(o, d, above=True)

    def signed_ray_distance(self, origin_eye: ArrayLike, direction_eye: ArrayLike) -> float:
        """Signed distance along the unit ``direction_eye`` to the retina (one query for a clearance).

        Positive from an origin above the tissue (:meth:`ray_distance`); from an origin on or
        below it, minus the distance back along the ray to where it leaves the tissue
        (:meth:`ray_distance_from_below` along ``-direction``); ``inf`` on a miss. The height
        and slope at the origin are computed once and shared by the steps. A ray that needs
        one bracket (the optical axis near the vertical) is one compiled call
        (:func:`~pcle_cli.sim.tissue_kernels.signed_ray`: the bracket and the safeguarded
        Newton root); a slanted ray takes the sampled brackets.
        """
        o = np.asarray(origin_eye, dtype=float).reshape(3)
        ox, oy, oz = o.tolist()
        d3 = np.asarray(direction_eye, dtype=float).reshape(3).tolist()
        t = tk.signed_ray(self._modes, self._params, ox, oy, oz, d3[0], d3[1], d3[2])
        if t == t:  # one bracket, compiled (nan: the sampled path below)
            return t
        return self._signed_ray_sampled(o, direction_eye)

    def _signed_ray_sampled(self, o: NDArray[np.float64], direction_eye: ArrayLike) -> float:
        """:meth:`signed_ray_distance` in Python: the one-bracket path, else the sampled brackets."""
        ox, oy, oz = o.tolist()
        slope0 = self._height_slope_scalar(ox, oy)
        g0 = oz - slope0[0]
        if g0 == 0.0:
            return -0.0
        above = g0 > 0.0
        d = self._unit(direction_eye)
        if not above:
            d = -d
        t = self._crossing_one_bracket(ox, oy, oz, d.tolist(), above, g0, slope0)
        if t is None:  # a slanted ray: sampled brackets
            t = self._crossing(o, d, above, (g0, slope0))
        return t if above else -t

    def _crossing_one_bracket(self, ox: float, oy: float, oz: float, d: list[float], above: bool, g0: float,
                              slope0: tuple[float, float, float]) -> float | None:
        """:meth:`_crossing` on Python floats when the ray needs one bracket (``n == 1``), else ``None``.

        The same values as :meth:`_crossing` (the same IEEE operations; the two-sample bracket
        and its first sign change decided by comparisons), without its small arrays.
        """
        dx, dy, dz = d
        # _t_max
        cap = float(np.hypot(ox, oy) + abs(oz) + 4.0 * self.radius_m)
        margin = self.relief_bound_m + 1e-6
        if above and dz < 0.0:
            t_max = min(cap, (oz - (-self.radius_m - margin)) / -dz)
        elif not above and dz > 0.0:
            z_top = (-self.radius_m if self.shape == "plane" else 0.0) + margin
            t_max = min(cap, max(z_top - oz, 0.0) / dz)
        else:
            t_max = cap
        t_max = float(t_max)
        lateral = math.hypot(dx, dy)
        step = _LATERAL_STEP_FRACTION * self.correlation_length_m
        if self.shape == "sphere":
            step = min(step, 0.02 * self.radius_m)
        if not lateral * t_max <= step:
            return None
        # the samples t = 0 (g0, of the sign of ``above``) and t = t_max
        g1 = oz + t_max * dz - self._height_scalar(ox + t_max * dx, oy + t_max * dy)
        if not (g1 <= 0.0 if above else g1 >= 0.0):
            return math.inf
        if g1 == 0.0:
            return t_max
        return self._newton_root(np.array([ox, oy, oz]), np.array(d), 0.0, t_max, g0, slope0)

    def ray_distance_from_below(self, origin_eye: ArrayLike, direction_eye: ArrayLike) -> float:
        """Like :meth:`ray_distance` for an origin inside the tissue: distance to where the ray leaves it."""
        o = np.asarray(origin_eye, dtype=float).reshape(3)
        d = self._unit(direction_eye)
        if float(self._g(0.0, o, d)) >= 0.0:
            return 0.0
        return self._crossing(o, d, above=False)
