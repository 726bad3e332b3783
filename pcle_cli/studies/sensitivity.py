"""Sensitivity of every conclusion: the user study rerun over parameters and seeds.

A *design* is a list of points, each a set of profile overrides; point 0 is the baseline
(the profile as given). Every point is run as a whole simulated study (:mod:`pcle_cli.studies.study`)
at every study seed of ``seeds``, and each of the paper's pairs gets its verdict
(``agrees`` / ``not significant`` / ``reversed``, :func:`pcle_cli.studies.study.agreement_rows`) in
every run. A pair is **robust** when its verdict is the same in every run of the design, and
**seed-stable** when the baseline's verdict is the same at every seed; only a robust, seed-stable
verdict is stated as a finding.

Designs (:func:`make_design`):

- ``oat`` (one at a time, the default): each ``--vary key=v1,v2,...`` value alone, the rest at the
  baseline; the tornado plot's bars are exactly these runs.
- ``grid``: the full factorial of the ``--vary`` values.
- ``sample``: ``N`` Latin-hypercube points (:class:`scipy.stats.qmc.LatinHypercube`, seeded) over
  the ranges of the ``--vary`` keys (their smallest to largest value) or, without ``--vary``,
  over the population's ranges: the centre of every parameter of
  :data:`pcle_cli.operator.population.SPREADS` moved over its between-participant 95 % range
  (a typical participant as different as participants are from each other).
- ``--assumptions``: every numeric profile field whose source is an ``assumption``
  (:mod:`pcle_cli.profile.provenance`) at both ends of its span, one at a time.
- no parameter at all: the baseline alone, at every seed (the spread over seeds).

Every study's trials go through the study's own job path (:func:`pcle_cli.studies.study.plan_study`
and :func:`pcle_cli.studies.study.execute`) in one submission, so a faster job runner or a cluster
backend applies here too. A participant's trials of every point form one session (one process,
one texture cache). Each point-and-seed folder is an ordinary study folder (``pcle study
--reanalyse`` reads it); a rerun of the same command into the same ``--out`` resumes, running
only the trials whose records are missing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel

from pcle_cli.atomic import is_complete, write_text_atomic
from pcle_cli.errors import ConfigError, PcleInputError
from pcle_cli.plots import pyplot, save_figure
from pcle_cli.profile import Profile, build_profile, deep_merge, dotted_to_nested, profile_to_dict
from pcle_cli.profile.base import field_bounds

MANIFEST = "sensitivity.json"
RESULT = "sensitivity_result.json"
TABLE = "sensitivity_table.md"
#: The generated results section (also what ``--results-md`` puts into a page).
RESULTS_MD = "results.md"
#: Verdict colours of the tornado plots (``mixed``: the seeds disagree).
COLOURS = {"agrees": "tab:green", "not significant": "tab:gray", "reversed": "tab:red", "mixed": "tab:orange"}
#: How the non-baseline points meet the seeds (:attr:`SensitivityOptions.vary_seeds`).
VARY_SEEDS: tuple[str, ...] = ("all", "first")
#: Latin-hypercube points cover each population parameter's centre over +-Z_RANGE SDs of the population.
Z_RANGE = 2.0


@dataclass(frozen=True)
class Point:
    """One point of a design: its label and its profile overrides (dotted key -> value)."""

    label: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.overrides)

    def as_dict(self) -> dict[str, Any]:
        return {"label": self.label, "overrides": {k: v for k, v in self.overrides}}


@dataclass(frozen=True)
class Design:
    """The points to run (``points[0]`` is the baseline) and the parameters they vary."""

    kind: str
    parameters: dict[str, tuple[Any, ...]]
    points: tuple[Point, ...]


@dataclass(frozen=True)
class SensitivityOptions:
    """How every study of the design is run."""

    users: int = 14
    seeds: tuple[int, ...] = (0,)
    jobs: int = 1
    out: Path = Path("runs/sensitivity")
    #: ``"all"``: every point at every seed; ``"first"``: the baseline at every seed, the other
    #: points at the first seed only (the seed spread measured once, at a fraction of the cost).
    vary_seeds: str = "all"
    #: Where the jobs run: a process count or a runner spec, passed as is to the study's entry point.
    runner: Any = None


# --------------------------------------------------------------------------- parsing and validation


def _split_values(raw: str) -> list[str]:
    """Split ``a,b,[c,d]`` at the top-level commas (YAML flow lists keep theirs)."""
    out, depth, cur = [], 0, ""
    for ch in raw:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def parse_vary(items: Sequence[str]) -> dict[str, tuple[Any, ...]]:
    """Parse repeated ``--vary key=v1,v2,...`` (values read as YAML scalars) into ``{key: values}``."""
    out: dict[str, tuple[Any, ...]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            raise ConfigError(f"--vary {item!r}: expected KEY=V1,V2,..., e.g. --vary operator.weber_fraction=0.08,0.3")
        if key in out:
            raise ConfigError(f"--vary {key}: given twice; list all its values in one --vary")
        if key == "seed" or key.startswith("seed."):
            raise ConfigError(f"--vary {key}: the study seed is varied with --seeds, e.g. --seeds 0,1,2")
        values = []
        for text in _split_values(raw):
            if not text:
                raise ConfigError(f"--vary {item!r}: empty value; separate the values with single commas")
            try:
                v = yaml.safe_load(text)
            except yaml.YAMLError:
                raise ConfigError(f"--vary {item!r}: value {text!r} is not valid YAML") from None
            values.append(tuple(v) if isinstance(v, list) else v)
        if len(set(map(repr, values))) != len(values):
            raise ConfigError(f"--vary {key}: a value is repeated; give each once")
        out[key] = tuple(values)
    return out


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``: distinct non-negative integers."""
    seeds = []
    for part in text.split(","):
        part = part.strip()
        try:
            s = int(part)
        except ValueError:
            raise ConfigError(f"--seeds {text!r}: {part!r} is not an integer; give e.g. --seeds 0,1,2") from None
        if s < 0:
            raise ConfigError(f"--seeds {text!r}: seeds must be >= 0, got {s}")
        if s in seeds:
            raise ConfigError(f"--seeds {text!r}: seed {s} is repeated")
        seeds.append(s)
    return tuple(seeds)


