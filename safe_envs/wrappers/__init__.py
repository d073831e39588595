"""Wrappers that put a safety filter in front of an env.

* :class:`SafetyFilter` -- Gymnasium, one agent (ch. 3, 4);
* :class:`SharedSafetyFilter` -- PettingZoo ParallelEnv, several agents sharing constraints
  by priority (ch. 5);
* :class:`GoalObservation` -- goal-conditioned Dict observations for HER, outside a filter.

Wrappers that change or repeat actions go outside a filter, not between it and the env
(:mod:`safe_envs.wrappers.stack`).
"""

from .goal import GoalObservation
from .safety_filter import SafetyFilter
from .shared_safety_filter import SharedSafetyFilter
from .stack import UnapprovedActionError

__all__ = ["GoalObservation", "SafetyFilter", "SharedSafetyFilter", "UnapprovedActionError"]
