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
    store = ResultsStore(path)
    for i in range(start, start + 50):
        store.put(f"u{i}", "s", "x", i, 1, {"t_f": float(i)}, {}, {}, "v")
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
