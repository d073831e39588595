"""One pair of sampling keywords in every env (safe_envs.envs.sampling): control_period T_A
and physics_substeps; the envs' old names still work, warn, and mean what they meant."""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.agents.envs import env_ids
from safe_envs.envs.cart_pole import SafeCartPoleEnv
from safe_envs.envs.reach import SafeReachEnv
from safe_envs.envs.reach_torque import SafeReachTorqueEnv
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter

SINGLE = [e for e in env_ids() if "swarm" not in e and "dual_arm" not in e]


def _trajectory(env, steps: int = 40) -> np.ndarray:
    env = SafetyFilter(env)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    out = [obs]
    for _ in range(steps):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        out += [obs, np.array([reward])]
    env.close()
    return np.concatenate(out)


@pytest.mark.parametrize("env_id", SINGLE)
def test_every_single_agent_env_takes_control_period(env_id):
    env = gym.make(env_id)
    try:
        base = env.unwrapped
        assert "control_period" in inspect.signature(type(base)).parameters
        if hasattr(base, "physics_substeps"):
            period = base.physics_substeps * base.physics_timestep
            assert base.control_period == pytest.approx(period, rel=1e-12)
            assert base.sim.timestep == base.physics_timestep
    finally:
        env.close()


@pytest.mark.parametrize("module", [swarm_v0, dual_arm_v0])
def test_every_multiagent_env_takes_control_period(module):
    env = module.parallel_env(control_period=0.02)
    try:
        assert "control_period" in inspect.signature(type(env.unwrapped)).parameters
        assert env.unwrapped.control_period == 0.02
    finally:
        env.close()


@pytest.mark.parametrize(
    "cls, old, new",
    [
        (
            SafeReachTorqueEnv,
            {"physics_timestep": 0.005, "frame_skip": 2},
            {"control_period": 0.01, "physics_substeps": 2},
        ),
        (
            SafeCartPoleEnv,
            {"timestep": 0.01, "frame_skip": 2},
            {"control_period": 0.02, "physics_substeps": 2},
        ),
        (SafeCartPoleEnv, {"frame_skip": 2}, {"control_period": 0.04, "physics_substeps": 2}),
    ],
)
def test_the_old_keywords_warn_and_give_the_same_sampling_and_trajectory(cls, old, new):
    with pytest.warns(DeprecationWarning, match=r"deprecated; pass control_period=.*"):
        before = cls(**old)
    after = cls(**new)
    for name in ("control_period", "physics_timestep", "physics_substeps"):
        assert getattr(before, name) == getattr(after, name), name
    np.testing.assert_array_equal(_trajectory(before), _trajectory(after))


@pytest.mark.parametrize(
    "cls, kwargs",
    [
        (SafeReachTorqueEnv, {"frame_skip": 2, "physics_substeps": 2}),
        (SafeCartPoleEnv, {"timestep": 0.01, "control_period": 0.01}),
    ],
)
def test_old_and_new_keywords_together_are_refused(cls, kwargs):
    with pytest.raises(ValueError, match="not both"):
        cls(**kwargs)


@pytest.mark.parametrize(
    "make, old, new",
    [
        (lambda: SafeReachEnv(), "substeps", "physics_substeps"),
        (lambda: SafeReachTorqueEnv(), "frame_skip", "physics_substeps"),
        (lambda: SafeCartPoleEnv(), "frame_skip", "physics_substeps"),
        (lambda: SafeCartPoleEnv(), "timestep", "physics_timestep"),
        (lambda: dual_arm_v0.parallel_env(), "substeps", "physics_substeps"),
    ],
)
def test_the_old_attribute_names_warn_and_read_the_new_ones(make, old, new):
    env = make()
    try:
        with pytest.warns(DeprecationWarning, match=rf"\.{old} is deprecated; read {new}"):
            value = getattr(env, old)
        assert value == getattr(env, new)
    finally:
        env.close()


def test_safereach_keeps_its_physics_step_unless_given_a_period():
    env = SafeReachEnv(physics_substeps=3)
    try:
        assert env.physics_timestep == 1.0 / 240.0 and env.control_period == 3 / 240.0
    finally:
        env.close()
    env = SafeReachEnv(control_period=0.02, physics_substeps=4)
    try:
        assert env.physics_timestep == 0.005 and env.control_period == 0.02
    finally:
        env.close()