def value_at(profile: Profile, key: str) -> Any:
    """The value of dotted ``key`` in ``profile`` (``ConfigError`` if it names a section or nothing)."""
    obj: Any = profile
    for part in key.split("."):
        if not isinstance(obj, BaseModel) or part not in type(obj).model_fields:
            raise ConfigError(f"{key}: unknown key")
        obj = getattr(obj, part)
    if isinstance(obj, BaseModel):
        raise ConfigError(f"{key}: names a section, not a value; give one of its keys, e.g. {key}.{next(iter(type(obj).model_fields))}")
    return obj


def with_overrides(base: Profile, overrides: Mapping[str, Any]) -> Profile:
    """``base`` with dotted ``overrides`` applied, validated (``ConfigError`` naming the key otherwise)."""
    if not overrides:
        return base
    return build_profile(deep_merge(profile_to_dict(base), dotted_to_nested(dict(overrides))))


def _check(base: Profile, overrides: Mapping[str, Any], what: str) -> Profile:
    try:
        prof = with_overrides(base, overrides)
        for key in overrides:
            value_at(prof, key)
    except ConfigError as exc:
        raise ConfigError(f"{what}: {exc}") from None
    return prof


def _numeric_scalar(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _field_bounds(profile: Profile, key: str) -> tuple[float, float]:
    """The valid range of a numeric field from its pydantic constraints (strict bounds nudged inside)."""
    section, _, name = key.rpartition(".")
    model: Any = profile
    for part in section.split("."):
        model = getattr(model, part)
    return field_bounds(type(model), name, 1e-6)


def assumption_spans(base: Profile, sections: Sequence[str] | None = None) -> dict[str, tuple[float, float]]:
    """``{key: (low, high)}`` of every numeric profile assumption that varies (provenance ``span``, or x0.5..x2).

    ``sections`` limits it to those profile sections (default: all of the provenance table's).
    """
    from pcle_cli.profile.provenance import SECTIONS, SOURCES

    wanted = tuple(sections) if sections else SECTIONS
    bad = [s for s in wanted if s not in SECTIONS]
    if bad:
        raise ConfigError(f"--assumptions {bad[0]!r}: not a section of the provenance table; one of {', '.join(SECTIONS)}")
    out: dict[str, tuple[float, float]] = {}
    for key, src in SOURCES.items():
        if src.kind != "assumption" or not src.varies or key.startswith("pcle_cli.") or key.split(".")[0] not in wanted:
            continue
        value = value_at(base, key)
        if not _numeric_scalar(value):
            continue
        if src.span is not None:
            lo, hi = src.span
        elif value == 0:
            continue  # no scale to halve or double; give the entry a span to vary it
        else:
            flo, fhi = _field_bounds(base, key)
            lo, hi = sorted((min(max(0.5 * value, flo), fhi), min(max(2.0 * value, flo), fhi)))
        if isinstance(value, int):
            lo, hi = int(round(lo)), int(round(hi))
        if lo < hi:
            out[key] = (lo, hi)
    return out


def population_ranges(base: Profile) -> dict[str, tuple[float, float]]:
    """``{operator.NAME: (low, high)}``: each population parameter's centre over its between-participant 95 % range."""
    from pcle_cli.operator.population import SPREADS

    out = {}
    for name, (kind, spread) in sorted(SPREADS.items()):
        key = f"operator.{name}"
        value = float(value_at(base, key))
        if kind == "lognormal":
            sigma = math.sqrt(math.log1p(spread * spread))
            lo, hi = value * math.exp(-Z_RANGE * sigma), value * math.exp(Z_RANGE * sigma)
        else:
            lo, hi = value - Z_RANGE * spread, value + Z_RANGE * spread
        flo, fhi = _field_bounds(base, key)
        out[key] = (max(lo, flo), min(hi, fhi))
    return out


def make_design(base: Profile, vary: Mapping[str, Sequence[Any]] | None = None, *, full_grid: bool = False,
                sample_n: int | None = None, sample_seed: int = 0,
                assumptions: Sequence[str] | None = None) -> Design:
    """The design's points, every one validated against the profile before anything runs.

    ``assumptions``: ``None`` adds none; an empty sequence adds every section's assumptions;
    section names add those sections' (:func:`assumption_spans`).
    """
    vary = dict(vary or {})
    if assumptions is not None:
        for key, span in assumption_spans(base, assumptions).items():
            vary.setdefault(key, span)
    for key, values in vary.items():  # every value alone must give a valid profile
        for v in values:
            _check(base, {key: v}, f"--vary {key}={v}")
    if sample_n is not None:
        if sample_n < 1:
            raise ConfigError(f"--sample must be >= 1, got {sample_n}")
        if full_grid:
            raise ConfigError("--sample and --full-grid exclude each other; choose one design")
        ranges: dict[str, tuple[float, float]] = {}
        for key, values in vary.items():
            if not all(_numeric_scalar(v) for v in values) or len(values) < 2:
                raise ConfigError(f"--vary {key}: --sample needs two or more numbers per key (its range), got {list(values)}")
            ranges[key] = (min(values), max(values))
        if not ranges:
            ranges = population_ranges(base)
        return _sample_design(base, ranges, sample_n, sample_seed)
    points = [Point("baseline")]
    if full_grid and vary:
        keys = list(vary)
        for combo in itertools.product(*(vary[k] for k in keys)):
            over = tuple(zip(keys, combo, strict=True))
            points.append(Point(", ".join(f"{k}={v}" for k, v in over), over))
        kind = "grid"
    else:
        for key, values in vary.items():
            for v in values:
                points.append(Point(f"{key}={v}", ((key, v),)))
        kind = "oat" if vary else "seeds"
    unique: list[Point] = []
    seen: set[str] = set()
    for pt in points:  # a point equal to the baseline (or to an earlier point) is run once
        prof = _check(base, dict(pt.overrides), f"--vary {pt.label}")
        ident = json.dumps(profile_to_dict(prof), sort_keys=True)
        if ident not in seen:
            seen.add(ident)
            unique.append(pt)
    return Design(kind, {k: tuple(v) for k, v in vary.items()}, tuple(unique))


def _sample_design(base: Profile, ranges: Mapping[str, tuple[float, float]], n: int, seed: int) -> Design:
    from scipy.stats import qmc

    keys = list(ranges)
    unit = qmc.LatinHypercube(d=len(keys), rng=np.random.default_rng([int(seed), 0x53414D50])).random(n)
    points = [Point("baseline")]
    for i, row in enumerate(unit):
        over = []
        for key, u in zip(keys, row, strict=True):
            lo, hi = ranges[key]
            v = lo + float(u) * (hi - lo)
            over.append((key, int(round(v)) if isinstance(value_at(base, key), int) else float(f"{v:.6g}")))
        pt = Point(f"sample {i + 1}", tuple(over))
        _check(base, dict(pt.overrides), f"--sample point {i + 1}")
        points.append(pt)
    params = {k: tuple(dict(p.overrides)[k] for p in points[1:]) for k in keys}
    return Design("sample", params, tuple(points))


# --------------------------------------------------------------------------- planning and running


@dataclass(frozen=True)
class StudyRun:
    """One study of the design: a point at a seed, in its own study folder."""

    point: int
    seed: int
    folder: Path
    jobs: tuple[Any, ...]


def folder_name(point: int, seed: int) -> str:
    """``p03-s1``: point 3 at study seed 1."""
    return f"p{point:02d}-s{seed}"


def _identity(base: Profile, design: Design, opts: SensitivityOptions) -> dict[str, Any]:
    """What must match for a rerun into the same folder to resume it."""
    return {"profile": profile_to_dict(base), "kind": design.kind, "points": [p.as_dict() for p in design.points],
            "users": opts.users, "seeds": list(opts.seeds), "vary_seeds": opts.vary_seeds}


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def plan(base: Profile, design: Design, opts: SensitivityOptions) -> list[StudyRun]:
    """Every study's jobs (``plan_study``), re-keyed and re-labelled so that both are unique over the design.

    A job's key is ``(session, point, framework)``, the session being participant ``u`` at seed
    ``s``; its label (the runner's task name) is prefixed with its study folder, ``p01-s0 u03 teleop``.
    With ``vary_seeds="first"`` only the baseline runs at every seed.
    """
    from pcle_cli.studies.study import StudyOptions, plan_study

    if opts.vary_seeds not in VARY_SEEDS:
        raise ConfigError(f"--vary-seeds {opts.vary_seeds!r}: give one of {', '.join(VARY_SEEDS)}")
    runs = []
    for s_idx, seed in enumerate(opts.seeds):
        for p_idx, pt in enumerate(design.points):
            if p_idx > 0 and s_idx > 0 and opts.vary_seeds == "first":
                continue
            prof = with_overrides(base, dict(pt.overrides))
            folder = Path(opts.out) / folder_name(p_idx, seed)
            jobs = plan_study(prof, StudyOptions(users=opts.users, seed=seed, jobs=opts.jobs, out=folder))
            rekeyed = tuple(dataclasses.replace(j, key=(s_idx * opts.users + j.key[0], p_idx, j.key[1]),
                                                label=f"{folder.name} {j.label}",
                                                info={**j.info, "point": p_idx, "seed": seed}) for j in jobs)
            runs.append(StudyRun(p_idx, seed, folder, rekeyed))
    return runs


def _done(job: Any) -> bool:
    """A job whose record and run directory are both complete (kept on resume)."""
    from pcle_cli.studies.study import read_record

    if not Path(job.record_path).is_file() or not is_complete(job.run_dir):
        return False
    try:
        read_record(Path(job.record_path))
    except PcleInputError:
        return False
    return True


def prepare_out(base: Profile, design: Design, opts: SensitivityOptions) -> bool:
    """Check ``--out`` before anything runs; True when it holds this design's earlier run (resume)."""
    out = Path(opts.out)
    if out.exists() and not out.is_dir():
        raise PcleInputError(f"--out {out}: is a file; give a folder (new, empty, or an earlier run of this command)")
    ident = _identity(base, design, opts)
    mpath = out / MANIFEST
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text(encoding="utf-8"))
        except ValueError:
            raise PcleInputError(f"{mpath}: not valid JSON; choose another --out") from None
        if old.get("identity_digest") != _digest(ident):
            raise PcleInputError(f"{out} holds a different sensitivity run (other parameters, seeds, users or "
                                 f"profile); choose another --out or use --reanalyse {out}")
        return True
    if out.exists() and any(out.iterdir()):
        raise PcleInputError(f"{out} is not empty and holds no {MANIFEST}; choose another --out")
    return False


