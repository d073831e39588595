"""Shared fixtures: envs made through ``make`` are closed after the test; closed-loop runs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs.wrappers import SafetyFilter


@pytest.fixture
def make():
    """``make(env_id, filtered=False, method=..., **env_kwargs)`` -> env, closed at teardown."""
    opened: list[gym.Env] = []

    def _make(env_id: str, filtered: bool = False, filter_kwargs: dict | None = None, **kwargs):
        env = gym.make(env_id, **kwargs)
        if filtered:
            env = SafetyFilter(env, **(filter_kwargs or {}))
        opened.append(env)
        return env

    yield _make
    for env in opened:
        env.close()


@pytest.fixture
def closed_loop():
    """The :func:`run_closed_loop` helper."""
    return run_closed_loop


@pytest.fixture
def random_policy():
    return _random_policy


def run_closed_loop(env, policy, steps: int, seed: int = 0) -> dict:
    """Run ``policy(base_env, rng, k) -> action`` for ``steps`` steps (resetting at episode
    ends); return the largest h per group, the cost total, and the numbers of infeasible
    steps, interventions and fallbacks used."""
    base = env.unwrapped
    groups = np.asarray(base.constraint_groups, dtype=object)
    names = list(dict.fromkeys(base.constraint_groups))
    worst = dict.fromkeys(names, -np.inf)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    cost = infeasible = interventions = fallbacks = 0
    for k in range(steps):
        _, _, terminated, truncated, info = env.step(policy(base, rng, k))
        h = base.constraint_values()
        for name in names:
            worst[name] = max(worst[name], float(h[groups == name].max()))
        cost += info["cost"]
        if "safety" in info:
            infeasible += not info["safety"]["feasible"]
            interventions += info["safety"]["intervened"]
            fallbacks += info["safety"]["fallback"] is not None
        if terminated or truncated:
            env.reset()
    return {
        "worst": worst,
        "cost": cost,
        "infeasible": infeasible,
        "interventions": interventions,
        "fallbacks": fallbacks,
    }


def _random_policy(base, rng, k):
    return rng.uniform(-1.0, 1.0, base.action_space.shape)
