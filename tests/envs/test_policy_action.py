"""The env's view of the policy's own action behind a filter (issue 20): what the reward
charges and the observation shows, kept through a pickle round trip."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.envs.point_mass import SafePointMassEnv
from safe_envs.wrappers import SafetyFilter


def _pushing_into_the_wall(env, steps: int) -> list[np.ndarray]:
    """Full thrust along +x for ``steps`` steps: the filter corrects it near the wall."""
    action = np.zeros(env.action_space.shape)
    action[0] = 1.0
    return [action] * steps


def test_without_a_filter_the_policy_action_is_the_applied_one():
    env = gym.make("safe_envs/SafePointMass-v0")
    env.reset(seed=0)
    base = env.unwrapped
    assert np.array_equal(base.last_correction, np.zeros(env.action_space.shape))
    action = np.full(env.action_space.shape, 0.5)
    env.step(action)
    assert np.array_equal(base.policy_action, action)
    assert np.array_equal(base.last_correction, np.zeros(env.action_space.shape))


def test_behind_a_filter_the_env_knows_the_proposal_and_the_correction():
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0"), method="invariance")
    env.reset(seed=0)
    base = env.unwrapped
    corrected = 0
    for action in _pushing_into_the_wall(env, 300):
        _, _, terminated, truncated, info = env.step(action)
        applied = base.input_to_action(info["applied_input"])
        assert np.array_equal(base.policy_action, action)
        np.testing.assert_allclose(base.last_correction, applied - action, atol=1e-12)
        corrected += bool(np.abs(base.last_correction).max() > 1e-6)
        if terminated or truncated:
            break
    assert corrected > 0, "the scenario never met the filter; it tests nothing"


def test_the_proposal_is_taken_once():
    """A step the env takes without a new approval (after the filter's) would raise; the
    proposal does not linger into the next reset either."""
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0"), method="invariance")
    env.reset(seed=0)
    env.step(np.ones(env.action_space.shape))
    assert "_proposed_action" not in env.unwrapped.__dict__


def test_time_left_counts_down_over_the_registered_horizon():
    env = gym.make("safe_envs/SafePointMass-v0")
    env.reset(seed=0)
    base = env.unwrapped
    horizon = gym.spec("safe_envs/SafePointMass-v0").max_episode_steps
    assert base.episode_steps() == horizon
    assert base.time_left() == 1.0
    for k in range(1, 4):
        env.step(np.zeros(env.action_space.shape))
        assert base.time_left() == pytest.approx(1 - k / horizon)
    env.reset(seed=1)
    assert base.time_left() == 1.0


def test_a_subclass_counts_over_its_registered_base_and_an_unregistered_class_is_named():
    class Custom(SafePointMassEnv):
        pass

    env = Custom()
    assert env.episode_steps() == gym.spec("safe_envs/SafePointMass-v0").max_episode_steps
    env.close()
    from safe_envs._registration import registered_horizon

    with pytest.raises(ValueError, match="object is not registered"):
        registered_horizon(object)


def test_pickle_round_trip_behind_a_filter_keeps_the_policy_action():
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0"), method="invariance")
    env.reset(seed=3)
    for action in _pushing_into_the_wall(env, 200):
        env.step(action)
    base = env.unwrapped
    copy = pickle.loads(pickle.dumps(base))
    np.testing.assert_array_equal(copy.policy_action, base.policy_action)
    np.testing.assert_array_equal(copy.last_correction, base.last_correction)
    np.testing.assert_array_equal(copy._last_observation, base._last_observation)
    assert copy.time_left() == pytest.approx(base.time_left())
    copy.close()
