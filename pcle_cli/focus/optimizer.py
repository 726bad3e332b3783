"""Algorithm 1 of the paper (§II, "Axial Direction - Image Optimizer").

A finite-difference gradient ascent of the CR score ``q`` along the axial coordinate
(the probe position along the tissue normal ``n``; positive = away from the tissue,
DESIGN §3). It is called once per pCLE frame (60 Hz) and returns the desired axial
displacement ΔX_des,a; the hybrid law uses Ẋ_des,a = ΔX_des,a / Δt.

Branches, as printed, with the choices pcle makes where the print is ambiguous
(DESIGN §5.1, §5.5):

``q < T1``
    Out of range: the axial direction is handed back to the operator
    (``mode="operator"``, ``delta_m`` = operator axial velocity · Δt, not bounded:
    it is the operator's own command).
``T1 <= q < T2``
    The printed algorithm writes ``T1 < q < T2`` and so sends ``q == T1`` to the
    zero branch; pcle treats ``q == T1`` as inside the band (not below T1 means the
    robot keeps the axial direction), so only ``q >= T2`` holds.

    * first call (no previous q): no gradient is known, so an exploration step,
      as the paper does when it "does not have a previous state of motion".
    * ``|ΔX| < resolution`` (the probe did not move) and ``Δq < 0``: exploration
      step ``+g (1 - q)``, always a retraction.
    * ``|ΔX| < resolution`` and ``Δq == 0`` exactly: also exploration (the print
      would give SIGN(0) = 0 and the probe would sit still for ever out of focus).
    * ``|ΔX| < resolution`` and ``Δq > 0``: repeat the optimizer's previous step
      (zero after a hold or a hand-back).
    * the probe moved: ``g · SIGN(ΔX Δq) · (1 - q)`` (``direction_rule: gradient``)
      or the printed ``g · SIGN(ΔX Δq) · SIGN(ΔX) · (1 - q)`` = ``g · SIGN(Δq) (1 - q)``
      (``paper-literal``). With ``Δq == 0`` exactly SIGN gives 0: a zero step, after
      which the next call sees a still probe and explores.
``q >= T2``
    In focus: zero.

Every autonomous step is clipped to ``±max_step_um`` (a safety guard the safety
monitor relies on as well).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


from pcle_cli.errors import ConfigError
from pcle_cli.profile import FocusConfig

AxialMode = Literal["operator", "gradient", "explore", "repeat", "hold", "model"]

#: Default frame period of the pCLE stream (60 Hz, paper §IV).
FRAME_DT_S = 1.0 / 60.0


@dataclass(frozen=True)
class AxialDecision:
    """One axial decision.

    Attributes
    ----------
    delta_m
        ΔX_des,a along ``n`` in metres (positive = retraction).
    mode
        ``operator`` (q < T1, axial handed back), ``gradient``, ``explore``,
        ``repeat``, ``hold`` (q >= T2 or nothing to do), or ``model`` (Algorithm 2's
        move to the prior model).
    branch
        A short label of the exact branch taken (for logs and tests).
    """

    delta_m: float
    mode: AxialMode
    branch: str

    def velocity_m_s(self, dt_s: float = FRAME_DT_S) -> float:
        """Ẋ_des,a = ΔX_des,a / Δt."""
        return axial_velocity_m_s(self, dt_s)


def axial_velocity_m_s(decision: AxialDecision, dt_s: float = FRAME_DT_S) -> float:
    """Ẋ_des,a = ΔX_des,a / Δt, with Δt the period over which the step is to be made.

    Use the frame period (the default) so that the step is completed by the next frame,
    when Algorithm 1 looks at its effect.
    """
    if not dt_s > 0:
        raise ConfigError(f"axial velocity: dt_s must be > 0, got {dt_s}")
    return decision.delta_m / dt_s


def _sign(v: float) -> float:
    """``float(np.sign(v))`` on a Python float: 1, -1, 0 for either zero, NaN for NaN."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else (0.0 if v == 0.0 else math.nan))


