"""Gymnasium environments on PyBullet, registered as ``safe_envs/<Name>-v0`` on import of
:mod:`safe_envs`; :class:`SafeEnv` is the contract they share with the safety filter."""

from .base import SafeEnv
from .cart_pole import SafeCartPoleEnv
from .point_mass import SafePointMassEnv
from .reach import SafeReachEnv
from .reach_torque import SafeReachTorqueEnv

__all__ = [
    "SafeCartPoleEnv",
    "SafeEnv",
    "SafePointMassEnv",
    "SafeReachEnv",
    "SafeReachTorqueEnv",
]
