"""Algorithm 2 of the paper (§II, "Axial Direction - Prior Model") and experiment 2's variants.

One class, :class:`PriorFocus`, with three kinds (:func:`make_axial_controller`):

``optimizer``
    Algorithm 1 only (no prior model).
``prior``
    Follow the prior model alone, no image feedback: every call moves towards
    ``M(K_c X) - K_a X`` (bounded step); outside the registration region it holds.
``combined``
    Algorithm 2:

    * outside the registration region: Algorithm 1;
    * inside, ``q >= T2``: zero;
    * inside, ``F_M`` and ``||K_c ΔX|| < resolution``: Algorithm 1 (fine-tuning);
    * otherwise ``ΔX_des,a = M(K_c X) - K_a X`` and ``F_M = |ΔX_des,a| < resolution``
      (the printed test is signed; pcle uses the magnitude, DESIGN §5.2).

Choices where the print leaves room:

* ``F_M`` is state, initialised once to TRUE (the printed initial value) and kept
  between calls (DESIGN §5.2).
* On the first call there is no previous position, so the lateral motion is unknown
  and the model branch is taken: the prior gives the "initialization state".
* Geometry: the caller gives the tip position in the base frame. Inside the region the
  axial direction ``n`` is the model's normal at the tip's (x, y) (DESIGN §3); outside,
  the ``normal`` the caller passes (minus the shaft direction), +z by default.
  ``K_c ΔX = ΔX - n (n·ΔX)``; Algorithm 1 runs on the axial coordinate accumulated
  as ``Σ n·ΔX``; ``M(K_c X) - K_a X`` is the first-order signed distance from the
  tip to the model surface along its normal, ``(M(x, y) - z) / sqrt(1 + |∇M|²)``.
* Algorithm 1's history (previous q, position, step) is updated on every call, also
  when another branch decides, so Δq and ΔX always compare consecutive frames.
* ``ROBOT RESOLUTION`` is compared with the motion between two calls: call this at the
  frame rate (60 Hz), not at the 200 Hz control rate.
* Approach guard: inside the region, with a model, no advance (negative step) may take
  the tip lower than ``min_standoff_um`` below the model's in-focus surface; the step
  is cut to the allowed advance (zero if already below), never turned into a
  retraction. It also applies to the operator's hand-back below T1 when the framework
  uses ``delta_m`` (it should). Outside the region the quadric is an extrapolation
  and no guard is applied.
* Every autonomous step is bounded by ``max_step_um``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import numpy as np

from pcle_cli.errors import ConfigError, ModelError
from pcle_cli.focus.optimizer import FRAME_DT_S, AxialDecision, ImageOptimizer, clip_float
from pcle_cli.focus.prior_model import QuadricModel
from pcle_cli.focus.region import Region
from pcle_cli.profile import FocusConfig

AxialKind = Literal["optimizer", "prior", "combined"]
AXIAL_KINDS: tuple[str, ...] = ("optimizer", "prior", "combined")

_UP = np.array([0.0, 0.0, 1.0])
_F64 = np.dtype(np.float64)


class PriorFocus:
    """The axial auto-focus controller: Algorithm 2 and experiment 2's variants.

    Parameters
    ----------
    cfg
        The focus section of the profile.
    model
        The prior model (required for ``prior`` and ``combined``).
    region
        The registration polygon; defaults to ``model.region``.
    kind
        ``optimizer``, ``prior`` or ``combined``.
    dt_s
        Frame period (for the below-T1 hand-back).
    """

    def __init__(
        self,
        cfg: FocusConfig,
        model: QuadricModel | None = None,
        region: Region | None = None,
        kind: AxialKind = "combined",
        dt_s: float = FRAME_DT_S,
    ) -> None:
        if kind not in AXIAL_KINDS:
            raise ConfigError(f"axial controller: unknown kind {kind!r}; use one of {', '.join(AXIAL_KINDS)}")
        self.kind = kind
        self.optimizer = ImageOptimizer(cfg, dt_s=dt_s)
        self.t2 = cfg.thresholds.t2
        self.resolution_m = cfg.resolution_um * 1e-6
        self.max_step_m = cfg.max_step_um * 1e-6
        self.min_standoff_m = cfg.min_standoff_um * 1e-6
        self.margin_m = cfg.region_margin_um * 1e-6
        if kind == "optimizer":
            self.model, self.region = None, None
        else:
            if model is None:
                raise ModelError(f"axial controller {kind!r} needs a prior model; run `pcle register` and pass --prior FILE, or use --axial optimizer")
            region = region if region is not None else model.region
            if region is None:
                raise ModelError("prior model has no registration region; give the region polygon (the registration scan's perimeter)")
            self.model, self.region = model, region
        self.reset()

    def reset(self) -> None:
        """Forget all history; ``F_M`` back to its initial TRUE."""
        self.optimizer.reset()
        self.flag_m = True
        self.p_prev_m: np.ndarray | None = None
        self.axial_coord_m = 0.0

    @staticmethod
    def _unit_floats(normal: np.ndarray | None) -> tuple[float, float, float]:
        """:meth:`_unit` as three Python floats."""
        if normal is None:
            return 0.0, 0.0, 1.0
        if type(normal) is np.ndarray and normal.dtype is _F64 and normal.shape == (3,):
            x, y, z = normal.tolist()
        else:
            x, y, z = np.asarray(normal, dtype=np.float64).reshape(3).tolist()
        norm = math.sqrt(x * x + y * y + z * z)  # np.linalg.norm of a 3-vector (within rounding)
        if not math.isfinite(norm) or norm < 1e-12:
            raise ConfigError(f"axial controller: normal must be a non-zero finite 3-vector, got {[x, y, z]}")
        return x / norm, y / norm, z / norm

    @staticmethod
    def _unit(normal: np.ndarray | None) -> np.ndarray:
        if normal is None:
            return _UP
        return np.array(PriorFocus._unit_floats(normal))

    def in_region(self, tip_p_m: np.ndarray) -> bool:
        """Whether the tip's lateral position is inside the registration region (with margin)."""
        if self.region is None:
            return False
        x, y = np.asarray(tip_p_m, dtype=np.float64).reshape(3)[:2].tolist()
        return bool(self.region.contains(x, y, self.margin_m))

    def normal_at(self, tip_p_m: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
        """The axial direction ``n`` for the hybrid law: the model normal inside the region, else ``fallback``."""
        n = self.model_normal_at(tip_p_m)
        return n if n is not None else self._unit(fallback)

    def model_normal_at(self, tip_p_m: np.ndarray) -> np.ndarray | None:
        """The model normal when the tip is inside the registration region, else ``None``.

        :meth:`normal_at` without its fallback (the tip's position read once, on floats), so a
        caller can form the fallback only when it is needed.
        """
        if self.model is None or self.region is None:
            return None
        if type(tip_p_m) is np.ndarray and tip_p_m.dtype is _F64 and tip_p_m.shape == (3,):
            x, y, _ = tip_p_m.tolist()
        else:
            x, y = np.asarray(tip_p_m, dtype=np.float64).reshape(3)[:2].tolist()
        if not self.region.contains(x, y, self.margin_m):
            return None
        return self.model.normal(x, y)

    def _bounded(self, delta_m: float) -> float:
        m = self.max_step_m
        return clip_float(float(delta_m), -m, m)

    def _guard(self, dec: AxialDecision, p: np.ndarray) -> AxialDecision:
        if dec.delta_m >= 0 or self.model is None:
            return dec
        height = self.model.height_above_m(p)
        allowed = min(0.0, -(height + self.min_standoff_m))
        if dec.delta_m >= allowed:
            return dec
        return replace(dec, delta_m=allowed, branch=dec.branch + "+standoff-guard")

    def _model_step(self, p: np.ndarray) -> tuple[AxialDecision, float]:
        assert self.model is not None
        to_model = -self.model.height_above_m(p)
        reached = abs(to_model) < self.resolution_m
        dec = AxialDecision(self._bounded(to_model), "model", "model-reached" if reached else "model-approach")
        return dec, to_model

    def step(
        self,
        q: float,
        tip_p_m: np.ndarray,
        operator_axial_m_s: float = 0.0,
        normal: np.ndarray | None = None,
    ) -> AxialDecision:
        """Decide ΔX_des,a for one frame.

        Parameters
        ----------
        q
            CR of the frame.
        tip_p_m
            Probe tip position (3,) in the base frame when the frame was taken.
        operator_axial_m_s
            The operator's axial velocity command (passed through below T1).
        normal
            Axial direction outside the region (minus the shaft direction); +z if None.
        """
        p = np.array(tip_p_m, dtype=np.float64).reshape(3)  # a copy: kept as p_prev_m
        px, py, pz = p.tolist()
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz) and math.isfinite(q)):
            raise ConfigError(f"axial controller: q and tip position must be finite, got q={q}, p={p.tolist()}")
        model_n = self.model_normal_at(p)  # None outside the region (and always for "optimizer": no model)
        inside = model_n is not None
        first = self.p_prev_m is None
        # On floats: n . dx and |dx - n (n . dx)| (np.dot and np.linalg.norm within rounding).
        nx, ny, nz = model_n.tolist() if model_n is not None else self._unit_floats(normal)
        if first:
            dx = dy = dz = 0.0
        else:
            qx, qy, qz = self.p_prev_m.tolist()
            dx, dy, dz = px - qx, py - qy, pz - qz
        dx_axial = nx * dx + ny * dy + nz * dz
        lx, ly, lz = dx - nx * dx_axial, dy - ny * dx_axial, dz - nz * dx_axial
        lateral_m = math.sqrt(lx * lx + ly * ly + lz * lz)
        self.axial_coord_m += dx_axial
        s = self.axial_coord_m
        self.p_prev_m = p

        if not inside:
            if self.kind == "prior":
                self.optimizer.observe(q, s, 0.0)
                return AxialDecision(0.0, "hold", "prior-outside-region")
            dec = self.optimizer.step(q, s, operator_axial_m_s)
            if self.kind == "combined":
                dec = replace(dec, branch="outside-region/" + dec.branch)
            return dec

        if self.kind == "prior":
            dec, to_model = self._model_step(p)
            self.flag_m = abs(to_model) < self.resolution_m
            self.optimizer.observe(q, s, dec.delta_m)
            return dec

        if q >= self.t2:
            self.optimizer.observe(q, s, 0.0)
            return AxialDecision(0.0, "hold", "in-region-at-or-above-t2")
        if self.flag_m and not first and lateral_m < self.resolution_m:
            dec = self.optimizer.step(q, s, operator_axial_m_s)
            dec = self._guard(replace(dec, branch="fine-tune/" + dec.branch), p)
            if dec.mode != "operator":
                self.optimizer.step_prev_m = dec.delta_m  # "repeat" repeats the guarded step
            return dec
        dec, to_model = self._model_step(p)
        self.flag_m = abs(to_model) < self.resolution_m
        self.optimizer.observe(q, s, dec.delta_m)
        return dec

    __call__ = step


