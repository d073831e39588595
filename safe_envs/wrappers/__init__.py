"""Wrappers that put a safety filter in front of an env.

* :class:`SafetyFilter` -- Gymnasium, one agent (ch. 3, 4);
* :class:`SharedSafetyFilter` -- PettingZoo ParallelEnv, several agents sharing constraints
  by priority (ch. 5).
"""

from .safety_filter import SafetyFilter
from .shared_safety_filter import SharedSafetyFilter

__all__ = ["SafetyFilter", "SharedSafetyFilter"]
