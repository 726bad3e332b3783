"""Statistics pipeline against hand-computed one-way ANOVA and Tukey HSD (textbook formulas)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import fdtrc
from scipy.stats import studentized_range

from pcle_cli.errors import PcleInputError
from pcle_cli.studies.stats import analyse, analyse_metric, describe, one_way_anova, tukey

#: Fixed data: four groups of unequal size (Tukey-Kramer case).
GROUPS = {
    "a": [24.0, 27.5, 22.1, 25.8, 26.3],
    "b": [30.2, 28.8, 31.5, 29.9],
    "c": [23.0, 21.4, 24.7, 22.9, 20.8, 23.3],
    "d": [27.1, 26.0, 28.4, 25.2, 27.7],
}


def _textbook_anova(groups: dict[str, list[float]]) -> tuple[float, float, float, int]:
    data = [np.asarray(v) for v in groups.values()]
    allv = np.concatenate(data)
    k, n = len(data), allv.size
    grand = allv.mean()
    ssb = sum(d.size * (d.mean() - grand) ** 2 for d in data)
    ssw = sum(((d - d.mean()) ** 2).sum() for d in data)
    msb, msw = ssb / (k - 1), ssw / (n - k)
    f = msb / msw
    return f, float(fdtrc(k - 1, n - k, f)), msw, n - k


def test_anova_matches_textbook_formula() -> None:
    f, p = one_way_anova(GROUPS)
    f_ref, p_ref, _, _ = _textbook_anova(GROUPS)
    assert f == pytest.approx(f_ref, rel=1e-10)
    assert p == pytest.approx(p_ref, rel=1e-8)
    assert p < 1e-4  # b is clearly apart


def test_anova_by_hand_small_case() -> None:
    # groups {1,2,3}, {4,5,6}: grand mean 3.5, SSB = 3*(2.5^2... ) = 13.5, SSW = 4, F = 13.5/(4/4) = 13.5
    f, p = one_way_anova({"x": [1, 2, 3], "y": [4, 5, 6]})
    assert f == pytest.approx(13.5)
    assert p == pytest.approx(fdtrc(1, 4, 13.5))


def test_tukey_matches_tukey_kramer_formula() -> None:
    _, _, msw, df = _textbook_anova(GROUPS)
    names = list(GROUPS)
    res = tukey(GROUPS)
    assert [(r.a, r.b) for r in res] == [(names[i], names[j]) for i in range(4) for j in range(i + 1, 4)]
    for r in res:
        xa, xb = np.asarray(GROUPS[r.a]), np.asarray(GROUPS[r.b])
        diff = xa.mean() - xb.mean()
        se = math.sqrt(msw / 2.0 * (1.0 / xa.size + 1.0 / xb.size))
        p_ref = float(studentized_range.sf(abs(diff) / se, 4, df))
        q_crit = float(studentized_range.ppf(0.95, 4, df))
        assert r.diff == pytest.approx(diff, rel=1e-12)
        assert r.p == pytest.approx(p_ref, rel=1e-3, abs=1e-6)
        assert r.ci_low == pytest.approx(diff - q_crit * se, rel=1e-3)
        assert r.ci_high == pytest.approx(diff + q_crit * se, rel=1e-3)
    by = {(r.a, r.b): r for r in res}
    assert by[("b", "c")].p < 1e-4 and by[("a", "d")].p > 0.05


def test_tukey_without_intervals_has_the_same_differences_and_p_values() -> None:
    full, bare = tukey(GROUPS), tukey(GROUPS, intervals=False)
    assert [(r.a, r.b, r.diff, r.p) for r in bare] == [(r.a, r.b, r.diff, r.p) for r in full]
    assert all(math.isnan(r.ci_low) and math.isnan(r.ci_high) for r in bare)
    assert all(math.isfinite(r.ci_low) and math.isfinite(r.ci_high) for r in full)
    assert [(r.a, r.b, r.diff, r.p) for r in analyse_metric("m", GROUPS, intervals=False).tukey] == \
        [(r.a, r.b, r.diff, r.p) for r in bare]


def test_tukey_pairs_are_scipys_tukey_hsd_bit_for_bit() -> None:
    """The fast path's differences and p-values (above the diagonal) are SciPy's own."""
    from scipy import stats as sps

    from pcle_cli.studies.stats import _tukey_pairs

    rng = np.random.default_rng(11)
    for k, sizes in [(2, (5, 5)), (3, (14, 14, 14)), (4, (14, 13, 14, 12)), (4, (6, 9, 7, 8)), (5, (4, 4, 4, 4, 4))]:
        data = [rng.normal(rng.uniform(-1, 1), rng.uniform(0.2, 2.0), n) for n in sizes]
        data[0][:2] = data[0][0]  # a tie
        res = sps.tukey_hsd(*data)
        diff, p = _tukey_pairs(data)
        upper = np.triu_indices(k, 1)
        assert np.array_equal(diff, res.statistic)
        assert np.array_equal(p[upper], res.pvalue[upper]), (k, sizes)


def test_holm_leaves_the_garbage_collector_as_it_found_it() -> None:
    import gc

    from pcle_cli.studies.stats import holm

    p = [0.01, 0.04, float("nan"), 0.03]
    assert gc.get_freeze_count() == 0
    out = holm(p)
    assert out[:2] + out[3:] == pytest.approx([0.03, 0.06, 0.06]) and math.isnan(out[2])
    assert gc.get_freeze_count() == 0  # frozen for statsmodels' gc.collect() only
    keep = [object() for _ in range(10)]
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        holm(p)
        assert gc.get_freeze_count() == frozen  # a caller's freeze is not undone
    finally:
        gc.unfreeze()
    del keep


def test_pair_lookup_flips_sign() -> None:
    st = analyse_metric("m", GROUPS)
    ab, ba = st.pair("a", "b"), st.pair("b", "a")
    assert ab is not None and ba is not None
    assert ba.diff == pytest.approx(-ab.diff) and ba.p == ab.p
    assert ba.ci_low == pytest.approx(-ab.ci_high)
    assert st.mean_of("b") == pytest.approx(np.mean(GROUPS["b"]))


def test_non_finite_values_are_dropped_and_degenerate_cases_are_nan() -> None:
    mean, sd, n = describe([1.0, float("nan"), 3.0])
    assert (mean, n) == (2.0, 2) and sd == pytest.approx(math.sqrt(2.0))
    assert math.isnan(describe([5.0])[1])
    f, p = one_way_anova({"x": [1.0], "y": [2.0]})  # no within-group degrees of freedom
    assert math.isnan(f) and math.isnan(p)
    assert tukey({"x": [1.0], "y": [2.0]}) == ()
    with_nan = analyse({"m": {"x": [1, 2, float("nan")], "y": [4, 5, 6]}})["m"]
    assert with_nan.n == (2, 3)


def test_empty_metric_is_refused() -> None:
    with pytest.raises(PcleInputError):
        analyse_metric("m", {})


def test_a_group_with_one_value_is_left_out_of_tukey() -> None:
    """A study that lost trials to failed jobs may leave a framework with one value: no crash, no pair for it."""
    groups = {"a": [1.0, 2.0, 3.0], "b": [5.0, 6.0, 7.5], "c": [4.0]}
    pairs = tukey(groups)
    assert [(r.a, r.b) for r in pairs] == [("a", "b")]
    assert pairs == tukey({"a": groups["a"], "b": groups["b"]})
    assert math.isfinite(analyse_metric("m", groups).anova_p)


# --------------------------------------------------------------------------- paired analysis and verdicts

from pcle_cli.studies.stats import (VERDICTS, bootstrap_ci, count_verdicts, holm, paired, paired_metric,  # noqa: E402
                                    verdict, wilcoxon_p)

#: Four conditions measured on the same eight subjects (a subject effect much larger than the conditions').
SUBJECT = np.array([10.0, 14.0, 7.0, 21.0, 12.0, 17.0, 9.0, 15.0])
PAIRED = {
    "a": list(SUBJECT + np.array([0.9, 1.1, 1.0, 1.3, 0.8, 1.2, 0.7, 1.05])),
    "b": list(SUBJECT + np.array([0.1, -0.1, 0.05, 0.2, -0.15, 0.0, 0.12, -0.05])),
    "c": list(SUBJECT + np.array([0.4, 0.6, 0.3, 0.5, 0.7, 0.2, 0.45, 0.55])),
    "d": list(SUBJECT + np.array([0.0, 0.3, -0.2, 0.1, 0.25, -0.3, 0.05, 0.15])),
}


def _holm_by_hand(p: list[float]) -> list[float]:
    """Holm's step-down adjustment: p_(i) -> max_{j <= i} min(1, (m - j + 1) p_(j))."""
    m = len(p)
    order = sorted(range(m), key=lambda i: p[i])
    out, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def test_verdict_reads_significance_and_direction() -> None:
    assert verdict(0.01, 2.0, True) == "agrees" and verdict(0.01, -2.0, False) == "agrees"
    assert verdict(0.01, -2.0, True) == "reversed" and verdict(0.01, 2.0, False) == "reversed"
    assert verdict(0.05, 2.0, True) == "not significant"  # alpha is strict
    assert verdict(float("nan"), 2.0, True) == verdict(None, 2.0, True) == "not significant"
    assert verdict(0.001, 0.0, True) == "not significant"
    assert count_verdicts(["agrees", "reversed", "agrees"]) == {"agrees": 2, "not significant": 0, "reversed": 1}
    assert tuple(count_verdicts([])) == VERDICTS


