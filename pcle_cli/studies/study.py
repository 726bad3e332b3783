"""The simulated user study of the paper (§V) and the job runner the experiments share.

Participants are seeded draws of the operator parameters
(:func:`pcle_cli.operator.population.draw_user`) around the profile's literature values; each
does the task (the 3 mm triangle, DESIGN §5.7) in the four frameworks in a seeded random
order. A hybrid trial is preceded by its registration scan (:func:`run_registration`, one
lap of the triangle with Algorithm 1 in that framework) and then runs with the fitted prior
and the combined axial controller; its task time is reported with and without the scan, as
in the paper.

Seeds. The simulation seed of every trial of participant ``u`` is derived from
``(study seed, u)`` alone: the four frameworks and the two registration scans of one
participant run on the same phantom relief, patient motion and hand-noise streams (the
registration must scan the retina the task then runs on, and pairing the frameworks within
a participant removes phantom-to-phantom variance from the comparison). The order is drawn
from ``(study seed, u)`` too. Nothing depends on ``--jobs``: every job is self-contained and
the results are sorted before they are analysed.

Every trial writes a run directory and a small ``<framework>.trial.json`` record beside it,
and the study a ``study.json`` manifest, so :func:`reanalyse` recomputes the statistics and
figures from the files without simulating.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.atomic import write_text_atomic
from pcle_cli.errors import JobsFailed, PcleInputError
from pcle_cli.environment import environment
from pcle_cli.plots import draw_aside, pyplot, save_figure
from pcle_cli.profile import Profile, build_profile, profile_to_dict

#: The study's frameworks, in the order of the paper's tables.
FRAMEWORKS: tuple[str, ...] = ("cooperative", "hybrid-cooperative", "teleop", "hybrid-teleop")
#: Short labels for figures.
SHORT: dict[str, str] = {"cooperative": "Coop", "hybrid-cooperative": "H-Coop", "teleop": "Tele",
                         "hybrid-teleop": "H-Tele", "manual": "Manual"}

#: Study metric -> (label, unit, higher is better under pcle's definitions). MBM is the
#: Marziliano mean edge width (lower is sharper), CPBD Narvekar's probability (higher is
#: sharper): the published definitions, the reverse of the paper's reading (DESIGN §5.8).
METRICS: dict[str, tuple[str, str, bool]] = {
    "in_focus_pct": ("in-focus duration", "%", True),
    "task_time_s": ("task time (with registration)", "s", False),
    "task_time_no_reg_s": ("task time (without registration)", "s", False),
    "mean_cr": ("CR", "", True),
    "mean_cpbd": ("CPBD", "", True),
    "mean_mbm": ("MBM", "px", False),
    "motion_smoothness": ("MS", "m/s^3", False),
    "in_focus_area_mm2": ("in-focus area", "mm^2", True),
}
#: The six metrics of the paper's result figure, in its order.
SIX: tuple[str, ...] = ("in_focus_pct", "task_time_s", "mean_cr", "mean_cpbd", "mean_mbm", "motion_smoothness")

STUDY_STREAM = 0x53545544  # "STUD": per-participant simulation seed
ORDER_STREAM = 0x4F524452  # "ORDR": per-participant framework order
MANIFEST = "study.json"
#: The study's plan, written before the first job (what --resume continues).
PLAN = "plan.json"
#: The study's timing (not deterministic: engine, workers, wall and CPU seconds, per-job timings).
TIMING = "timing.json"


# --------------------------------------------------------------------------- jobs


@dataclass(frozen=True)
class Job:
    """One trial, optionally preceded by the registration scan that makes its prior.

    The scan runs as a job of its own (:func:`scan_task`) whose result, the prior model's text
    and the registration record, is passed to the trial (:func:`trial_task`): a dependency
    between jobs, not a shared file. ``prior_from`` names the ``register_to`` of another job of
    the same run (whose scan then feeds this trial too) or an existing prior file.
    """

    key: tuple[int, ...]
    label: str
    profile: dict[str, Any]
    framework: str
    seed: int
    run_dir: str
    record_path: str
    register_to: str | None = None
    prior_from: str | None = None
    axial_variant: str = "combined"
    info: dict[str, Any] = field(default_factory=dict)
    #: Draw the run directory's figures (``pcle study --figures``); off by default (matplotlib costs ~1 s a run).
    figures: bool = False
    #: Read the run directory back in the job and return its truth diagnostics with the record
    #: (``pcle study``, whose analysis uses them: :func:`diagnostics`); off for the commands that do not.
    diagnostics: bool = False


def scan_name(job: Job) -> str:
    """Task name of ``job``'s registration scan."""
    return f"{job.label} scan"


def scan_record_path(register_to: str | Path) -> Path:
    """Where the client keeps a scan's registration record, beside its prior file."""
    return Path(register_to).with_suffix(".scan.json")


def expected_sim_s(profile: dict[str, Any]) -> float:
    """Cost estimate of one trial or scan of ``profile`` [simulated s], used only to order the jobs.

    assumption: the path at the operator's scanning speed (a lower bound of the task time),
    capped by the task's duration; it orders the work longest first and changes no result.
    """
    task, op = profile.get("task", {}), profile.get("operator", {})
    side_mm, speed_mm_s = float(task.get("side_mm", 3.0)), float(op.get("speed_mm_s", 0.2))
    cap_s = float(task.get("duration_s", 180.0))
    return max(0.1, min(cap_s, 3.0 * side_mm / max(speed_mm_s, 1e-6)))


