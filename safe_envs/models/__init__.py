"""Control-affine plant models x' = f(x) + G(x) u (2.1) used by the filters and the tests."""

from .cart_pole import CartPole
from .generic import ControlAffineModel
from .point_mass import CartesianMass

__all__ = ["CartPole", "CartesianMass", "ControlAffineModel"]
