"""The convergence table's notes say what its uneven rows are, from the table's own numbers."""

import math

from experiments.convergence import N_FREQ, convergence_notes


def _data(uniform_f1, stepped_gain_error):
    n = list(range(1, len(uniform_f1) + 1))
    stepped = [[6.658, 40.139, 108.144 if k >= N_FREQ - 1 else math.nan] for k in range(len(n))]
    return {"n": n, "uniform": {"freq_hz": [[f, 0.0, 0.0] for f in uniform_f1]},
            "stepped": {"freq_hz": stepped, "tip_rel_error": stepped_gain_error}}


def test_a_mode_that_barely_moves_f1_and_a_crossing_of_the_fe_gain_are_named():
    # Shaped as the study's own numbers: uniform f1 flat from n = 4 to 5, the stepped
    # tip gain's error through zero at n = 6 and -0.08 % at n = 7.
    f1 = [7.2, 6.95, 6.858983, 6.833945, 6.833869, 6.820451, 6.793059, 6.763924]
    gain = [0.04, -0.02, 0.014, 0.004, 0.0022, 3.8e-7, -7.9e-4, 9.9e-4]
    flat, crossing = convergence_notes(_data(f1, gain))
    assert "n = 4 and 5" in flat and "1.1e-05" in flat and "mode 6 by 2.0e-03" in flat
    assert "6 and 7" in crossing and "+3.8e-05 % at n = 6" in crossing and "-0.08 %" in crossing
    assert "change by at most 0e+00" in crossing  # the stepped frequencies do not move with n


def test_an_even_table_has_no_notes():
    f1 = [7.2, 7.0, 6.9, 6.85, 6.83]
    assert convergence_notes(_data(f1, [0.04, 0.02, 0.01, 0.005, 0.002])) == []