def run_sensitivity(base: Profile, design: Design, opts: SensitivityOptions,
                    on_done: Callable[[dict[str, Any]], None] | None = None,
                    on_plan: Callable[[int, int], None] | None = None, *,
                    command: str = "pcle sensitivity", results_md: Path | None = None) -> dict[str, Any]:
    """Run every study of the design (resuming a folder of the same design), analyse, write the outputs.

    ``on_plan(trials to run, trials kept)`` is called once before the simulation starts.
    ``command`` (the command line, for the generated results section) is kept in the manifest;
    ``results_md``: a page whose generated block is replaced (:func:`write_results_block`).
    """
    if results_md is not None:
        write_results_block_check(results_md)
    from pcle_cli.studies.study import execute, write_manifest, StudyOptions

    if opts.users < 2:
        raise PcleInputError(f"--users must be >= 2 (the tests need two values per framework), got {opts.users}")
    if not opts.seeds:
        raise PcleInputError("--seeds: give at least one study seed")
    resume = prepare_out(base, design, opts)
    runs = plan(base, design, opts)
    out = Path(opts.out)
    ident = _identity(base, design, opts)
    manifest = {"kind": "pcle-sensitivity", "identity_digest": _digest(ident), **ident, "command": command,
                "parameters": {k: list(v) for k, v in design.parameters.items()},
                "studies": [{"point": r.point, "seed": r.seed, "folder": r.folder.name} for r in runs]}
    if not resume:
        write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=2, default=str) + "\n")
    todo, kept = [], 0
    for r in runs:
        for job in r.jobs:
            if resume and _done(job):
                kept += 1
                continue
            if Path(job.run_dir).exists():  # a trial killed after its directory was written but before its record
                shutil.rmtree(job.run_dir)
            todo.append(job)
    if on_plan is not None:
        on_plan(len(todo), kept)
    execute(todo, opts.jobs if opts.runner is None else opts.runner, on_done)
    for r in runs:
        write_manifest(r.folder, StudyOptions(users=opts.users, seed=r.seed, out=r.folder), base.name, r.jobs)
    return analyse_folder(out, results_md)


