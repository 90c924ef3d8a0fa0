"""Comparing strategies as the paper does (Tables I and II), with intervals and correlations.

Each strategy has E values of t_f, one per evaluation. Shapiro-Wilk tests both samples for
normality; if both are normal a two-sided t-test compares them, otherwise Mann-Whitney U. The
significance level is alpha / m, Bonferroni over the m strategies of one family: the paper's
family is one network size (Table I: the networks of one N, Table II: the runs of one N).

Every strategy counts. A value that is not finite (a failed fit, or no robot found the target)
stands for "slower than any finite t_f": it is ranked last, so a strategy with such values goes to
Mann-Whitney U, and a strategy with no finite value at all is "worse" without a test. Both are
flagged, never dropped.

Intervals are bootstrap 95% intervals (scipy.stats.bootstrap, BCa, a fixed random state so a report
is reproducible). Correlations are Pearson on log t_f and Spearman on the ranks, with p and n.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import stats

#: resamples of every bootstrap interval, and the random state they start from
BOOTSTRAP_RESAMPLES = 4000
BOOTSTRAP_SEED = 12345


@dataclasses.dataclass(frozen=True)
class Comparison:
    test: str  # "t-test", "mann-whitney" or "none: no finite t_f"
    p_value: float
    threshold: float  # alpha / m
    decision: str  # "better", "similar" or "worse" than the baseline
    mean: float  # over the finite values
    baseline_mean: float
    normal: bool
    median: float = math.nan  # over all values, non-finite ones ranked last
    not_finite: int = 0  # values without a finite t_f
    n: int = 0

    @property
    def flagged(self) -> bool:
        return self.not_finite > 0

    def summary(self) -> str:
        flag = f"; {self.not_finite} of {self.n} without a finite t_f" if self.not_finite else ""
        return (f"{self.decision} ({self.test}, p = {self.p_value:.3g} vs {self.threshold:.3g}; "
                f"mean {self.mean:.1f} vs {self.baseline_mean:.1f}{flag})")


def _as_times(values) -> np.ndarray:
    """Values as floats with every non-finite one (None, nan, inf) made +inf."""
    v = np.array([math.inf if x is None else x for x in np.ravel(values)], float)
    v[~np.isfinite(v)] = math.inf
    return v


def _finite_mean(v: np.ndarray) -> float:
    f = v[np.isfinite(v)]
    return float(f.mean()) if f.size else math.inf


def compare(sample, baseline, alpha: float = 0.05, comparisons: int = 1,
            normality_alpha: float = 0.05) -> Comparison:
    a = _as_times(sample)
    b = _as_times(baseline)
    if a.size < 3 or b.size < 3:
        raise ValueError(f"expected at least 3 values per sample, got {a.size} and {b.size}")
    if comparisons < 1:
        raise ValueError(f"expected at least one comparison, got {comparisons}")
    threshold = alpha / comparisons
    bad = int((~np.isfinite(a)).sum())
    common = dict(mean=_finite_mean(a), baseline_mean=_finite_mean(b),
                  median=float(np.median(a)), not_finite=bad, n=int(a.size))
    if bad == a.size:
        return Comparison("none: no finite t_f", 0.0, threshold, "worse", normal=False, **common)
    finite = bool(np.isfinite(a).all() and np.isfinite(b).all())
    normal = finite and bool(stats.shapiro(a).pvalue > normality_alpha
                             and stats.shapiro(b).pvalue > normality_alpha)
    if finite and np.ptp(a) == 0 and np.ptp(b) == 0:
        p, test, larger = (1.0 if a[0] == b[0] else 0.0), "t-test", a[0] > b[0]
    elif normal:
        p, test, larger = float(stats.ttest_ind(a, b).pvalue), "t-test", a.mean() > b.mean()
    else:
        # ranks: +inf is tied last, which is what "never found it" means
        r = stats.mannwhitneyu(a, b, alternative="two-sided")
        p, test = float(r.pvalue), "mann-whitney"
        larger = r.statistic > a.size * b.size / 2
    decision = ("worse" if larger else "better") if p < threshold else "similar"
    return Comparison(test, p, threshold, decision, normal=normal, **common)


def classify(samples: dict, baseline, alpha: float = 0.05, family=None) -> dict:
    """Compare every sample with the baseline, Bonferroni-corrected within its family.

    family(name) gives a sample's family (e.g. its network size); None puts all in one."""
    groups: dict = {}
    for name in samples:
        groups.setdefault(None if family is None else family(name), []).append(name)
    size = {name: len(members) for members in groups.values() for name in members}
    return {name: compare(s, baseline, alpha, size[name]) for name, s in samples.items()}


