"""Ensembles: batched runs over devices and processes, parameter draws and per-run metrics."""
