"""Modal bases for the beam deflection `w(x, t) = sum_i W_i(x) q_i(t)`."""

from ._base import AbstractBasis as AbstractBasis
from .stepped import SteppedBasis as SteppedBasis
from .uniform import UniformBasis as UniformBasis, uniform_beta_L as uniform_beta_L