#: Cost estimate of a participant's cache task (simulated s, ordering only; assumption: about 1.5 s of
#: drawing on a cold cache, a lookup on a warm one). Its jobs come after it, so it starts first anyway.
CACHE_TASK_COST = 1.0


def cache_task(job: Job) -> dict[str, Any]:
    """Worker side: draw (or find) the texture and field maps ``job``'s seed maps from the disk cache.

    The six jobs of a participant share them; run first, the arrays are drawn once instead of by
    every job that starts before they are on disk. A failure here costs nothing but that: the
    jobs draw their own, so it is reported in the result instead of raised.
    """
    from pcle_cli.trial.warmup import warm_disk_caches

    try:
        return {"cached": warm_disk_caches(build_profile(job.profile), job.seed), "error": None}
    except Exception as exc:  # noqa: BLE001 - the jobs will meet (and report) it themselves
        return {"cached": False, "error": f"{type(exc).__name__}: {exc}"}


def scan_task(job: Job) -> dict[str, Any]:
    """Worker side: run ``job``'s registration scan; return the prior's text and the registration record."""
    import tempfile

    from pcle_cli.trial.registration_scan import run_registration

    prof = build_profile(job.profile)
    assert job.register_to is not None
    with tempfile.TemporaryDirectory(prefix="pcle-scan-") as tmp:
        try:
            outcome = run_registration(prof, job.seed, Path(tmp) / Path(job.register_to).name, framework=job.framework)
            return {"registration": {"ok": True, "time_s": round(outcome.registration_time_s, 6),
                                     "prior": job.register_to,
                                     "truth_rms_error_um": round(outcome.truth_rms_error_um, 3), "error": None},
                    "prior_text": outcome.model_path.read_text(encoding="utf-8")}
        except PcleInputError as exc:  # too few in-focus frames, or an unfinished lap: the trial runs on Algorithm 1
            # an unfinished scan still took the operator's time: it counts in the task time with registration
            return {"registration": {"ok": False, "time_s": getattr(exc, "time_s", None), "prior": None,
                                     "truth_rms_error_um": None, "error": str(exc)},
                    "prior_text": None}


def trial_task(job: Job, scan: dict[str, Any] | None = None) -> dict[str, Any]:
    """Worker side: run ``job``'s trial (with the prior of ``scan``); return its record and run directory.

    The run directory is built in a temporary folder where the job runs and returned as
    ``{relative path: bytes}``; :func:`commit_trial` writes it where the client wants it.
    """
    import tempfile

    from pcle_cli.trial.runs import load_prior_file, run_one

    prof = build_profile(job.profile)
    registration = scan["registration"] if (job.register_to is not None and scan is not None) else None
    prior_text = None if scan is None else scan.get("prior_text")
    wants_prior = job.register_to is not None or job.prior_from is not None
    with tempfile.TemporaryDirectory(prefix="pcle-trial-") as tmp:
        prior = None
        if prior_text is not None:
            (Path(tmp) / "prior.yaml").write_text(prior_text, encoding="utf-8")
            prior = load_prior_file(Path(tmp) / "prior.yaml")
        # a frame worker only when this process runs the study's jobs one at a time (frame_worker_default)
        out = run_one(prof, job.framework, job.seed, Path(tmp) / "run", prior=prior, axial_variant=job.axial_variant,
                      figures=job.figures, diagnostics=job.diagnostics)
        files = read_tree(Path(out["run_dir"]))
        # the study's truth diagnostics, the values the client would read back from the files
        # (here, in parallel, instead of serially after the last job; from the trial's memory)
        extra = {"diagnostics": out["diagnostics"]} if job.diagnostics else {}
    summary = json.loads(files["summary.json"].decode("utf-8"))
    record = {"label": job.label, "key": list(job.key), "framework": job.framework, "seed": job.seed,
              "run_dir": job.run_dir, "axial": out["axial"], "registration": registration,
              "prior_from": job.prior_from, "prior_missing": wants_prior and prior is None, "info": job.info,
              "summary": summary}
    return {"record": record, "files": files, **extra}


