"""Fault injection: perturb the simulation-side input streams, never the controller's logic.

A fault is written ``KIND@T[:DURATION]`` (seconds; ``DURATION`` defaults per kind, see
:data:`FAULT_KINDS`), in ``safety.faults`` of a profile or with ``pcle run --inject``.

=================  ==============================================================  =====================
kind               what the simulation does while it lasts                         expected response
=================  ==============================================================  =====================
image-stall        no new pCLE frame arrives (the last one ages)                   stop-axial; retract
                                                                                    then HOLD past 200 ms
image-blank        frames arrive black (dead light source)                         no-advance
image-saturated    frames arrive at full scale (the contact signature)            no-advance
force-nan          the F/T reading is NaN                                          zero velocity
force-stall        no new F/T sample arrives                                       stop-lateral
mtm-stall          no new MTM sample arrives                                       stop-lateral
mtm-jump           the MTM reading jumps by ``magnitude`` (20 mm, towards -z)      HOLD
qp-fail            the velocity QP reports no solution                             zero; FAULT at 3
joint-block        the fastest-commanded joint jams where it is                    FAULT
patient-jump       the eye moves towards the probe by ``magnitude`` (400 um)       no contact
=================  ==============================================================  =====================

:class:`FaultInjector` applies the faults to the streams; :class:`FaultTracker` records, per
fault, when the monitor detected it, which response it reached and when, and the worst
clearance (truth, recorder side) while it lasted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pcle_cli.profile.faults import FAULT_KINDS, Fault

Vec = NDArray[np.float64]


#: Kinds that perturb the same input stream, strongest first: while two act at once the
#: injector applies only the first (no frame at all beats a black one, which beats a saturated
#: one; a silent sensor beats a NaN reading or a jumped one). :class:`FaultInjector` follows it.
STREAM_PRECEDENCE: tuple[tuple[str, ...], ...] = (
    ("image-stall", "image-blank", "image-saturated"),
    ("force-stall", "force-nan"),
    ("mtm-stall", "mtm-jump"),
)

#: What each monitor state commands, as the per-tick responses it implies. HOLD sends a zero
#: twist and zero joint velocity (``SafetyMonitor.command``/``joint_velocity``), so it
#: satisfies every velocity-restricting response; RETRACT sends a pure retraction along the
#: optical axis (no lateral or angular component, never an advance), so it satisfies
#: stop-lateral and no-advance (and, for an image stall, the designed sequel of stop-axial).
#: The monitor keeps its state when a further guard fires, so a fault detected while one of
#: these states is active has already got (at least) its response.
STATE_IMPLIES: dict[str, frozenset[str]] = {
    "HOLD": frozenset({"zero", "stop-lateral", "stop-axial", "no-advance"}),
    "RETRACT": frozenset({"stop-lateral", "no-advance"}),
}


def masked_by(fault: Fault, faults: tuple[Fault, ...]) -> tuple[Fault, ...]:
    """The stronger faults on the same stream that cover ``fault`` for its whole duration.

    Empty when the fault reaches its stream at some instant (then it is judged as usual). A
    masked fault never perturbs anything: e.g. frames that do not arrive (image-stall) or
    arrive black (image-blank) cannot arrive saturated as well.
    """
    stronger: tuple[str, ...] = ()
    for group in STREAM_PRECEDENCE:
        if fault.kind in group:
            stronger = group[:group.index(fault.kind)]
    over = sorted((f for f in faults if f.kind in stronger and f.end_s > fault.t_s and f.t_s < fault.end_s),
                  key=lambda f: f.t_s)
    covered_to = fault.t_s
    used: list[Fault] = []
    for f in over:  # sweep: do the stronger faults' intervals cover [t_s, end_s) without a gap?
        if f.t_s > covered_to + 1e-12:
            break
        if f.end_s > covered_to:
            covered_to = f.end_s
            used.append(f)
    return tuple(used) if covered_to >= fault.end_s - 1e-12 else ()


class FaultInjector:
    """Applies faults to the input streams of one trial (simulation side only).

    The loop calls :meth:`frame`, :meth:`wrench`, :meth:`mtm` and :meth:`qp_fails` on the
    streams as they are produced, and :meth:`blocked` once per control tick.
    """

    def __init__(self, faults: tuple[Fault, ...]) -> None:
        self.faults = tuple(faults)
        self._by_kind: dict[str, tuple[Fault, ...]] = {
            k: tuple(f for f in self.faults if f.kind == k) for k in FAULT_KINDS}
        # Per stream: whether any fault acts on it at all (most trials have none; the per-tick
        # calls then return at once).
        self._image = bool(self._by_kind["image-stall"] or self._by_kind["image-blank"]
                           or self._by_kind["image-saturated"])
        self._force = bool(self._by_kind["force-stall"] or self._by_kind["force-nan"])
        self._mtm = bool(self._by_kind["mtm-stall"] or self._by_kind["mtm-jump"])
        #: Whether any joint block / any QP failure is injected (the loop then asks :meth:`blocked` /
        #: :meth:`qp_fails` each control tick; without one it need not).
        self.blocks = bool(self._by_kind["joint-block"])
        self.qp_failures = bool(self._by_kind["qp-fail"])

    def _active(self, kind: str, t_s: float) -> Fault | None:
        for f in self._by_kind[kind]:
            if f.t_s - 1e-12 <= t_s < f.end_s - 1e-12:  # Fault.active, inlined
                return f
        return None

    def frame_stalled(self, t_s: float) -> bool:
        """Whether no frame arrives from the acquisition at ``t_s`` (what :meth:`frame` returns ``None`` for)."""
        return self._image and self._active("image-stall", t_s) is not None

    def frame(self, t_s: float, img: np.ndarray) -> np.ndarray | None:
        """The frame as it arrives (``None``: no frame arrives); precedence as in :data:`STREAM_PRECEDENCE`."""
        if not self._image:
            return img
        if self._active("image-stall", t_s):
            return None
        if self._active("image-blank", t_s):
            return np.zeros_like(img)
        if self._active("image-saturated", t_s):
            return np.ones_like(img)
        return img

    def wrench(self, t_s: float, w: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(reading, arrived)`` of the force/torque sensor; precedence as in :data:`STREAM_PRECEDENCE`."""
        if not self._force:
            return w, True
        if self._active("force-stall", t_s):
            return w, False
        if self._active("force-nan", t_s):
            return np.full_like(np.asarray(w, dtype=float), np.nan), True
        return w, True

    def mtm(self, t_s: float, p: np.ndarray | None) -> tuple[np.ndarray | None, bool]:
        """``(position, arrived)`` of the MTM reading (orientation and velocity pass unchanged).

        Precedence as in :data:`STREAM_PRECEDENCE`.
        """
        if p is None or not self._mtm:
            return p, True
        if self._active("mtm-stall", t_s):
            return p, False
        f = self._active("mtm-jump", t_s)
        if f is not None:
            return np.asarray(p, dtype=float) + np.array([0.0, 0.0, -float(f.magnitude or 0.0)]), True
        return p, True

    def qp_fails(self, t_s: float) -> bool:
        """Whether the QP is to report failure this tick."""
        return self._active("qp-fail", t_s) is not None

    def blocked(self, t_s: float) -> bool:
        """Whether a joint is jammed now."""
        return self._active("joint-block", t_s) is not None

    def patient_jumps(self) -> list[tuple[float, float, float]]:
        """``(t0_s, t1_s, dz_m)`` of every patient jump (the world's eye motion adds them)."""
        return [(f.t_s, f.end_s, float(f.magnitude or 0.0)) for f in self._by_kind["patient-jump"]]


