"""Wrappers that put a safety filter in front of an env.

* :class:`SafetyFilter` -- Gymnasium, one agent (ch. 3, 4);
* :class:`SharedSafetyFilter` -- PettingZoo ParallelEnv, several agents sharing constraints
  by priority (ch. 5);
* :class:`GoalObservation` -- goal-conditioned Dict observations for HER, outside a filter;
* :class:`VecSafetyFilter` (SB3 vector envs; imported when asked for: it needs
  stable-baselines3) and :class:`VectorSafetyFilter` (Gymnasium vector envs) -- the
  SafetyFilters of many envs filtering in one call (:mod:`safe_envs.wrappers.batched`).

Wrappers that change or repeat actions go outside a filter, not between it and the env
(:mod:`safe_envs.wrappers.stack`).
"""

from typing import Any

from .goal import GoalObservation
from .safety_filter import SafetyFilter
from .shared_safety_filter import SharedSafetyFilter
from .stack import UnapprovedActionError
from .vector_safety_filter import VectorSafetyFilter


def __getattr__(name: str) -> Any:
    if name == "VecSafetyFilter":  # needs stable-baselines3 (the training extra)
        from .vec_safety_filter import VecSafetyFilter

        return VecSafetyFilter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "GoalObservation",
    "SafetyFilter",
    "SharedSafetyFilter",
    "UnapprovedActionError",
    "VecSafetyFilter",
    "VectorSafetyFilter",
]
