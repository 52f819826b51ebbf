"""Modal bases for the beam deflection `w(x, t) = sum_i W_i(x) q_i(t)`."""

from twfbip_jax.physics.basis._base import AbstractBasis as AbstractBasis
from twfbip_jax.physics.basis.stepped import SteppedBasis as SteppedBasis
from twfbip_jax.physics.basis.uniform import UniformBasis as UniformBasis, uniform_beta_L as uniform_beta_L
