"""Equations of motion: the vector field from the Lagrangian and the constrained (KKT) solve."""
