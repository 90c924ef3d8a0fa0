"""Strategy comparison against scipy on constructed samples, and the results store."""
import multiprocessing as mp

import numpy as np
import pytest
from scipy import stats as st

from kilobot_sim.studies.stats import classify, compare, percentages
from kilobot_sim.studies.store import ResultsStore


def test_normal_samples_with_a_known_shift():
    rng = np.random.default_rng(0)
    base = rng.normal(1000, 30, 20)
    better = rng.normal(900, 30, 20)
    worse = rng.normal(1100, 30, 20)
    c = compare(better, base)
    assert c.test == "t-test" and c.decision == "better"
    assert c.p_value == pytest.approx(st.ttest_ind(better, base).pvalue)
    assert compare(worse, base).decision == "worse"


def test_equal_samples_are_similar():
    rng = np.random.default_rng(1)
    base = rng.normal(1000, 30, 20)
    assert compare(base.copy(), base).decision == "similar"
    assert compare(rng.normal(1000, 30, 20), base).decision == "similar"


def test_non_normal_samples_use_mann_whitney():
    rng = np.random.default_rng(2)
    base = rng.exponential(1000, 20)
    other = rng.exponential(1000, 20) + 3000
    c = compare(other, base)
    assert c.test == "mann-whitney" and not c.normal
    assert c.p_value == pytest.approx(st.mannwhitneyu(other, base, alternative="two-sided").pvalue)


def test_bonferroni_turns_a_borderline_difference_similar():
    rng = np.random.default_rng(3)
    base = rng.normal(1000, 30, 20)
    # the same values shifted by 25: t = 25 / (sd * sqrt(2/20)), p between 0.05/100 and 0.05
    shifted = base[::-1] + 25
    single = compare(shifted, base, comparisons=1)
    many = compare(shifted, base, comparisons=100)
    assert single.p_value == many.p_value
    assert 0.05 / 100 < single.p_value < 0.05
    assert single.decision == "worse" and many.decision == "similar"
    assert many.threshold == pytest.approx(0.0005)
    table = classify({"a": shifted, "b": base - 100}, base)
    assert table["a"].threshold == 0.025
    assert percentages(table) == {"worse": 50.0, "similar": 0.0, "better": 50.0}


def _writer(path, start):
    from kilobot_sim.studies.strategy import Strategy

    store = ResultsStore(path)
    for i in range(start, start + 50):
        store.put(f"u{i}", "s", Strategy.rbn(20, i), i, 1, {"t_f": float(i)}, {}, {}, "v")
    store.close()


def test_store_takes_concurrent_writers(tmp_path):
    path = tmp_path / "r.sqlite"
    ResultsStore(path).close()
    procs = [mp.get_context("spawn").Process(target=_writer, args=(path, k * 50)) for k in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    store = ResultsStore(path)
    assert len(store.done_keys("s")) == 150
    assert sorted(u["t_f"] for u in store.units("s")) == [float(i) for i in range(150)]
    assert store.claim("config", {"a": 1}) and store.claim("config", {"a": 1})
    assert not store.claim("config", {"a": 2})


def test_bonferroni_is_per_network_size():
    """Two sizes, 2 and 4 networks: the thresholds are 0.05/2 and 0.05/4, not 0.05/6, and each
    p is scipy's."""
    rng = np.random.default_rng(4)
    base = rng.normal(1000, 30, 20)
    samples = {f"rbn(N=20,m={m})": rng.normal(1000 + 20 * m, 30, 20) for m in range(2)}
    samples |= {f"rbn(N=30,m={m})": rng.normal(1010 + 10 * m, 30, 20) for m in range(4)}
    table = classify(samples, base, family=lambda s: s.split(",")[0])
    for name, c in table.items():
        m = 2 if "N=20" in name else 4
        assert c.threshold == pytest.approx(0.05 / m)
        assert c.test == "t-test"
        assert c.p_value == pytest.approx(st.ttest_ind(samples[name], base).pvalue)
        assert c.decision == ("similar" if c.p_value >= 0.05 / m else
                              "worse" if samples[name].mean() > base.mean() else "better")
    # a p between 0.05/4 and 0.05/2 is significant at N = 20 only: constructed, then checked
    shifted = base[::-1] + 27
    p = st.ttest_ind(shifted, base).pvalue
    assert 0.05 / 4 < p < 0.05 / 2
    two = classify({"rbn(N=20,m=0)": shifted, "rbn(N=20,m=1)": base}, base,
                   family=lambda s: s.split(",")[0])
    four = classify({f"rbn(N=30,m={m})": shifted for m in range(4)}, base,
                    family=lambda s: s.split(",")[0])
    assert two["rbn(N=20,m=0)"].decision == "worse"
    assert {c.decision for c in four.values()} == {"similar"}


def test_a_network_without_a_finite_t_f_counts_as_worse_and_is_flagged():
    rng = np.random.default_rng(5)
    base = rng.normal(1000, 30, 20)
    never = [np.inf] * 10 + [None] * 5 + [np.nan] * 5  # no finds, or every fit failed
    some = np.concatenate([rng.normal(1000, 30, 15), [np.inf] * 5])
    table = classify({"a": never, "b": some, "c": base + 1}, base)
    assert table["a"].decision == "worse" and table["a"].not_finite == 20 and table["a"].flagged
    # the rank test, with the non-finite values ranked last: scipy's p on the same data
    b = table["b"]
    assert b.test == "mann-whitney" and b.not_finite == 5 and b.flagged
    assert b.p_value == pytest.approx(st.mannwhitneyu(some, base, alternative="two-sided").pvalue)
    assert b.mean == pytest.approx(some[:15].mean())
    assert percentages(table)["worse"] == pytest.approx(100 / 3 * (1 + (b.decision == "worse")))
    assert len(table) == 3  # none dropped


def test_bootstrap_interval_is_scipys():
    from kilobot_sim.studies.stats import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, bootstrap_ci

    v = np.random.default_rng(6).lognormal(7, 0.3, 20)
    ci = bootstrap_ci(np.concatenate([v, [np.inf]]))  # the non-finite value is left out
    ref = st.bootstrap((v,), np.mean, n_resamples=BOOTSTRAP_RESAMPLES, confidence_level=0.95,
                       method="BCa", random_state=np.random.default_rng(BOOTSTRAP_SEED))
    assert ci.value == pytest.approx(v.mean()) and ci.n == 20
    assert (ci.low, ci.high) == pytest.approx((ref.confidence_interval.low,
                                               ref.confidence_interval.high))
    assert ci.low < v.mean() < ci.high
    d = bootstrap_ci(v, shift=988.0)
    assert (d.value, d.low, d.high) == pytest.approx((ci.value - 988, ci.low - 988, ci.high - 988))


def test_correlations_are_pearson_on_log_t_f_and_spearman():
    from kilobot_sim.studies.stats import correlate

    rng = np.random.default_rng(7)
    x = rng.uniform(0, 1, 30)
    t = 10 ** (3 + 0.8 * x + rng.normal(0, 0.1, 30))
    t[3] = np.inf  # left out
    c = correlate(x, t)
    ok = np.isfinite(t)
    assert c.n == 29
    assert c.pearson_r == pytest.approx(st.pearsonr(x[ok], np.log10(t[ok])).statistic)
    assert c.pearson_p == pytest.approx(st.pearsonr(x[ok], np.log10(t[ok])).pvalue)
    assert c.spearman_rho == pytest.approx(st.spearmanr(x[ok], t[ok]).statistic)
    assert c.slope == pytest.approx(0.8, abs=0.15)
    assert correlate([1, 1, 1], [1, 2, 3]) is None
