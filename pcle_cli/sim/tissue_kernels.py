"""Compiled kernels of the retina (:mod:`pcle_cli.sim.tissue`): height, slope and the clearance ray query.

The surface hands its Fourier modes over as one array ``modes`` (4, n): rows ``kx``, ``ky``,
``phi`` and the amplitudes ``coef``; and its scalars as ``params`` (see :data:`P_RADIUS` ...).
The relief is ``sum_i coef_i cos(kx_i x + ky_i y + phi_i)``, summed mode by mode in order;
everything else is the Python code it replaces, operation for operation (IEEE order, no fused
multiply-adds, see :mod:`pcle_cli.jit`), so values agree with it to rounding (the order of the
mode sums differs from numpy's dot products by ~1e-16 relative).
"""

from __future__ import annotations

import math

import numpy as np

from pcle_cli.jit import kernel

#: Offsets in ``params``: inner radius, the bound on |relief| plus 1e-6 m (the ray's margin), the
#: largest lateral step between bracketing samples, 1.0 for the sphere (0.0: plane), the root's tolerance.
P_RADIUS, P_MARGIN, P_STEP, P_SPHERE, P_XTOL = 0, 1, 2, 3, 4
P_SIZE = 5


@kernel
def height_slope(modes: np.ndarray, params: np.ndarray, x: float, y: float) -> tuple[float, float, float]:  # pragma: no cover
    """Height ``f(x, y)`` and its gradient ``(df/dx, df/dy)`` at one point."""
    radius = params[P_RADIUS]
    if params[P_SPHERE] != 0.0:
        s2 = radius * radius - x * x - y * y
        if s2 > 0.0:
            sq = math.sqrt(s2)
            base, bx, by = -sq, x / sq, y / sq
        else:
            base, bx, by = 0.0, 0.0, 0.0
    else:
        base, bx, by = -radius, 0.0, 0.0
    h = 0.0
    sx = 0.0
    sy = 0.0
    for i in range(modes.shape[1]):
        kx = modes[0, i]
        ky = modes[1, i]
        arg = kx * x + ky * y + modes[2, i]
        c = modes[3, i]
        h += math.cos(arg) * c
        sn = math.sin(arg) * c
        sx += sn * kx
        sy += sn * ky
    return base + h, bx - sx, by - sy


@kernel
def height(modes: np.ndarray, params: np.ndarray, x: float, y: float) -> float:  # pragma: no cover - compiled
    """Height ``f(x, y)`` at one point (the same value as :func:`height_slope`'s)."""
    radius = params[P_RADIUS]
    if params[P_SPHERE] != 0.0:
        s2 = radius * radius - x * x - y * y
        base = -math.sqrt(s2) if s2 > 0.0 else 0.0
    else:
        base = -radius
    h = 0.0
    for i in range(modes.shape[1]):
        h += math.cos(modes[0, i] * x + modes[1, i] * y + modes[2, i]) * modes[3, i]
    return base + h


@kernel
def newton_root(modes: np.ndarray, params: np.ndarray, ox: float, oy: float, oz: float, dx: float, dy: float,
                dz: float, t_lo: float, t_hi: float, g_lo: float, h: float, hx: float, hy: float) -> float:  # pragma: no cover
    """Root of ``g(t) = oz + t dz - f(ox + t dx, oy + t dy)`` in ``[t_lo, t_hi]`` (``g(t_lo) = g_lo != 0``)
    by Newton steps kept inside the bracket (bisection when a step leaves it), to ``P_XTOL``.

    ``(h, hx, hy)`` is the height and slope at the ray point ``t_lo`` (the first guess: where the
    ray meets the tangent plane there). A point at the (x, y) of the last evaluation reuses it
    (a vertical ray's steps all fall on its origin's (x, y)).
    """
    xtol = params[P_XTOL]
    t = t_lo
    mx = ox + t * dx
    my = oy + t * dy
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
        if t_lo <= t_new <= t_hi and abs(t_new - t) < xtol:
            return t_new
        if not (t_lo < t_new < t_hi):
            t_new = 0.5 * (t_lo + t_hi)
        if t_hi - t_lo < xtol:
            return t_new
        t = t_new
        x = ox + t * dx
        y = oy + t * dy
        if not (x == mx and y == my):
            h, hx, hy = height_slope(modes, params, x, y)
            mx, my = x, y
    return t


