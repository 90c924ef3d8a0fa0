"""Comparing strategies as the paper does (Tables I and II).

Each strategy has E values of t_f. Shapiro-Wilk tests both samples for normality; if both are
normal a two-sided t-test compares them, otherwise Mann-Whitney U. The significance level is
alpha / m (Bonferroni over m comparisons). A significant difference is 'better' when the
strategy's mean t_f is below the baseline's, else 'worse'; otherwise 'similar'.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import stats


@dataclasses.dataclass(frozen=True)
class Comparison:
    test: str  # "t-test" or "mann-whitney"
    p_value: float
    threshold: float  # alpha / m
    decision: str  # "better", "similar" or "worse" than the baseline
    mean: float
    baseline_mean: float
    normal: bool

    def summary(self) -> str:
        return (f"{self.decision} ({self.test}, p = {self.p_value:.3g} vs {self.threshold:.3g}; "
                f"mean {self.mean:.1f} vs {self.baseline_mean:.1f})")


def compare(sample, baseline, alpha: float = 0.05, comparisons: int = 1,
            normality_alpha: float = 0.05) -> Comparison:
    a = np.asarray(sample, float)
    b = np.asarray(baseline, float)
    if a.size < 3 or b.size < 3:
        raise ValueError(f"expected at least 3 values per sample, got {a.size} and {b.size}")
    if comparisons < 1:
        raise ValueError(f"expected at least one comparison, got {comparisons}")
    threshold = alpha / comparisons
    normal = bool(stats.shapiro(a).pvalue > normality_alpha and stats.shapiro(b).pvalue > normality_alpha)
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        p = 1.0 if a[0] == b[0] else 0.0
        test = "t-test"
    elif normal:
        p = float(stats.ttest_ind(a, b).pvalue)
        test = "t-test"
    else:
        p = float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
        test = "mann-whitney"
    if p < threshold:
        decision = "better" if a.mean() < b.mean() else "worse"
    else:
        decision = "similar"
    return Comparison(test, p, threshold, decision, float(a.mean()), float(b.mean()), normal)


def classify(samples: dict, baseline, alpha: float = 0.05) -> dict:
    """Compare every sample with the baseline, Bonferroni-corrected over all of them."""
    m = len(samples)
    return {name: compare(s, baseline, alpha, m) for name, s in samples.items()}


def percentages(comparisons: dict) -> dict[str, float]:
    n = len(comparisons) or 1
    return {d: 100.0 * sum(c.decision == d for c in comparisons.values()) / n
            for d in ("worse", "similar", "better")}
