"""Uncertainty beyond the linearisation at the estimate.

A fit's standard errors and 95 % intervals come from the Gauss-Newton covariance
(Wald). That is right when the model is nearly linear in its parameters near the
estimate and wrong, silently, for a weakly identified parameter, near a bound, or
for a combination the data hardly fix. This subpackage checks it:

- `profile`: profile likelihood intervals (fix one value on a grid, re-optimise the
  others) and the verdict on practically non-identifiable parameters;
- `priors`: prior distributions as whitened residual terms (a MAP fit) and as a
  log-density (the posterior);
- `posterior`: NUTS sampling of the posterior (blackjax, optional extra `[bayes]`);
- `rebuild`: the fit's problem rebuilt from a result file and its logs.
"""
