# A Weibull fit of first passage times: F(t) = 1 - exp(-(t / scale)^shape). NaN where a value is
# undefined (no robot found the target, the fit was not run or did not converge); +Inf where it is
# infinite. The JSON summaries write both as null, so a fit read from them has NaN for both.

float64 t_f    # the mean first passage time scale * Gamma(1 + 1 / shape), in the fit's unit
float64 scale  # lambda, in the fit's unit
float64 shape  # k, dimensionless
