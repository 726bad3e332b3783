"""pcle sensitivity: designs, verdict movement over parameters and seeds, outputs, and a tiny run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pcle_cli.errors import ConfigError, PcleInputError
from pcle_cli.profile import Profile
from pcle_cli.studies.paper_values import STUDY_TUKEY_PAIRS
from pcle_cli.studies.sensitivity import (BLOCK_BEGIN, BLOCK_END, Design, Point, assumption_spans, make_design,
                                          markdown_table, parse_seeds, parse_vary, plan, population_ranges,
                                          SensitivityOptions, summarise, tornado_plots, write_results_block)

#: The study test's cheap settings (tests/test_study.py).
TINY = ["--side-mm", "0.2", "--duration", "1.2", "--start-clearance-um", "800",
        "--set", "imaging.texture_px_um=2", "--set", "imaging.frame_px=256"]


# --------------------------------------------------------------------------- designs


def test_vary_and_seeds_are_parsed_and_bad_ones_refused() -> None:
    assert parse_vary(["operator.weber_fraction=0.01,0.03", "imaging.fov_um=500"]) == {
        "operator.weber_fraction": (0.01, 0.03), "imaging.fov_um": (500,)}
    assert parse_seeds("0, 2,5") == (0, 2, 5)
    for bad in (["operator.weber_fraction"], ["x=1,,2"], ["a=1", "a=2"], ["seed=1,2"], ["a=1,1"]):
        with pytest.raises(ConfigError):
            parse_vary(bad)
    for bad in ("0,x", "-1", "1,1"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_designs_are_validated_before_anything_runs() -> None:
    base = Profile()
    oat = make_design(base, {"operator.poor_jnd_n": (3.0, 6.0), "operator.patience_s": (1.5,)})
    assert oat.kind == "oat" and [p.label for p in oat.points][0] == "baseline" and len(oat.points) == 4
    grid = make_design(base, {"operator.poor_jnd_n": (3.0, 6.0), "operator.patience_s": (1.5, 6.0)}, full_grid=True)
    assert grid.kind == "grid" and len(grid.points) == 5
    # a value equal to the baseline is run once (as the baseline)
    same = make_design(base, {"operator.poor_jnd_n": (base.operator.poor_jnd_n, 6.0)})
    assert len(same.points) == 2
    for bad in ({"operator.nope": (1,)}, {"operator": (1,)}, {"operator.poor_jnd_n": (-5.0,)}):
        with pytest.raises(ConfigError):
            make_design(base, bad)
    with pytest.raises(ConfigError):
        make_design(base, {"operator.poor_jnd_n": (3.0,)}, sample_n=3)  # a range needs two values
    sample = make_design(base, sample_n=4, sample_seed=1)
    assert sample.kind == "sample" and len(sample.points) == 5
    assert sample == make_design(base, sample_n=4, sample_seed=1)  # seeded
    ranges = population_ranges(base)
    for key, values in sample.parameters.items():
        lo, hi = ranges[key]
        assert all(lo <= v <= hi for v in values), key
    assert make_design(base).kind == "seeds" and len(make_design(base).points) == 1


def test_assumption_spans_cover_the_named_unsourced_values_and_skip_non_assumptions() -> None:
    spans = assumption_spans(Profile())
    for key in ("operator.poor_jnd_n", "operator.patience_s", "operator.patience_fraction", "operator.dark_ratio",
                "operator.bright_ratio"):
        lo, hi = spans[key]
        assert lo < hi, key
    assert "operator.speed_mm_s" not in spans  # paper-calibration
    assert "operator.tremor_um" not in spans  # literature
    assert "task.duration_s" not in spans  # an assumption that is not a property of the world
    assert set(assumption_spans(Profile(), ["imaging"])) == {k for k in spans if k.startswith("imaging.")}
    with pytest.raises(ConfigError):
        assumption_spans(Profile(), ["nope"])


def test_plan_gives_unique_keys_and_labels_and_first_seed_only_on_request(tmp_path: Path) -> None:
    design = make_design(Profile(), {"operator.poor_jnd_n": (6.0,)})
    runs = plan(Profile(), design, SensitivityOptions(users=2, seeds=(0, 1), out=tmp_path))
    assert [(r.point, r.seed) for r in runs] == [(0, 0), (1, 0), (0, 1), (1, 1)]
    jobs = [j for r in runs for j in r.jobs]
    assert len({j.key for j in jobs}) == len({j.label for j in jobs}) == len(jobs) == 32
    assert jobs[0].label.startswith("p00-s0 u00 ")
    first = plan(Profile(), design, SensitivityOptions(users=2, seeds=(0, 1), out=tmp_path, vary_seeds="first"))
    assert [(r.point, r.seed) for r in first] == [(0, 0), (1, 0), (0, 1)]
    with pytest.raises(ConfigError):
        plan(Profile(), design, SensitivityOptions(users=2, out=tmp_path, vary_seeds="some"))


# --------------------------------------------------------------------------- analysis of verdicts


def _rows(verdicts: dict[int, str], effect: float = 1.0) -> list[dict]:
    """Agreement rows of the 22 pairs: pair ``j`` gets ``verdicts.get(j, "not significant")``."""
    out = []
    for j, pp in enumerate(STUDY_TUKEY_PAIRS):
        counted = pp.metric != "task_time_s"
        out.append({"metric": pp.metric, "pair": f"{pp.better} > {pp.worse}", "counted": counted,
                    "not_counted_because": None if counted else "level set by paper-calibration of x",
                    "verdict": verdicts.get(j, "not significant"), "verdict_tukey": "not significant",
                    "paired": {"diff": effect}})
    return out


def test_robust_seed_stable_and_findings() -> None:
    base = Profile()
    design = Design("oat", {"operator.poor_jnd_n": (3.0, 6.0)},
                    (Point("baseline"), Point("operator.poor_jnd_n=3.0", (("operator.poor_jnd_n", 3.0),)),
                     Point("operator.poor_jnd_n=6.0", (("operator.poor_jnd_n", 6.0),))))
    # pair 0: agrees everywhere (a finding); pair 1: flips at poor_jnd_n=6; pair 8: flips with the seed;
    # pair 20: reversed everywhere (a finding against the paper)
    run_rows = []
    for seed in (0, 1):
        for point in range(3):
            v = {0: "agrees", 20: "reversed", 1: "reversed" if point == 2 else "agrees",
                 8: "agrees" if seed == 0 else "not significant"}
            run_rows.append({"point": point, "seed": seed, "rows": _rows(v, effect=1.0 + point)})
    res = summarise(base, design, 14, (0, 1), run_rows)
    pairs = res["pairs"]
    assert pairs[0]["paired"]["robust"] and pairs[0]["paired"]["seed_stable"] and pairs[0]["paired"]["verdict"] == "agrees"
    assert not pairs[1]["paired"]["robust"] and pairs[1]["paired"]["seed_stable"]
    assert {c["point"] for c in pairs[1]["paired"]["changes"]} == {"operator.poor_jnd_n=6.0"}
    assert pairs[1]["paired"]["counts"] == {"agrees": 4, "not significant": 0, "reversed": 2}
    assert not pairs[8]["paired"]["seed_stable"] and not pairs[8]["paired"]["robust"]
    assert pairs[8]["paired"]["seed_counts"] == {"agrees": 1, "not significant": 1, "reversed": 0}
    s = res["summary"]
    assert s["counted"] == 19 and s["pairs"] == 22
    assert set(s["findings"]) == {pairs[0]["id"], pairs[20]["id"]}
    assert s["seed_dependent"] == [pairs[8]["id"]]
    assert s["baseline_counts"]["1"] == {"agrees": 2, "not significant": 16, "reversed": 1}
    assert s["robust"] == 17 and s["robust_by_verdict"]["not significant"] == 15
    assert not s["covers_all_assumptions"]
    assert "operator.poor_jnd_n" in res["coverage"]["assumptions_varied"]
    assert "operator.patience_s" in res["coverage"]["assumptions_not_varied"]
    # the calibrated task-time pairs are reported but never findings
    tt = [p for p in pairs if p["metric"] == "task_time_s"]
    assert len(tt) == 3 and not any(p["counted"] for p in tt)
    md = markdown_table(res)
    assert "operator.poor_jnd_n=6.0" in md and "| no | no | the seed |" in md
    assert "no: level set by paper-calibration" in md


def test_first_seed_only_design_and_tornado_plots(tmp_path: Path) -> None:
    base = Profile()
    design = Design("oat", {"operator.poor_jnd_n": (6.0,)},
                    (Point("baseline"), Point("operator.poor_jnd_n=6.0", (("operator.poor_jnd_n", 6.0),))))
    run_rows = [{"point": 0, "seed": 0, "rows": _rows({0: "agrees"}, 2.0)},
                {"point": 1, "seed": 0, "rows": _rows({0: "not significant"}, 0.5)},
                {"point": 0, "seed": 1, "rows": _rows({0: "agrees"}, 3.0)}]
    res = summarise(base, design, 14, (0, 1), run_rows, "first")
    assert res["design"]["vary_seeds"] == "first"
    p0 = res["pairs"][0]["paired"]
    assert p0["seed_stable"] and not p0["robust"] and p0["counts"]["agrees"] == 2
    figs = tornado_plots(res, tmp_path)
    assert set(figs) == {pp.metric for pp in STUDY_TUKEY_PAIRS}
    assert all(p.stat().st_size > 10_000 for p in figs.values())


def test_results_block_replaces_only_the_marked_part(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    page.write_text(f"# Results\n\nhand-written limits\n\n{BLOCK_BEGIN}\nold numbers\n{BLOCK_END}\n\nafter\n")
    write_results_block(page, f"{BLOCK_BEGIN}\nnew numbers\n{BLOCK_END}\n")
    text = page.read_text()
    assert "new numbers" in text and "old numbers" not in text
    assert text.startswith("# Results\n\nhand-written limits") and text.endswith("\n\nafter\n")
    bare = tmp_path / "bare.md"
    bare.write_text("no block\n")
    with pytest.raises(PcleInputError, match="no generated block"):
        write_results_block(bare, "x")


# --------------------------------------------------------------------------- end to end


def test_tiny_sensitivity_end_to_end_resume_and_reanalysis(cli, tmp_path: Path) -> None:
    out = tmp_path / "sens"
    page = tmp_path / "page.md"
    page.write_text(f"limits first\n{BLOCK_BEGIN}\n{BLOCK_END}\n")
    args = ["sensitivity", "--users", "2", "--seeds", "3", "--vary", "operator.poor_jnd_n=6.0", "--jobs", "1",
            "--out", str(out), *TINY, "--duration", "0.8"]
    res = cli(*args, "--json", "--results-md", str(page))
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["studies"] == 2 and len(data["pairs"]) == len(STUDY_TUKEY_PAIRS)
    assert {"robust", "seed_stable", "seed_counts", "counts", "changes", "baseline"} <= set(data["pairs"][0]["paired"])
    assert all(set(p["paired"]["baseline"]) == {"3"} for p in data["pairs"])
    for folder in ("p00-s3", "p01-s3"):  # each point is an ordinary study folder
        assert (out / folder / "study.json").is_file()
        assert len(list((out / folder).glob("u*/*.trial.json"))) == 8
    prof = json.loads((out / "p01-s3" / "u00" / "teleop.trial.json").read_text())
    assert prof["info"]["point"] == 1 and prof["label"].startswith("p01-s3 ")
    md = (out / "sensitivity_table.md").read_text()
    assert "operator.poor_jnd_n" in md and md.count("\n| ") == 2 + len(STUDY_TUKEY_PAIRS)
    assert all(Path(p).stat().st_size > 10_000 for p in data["figures"].values())
    text = page.read_text()
    assert text.startswith("limits first\n") and "Verdicts at seed 3" in text and "Findings" in text
    assert "--vary operator.poor_jnd_n=6.0" in text and (out / "results.md").read_text().strip() in text
    # the same command again: every trial is kept, nothing is simulated, the same result
    again = cli(*args, "--json")
    assert again.exit_code == 0, again.output
    strip = lambda d: {k: v for k, v in d.items() if k not in ("results_md_page",)}  # noqa: E731
    assert json.dumps(strip(json.loads(again.stdout)), sort_keys=True) == json.dumps(strip(data), sort_keys=True)
    human = cli("sensitivity", "--reanalyse", str(out))
    assert human.exit_code == 0 and "robust:" in human.stdout
    # a different design into the same folder is refused, in one line, before anything runs
    other = cli("sensitivity", "--users", "2", "--seeds", "4", "--out", str(out), *TINY)
    assert other.exit_code == 2 and "different sensitivity run" in other.output
    # ...and replaced with --force: the old studies are gone, the new design's are there
    forced = cli("sensitivity", "--users", "2", "--seeds", "4", "--jobs", "1", "--out", str(out), *TINY,
                 "--duration", "0.8", "--force", "--json")
    assert forced.exit_code == 0, forced.output
    assert json.loads(forced.stdout)["studies"] == 1
    assert sorted(p.name for p in out.glob("p*-s*")) == ["p00-s4"]
    assert not list(tmp_path.glob(".old-*"))  # the moved-aside old folder is deleted after success


def test_bad_input_is_one_line_before_any_work(cli, tmp_path: Path) -> None:
    for args, needle in (
        (["--vary", "operator.nope=1"], "unknown key"),
        (["--vary", "operator.poor_jnd_n"], "expected KEY=V1,V2"),
        (["--seeds", "0,x"], "not an integer"),
        (["--vary-seeds", "some"], "--vary-seeds"),
        (["--assumptions", "nope"], "not a section"),
        (["--results-md", str(tmp_path / "missing.md")], "--results-md"),
    ):
        res = cli("sensitivity", "--users", "2", "--out", str(tmp_path / "x"), *args)
        assert res.exit_code == 2, (args, res.output)
        assert needle in res.output and "Traceback" not in res.output, (args, res.output)
        assert not (tmp_path / "x" / "p00-s0").exists(), args
    (tmp_path / "file.png").write_bytes(b"x")
    res = cli("sensitivity", "--users", "2", "--out", str(tmp_path / "file.png"))
    assert res.exit_code == 2 and "is a file" in res.output and (tmp_path / "file.png").read_bytes() == b"x"
    res = cli("sensitivity", "--reanalyse", str(tmp_path / "nothing"))
    assert res.exit_code == 2 and "no sensitivity.json" in res.output


def test_the_documented_command_is_valid_and_its_page_has_the_block() -> None:
    """docs/results.md's regenerating command parses into a valid design, and the page has the generated block."""
    import shlex

    from pcle_cli.studies.sensitivity import write_results_block_check

    doc = Path(__file__).resolve().parents[1] / "docs" / "results.md"
    text = doc.read_text(encoding="utf-8")
    block = text.split("**One command regenerates the block below**", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    args = shlex.split(block.replace("\\\n", " "))
    assert args[:2] == ["pcle", "sensitivity"] and "--results-md" in args
    vary = [args[i + 1] for i, a in enumerate(args) if a == "--vary"]
    design = make_design(Profile(), parse_vary(vary))
    assert len(design.points) == 1 + sum(len(v) for v in design.parameters.values())
    assert parse_seeds(args[args.index("--seeds") + 1]) == (0, 1, 2)
    for key in design.parameters:  # only assumptions, each over its span
        assert key in assumption_spans(Profile()), key
    write_results_block_check(doc.parent.parent / args[args.index("--results-md") + 1])
