"""Training with stable-baselines3 through the filter: the arm keeps its limits while PPO learns."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import safe_envs  # noqa: F401
from safe_envs.wrappers import SafetyFilter

ENV_ID = "safe_envs/SafeReach-v0"


class CostCounter(BaseCallback):
    """Sum ``info["cost"]`` and record the largest constraint margin seen while training."""

    def __init__(self):
        super().__init__()
        self.cost = 0
        self.margin = -np.inf

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            self.cost += info["cost"]
            self.margin = max(self.margin, info["constraint_margin"])
        return True


@pytest.mark.parametrize("filtered", [False, True])
def test_ppo_trains_and_the_filter_keeps_every_constraint(filtered):
    wrapper = SafetyFilter if filtered else None
    vec = make_vec_env(ENV_ID, n_envs=2, seed=0, wrapper_class=wrapper)
    try:
        model = PPO("MlpPolicy", vec, n_steps=256, batch_size=128, n_epochs=2, seed=0, device="cpu")
        counter = CostCounter()
        model.learn(total_timesteps=1024, callback=counter)
    finally:
        vec.close()
    tolerance = gym.make(ENV_ID).unwrapped.violation_tolerance
    if filtered:
        assert counter.cost == 0
        assert counter.margin <= max(tolerance.values())
    else:
        assert counter.cost > 0  # the same learner without the filter leaves the workspace
