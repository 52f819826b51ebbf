"""Integration: solver options, the one diffrax call site, fixed steps on held inputs, the program cache."""
