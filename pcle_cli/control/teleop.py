"""Teleoperation from the MTM to the SHER (paper §III-A): tracking error and clutch.

Frames. ``R_mtm_sher`` is the paper's ``R_MTM-SHER``, the orientation mapping between the
two base frames, taken as the orientation of the SHER base expressed in the MTM base, so
that ``R_mtm_sher^-1 @ v_mtm`` is the MTM-base vector ``v_mtm`` in SHER-base coordinates.

Tracking error (the paper's equations, relative position and absolute orientation)::

    eps   = beta R_mtm_sher^-1 (p_MTM - p_MTM,0) - (p_SHER - p_SHER,0)
    theta = Rodrigues[R_SHER^-1 R_mtm_sher^-1 R_MTM]

The paper's ``theta`` is the rotation from the probe to the commanded orientation in the
*probe* frame; the paper also says every teleop variable is in the SHER base. pcle
returns the same rotation expressed in the SHER base (``R_SHER theta``, same axis as a
physical direction, same angle) by default, so that ``theta/dt`` is a base-frame angular
velocity as the QP needs; ``frame="tool"`` gives the literal probe-frame vector.

Clutch (pedal), as the dVRK teleoperation: while pressed the SHER holds (zero error) and
the MTM moves freely; on release both anchors ``p_MTM,0`` and ``p_SHER,0`` are re-taken,
so motion resumes relative to where the two arms are at release.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pcle_cli.control.floats import floats3 as _floats3
from pcle_cli.control.floats import rotate3 as _rotate3
from pcle_cli.control.spatial import is_rotation, rodrigues
from pcle_cli.jit import kernel

Array = NDArray[np.float64]
_I3 = np.eye(3)
_F64 = np.dtype(np.float64)


def _vec3(v: ArrayLike) -> Array:
    return np.asarray(v, dtype=float).reshape(3).copy()


def _arr(v: ArrayLike, shape: tuple[int, ...]) -> Array:
    """``v`` as a float64 array of ``shape`` for a kernel (the array itself when it already is one)."""
    if type(v) is np.ndarray and v.dtype is _F64 and v.shape == shape:
        return v
    return np.asarray(v, dtype=float).reshape(shape)


@kernel
def _rotation_error(R_sher: Array, R_inv: Array, R_mtm: Array,
                    E: Array) -> tuple[bool, float, float, float]:  # pragma: no cover - compiled
    """``R_err = (R_SHER^T R^-1) R_MTM`` into ``E`` (9,) and its rotation vector by the closed form.

    The products in the order written in the Python form. Returns ``(outside, w0, w1, w2)``:
    ``outside`` when ``R_err`` is outside the closed form's range (near pi, or not a rotation);
    the vector is then not computed (zeros).
    """
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            A[i, j] = R_sher[0, i] * R_inv[0, j] + R_sher[1, i] * R_inv[1, j] + R_sher[2, i] * R_inv[2, j]
    for i in range(3):
        for j in range(3):
            E[3 * i + j] = A[i, 0] * R_mtm[0, j] + A[i, 1] * R_mtm[1, j] + A[i, 2] * R_mtm[2, j]
    c = 0.5 * (E[0] + E[4] + E[8] - 1.0)
    if not (-0.99 < c <= 1.0 + 1e-12):
        return True, 0.0, 0.0, 0.0
    w0 = 0.5 * (E[7] - E[5])
    w1 = 0.5 * (E[2] - E[6])
    w2 = 0.5 * (E[3] - E[1])
    s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if s >= 1e-12:
        f = math.atan2(s, min(c, 1.0)) / s
        w0, w1, w2 = w0 * f, w1 * f, w2 * f
    return False, w0, w1, w2


@kernel
def _tracking_error_kernel(p_mtm: Array, R_mtm: Array, p_sher: Array, R_sher: Array, p_mtm0: Array, p_sher0: Array,
                           R_inv: Array, beta: float, tool: bool, out: Array) -> int:  # pragma: no cover - compiled
    """:meth:`TeleopMapping.tracking_error` (not clutched) into ``out``: ``[eps (3,), theta (3,), R_err (9,)]``.

    Returns 1 when ``R_err`` is outside the closed form's range (near pi, or not a rotation):
    ``theta`` is then not written and the caller takes :func:`~pcle_cli.control.spatial.rodrigues`
    of ``out[6:15]``.
    """
    d0, d1, d2 = p_mtm[0] - p_mtm0[0], p_mtm[1] - p_mtm0[1], p_mtm[2] - p_mtm0[2]
    for i in range(3):
        out[i] = beta * (R_inv[i, 0] * d0 + R_inv[i, 1] * d1 + R_inv[i, 2] * d2) - (p_sher[i] - p_sher0[i])
    bad, w0, w1, w2 = _rotation_error(R_sher, R_inv, R_mtm, out[6:15])
    if bad:
        return 1
    if tool:
        out[3], out[4], out[5] = w0, w1, w2
    else:
        for i in range(3):
            out[3 + i] = R_sher[i, 0] * w0 + R_sher[i, 1] * w1 + R_sher[i, 2] * w2
    return 0


@kernel
def _desired_velocity_kernel(eps: Array, theta: Array, dt_s: float, max_linear: float, max_angular: float,
                             out: Array) -> None:  # pragma: no cover - compiled
    """:func:`desired_velocity` into ``out`` (6,); an infinite limit clamps nothing."""
    for i in range(3):
        out[i] = eps[i] / dt_s
        out[3 + i] = theta[i] / dt_s
    for k in (0, 3):
        limit = max_linear if k == 0 else max_angular
        n = math.sqrt(out[k] * out[k] + out[k + 1] * out[k + 1] + out[k + 2] * out[k + 2])
        if n > limit:
            f = limit / n
            out[k], out[k + 1], out[k + 2] = out[k] * f, out[k + 1] * f, out[k + 2] * f


@kernel
def _teleop_twist_kernel(p_mtm: Array, R_mtm: Array, p_sher: Array, R_sher: Array, params: Array, dt_s: float,
                         max_linear: float, lock: bool, out: Array) -> int:  # pragma: no cover - compiled
    """:meth:`TeleopMapping.twist` into ``out`` (6,): the two kernels above in one call.

    ``params`` = ``[p_MTM,0 (3), p_SHER,0 (3), R^-1 (9), beta]``. Returns 1 (``out`` not
    complete) when the rotation needs :func:`~pcle_cli.control.spatial.rodrigues` and the
    orientation is not locked.
    """
    beta = params[15]
    d0, d1, d2 = p_mtm[0] - params[0], p_mtm[1] - params[1], p_mtm[2] - params[2]
    for i in range(3):
        r = 6 + 3 * i
        eps = beta * (params[r] * d0 + params[r + 1] * d1 + params[r + 2] * d2) - (p_sher[i] - params[3 + i])
        out[i] = eps / dt_s
    n = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if n > max_linear:
        f = max_linear / n
        out[0], out[1], out[2] = out[0] * f, out[1] * f, out[2] * f
    if lock:
        out[3] = 0.0
        out[4] = 0.0
        out[5] = 0.0
        return 0
    bad, w0, w1, w2 = _rotation_error(R_sher, params[6:15].reshape((3, 3)), R_mtm, np.empty(9))
    if bad:
        return 1
    for i in range(3):
        out[3 + i] = (R_sher[i, 0] * w0 + R_sher[i, 1] * w1 + R_sher[i, 2] * w2) / dt_s
    return 0


def _rotvec(R: Array) -> Array:
    """:func:`~pcle_cli.control.spatial.rodrigues` of a (3, 3) float array, bit-identical to it.

    Its closed form on Python floats (the norm through the same BLAS dot as
    ``np.linalg.norm``, the angle through NumPy's ``arctan2``); other cases go to it.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    if -0.99 < c <= 1.0 + 1e-12:
        w = np.array([0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)])
        s = math.sqrt(w.dot(w))
        if s < 1e-12:
            return w
        return w * (float(np.arctan2(s, min(c, 1.0))) / s)
    return rodrigues(R)