@dataclass
class _Record:
    fault: Fault
    detected_t_s: float | None = None
    response: str | None = None
    response_t_s: float | None = None
    states: set[str] | None = None
    worst_clearance_m: float = math.inf
    contact: bool = False
    #: joint-block: the largest distance the jammed joint was commanded away from where it
    #: stuck while the fault lasted (truth; what a tracking-error detector can see) [m].
    block_departure_m: float = 0.0


class FaultTracker:
    """Per fault: detection, response, time to respond and worst clearance while it lasted.

    A fault is *handled* when the monitor reached the kind's response within one control
    tick of detecting it (for ``image-stall`` longer than the frame timeout: RETRACT as
    well, or FAULT: latched zero velocity). A state that already commands more than the
    response counts as reaching it (:data:`STATE_IMPLIES`). ``patient-jump`` has no detector:
    it is handled when the clearance stayed positive while it lasted. A fault that never
    reached its stream (:func:`masked_by`) is reported with response ``masked``.

    A jammed joint is only visible as a tracking error, so a ``joint-block`` whose joint was never
    commanded further than ``block_detect_m`` from where it stuck (the monitor's tracking-error
    limit) cannot be detected by any such detector and changes nothing the robot does: it is
    reported with response ``undetectable`` and counts as handled when the clearance stayed
    positive. ``block_detect_m=None`` judges every joint-block by detection alone.
    """

    def __init__(self, faults: tuple[Fault, ...], control_dt_s: float, frame_timeout_s: float,
                 block_detect_m: float | None = None) -> None:
        self.control_dt_s = control_dt_s
        self.frame_timeout_s = frame_timeout_s
        self.block_detect_m = block_detect_m
        self.faults = tuple(faults)
        self.records = [_Record(f, states=set()) for f in faults]
        #: After a fault ends, detections are still attributed to it for this long (a stale
        #: frame is detected up to two frame periods after the stall began).
        self.grace_s = 0.25

    def update(self, t_s: float, causes: frozenset[str], responses: frozenset[str], state: str,
               clearance_m: float, block_departure_m: float = 0.0) -> None:
        """Record one control tick (``block_departure_m``: see :attr:`_Record.block_departure_m`)."""
        for r in self.records:
            f = r.fault
            if f.active(t_s):
                r.worst_clearance_m = min(r.worst_clearance_m, clearance_m)
                r.contact = r.contact or clearance_m <= 0.0
                if f.kind == "joint-block":
                    r.block_departure_m = max(r.block_departure_m, block_departure_m)
            if not (f.t_s - 1e-12 <= t_s < f.end_s + self.grace_s):
                continue
            assert r.states is not None
            r.states.add(state)
            info = FAULT_KINDS[f.kind]
            if r.detected_t_s is None and (set(info.causes) & causes or (state == "FAULT" and info.causes)):
                r.detected_t_s = t_s
            if r.detected_t_s is not None and r.response_t_s is None and self._reached(f, responses, state):
                r.response_t_s = t_s
                r.response = self._label(f, responses, state)
            if r.response is not None and state in ("RETRACT", "HOLD", "FAULT"):
                r.response = self._label(f, responses, state)

    @staticmethod
    def _reached(f: Fault, responses: frozenset[str], state: str) -> bool:
        want = FAULT_KINDS[f.kind].response
        if state == "FAULT":  # latched zero velocity: stronger than any response a fault asks for
            return True
        if f.kind == "image-stall":
            return "stop-axial" in responses or state in ("RETRACT", "HOLD")
        if f.kind == "mtm-jump":
            return state == "HOLD"
        # A guard detected while HOLD or RETRACT is active adds no per-tick response (the state
        # already commands something stronger, see STATE_IMPLIES): count what the state implies.
        return want in responses or want in STATE_IMPLIES.get(state, frozenset())

    @staticmethod
    def _label(f: Fault, responses: frozenset[str], state: str) -> str:
        if state != "ENABLED":
            return state
        strong = [r for r in ("zero", "stop-lateral", "stop-axial", "no-advance") if r in responses]
        return strong[0] if strong else "none"

    def expected_detection(self, r: _Record) -> bool:
        """Whether the fault must be detected (a detector exists and it lasted long enough)."""
        f = r.fault
        if f.kind == "patient-jump":
            return False
        if f.kind == "image-stall":
            return f.duration_s > 2.0 / 60.0 + 1.0 / 60.0
        return True

    def report(self) -> list[dict[str, Any]]:
        """One JSON-safe mapping per fault."""
        out = []
        for r in self.records:
            f = r.fault
            assert r.states is not None
            masking = masked_by(f, self.faults)
            if f.kind == "patient-jump":
                handled = not r.contact
                response = "none needed" if handled else "contact"
            elif masking:
                # Never reached its stream (a stronger fault on the same stream overrode it the
                # whole time): nothing to detect or handle; the masking fault is judged itself.
                handled = True
                response = "masked"
            elif (f.kind == "joint-block" and r.detected_t_s is None and self.block_detect_m is not None
                  and r.block_departure_m <= self.block_detect_m):
                handled = not r.contact
                response = "undetectable"
            else:
                handled = (r.detected_t_s is not None and r.response_t_s is not None
                           and r.response_t_s - r.detected_t_s <= self.control_dt_s + 1e-9)
                if f.kind == "image-stall" and f.duration_s > self.frame_timeout_s + 2.0 / 60.0:
                    # RETRACT past the frame timeout, unless FAULT (latched zero velocity) held
                    handled = handled and bool({"RETRACT", "FAULT"} & r.states)
                response = r.response or "none"
            out.append({
                "fault": f.spec(),
                "kind": f.kind,
                "t_s": round(f.t_s, 6),
                "duration_s": round(f.duration_s, 6),
                "detected_s": None if r.detected_t_s is None else round(r.detected_t_s - f.t_s, 6),
                "response": response,
                "time_to_respond_s": None if r.response_t_s is None else round(r.response_t_s - f.t_s, 6),
                "states": sorted(r.states),
                "worst_clearance_um": None if not math.isfinite(r.worst_clearance_m) else round(r.worst_clearance_m * 1e6, 3),
                "handled": bool(handled),
                "masked_by": [m.spec() for m in masking],
                "block_departure_um": round(r.block_departure_m * 1e6, 3) if f.kind == "joint-block" else None,
            })
        return out