def test_paired_analysis_matches_scipy_and_holm_by_hand() -> None:
    from scipy import stats

    st = paired_metric("m", PAIRED)
    assert st.n_complete == 8
    ref = stats.friedmanchisquare(*[PAIRED[g] for g in "abcd"])
    assert st.friedman_chi2 == pytest.approx(ref.statistic) and st.friedman_p == pytest.approx(ref.pvalue)
    raw = []
    for r in st.pairs:
        d = np.asarray(PAIRED[r.a]) - np.asarray(PAIRED[r.b])
        assert r.p == pytest.approx(stats.wilcoxon(d).pvalue)
        assert r.diff == pytest.approx(d.mean()) and r.d_z == pytest.approx(d.mean() / d.std(ddof=1))
        assert r.diff_ci[0] < r.diff < r.diff_ci[1] and r.d_z_ci[0] < r.d_z < r.d_z_ci[1]
        raw.append(r.p)
    assert [r.p_holm for r in st.pairs] == pytest.approx(_holm_by_hand(raw))
    ab = st.pair("a", "b")
    assert ab is not None and ab.p_holm < 0.05 and ab.diff > 0  # a always above b: significant when paired
    ba = st.pair("b", "a")
    assert ba is not None and ba.diff == pytest.approx(-ab.diff) and ba.diff_ci == pytest.approx((-ab.diff_ci[1], -ab.diff_ci[0]))
    # the same data as independent groups: the subject spread hides the difference (Tukey p large)
    assert analyse_metric("m", PAIRED).pair("a", "b").p > 0.5


