"""System identification from test logs: measured logs in, parameters with uncertainty out."""
