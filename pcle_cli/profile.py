"""Typed, frozen run profiles: built-in defaults < profile YAML < CLI overrides.

A profile is a tree of frozen pydantic models. Unknown keys, wrong types and
out-of-range values are refused with a :class:`~pcle_cli.errors.ConfigError` whose
message names the key path, for example::

    focus.thresholds.t2: must be in (t1, 1], got 1.4

Units are in the key names (``_hz``, ``_s``, ``_um``, ``_mm``, ``_m``, ``_n``); SI
is used inside the library, conversions happen where a value is read.
Each subsystem owns its section class below; add fields to your own section only.
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from pcle_cli.errors import ConfigError

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
UnitFloat = Annotated[float, Field(ge=0, le=1)]


class Section(BaseModel):
    """Base of every profile section: frozen, strict about keys and types."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


class LoopConfig(Section):
    """Rates of the simulation loop (DESIGN §1): integer ticks of the physics rate."""

    physics_hz: PosInt = 600
    control_hz: PosInt = 200
    imaging_hz: PosInt = 60

    @field_validator("control_hz", "imaging_hz")
    @classmethod
    def _divides_physics(cls, v: int, info: ValidationInfo) -> int:
        physics = info.data.get("physics_hz")
        if physics is not None and physics % v != 0:
            raise ValueError(f"must divide loop.physics_hz ({physics})")
        return v


class RobotConfig(Section):
    """The 5-DOF Steady-Hand Eye Robot: prismatic x, y, z, tilt, roll, then the probe.

    Geometry (``pcle_cli/sim/robot.py``): the z carriage carries the tilt axis (about
    base x) at height ``base_height_m + q_z``; the roll joint sits ``tilt_offset_m``
    below it and the probe shaft (``probe_length_m``) ends in the lens. At q = 0 the
    probe points straight down (-z). Joint order: x, y, z (m), tilt, roll (rad).
    """

    base_height_m: Annotated[float, Field(gt=0, le=1.0)] = 0.0585
    tilt_offset_m: Annotated[float, Field(ge=0, le=0.5)] = 0.030
    probe_length_m: Annotated[float, Field(gt=0.02, le=0.5)] = 0.040
    probe_diameter_m: Annotated[float, Field(gt=0, le=0.005)] = 0.001
    joint_lower: tuple[float, float, float, float, float] = (-0.02, -0.02, -0.04, -0.5, -3.1416)
    joint_upper: tuple[float, float, float, float, float] = (0.02, 0.02, 0.02, 0.5, 3.1416)
    joint_velocity_limit: tuple[PosFloat, PosFloat, PosFloat, PosFloat, PosFloat] = (0.005, 0.005, 0.005, 0.5, 1.0)
    resolution_um: Annotated[float, Field(gt=0, le=100.0)] = 1.0
    repeatability_um: Annotated[float, Field(ge=0, le=100.0)] = 3.0
    pid_position_gain: Annotated[float, Field(gt=0, le=1.0)] = 1.0
    pid_velocity_gain: Annotated[float, Field(ge=0, le=10.0)] = 1.0
    max_force_n: Annotated[float, Field(gt=0, le=1000.0)] = 50.0
    link_mass_kg: Annotated[float, Field(gt=0, le=10.0)] = 0.01
    solver_iterations: Annotated[int, Field(gt=0, le=1000)] = 50

    @field_validator("joint_upper")
    @classmethod
    def _upper_above_lower(cls, v: tuple[float, ...], info: ValidationInfo) -> tuple[float, ...]:
        lower = info.data.get("joint_lower")
        if lower is not None and any(u <= lo for u, lo in zip(v, lower)):
            raise ValueError(f"must be above robot.joint_lower {tuple(lower)} for every joint, got {tuple(v)}")
        return v


class EyeConfig(Section):
    """The eye phantom (paper §IV): a 30 mm sphere with a 10 mm opening at the top."""

    outer_diameter_mm: PosFloat = 30.0
    wall_mm: PosFloat = 1.0
    opening_mm: PosFloat = 10.0


