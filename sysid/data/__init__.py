"""Logs as recorded: reading and validating files, sidecars, input channels, smoothing of logged signals."""
