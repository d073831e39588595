"""The default wrappers pass the peer checkers: Gymnasium's and SB3's ``check_env`` for every
registered id, PettingZoo's ``parallel_api_test`` and ``parallel_seed_test`` for every
multi-agent env.

Gymnasium's checker steps two copies with the same seed and action and compares the infos, so
the default infos hold nothing that differs between runs (the wall-clock ``solve_time`` is
opt-in, ``record_time=True``; ``last_solve_time`` has it always).
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs  # noqa: F401
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

ENV_IDS = sorted(i for i in gym.registry if i.startswith("safe_envs/"))


def test_every_env_id_is_checked():
    assert len(ENV_IDS) >= 4


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_default_safety_filter_passes_gymnasium_check_env(env_id, method):
    env = SafetyFilter(gym.make(env_id), method=method)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the unbounded observation Box is intended
            gym_check_env(env, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_default_safety_filter_passes_sb3_check_env(env_id):
    env = SafetyFilter(gym.make(env_id))
    try:
        sb3_check_env(env, warn=False)
    finally:
        env.close()


MULTIAGENT_ENVS = pytest.mark.parametrize(
    "module, kwargs",
    [(swarm_v0, {"scenario": "random", "n": 4}), (dual_arm_v0, {"max_cycles": 40})],
    ids=["swarm_v0", "dual_arm_v0"],
)


@MULTIAGENT_ENVS
def test_default_shared_safety_filter_passes_parallel_api_test(module, kwargs):
    env = SharedSafetyFilter(module.parallel_env(**kwargs))
    try:
        parallel_api_test(env, num_cycles=30)
    finally:
        env.close()


@MULTIAGENT_ENVS
def test_default_shared_safety_filter_passes_parallel_seed_test(module, kwargs):
    """Two filtered envs, the same seed and actions: the same infos (no wall-clock time)."""
    parallel_seed_test(lambda: SharedSafetyFilter(module.parallel_env(**kwargs)), num_cycles=30)
