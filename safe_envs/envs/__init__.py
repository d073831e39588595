"""Gymnasium environments on PyBullet, registered as ``safe_envs/<Name>-v0`` on import."""

from .base import SafeEnv
from .point_mass import SafePointMassEnv

__all__ = ["SafeEnv", "SafePointMassEnv"]