def test_paired_analysis_is_deterministic_and_handles_missing_values() -> None:
    first, second = paired({"m": PAIRED}), paired({"m": PAIRED})
    assert first["m"] == second["m"]
    gappy = {g: list(v) for g, v in PAIRED.items()}
    gappy["c"][2] = float("nan")
    st = paired_metric("m", gappy)
    assert st.n_complete == 7  # Friedman over complete participants
    assert st.pair("a", "b").n == 8 and st.pair("a", "c").n == 7  # Wilcoxon pairwise complete
    with pytest.raises(PcleInputError):
        paired_metric("m", {"a": [1.0, 2.0], "b": [1.0]})


def test_degenerate_paired_cases_are_nan_not_errors() -> None:
    assert wilcoxon_p(np.array([1.0])) != wilcoxon_p(np.array([1.0]))  # NaN
    assert wilcoxon_p(np.zeros(5)) == 1.0
    lo, hi = bootstrap_ci(np.array([1.0, 2.0]), "mean", (0,))
    assert math.isnan(lo) and math.isnan(hi)
    lo, hi = bootstrap_ci(np.full(6, 3.0), "d_z", (0,))
    assert math.isnan(lo) and math.isnan(hi)
    assert holm([0.01, float("nan"), 0.04]) == pytest.approx([0.02, float("nan"), 0.04], nan_ok=True)
    st = paired_metric("m", {"a": [1.0, 2.0], "b": [1.0, 2.0], "c": [1.0, 2.0]})
    assert math.isnan(st.friedman_p) and st.pair("a", "b").p == 1.0


def test_bootstrap_interval_of_the_mean_is_about_the_normal_one() -> None:
    d = np.random.default_rng(3).normal(1.0, 2.0, 400)
    lo, hi = bootstrap_ci(d, "mean", (1,))
    half = 1.96 * d.std(ddof=1) / math.sqrt(d.size)
    assert lo == pytest.approx(d.mean() - half, abs=0.05) and hi == pytest.approx(d.mean() + half, abs=0.05)
