"""Profile sections of the simulated operator and of the task it performs
(``pcle_cli/operator/``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationInfo, field_validator

from pcle_cli.profile.base import PosFloat, Section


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
    #: Lost focus (the image blurry, its brightness no clear cue) the operator sweeps in and out,
    #: at axial_speed_mm_s, reversing after this axial excursion of its own commanded motion
    #: [mm] and doubling it at each reversal (assumption: the first sweep spans the pCLE's
    #: ~200 um focus range, paper §I).
    search_start_mm: float = Field(0.2, gt=0, le=5.0)
    #: Largest sweep of that search [mm] (assumption: four focus ranges, well inside the
    #: ~0.7 mm stand-off of the focal plane so that a sweep from focus does not reach the tissue
    #: by itself).
    search_max_mm: float = Field(0.8, gt=0, le=10.0)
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
    #: Human blur perception (operator/vision.py). ``normalised-blur`` (default): perceived
    #: sharpness is the CSF-weighted contrast energy above ``blur_split_cpd`` divided by that of
    #: the two octaves below plus ``normalisation_contrast``^2 (divisive normalisation, Heeger
    #: 1992, Visual Neurosci. 9:181), which leaves it nearly independent of the tissue's own
    #: contrast, as perceived blur is (Georgeson et al. 2007, J. Vis. 7(13):7; Field & Brady
    #: 1997, Vision Res. 37:3367). ``visible-contrast``: the CSF-weighted RMS contrast (Watson &
    #: Ahumada 2005, J. Vis. 5:717), which scales with the tissue's contrast (the first model of
    #: issue #16, kept for comparison). CSF: Mannos & Sakrison 1974; Weber contrast as in Peli
    #: 1990, JOSA A 7:2032.
    sharpness_model: Literal["normalised-blur", "visible-contrast"] = "normalised-blur"
    #: Fine/coarse split of the normalised-blur percept [cycles/deg]. Assumption: where the
    #: in-focus retinal texture's visible energy lies on the display (2-6 c/deg at 14 deg); the
    #: coarse band is the two octaves below, above the field-of-view's own vignette (< 0.6 c/deg).
    blur_split_cpd: float = Field(2.5, gt=0, le=30.0)
    #: Semi-saturation RMS contrast of the normalisation [1]. Assumption: of the order of the
    #: contrast detection threshold, 0.3-1 % at the CSF's peak (Campbell & Robson 1968, J.
    #: Physiol. 197:551); a semi-saturation near threshold as in Foley 1994, JOSA A 11:1710.
    normalisation_contrast: float = Field(0.01, ge=0, le=0.5)
    #: Visual angle of the displayed pCLE image [deg]: assumption, a
    #: ~15 cm wide image on the monitor viewed from ~60 cm.
    display_field_deg: float = Field(14.0, gt=0, le=90.0)
    #: Discrimination noise: SD of one look's log percept (a Weber fraction on the perceived
    #: quantity). Suprathreshold contrast discrimination thresholds are of the order of
    #: 10-20 % of the pedestal contrast (Legge & Foley 1980, JOSA 70:1458; Legge 1981, Vision
    #: Res. 21:457), blur discrimination thresholds 10-30 % of the pedestal blur (Watson &
    #: Ahumada 2011, J. Vis. 11(5):10); assumption within those ranges. Drawn per participant (population.py).
    weber_fraction: float = Field(0.15, gt=0, le=1.0)
    #: Temporal integration of one look [s]: a new, independent impression at most this often
    #: (Bloch's law, ~0.1 s; Watson 1986, Handbook of Perception and Human Performance, ch. 6).
    visual_integration_s: float = Field(0.1, gt=0, le=1.0)
    #: "Sharp enough": perceived sharpness within this many Weber fractions (log units) of the
    #: sharpest image the operator saw in its familiarisation. Assumption (two discrimination
    #: steps below its best); learned from its own noisy percepts, not a controller threshold.
    good_jnd_n: float = Field(2.0, gt=0, le=50.0)
    #: "Poor": this many Weber fractions below the best seen; below it the operator waits for
    #: focus before moving on. Assumption (twice the "good" distance).
    poor_jnd_n: float = Field(4.0, gt=0, le=100.0)
    #: Familiarisation (paper §V: ~10 min with the system before the trials): the operator
    #: looks at practice frames taken at stand-offs spread evenly over this range [um],
    #: contact to out of range (assumption: the practice covers the whole working range).
    practice_clearances_um: tuple[float, float] = (0.0, 2500.0)
    #: Number of practice frames (assumption, one per 100 um).
    practice_frames_n: int = Field(26, ge=2, le=1000)
    #: Looks the operator averages per practice frame (assumption: ~0.5 s at each stand-off,
    #: one look per visual_integration_s).
    practice_looks_n: int = Field(5, ge=1, le=100)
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
    #: Prior of the in-focus mean brightness, used until familiarisation replaces it with the
    #: perceived brightness of the practice frame that looked sharpest (then updated online
    #: from every image that looks sharp). Assumption (mid-scale).
    brightness_focus: float = Field(0.5, gt=0, le=1)
    #: After this long crawling slower than patience_fraction (the image poor, or only barely
    #: better than the "poor" level) the operator moves on anyway [s].
    patience_s: float = Field(3.0, gt=0, le=60.0)
    #: Speed fraction used once patience has run out.
    patience_fraction: float = Field(0.3, gt=0, le=1)
    #: Signal-dependent motor noise (Harris & Wolpert 1998, Nature 394:780: the SD of the motor
    #: output grows in proportion to its mean): SD as a fraction of the hand's command, the
    #: MTM hand velocity (position devices) or the force on the cooperative handle. Force
    #: steadiness in precision grip has a coefficient of variation of a few % at moderate forces
    #: (Jones, Hamilton & Wolpert 2002, J. Neurophysiol. 88:1533; Galganski et al. 1993, J.
    #: Neurophysiol. 69:2108); movement velocity variability is of the same order (Schmidt et
    #: al. 1979, Psychol. Rev. 86:415). Assumption within that range.
    motor_noise_fraction: float = Field(0.05, ge=0, le=1.0)
    #: Correlation time of the motor noise [s]: the muscle's low-pass (twitch contraction
    #: times of tens of ms; assumption 0.1 s, below the tremor band's period scale).
    motor_noise_tau_s: float = Field(0.1, gt=0, le=2.0)
    #: The learned intent-to-hand mapping's gain error at the start of a trial (the hand moves
    #: (1 + error) x the motion the device needs for the intended tip velocity): 0 for the
    #: profile's nominal operator; drawn per participant (population.py, SD 0.1: visuomotor gain
    #: errors of ~10 % after learning a new tool mapping, Krakauer et al. 2000, J. Neurosci.
    #: 20:8916; assumption).
    hand_gain_error: float = Field(0.0, ge=-0.9, le=2.0)
    #: Time constant of the small adaptation of that gain error during the trial [s]
    #: (assumption: slow visuomotor recalibration over about a minute of use).
    gain_adaptation_tau_s: float = Field(60.0, gt=0, le=3600.0)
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

    @field_validator("poor_jnd_n")
    @classmethod
    def _poor_below_good(cls, v: float, info: ValidationInfo) -> float:
        good = info.data.get("good_jnd_n")
        if good is not None and not v > good:
            raise ValueError(f"must be above good_jnd_n ({good}): poor is further below the best seen, got {v}")
        return v

    @field_validator("search_max_mm")
    @classmethod
    def _search_max_above_start(cls, v: float, info: ValidationInfo) -> float:
        start = info.data.get("search_start_mm")
        if start is not None and v < start:
            raise ValueError(f"must be at least search_start_mm ({start}), got {v}")
        return v

    @field_validator("practice_clearances_um")
    @classmethod
    def _practice_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0 <= v[0] < v[1]:
            raise ValueError(f"must be (low, high) with 0 <= low < high, got {v}")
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
