"""Statistics of the user study: the paper's analysis and a paired one, as tidy records.

**The paper's analysis** (§V): each metric is tested with a single-factor (one-way) ANOVA
across the four frameworks, followed by Tukey's honestly significant difference test
(:func:`scipy.stats.f_oneway`, :func:`scipy.stats.tukey_hsd`). It treats the four groups
as independent samples.

**The paired analysis.** In the simulated study every participant does all four
frameworks on one phantom, one patient motion and one set of noise streams, so the
observations are repeated measures. :func:`paired_metric` runs the Friedman test over the
participants with complete data (:func:`scipy.stats.friedmanchisquare`), a Wilcoxon
signed-rank test for every pair of frameworks (:func:`scipy.stats.wilcoxon`, pairwise
complete participants) with Holm's correction over the metric's pairs
(:func:`statsmodels.stats.multitest.multipletests`), and effect sizes with bootstrap 95 %
confidence intervals (:func:`scipy.stats.bootstrap`, BCa, seeded): the mean paired
difference in the metric's unit and Cohen's d_z (mean over SD of the paired differences).

:func:`verdict` turns a p-value and a difference into one of :data:`VERDICTS`.

This module only cleans the input (non-finite values dropped), guards the degenerate cases
(too few values, zero variance: NaN, never an exception) and returns plain records; the
tests themselves are the libraries'.
"""

from __future__ import annotations

import gc
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from pcle_cli.errors import PcleInputError


@dataclass(frozen=True)
class PairResult:
    """One Tukey HSD comparison: ``diff = mean(a) - mean(b)`` with its adjusted p-value."""

    a: str
    b: str
    diff: float
    p: float
    ci_low: float
    ci_high: float

    def as_dict(self) -> dict[str, float | str]:
        """The JSON record (``a``, ``b``, ``diff``, ``p``, ``ci_low``, ``ci_high``)."""
        return asdict(self)


@dataclass(frozen=True)
class MetricStats:
    """Descriptive statistics, ANOVA and Tukey HSD of one metric over the groups."""

    metric: str
    groups: tuple[str, ...]
    n: tuple[int, ...]
    means: tuple[float, ...]
    sds: tuple[float, ...]
    anova_f: float
    anova_p: float
    tukey: tuple[PairResult, ...]

    def mean_of(self, group: str) -> float:
        """Mean of ``group``."""
        return self.means[self.groups.index(group)]

    def pair(self, a: str, b: str) -> PairResult | None:
        """The Tukey result of ``a`` against ``b`` (sign of ``diff`` as ``a - b``), if computed."""
        for r in self.tukey:
            if (r.a, r.b) == (a, b):
                return r
            if (r.a, r.b) == (b, a):
                return PairResult(a, b, -r.diff, r.p, -r.ci_high, -r.ci_low)
        return None


def _clean(values: Sequence[float]) -> np.ndarray:
    arr = np.asarray(values, dtype=float).ravel()
    return arr[np.isfinite(arr)]