@kernel
def signed_ray(modes: np.ndarray, params: np.ndarray, ox: float, oy: float, oz: float, dx: float, dy: float,
               dz: float) -> float:  # pragma: no cover - compiled
    """Signed distance along ``(dx, dy, dz)`` (normalised here) from the eye-frame origin to the retina.

    :meth:`RetinaSurface.signed_ray_distance` when the ray needs one bracket (its lateral advance
    over the whole ray is at most ``P_STEP``: the optical axis near the vertical): ``+-inf`` on a
    miss, ``-0.0`` on the surface. ``nan`` asks the caller for the sampled path (a slanted ray,
    a zero or non-finite direction, a non-finite origin).
    """
    h0, hx0, hy0 = height_slope(modes, params, ox, oy)
    g0 = oz - h0
    if g0 == 0.0:
        return -0.0
    above = g0 > 0.0
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not math.isfinite(norm) or norm == 0.0:
        return math.nan
    dx = dx / norm
    dy = dy / norm
    dz = dz / norm
    if not above:
        dx, dy, dz = -dx, -dy, -dz
    radius = params[P_RADIUS]
    margin = params[P_MARGIN]
    cap = math.hypot(ox, oy) + abs(oz) + 4.0 * radius
    if above and dz < 0.0:
        t_max = min(cap, (oz - (-radius - margin)) / -dz)
    elif not above and dz > 0.0:
        z_top = (0.0 if params[P_SPHERE] != 0.0 else -radius) + margin
        t_max = min(cap, max(z_top - oz, 0.0) / dz)
    else:
        t_max = cap
    lateral = math.hypot(dx, dy)
    if not lateral * t_max <= params[P_STEP]:
        return math.nan
    # the samples t = 0 (g0, of the sign of ``above``) and t = t_max
    x1 = ox + t_max * dx
    y1 = oy + t_max * dy
    h1 = h0 if (x1 == ox and y1 == oy) else height(modes, params, x1, y1)
    g1 = oz + t_max * dz - h1
    if not (g1 <= 0.0 if above else g1 >= 0.0):
        return math.inf if above else -math.inf
    if g1 == 0.0:
        t = t_max
    else:
        t = newton_root(modes, params, ox, oy, oz, dx, dy, dz, 0.0, t_max, g0, h0, hx0, hy0)
    return t if above else -t


@kernel
def signed_ray_base(modes: np.ndarray, params: np.ndarray, origin: np.ndarray, center: np.ndarray,
                    direction: np.ndarray) -> float:  # pragma: no cover - compiled
    """:func:`signed_ray` from a base-frame origin (3,) with the eye centre at ``center`` (3,)."""
    return signed_ray(modes, params, origin[0] - center[0], origin[1] - center[1], origin[2] - center[2],
                      direction[0], direction[1], direction[2])


@kernel
def signed_ray_kin(modes: np.ndarray, params: np.ndarray, kin: np.ndarray, p_at: int, r_at: int,
                   center: np.ndarray) -> float:  # pragma: no cover - compiled
    """:func:`signed_ray` along the optical axis of a lens pose held in a kinematics buffer: the
    position at ``kin[p_at:p_at + 3]``, the rotation (row-major) at ``kin[r_at:r_at + 9]``, whose
    column 2 is the axis; the eye centre at ``center`` (3,)."""
    return signed_ray(modes, params, kin[p_at] - center[0], kin[p_at + 1] - center[1], kin[p_at + 2] - center[2],
                      kin[r_at + 2], kin[r_at + 5], kin[r_at + 8])
