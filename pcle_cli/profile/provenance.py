"""Where every simulation and operator value comes from: one entry per profile field and model constant.

DESIGN §2: every constant of the simulation and the operator records its source, as one of

- ``literature``: a published value; ``source`` is the citation;
- ``paper-calibration``: set from one of the paper's *results* (not its printed hardware
  specifications, which are literature); ``source`` names the result, and ``sets`` lists the
  study metrics whose level the value sets. Those metrics are reported but left out of the
  agreement count (:func:`calibrated_outcomes`): agreeing with the paper there is an echo of the
  input, not evidence;
- ``assumption``: chosen without a source; ``source`` says why this value. Assumptions are
  what ``pcle sensitivity --assumptions`` varies (over ``span``, by default half to twice the
  value within the field's valid range).

**Adding a field or a constant.** Give it an entry in :data:`SOURCES` (the key is the dotted
profile path, ``operator.tremor_um``, or for a module constant the module path and name,
``pcle_cli.operator.model.COMPARE_S``). ``tests/test_provenance.py`` fails, naming the key, for a
field of a :data:`SECTIONS` section or a public upper-case constant of a :data:`CONSTANT_MODULES`
module without an entry, and for an entry that names nothing. A constant that does not change
what is simulated (a random-stream id, a cache or block size, a numerical tolerance) goes into
:data:`NOT_PARAMETERS` with the reason instead. Then regenerate the table:
``pcle profile provenance --out docs/provenance.md``.

This module is data only (the base layer); ``pcle_cli.studies.provenance`` reads the values
from the profile and the modules and writes the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Kind = Literal["literature", "paper-calibration", "assumption"]
#: The three kinds of source, in table order.
KINDS: tuple[Kind, ...] = ("literature", "paper-calibration", "assumption")

#: Profile sections whose every field must have an entry.
SECTIONS: tuple[str, ...] = ("operator", "task", "imaging", "tissue", "patient", "eye", "robot")
#: Modules whose public upper-case numeric constants must have an entry (or be in NOT_PARAMETERS).
CONSTANT_MODULES: tuple[str, ...] = (
    "pcle_cli.operator.model", "pcle_cli.operator.perception", "pcle_cli.operator.vision", "pcle_cli.operator.tremor",
    "pcle_cli.operator.path", "pcle_cli.operator.hand", "pcle_cli.operator.population",
    "pcle_cli.sim.imaging", "pcle_cli.sim.texture", "pcle_cli.sim.tissue", "pcle_cli.sim.patient",
)

#: Unit by key suffix (the first that matches), for entries that give no unit.
UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_n_s_per_m", "N s/m"), ("_n_per_m", "N/m"), ("force_n", "N"), ("_mm_s", "mm/s"),
    ("_per_mm2", "mm/mm^2"), ("_um", "um"), ("_mm", "mm"), ("_hz", "Hz"), ("_kg", "kg"),
    ("_m", "m"), ("_s", "s"), ("_e", "photo-electrons"), ("_px", "px"), ("_frac", "1"),
    ("_ratio", "1"), ("_fraction", "1"), ("_n", "count"),
)


@dataclass(frozen=True)
class Source:
    """The source of one value.

    Attributes
    ----------
    kind : ``literature``, ``paper-calibration`` or ``assumption``.
    source : the citation, the paper's result it was set from, or why it was assumed.
    unit : the value's unit (``"1"`` when dimensionless); ``None`` reads it from the key's suffix.
    sets : study metrics whose level a paper-calibration value sets (left out of the agreement count).
    span : for an assumption, the plausible range ``pcle sensitivity --assumptions`` varies it over
        (``None``: half to twice the value, within the field's range).
    varies : ``False`` for an assumption that is a choice of output or sampling rather than a
        property of the simulated world (``--assumptions`` leaves it alone; ``--vary`` still can).
    """

    kind: Kind
    source: str
    unit: str | None = None
    sets: tuple[str, ...] = ()
    span: tuple[float, float] | None = None
    varies: bool = True


def lit(citation: str, unit: str | None = None) -> Source:
    """A ``literature`` source."""
    return Source("literature", citation, unit)


def cal(result: str, sets: tuple[str, ...] = (), unit: str | None = None) -> Source:
    """A ``paper-calibration`` source: ``result`` is the paper's result the value was set from."""
    return Source("paper-calibration", result, unit, sets=sets)


def asm(reason: str, unit: str | None = None, span: tuple[float, float] | None = None, varies: bool = True) -> Source:
    """An ``assumption``: ``reason`` says why this value."""
    return Source("assumption", reason, unit, span=span, varies=varies)


_RIVIERE = "Riviere, Rader & Khosla 1997, Characteristics of hand motion of eye surgeons, IEEE EMBS"
_MACLACHLAN = "MacLachlan et al. 2013, Characterization of physiological tremor (PMC3989364)"
_CR_CURVE = ("the paper's CR against distance (threshold figure: CR 0.45 at 0.51 mm, 0.47 at 0.62 mm, 0.61 at "
             "0.69 mm; focus range about 200 um, §I; back-focus at 1.16 mm, out of range at 2.34 mm, probe-view "
             "figure), met by `pcle sweep` on seeds 0-3")

#: Source of every field of :data:`SECTIONS` and every constant of :data:`CONSTANT_MODULES`.
SOURCES: dict[str, Source] = {
    # ---------------------------------------------------------------- operator (pcle_cli/profile/operator.py)
    "operator.speed_mm_s": cal(
        "the user study's hybrid task times without registration, 44-51 s for the 9 mm perimeter of the 3 mm "
        "triangle (§V-C); the registration is one lap at the same speed, so the time with registration (about "
        "double) follows too", sets=("task_time_s", "task_time_no_reg_s")),
    "operator.lookahead_mm": asm("a quarter of the ~0.6 mm pCLE field of view (paper §I): the operator aims at a "
                                 "point inside the image"),
    "operator.axial_speed_mm_s": asm("voluntary fine axial motion over the ~1.8 mm stand-off within a few seconds, "
                                     "below the 2 Hz voluntary band of " + _RIVIERE),
    "operator.climb_speed_mm_s": asm("the 200 um focus range (paper §I) crossed in about 2 s"),
    "operator.climb_min_fraction": asm("slower, fine adjustment once the image already looks sharp", unit="1"),
    "operator.tremor_um": lit(_RIVIERE + ": 49 um RMS while holding still; " + _MACLACHLAN + ": tremor RMS 50-200 um"),
    "operator.tremor_band_hz": lit(_MACLACHLAN + ": spectral peak 6-12 Hz; physiological tremor 8-12 Hz"),
    "operator.drift_um": lit("with tremor_um a 3-D RMS of ~190 um, between the 144 um (free hand) and 258 um (eye "
                             "model) of " + _MACLACHLAN),
    "operator.drift_band_hz": lit(_RIVIERE + ": most voluntary and drift power below 1-2 Hz"),
    "operator.reaction_delay_s": lit("Woods et al. 2015, Front. Hum. Neurosci. 9:131: simple visual reaction time "
                                     "0.15-0.25 s; Miall et al. 1993: visuomotor tracking delay ~0.2 s"),
    # perceived sharpness (issue #16: operator/vision.py, a model of the displayed image, not CR)
    "operator.sharpness_model": asm("which model of human blur perception the operator applies to the displayed "
                                    "frame; normalised-blur: contrast-normalised fine-to-coarse visible energy "
                                    "(Heeger 1992 normalisation; perceived blur nearly contrast-invariant, Georgeson "
                                    "et al. 2007, J. Vis. 7(13):7; Field & Brady 1997, Vision Res. 37:3367)",
                                    unit="name", varies=False),
    "operator.blur_split_cpd": asm("fine/coarse split where the in-focus retinal texture's visible energy lies on "
                                   "the display (2-6 c/deg at 14 deg); the coarse band is the two octaves below",
                                   unit="cycles/deg", span=(2.0, 3.0)),
    "operator.normalisation_contrast": asm("semi-saturation contrast of the normalisation, of the order of the "
                                           "contrast detection threshold (0.3-1 %: Campbell & Robson 1968, J. Physiol. "
                                           "197:551; Foley 1994, JOSA A 11:1710)", unit="RMS contrast",
                                           span=(0.003, 0.03)),
    "operator.display_field_deg": asm("visual angle of the displayed pCLE image: a ~15 cm wide image on the monitor "
                                      "viewed from ~60 cm", unit="deg"),
    "operator.weber_fraction": asm("SD of one look's log percept; suprathreshold contrast discrimination "
                                   "thresholds are 10-20 % of the pedestal (Legge & Foley 1980, JOSA 70:1458; Legge "
                                   "1981, Vision Res. 21:457): a value within that range", unit="log units",
                                   span=(0.08, 0.3)),
    "operator.visual_integration_s": lit("temporal integration of one look, Bloch's law ~0.1 s: Watson 1986, Handbook "
                                         "of Perception and Human Performance, ch. 6"),
    "operator.good_jnd_n": asm("'sharp enough' two discrimination steps below the sharpest image seen in "
                               "familiarisation; learned from the operator's own percepts, no controller threshold",
                               unit="Weber fractions", span=(1.0, 4.0)),
    "operator.poor_jnd_n": asm("'poor' twice as far below the best seen as 'good'", unit="Weber fractions",
                               span=(2.5, 8.0)),
    "operator.practice_clearances_um": asm("familiarisation (paper §V, ~10 min with the system) covers the whole "
                                           "working range, contact to out of range", varies=False),
    "operator.practice_frames_n": asm("one practice frame per 100 um of the working range", varies=False),
    "operator.practice_looks_n": asm("about 0.5 s at each practice stand-off, one look per visual_integration_s",
                                     varies=False),
    # motor noise where the hand acts (issue #16: operator/hand.py)
    "operator.motor_noise_fraction": asm("signal-dependent motor noise (Harris & Wolpert 1998, Nature 394:780); force "
                                         "steadiness in precision grip has a CV of a few % (Jones, Hamilton & Wolpert "
                                         "2002, J. Neurophysiol. 88:1533; Galganski et al. 1993, J. Neurophysiol. "
                                         "69:2108): a value within that range", unit="1", span=(0.02, 0.1)),
    "operator.motor_noise_tau_s": asm("correlation time of the motor noise: the muscle's low-pass, twitch contraction "
                                      "times of tens of ms"),
    "operator.hand_gain_error": asm("the nominal operator's mapping error is 0; participants draw it (SPREADS)",
                                    unit="1", varies=False),
    "operator.gain_adaptation_tau_s": asm("slow visuomotor recalibration over about a minute of use (Krakauer et al. "
                                          "2000, J. Neurosci. 20:8916, report adaptation over tens of trials)"),
    "operator.brightness_noise": asm("SD of perceived brightness, a few % of full scale, the order of photopic "
                                     "luminance-discrimination Weber fractions; not measured for pCLE displays",
                                     unit="1 (full scale)"),
    "operator.position_noise_um": asm("tip position seen through the microscope: surgical microscopes resolve "
                                      "~10-20 um and vernier localisation is of that order"),
    "operator.search_start_mm": asm("lost focus, the operator sweeps in and out; the first sweep spans the pCLE's "
                                    "~200 um focus range (paper §I)", span=(0.1, 0.4)),
    "operator.search_max_mm": asm("largest in-and-out sweep: four focus ranges, inside the ~0.7 mm stand-off of the "
                                  "focal plane", span=(0.4, 1.6)),
    "operator.dark_ratio": asm("back-focus dims the image (paper §I, probe-view figure); that the operator calls a "
                               "blurry image dark below half the in-focus brightness has no source", span=(0.3, 0.7)),
    "operator.bright_ratio": asm("front-focus brightens the image (paper §I, probe-view figure); that the operator "
                                 "calls a blurry image bright above 1.6 x the in-focus brightness has no source",
                                 span=(1.3, 2.5)),
    "operator.brightness_focus": asm("prior of the in-focus brightness before the first sharp image; updated online "
                                     "from every image that looks sharp", unit="1 (full scale)", span=(0.3, 0.8)),
    "operator.patience_s": asm("the operator moves on after about 3 s of waiting for focus; no source"),
    "operator.patience_fraction": asm("speed fraction once patience has run out; no source", unit="1"),
    "operator.hand_stiffness_n_per_m": lit("relaxed precision grip, 100-500 N/m: Hajian & Howe 1997, J. Biomech. "
                                           "Eng.; Kuchenbecker et al. 2003"),
    "operator.hand_damping_n_s_per_m": lit("fingertip damping 1-5 N s/m: Hajian & Howe 1997, J. Biomech. Eng."),
    "operator.grip_time_constant_s": asm("neuromuscular activation time of the order of 0.05-0.1 s"),
    "operator.max_hand_force_n": asm("'a few newtons' on the cooperative handle (DESIGN §5.6)"),
    "operator.mtm_workspace_radius_mm": asm("users clutch well inside the dVRK MTM's workspace of a few hundred mm"),
    "operator.mtm_reposition_speed_mm_s": asm("hand speed while repositioning the MTM during a clutch"),
    # ---------------------------------------------------------------- task (pcle_cli/profile/operator.py)
    "task.path": lit("the user study's triangular path (paper §V)", unit="-"),
    "task.side_mm": lit("the user study's triangle side of about 3 mm (paper §V); also used for experiments 2-3, "
                        "whose printed 3 cm does not fit the 30 mm phantom (DESIGN §5.7)"),
    "task.start_clearance_um": asm("the probe starts out of range (CR below T1 beyond ~1.4 mm), about as in the "
                                   "paper's out-of-range view at 2.34 mm"),
    "task.duration_s": asm("a cap on every trial and scan, well above the paper's longest mean task time (105 s)",
                           varies=False),
    "task.done_tolerance_mm": asm("a vertex counts as reached within about a sixth of the field of view"),
    "task.closed": lit("the task scans the triangle's perimeter back to its start (paper §V)", unit="-"),
    # ---------------------------------------------------------------- imaging (pcle_cli/profile/sim.py)
    "imaging.bundle_model": asm("'gaussian' (the bundle as one Gaussian at the output grid) by default: it meets the "
                                "sweep calibration and the real-frame comparison with either model (docs/performance.md); "
                                "a choice of renderer, not a property of the world", unit="choice", varies=False),
    "imaging.latency_s": asm("frame latency from the end of exposure to the controller: readout and transfer of one "
                             "frame (one period at 60 Hz) plus core removal and buffering (interpolation core removal "
                             "> 100 frames/s, Hughes 2023, Appl. Opt. 62:9041): two frame periods",
                             span=(1.0 / 60.0, 4.0 / 60.0)),
    "imaging.frame_px": asm("detector frame of 512 x 512 px over the bundle", varies=False),
    "imaging.fov_um": asm("a sub-millimetre field of view (paper §I, after Giataganas et al. 2015); 600 um assumed"),
    "imaging.focus_distance_um": lit("optimal focus distance of about 690-700 um (paper §I and probe-view figure)"),
    "imaging.core_removal": asm("Gaussian core removal, as in `pcle score` (the paper does not state its pipeline)",
                                unit="-", varies=False),
    "imaging.raw_output": asm("an output option, not a model property", unit="-", varies=False),
    "imaging.cores_n": lit("30,000 cores, Fujikura FIGH-30-800G (paper §II)"),
    "imaging.core_diameter_frac": asm("core diameter as a fraction of the core spacing; not from the bundle's sheet",
                                      span=(0.4, 0.8)),
    "imaging.core_jitter_frac": asm("disorder of the core lattice, as seen on real bundle images"),
    "imaging.core_transmission_sd": asm("core-to-core transmission spread of a few %", unit="1"),
    "imaging.defocus_slope": cal(_CR_CURVE + " (tan of the collection half-angle)", unit="1"),
    "imaging.psf_floor_um": cal(_CR_CURVE + " (diffraction and core floor of the blur)"),
    "imaging.collection_d0_um": cal(_CR_CURVE + " (distance scale of the collected light)"),
    "imaging.exposure_s": asm("one frame period of the paper's 60 Hz pCLE stream (§II); at most one period",
                              span=(1.0 / 120.0, 1.0 / 60.0)),
    "imaging.photons_peak_e": asm("photon budget of a confocal line-scan camera: ~4e5 photo-electrons per pixel in "
                                  "focus over 1/60 s"),
    "imaging.read_noise_e": asm("read noise of a scientific camera, ~10 e-"),
    "imaging.full_scale_e": asm("display full scale a little below the in-contact peak"),
    "imaging.texture_extent_mm": asm("the texture covers the reachable retina without tiling", varies=False),
    "imaging.texture_px_um": asm("texture sampling of 1 um/px, below the ~2 um core sampling", varies=False),
    "imaging.fibre_density_per_mm2": asm("fibre felt of tissue paper stained with acriflavine (paper §IV); density "
                                         "chosen by eye"),
    "imaging.floc_contrast": asm("paper formation (flocs about a millimetre across) chosen by eye", unit="1"),
    "imaging.grain_contrast": asm("fine grain of the stained fibres chosen by eye", unit="1"),
    "imaging.black_level_e": asm("display black point at zero: background and noise floor not subtracted"),
    "imaging.vignetting_edge_frac": cal(_CR_CURVE + " (GRIN-lens vignetting and core NA roll-off at the bundle edge)"),
    "imaging.glow_frac": cal(_CR_CURVE + " (non-confocal glow carried by inter-core coupling)", unit="1"),
    "imaging.glow_sigma_frac": cal(_CR_CURVE + " (width of the glow, as a fraction of the bundle radius)", unit="1"),
    "imaging.output_bin_n": asm("2 x 2 binning of the processed frame: resolution is about two core spacings",
                                varies=False),
    # ---------------------------------------------------------------- tissue (pcle_cli/profile/sim.py)
    "tissue.relief_amplitude_um": asm("the phantom's uneven tissue paper (paper §IV): peaks of about +-100 um"),
    "tissue.correlation_length_mm": asm("relief correlated over about a millimetre"),
    "tissue.n_modes": asm("Fourier modes of the random relief", unit="count", varies=False),
    "tissue.surface": lit("the retina lines the inner bottom of the spherical phantom (paper §IV)", unit="-"),
    "tissue.elastic_modulus_kpa": lit("Young's modulus of the retina, 2e4 Pa: Jones, Warner & Stevens 1992, Eye "
                                      "6:556-559 (bovine retina); Chen, Rowley, Weiland & Humayun 2014, J Biomed "
                                      "Mater Res A 102:2001 (human retina of the same order)", unit="kPa"),
    "tissue.poisson_ratio": asm("hydrated soft tissue, nearly incompressible", unit="1", span=(0.4, 0.499)),
    "tissue.retardation_time_s": asm("soft ocular tissue creeps over tenths of a second to seconds; 0.1 s keeps the "
                                     "contact damper a minor term at hand speeds"),
    # ---------------------------------------------------------------- patient (pcle_cli/profile/sim.py)
    "patient.kind": lit("no patient motion: the paper's study used a fixed eye phantom (§V)", unit="-"),
    "patient.amplitude_um": asm("breathing-like eye motion of tens of um (inactive while patient.kind is none)",
                                 varies=False),
    "patient.frequency_hz": asm("breathing rate of ~15 per minute (inactive while patient.kind is none)", varies=False),
    "patient.lateral_fraction": asm("patient motion mostly along the optical axis (inactive while patient.kind is "
                                     "none)", unit="1", varies=False),
    "patient.steps": asm("no sudden eye displacements by default", unit="-"),
    # ---------------------------------------------------------------- eye (pcle_cli/profile/sim.py)
    "eye.outer_diameter_mm": lit("eye phantom sphere of 30 mm outer diameter (paper §IV)"),
    "eye.wall_mm": asm("phantom wall thickness"),
    "eye.opening_mm": lit("10 mm opening at the top of the phantom (paper §IV)"),
    # ---------------------------------------------------------------- robot (pcle_cli/profile/sim.py)
    "robot.stepping": asm("'exact' (PyBullet's motor recurrence on floats, agreeing with stepSimulation to 1e-9 m, "
                          "tests/test_robot.py) or 'pybullet': a choice of integrator, not of the world", unit="choice",
                          varies=False),
    "robot.velocity_feedforward": asm("the SHER's joint servo does not overshoot its 1 um command steps (off: the "
                                      "deadbeat motor moves to each target in one tick); on reproduces the earlier "
                                      "one-tick overshoot of every step", unit="choice", varies=False),
    "robot.base_height_m": asm("SHER geometry: the tip at the posterior pole at q = 0", varies=False),
    "robot.tilt_offset_m": asm("SHER geometry: tilt axis above the roll joint", varies=False),
    "robot.probe_length_m": asm("probe shaft long enough to reach the retina through the opening", varies=False),
    "robot.probe_diameter_m": asm("a 1 mm probe (the bundle is 0.8 mm, FIGH-30-800G); the lens face's radius "
                                   "sets the contact stiffness (Sneddon punch)", span=(0.0008, 0.0015)),
    "robot.joint_lower": asm("SHER joint travel", unit="m, m, m, rad, rad", varies=False),
    "robot.joint_upper": asm("SHER joint travel", unit="m, m, m, rad, rad", varies=False),
    "robot.joint_velocity_limit": asm("SHER joint speed limits", unit="m/s, m/s, m/s, rad/s, rad/s"),
    "robot.resolution_um": lit("SHER resolution 1 um (paper §II)"),
    "robot.repeatability_um": lit("SHER bidirectional repeatability 3 um (paper §II)"),
    "robot.pid_position_gain": asm("low-level joint PID position gain (PyBullet position control)", unit="1"),
    "robot.pid_velocity_gain": asm("low-level joint PID velocity gain (PyBullet position control)", unit="1"),
    "robot.max_force_n": asm("joint motor force limit"),
    "robot.link_mass_kg": asm("light links: the stages' dynamics are the PID's, not the links'", varies=False),
    "robot.solver_iterations": asm("PyBullet constraint-solver iterations (numerical)", unit="count", varies=False),
    # ---------------------------------------------------------------- operator model constants (pcle_cli/operator/)
    # A new operator constant: one entry "pcle_cli.operator.<module>.<NAME>": lit("citation") / cal("the paper's
    # result it was set from", sets=(study metrics whose level it sets,)) / asm("why this value", span=(lo, hi)),
    # and a new module under pcle_cli/operator/ joins CONSTANT_MODULES. A constant that can be a profile field
    # should be one (then `pcle sensitivity --assumptions operator` varies it); then regenerate docs/provenance.md.
    "pcle_cli.operator.model.ASSUMED_NORMAL": asm("the operator looks down the microscope: tissue normal ~ +z (DESIGN "
                                                  "§3)", unit="1 (unit vector)", varies=False),
    "pcle_cli.operator.model.SHARPNESS_TAU_S": asm("running impression of sharpness over ~3 frames at 60 Hz"),
    "pcle_cli.operator.model.CLIMB_MARGIN": asm("a fall of perceived sharpness (beyond two standard errors of the "
                                                "window's looks) that makes the hill-climbing operator reverse; "
                                                "no source", unit="log visible contrast"),
    "pcle_cli.operator.model.FOCUS_BRIGHTNESS_TAU_S": asm("memory of the in-focus brightness over about a second"),
    "pcle_cli.operator.model.COMPARE_S": asm("the operator compares sharpness over 0.3 s windows before judging a "
                                             "climbing step; no source"),
    "pcle_cli.operator.perception.BRIGHTNESS_FIELD": asm("brightness judged over the central field, 0.4 of the frame's "
                                                         "short side", unit="1"),
    "pcle_cli.operator.perception.POSITION_NOISE_TAU_S": asm("vision integrates position over ~0.1 s: the microscope "
                                                             "position error wanders slowly"),
    "pcle_cli.operator.tremor.MODULATION_DEPTH": asm("slow amplitude modulation of tremor (tremor waxes and wanes)",
                                                     unit="1"),
    "pcle_cli.operator.tremor.MODULATION_HZ": asm("modulation frequencies of 0.1-0.5 Hz"),
    "pcle_cli.operator.path.COVERAGE_BIN_M": asm("arc-length bin of the path coverage (progress, done), a "
                                                 "twentieth of the 0.1 mm done tolerance: fine enough not to change "
                                                 "when a path counts as covered", unit="m"),
    "pcle_cli.operator.population.SPREADS[speed_mm_s]": asm(
        "between-subject spread of self-paced speed in a fine manual task (Fitts-type movement times differ by tens "
        "of percent between subjects); not fitted to the paper", unit="cv"),
    "pcle_cli.operator.population.SPREADS[axial_speed_mm_s]": asm("as the scanning speed's spread", unit="cv"),
    "pcle_cli.operator.population.SPREADS[climb_speed_mm_s]": asm("as the scanning speed's spread", unit="cv"),
    "pcle_cli.operator.population.SPREADS[tremor_um]": lit("tremor amplitude varies about two-fold between subjects: "
                                                           + _RIVIERE + "; " + _MACLACHLAN + " (144-285 um 3-D RMS)",
                                                           unit="cv"),
    "pcle_cli.operator.population.SPREADS[drift_um]": lit("as tremor: " + _MACLACHLAN, unit="cv"),
    "pcle_cli.operator.population.SPREADS[reaction_delay_s]": lit("between-subject SD of simple visual reaction time, "
                                                                  "~20-30 ms: Woods et al. 2015", unit="s (SD)"),
    "pcle_cli.operator.vision.VISIBLE_CONTRAST_PRIOR_BEST": asm("perceived sharpness the operator expects before "
                                                                "familiarisation (replaced by the learned levels): "
                                                                "the visible contrast of a sharp pCLE frame, ~0.1",
                                                                unit="log visible contrast"),
    "pcle_cli.operator.vision.NORMALISED_BLUR_PRIOR_BEST": asm("as VISIBLE_CONTRAST_PRIOR_BEST for the normalised-blur "
                                                               "percept: the fine band of a sharp frame holding about "
                                                               "half the coarse band's visible energy",
                                                               unit="0.5 ln ratio"),
    "pcle_cli.operator.vision.CONTRAST_FLOOR": asm("perceived sharpness of an empty screen: the floor of the visible-"
                                                   "contrast percept", unit="RMS contrast", varies=False),
    "pcle_cli.operator.vision.RATIO_FLOOR": asm("perceived sharpness of an empty screen: the floor of the normalised-"
                                                "blur percept", unit="energy ratio", varies=False),
    "pcle_cli.operator.population.SPREADS[weber_fraction]": lit("contrast-discrimination thresholds differ by tens of "
                                                                "percent between observers: Legge & Foley 1980",
                                                                unit="cv"),
    "pcle_cli.operator.population.SPREADS[hand_gain_error]": asm("visuomotor gain errors of ~10 % after learning a new "
                                                                 "tool mapping: Krakauer et al. 2000", unit="SD"),
    "pcle_cli.operator.population.SPREADS[motor_noise_fraction]": asm("between-subject spread of force steadiness: "
                                                                      "Galganski et al. 1993 report a several-fold "
                                                                      "range", unit="cv"),
    "pcle_cli.operator.population.SPREADS[brightness_noise]": asm("as the sharpness noise's spread", unit="cv"),
    "pcle_cli.operator.population.SPREADS[hand_stiffness_n_per_m]": lit("grip impedance spread across subjects: "
                                                                        "Hajian & Howe 1997", unit="cv"),
    "pcle_cli.operator.population.SPREADS[hand_damping_n_s_per_m]": lit("grip impedance spread across subjects: "
                                                                        "Hajian & Howe 1997", unit="cv"),
}

#: Public constants of :data:`CONSTANT_MODULES` that do not change what is simulated, with the reason.
NOT_PARAMETERS: dict[str, str] = {
    "pcle_cli.operator.vision.MAX_PX": "resolution the spectrum is computed at (2x2 binning of larger frames)",
    "pcle_cli.operator.vision.LUMINANCE_FLOOR": "numerical guard of the contrast normalisation (a black screen)",
    "pcle_cli.operator.perception.BRIGHTNESS_STRIDE": "pixel stride of the brightness estimate (sampling of a mean)",
    "pcle_cli.operator.perception.OU_STEPS_KEPT": "cache size of Ornstein-Uhlenbeck factors",
    "pcle_cli.operator.perception.NORMAL_BLOCK": "block size of pre-drawn normal variates",
    "pcle_cli.operator.tremor.PREFETCH_SAMPLES": "block size of tremor evaluation",
    "pcle_cli.operator.path.MAX_WAYPOINT_MM": "input validation limit of path files",
    "pcle_cli.operator.path.MIN_SEGMENT_M": "numerical guard against zero-length segments",
    "pcle_cli.operator.population.POPULATION_STREAM": "random-stream id",
    "pcle_cli.sim.imaging.BUNDLE_STREAM": "random-stream id",
    "pcle_cli.sim.imaging.NOISE_BANK_STREAM": "random-stream id",
    "pcle_cli.sim.imaging.FRAME_STREAM": "random-stream id",
    "pcle_cli.sim.texture.TEXTURE_STREAM": "random-stream id",
    "pcle_cli.sim.tissue.RAY_XTOL_M": "root-finding tolerance of the exact clearance",
}


def unit_of(key: str) -> str | None:
    """The unit of ``key``: its entry's, else from the key's suffix (``None`` when neither says)."""
    src = SOURCES.get(key)
    if src is not None and src.unit is not None:
        return src.unit
    name = key.rsplit(".", 1)[-1].lower().split("[")[-1].rstrip("]")
    for suffix, unit in UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return None


def calibrated_outcomes() -> dict[str, str]:
    """``{study metric: why it is not evidence}`` for every metric a paper-calibration value sets."""
    out: dict[str, list[str]] = {}
    for key, src in SOURCES.items():
        if src.kind == "paper-calibration":
            for metric in src.sets:
                out.setdefault(metric, []).append(key)
    return {m: f"level set by paper-calibration of {', '.join(keys)} (docs/provenance.md)" for m, keys in out.items()}
