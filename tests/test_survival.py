"""Kaplan-Meier and Weibull fits recover known answers."""
import math

import numpy as np
import pytest
from scipy import stats
from scipy.special import gamma

from kilobot_sim.survival import FirstPassageFit


def test_kaplan_meier_by_hand():
    # robots that never found the target are censored at the horizon T = 5, so at risk are
    # 4, 3 and 2: S = 3/4, 3/4 * 2/3 = 1/2, 1/2 * 1/2 = 1/4
    fit = FirstPassageFit().fit([1, 2, 3, 4], [True, True, False, True], horizon=5)
    assert fit.km_times_.tolist() == [1, 2, 4]
    assert fit.km_cdf_ == pytest.approx([0.25, 0.5, 0.75])
    assert fit.fraction_found_ == 0.75


def test_compat_kaplan_meier_one_short_of_the_population_at_risk():
    # the authors' estimator: 3, 2 and 1 at risk, so S = 2/3, 1/3, 0
    fit = FirstPassageFit(at_risk_one_short=True).fit([1, 2, 3, 4], [True, True, False, True],
                                                       horizon=5)
    assert fit.km_times_.tolist() == [1, 2, 4]
    assert fit.km_cdf_ == pytest.approx([1 / 3, 2 / 3, 1.0])


@pytest.mark.parametrize("lam, k", [(1000.0, 0.8), (600.0, 1.5)])
def test_weibull_recovered_from_censored_samples(lam, k):
    rng = np.random.default_rng(7)
    t = lam * rng.weibull(k, 4000)
    horizon = 1500.0
    found = t < horizon
    fit = FirstPassageFit().fit(np.minimum(t, horizon), found, horizon)
    assert fit.lambda_ == pytest.approx(lam, rel=0.06)
    assert fit.k_ == pytest.approx(k, rel=0.06)
    assert fit.t_f_ == pytest.approx(lam * gamma(1 + 1 / k), rel=0.06)
    assert fit.mle_lambda_ == pytest.approx(lam, rel=0.06)
    assert fit.mle_k_ == pytest.approx(k, rel=0.06)
    assert fit.fraction_found_ == pytest.approx(found.mean())


@pytest.mark.slow
def test_weibull_interval_covers_the_truth():
    """Over many synthetic evaluations the LSQ estimate of t_f is unbiased within its spread."""
    lam, k, horizon = 900.0, 0.9, 3000.0
    truth = lam * gamma(1 + 1 / k)
    rng = np.random.default_rng(1)
    estimates = []
    for _ in range(60):
        t = lam * rng.weibull(k, 2000)
        estimates.append(FirstPassageFit().fit(np.minimum(t, horizon), t < horizon, horizon).t_f_)
    estimates = np.array(estimates)
    lo, hi = stats.t.interval(0.999, len(estimates) - 1, loc=estimates.mean(),
                              scale=stats.sem(estimates))
    assert lo <= truth <= hi


def test_nobody_found():
    fit = FirstPassageFit().fit([10, 10], [False, False], horizon=10)
    assert fit.fraction_found_ == 0 and math.isinf(fit.t_f_)


def test_authors_capped_fit_saturates_where_the_cap_binds():
    """A strategy that rarely finds the target: its true lambda (2.5e5 kilo-ticks, 32 per s)
    lies far beyond the cap, so the authors' fit stops at lambda = 75 000 kilo-ticks while the
    unbounded fit recovers the truth; the t_f is flagged as extrapolated."""
    lam_kt, k, horizon_s = 250_000.0, 1.0, 3000.0
    rng = np.random.default_rng(3)
    t = lam_kt / 32 * rng.weibull(k, 20_000)
    found = t < horizon_s
    fit = FirstPassageFit(kilo_ticks_per_unit=32.0).fit(np.minimum(t, horizon_s), found, horizon_s)
    assert fit.fraction_found_ < 0.5 and fit.extrapolated_
    assert fit.lambda_ == pytest.approx(lam_kt / 32, rel=0.1)
    assert fit.capped_lambda_ == pytest.approx(75_000 / 32, rel=1e-6)
    assert fit.capped_t_f_ == pytest.approx(75_000 / 32 * gamma(1 + 1 / fit.capped_k_))
    assert fit.t_f_ == pytest.approx(lam_kt / 32, rel=0.1)  # k = 1: t_f = lambda
    assert fit.capped_t_f_ < fit.t_f_ / 3


