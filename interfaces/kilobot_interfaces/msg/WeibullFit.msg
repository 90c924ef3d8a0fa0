# A Weibull fit of first passage times: F(t) = 1 - exp(-(t / scale)^shape). NaN where the fit is
# undefined (no robot found the target, or the fit did not converge); +Inf where t_f is infinite.

float64 t_f    # the mean first passage time scale * Gamma(1 + 1 / shape), in the fit's unit
float64 scale  # lambda, in the fit's unit
float64 shape  # k, dimensionless