def reanalyse(out: Path, results_md: Path | None = None) -> dict[str, Any]:
    """The analysis and outputs again from a sensitivity folder, without simulating."""
    if results_md is not None:
        write_results_block_check(results_md)
    return analyse_folder(Path(out), results_md)


def write_results_block_check(path: Path) -> None:
    """Refuse a ``--results-md`` page without the generated block before anything runs."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PcleInputError(f"--results-md {path}: cannot read it ({exc.strerror}); give an existing Markdown page") from None
    i, j = text.find(BLOCK_BEGIN), text.find(BLOCK_END)
    if i < 0 or j < i:
        raise PcleInputError(f"--results-md {path}: no generated block; add the lines {BLOCK_BEGIN!r} and "
                             f"{BLOCK_END!r} where the results go")


def analyse_folder(out: Path, results_md: Path | None = None) -> dict[str, Any]:
    """Read every study of a sensitivity folder, analyse them and write the table, figures and result JSON.

    Also writes ``results.md`` (:func:`results_block`, from the full analysis of the baseline at the
    first seed) and, with ``results_md``, replaces that page's generated block with it.
    """
    from pcle_cli.studies.study import reanalyse as study_reanalyse
    from pcle_cli.studies.study import MANIFEST as STUDY_MANIFEST, agreement_of, load_json_manifest, read_manifest

    out = Path(out)
    manifest = load_json_manifest(out, MANIFEST, "give a folder written by 'pcle sensitivity --out DIR'")
    design = Design(manifest["kind"], {k: tuple(v) for k, v in manifest["parameters"].items()},
                    tuple(Point(p["label"], tuple(p["overrides"].items())) for p in manifest["points"]))
    base = build_profile(manifest["profile"])
    run_rows = []
    for st in manifest["studies"]:
        folder = out / st["folder"]
        _, records = read_manifest(folder, STUDY_MANIFEST, f"the study {st['folder']} did not finish; rerun the same "
                                   f"'pcle sensitivity' command to resume it",
                                   lambda rec, f=folder: f / f"u{rec['info']['user']:02d}" / rec["framework"])
        run_rows.append({"point": st["point"], "seed": st["seed"], "folder": str(folder), "rows": agreement_of(records)})
    result = summarise(base, design, manifest["users"], tuple(manifest["seeds"]), run_rows,
                       manifest.get("vary_seeds", "all"))
    result["out"] = str(out)
    result["table"] = str(write_text_atomic(out / TABLE, markdown_table(result)))
    result["figures"] = {m: str(p) for m, p in tornado_plots(result, out).items()}
    baseline = out / folder_name(0, int(manifest["seeds"][0]))
    block = results_block(result, study_reanalyse(baseline), manifest.get("command", "pcle sensitivity"))
    result["results_md"] = str(write_text_atomic(out / RESULTS_MD, block))
    if results_md is not None:
        result["results_md_page"] = str(write_results_block(results_md, block))
    write_text_atomic(out / RESULT, json.dumps(result, indent=2) + "\n")
    return result


# --------------------------------------------------------------------------- analysis


def pair_id(row: Mapping[str, Any]) -> str:
    """``"in_focus_pct: hybrid-teleop > cooperative"``."""
    return f"{row['metric']}: {row['pair']}"


def paper_direction_effect(row: Mapping[str, Any]) -> float | None:
    """The pair's mean paired difference (better - worse, metric unit), positive in the paper's direction."""
    from pcle_cli.studies.study import METRICS

    d = row["paired"]["diff"]
    if d is None:
        return None
    return float(d) if METRICS[row["metric"]][2] else -float(d)


def _one(verdicts: Sequence[str]) -> str:
    return verdicts[0] if len(set(verdicts)) == 1 else "mixed"


def coverage(base: Profile, design: Design) -> dict[str, Any]:
    """Which assumptions the design varied, which it did not, and the constants no profile key reaches."""
    from pcle_cli.profile.provenance import SOURCES

    variable = assumption_spans(base)
    varied = set(design.parameters)
    return {
        "parameters": {k: SOURCES[k].kind if k in SOURCES else "not in the provenance table" for k in design.parameters},
        "assumptions_varied": sorted(k for k in variable if k in varied),
        "assumptions_not_varied": sorted(k for k in variable if k not in varied),
        "constants_not_variable": sorted(k for k, s in SOURCES.items() if s.kind == "assumption" and k.startswith("pcle_cli.")),
    }


def summarise(base: Profile, design: Design, users: int, seeds: tuple[int, ...],
              run_rows: Sequence[Mapping[str, Any]], vary_seeds: str = "all") -> dict[str, Any]:
    """Per pair: the baseline verdict at each seed, the verdicts over the design, robust, seed-stable, what flips it."""
    from pcle_cli.studies.stats import VERDICTS, count_verdicts

    labels = [p.label for p in design.points]
    base_rows = {r["seed"]: r["rows"] for r in run_rows if r["point"] == 0}
    n_pairs = len(run_rows[0]["rows"]) if run_rows else 0
    pairs = []
    for j in range(n_pairs):
        ref = run_rows[0]["rows"][j]
        out: dict[str, Any] = {"id": pair_id(ref), "metric": ref["metric"], "pair": ref["pair"], "counted": ref["counted"],
                               "not_counted_because": ref["not_counted_because"]}
        for name, field in (("paired", "verdict"), ("tukey", "verdict_tukey")):
            every = [r["rows"][j][field] for r in run_rows]
            baseline = {str(s): base_rows[s][j][field] for s in seeds if s in base_rows}
            changes = [{"point": labels[r["point"]], "seed": r["seed"], "verdict": r["rows"][j][field],
                        "baseline": base_rows[r["seed"]][j][field]}
                       for r in run_rows if r["point"] != 0 and r["rows"][j][field] != base_rows[r["seed"]][j][field]]
            out[name] = {"baseline": baseline, "seed_counts": count_verdicts(list(baseline.values())),
                         "counts": count_verdicts(every), "robust": len(set(every)) == 1,
                         "seed_stable": len(set(baseline.values())) == 1, "verdict": _one(every), "changes": changes}
        out["effect"] = {"unit": _unit(ref["metric"]),
                         "baseline": {str(s): paper_direction_effect(base_rows[s][j]) for s in seeds if s in base_rows},
                         "runs": [{"point": r["point"], "seed": r["seed"], "value": paper_direction_effect(r["rows"][j]),
                                   "verdict": r["rows"][j]["verdict"]} for r in run_rows]}
        pairs.append(out)
    counted = [p for p in pairs if p["counted"]]
    robust = [p for p in counted if p["paired"]["robust"]]
    cov = coverage(base, design)
    return {
        "kind": "pcle-sensitivity",
        "design": {"kind": design.kind, "users": users, "seeds": list(seeds), "vary_seeds": vary_seeds,
                   "parameters": {k: list(v) for k, v in design.parameters.items()},
                   "points": [p.as_dict() for p in design.points]},
        "studies": len(run_rows),
        "pairs": pairs,
        "summary": {
            "pairs": len(pairs), "counted": len(counted),
            "robust": len(robust),
            "robust_by_verdict": {v: sum(1 for p in robust if p["paired"]["verdict"] == v) for v in VERDICTS},
            "findings": [p["id"] for p in robust if p["paired"]["verdict"] != "not significant"],
            "seed_dependent": [p["id"] for p in counted if not p["paired"]["seed_stable"]],
            "baseline_counts": {str(s): count_verdicts([r["verdict"] for r in base_rows[s] if r["counted"]])
                                for s in seeds if s in base_rows},
            "tukey_robust": sum(1 for p in counted if p["tukey"]["robust"]),
            # robust is only claimed over what was varied: True when every variable assumption was
            "covers_all_assumptions": not cov["assumptions_not_varied"],
        },
        "coverage": cov,
    }


def _unit(metric: str) -> str:
    from pcle_cli.studies.study import METRICS

    return METRICS[metric][1]


# --------------------------------------------------------------------------- outputs


def _fmt_value(v: Any) -> str:
    if v is None:
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def paper_way(metric: str, value: float | None, ci: Sequence[float | None]) -> tuple[float | None, tuple[Any, Any]]:
    """An effect ``better - worse`` and its interval turned so that > 0 is the paper's direction."""
    from pcle_cli.studies.study import METRICS

    if METRICS[metric][2]:
        return value, (ci[0], ci[1])
    neg = lambda v: None if v is None else -v  # noqa: E731
    return neg(value), (neg(ci[1]), neg(ci[0]))


