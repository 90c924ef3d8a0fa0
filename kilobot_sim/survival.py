"""First-passage survival analysis: Kaplan-Meier, then a Weibull fit, then t_f.

The paper's method fits F(t) = 1 - exp(-(t/lambda)^k) by least squares to the Kaplan-Meier CDF
of the pooled first passage times (right-censored at T) and reports t_f = lambda * Gamma(1 + 1/k).
The censored maximum-likelihood Weibull fit is offered beside it, and so is the authors' own fit
(their analysis script, behind the paper's numbers): least squares in kilo-ticks on every found
robot's time, bounded to lambda <= 75 000 kilo-ticks and k <= 10, which saturates the t_f of a
strategy that rarely finds the target instead of extrapolating it.
"""
from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
from scipy.optimize import curve_fit
from scipy.special import gamma


def weibull_cdf(t, lam, k):
    return 1.0 - np.exp(-np.power(np.maximum(t, 0.0) / lam, k))


def weibull_mean(lam: float, k: float) -> float:
    return float(lam * gamma(1.0 + 1.0 / k))


#: the authors' bounds on (lambda in kilo-ticks, k)
AUTHORS_LAMBDA_CAP_KILO_TICKS = 75_000.0
AUTHORS_K_CAP = 10.0


def authors_capped_fit(times_kilo_ticks, cdf) -> tuple[float, float]:
    """(lambda, k), lambda in kilo-ticks, as the authors fit the Kaplan-Meier CDF: one point per
    found robot, curve_fit(method='trf', bounds=(0, [75000, 10])) with no p0, so scipy starts
    a bounded fit from the middle of the bounds (37 500, 5); (nan, nan) if it fails."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            (lam, k), _ = curve_fit(weibull_cdf, np.asarray(times_kilo_ticks, float),
                                    np.asarray(cdf, float), method="trf",
                                    bounds=(0.0, [AUTHORS_LAMBDA_CAP_KILO_TICKS, AUTHORS_K_CAP]))
        except (RuntimeError, ValueError):
            return math.nan, math.nan
    return float(lam), float(k)


def initial_guess(t, f) -> tuple[float, float]:
    """(lambda, k) to start the least squares from: the Weibull plot's line through the KM CDF."""
    ok = (f > 0) & (f < 1) & (t > 0)
    if ok.sum() >= 2:
        # Weibull plot: log(-log(1-F)) = k log t - k log lambda
        k, b = np.polyfit(np.log(t[ok]), np.log(-np.log1p(-f[ok])), 1)
        if k > 0 and np.isfinite(b):
            return math.exp(-b / k), k
    return max(float(np.median(t)), 1e-9), 1.0


