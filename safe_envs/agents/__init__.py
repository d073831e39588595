"""Agents: nominal controllers (PD, impedance) usable as policies, SB3 helpers."""

from .nominal import NominalPolicy, nominal_policy

__all__ = ["NominalPolicy", "nominal_policy"]
