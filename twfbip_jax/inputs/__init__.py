"""Inputs: voltage signals, motor policies and the paper's scenarios."""
