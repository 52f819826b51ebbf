"""Modal bases for the beam deflection `w(x, t) = sum_i W_i(x) q_i(t)`."""

from ._base import AbstractBasis
from .uniform import UniformBasis, uniform_beta_L

__all__ = ["AbstractBasis", "UniformBasis", "uniform_beta_L", "get_basis"]


def get_basis(name: str) -> AbstractBasis:
    """The basis called `name` ("uniform", or "stepped" where available)."""
    if name == "uniform":
        return UniformBasis()
    if name == "stepped":
        try:
            from .stepped import SteppedBasis
        except ImportError as e:  # pragma: no cover
            raise ValueError(f"basis 'stepped' is not available: {e}") from None
        return SteppedBasis()
    raise ValueError(f"unknown basis {name!r}; expected 'uniform' or 'stepped'")