def least_squares_weibull(km_times, km_cdf, n_found: int) -> tuple[float, float, float]:
    """(lambda, k, t_f) by least squares of the Weibull CDF on the Kaplan-Meier CDF at its event
    times (the paper's method); t_f = inf without finds, nan where the fit fails."""
    if n_found == 0:
        return math.nan, math.nan, math.inf
    if km_times.size < 2:
        return math.nan, math.nan, math.nan
    lam0, k0 = initial_guess(km_times, km_cdf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            (lam, k), _ = curve_fit(weibull_cdf, km_times, km_cdf, p0=(lam0, k0),
                                    bounds=([1e-12, 1e-3], [np.inf, 100.0]), maxfev=20000)
        except (RuntimeError, ValueError):
            return math.nan, math.nan, math.nan
    return float(lam), float(k), weibull_mean(lam, k)


def kaplan_meier_cdf(durations, found, at_risk_one_short: bool = False
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(event times, CDF there): the product-limit estimate in vectorised numpy, the same as
    lifelines' KaplanMeierFitter at its event times (to rounding). at_risk_one_short: the
    authors' estimator (compat original-code), one robot fewer at risk at every event time."""
    durations = np.asarray(durations, float).ravel()
    found = np.asarray(found, bool).ravel()
    times, deaths = np.unique(durations[found], return_counts=True)
    at_risk = durations.size - np.searchsorted(np.sort(durations), times, side="left")
    if not at_risk_one_short:
        return times, 1.0 - np.cumprod(1.0 - deaths / at_risk)
    at_risk = at_risk - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.where(at_risk > 0, 1.0 - deaths / at_risk, 0.0)
    return times, 1.0 - np.cumprod(np.clip(factor, 0.0, 1.0))


def quick_fitness(times, found, horizon: float, at_risk_one_short: bool = False
                  ) -> tuple[float, float]:
    """(t_f, fraction found) as FirstPassageFit(mle=False) gives them, without lifelines, the
    capped fit or the MLE: the GA's fitness, fitted for every genome of every generation."""
    times = np.asarray(times, float).ravel()
    found = np.asarray(found, bool).ravel()
    km_t, km_f = kaplan_meier_cdf(np.where(found, times, horizon), found, at_risk_one_short)
    n_found = int(found.sum())
    return least_squares_weibull(km_t, km_f, n_found)[2], n_found / times.size


def quick_fitness_of_records(records, at_risk_one_short: bool = False) -> tuple[float, float]:
    """quick_fitness of a TrialRecords in simulated seconds (as fit_records(..., 's'))."""
    return quick_fitness(records.first_passage_s(), records.found, records.trial_length_s,
                         at_risk_one_short)


class FirstPassageFit:
    """Fit first passage times; results in trailing-underscore attributes.

    >>> fit = FirstPassageFit().fit(times_s, found, horizon_s)
    >>> fit.t_f_, fit.lambda_, fit.k_

    mle=False skips the censored maximum-likelihood fit (about 80 ms), for the GA's fitness.
    kilo_ticks_per_unit (kilo-ticks per unit of `times`) enables the authors' capped fit
    (capped_lambda_, capped_k_, capped_t_f_, in the unit of `times`), done in kilo-ticks as theirs.
    extrapolated_ flags a t_f that the data cannot support: fewer than half of the robots found
    the target, or the unbounded fit's lambda lies beyond the horizon.
    """

    def __init__(self, mle: bool = True, kilo_ticks_per_unit: float | None = None,
                 at_risk_one_short: bool = False):
        self.mle = mle
        self.kilo_ticks_per_unit = kilo_ticks_per_unit
        #: compat original-code: the authors' Kaplan-Meier began with n - 1 robots at risk
        self.at_risk_one_short = at_risk_one_short

    def fit(self, times, found, horizon: float) -> "FirstPassageFit":
        times = np.asarray(times, dtype=float).ravel()
        found = np.asarray(found, dtype=bool).ravel()
        if times.shape != found.shape:
            raise ValueError(f"expected times and found of one shape, got {times.shape} and {found.shape}")
        if times.size == 0:
            raise ValueError("expected at least one first passage time, got none")
        durations = np.where(found, times, horizon)
        self.n_ = int(times.size)
        self.n_found_ = int(found.sum())
        self.fraction_found_ = self.n_found_ / self.n_
        self.horizon_ = float(horizon)
        self._found_times = durations[found]
        self._fit_km(durations, found)
        self._fit_least_squares()
        self._fit_capped()
        self.extrapolated_ = bool(self.fraction_found_ < 0.5 or not math.isfinite(self.t_f_)
                                  or self.lambda_ > self.horizon_)
        self.mle_lambda_ = self.mle_k_ = self.mle_t_f_ = math.nan
        if self.mle:
            self._fit_mle(durations, found)
        return self

    def _fit_km(self, durations, found):
        from lifelines import KaplanMeierFitter

        km = KaplanMeierFitter()
        km.fit(durations, event_observed=found)
        self.km_ = km
        # the CDF at the event times that the fits use: the same product-limit estimate as
        # lifelines' (to rounding, tested), computed as the GA's quick_fitness computes it, so
        # that both give one t_f
        self.km_times_, self.km_cdf_ = kaplan_meier_cdf(durations, found, self.at_risk_one_short)

    def _fit_least_squares(self):
        self.lambda_, self.k_, self.t_f_ = least_squares_weibull(self.km_times_, self.km_cdf_,
                                                                 self.n_found_)

    def _fit_capped(self):
        self.capped_lambda_ = self.capped_k_ = self.capped_t_f_ = math.nan
        per = self.kilo_ticks_per_unit
        if per is None:
            return
        if self.n_found_ == 0:
            self.capped_t_f_ = math.inf
            return
        # one point per found robot, as the authors' script (ties repeat their CDF value)
        times = np.sort(self._found_times)
        cdf = self.km_cdf_[np.searchsorted(self.km_times_, times)]
        lam, k = authors_capped_fit(times * per, cdf)
        if math.isfinite(lam) and k > 0:
            self.capped_lambda_, self.capped_k_ = lam / per, k
            self.capped_t_f_ = weibull_mean(self.capped_lambda_, k)

    def _fit_mle(self, durations, found):
        if self.n_found_ == 0:
            self.mle_t_f_ = math.inf
            return
        from lifelines import WeibullFitter

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                wf = WeibullFitter().fit(np.maximum(durations, 1e-9), event_observed=found)
            except Exception:  # lifelines raises its own convergence errors
                return
        self.mle_lambda_, self.mle_k_ = float(wf.lambda_), float(wf.rho_)
        self.mle_t_f_ = weibull_mean(self.mle_lambda_, self.mle_k_)

    def summary(self, json_safe: bool = False) -> dict:
        """The results by name; json_safe turns the infinite or undefined ones into None."""
        out = {
            "t_f": self.t_f_, "lambda": self.lambda_, "k": self.k_,
            "mle_t_f": self.mle_t_f_, "mle_lambda": self.mle_lambda_, "mle_k": self.mle_k_,
            "capped_t_f": self.capped_t_f_, "capped_lambda": self.capped_lambda_,
            "capped_k": self.capped_k_,
            "fraction_found": self.fraction_found_, "n": self.n_, "n_found": self.n_found_,
            "horizon": self.horizon_, "extrapolated": self.extrapolated_,
        }
        if json_safe:
            out = {k: v if not isinstance(v, float) or math.isfinite(v) else None
                   for k, v in out.items()}
        return out


def fit_records(records, unit: str = "s", mle: bool = True,
                at_risk_one_short: bool = False) -> FirstPassageFit:
    """Fit a TrialRecords in simulated seconds ('s') or the paper's unit ('paper_s' = kilo-ticks/32)."""
    num, den = records.kilo_ticks_per_step
    if unit == "s":
        per = num / den / records.step_s
        return FirstPassageFit(mle, per, at_risk_one_short).fit(
            records.first_passage_s(), records.found, records.trial_length_s)
    if unit == "paper_s":
        horizon = (records.n_steps * num // den) / 32.0
        return FirstPassageFit(mle, 32.0, at_risk_one_short).fit(
            records.first_passage_kilo_ticks() / 32.0, records.found, horizon)
    raise ValueError(f"expected unit 's' or 'paper_s', got {unit!r}")


class PooledFirstPassage:
    """First passage times pooled over trials that arrive one at a time (the evaluator node's
    log): the Kaplan-Meier estimate is kept as counts per distinct find time, so adding a trial
    costs its robots and a summary costs the distinct times (at most a trial's steps), never
    the number of trials logged.

    `summary()` gives what FirstPassageFit(mle=True).fit(...).summary(json_safe=True) gives over
    every trial added (the least squares on the same Kaplan-Meier CDF, and the censored MLE as
    a weighted fit over the distinct times, the same likelihood). As FirstPassageFit, robots
    that did not find the target are censored at the longest horizon."""

    def __init__(self):
        self.deaths: dict[float, int] = {}
        self.n = self.n_found = 0
        self.horizon = 0.0

    def add(self, times, found, horizon: float) -> None:
        """One trial's robots: their times (a found robot's first passage) and found flags."""
        if not isinstance(times, list) or not isinstance(found, list):
            times = np.asarray(times, float).ravel().tolist()
            found = np.asarray(found, bool).ravel().tolist()
        if len(times) != len(found):
            raise ValueError(f"expected times and found of one length, got {len(times)} and "
                             f"{len(found)}")
        deaths = self.deaths
        n_found = 0
        for t, f in zip(times, found):
            if f:
                t = float(t)
                deaths[t] = deaths.get(t, 0) + 1
                n_found += 1
        self.n += len(times)
        self.n_found += n_found
        self.horizon = max(self.horizon, float(horizon))

    def kaplan_meier(self) -> tuple[np.ndarray, np.ndarray]:
        """(event times, CDF there), as kaplan_meier_cdf over the pooled durations."""
        times = np.array(sorted(self.deaths), float)
        deaths = np.array([self.deaths[t] for t in times.tolist()], np.int64)
        # at risk at t: every robot whose duration is not below t (the censored ones sit at
        # the horizon, beyond every find)
        at_risk = self.n - np.concatenate(([0], np.cumsum(deaths)[:-1]))
        return times, 1.0 - np.cumprod(1.0 - deaths / at_risk)

    def summary(self, mle: bool = True) -> dict:
        if self.n == 0:
            raise ValueError("expected at least one first passage time, got none")
        km_times, km_cdf = self.kaplan_meier()
        lam, k, t_f = least_squares_weibull(km_times, km_cdf, self.n_found)
        fraction = self.n_found / self.n
        out = {"t_f": t_f, "lambda": lam, "k": k, "mle_t_f": math.nan, "mle_lambda": math.nan,
               "mle_k": math.nan, "capped_t_f": math.nan, "capped_lambda": math.nan,
               "capped_k": math.nan, "fraction_found": fraction, "n": self.n,
               "n_found": self.n_found, "horizon": self.horizon,
               "extrapolated": bool(fraction < 0.5 or not math.isfinite(t_f)
                                    or lam > self.horizon)}
        if mle and self.n_found == 0:
            out["mle_t_f"] = math.inf
        elif mle:
            out.update(self._mle(km_times))
        return {k: v if not isinstance(v, float) or math.isfinite(v) else None
                for k, v in out.items()}

    def _mle(self, km_times) -> dict:
        from lifelines import WeibullFitter

        censored = self.n - self.n_found
        durations = np.concatenate((km_times, [self.horizon] if censored else []))
        events = np.concatenate((np.ones(km_times.size, bool), np.zeros(int(censored > 0), bool)))
        weights = np.concatenate(([self.deaths[t] for t in km_times.tolist()],
                                  [censored] if censored else [])).astype(float)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                wf = WeibullFitter().fit(np.maximum(durations, 1e-9), event_observed=events,
                                         weights=weights)
            except Exception:  # lifelines raises its own convergence errors
                return {}
        lam, k = float(wf.lambda_), float(wf.rho_)
        return {"mle_lambda": lam, "mle_k": k, "mle_t_f": weibull_mean(lam, k)}


#: resamples of evaluate's t_f interval, and the random state they start from (fixed, so a
#: resumed run writes the same results)
T_F_BOOTSTRAP_RESAMPLES = 500
T_F_BOOTSTRAP_SEED = 12345


@dataclasses.dataclass(frozen=True)
class TfInterval:
    """A bootstrap 95% interval of t_f, resampling whole trials (robots of one trial share their
    contacts, so they are not independent)."""
    low: float
    high: float
    trials: int
    resamples: int
    method: str  # "BCa", "percentile", or "none" (fewer than 2 trials, or no finite t_f)

    def summary(self) -> dict:
        finite = math.isfinite(self.low) and math.isfinite(self.high)
        return {"low": self.low if finite else None, "high": self.high if finite else None,
                "trials": self.trials, "resamples": self.resamples, "method": self.method}


def bootstrap_t_f(times, found, horizon: float, resamples: int = T_F_BOOTSTRAP_RESAMPLES,
                  seed: int = T_F_BOOTSTRAP_SEED, at_risk_one_short: bool = False) -> TfInterval:
    """The least-squares t_f's bootstrap 95% interval over trials; times and found are (trials,
    robots). BCa (scipy), the percentile interval where BCa is undefined."""
    from scipy import stats

    times = np.asarray(times, float)
    found = np.asarray(found, bool)
    if times.ndim != 2 or times.shape != found.shape:
        raise ValueError(f"expected times and found of one (trials, robots) shape, got "
                         f"{times.shape} and {found.shape}")
    n = times.shape[0]
    km_t, km_f = kaplan_meier_cdf(np.where(found, times, horizon), found, at_risk_one_short)
    start = least_squares_weibull(km_t, km_f, int(found.sum()))[:2]

    def t_f(idx, axis=-1):
        """The least-squares t_f of the trials idx: Levenberg-Marquardt from the whole sample's
        fit (15x faster than the bounded fit from the Weibull plot, to the same minimum), the
        bounded fit where that fails."""
        idx = np.asarray(idx, int)
        d, f = times[idx], found[idx]
        kt, kf = kaplan_meier_cdf(np.where(f, d, horizon), f, at_risk_one_short)
        if all(math.isfinite(v) for v in start) and kt.size >= 2:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    (lam, k), _ = curve_fit(weibull_cdf, kt, kf, p0=start, method="lm")
                    if lam > 0 and k > 1e-3:
                        return weibull_mean(lam, k)
                except (RuntimeError, ValueError):
                    pass
        value = least_squares_weibull(kt, kf, int(f.sum()))[2]
        return value if math.isfinite(value) else np.nan

    if n < 2:
        return TfInterval(math.nan, math.nan, n, 0, "none")
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap((np.arange(n),), t_f, n_resamples=resamples, vectorized=False,
                                  confidence_level=0.95, method=method,
                                  rng=np.random.default_rng(seed))
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(low) and math.isfinite(high):
            return TfInterval(low, high, n, resamples, method)
    return TfInterval(math.nan, math.nan, n, resamples, "none")
