"""safe-envs: safety filters from "Constrained Nonlinear Control for Safe Human-Robot Interaction".

The framework-free control core lives in :mod:`safe_envs.control`; plant models in
:mod:`safe_envs.models`; Gymnasium envs on PyBullet in :mod:`safe_envs.envs` (registered
below, imported only when made) and the :class:`~safe_envs.wrappers.SafetyFilter` wrapper in
:mod:`safe_envs.wrappers`.
"""

from ._registration import register_envs

__version__ = "0.1.0"

register_envs()
