"""safe-envs: safety filters from "Constrained Nonlinear Control for Safe Human-Robot Interaction".

The framework-free control core lives in :mod:`safe_envs.control`; plant models in
:mod:`safe_envs.models`.
"""

__version__ = "0.1.0"