def percentages(comparisons: dict) -> dict[str, float]:
    n = len(comparisons) or 1
    return {d: 100.0 * sum(c.decision == d for c in comparisons.values()) / n
            for d in ("worse", "similar", "better")}


def percentage_ci(count: int, n: int) -> tuple[float, float]:
    """The exact (Clopper-Pearson) 95% interval of a percentage count / n, in percent."""
    if n <= 0:
        return math.nan, math.nan
    ci = stats.binomtest(int(count), int(n)).proportion_ci(0.95, method="exact")
    return 100.0 * ci.low, 100.0 * ci.high


# ---- intervals ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Interval:
    value: float
    low: float
    high: float
    n: int

    def text(self, digits: int = 0) -> str:
        if not math.isfinite(self.value):
            return "no finite value"
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            return f"{self.value:.{digits}f} (n = {self.n}, no interval)"
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def bootstrap_ci(values, statistic=np.mean, shift: float = 0.0) -> Interval:
    """statistic(values) - shift with its bootstrap 95% interval over the finite values.

    BCa, falling back to the percentile interval where BCa is undefined (tiny or tied samples);
    no interval for fewer than 2 values."""
    v = _as_times(values)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Interval(math.nan, math.nan, math.nan, 0)
    value = float(statistic(v)) - shift
    if v.size < 2 or np.ptp(v) == 0:
        return Interval(value, value if v.size > 1 else math.nan,
                        value if v.size > 1 else math.nan, int(v.size))
    import warnings

    low = high = math.nan
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap((v,), statistic, n_resamples=BOOTSTRAP_RESAMPLES,
                                  confidence_level=0.95, method=method,
                                  random_state=np.random.default_rng(BOOTSTRAP_SEED))
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(low) and math.isfinite(high):
            break
    return Interval(value, low - shift, high - shift, int(v.size))


# ---- correlations -------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Correlation:
    pearson_r: float  # on log t_f
    pearson_p: float
    spearman_rho: float
    spearman_p: float
    n: int
    slope: float  # of log10 t_f against x (the line drawn in a log-y plot)
    intercept: float

    def text(self) -> str:
        return (f"Pearson r = {self.pearson_r:.2f} (p = {self.pearson_p:.2g}) on log t_f, "
                f"Spearman ρ = {self.spearman_rho:.2f} (p = {self.spearman_p:.2g}), n = {self.n}")


def correlate(x, t_f) -> Correlation | None:
    """Pearson of x with log10 t_f, Spearman of x with t_f, over the pairs with a finite t_f; None
    below 3 pairs or for a constant x."""
    x = np.asarray(x, float)
    t = _as_times(t_f)
    ok = np.isfinite(t) & np.isfinite(x) & (t > 0)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(t[ok]) == 0:
        return None
    lx, ly = x[ok], np.log10(t[ok])
    p = stats.pearsonr(lx, ly)
    s = stats.spearmanr(lx, t[ok])
    lr = stats.linregress(lx, ly)
    return Correlation(float(p.statistic), float(p.pvalue), float(s.statistic), float(s.pvalue),
                       int(ok.sum()), float(lr.slope), float(lr.intercept))