class TissueConfig(Section):
    """The uneven retina (tissue paper) on the inner bottom of the phantom.

    The relief is a seeded sum of ``n_modes`` random Fourier modes (a Gaussian random
    field with a Gaussian correlation of length ``correlation_length_mm``); its standard
    deviation is half of ``relief_amplitude_um``, so peaks reach about +-amplitude.
    ``surface: plane`` replaces the sphere by the plane through the posterior pole.
    """

    relief_amplitude_um: Annotated[float, Field(ge=0, le=2000.0)] = 100.0
    correlation_length_mm: Annotated[float, Field(gt=0.05, le=100.0)] = 1.0
    n_modes: Annotated[int, Field(gt=0, le=1024)] = 48
    surface: Literal["sphere", "plane"] = "sphere"


class PatientStep(Section):
    """A sudden eye displacement at ``t_s`` by ``dz_um`` (positive: towards the probe)."""

    t_s: NonNegFloat
    dz_um: float


class PatientConfig(Section):
    """Patient motion: the eye translation as a function of time (``pcle_cli/sim/patient.py``).

    ``sinusoid``: breathing-like, ``amplitude_um`` at ``frequency_hz`` with a seeded phase,
    mostly along z (``lateral_fraction`` of the amplitude goes to a seeded lateral
    direction). ``steps``: sudden displacements (``dz_um`` > 0 moves the eye up, towards
    the probe). ``both``: their sum.
    """

    kind: Literal["none", "sinusoid", "steps", "both"] = "none"
    amplitude_um: Annotated[float, Field(ge=0, le=5000.0)] = 50.0
    frequency_hz: Annotated[float, Field(gt=0, le=50.0)] = 0.25
    lateral_fraction: UnitFloat = 0.1
    steps: tuple[PatientStep, ...] = ()


class ImagingConfig(Section):
    """The pCLE imaging model (paper §II, DESIGN §6)."""

    frame_px: Annotated[int, Field(ge=64, le=2048)] = 512
    fov_um: Annotated[float, Field(ge=50.0, le=2000.0)] = 600.0
    focus_distance_um: Annotated[float, Field(ge=50.0, le=5000.0)] = 690.0
    core_removal: Literal["gaussian", "none"] = "gaussian"
    raw_output: bool = False
    # Bundle (Fujikura FIGH-30-800G, paper §II): cores over the field-of-view disc.
    cores_n: Annotated[int, Field(ge=1000, le=200_000)] = 30_000
    core_diameter_frac: Annotated[float, Field(gt=0.1, le=1.0)] = 0.6
    core_jitter_frac: Annotated[float, Field(ge=0.0, le=0.3)] = 0.08
    core_transmission_sd: Annotated[float, Field(ge=0.0, le=0.5)] = 0.05
    # Optics: tan of the collection half-angle (blur radius per um of defocus), floor sigma.
    defocus_slope: Annotated[float, Field(gt=0.0, le=1.0)] = 0.048
    psf_floor_um: Annotated[float, Field(gt=0.0, le=20.0)] = 1.2
    collection_d0_um: Annotated[float, Field(gt=0.0, le=10_000.0)] = 1000.0
    exposure_s: Annotated[float, Field(gt=0.0, le=0.1)] = 1.0 / 60.0
    # Detector, photo-electrons per pixel (texture value 1 at contact).
    photons_peak_e: Annotated[float, Field(gt=0.0, le=1e8)] = 5e6
    read_noise_e: Annotated[float, Field(ge=0.0, le=1000.0)] = 10.0
    full_scale_e: Annotated[float, Field(gt=0.0, le=1e8)] = 4e6
    # Tissue-paper texture.
    texture_extent_mm: Annotated[float, Field(ge=6.0, le=12.0)] = 6.4
    texture_px_um: Annotated[float, Field(ge=0.5, le=2.0)] = 1.0
    fibre_density_per_mm2: Annotated[float, Field(gt=0.0, le=200.0)] = 22.0
    floc_contrast: Annotated[float, Field(ge=0.0, le=2.0)] = 1.0
    grain_contrast: Annotated[float, Field(ge=0.0, le=3.0)] = 2.0
    # Display black point of the processed frame (background + noise floor), photo-electrons.
    black_level_e: Annotated[float, Field(ge=0.0, le=1e5)] = 0.0
    # Field profile not flattened by the pipeline: relative fall-off of collected light at the
    # bundle edge (GRIN lens vignetting + core NA roll-off), 0 = flat field.
    vignetting_edge_frac: Annotated[float, Field(ge=0.0, le=0.9)] = 0.5
    # Non-confocal glow (inter-core coupling of out-of-focus fluorescence): share of the mean
    # collected light, centre-peaked with a Gaussian of this fraction of the bundle radius.
    glow_frac: Annotated[float, Field(ge=0.0, le=5.0)] = 1.0
    glow_sigma_frac: Annotated[float, Field(gt=0.05, le=5.0)] = 0.4
    # Processed frame: bin factor after core removal (resolution is limited to ~2 core spacings).
    output_bin_n: Annotated[int, Field(ge=1, le=4)] = 2


