"""Names and layout of the `2n + 5` generalised coordinates.

`q = (X, Y, phi, theta1, theta2, q1_1..q1_n, q2_1..q2_n)`; rates add `_dot`.
"""

from __future__ import annotations

SIDES = (1.0, -1.0)  # s_j: beam 1 on the right (+e_r), beam 2 on the left


def n_coordinates(n: int) -> int:
    return 2 * n + 5


def coordinate_names(n: int) -> list[str]:
    return (
        ["X", "Y", "phi", "theta1", "theta2"]
        + [f"q1_{i}" for i in range(1, n + 1)]
        + [f"q2_{i}" for i in range(1, n + 1)]
    )


def state_names(n: int) -> list[str]:
    """Names of the full state `(q, q_dot)`."""
    names = coordinate_names(n)
    return names + [f"{c}_dot" for c in names]


def modal_slice(j: int, n: int) -> slice:
    """Indices of beam j's modal coordinates (j = 0 or 1)."""
    return slice(5 + j * n, 5 + (j + 1) * n)
