"""GoalObservation: Dict observations from the goal interface, compute_reward reachable
through SB3's vector envs, SAC + HER learning through them, the filter inside it."""

from __future__ import annotations

import sys

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from safe_envs.agents.vector import ProcessVecEnv, SeededDummyVecEnv
from safe_envs.envs.point_mass import SafePointMassEnv
from safe_envs.wrappers import GoalObservation, SafetyFilter

# The goal envs below are built in worker processes from factories pickled in this module:
# pickle its classes by value, the workers need not import the tests.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def sparse_goal_reward(achieved_goal, desired_goal, tolerance: float) -> np.ndarray:
    """-1 away from the goal, 0 within ``tolerance`` (over leading batch dimensions)."""
    distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
    return -(distance > tolerance).astype(np.float32)


class PlaneReach(gym.Env):
    """A point in the plane moved by its velocity action toward a random goal: the goal
    interface, with an action penalty outside the goal part of the reward."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    goal_tolerance = 0.15

    def __init__(self):
        self.position = np.zeros(2)
        self.goal = np.zeros(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-1, 1, 2)
        self.goal = self.np_random.uniform(-1, 1, 2)
        return self.position.astype(np.float32), {}

    def step(self, action):
        action = np.clip(action, -1, 1)
        self.position = self.position + 0.1 * action
        info = {"is_success": bool(np.linalg.norm(self.position - self.goal) < 0.15)}
        reward = float(self.goal_reward(self.position, self.goal, info))
        reward -= 0.01 * float(action @ action)
        return self.position.astype(np.float32), reward, False, False, info

    def achieved_goal(self):
        return self.position.copy()

    def desired_goal(self):
        return self.goal.copy()

    def goal_reward(self, achieved_goal, desired_goal, info=None):
        return sparse_goal_reward(achieved_goal, desired_goal, self.goal_tolerance)


class GoalPointMass(SafePointMassEnv):
    """SafePointMass-v0 with the goal interface (the disc's position, the fixed goal)."""

    def achieved_goal(self):
        return self.position.copy()

    def desired_goal(self):
        return self.goal.copy()

    def goal_reward(self, achieved_goal, desired_goal, info=None):
        return sparse_goal_reward(achieved_goal, desired_goal, self.goal_tolerance)


def plane_reach(reward: str = "goal"):
    return GoalObservation(gym.wrappers.TimeLimit(PlaneReach(), 20), reward=reward)


def test_dict_observation_is_what_the_env_measures():
    env = plane_reach("env")
    space = env.observation_space
    assert set(space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    assert space["achieved_goal"].shape == space["desired_goal"].shape == (2,)
    assert space["observation"] is env.env.observation_space
    observation, _ = env.reset(seed=0)
    base = env.unwrapped
    assert space.contains(observation)
    np.testing.assert_array_equal(observation["achieved_goal"], base.position.astype(np.float32))
    np.testing.assert_array_equal(observation["desired_goal"], base.goal.astype(np.float32))
    observation, reward, *_ = env.step(np.ones(2, dtype=np.float32))
    np.testing.assert_array_equal(observation["observation"], base.position.astype(np.float32))
    # reward="env": the env's own (the goal part and the action penalty)
    goal_part = base.goal_reward(base.position, base.goal, {})
    assert reward == pytest.approx(goal_part - 0.02)
    assert env.goal_tolerance == 0.15


def test_goal_reward_is_compute_reward_and_the_env_reward_is_kept():
    env = plane_reach("goal")
    observation, _ = env.reset(seed=1)
    for _ in range(5):
        observation, reward, _, _, info = env.step(np.array([0.5, -0.5], dtype=np.float32))
        expected = env.compute_reward(
            observation["achieved_goal"], observation["desired_goal"], info
        )
        assert reward == float(expected)
        assert info["env_reward"] == pytest.approx(reward - 0.005)


def test_compute_reward_is_vectorized_and_passes_the_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = plane_reach("goal")
    achieved = np.array([[0.0, 0.0], [1.0, 1.0], [0.1, 0.0]])
    desired = np.zeros((3, 2))
    np.testing.assert_array_equal(
        env.compute_reward(achieved, desired, [{}] * 3), np.array([0.0, -1.0, 0.0])
    )
    check_env(plane_reach("goal"), skip_render_check=True)
    sb3_check_env(plane_reach("goal"), warn=False)  # includes its GoalEnv reward check


def test_envs_without_the_interface_are_refused():
    with pytest.raises(ValueError, match="has no achieved_goal, desired_goal, goal_reward"):
        GoalObservation(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="reward must be one of env, goal"):
        GoalObservation(gym.wrappers.TimeLimit(PlaneReach(), 20), reward="sparse")

    class NoTolerance(PlaneReach):
        goal_tolerance = float("nan")

    with pytest.raises(ValueError, match="goal_tolerance must be a positive finite"):
        GoalObservation(NoTolerance())

    class Unready(PlaneReach):
        def achieved_goal(self):
            raise RuntimeError("reset first")

    with pytest.raises(ValueError, match="give the env a goal_space"):
        GoalObservation(Unready())

    class Declared(Unready):
        goal_space = spaces.Box(-1, 1, (2,))

    assert GoalObservation(Declared()).observation_space["achieved_goal"].shape == (2,)


def _goal_point_mass():
    return GoalObservation(
        SafetyFilter(gym.wrappers.TimeLimit(GoalPointMass(obstacles=1), 100)), reward="goal"
    )


def test_the_filter_sits_under_goal_observation():
    """GoalObservation outside the filter is accepted (it hands actions on unchanged: the
    filter's run-time guard admits every step), and the filter keeps its guarantee: pushed
    into the walls, 0 violations."""
    env = _goal_point_mass()
    try:
        assert isinstance(env.env, SafetyFilter)
        assert env.unwrapped.achieved_goal().shape == (2,)
        observation, _ = env.reset(seed=0)
        violations = interventions = 0
        for _ in range(100):
            observation, _, _, _, info = env.step(np.array([-1.0, -1.0], dtype=np.float32))
            violations += info["cost"]
            interventions += bool(info["safety"]["intervened"])
        np.testing.assert_array_equal(
            observation["achieved_goal"], env.unwrapped.position.astype(np.float32)
        )
        assert violations == 0 and interventions > 0
    finally:
        env.close()


@pytest.mark.parametrize("vec_kind", ["dummy", "subproc"])
def test_sac_with_her_learns_through_vector_envs(vec_kind):
    """SAC + HerReplayBuffer on two goal envs (in this process / in two workers): it runs,
    reaches compute_reward through env_method, and every sampled transition, real or
    relabeled, carries the reward compute_reward gives its goals (reward="goal")."""
    from stable_baselines3 import SAC, HerReplayBuffer

    factories = [plane_reach] * 2
    vec = SeededDummyVecEnv(factories) if vec_kind == "dummy" else ProcessVecEnv(factories, 2)
    try:
        model = SAC(
            "MultiInputPolicy",
            vec,
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
            learning_starts=100,
            batch_size=64,
            policy_kwargs={"net_arch": [32, 32]},
            seed=0,
            device="cpu",
        )
        model.learn(300)
        assert model.num_timesteps >= 300
        batch = model.replay_buffer.sample(256)
        achieved = batch.next_observations["achieved_goal"].numpy()
        desired = batch.observations["desired_goal"].numpy()
        expected = sparse_goal_reward(achieved, desired, PlaneReach.goal_tolerance)
        np.testing.assert_array_equal(batch.rewards.numpy().ravel(), expected)
        assert (expected == 0).any() and (expected == -1).any()  # relabeled successes too
        assert vec.env_method("compute_reward", achieved, desired, [{}] * 256, indices=[1])[
            0
        ].shape == (256,)
    finally:
        vec.close()


@pytest.mark.parametrize(
    "env_id",
    [
        "safe_envs/SafeReach-v0",
        "safe_envs/SafeReachTorque-v0",
        "safe_envs/SafePointMass-v0",
        "safe_envs/SafeCartPole-v0",
    ],
)
def test_every_single_agent_env_offers_the_goal_interface_behind_its_filter(env_id):
    """The packaged envs implement the interface (``goal_reward``): the Dict form behind the
    filter passes SB3's checker, its goals are the env's, and ``compute_reward`` on a batch
    is the env's goal reward, entry by entry."""
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = GoalObservation(SafetyFilter(gym.make(env_id)))
    sb3_check_env(env, warn=False)
    observation, _ = env.reset(seed=0)
    base = env.unwrapped
    np.testing.assert_allclose(observation["desired_goal"], base.desired_goal(), atol=1e-6)
    observation, *_ = env.step(env.action_space.sample())
    np.testing.assert_allclose(observation["achieved_goal"], base.achieved_goal(), atol=1e-6)
    rng = np.random.default_rng(0)
    achieved = observation["achieved_goal"] + rng.normal(
        0, 0.05, (3, *observation["achieved_goal"].shape)
    )
    desired = np.broadcast_to(observation["desired_goal"], achieved.shape)
    batch = np.asarray(env.compute_reward(achieved, desired, [{}] * 3))
    single = [float(base.goal_reward(a, d, {})) for a, d in zip(achieved, desired, strict=True)]
    np.testing.assert_allclose(batch, single)
    env.close()
