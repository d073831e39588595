"""The env-filter contract (safe_envs.wrappers.contract): declared once, implemented by every
env of the package, checked by both filters when they are built."""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.agents.envs import env_ids
from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter
from safe_envs.wrappers.contract import REQUIRED, FilterableEnv, SharedFilterableEnv

SINGLE = [e for e in env_ids() if "swarm" not in e and "dual_arm" not in e]


def _declared(protocol) -> set[str]:
    """The members a Protocol class declares itself (annotations and methods)."""
    names = set(protocol.__annotations__)
    names |= {n for n, v in vars(protocol).items() if inspect.isfunction(v) and n[0] != "_"}
    return names


@pytest.mark.parametrize("protocol", [FilterableEnv, SharedFilterableEnv])
def test_the_checked_members_are_the_declared_ones(protocol):
    assert set(REQUIRED[protocol]) == _declared(protocol)


@pytest.mark.parametrize("env_id", SINGLE)
def test_every_single_agent_env_is_filterable(env_id):
    env = gym.make(env_id)
    try:
        assert isinstance(env.unwrapped, FilterableEnv)
        assert not isinstance(env.unwrapped, SharedFilterableEnv)
        assert env.unwrapped.diverged is False
    finally:
        env.close()


@pytest.mark.parametrize("module", [swarm_v0, dual_arm_v0])
def test_every_multiagent_env_is_shared_filterable(module):
    env = module.parallel_env()
    try:
        assert isinstance(env, SharedFilterableEnv)
        env.reset(seed=0)
        assert env.diverged is False
    finally:
        env.close()


class _Partial(gym.Env):
    """An env with every member of FilterableEnv but ``input_to_action``."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Box(-1.0, 1.0, (1,))
    constraint_groups = ("walls",)
    control_period = 0.01
    input_scale = np.ones(1)

    def safety_rows(self):
        raise AssertionError("not reached")

    def constraint_values(self):
        return np.zeros(1)

    def action_to_input(self, action):
        return np.asarray(action)


def test_a_missing_member_is_named_when_the_filter_is_built():
    with pytest.raises(TypeError, match=r"'input_to_action'.*FilterableEnv.*_Partial"):
        SafetyFilter(_Partial())


def test_the_shared_filter_names_what_a_parallel_env_lacks(monkeypatch):
    env = swarm_v0.parallel_env(scenario="random", n=3)
    try:
        monkeypatch.delattr(type(env), "input_dim")
        with pytest.raises(TypeError, match=r"'input_dim'.*SharedFilterableEnv"):
            SharedSafetyFilter(env)
    finally:
        env.close()


def test_shared_control_parameters_are_public_and_read_only():
    control = SharedCorrectiveControl(3, 2, gamma={"agents": -2.0, "walls": -1.0})
    assert control.parameters["gamma"] == {"agents": -2.0, "walls": -1.0}
    with pytest.raises(TypeError):
        control.parameters["gamma"] = -5.0
    groups = np.array(["walls", "agents", "walls"])
    np.testing.assert_array_equal(control.per_row("gamma", groups), [-1.0, -2.0, -1.0])
    with pytest.raises(ValueError, match="obstacles"):
        control.per_row("gamma", np.array(["obstacles"]))
