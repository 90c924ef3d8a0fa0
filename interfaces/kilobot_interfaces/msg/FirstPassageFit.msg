# The three Weibull fits of a set of trials' first passage times (kilobot_sim.survival), all in
# one unit: simulated seconds where it comes from a node (the evaluator's summary, a worker's
# result). Robots that did not find the target are censored at the horizon.

WeibullFit least_squares  # least squares on the Kaplan-Meier CDF (the paper's t_f)
WeibullFit mle            # censored maximum likelihood (NaN where it was not run)
WeibullFit capped         # the authors' capped fit (NaN where it was not run)
float64 fraction_found    # robots that found the target / robots, 0 to 1
int64 n                   # robots x trials pooled
int64 n_found             # of which found the target
float64 horizon           # the trials' length, in the fit's unit; the censoring time
bool extrapolated         # fewer than half found it, t_f is infinite, or scale > horizon