class ThresholdsConfig(Section):
    """Focus thresholds on CR (paper §II): T1 out of range, T2 in focus."""

    t1: UnitFloat = 0.10
    t2: float = 0.47

    @field_validator("t2")
    @classmethod
    def _t2_above_t1(cls, v: float, info: ValidationInfo) -> float:
        t1 = info.data.get("t1")
        if t1 is not None and not (t1 < v <= 1.0):
            raise ValueError(f"must be in (t1, 1], got {v}")
        return v


class FocusConfig(Section):
    """Auto-focus (Algorithms 1 and 2, DESIGN §5).

    ``gain_um`` is Algorithm 1's g (step = g (1 - q)); ``resolution_um`` the "ROBOT
    RESOLUTION" of both algorithms; ``max_step_um`` bounds every autonomous step per
    call (a safety guard, 20 um = 1.2 mm/s at 60 Hz, a tenth of the 200 um focus
    range); ``min_standoff_um``: inside the registration region no advance may take
    the probe more than this below the prior model's in-focus surface;
    ``region_margin_um`` widens the registration polygon (the task path runs on
    its perimeter); ``registration_samples_n`` in-focus samples are fitted.
    """

    thresholds: ThresholdsConfig = ThresholdsConfig()
    gain_um: Annotated[float, Field(gt=0, le=500)] = 20.0
    direction_rule: Literal["gradient", "paper-literal"] = "gradient"
    resolution_um: Annotated[float, Field(gt=0, le=100)] = 1.0
    axial: Literal["optimizer", "prior", "combined"] = "combined"
    max_step_um: Annotated[float, Field(gt=0, le=200)] = 20.0
    min_standoff_um: Annotated[float, Field(ge=0, le=2000)] = 400.0
    region_margin_um: Annotated[float, Field(ge=0, le=5000)] = 300.0
    registration_samples_n: Annotated[int, Field(ge=6, le=1000)] = 20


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