class TeleopMapping:
    """The MTM -> SHER mapping with motion scaling ``beta`` and a clutch.

    Parameters
    ----------
    beta : motion scaling (SHER metres per MTM metre); the paper uses 0.015.
    R_mtm_sher : (3, 3) orientation of the SHER base in the MTM base (``R_MTM-SHER``).
    """

    def __init__(self, beta: float, R_mtm_sher: ArrayLike | None = None) -> None:
        if not (np.isfinite(beta) and beta > 0):
            raise ValueError(f"beta must be a positive finite number, got {beta}")
        R = np.eye(3) if R_mtm_sher is None else np.asarray(R_mtm_sher, dtype=float)
        if not is_rotation(R):
            raise ValueError("R_mtm_sher must be a 3x3 proper rotation matrix")
        self.beta = float(beta)
        #: The kernel's parameters, kept in step with the anchors and ``R_mtm_sher``:
        #: ``[p_MTM,0 (3), p_SHER,0 (3), R^-1 (9, row-major), beta]``.
        self._kparams = np.zeros(16)
        self._kparams[15] = self.beta
        self._kp_anchors: tuple[Array | None, Array | None] = (None, None)  # the anchors copied into it
        self.R_mtm_sher = R
        self._p_mtm0: Array | None = None
        self._p_sher0: Array | None = None
        self._p_hold: Array | None = None
        self._clutched = False

    @classmethod
    def from_config(cls, cfg: object) -> TeleopMapping:
        """Build from a :class:`~pcle_cli.profile.TeleopConfig` (``beta``, ``mtm_sher_rpy_deg``)."""
        rpy = getattr(cfg, "mtm_sher_rpy_deg", (0.0, 0.0, 0.0))
        if all(float(a) == 0.0 for a in rpy):
            R = np.eye(3)  # what scipy's from_euler gives for zero angles, without importing scipy (~0.35 s)
        else:
            from scipy.spatial.transform import Rotation

            R = Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
        return cls(float(getattr(cfg, "beta")), R)

    # ------------------------------------------------------------------ state
    @property
    def R_mtm_sher(self) -> Array:
        """The (3, 3) orientation of the SHER base in the MTM base (read-only)."""
        return self._R

    @R_mtm_sher.setter
    def R_mtm_sher(self, R: ArrayLike) -> None:
        self._R = np.array(R, dtype=float).reshape(3, 3)
        self._R_inv = self._R.T.copy()
        self._R.flags.writeable = self._R_inv.flags.writeable = False
        self._kparams[6:15] = self._R_inv.reshape(9)
        self._R_identity = bool(np.array_equal(self._R, _I3))

    @property
    def anchored(self) -> bool:
        """Whether the anchors ``p_MTM,0`` and ``p_SHER,0`` have been set."""
        return self._p_mtm0 is not None

    @property
    def clutched(self) -> bool:
        """Whether the clutch (pedal) is currently pressed."""
        return self._clutched

    @property
    def anchors(self) -> tuple[Array, Array]:
        """``(p_MTM,0, p_SHER,0)``, copies."""
        self._require_anchor()
        assert self._p_mtm0 is not None and self._p_sher0 is not None
        return self._p_mtm0.copy(), self._p_sher0.copy()

    def anchor(self, p_mtm: ArrayLike, p_sher: ArrayLike) -> None:
        """Set ``p_MTM,0`` (MTM base, m) and ``p_SHER,0`` (SHER base, m)."""
        self._p_mtm0 = _vec3(p_mtm)
        self._p_sher0 = _vec3(p_sher)

    def clutch(self, pressed: bool, p_mtm: ArrayLike, p_sher: ArrayLike) -> bool:
        """Feed the pedal state each control tick; returns whether the SHER follows the MTM.

        On press the SHER position is held; on release (and on the first call when no
        anchor was set) both anchors are re-taken at the current positions.
        """
        pressed = bool(pressed)
        if pressed and not self._clutched:
            self._p_hold = _vec3(p_sher)
        elif not pressed and (self._clutched or not self.anchored):
            self.anchor(p_mtm, p_sher)
            self._p_hold = None
        self._clutched = pressed
        return not pressed

    def _require_anchor(self) -> None:
        if not self.anchored:
            raise RuntimeError("TeleopMapping: call anchor() or clutch() before using the mapping")

    # ------------------------------------------------------------------ maths
    def commanded_position(self, p_mtm: ArrayLike) -> Array:
        """The commanded probe position in the SHER base: ``p_SHER,0 + beta R^-1 dp_MTM``.

        While clutched this is the position held at the press.
        """
        self._require_anchor()
        if self._clutched and self._p_hold is not None:
            return self._p_hold.copy()
        assert self._p_mtm0 is not None and self._p_sher0 is not None
        return self._p_sher0 + self.beta * (self._R_inv @ (_vec3(p_mtm) - self._p_mtm0))

    def tracking_error(
        self,
        p_mtm: ArrayLike,
        R_mtm: ArrayLike,
        p_sher: ArrayLike,
        R_sher: ArrayLike,
        frame: Literal["base", "tool"] = "base",
    ) -> tuple[Array, Array]:
        """The tracking error ``(eps (3,) m, theta (3,) rad)``, SHER side.

        ``eps = beta R^-1 dp_MTM - dp_SHER``; ``theta`` = Rodrigues vector of
        ``R_SHER^-1 R^-1 R_MTM``, in the SHER base (default) or the probe frame
        (``frame="tool"``, the literal paper vector). While clutched both are zero.
        """
        self._require_anchor()
        if self._clutched:
            if self._p_hold is None:
                return np.zeros(3), np.zeros(3)
            return self._p_hold - _vec3(p_sher), np.zeros(3)
        assert self._p_mtm0 is not None and self._p_sher0 is not None
        if frame not in ("base", "tool"):
            raise ValueError(f"frame must be 'base' or 'tool', got {frame!r}")
        out = np.empty(15)
        Rs = _arr(R_sher, (3, 3))
        if _tracking_error_kernel(_arr(p_mtm, (3,)), _arr(R_mtm, (3, 3)), _arr(p_sher, (3,)), Rs, self._p_mtm0,
                                  self._p_sher0, self._R_inv, self.beta, frame == "tool", out):
            theta = rodrigues(out[6:15].reshape(3, 3))  # near pi: scipy's quaternion route
            return out[0:3], (Rs.dot(theta) if frame == "base" else theta)
        return out[0:3], out[3:6]

    def kernel_params(self) -> Array:
        """The parameters of :func:`_teleop_twist_kernel` for the current anchors and ``beta`` (anchored first).

        ``[p_MTM,0 (3), p_SHER,0 (3), R^-1 (9, row-major), beta]``; a buffer of the mapping,
        kept for kernels of the tick (not to be kept by a caller).
        """
        kp = self._kparams
        if self._p_mtm0 is not self._kp_anchors[0] or self._p_sher0 is not self._kp_anchors[1]:
            kp[0:3], kp[3:6] = self._p_mtm0, self._p_sher0  # the anchors were re-taken (or set from outside)
            self._kp_anchors = (self._p_mtm0, self._p_sher0)
        kp[15] = self.beta
        return kp

    def twist(self, p_mtm: Array, R_mtm: Array, p_sher: Array, R_sher: Array, dt_s: float,
              max_linear_m_s: float, lock_orientation: bool) -> Array:
        """``desired_velocity(*tracking_error(...), dt_s, max_linear_m_s)`` (6,), orientation zeroed when locked.

        One kernel call for the control tick (not clutched, base frame, float64 arrays); the
        value of the two-step Python form within rounding. Other cases go through it.
        """
        if (not self._clutched and self._p_mtm0 is not None and type(p_mtm) is np.ndarray
                and type(R_mtm) is np.ndarray and type(p_sher) is np.ndarray and type(R_sher) is np.ndarray
                and p_mtm.dtype is _F64 and R_mtm.dtype is _F64 and p_sher.dtype is _F64 and R_sher.dtype is _F64
                and p_mtm.shape == (3,) and p_sher.shape == (3,) and R_mtm.shape == (3, 3)
                and R_sher.shape == (3, 3)):
            out = np.empty(6)
            if not _teleop_twist_kernel(p_mtm, R_mtm, p_sher, R_sher, self.kernel_params(), dt_s, max_linear_m_s,
                                        lock_orientation, out):
                return out
        eps, theta = self.tracking_error(p_mtm, R_mtm, p_sher, R_sher)
        out = desired_velocity(eps, theta, dt_s, max_linear_m_s=max_linear_m_s)
        if lock_orientation:
            out[3:] = 0.0
        return out

    def error_in_mtm(self, eps: ArrayLike, theta: ArrayLike, unscale: bool = True) -> tuple[Array, Array]:
        """Map a SHER-base tracking error into the MTM base frame (for haptics).

        ``eps_mtm = R eps / beta`` (``unscale``: the error the hand would have to move to
        cancel it) and ``theta_mtm = R theta`` (orientation is not scaled).
        """
        R, ident = self._R, self._R_identity
        e = _rotate3(R, ident, _floats3(eps))
        if unscale:
            beta = self.beta
            e = [a / beta for a in e]
        return np.array(e), np.array(_rotate3(R, ident, _floats3(theta)))


def desired_velocity(
    eps: ArrayLike,
    theta: ArrayLike,
    dt_s: float,
    max_linear_m_s: float | None = None,
    max_angular_rad_s: float | None = None,
) -> Array:
    """The teleop twist ``[eps/dt; theta/dt]`` (6,) in the SHER base (paper §III-A).

    ``eps/dt`` closes the tracking error in one control period. When a clamp is given,
    the linear (angular) part is scaled down to at most ``max_linear_m_s``
    (``max_angular_rad_s``), keeping its direction; the QP applies the joint limits anyway.
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    out = np.empty(6)
    _desired_velocity_kernel(_arr(eps, (3,)), _arr(theta, (3,)), float(dt_s),
                             math.inf if max_linear_m_s is None else float(max_linear_m_s),
                             math.inf if max_angular_rad_s is None else float(max_angular_rad_s), out)
    return out
