"""SafetyFilter(method="augmented") under a constraint-seeking policy (issue 18, item 6)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.reliability.adversaries import Adversary
from safe_envs.wrappers import SafetyFilter

#: round-off of the exact held-input prediction; the moving obstacles' a, b enter to first
#: order in T through the forward difference of safety_rows_ahead
TOLERANCE = 1e-6


@pytest.mark.parametrize(
    "seed", [2, pytest.param(3, marks=pytest.mark.slow), pytest.param(4, marks=pytest.mark.slow)]
)
def test_seek_policy_does_not_enter_an_obstacle_unannounced(seed):
    """SafePointMass-v0 behind augmented control, the ``seek`` policy (full action along
    the input row of the constraint nearest to violation). With (3.10)'s braking the walls'
    opposite faces bounced the mass until it passed an obstacle at 7 m/s and entered it by
    10.9 mm (seed 2, step 1992; 47.9 mm at seed 3) on steps reported feasible (path
    "analytic"). With the rest braking it stays at the wall it seeks: nothing is entered."""
    env = SafetyFilter(
        gym.make("safe_envs/SafePointMass-v0"), method="augmented", record_time=False
    )
    try:
        env.reset(seed=seed)
        adversary = Adversary("seek", env, np.random.default_rng(seed))
        worst_feasible = -np.inf
        for _ in range(2000):
            _, _, terminated, truncated, info = env.step(adversary.act())
            if info["safety"]["feasible"]:
                worst_feasible = max(worst_feasible, float(env.unwrapped.constraint_values().max()))
            if terminated or truncated:
                env.reset()
        assert worst_feasible <= TOLERANCE
    finally:
        env.close()