def raw_order(row: Mapping[str, Any]) -> str:
    """``same``, ``reversed`` or ``tie`` (equal or undefined means): our raw means against the paper's order."""
    better, worse = row["pair"].split(" > ")
    a, b = row["ours"][better], row["ours"][worse]
    if a is None or b is None or a == b:
        return "tie"
    return "same" if row["same_raw_order"] else "reversed"


def _short_pair(p: Mapping[str, Any]) -> str:
    from pcle_cli.studies.study import METRICS, SHORT

    better, worse = p["pair"].split(" > ")
    return f"{METRICS[p['metric']][0]}: {SHORT[better]} better than {SHORT[worse]}"


def _counts_text(c: Mapping[str, int]) -> str:
    return f"{c['agrees']} / {c['not significant']} / {c['reversed']}"


def markdown_table(result: Mapping[str, Any]) -> str:
    """The verdict-movement table as Markdown (``sensitivity_table.md``)."""
    d, s = result["design"], result["summary"]
    seeds = d["seeds"]
    lines = [
        f"# Sensitivity: {result['studies']} studies of {d['users']} participants ({d['kind']} design, "
        f"{len(d['points'])} points, seeds {', '.join(map(str, seeds))}"
        + (", other points at the first seed only" if d.get("vary_seeds") == "first" else "") + ")",
        "",
        "Verdicts at alpha 0.05 of the paired analysis (Wilcoxon signed-rank, Holm). *robust*: the same verdict in "
        "every study of the design; *seed-stable*: the baseline's verdict is the same at every seed. Counts are "
        "agrees / not significant / reversed.",
        "",
        f"Counted pairs: {s['counted']} of {s['pairs']}; robust: {s['robust']} "
        f"({', '.join(f'{n} {v}' for v, n in s['robust_by_verdict'].items())}); changed by the seed alone: "
        f"{len(s['seed_dependent'])}.",
        "",
        "| pair | counted | baseline (seed " + ", ".join(map(str, seeds)) + ") | over the seeds | over the design "
        "| robust | seed-stable | what changes it |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for p in result["pairs"]:
        pv = p["paired"]
        moved = sorted({ch["point"] for ch in pv["changes"]})
        lines.append(f"| {p['id']} | {'yes' if p['counted'] else 'no: ' + str(p['not_counted_because'])} | "
                     f"{', '.join(pv['baseline'].values())} | {_counts_text(pv['seed_counts'])} | "
                     f"{_counts_text(pv['counts'])} | "
                     f"{'yes' if pv['robust'] else 'no'} | {'yes' if pv['seed_stable'] else 'no'} | "
                     f"{'; '.join(moved) if moved else ('the seed' if not pv['seed_stable'] else '-')} |")
    cov = result["coverage"]
    lines += ["", f"Parameters varied: {', '.join(f'`{k}` ({v})' for k, v in cov['parameters'].items()) or 'none'}.",
              f"Assumptions not varied: {len(cov['assumptions_not_varied'])} profile fields"
              + (f" ({', '.join(f'`{k}`' for k in cov['assumptions_not_varied'])})" if cov["assumptions_not_varied"] else "")
              + f"; {len(cov['constants_not_variable'])} model constants are not profile keys and cannot be varied."]
    return "\n".join(lines) + "\n"


#: Markers of the generated block of a results page (``--results-md``): everything between them is replaced.
BLOCK_BEGIN = "<!-- BEGIN pcle sensitivity results (generated: do not edit by hand) -->"
BLOCK_END = "<!-- END pcle sensitivity results -->"


def results_block(result: Mapping[str, Any], study: Mapping[str, Any], command: str) -> str:
    """The generated results section: settings, verdict counts, the per-pair table, findings, seed spread.

    ``study`` is the full study analysis (:func:`pcle_cli.studies.study.reanalyse`) of the baseline at
    the first seed, ``command`` the command line that made ``result``.
    """
    d, s = result["design"], result["summary"]
    c = study["agreement_counts"]
    p, t = c["paired"], c["tukey"]
    first = str(d["seeds"][0])
    by_id = {pp["id"]: pp for pp in result["pairs"]}
    lines = [
        BLOCK_BEGIN,
        "",
        f"Made by `{command}`: {d['users']} participants per study, study seeds {', '.join(map(str, d['seeds']))}, "
        f"{d['kind']} design over {len(d['parameters'])} parameter(s), {result['studies']} studies. The baseline "
        f"study at seed {first} is `{study['out']}` (`pcle study --reanalyse {study['out']}` prints its full tables).",
        "",
        f"**Verdicts at seed {first}** over the {c['counted']} counted pairs of the paper's {c['pairs']} "
        f"Tukey-significant ones (alpha {c['alpha']}): paired analysis (Wilcoxon signed-rank, Holm): "
        f"**{p['agrees']} agree, {p['not significant']} not significant, {p['reversed']} reversed**; the paper's "
        f"Tukey HSD on the same data: {t['agrees']} / {t['not significant']} / {t['reversed']}. Same direction "
        f"(significant or not): {c['same_direction']}. Not counted: "
        + ("; ".join(f"{r['metric']} {r['pair']} ({r['verdict']})" for r in c["not_counted"]) or "none")
        + (f", because their {c['not_counted'][0]['because']}" if c["not_counted"] else "") + ".",
        "",
        f"| pair | ours / paper | verdict (p Holm) | d_z, > 0 the paper's way [95 % CI] | Tukey (p) | raw order | over seeds "
        f"{', '.join(map(str, d['seeds']))} | robust |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in study["paper_agreement"]:
        better, worse = r["pair"].split(" > ")
        pd = r["paired"]
        pp = by_id.get(f"{r['metric']}: {r['pair']}")
        dz, (lo, hi) = paper_way(r["metric"], pd["d_z"], pd["d_z_ci95"])
        lines.append(
            f"| {_short_pair(r)}{'' if r['counted'] else ' (not counted)'} | {_fmt_value(r['ours'][better])} vs "
            f"{_fmt_value(r['ours'][worse])} / {_fmt_value(r['paper'][better])} vs {_fmt_value(r['paper'][worse])} | "
            f"{r['verdict']} ({_fmt_value(pd['p_holm'])}) | {_fmt_value(dz)} [{_fmt_value(lo)}, "
            f"{_fmt_value(hi)}] | {r['verdict_tukey']} ({_fmt_value(r['tukey_p'])}) | "
            f"{raw_order(r)} | "
            f"{_counts_text(pp['paired']['seed_counts']) if pp else '-'} | "
            f"{('yes' if pp['paired']['robust'] else 'no') if pp else '-'} |")
    rv = s["robust_by_verdict"]
    lines += [
        "",
        "Over seeds: agrees / not significant / reversed of the baseline at each study seed. Robust: the same "
        "verdict in every study of the design"
        + ("" if s["covers_all_assumptions"] else f" (over the {len(result['coverage']['assumptions_varied'])} "
           f"assumption(s) varied; {len(result['coverage']['assumptions_not_varied'])} were not, so robustness to "
           "them is not shown)") + ".",
        "",
        f"**Findings** (counted, robust over the design and every seed, and significant): {len(s['findings'])} of "
        f"{s['counted']}; robust but not significant: {rv['not significant']}.",
        "",
    ]
    lines += [f"- {_short_pair(by_id[f])}: {by_id[f]['paired']['verdict']}" for f in s["findings"]] or ["- none"]
    lines += ["", f"Table of how every verdict moves: `{result['table']}`; tornado plots: "
              + ", ".join(f"`{f}`" for f in result.get("figures", {}).values()) + "."]
    lines += ["", f"Changed by the study seed alone: {len(s['seed_dependent'])} pair(s)"
              + (": " + "; ".join(_short_pair(by_id[i]) for i in s["seed_dependent"]) if s["seed_dependent"] else "")
              + ".", "", BLOCK_END]
    return "\n".join(lines) + "\n"


def write_results_block(path: Path, block: str) -> Path:
    """Replace the generated block of ``path`` (between :data:`BLOCK_BEGIN` and :data:`BLOCK_END`) with ``block``."""
    path = Path(path)
    write_results_block_check(path)
    text = path.read_text(encoding="utf-8")
    i, j = text.find(BLOCK_BEGIN), text.find(BLOCK_END)
    return write_text_atomic(path, text[:i] + block.rstrip("\n") + text[j + len(BLOCK_END):])


def _rows_for(result: Mapping[str, Any], pair: Mapping[str, Any]) -> list[tuple[str, list[tuple[Any, float, str]]]]:
    """Tornado rows of a pair: ``(parameter, [(value, mean effect over seeds, verdict or mixed)])``."""
    d = result["design"]
    points = d["points"]
    runs = pair["effect"]["runs"]

    def at(point_ids: set[int], seeds: set[int] | None = None) -> tuple[float, str] | None:
        sel = [r for r in runs if r["point"] in point_ids and r["value"] is not None
               and (seeds is None or r["seed"] in seeds)]
        if not sel:
            return None
        return float(np.mean([r["value"] for r in sel])), _one([r["verdict"] for r in sel])

    rows = []
    point_seeds = {r["seed"] for r in runs if r["point"] != 0} or None
    baseline = at({0}, point_seeds)  # compared at the seeds the other points ran at
    for key, values in d["parameters"].items():
        entries = []
        if d["kind"] == "sample":
            sampled = sorted((dict(points[i]["overrides"])[key], i) for i in range(1, len(points)))
            half = len(sampled) // 2
            for label, part in (("low half", sampled[:half]), ("high half", sampled[half:])):
                got = at({i for _, i in part}) if part else None
                if got is not None:
                    entries.append((label, *got))
        else:
            for v in values:
                ids = {i for i, p in enumerate(points) if key in p["overrides"] and p["overrides"][key] == v
                       and (d["kind"] == "grid" or len(p["overrides"]) == 1)}
                if not ids and baseline is not None:  # the value is the baseline's
                    entries.append((v, *baseline))
                    continue
                got = at(ids)
                if got is not None:
                    entries.append((v, *got))
        if entries and baseline is not None and not any(e[0] == "baseline" for e in entries):
            entries.append(("baseline", *baseline))  # the bar spans the baseline too: one value is a half-bar
        if entries:
            rows.append((key, entries))
    if len(d["seeds"]) > 1:
        seed_entries = [(f"seed {s}", v, next(r["verdict"] for r in runs if r["point"] == 0 and r["seed"] == int(s)))
                        for s, v in pair["effect"]["baseline"].items() if v is not None]
        if seed_entries:
            rows.append(("study seed", seed_entries))
    return sorted(rows, key=lambda kv: max(e[1] for e in kv[1]) - min(e[1] for e in kv[1]))


def tornado_plots(result: Mapping[str, Any], out: Path) -> dict[str, Path]:
    """One tornado figure per metric (a panel per paper pair): the effect's range over each parameter."""
    from matplotlib.lines import Line2D

    plt = pyplot()

    from pcle_cli.studies.study import METRICS, SHORT

    by_metric: dict[str, list[Mapping[str, Any]]] = {}
    for p in result["pairs"]:
        by_metric.setdefault(p["metric"], []).append(p)
    paths = {}
    for metric, pairs in by_metric.items():
        label, unit, _ = METRICS[metric]
        fig, axes = plt.subplots(len(pairs), 1, figsize=(8, 1.2 + 1.6 * len(pairs)), squeeze=False)
        for ax, pair in zip(axes[:, 0], pairs, strict=True):
            rows = _rows_for(result, pair)
            base_vals = [v for v in pair["effect"]["baseline"].values() if v is not None]
            for y, (key, entries) in enumerate(rows):
                vals = [e[1] for e in entries]
                ax.plot([min(vals), max(vals)], [y, y], color="tab:blue", lw=6, alpha=0.35, solid_capstyle="butt")
                for value, eff, verdict in entries:
                    if value == "baseline":  # the baseline at the seeds of this row's points: a black tick
                        ax.plot(eff, y, "|", color="black", ms=14, mew=1.5)
                        continue
                    ax.plot(eff, y, "o", color=COLOURS[verdict], ms=6)
                    ax.annotate(_fmt_value(value), (eff, y), textcoords="offset points", xytext=(0, 6), fontsize=6,
                                ha="center")
            ax.set_yticks(range(len(rows)), [k for k, _ in rows], fontsize=7)
            if base_vals:  # the baseline's mean over the seeds (each row's black tick: at that row's seeds)
                ax.axvline(float(np.mean(base_vals)), color="black", lw=0.6, alpha=0.5)
            ax.axvline(0.0, color="black", lw=0.8, ls=":")
            better, worse = pair["pair"].split(" > ")
            tag = "" if pair["counted"] else " (not counted: calibrated)"
            ax.set_title(f"{SHORT[better]} better than {SHORT[worse]}: {pair['paired']['verdict']}"
                         f"{' (robust)' if pair['paired']['robust'] else ''}{tag}", fontsize=8)
            ax.set_ylim(-0.8, max(len(rows), 1) - 0.2)
            ax.tick_params(axis="x", labelsize=7)
        axes[-1, 0].set_xlabel(f"mean paired difference in the paper's direction [{unit or '1'}] (> 0: as the paper)",
                               fontsize=8)
        handles = [Line2D([], [], marker="o", ls="", color=c, label=v) for v, c in COLOURS.items()]
        fig.legend(handles=handles, loc="upper right", fontsize=7, ncol=4)
        fig.suptitle(f"sensitivity of the {label} pairs", fontsize=10, x=0.02, ha="left")
        fig.tight_layout(rect=(0, 0, 1, 0.97))
        paths[metric] = save_figure(fig, out / f"tornado_{metric}.png", tight=False)
    return paths