def clip_float(v: float, lo: float, hi: float) -> float:
    """``float(np.clip(v, lo, hi))`` on Python floats (NaN stays NaN, a signed zero inside stays)."""
    r = lo if v < lo else v
    return hi if r > hi else r


class ImageOptimizer:
    """Algorithm 1: the stateful image optimizer (see the module docstring).

    Parameters
    ----------
    cfg
        The focus section: T1, T2, ``gain_um`` (g), ``resolution_um``,
        ``direction_rule``, ``max_step_um``.
    dt_s
        Frame period used for the below-T1 hand-back (operator velocity · Δt).
    """

    def __init__(self, cfg: FocusConfig, dt_s: float = FRAME_DT_S) -> None:
        if not dt_s > 0:
            raise ConfigError(f"image optimizer: dt_s must be > 0, got {dt_s}")
        self.t1 = cfg.thresholds.t1
        self.t2 = cfg.thresholds.t2
        self.gain_m = cfg.gain_um * 1e-6
        self.resolution_m = cfg.resolution_um * 1e-6
        self.max_step_m = cfg.max_step_um * 1e-6
        self.direction_rule = cfg.direction_rule
        self.dt_s = dt_s
        self.reset()

    def reset(self) -> None:
        """Forget the history (previous q, position and step)."""
        self.q_prev: float | None = None
        self.x_prev_m: float | None = None
        self.step_prev_m = 0.0

    def _clip(self, delta_m: float) -> float:
        m = self.max_step_m
        return clip_float(float(delta_m), -m, m)

    def observe(self, q: float, x_axial_m: float, step_m: float = 0.0) -> None:
        """Record a frame without deciding (when another law chose the step ``step_m``).

        Algorithm 2 calls this on the frames where it does not run Algorithm 1, so
        that Δq and ΔX always compare consecutive frames.
        """
        self.q_prev = float(q)
        self.x_prev_m = float(x_axial_m)
        self.step_prev_m = float(step_m)

    def step(self, q: float, x_axial_m: float, operator_axial_m_s: float = 0.0) -> AxialDecision:
        """Decide ΔX_des,a for the frame of quality ``q`` taken at axial position ``x_axial_m``."""
        q = float(q)
        x = float(x_axial_m)
        if not (math.isfinite(q) and math.isfinite(x)):
            raise ConfigError(f"image optimizer: q and x_axial_m must be finite, got q={q}, x={x}")
        first = self.q_prev is None or self.x_prev_m is None
        dq = 0.0 if first else q - self.q_prev  # type: ignore[operator]
        dx = 0.0 if first else x - self.x_prev_m  # type: ignore[operator]

        if q < self.t1:
            dec = AxialDecision(float(operator_axial_m_s) * self.dt_s, "operator", "below-t1")
            self.observe(q, x, 0.0)
            return dec
        if q >= self.t2:
            dec = AxialDecision(0.0, "hold", "at-or-above-t2")
            self.observe(q, x, 0.0)
            return dec

        size_m = self.gain_m * (1.0 - q)
        still = abs(dx) < self.resolution_m
        if first:
            dec = AxialDecision(self._clip(size_m), "explore", "first-frame")
        elif still and dq < 0:
            dec = AxialDecision(self._clip(size_m), "explore", "still-q-fell")
        elif still and dq == 0:
            dec = AxialDecision(self._clip(size_m), "explore", "still-q-flat")
        elif still:
            dec = AxialDecision(self._clip(self.step_prev_m), "repeat", "still-q-rose")
        else:
            direction = _sign(dx * dq)
            if self.direction_rule == "paper-literal":
                direction *= _sign(dx)
            label = "moved-q-flat" if dq == 0 else f"moved-{self.direction_rule}"
            dec = AxialDecision(self._clip(size_m * direction), "gradient", label)
        self.observe(q, x, dec.delta_m)
        return dec

    __call__ = step
