"""Profile sections of the controllers: cooperative admittance, teleoperation, the
velocity QP and the safety monitor (``pcle_cli/control/``)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator

from pcle_cli.errors import ConfigError
from pcle_cli.profile.base import NonNegFloat, PosFloat, PosInt, Section
from pcle_cli.profile.faults import parse_fault


class CooperativeConfig(Section):
    """Admittance control (paper §II-A): X_dot_ee = alpha * F_ee."""

    alpha_um_s_per_n: PosFloat = 500.0
    #: Rotational admittance (rad/s per N m) on the sensed torque; 0 holds the orientation.
    alpha_rot_rad_s_per_nm: Annotated[float, Field(ge=0, le=100)] = 1.0
    #: ATI Nano17-like sensor: per-axis Gaussian noise std, quantisation step, bias std.
    force_noise_n: NonNegFloat = 0.002
    force_resolution_n: NonNegFloat = 0.003
    force_bias_n: NonNegFloat = 0.0
    torque_noise_nm: Annotated[float, Field(ge=0, le=1)] = 1.5e-5
    torque_resolution_nm: Annotated[float, Field(ge=0, le=1)] = 1.5625e-5
    torque_bias_nm: Annotated[float, Field(ge=0, le=1)] = 0.0


class TeleopConfig(Section):
    """Teleoperation from the MTM (paper §III)."""

    beta: PosFloat = 0.015
    k_p_n_per_m: NonNegFloat = 50.0
    b_n_s_per_m: NonNegFloat = 5.0
    k_r_nm_per_rad: NonNegFloat = 0.2
    #: Orientation of the SHER base in the MTM base (fixed-axis roll, pitch, yaw; degrees).
    mtm_sher_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Clamp of the commanded teleop twist eps/dt, theta/dt (linear mm/s, angular rad/s).
    max_linear_speed_mm_s: Annotated[float, Field(gt=0, le=1000)] = 5.0
    max_angular_speed_rad_s: Annotated[float, Field(gt=0, le=100)] = 0.5
    #: Where the virtual MTM base sits in the world (far from the eye and the SHER), metres.
    mtm_base_xyz_m: tuple[float, float, float] = (1.5, 0.0, 0.5)
    #: Joint damping of the virtual MTM, N m s/rad (low-friction arm).
    mtm_joint_damping_nms_per_rad: Annotated[float, Field(ge=0, le=0.05)] = 0.002
    #: Rate at which the virtual MTM's PyBullet client is stepped, Hz: a multiple of
    #: ``loop.control_hz`` that divides ``loop.physics_hz``; ``None`` (the default) is the control
    #: rate itself. Assumption (issue #15, fifteenth round): the arm's torques and the hand's force
    #: are set once per control period and held, and nothing reads the arm between control ticks,
    #: so its own client integrates the period in one step instead of three; ``loop.physics_hz``
    #: gives the model before that round (docs/decisions.md, "The MTM's client steps once per
    #: control period").
    mtm_step_hz: PosInt | None = None


class ControlConfig(Section):
    """Shared high-level control settings (hybrid law, QP)."""

    lock_orientation: bool = True
    qp_damping: NonNegFloat = 1e-6
    max_lateral_speed_mm_s: PosFloat = 2.0


class SafetyConfig(Section):
    """Safety monitor timeouts and guards (``pcle_cli/control/safety.py``) and injected faults.

    Watchdogs run on the loop's clock: a frame older than ``frame_stale_periods`` frame
    periods stops axial motion, one older than ``frame_timeout_s`` retracts the probe by
    ``retract_um`` along its axis (at ``retract_speed_mm_s``) and then holds; a force or MTM
    stream silent for ``stream_timeout_s`` stops lateral motion. ``max_axial_step_um`` bounds
    the advance per control tick (8 um at 200 Hz = 1.6 mm/s, above the auto-focus's
    20 um per frame = 1.2 mm/s). ``faults`` are injected faults, ``KIND@T[:DURATION]``
    (``pcle_cli/trial/faults.py``), added to by ``pcle run --inject``.
    """

    frame_stale_periods: Annotated[float, Field(ge=1.0, le=100.0)] = 2.0
    frame_timeout_s: Annotated[float, Field(gt=0, le=10.0)] = 0.2
    stream_timeout_s: Annotated[float, Field(gt=0, le=10.0)] = 0.03
    retract_um: Annotated[float, Field(ge=0, le=5000.0)] = 300.0
    retract_speed_mm_s: Annotated[float, Field(gt=0, le=5.0)] = 2.0
    max_axial_step_um: Annotated[float, Field(gt=0, le=100.0)] = 8.0
    #: Failed QPs in a row that latch FAULT (each failed QP alone gives zero velocity).
    qp_fail_limit: Annotated[int, Field(ge=1, le=100)] = 3
    #: Tracking error (lens displacement) beyond this many x robot.repeatability_um: blocked joint, FAULT.
    tracking_error_factor: Annotated[float, Field(gt=1.0, le=1000.0)] = 10.0
    #: An MTM sample implying a faster hand than this is a glitch (jump): HOLD.
    mtm_max_speed_m_s: Annotated[float, Field(gt=0, le=100.0)] = 1.0
    #: Inputs must be good this long before HOLD is released.
    hold_release_s: Annotated[float, Field(ge=0, le=10.0)] = 0.1
    #: A frame whose standard deviation is below this is blank (no structure).
    blank_std: Annotated[float, Field(ge=0, le=0.5)] = 0.003
    #: A frame with at least saturated_fraction of its pixels at or above saturated_level is saturated.
    saturated_level: Annotated[float, Field(gt=0, le=1.0)] = 0.98
    saturated_fraction: Annotated[float, Field(gt=0, le=1.0)] = 0.12
    #: With a tip force sensor fitted (``tip_force.fitted``), a measured tip force above this
    #: retracts the probe by ``retract_um`` and holds [mN]. Gupta, Jensen & de Juan, "Surgical
    #: forces and tactile perception during retinal microsurgery", MICCAI 1999: 75 % of the
    #: forces of retinal manipulation are below 7.5 mN (and most of them are not felt); 7.5 is
    #: also 7.5 sigma of the sensor's axial noise (no false trips).
    tip_force_limit_mn: Annotated[float, Field(gt=0, le=1000.0)] = 7.5
    #: The image-based guards (no advance on blank or saturated frames, the advance-rate
    #: limit max_axial_step_um) for the plain frameworks too, whose operator keeps the focus.
    #: Default off: the paper's traditional cooperative and teleoperated frameworks had none
    #: (paper §II-III); the auto-focus frameworks always have them. Stream watchdogs, the
    #: frame timeout and the joint limits stay on for every framework.
    image_guards_plain: bool = False
    faults: tuple[str, ...] = ()

    @field_validator("faults")
    @classmethod
    def _faults_parse(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for item in v:
            try:
                parse_fault(item)
            except ConfigError as exc:
                raise ValueError(str(exc)) from None
        return v