def read_tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` as ``{posix relative path: bytes}`` (the COMPLETE marker left out)."""
    from pcle_cli.atomic import COMPLETE_MARKER

    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.relative_to(folder).as_posix() != COMPLETE_MARKER}


def commit_scan(job: Job, result: dict[str, Any]) -> None:
    """Client side: write a scan's prior (when it made one) and its registration record."""
    assert job.register_to is not None
    if result["prior_text"] is not None:
        write_text_atomic(job.register_to, result["prior_text"])
    write_text_atomic(scan_record_path(job.register_to), json.dumps(result, indent=2, sort_keys=True) + "\n")


def commit_trial(job: Job, result: dict[str, Any]) -> dict[str, Any]:
    """Client side: write a trial's record, then its run directory (COMPLETE last); return the record."""
    import shutil

    from pcle_cli.atomic import atomic_dir

    record = result["record"]
    write_text_atomic(job.record_path, json.dumps(record, indent=2, sort_keys=True) + "\n")
    final = Path(job.run_dir)
    if final.exists():  # a finished directory whose record was lost: replaced by the new run
        shutil.rmtree(final)
    with atomic_dir(final) as tmp:
        for rel, data in result["files"].items():
            dest = tmp / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
    return record


def execute_job(job: Job) -> dict[str, Any]:
    """Run ``job`` here (its scan, then its trial), write its files and return its record."""
    scan = None
    if job.register_to is not None:
        scan = scan_task(job)
        commit_scan(job, scan)
    elif job.prior_from is not None and Path(job.prior_from).is_file():
        scan = {"registration": None, "prior_text": Path(job.prior_from).read_text(encoding="utf-8")}
    return commit_trial(job, trial_task(job, scan))


@dataclass
class Dispatch:
    """The records of a run (sorted by key), its failures and its runner report."""

    records: list[dict[str, Any]]
    failures: list[Any]
    report: Any
    skipped: int = 0
    #: Truth diagnostics the jobs read back from their run directories, by ``run_dir`` (a trial
    #: skipped by ``--resume`` has none: :func:`diagnostics` reads its folder).
    diagnostics: dict[str, dict[str, Any] | None] = field(default_factory=dict)

    def missing(self) -> list[dict[str, Any]]:
        """The jobs without a result: name, seed and why (deterministic order)."""
        return [f.as_dict() for f in sorted(self.failures, key=lambda f: f.name)]


def _trial_complete(job: Job) -> bool:
    from pcle_cli.atomic import is_complete

    return is_complete(job.run_dir) and Path(job.record_path).is_file()


def _scan_on_disk(job: Job) -> dict[str, Any] | None:
    assert job.register_to is not None
    path = scan_record_path(job.register_to)
    try:
        scan = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if scan.get("prior_text") is not None and not Path(job.register_to).is_file():
        return None
    return scan


def dispatch(jobs: Sequence[Job], runner: Any = 1, *,
             on_done: Callable[[dict[str, Any]], None] | None = None,
             on_status: Callable[[Any], None] | None = None,
             skip_complete: bool = False,
             on_busy: Callable[[], None] | None = None) -> Dispatch:
    """Run ``jobs`` as separate scan and trial jobs on ``runner`` (a RunnerSpec or a process count).

    Scans and trials are scheduled longest chain first (a scan before the trials it feeds);
    every result is written by this process as it arrives. With ``skip_complete`` (``--resume``)
    a trial whose run directory is COMPLETE and whose record exists is read back instead of
    run, and a scan whose record is on disk feeds its trials from there.

    ``on_busy`` is called once, in the thread that reports the status, at the first status
    after a scan or a trial has finished while tasks still run: the worker that finished it has
    just been handed its next task and the others are in the middle of theirs, scans and trials
    of seconds, so the client can do a second of its own work with little chance of keeping a
    worker waiting for its next task (at the first status the workers run the participants'
    half-second cache tasks).
    """
    from pcle_cli.studies.runner import Task, run_tasks

    by_name: dict[str, Job] = {}
    records: list[dict[str, Any]] = []
    read_back: dict[str, dict[str, Any] | None] = {}
    producer = {j.register_to: j for j in jobs if j.register_to is not None}
    tasks: list[Task] = []
    given: dict[str, Any] = {}
    scans: dict[str, Task] = {}
    skipped = 0

    caches: dict[str, Task] = {}
    cache_names: dict[tuple[int, str], str] = {}

    def cache_after(job: Job) -> tuple[str, ...]:
        """The task that draws ``job``'s texture and field maps into the disk cache, shared by its participant's jobs."""
        key = (int(job.seed), json.dumps(job.profile.get("imaging", {}), sort_keys=True, default=str))
        name = cache_names.get(key)
        if name is None:
            # named as the job without its framework ("u03 hybrid-teleop" -> "u03 texture"; a
            # sensitivity point's "p02 u03 ..." -> "p02 u03 texture")
            prefix = job.label[:-len(job.framework)].strip() if job.label.endswith(job.framework) else ""
            name = base = f"{prefix or f'seed {job.seed}'} texture"
            i = 1
            while name in caches:
                i += 1
                name = f"{base} #{i}"
            cache_names[key] = name
            caches[name] = Task(name, cache_task, job, seed=job.seed, cost=CACHE_TASK_COST)
        return (name,)

    def scan_need(job: Job) -> str | None:
        """The task (or given result) that feeds ``job``'s prior, made on first use."""
        src = producer.get(job.register_to or job.prior_from) if (job.register_to or job.prior_from) else None
        if src is None:
            if job.prior_from is None:
                return None
            name = f"prior {job.prior_from}"
            if name not in given:
                p = Path(job.prior_from)
                given[name] = {"registration": None,
                               "prior_text": p.read_text(encoding="utf-8") if p.is_file() else None}
            return name
        name = scan_name(src)
        if name in scans or name in given:
            return name
        on_disk = _scan_on_disk(src) if skip_complete else None
        if on_disk is not None:
            given[name] = on_disk
        else:
            scans[name] = Task(name, scan_task, src, seed=src.seed, cost=expected_sim_s(src.profile),
                               after=cache_after(src))
            by_name[name] = src
        return name

    for job in jobs:
        if skip_complete and _trial_complete(job):
            rec = read_record(Path(job.record_path))
            records.append(rec)
            skipped += 1
            if on_done is not None:
                on_done(rec)
            continue
        need = scan_need(job)
        tasks.append(Task(job.label, trial_task, job, seed=job.seed, cost=expected_sim_s(job.profile),
                          needs=(need,) if need is not None else (), after=cache_after(job)))
        by_name[job.label] = job
    tasks = list(caches.values()) + list(scans.values()) + tasks

    long_done = False

    def on_result(task: Task, result: dict[str, Any]) -> None:
        nonlocal long_done
        if task.fn is cache_task:  # its work is in the disk cache
            return
        long_done = True
        job = by_name[task.name]
        if task.fn is scan_task:
            commit_scan(job, result)
            return
        rec = commit_trial(job, result)
        records.append(rec)
        if "diagnostics" in result:
            read_back[job.run_dir] = result["diagnostics"]
        if on_done is not None:
            on_done(rec)

    status_hook = on_status
    if on_busy is not None:
        fired = False

        def status_hook(st: Any) -> None:
            nonlocal fired
            if not fired and long_done and st.running > 0:
                fired = True
                on_busy()
            if on_status is not None:
                on_status(st)

    report = run_tasks(tasks, runner, on_result=on_result, on_status=status_hook, given=given)
    return Dispatch(sorted(records, key=lambda r: tuple(r["key"])), report.failures, report, skipped, read_back)


def execute(jobs: Sequence[Job], n_jobs: Any = 1,
            on_done: Callable[[dict[str, Any]], None] | None = None, **kwargs: Any) -> list[dict[str, Any]]:
    """Run ``jobs`` on ``n_jobs`` (a process count or a RunnerSpec); their records, sorted by key.

    The entry point of every multi-trial command: see :func:`dispatch` for the failures and timing.
    """
    return dispatch(jobs, n_jobs, on_done=on_done, **kwargs).records


def read_record(path: Path) -> dict[str, Any]:
    """A trial record written by :func:`execute_job` (refused with one line when damaged)."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PcleInputError(f"{path}: cannot read the trial record ({exc}); re-run the study") from None


# --------------------------------------------------------------------------- study plan


@dataclass(frozen=True)
class StudyOptions:
    """What a study needs besides the base profile."""

    users: int = 14
    seed: int = 0
    jobs: int = 1
    out: Path = Path("runs/study")
    #: Per-run figures in every run directory (``--figures``).
    figures: bool = False
    #: Where the jobs run (a :class:`pcle_cli.studies.runner.RunnerSpec`); None: ``jobs`` local processes.
    runner: Any = None


def participant_seed(study_seed: int, user: int) -> int:
    """Simulation seed of every trial (and registration) of participant ``user``."""
    return int(np.random.SeedSequence([int(study_seed), STUDY_STREAM, int(user)]).generate_state(1)[0])


def framework_order(study_seed: int, user: int) -> list[str]:
    """Seeded random order of the four frameworks for participant ``user``."""
    rng = np.random.default_rng([int(study_seed), ORDER_STREAM, int(user)])
    return [FRAMEWORKS[i] for i in rng.permutation(len(FRAMEWORKS))]


def participant_profile(profile: Profile, study_seed: int, user: int) -> Profile:
    """The base profile with participant ``user``'s operator parameters."""
    from pcle_cli.operator.population import draw_user

    return profile.model_copy(update={"operator": draw_user(profile.operator, study_seed, user)})


def plan_study(profile: Profile, opts: StudyOptions) -> list[Job]:
    """The jobs of the study: one per (participant, framework), in each participant's order."""
    if opts.users < 2:
        raise PcleInputError(f"--users must be >= 2 (ANOVA needs two values per framework), got {opts.users}")
    jobs = []
    for u in range(opts.users):
        prof = profile_to_dict(participant_profile(profile, opts.seed, u))
        seed = participant_seed(opts.seed, u)
        udir = Path(opts.out) / f"u{u:02d}"
        for pos, fw in enumerate(framework_order(opts.seed, u)):
            hybrid = fw.startswith("hybrid-")
            jobs.append(Job(key=(u, FRAMEWORKS.index(fw)), label=f"u{u:02d} {fw}", profile=prof, framework=fw,
                            seed=seed, run_dir=str(udir / fw), record_path=str(udir / f"{fw}.trial.json"),
                            register_to=str(udir / f"{fw}-prior.yaml") if hybrid else None,
                            axial_variant="combined", info={"user": u, "position": pos},
                            figures=opts.figures))
    return jobs


# --------------------------------------------------------------------------- analysis


def trial_metrics(record: dict[str, Any]) -> dict[str, float]:
    """The study metrics of one trial record (task time with and without registration)."""
    m = record["summary"]["metrics"]
    reg = record.get("registration") or {}
    reg_s = float(reg.get("time_s") or 0.0)
    return {
        "in_focus_pct": _num(m["in_focus_pct"]),
        "task_time_s": _num(m["task_time_s"]) + reg_s,
        "task_time_no_reg_s": _num(m["task_time_s"]),
        "mean_cr": _num(m["mean_cr"]),
        "mean_cpbd": _num(m["mean_cpbd"]),
        "mean_mbm": _num(m["mean_mbm"]),
        "motion_smoothness": _num(m["motion_smoothness"]),
        "in_focus_area_mm2": _num(m.get("in_focus_area_mm2")),
    }


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _r(v: float, digits: int = 6) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(f"{v:.{digits}g}")


def metric_table(records: Sequence[dict[str, Any]], groups: Sequence[str]) -> dict[str, dict[str, list[float]]]:
    """``{metric: {framework: [value per participant]}}`` from trial records."""
    table: dict[str, dict[str, list[float]]] = {m: {g: [] for g in groups} for m in METRICS}
    for rec in records:
        if rec["framework"] not in groups:
            continue
        for m, v in trial_metrics(rec).items():
            table[m][rec["framework"]].append(v)
    return table


def paired_table(records: Sequence[dict[str, Any]], groups: Sequence[str]) -> dict[str, dict[str, list[float]]]:
    """``{metric: {framework: [value per participant]}}`` aligned by participant (NaN where a trial is missing).

    Participant ``k`` of every list is the ``k``-th of the sorted participant ids (``info.user``).
    """
    users = sorted({int(rec["info"]["user"]) for rec in records if rec["framework"] in groups})
    index = {u: k for k, u in enumerate(users)}
    table: dict[str, dict[str, list[float]]] = {m: {g: [math.nan] * len(users) for g in groups} for m in METRICS}
    for rec in records:
        if rec["framework"] not in groups:
            continue
        k = index[int(rec["info"]["user"])]
        for m, v in trial_metrics(rec).items():
            table[m][rec["framework"]][k] = v
    return table


def agreement_rows(stats: dict[str, Any], paired: dict[str, Any]) -> list[dict[str, Any]]:
    """Our result for every Tukey-significant pair the paper reports (paper_values.STUDY_TUKEY_PAIRS).

    Each metric is read in its own definition (the paper's for the paper, the published one for
    pcle; they differ for MBM and CPBD, DESIGN §5.8). Per pair:

    - ``verdict``: the paired analysis (Wilcoxon signed-rank over the participants, Holm-corrected
      over the metric's six pairs) at alpha = 0.05: ``agrees`` (significant in the paper's
      direction), ``not significant`` or ``reversed`` (significant against it);
    - ``verdict_tukey``: the same from the paper's own analysis (Tukey HSD, groups independent);
    - ``direction_agrees``: the paper's winner also has the better mean, significant or not;
      ``same_raw_order``: the raw means are ordered the same way;
    - ``counted``: False when a paper-calibration value sets the metric's level
      (``profile.provenance.calibrated_outcomes``); ``not_counted_because`` says which.
    """
    from pcle_cli.profile.provenance import calibrated_outcomes
    from pcle_cli.studies.paper_values import STUDY_MEANS, STUDY_TUKEY_PAIRS
    from pcle_cli.studies.stats import verdict

    calibrated = calibrated_outcomes()
    rows = []
    for pp in STUDY_TUKEY_PAIRS:
        st = stats[pp.metric]
        ours_a, ours_b = st.mean_of(pp.better), st.mean_of(pp.worse)
        pap_a, pap_b = STUDY_MEANS[pp.better][pp.metric], STUDY_MEANS[pp.worse][pp.metric]
        higher = METRICS[pp.metric][2]
        diff = ours_a - ours_b
        direction = bool(math.isfinite(diff) and (diff > 0 if higher else diff < 0))
        same_raw = bool(math.isfinite(diff) and np.sign(diff) == np.sign(pap_a - pap_b))
        pr = st.pair(pp.better, pp.worse)
        p = pr.p if pr is not None else math.nan
        pd = paired[pp.metric].pair(pp.better, pp.worse)
        rows.append({
            "metric": pp.metric, "pair": f"{pp.better} > {pp.worse}",
            "ours": {pp.better: _r(ours_a), pp.worse: _r(ours_b)},
            "paper": {pp.better: pap_a, pp.worse: pap_b},
            "verdict": verdict(pd.p_holm, pd.diff, higher),
            "verdict_tukey": verdict(p, diff, higher),
            "direction_agrees": direction, "same_raw_order": same_raw,
            "tukey_p": _r(p), "significant": bool(math.isfinite(p) and p < 0.05),
            "paired": _paired_record(pd),
            "counted": pp.metric not in calibrated,
            "not_counted_because": calibrated.get(pp.metric),
        })
    return rows


def _paired_record(pd: Any) -> dict[str, Any]:
    """JSON record of a :class:`pcle_cli.studies.stats.PairedPair` (``diff`` as ``a - b``)."""
    return {"n": pd.n, "diff": _r(pd.diff), "diff_ci95": [_r(pd.diff_ci[0]), _r(pd.diff_ci[1])],
            "d_z": _r(pd.d_z), "d_z_ci95": [_r(pd.d_z_ci[0]), _r(pd.d_z_ci[1])],
            "wilcoxon_p": _r(pd.p), "p_holm": _r(pd.p_holm)}


def agreement_counts(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts of the verdicts over the counted pairs (paired and Tukey), and the pairs left out and why."""
    from pcle_cli.studies.stats import ALPHA, count_verdicts

    counted = [r for r in rows if r["counted"]]
    return {
        "alpha": ALPHA, "pairs": len(rows), "counted": len(counted),
        "paired": count_verdicts([r["verdict"] for r in counted]),
        "tukey": count_verdicts([r["verdict_tukey"] for r in counted]),
        "same_direction": sum(1 for r in counted if r["direction_agrees"]),
        "not_counted": [{"metric": r["metric"], "pair": r["pair"], "verdict": r["verdict"],
                         "because": r["not_counted_because"]} for r in rows if not r["counted"]],
    }


def agreement_of(records: Sequence[dict[str, Any]], bootstrap: bool = False) -> list[dict[str, Any]]:
    """:func:`agreement_rows` straight from trial records (no bootstrap intervals unless asked; no diagnostics)."""
    from pcle_cli.studies.stats import analyse, paired

    return agreement_rows(analyse(metric_table(records, FRAMEWORKS), intervals=False),
                          paired(paired_table(records, FRAMEWORKS), bootstrap=bootstrap))


def analyse_records(records: Sequence[dict[str, Any]], users: int,
                    known_diagnostics: dict[str, dict[str, Any] | None] | None = None) -> dict[str, Any]:
    """Descriptives, the paper's ANOVA + Tukey HSD, the paired analysis and the agreement, as the JSON object.

    ``known_diagnostics``: the trials' truth diagnostics already read back, by run directory
    (:func:`diagnostics`).
    """
    from pcle_cli.studies.paper_values import STUDY_ANOVA_P, STUDY_MEANS
    from pcle_cli.studies.stats import analyse, paired

    table = metric_table(records, FRAMEWORKS)
    stats = analyse(table, intervals=False)  # the record holds Tukey's p-values, not its intervals
    pstats = paired(paired_table(records, FRAMEWORKS))
    frameworks = {fw: {m: {"mean": _r(stats[m].mean_of(fw)), "sd": _r(stats[m].sds[i])}
                       for m in METRICS} for i, fw in enumerate(FRAMEWORKS)}
    regs = [r["registration"] for r in records if r.get("registration") is not None]
    rows = agreement_rows(stats, pstats)
    return {
        "users": users,
        "frameworks": frameworks,
        "anova_p": {m: _r(stats[m].anova_p) for m in METRICS},
        "tukey": {m: [{"a": t.a, "b": t.b, "diff": _r(t.diff), "p": _r(t.p)} for t in stats[m].tukey]
                  for m in METRICS},
        "friedman": {m: {"n": pstats[m].n_complete, "chi2": _r(pstats[m].friedman_chi2),
                         "p": _r(pstats[m].friedman_p)} for m in METRICS},
        "paired": {m: [{"a": q.a, "b": q.b, **_paired_record(q)} for q in pstats[m].pairs] for m in METRICS},
        "paper_agreement": rows,
        "agreement_counts": agreement_counts(rows),
        "paper": {"means": STUDY_MEANS, "anova_p": STUDY_ANOVA_P},
        "trials": len(records),
        "trials_done": sum(1 for r in records if r["summary"].get("done")),
        "registrations": len(regs),
        "registration_failures": sum(1 for r in regs if not r["ok"]),
        "diagnostics": diagnostics(records, known_diagnostics),
        "orders": {str(u): [r["framework"] for r in sorted((r for r in records if r["info"].get("user") == u),
                                                             key=lambda r: r["info"]["position"])]
                   for u in sorted({r["info"].get("user") for r in records})},
    }


def diagnostics(records: Sequence[dict[str, Any]],
                known: dict[str, dict[str, Any] | None] | None = None) -> dict[str, dict[str, float | None]]:
    """Per framework, the mean over trials of :class:`pcle_cli.trial.task_metrics.MotionDiagnostics`.

    Read from the run directories (truth, analysis only: where MS comes from, and the clearance
    band after the first in-focus frame). A trial whose run directory cannot be read is left out.
    ``known`` holds what the jobs already read back from the same files, by ``run_dir``
    (:attr:`Dispatch.diagnostics`); the other trials' folders are read here.
    """
    known = known or {}
    per_fw: dict[str, list[dict[str, Any]]] = {fw: [] for fw in FRAMEWORKS}
    for rec in records:
        if rec["run_dir"] in known:
            diag = known[rec["run_dir"]]
        else:  # imported here: the trial modules cost a study's client 0.7 s when every job sent its own
            from pcle_cli.trial.runs import read_diagnostics

            diag = read_diagnostics(rec["run_dir"])
        if diag is not None:
            per_fw.setdefault(rec["framework"], []).append(diag)
    out: dict[str, dict[str, float | None]] = {}
    for fw, rows in per_fw.items():
        keys = rows[0].keys() if rows else ()
        out[fw] = {k: _r(float(np.nanmean([np.nan if r[k] is None else r[k] for r in rows]))) for k in keys}
    return out


def _side_mm(records: Sequence[dict[str, Any]]) -> float | None:
    """The triangle side of the study's runs (from the first run's profile.yaml), if readable."""
    import yaml

    for rec in records:
        try:
            data = yaml.safe_load((Path(rec["run_dir"]) / "profile.yaml").read_text(encoding="utf-8"))
            return float(data["task"]["side_mm"])
        except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
            continue
    return None


def boxplots(records: Sequence[dict[str, Any]], path: Path) -> Path:
    """The paper's result figure: 2x3 boxplots of the six metrics, with the paper's means where comparable."""
    from pcle_cli.studies.paper_values import STUDY_MEANS

    plt = pyplot()

    table = metric_table(records, FRAMEWORKS)
    paper_task = _side_mm(records) == 3.0  # the paper's times are for the 3 mm triangle
    fig, axes = plt.subplots(2, 3, figsize=(12, 7))
    for ax, m in zip(axes.ravel(), SIX, strict=True):
        data = [np.asarray(table[m][fw], float)[np.isfinite(table[m][fw])] for fw in FRAMEWORKS]
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(range(1, len(FRAMEWORKS) + 1), [SHORT[f] for f in FRAMEWORKS])
        label, unit, higher = METRICS[m]
        ax.set_title(f"{label}" + (f" [{unit}]" if unit else "") + (" (higher better)" if higher else " (lower better)"),
                     fontsize=9)
        if m == "task_time_s":
            no_reg = [np.asarray(table["task_time_no_reg_s"][fw], float) for fw in FRAMEWORKS]
            for k, v in enumerate(no_reg):
                ax.plot(np.full(v.size, k + 1.25), v, "x", color="tab:gray", ms=4,
                        label="without registration" if k == 1 else None)
        if m in ("in_focus_pct", "mean_cr") or (m == "task_time_s" and paper_task):  # same scale as the paper's
            ax.plot(range(1, len(FRAMEWORKS) + 1), [STUDY_MEANS[f][m] for f in FRAMEWORKS], "D", color="tab:red",
                    ms=5, label="paper mean")
            ax.legend(fontsize=7)
    fig.suptitle(f"simulated user study: {len({r['info'].get('user') for r in records})} participants")
    return save_figure(fig, path)


# --------------------------------------------------------------------------- entry points


def run_study(profile: Profile, opts: StudyOptions,
              on_done: Callable[[dict[str, Any]], None] | None = None, *,
              on_status: Callable[[Any], None] | None = None, resume: bool = False) -> dict[str, Any]:
    """Simulate the study, write its run directories, manifest and figure, return the JSON object.

    The plan (participants, seed, base profile) is written to ``PLAN`` first, so that
    ``resume=True`` (:func:`resume_study`) can continue a study whose client died, skipping
    the trials whose run directories are COMPLETE. Everything in the folder is deterministic
    except ``timing.json`` (engine, workers, wall and CPU seconds, per-job timings), which is
    also the ``timing`` block of the returned object.
    """
    out = Path(opts.out)
    if not resume:
        if (out / MANIFEST).exists():
            raise PcleInputError(f"{out} already holds a study; choose another --out or use --reanalyse {out}")
        if (out / PLAN).exists():
            raise PcleInputError(f"{out} holds an unfinished study; continue it with --resume {out} "
                                 "or choose another --out")
    # the jobs read their diagnostics back (the analysis below needs them)
    jobs = [replace(j, diagnostics=True) for j in plan_study(profile, opts)]
    if not resume:
        write_text_atomic(out / PLAN, json.dumps({"kind": "pcle-study-plan", "users": opts.users, "seed": opts.seed,
                                                  "profile": profile_to_dict(profile)}, indent=2) + "\n")
    run = dispatch(jobs, opts.runner if opts.runner is not None else opts.jobs, on_done=on_done,
                   on_status=on_status, skip_complete=resume, on_busy=import_the_analysis)
    done = {r["label"] for r in run.records}
    if not run.records:
        first = run.missing()[0] if run.missing() else {"name": "-", "error": "no jobs"}
        raise JobsFailed(f"every trial of the study failed (first: {first['name']}: {first['error']}); "
                         f"fix the cause and continue with --resume {out}")
    manifest = {"kind": "pcle-study", "users": opts.users, "seed": opts.seed, "frameworks": list(FRAMEWORKS),
                "profile": profile.name,
                "records": [str(Path(j.record_path).relative_to(out)) for j in jobs if j.label in done],
                "missing": run.missing()}
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    result = _finish(run.records, opts.users, out, run.diagnostics)
    result["missing"] = run.missing()
    sim_s = sum(float(r["summary"]["sim_time_s"]) + float((r["registration"] or {}).get("time_s") or 0.0)
                for r in run.records)
    report_timing = run.report.timing()
    timing = {**report_timing, "simulated_s": round(sim_s, 2), "resumed_trials": run.skipped,
              "by_kind": cost_by_kind(run.records, report_timing["jobs"]),
              "environment": environment()}  # the client's; each run directory has its worker's
    write_text_atomic(out / TIMING, json.dumps(timing, indent=2) + "\n")
    result["timing"] = timing
    return result


def import_the_analysis() -> None:
    """Import the analysis' libraries: SciPy's statistics, statsmodels and matplotlib.

    They take 1-2 s to import. After the last job the client would import them with both CPUs
    idle; :func:`run_study` has :func:`dispatch` call it (``on_busy``) once the first scan or
    trial has finished, while the workers run others (issue 15, eighteenth round: at the first
    status, as the seventeenth round had it, the workers finished their half-second cache tasks
    during the import and waited for it, 1-2.5 s). A local pool has forked its workers by then,
    so no worker inherits a half-imported module, and the figure's forked process inherits
    matplotlib.
    """
    import scipy.stats  # noqa: F401
    import statsmodels.stats.multitest  # noqa: F401

    pyplot()


def cost_by_kind(records: Sequence[dict[str, Any]], jobs: dict[str, dict[str, Any]]) -> dict[str, dict[str, float]]:
    """CPU seconds per simulated second of each kind of job: each framework's trials and each hybrid's scans.

    ``records`` are the trial records, ``jobs`` the runner's per-task timings (``cpu_s`` by task
    name). A kind's figure is its jobs' CPU over their simulated seconds; jobs without a timing
    (resumed from an earlier run) are left out of both. Comparing kinds between two studies shows
    how much of a difference is the host's: a kind whose code did not change measures the host's
    drift (docs/performance.md, fifteenth round).
    """
    sim: dict[str, float] = {}
    cpu: dict[str, float] = {}

    def add(kind: str, name: str, sim_s: float) -> None:
        job = jobs.get(name)
        if job is None or "cpu_s" not in job or not sim_s > 0:
            return
        sim[kind] = sim.get(kind, 0.0) + sim_s
        cpu[kind] = cpu.get(kind, 0.0) + float(job["cpu_s"])

    for r in records:
        add(r["framework"], r["label"], float(r["summary"]["sim_time_s"]))
        reg = r.get("registration") or {}
        if reg.get("time_s"):
            add(f"{r['framework']} scan", f"{r['label']} scan", float(reg["time_s"]))
    return {k: {"simulated_s": round(sim[k], 2), "cpu_s": round(cpu[k], 3),
                "cpu_ms_per_simulated_s": round(1000.0 * cpu[k] / sim[k], 2)} for k in sorted(sim)}


def resume_study(out: Path, runner: Any = None, on_done: Callable[[dict[str, Any]], None] | None = None, *,
                 on_status: Callable[[Any], None] | None = None) -> dict[str, Any]:
    """Continue the study in ``out`` from its plan, skipping the trials already COMPLETE."""
    out = Path(out)
    try:
        plan = json.loads((out / PLAN).read_text(encoding="utf-8"))
    except OSError:
        raise PcleInputError(f"{out}: no {PLAN}; --resume continues a folder written by 'pcle study --out DIR'") from None
    except ValueError as exc:
        raise PcleInputError(f"{out / PLAN}: not valid JSON ({exc}); the folder is damaged") from None
    if plan.get("kind") != "pcle-study-plan":
        raise PcleInputError(f"{out / PLAN}: not a pcle study plan")
    profile = build_profile(plan["profile"])
    opts = StudyOptions(users=int(plan["users"]), seed=int(plan["seed"]), out=out, runner=runner)
    return run_study(profile, opts, on_done, on_status=on_status, resume=True)


def write_manifest(out: Path, opts: StudyOptions, profile_name: str, jobs: Sequence[Job]) -> Path:
    """Write the study's ``study.json`` (what :func:`reanalyse` reads) once its jobs are done."""
    manifest = {"kind": "pcle-study", "users": opts.users, "seed": opts.seed, "frameworks": list(FRAMEWORKS),
                "profile": profile_name, "records": [str(Path(j.record_path).relative_to(out)) for j in jobs]}
    return write_text_atomic(Path(out) / MANIFEST, json.dumps(manifest, indent=2) + "\n")


def load_json_manifest(folder: Path, name: str, hint: str) -> dict[str, Any]:
    """The JSON object ``folder/name``; a missing or unreadable one is one :class:`PcleInputError` line (with ``hint``)."""
    mpath = folder / name
    if not mpath.is_file():
        raise PcleInputError(f"{folder}: no {name}; {hint}")
    try:
        return json.loads(mpath.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise PcleInputError(f"{mpath}: not valid JSON ({exc})") from None


def read_manifest(folder: Path, name: str, hint: str,
                  run_dir_of: Callable[[dict[str, Any]], Path]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Read ``folder/name`` and its trial records (sorted by key) for a re-analysis.

    A record whose run directory is gone (the folder moved, or ``--out`` was relative to another
    directory) is pointed at ``run_dir_of(record)`` instead.
    """
    manifest = load_json_manifest(folder, name, hint)
    records = sorted((read_record(folder / p) for p in manifest["records"]), key=lambda r: tuple(r["key"]))
    for rec in records:
        if not Path(rec["run_dir"]).is_dir():
            rec["run_dir"] = str(run_dir_of(rec))
    return manifest, records


def reanalyse(out: Path) -> dict[str, Any]:
    """Recompute the statistics and the figure from a study folder, without simulating."""
    out = Path(out)
    manifest, records = read_manifest(out, MANIFEST, "give a folder written by 'pcle study --out DIR'",
                                      lambda rec: out / f"u{rec['info']['user']:02d}" / rec["framework"])
    result = _finish(records, int(manifest["users"]), out)
    result["missing"] = manifest.get("missing", [])
    return result


def _finish(records: list[dict[str, Any]], users: int, out: Path,
            known_diagnostics: dict[str, dict[str, Any] | None] | None = None) -> dict[str, Any]:
    wait_figure = draw_aside(boxplots, records, out / "study_boxplots.png")  # drawn beside the analysis
    try:
        result = analyse_records(records, users, known_diagnostics)
    finally:
        figure = wait_figure()
    result["out"] = str(out)
    result["figures"] = {"boxplots": str(figure)}
    return result
