"""The model of an experiment: a log with its model, free parameters, noise model, residuals and step grid."""
