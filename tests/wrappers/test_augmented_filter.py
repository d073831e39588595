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
    the input row of the constraint nearest to violation). With the ramp prediction an
    obstacle was entered by 10.9 mm at step 1992 of seed 2 on a step reported feasible
    (path "analytic"): the env holds the ramp's mean, which moves h by T^3/12 a u_a more
    than predicted. Predicting the hold (held=True) keeps every feasible step inside."""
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