class OperatorConfig(Section):
    """The simulated operator: one model and one parameter set for every framework.

    Sources of the defaults are given per field. Riviere, Rader & Khosla 1997,
    "Characteristics of hand motion of eye surgeons" (IEEE EMBS): 49 um RMS while holding
    still, 202 um range, most voluntary power below 2 Hz. MacLachlan et al. 2013,
    "Characterization of physiological tremor..." (PMC3989364): 3-D RMS error 144 um free,
    258 um in an eye model, peak 349-696 um, spectral peak 6-12 Hz, tremor RMS 50-200 um.
    Singh & Riviere 2002 (cited by the paper, §I): tremor of several hundred um.
    """

    #: Scanning speed along the path with a good image [mm/s]. Paper §V: the hybrid
    #: frameworks' task time without registration, 44-51 s for a 9 mm perimeter.
    speed_mm_s: float = Field(0.2, gt=0, le=5.0)
    #: Pure-pursuit look-ahead [mm]: a quarter of the ~0.6 mm pCLE field of view (paper §I).
    lookahead_mm: float = Field(0.15, gt=0, le=2.0)
    #: Axial hand speed when the image is dark or bright [mm/s]; ~ voluntary fine motion,
    #: below the 2 Hz voluntary band of Riviere 1997 over the ~1.8 mm stand-off.
    axial_speed_mm_s: float = Field(0.3, gt=0, le=5.0)
    #: Axial hill-climbing speed on sharpness [mm/s]: the 200 um focus range (paper §I)
    #: crossed in ~2 s; with the reaction delay this gives ~20 um over-correction.
    climb_speed_mm_s: float = Field(0.1, gt=0, le=2.0)
    #: Fraction of climb_speed_mm_s kept when the image already looks sharp (fine adjustment).
    climb_min_fraction: float = Field(0.25, ge=0, le=1)
    #: Physiological tremor, RMS per axis of the band-limited part [um] (Riviere 1997: 49 um;
    #: MacLachlan 2013: 50-200 um).
    tremor_um: float = Field(50.0, ge=0, le=1000.0)
    #: Tremor band [Hz] (MacLachlan 2013: 6-12 Hz peak; commonly 8-12 Hz).
    tremor_band_hz: tuple[PosFloat, PosFloat] = (8.0, 12.0)
    #: Low-frequency drift, RMS per axis [um]: with tremor_um gives a 3-D RMS of ~190 um,
    #: between MacLachlan 2013's 144 um (free) and 258 um (eye model).
    drift_um: float = Field(100.0, ge=0, le=2000.0)
    #: Drift band [Hz], 1/f-like power (Riviere 1997: substantial motion below 1-2 Hz).
    drift_band_hz: tuple[PosFloat, PosFloat] = (0.05, 1.0)
    #: Visual reaction delay [s]: simple visual reaction time ~0.15-0.25 s (Woods et al. 2015,
    #: Front. Hum. Neurosci. 9:131); visuomotor tracking delay ~0.2 s (Miall et al. 1993).
    reaction_delay_s: float = Field(0.2, ge=0, le=1.0)
    #: SD of the perceived sharpness per frame, in CR units: ~6 % of CR at focus, a blur
    #: discrimination Weber fraction of the order reported by Watson & Ahumada 2011 (J. Vis.).
    perception_noise: float = Field(0.03, ge=0, le=0.5)
    #: SD of the perceived mean brightness per frame (fraction of full scale); intensity
    #: discrimination Weber fraction of a few % (Weber-Fechner, photopic).
    brightness_noise: float = Field(0.03, ge=0, le=0.5)
    #: SD of the tip's lateral position seen through the microscope [um]: surgical
    #: microscopes resolve ~10-20 um; human vernier localisation is of that order.
    position_noise_um: float = Field(20.0, ge=0, le=500.0)
    #: A blurry image dimmer than dark_ratio x the in-focus brightness looks dark (too far:
    #: advance at axial speed); back-focus dims the image (paper §I, probe-view figure).
    dark_ratio: float = Field(0.5, gt=0, lt=1)
    #: A blurry image brighter than bright_ratio x the in-focus brightness looks bright, near
    #: saturation (too close: retract at axial speed); front-focus brightens it (paper §I).
    bright_ratio: float = Field(1.6, gt=1, le=100)
    #: Prior of the in-focus mean brightness (learned in the paper's ~10 min familiarisation,
    #: §V); the operator updates it online from every image that looks sharp.
    brightness_focus: float = Field(0.5, gt=0, le=1)
    #: Perceived sharpness at which the image looks good: full speed (paper's T2 = 0.47).
    sharp_good: float = Field(0.47, gt=0, le=1)
    #: Perceived sharpness below which the operator waits for focus before moving on.
    sharp_poor: float = Field(0.25, ge=0, lt=1)
    #: After this long crawling slower than patience_fraction (the image poor, or only barely
    #: better than sharp_poor) the operator moves on anyway [s].
    patience_s: float = Field(3.0, gt=0, le=60.0)
    #: Speed fraction used once patience has run out.
    patience_fraction: float = Field(0.3, gt=0, le=1)
    #: Hand (grip) stiffness [N/m]: relaxed precision grip / fingertip, 100-500 N/m
    #: (Hajian & Howe 1997, J. Biomech. Eng.; Kuchenbecker et al. 2003).
    hand_stiffness_n_per_m: float = Field(300.0, gt=0, le=5000.0)
    #: Hand damping [N s/m], ~5 N s/m (Hajian & Howe 1997: 1-5 N s/m at the fingertip).
    hand_damping_n_s_per_m: float = Field(5.0, ge=0, le=100.0)
    #: Time constant of the grip force build-up [s]: neuromuscular activation ~0.05-0.1 s.
    grip_time_constant_s: float = Field(0.1, gt=0, le=2.0)
    #: Largest force the hand applies to a handle [N]: "a few newtons" (DESIGN §5.6).
    max_hand_force_n: float = Field(3.0, gt=0, le=20.0)
    #: Comfortable MTM hand workspace radius before clutching [mm] (dVRK MTM workspace is
    #: a few hundred mm; users clutch well inside it).
    mtm_workspace_radius_mm: float = Field(60.0, gt=0, le=500.0)
    #: Hand speed while repositioning the MTM during a clutch [mm/s].
    mtm_reposition_speed_mm_s: float = Field(100.0, gt=0, le=1000.0)

    @field_validator("tremor_band_hz", "drift_band_hz")
    @classmethod
    def _band_ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError(f"must be (low, high) with low < high, got {v}")
        return v

    @field_validator("sharp_poor")
    @classmethod
    def _poor_below_good(cls, v: float, info: ValidationInfo) -> float:
        good = info.data.get("sharp_good")
        if good is not None and not v < good:
            raise ValueError(f"must be below sharp_good ({good}), got {v}")
        return v


