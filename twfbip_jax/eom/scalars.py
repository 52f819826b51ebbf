"""Short vectors as tuples of scalars: the layout XLA's CPU backend fuses best.

Under `vmap` a scalar is one array over the batch, and elementwise work on such
arrays fuses into one vectorised loop. Short vectors (length 2-9, the robot's
coordinates and modes) cost far more per entry: `jnp.sum` over them becomes a
reduction kernel of its own, and a `concatenate` or `stack` inside a fused loop
becomes a branch per element that stops vectorisation. The hot path of the vector
field (`body_frame`, `constrained_solve`) therefore works on tuples; these are its helpers.
"""

from __future__ import annotations

from typing import Sequence

from jaxtyping import Array, Float

Scalars = tuple  # of scalar arrays, one per coordinate (or entry)


def unpack(x: Float[Array, " N"]) -> Scalars:
    """The entries of a short vector as a tuple of scalars."""
    return tuple(x[i] for i in range(x.shape[0]))


def dot(a: Sequence, b: Sequence):
    """`sum_i a_i b_i`, unrolled at trace time."""
    total = a[0] * b[0]
    for x, y in zip(a[1:], b[1:]):
        total = total + x * y
    return total


def quadratic_form(A: Sequence[Sequence], x: Sequence):
    """`x^T A x` for `A` given by rows."""
    return dot(x, [dot(row, x) for row in A])