def test_capped_fit_agrees_with_the_unbounded_one_where_the_cap_is_loose():
    lam_s, k, horizon_s = 600.0, 1.2, 3000.0
    rng = np.random.default_rng(4)
    t = lam_s * rng.weibull(k, 4000)
    fit = FirstPassageFit(kilo_ticks_per_unit=31.0).fit(np.minimum(t, horizon_s), t < horizon_s,
                                                       horizon_s)
    assert not fit.extrapolated_
    assert fit.capped_lambda_ == pytest.approx(fit.lambda_, rel=1e-3)
    assert fit.capped_k_ == pytest.approx(fit.k_, rel=1e-3)
    assert math.isnan(FirstPassageFit().fit(np.minimum(t, horizon_s), t < horizon_s,
                                            horizon_s).capped_t_f_)


def test_quick_fitness_agrees_with_the_lifelines_fit():
    """The GA's hot-path fit (numpy Kaplan-Meier + the same least squares) gives the t_f and
    found fraction of FirstPassageFit (lifelines' Kaplan-Meier), on engine records and on
    censored Weibull samples with ties, no finds and a single find. The two KM CDFs agree to
    rounding; FirstPassageFit fits the numpy one, so the t_f is the same."""
    from kilobot_controllers.specs import rbn_spec
    from kilobot_sim.config import load_profile
    from kilobot_sim.engine import simulate
    from kilobot_sim.survival import kaplan_meier_cdf, quick_fitness, quick_fitness_of_records

    rec = simulate(load_profile("argos", trial_length_s=600.0), rbn_spec(20, 3), 1, 6)
    fit = FirstPassageFit(mle=False).fit(rec.first_passage_s(), rec.found, rec.trial_length_s)
    t_f, found = quick_fitness_of_records(rec)
    assert t_f == pytest.approx(fit.t_f_, rel=1e-12) and found == fit.fraction_found_
    rng = np.random.default_rng(4)
    for n, horizon in ((40, 800.0), (160, 1500.0), (25, 200.0)):
        times = np.round(1000.0 * rng.weibull(1.3, n))  # rounded: tied times
        hit = times < horizon
        ref = FirstPassageFit(mle=False).fit(times, hit, horizon)
        km_t, km_f = kaplan_meier_cdf(np.where(hit, times, horizon), hit)
        lifelines_cdf = ref.km_.cumulative_density_.iloc[:, 0]
        assert np.allclose(km_f, lifelines_cdf.loc[km_t].to_numpy(), rtol=0, atol=1e-12)
        t_f, frac = quick_fitness(times, hit, horizon)
        assert frac == ref.fraction_found_
        assert t_f == pytest.approx(ref.t_f_, rel=1e-12)
    assert quick_fitness([5.0, 5.0], [False, False], 5.0) == (math.inf, 0.0)
    t_f, frac = quick_fitness([3.0, 5.0], [True, False], 5.0)
    assert math.isnan(t_f) and math.isnan(FirstPassageFit(mle=False).fit([3.0, 5.0], [True, False], 5.0).t_f_)


def test_pooled_first_passage_added_trial_by_trial_equals_one_fit_over_all_trials():
    """The evaluator's incremental Kaplan-Meier: the same KM, least squares and MLE as a fit
    over every trial at once, with a state that holds the distinct find times only."""
    from kilobot_sim.survival import PooledFirstPassage

    rng = np.random.default_rng(4)
    pooled, times, found = PooledFirstPassage(), [], []
    for t in range(60):
        horizon = 3000.0 if t % 3 else 2000.0  # trials of two lengths
        steps = rng.integers(-40_000, int(horizon * 32), 20)
        f = steps >= 0
        x = np.where(f, steps, horizon * 32) / 32
        pooled.add(x.tolist(), f.tolist(), horizon)
        times.append(x)
        found.append(f)
    want = FirstPassageFit().fit(np.concatenate(times), np.concatenate(found), 3000.0)
    km_t, km_f = pooled.kaplan_meier()
    assert np.array_equal(km_t, want.km_times_) and np.allclose(km_f, want.km_cdf_, atol=1e-15)
    got, want = pooled.summary(), want.summary(json_safe=True)
    for key in ("t_f", "lambda", "k", "fraction_found", "n", "n_found", "horizon",
                "extrapolated", "capped_t_f"):
        assert got[key] == want[key], key
    for key in ("mle_t_f", "mle_lambda", "mle_k"):
        assert got[key] == pytest.approx(want[key], rel=1e-5), key
    # the state is the distinct times: the same trials again add counts, not entries
    size = len(pooled.deaths)
    for x, f in zip(times, found):
        pooled.add(x, f, 3000.0)
    assert len(pooled.deaths) == size and pooled.n == 2 * 60 * 20


def test_pooled_first_passage_without_finds_is_an_infinite_t_f():
    from kilobot_sim.survival import PooledFirstPassage

    pooled = PooledFirstPassage()
    pooled.add([100.0, 100.0], [False, False], 100.0)
    s = pooled.summary()
    assert s["t_f"] is None and s["mle_t_f"] is None and s["n_found"] == 0 and s["extrapolated"]