class TaskConfig(Section):
    """The scanning task: the path and the start stand-off.

    ``path`` is ``"triangle"`` (an equilateral triangle of ``side_mm`` centred on the
    posterior pole; DESIGN §5.7: 3 mm, the user study's size, paper §V) or a CSV/YAML file
    of ``x_mm, y_mm`` waypoints relative to the pole.
    """

    path: str = "triangle"
    side_mm: float = Field(3.0, gt=0, le=10.0)
    start_clearance_um: PosFloat = 2500.0
    duration_s: PosFloat = 180.0
    #: Distance to a vertex that counts as reaching it [mm] (~ a sixth of the pCLE field of view).
    done_tolerance_mm: float = Field(0.1, gt=0, le=2.0)
    #: Close the path back to its first waypoint.
    closed: bool = True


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
    (``pcle_cli/faults.py``), added to by ``pcle run --inject``.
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
    faults: tuple[str, ...] = ()

    @field_validator("faults")
    @classmethod
    def _faults_parse(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        from pcle_cli.faults import parse_fault  # the grammar lives with the injector

        for item in v:
            try:
                parse_fault(item)
            except ConfigError as exc:
                raise ValueError(str(exc)) from None
        return v


#: Names of the non-character keys the interactive key reader decodes (single printable
#: characters are valid key names too, e.g. ``"w"``).
SPECIAL_KEYS: frozenset[str] = frozenset({
    "up", "down", "left", "right", "pgup", "pgdn", "home", "end", "insert", "delete",
    "space", "enter", "tab", "esc", "backspace",
})

KeyTuple = Annotated[tuple[str, ...], Field(min_length=1, max_length=8)]


class InteractiveConfig(Section):
    """Interactive runs (``pcle run --input keyboard``, ``--gui``): key bindings, speeds, dashboard.

    Each ``key_*`` field lists the keys bound to one action: names from ``SPECIAL_KEYS``
    (``up``, ``pgdn``, ``space``, ...) or single printable characters. Terminals send no key
    releases, so a key counts as held for ``key_hold_s`` after its last (auto-repeated) press;
    ``key_stop`` releases everything at once.
    """

    #: Probe-tip speed commanded by a held lateral key [mm/s] (the operator model's is 0.2).
    lateral_speed_mm_s: float = Field(0.3, gt=0, le=5.0)
    #: Probe-tip speed commanded by a held axial key [mm/s].
    axial_speed_mm_s: float = Field(0.2, gt=0, le=5.0)
    #: Factor applied per press of ``key_faster`` / ``key_slower``, and its bounds.
    speed_step: float = Field(1.5, gt=1.0, le=4.0)
    speed_scale_min: float = Field(0.1, gt=0, le=1.0)
    speed_scale_max: float = Field(10.0, ge=1.0, le=100.0)
    #: How long a key counts as held after its last press [s] (covers the terminal's auto-repeat delay).
    key_hold_s: float = Field(0.55, gt=0.02, le=2.0)
    #: Dashboard refresh rate [Hz] (the pCLE frame is redrawn at this rate).
    dashboard_hz: float = Field(12.0, ge=10.0, le=60.0)
    #: Widest frame view in character cells (the frame is square: half as many lines); bounds
    #: the drawing cost on large terminals (about 1.5 us per cell).
    frame_max_px: int = Field(96, ge=16, le=400)
    #: Lateral: +x (right), -x (left), +y (forward, up on the map), -y (back).
    key_right: KeyTuple = ("right", "d")
    key_left: KeyTuple = ("left", "a")
    key_forward: KeyTuple = ("up",)
    key_back: KeyTuple = ("down",)
    #: Axial: advance towards the tissue (-z), retract away from it (+z).
    key_advance: KeyTuple = ("pgdn", "w")
    key_retract: KeyTuple = ("pgup", "s")
    #: MTM clutch (teleop frameworks; the activation pedal elsewhere: released, the hand lets go).
    key_clutch: KeyTuple = ("space",)
    key_stop: KeyTuple = ("x", "enter")
    key_faster: KeyTuple = ("+", "=")
    key_slower: KeyTuple = ("-", "_")
    key_quit: KeyTuple = ("q",)

    @field_validator("key_right", "key_left", "key_forward", "key_back", "key_advance", "key_retract",
                     "key_clutch", "key_stop", "key_faster", "key_slower", "key_quit")
    @classmethod
    def _known_keys(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for k in v:
            if not (k in SPECIAL_KEYS or (len(k) == 1 and k.isprintable() and k != " ")):
                raise ValueError(f"unknown key {k!r}; use one printable character or one of {', '.join(sorted(SPECIAL_KEYS))}")
        return v

    @field_validator("speed_scale_max")
    @classmethod
    def _scale_bounds(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("speed_scale_min")
        if lo is not None and v < lo:
            raise ValueError(f"must be >= interactive.speed_scale_min ({lo})")
        return v


class Profile(Section):
    """The whole resolved profile."""

    name: str = "default"
    seed: Annotated[int, Field(ge=0)] = 0
    loop: LoopConfig = LoopConfig()
    robot: RobotConfig = RobotConfig()
    eye: EyeConfig = EyeConfig()
    tissue: TissueConfig = TissueConfig()
    patient: PatientConfig = PatientConfig()
    imaging: ImagingConfig = ImagingConfig()
    focus: FocusConfig = FocusConfig()
    cooperative: CooperativeConfig = CooperativeConfig()
    teleop: TeleopConfig = TeleopConfig()
    operator: OperatorConfig = OperatorConfig()
    task: TaskConfig = TaskConfig()
    control: ControlConfig = ControlConfig()
    safety: SafetyConfig = SafetyConfig()
    interactive: InteractiveConfig = InteractiveConfig()


# --------------------------------------------------------------------------- loading


def profile_dirs() -> list[Path]:
    """Folders searched for built-in profiles: the installed copy, then the source tree."""
    here = Path(__file__).resolve().parent
    return [d for d in (here / "_profiles", here.parent / "profiles") if d.is_dir()]


def builtin_profile_names() -> list[str]:
    """Names of the built-in profiles (``default``, ``paper``, ...)."""
    names: set[str] = set()
    for d in profile_dirs():
        names.update(p.stem for p in d.glob("*.yaml"))
    return sorted(names)


def _profile_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ConfigError(f"profile file {name_or_path!r} not found; give a path to a YAML file or one of: {', '.join(builtin_profile_names())}")
        return p
    for d in profile_dirs():
        cand = d / f"{name_or_path}.yaml"
        if cand.is_file():
            return cand
    names = builtin_profile_names()
    close = difflib.get_close_matches(name_or_path, names, n=3)
    hint = f"did you mean {', '.join(close)}?" if close else f"built-in profiles: {', '.join(names)}"
    raise ConfigError(f"unknown profile {name_or_path!r}; {hint}")


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"profile {path}: malformed YAML{where}; fix the syntax") from None
    except OSError as exc:
        raise ConfigError(f"profile {path}: cannot read ({exc.strerror})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"profile {path}: top level must be a mapping of sections, got {type(data).__name__}")
    return data


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Return ``base`` updated recursively by ``over`` (neither is modified)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def dotted_to_nested(overrides: dict[str, Any]) -> dict[str, Any]:
    """Turn ``{"focus.thresholds.t2": 0.5}`` into ``{"focus": {"thresholds": {"t2": 0.5}}}``."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    model: Any = Profile
    for part in loc:
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            return None
        ann = fields[part].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model


def _format_error(err: Any) -> str:
    loc = tuple(err["loc"])
    path = ".".join(str(p) for p in loc)
    kind = err["type"]
    value = err.get("input")
    if kind == "extra_forbidden":
        parent = _model_at(tuple(loc[:-1]))
        valid = sorted(parent.model_fields) if parent is not None else []
        close = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        hint = f"did you mean {close[0]!r}?" if close else f"valid keys: {', '.join(valid)}"
        return f"{path}: unknown key; {hint}"
    if kind == "missing" and loc and isinstance(loc[-1], int):
        return f"{'.'.join(str(p) for p in loc[:-1])}: too few items (item {loc[-1]} missing)"
    if kind == "too_long":
        return f"{path}: too many items, got {value!r}"
    msg = str(err["msg"])
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    msg = msg.replace("Input should be", "must be")
    if "got" not in msg and kind != "missing":
        msg = f"{msg}, got {value!r}"
    return f"{path}: {msg}"


def build_profile(data: dict[str, Any]) -> Profile:
    """Validate a nested mapping into a :class:`Profile` or raise :class:`ConfigError`."""
    try:
        return Profile.model_validate(_lists_to_tuples(data))
    except ValidationError as exc:
        raise ConfigError(_format_error(exc.errors()[0])) from None


def _lists_to_tuples(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _lists_to_tuples(v) for k, v in data.items()}
    if isinstance(data, list):
        return tuple(_lists_to_tuples(v) for v in data)
    return data


def load_profile(name_or_path: str = "default", overrides: dict[str, Any] | None = None) -> Profile:
    """Resolve a profile: built-in defaults < the named profile or file < ``overrides``.

    ``overrides`` may use dotted keys (``{"focus.gain_um": 10}``) or nested mappings.
    """
    path = _profile_path(name_or_path)
    data = _read_yaml(path)
    data.setdefault("name", path.stem)
    if overrides:
        data = deep_merge(data, dotted_to_nested(overrides))
    return build_profile(data)


def profile_to_dict(profile: Profile) -> dict[str, Any]:
    """A plain, JSON- and YAML-safe mapping of the resolved profile."""
    return _tuples_to_lists(profile.model_dump(mode="python"))


def _tuples_to_lists(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _tuples_to_lists(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_tuples_to_lists(v) for v in data]
    return data


def parse_set_option(items: list[str]) -> dict[str, Any]:
    """Parse repeated ``--set key.path=value`` options; values are read as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set focus.gain_um=10")
        key, _, raw = item.partition("=")
        try:
            out[key.strip()] = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError(f"--set {item!r}: value is not valid YAML") from None
    return out