def make_axial_controller(
    kind: AxialKind,
    cfg: FocusConfig,
    model: QuadricModel | None = None,
    region: Region | None = None,
    dt_s: float = FRAME_DT_S,
) -> PriorFocus:
    """Experiment 2's axial controllers: ``optimizer`` (Algorithm 1), ``prior`` (model only), ``combined`` (Algorithm 2)."""
    return PriorFocus(cfg, model=model, region=region, kind=kind, dt_s=dt_s)


def _bench_setup():
    """One Algorithm 2 decision per call on a curved model, the tip wandering over the triangle."""
    from pcle_cli.focus.prior_model import QuadricModel as _Q

    cfg = FocusConfig()
    model = _Q((40.0, 40.0, 0.0, 0.0, 0.0, 0.0107), region=Region.equilateral_triangle(3e-3))
    ctrl = make_axial_controller("combined", cfg, model)
    rng = np.random.default_rng([0, 5])
    tips = np.column_stack([rng.uniform(-1e-3, 1e-3, (256, 2)), 0.0107 + rng.normal(0, 50e-6, 256)])
    qs = rng.uniform(0.1, 0.6, 256)
    state = {"i": 0}

    def run() -> AxialDecision:
        state["i"] = (state["i"] + 1) % len(qs)
        return ctrl.step(qs[state["i"]], tips[state["i"]])

    return run


#: Timed stages for ``pcle bench`` (name -> (setup, description)); ``pcle_cli.bench`` collects them.
BENCH_STAGES = {"prior_focus_step": (_bench_setup, "one Algorithm 2 decision (PriorFocus.step, combined, in region)")}
