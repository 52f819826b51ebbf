"""Results: estimates and uncertainty, identifiability, residual analysis, adequacy, validation and plots."""