def describe(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, sample SD (ddof 1) and count of the finite values (NaN when too few)."""
    arr = _clean(values)
    mean = float(arr.mean()) if arr.size else math.nan
    sd = float(arr.std(ddof=1)) if arr.size >= 2 else math.nan
    return mean, sd, int(arr.size)


def one_way_anova(groups: Mapping[str, Sequence[float]]) -> tuple[float, float]:
    """F statistic and p-value of a single-factor ANOVA (NaN when it is undefined)."""
    from scipy import stats

    data = [_clean(v) for v in groups.values()]
    data = [d for d in data if d.size]
    if len(data) < 2 or sum(d.size for d in data) - len(data) < 1:
        return math.nan, math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.f_oneway(*data)
    return float(res.statistic), float(res.pvalue)


def tukey(groups: Mapping[str, Sequence[float]], confidence: float = 0.95,
          intervals: bool = True) -> tuple[PairResult, ...]:
    """Tukey HSD for every pair ``(a, b)`` with ``a`` before ``b`` in the mapping's order.

    Groups with fewer than two finite values are left out (SciPy's test needs two per group;
    a study that lost trials to failed jobs can leave a framework with one). Without
    ``intervals`` the simultaneous confidence intervals are NaN and the differences and
    p-values are the same: the interval needs the studentized range's quantile, a root search
    over its numerically integrated CDF (about 0.27 s a metric on the 2-core machine, a third
    of a 14-user study's analysis), and the study reports no interval (issue 15).
    """
    from scipy import stats

    names = [k for k, v in groups.items() if _clean(v).size >= 2]
    data = [_clean(groups[k]) for k in names]
    if len(data) < 2 or sum(d.size for d in data) - len(data) < 1:
        return ()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if intervals:
            res = stats.tukey_hsd(*data)
            ci = res.confidence_interval(confidence_level=confidence)
            diff, p, low, high = res.statistic, res.pvalue, ci.low, ci.high
        else:
            diff, p = _tukey_pairs(data)
            low = high = np.full(diff.shape, math.nan)
    out = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            out.append(PairResult(names[i], names[j], float(diff[i, j]), float(p[i, j]),
                                  float(low[i, j]), float(high[i, j])))
    return tuple(out)


def _tukey_pairs(data: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.stats.tukey_hsd(*data)``'s mean differences and p-values, the latter above the diagonal only.

    The same arithmetic as SciPy's (equal variances: the pooled mean square, Tukey-Kramer
    standard errors for unequal sizes), and the same studentized-range survival function, whose
    value at each point is its own numerical integration; SciPy evaluates it at every entry of
    the k x k matrix, of which the k (k - 1) / 2 above the diagonal are the distinct ones (the
    diagonal is 1 without an integration). The same bits as SciPy's (tests/test_stats.py);
    about half the time of a 14-user study's Tukey tests (issue 15, eighteenth round).
    """
    from scipy import stats

    k = len(data)
    means = np.asarray([np.mean(a) for a in data])
    sizes = np.asarray([a.size for a in data])
    nobs = np.sum(sizes)
    variances = np.asarray([np.var(a, ddof=1) for a in data])
    mse = np.sum(variances * (sizes - 1)) / (nobs - k)
    normalize = 2 / sizes[0] if np.unique(sizes).size == 1 else 1 / sizes + 1 / sizes[None].T
    stand_err = np.sqrt(normalize * mse / 2)
    diff = means[None].T - means
    t_stat = np.abs(diff) / stand_err
    upper = np.triu_indices(k, 1)
    p = np.full((k, k), math.nan)
    p[upper] = stats.studentized_range.sf(t_stat[upper], k, nobs - k)
    return diff, p


def analyse_metric(metric: str, groups: Mapping[str, Sequence[float]], intervals: bool = True) -> MetricStats:
    """Describe, ANOVA and Tukey HSD of one metric; ``groups`` maps group name -> values.

    ``intervals``: compute Tukey's confidence intervals (:func:`tukey`; NaN without).
    """
    if not groups:
        raise PcleInputError(f"metric {metric!r}: no groups to compare")
    desc = [describe(v) for v in groups.values()]
    f, p = one_way_anova(groups)
    return MetricStats(metric, tuple(groups), tuple(d[2] for d in desc), tuple(d[0] for d in desc),
                       tuple(d[1] for d in desc), f, p, tukey(groups, intervals=intervals))


def analyse(table: Mapping[str, Mapping[str, Sequence[float]]], intervals: bool = True) -> dict[str, MetricStats]:
    """:func:`analyse_metric` for every metric of ``{metric: {group: values}}``."""
    return {m: analyse_metric(m, g, intervals) for m, g in table.items()}


# --------------------------------------------------------------------------- verdicts

#: Significance level of every verdict (the paper's "w.s.s.", §V-C).
ALPHA = 0.05
Verdict = Literal["agrees", "not significant", "reversed"]
#: The three verdicts on a claim "A is better than B", in report order.
VERDICTS: tuple[Verdict, ...] = ("agrees", "not significant", "reversed")


def verdict(p: float | None, diff: float | None, higher_is_better: bool, alpha: float = ALPHA) -> Verdict:
    """The verdict on the claim "A is better than B" from ``diff = A - B`` and its p-value.

    ``agrees``: ``p < alpha`` and the difference points the claim's way (``diff > 0`` when
    higher is better, ``< 0`` when lower is); ``reversed``: ``p < alpha`` the other way;
    ``not significant`` otherwise, an undefined p-value or a zero difference included.
    """
    if p is None or diff is None or not (math.isfinite(p) and math.isfinite(diff)) or p >= alpha or diff == 0:
        return "not significant"
    return "agrees" if (diff > 0) == higher_is_better else "reversed"


def count_verdicts(verdicts: Sequence[str]) -> dict[str, int]:
    """``{verdict: count}`` over :data:`VERDICTS` (zeros included, in report order)."""
    return {v: sum(1 for x in verdicts if x == v) for v in VERDICTS}


# --------------------------------------------------------------------------- paired analysis

#: Bootstrap resamples of every effect-size interval.
BOOTSTRAP_RESAMPLES = 9999
#: Seed of the bootstrap (``default_rng([BOOTSTRAP_SEED, pair index])``): the analysis of the
#: same data gives the same intervals, in a study and in its re-analysis.
BOOTSTRAP_SEED = 0xB007


@dataclass(frozen=True)
class PairedPair:
    """The paired comparison of ``a`` against ``b`` over the participants who have both.

    ``diff`` is the mean of ``a - b`` (the metric's unit), ``d_z`` that mean over the sample
    SD of the differences; ``*_ci`` are their bootstrap 95 % intervals (BCa); ``p`` is the
    two-sided Wilcoxon signed-rank p-value, ``p_holm`` the same after Holm's correction over
    the metric's pairs.
    """

    a: str
    b: str
    n: int
    diff: float
    diff_ci: tuple[float, float]
    d_z: float
    d_z_ci: tuple[float, float]
    p: float
    p_holm: float

    def flipped(self) -> PairedPair:
        """The same comparison read as ``b`` against ``a``."""
        return PairedPair(self.b, self.a, self.n, -self.diff, (-self.diff_ci[1], -self.diff_ci[0]), -self.d_z,
                          (-self.d_z_ci[1], -self.d_z_ci[0]), self.p, self.p_holm)


@dataclass(frozen=True)
class PairedStats:
    """Friedman test and paired post hoc comparisons of one metric over the groups."""

    metric: str
    groups: tuple[str, ...]
    n_complete: int
    friedman_chi2: float
    friedman_p: float
    pairs: tuple[PairedPair, ...]

    def pair(self, a: str, b: str) -> PairedPair | None:
        """The comparison of ``a`` against ``b`` (signs as ``a - b``), if computed."""
        for r in self.pairs:
            if (r.a, r.b) == (a, b):
                return r
            if (r.a, r.b) == (b, a):
                return r.flipped()
        return None


def _mean_axis(d: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(d, axis=axis)


def _d_z_axis(d: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.mean(d, axis=axis) / np.std(d, axis=axis, ddof=1)


def bootstrap_ci(d: np.ndarray, statistic: str, seed: Sequence[int], confidence: float = 0.95) -> tuple[float, float]:
    """Bootstrap (BCa) interval of the ``"mean"`` or ``"d_z"`` of paired differences ``d``.

    NaN bounds when the interval is undefined (fewer than three differences, or all equal).
    """
    from scipy import stats

    d = _clean(d)
    if d.size < 3 or np.all(d == d[0]):
        return math.nan, math.nan
    fn = {"mean": _mean_axis, "d_z": _d_z_axis}[statistic]
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        res = stats.bootstrap((d,), fn, n_resamples=BOOTSTRAP_RESAMPLES, confidence_level=confidence,
                              method="BCa", vectorized=True, rng=np.random.default_rng(list(seed)))
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else (math.nan, math.nan)


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences ``d`` (NaN for fewer than two).

    All differences zero: no evidence of a difference, p = 1.
    """
    from scipy import stats

    d = _clean(d)
    if d.size < 2:
        return math.nan
    if np.all(d == 0):
        return 1.0
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return float(stats.wilcoxon(d).pvalue)


def holm(pvalues: Sequence[float], alpha: float = ALPHA) -> list[float]:
    """Holm-adjusted p-values (NaN entries stay NaN and do not count as tests)."""
    from statsmodels.stats.multitest import multipletests

    p = np.asarray(pvalues, float)
    out = np.full(p.shape, math.nan)
    ok = np.isfinite(p)
    if ok.any():
        # statsmodels' Holm branch ends in gc.collect(): a full collection of the caller's heap
        # (about 0.09 s a call in a study's client, eight calls a study). Objects alive before
        # the call are frozen out of it; what the call makes is still collected.
        mine = gc.get_freeze_count() == 0  # a caller's own freeze is left as it was
        if mine:
            gc.freeze()
        try:
            out[ok] = multipletests(p[ok], alpha=alpha, method="holm")[1]
        finally:
            if mine:
                gc.unfreeze()
    return [float(v) for v in out]


def friedman(blocks: np.ndarray) -> tuple[float, float]:
    """Friedman chi-square and p over the rows (participants) without a missing value (NaN when undefined)."""
    from scipy import stats

    arr = np.asarray(blocks, float)
    rows = arr[np.all(np.isfinite(arr), axis=1)]
    if arr.shape[1] < 3 or rows.shape[0] < 2 or np.all(rows == rows[:, :1]):
        return math.nan, math.nan
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        res = stats.friedmanchisquare(*rows.T)
    return float(res.statistic), float(res.pvalue)


def paired_metric(metric: str, groups: Mapping[str, Sequence[float]], seed: int = 0,
                  bootstrap: bool = True) -> PairedStats:
    """Friedman, Wilcoxon + Holm and bootstrap effect sizes of one metric.

    ``groups`` maps group name -> values aligned by participant (the same index is the same
    participant in every group; NaN where a value is missing). ``seed`` is mixed into the
    bootstrap seed (a metric's index, so that metrics draw different resamples). Without
    ``bootstrap`` the intervals are NaN (the tests and point estimates are the same).
    """
    if not groups:
        raise PcleInputError(f"metric {metric!r}: no groups to compare")
    names = list(groups)
    lengths = {len(v) for v in groups.values()}
    if len(lengths) != 1:
        raise PcleInputError(f"metric {metric!r}: paired values must be aligned by participant, got lengths {sorted(lengths)}")
    blocks = np.column_stack([np.asarray(groups[g], float) for g in names])
    chi2, p_f = friedman(blocks)
    raw: list[tuple[str, str, np.ndarray]] = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            d = blocks[:, i] - blocks[:, j]
            raw.append((names[i], names[j], d[np.isfinite(d)]))
    p_raw = [wilcoxon_p(d) for _, _, d in raw]
    p_adj = holm(p_raw)
    pairs = []
    for k, ((a, b, d), p, ph) in enumerate(zip(raw, p_raw, p_adj, strict=True)):
        mean = float(d.mean()) if d.size else math.nan
        sd = float(d.std(ddof=1)) if d.size >= 2 else math.nan
        d_z = mean / sd if sd > 0 else math.nan
        nan2 = (math.nan, math.nan)
        pairs.append(PairedPair(a, b, int(d.size), mean,
                                bootstrap_ci(d, "mean", (BOOTSTRAP_SEED, seed, k, 0)) if bootstrap else nan2, d_z,
                                bootstrap_ci(d, "d_z", (BOOTSTRAP_SEED, seed, k, 1)) if bootstrap else nan2, p, ph))
    return PairedStats(metric, tuple(names), int(np.all(np.isfinite(blocks), axis=1).sum()), chi2, p_f, tuple(pairs))


def paired(table: Mapping[str, Mapping[str, Sequence[float]]], bootstrap: bool = True) -> dict[str, PairedStats]:
    """:func:`paired_metric` for every metric of ``{metric: {group: values aligned by participant}}``."""
    return {m: paired_metric(m, g, seed=k, bootstrap=bootstrap) for k, (m, g) in enumerate(table.items())}
