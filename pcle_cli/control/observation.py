"""The signals that cross the honesty boundary (DESIGN §2): what a controller is handed
each control tick, :class:`Observation`, and what it returns, :class:`Command`.

They sit below the frameworks and the safety monitor, which both read and write them.
An :class:`Observation` holds exactly what the real system could measure (time, joints,
forward kinematics, the force/torque sensor, the MTM and its pedal, the latest pCLE frame
and its timestamp and score, and the tip force sensor when one is fitted) and nothing of the
simulation's ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from pcle_cli.frozen import frozen_instance


@dataclass(frozen=True)
class Observation:
    """Measurements available to a controller at one control tick (no truth fields).

    Attributes
    ----------
    t_s : float
        Loop time (ticks / physics rate).
    q, qd : (5,) arrays
        SHER joint positions and velocities (encoders).
    tip_p, tip_R : (3,), (3, 3)
        Probe tip pose from forward kinematics; ``tip_R[:, 2]`` is the optical axis.
    wrench_ee : (6,) array
        Force/torque sensor reading at the handle, end-effector frame [N, N m].
    wrench_t_s : float
        Time of the latest force sample (watchdogs compare it with ``t_s``).
    mtm_p, mtm_R, mtm_v : arrays or None
        MTM handle pose and linear velocity in the MTM base frame (teleop only).
    mtm_t_s : float
        Time of the latest MTM sample.
    pedal : bool
        Clutch / activation pedal.
    frame : 2-D float32 array or None
        Latest processed pCLE frame.
    frame_t_s : float
        Acquisition time of ``frame``.
    frame_index : int
        Index of ``frame`` in the 60 Hz stream (-1 before the first frame).
    frame_cr : float
        CR of ``frame`` computed by the imaging pipeline (the controller's own metric).
    tip_force_n : (3,) array or None
        Reading of the optional force sensor at the instrument tip (the SHER's FBG tools), in
        the tip frame [N]: transverse x, y, then axial z; fresh every control tick. ``None``
        when no such sensor is fitted (the default).
    """

    t_s: float
    q: np.ndarray
    qd: np.ndarray
    tip_p: np.ndarray
    tip_R: np.ndarray
    wrench_ee: np.ndarray
    wrench_t_s: float
    mtm_p: np.ndarray | None
    mtm_R: np.ndarray | None
    mtm_v: np.ndarray | None
    mtm_t_s: float
    pedal: bool
    frame: np.ndarray | None
    frame_t_s: float
    frame_index: int
    frame_cr: float
    tip_force_n: np.ndarray | None = None


#: The field names a controller may read; a test pins this list.
OBSERVATION_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Observation))

def observation(t_s: float, q: np.ndarray, qd: np.ndarray, tip_p: np.ndarray, tip_R: np.ndarray,
                wrench_ee: np.ndarray, wrench_t_s: float, mtm_p: np.ndarray | None, mtm_R: np.ndarray | None,
                mtm_v: np.ndarray | None, mtm_t_s: float, pedal: bool, frame: np.ndarray | None, frame_t_s: float,
                frame_index: int, frame_cr: float, tip_force_n: np.ndarray | None = None) -> Observation:
    """``Observation(...)`` with every field given (:func:`~pcle_cli.frozen.frozen_instance`), once per
    control tick in the loop (``trial/loop.py``); ``tests/test_frameworks.py`` checks it against the class.
    """
    return frozen_instance(Observation, {
        "t_s": t_s, "q": q, "qd": qd, "tip_p": tip_p, "tip_R": tip_R, "wrench_ee": wrench_ee,
        "wrench_t_s": wrench_t_s, "mtm_p": mtm_p, "mtm_R": mtm_R, "mtm_v": mtm_v, "mtm_t_s": mtm_t_s,
        "pedal": pedal, "frame": frame, "frame_t_s": frame_t_s, "frame_index": frame_index, "frame_cr": frame_cr,
        "tip_force_n": tip_force_n})


@dataclass(frozen=True)
class Command:
    """A framework's output for one control tick.

    ``xd_des`` is the desired probe-tip twist ``[v; w]`` in the SHER base frame, which the
    mid-level QP turns into joint velocities. In the manual mode (``lateral == "hand"``) the
    probe is held freehand and ``xd_des`` is ignored: the loop puts the probe where the hand is.
    ``axial_mode`` says who moves the probe along the tissue normal this tick (``operator``,
    ``gradient``, ``explore``, ``repeat``, ``hold``, ``prior``, ...).
    """

    xd_des: np.ndarray
    axial_mode: str = "operator"
    info: dict[str, Any] = field(default_factory=dict)



def command(xd_des: np.ndarray, axial_mode: str, info: dict[str, Any]) -> Command:
    """``Command(xd_des, axial_mode, info)`` (:func:`~pcle_cli.frozen.frozen_instance`), in the fused framework ticks."""
    return frozen_instance(Command, {"xd_des": xd_des, "axial_mode": axial_mode, "info": info})


def zero_twist() -> np.ndarray:
    """A (6,) zero twist."""
    return np.zeros(6)
