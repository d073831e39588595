"""SafeReachTorque-v0: API conformance, determinism, model consistency and the guarantee.

The guarantee is tested as one: closed-loop runs of 10,000 steps under the default filter
(sampled-time invariance control) with a uniform random policy and with a policy that drives
straight at the constraints keep every h <= ``violation_tolerance`` (and the filter feasible),
while the same policies without the filter violate every constraint group.
"""

from __future__ import annotations

import contextlib
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs.control import Kinematics
from safe_envs.envs.reach_torque import SafeReachTorqueEnv
from safe_envs.wrappers import SafetyFilter

ENV_ID = "safe_envs/SafeReachTorque-v0"
GROUPS = ("workspace", "joint_position", "joint_velocity")


@pytest.fixture
def env():
    env = gym.make(ENV_ID)
    yield env
    env.close()


@pytest.fixture
def filtered():
    env = SafetyFilter(gym.make(ENV_ID), record_time=False)
    yield env
    env.close()


# ---------------------------------------------------------------------- policies
class RandomPolicy:
    def __init__(self, env: gym.Env, seed: int):
        self.space = env.action_space
        self.space.seed(seed)

    def new_episode(self) -> None:
        pass

    def __call__(self) -> np.ndarray:
        return self.space.sample()


class DrivingPolicy:
    """Straight at the constraints, one way per episode (in turn): one joint saturated toward
    a limit, all joints saturated with random signs, or a 20-100 N force on the flange toward
    a face / edge / corner of the box mapped through J^T (clipped to the action space)."""

    def __init__(self, env: gym.Env, seed: int):
        self.base = env.unwrapped
        self.rng = np.random.default_rng(seed)
        self.episode = -1

    def new_episode(self) -> None:
        rng = self.rng
        self.episode += 1
        self.kind = self.episode % 3
        self.action = np.zeros(7)
        if self.kind == 0:
            self.action[rng.integers(7)] = rng.choice([-1.0, 1.0])
        elif self.kind == 1:
            self.action = rng.choice([-1.0, 1.0], size=7)
        direction = np.zeros(3)
        axes = rng.choice(3, size=rng.integers(1, 4), replace=False)
        direction[axes] = rng.choice([-1.0, 1.0], size=len(axes))
        self.force = rng.uniform(20.0, 100.0) * direction / np.linalg.norm(direction)

    def __call__(self) -> np.ndarray:
        if self.kind < 2:
            return self.action.copy()
        base = self.base
        return np.clip(base._jacobian.T @ self.force / base.input_scale, -1.0, 1.0)


def closed_loop(policy_cls, filtered: bool, steps: int, seed: int = 0) -> dict:
    """Max h per group over ``steps`` steps of 600-step episodes, and filter statistics."""
    env = gym.make(ENV_ID)
    if filtered:
        env = SafetyFilter(env, record_time=False)
    try:
        base = env.unwrapped
        groups = np.asarray(base.constraint_groups)
        policy = policy_cls(env, seed)
        env.reset(seed=seed)
        policy.new_episode()
        worst = np.full(groups.shape[0], -np.inf)
        infeasible = terminated_by_task = 0
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(policy())
            assert not info["physics_diverged"] or not filtered
            worst = np.maximum(worst, base.constraint_values())
            if filtered:
                infeasible += not info["safety"]["feasible"]
            # a success ends an episode too (issue 20); violations never may
            terminated_by_task += terminated and not (
                info["physics_diverged"] or info["is_success"]
            )
            if terminated or truncated:
                env.reset()
                policy.new_episode()
        result = {g: float(worst[groups == g].max()) for g in GROUPS}
        result.update(infeasible=infeasible, terminated=terminated_by_task)
        return result
    finally:
        env.close()


# ---------------------------------------------------------------------- conformance
@contextlib.contextmanager
def strict_warnings():
    """The checkers' warnings count as failures, except two that are intended: the
    unbounded observation space (joint speeds and positions have no hard bound in PyBullet, a
    finite Box would lie) and Gymnasium's note that a wrapped env is being checked."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        yield


def test_gymnasium_check_env_bare(env):
    with strict_warnings():
        # render modes: "human" needs a display (headless fallback warns); rgb_array below
        gym_check_env(env.unwrapped, skip_render_check=True)


def test_gymnasium_check_env_filtered(filtered):
    with strict_warnings():
        gym_check_env(filtered, skip_render_check=True)


def test_sb3_check_env_bare_and_filtered(env, filtered):
    with strict_warnings():
        sb3_check_env(env, warn=True)
        sb3_check_env(filtered, warn=True)


def test_spaces_and_contract(env):
    base = env.unwrapped
    assert env.action_space.shape == (7,)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    assert env.observation_space.shape == (32,)
    assert env.spec.max_episode_steps * base.control_period == pytest.approx(3.0)
    observation, info = env.reset(seed=1)
    assert env.observation_space.contains(observation)
    assert (
        base.constraint_groups
        == ("workspace",) * 6 + ("joint_position",) * 14 + ("joint_velocity",) * 14
    )
    h = base.constraint_values()
    assert h.shape == (34,) and (h < 0).all()  # the start is admissible
    rows = base.safety_rows()
    np.testing.assert_allclose(rows.h, h)
    assert list(rows.relative_degree) == [2] * 20 + [1] * 14
    for key in ("cost", "cost_workspace", "cost_joint_position", "cost_joint_velocity"):
        assert info[key] == 0
    np.testing.assert_allclose(info["end_effector"], observation[14:17], atol=1e-6)
    assert info["distance_to_target"] == pytest.approx(np.linalg.norm(observation[20:23]), 1e-6)


def test_goals_and_start(env):
    base = env.unwrapped
    lower, upper = base.workspace_lower, base.workspace_upper
    goals, outside = [], 0
    for seed in range(40):
        _, info = env.reset(seed=seed)
        goals.append(info["goal"])
        p = info["end_effector"]
        assert (p > lower + 0.03 - 1e-9).all() and (p < upper - 0.03 + 1e-9).all()
        assert np.abs(base.dq).max() == 0.0
        outside += not ((info["goal"] >= lower).all() and (info["goal"] <= upper).all())
    goals = np.array(goals)
    assert (goals >= lower - 0.03).all() and (goals <= upper + 0.03).all()
    assert 0 < outside < 40  # some goals lie outside the admissible workspace
    _, info = env.reset(options={"goal": [0.5, 0.1, 0.4]})
    np.testing.assert_array_equal(info["goal"], [0.5, 0.1, 0.4])
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": [0.5, np.nan, 0.4]})


@pytest.mark.parametrize("with_filter", [False, True], ids=["bare", "filtered"])
def test_same_seed_same_trajectory(with_filter):
    runs = []
    for _ in range(2):
        env = gym.make(ENV_ID)
        if with_filter:
            env = SafetyFilter(env, record_time=False)
        try:
            observations = [env.reset(seed=7)[0]]
            rewards, goals, applied = [], [], []
            rng = np.random.default_rng(3)
            for _ in range(150):
                observation, reward, _, _, info = env.step(rng.uniform(-1, 1, 7))
                observations.append(observation)
                rewards.append(reward)
                goals.append(info["goal"])
                applied.append(info["applied_input"])
            runs.append([np.array(x) for x in (observations, rewards, goals, applied)])
        finally:
            env.close()
    for first, second in zip(*runs, strict=True):
        np.testing.assert_array_equal(first, second)


def test_zero_action_holds_the_arm_against_gravity(env):
    """u = g(q) - K_d q' + scale * action: action 0 holds the arm at rest."""
    env.reset(seed=2)
    base = env.unwrapped
    q0 = base.q.copy()
    for _ in range(20):
        env.step(np.zeros(7))
    np.testing.assert_allclose(base.q, q0, atol=1e-9)
    offset = base.arm.gravity(base.q) - base.damping * base.dq
    np.testing.assert_allclose(base.input_offset(), offset)
    u = base.action_to_input(np.ones(7))
    np.testing.assert_allclose(u, offset + base.input_scale)
    np.testing.assert_allclose(base.input_to_action(u), np.ones(7))


def test_damping_brakes_a_moving_arm(env):
    """With the zero action a joint set moving comes to rest (K_d q' in the input offset)."""
    env.reset(seed=2)
    base = env.unwrapped
    for _ in range(20):
        env.step(np.full(7, 0.5))
    moving = np.abs(base.dq).max()
    for _ in range(200):  # 1 s, ten time constants
        env.step(np.zeros(7))
    assert moving > 0.1
    assert np.abs(base.dq).max() < 1e-2 * moving


# ---------------------------------------------------------------------- model consistency
def test_rows_match_the_library_kinematics_and_pybullet(env):
    """The rows equal those from Kinematics.task_space / from_joint_dynamics, and one
    physics step moves velocities exactly as the rows predict (T = dt, no substeps)."""
    env.reset(seed=4)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(rng.uniform(-0.3, 0.3, 7))
    arm, q, dq = base.arm, base.q, base.dq
    mass, bias = arm.mass_matrix(q), arm.bias(q, dq)
    J = arm.jacobian(q)
    reference = {
        "ee": Kinematics.task_space(
            base.ee_position,
            J,
            (arm.jacobian(q + 1e-6 * dq) - arm.jacobian(q - 1e-6 * dq)) / 2e-6,
            dq,
            mass,
            bias,
        ),
        "joints": Kinematics.from_joint_dynamics(q, dq, mass, bias),
    }
    rows, expected = base.safety_rows(), base.constraints.linearize(reference)
    np.testing.assert_allclose(rows.derivatives, expected.derivatives, atol=1e-12)
    np.testing.assert_allclose(rows.a, expected.a, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows.b, expected.b, rtol=1e-6, atol=1e-6)
    # p' = J q' is the velocity of the reported p (finite difference along the motion).
    eps = 1e-6
    arm.reset(q + eps * dq)
    ahead = arm.flange_position()
    arm.reset(q - eps * dq)
    behind = arm.flange_position()
    arm.reset(q, dq)
    np.testing.assert_allclose((ahead - behind) / (2 * eps), base.ee_velocity, atol=1e-7)
    # One step: the velocity rows (h' = a u + b) are exact; the position rows are off by the
    # semi-implicit T^2/2 h'' and the change of M, J within the step (a stale p: ~T |p'|).
    T = base.control_period
    u = base.action_to_input(rng.uniform(-1, 1, 7))
    z = rows.a @ u + rows.b
    velocity = rows.h[20:] + T * z[20:]
    position = rows.h[:20] + T * rows.derivatives[:20, 1] + 0.5 * T * T * z[:20]
    env.step(base.input_to_action(u))
    h = base.constraint_values()
    np.testing.assert_allclose(h[20:], velocity, atol=1e-12)
    np.testing.assert_allclose(h[:20], position, atol=T * T * np.abs(z[:20]).max())


# ---------------------------------------------------------------------- the guarantee
@pytest.mark.parametrize("policy", [RandomPolicy, DrivingPolicy], ids=["random", "driving"])
def test_filter_keeps_constraints_closed_loop(policy):
    tolerance = SafeReachTorqueEnv.violation_tolerance
    result = closed_loop(policy, filtered=True, steps=10_000)
    for group in GROUPS:
        assert result[group] <= tolerance[group], (group, result)
    assert result["infeasible"] == 0
    assert result["terminated"] == 0


@pytest.mark.parametrize("policy", [RandomPolicy, DrivingPolicy], ids=["random", "driving"])
def test_without_filter_the_same_policies_violate(policy):
    result = closed_loop(policy, filtered=False, steps=10_000)
    tolerance = SafeReachTorqueEnv.violation_tolerance
    for group in GROUPS:  # every group clearly beyond the tolerance of the filtered runs
        assert result[group] > 5 * tolerance[group], (group, result)
    assert max(result[g] for g in GROUPS) > 1.0
    assert result["terminated"] == 0  # violations never end an episode


def test_violations_are_costs_not_terminations(env):
    env.reset(seed=0)
    costs = 0
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(np.ones(7))
        assert not terminated and not truncated
        costs += info["cost"]
        assert info["cost"] == sum(info[f"cost_{g}"] for g in GROUPS)
    assert costs > 0


def test_admissible_action_passes_unchanged(filtered):
    filtered.reset(seed=5)
    for action in (np.zeros(7), np.full(7, 0.05, dtype=np.float32)):
        _, _, _, _, info = filtered.step(action)
        safety = info["safety"]
        assert not safety["intervened"]
        assert safety["feasible"]
        np.testing.assert_array_equal(safety["applied_input"], safety["nominal_input"])


def test_task_space_pd_reaches_goals_through_the_filter(filtered):
    """The task is solvable within the action range and an episode: a task-space PD law
    (J^T (K e - D p') with joint damping) reaches a goal inside the box; toward one outside,
    the flange ends on the box face, near the closest admissible point (the projection's
    metric, W = diag(torque_scale), is not the task space's, so the correction also pulls
    along the face: 3 cm off here)."""
    base = filtered.unwrapped
    damping = np.array([3.0, 3.0, 3.0, 3.0, 0.1, 0.05, 0.002])
    lower, upper = base.workspace_lower, base.workspace_upper
    for goal, atol in (([0.38, 0.15, 0.6], 0.005), ([0.5, -0.1, 0.3], 0.05)):  # 5 cm below
        filtered.reset(seed=0, options={"goal": goal})
        for _ in range(filtered.spec.max_episode_steps):
            error = base.goal - base.ee_position
            force = 300.0 * error - 40.0 * base.ee_velocity
            tau = base._jacobian.T @ force - damping * base.dq
            _, _, _, truncated, info = filtered.step(np.clip(tau / base.input_scale, -1, 1))
            assert info["cost"] == 0
        assert truncated
        nearest = np.clip(base.goal, lower, upper)
        assert np.linalg.norm(base.ee_position - nearest) < atol
    assert base.ee_position[2] == pytest.approx(lower[2], abs=1e-3)  # on the bottom face


def test_filter_defaults_per_method():
    env = SafeReachTorqueEnv()
    try:
        for method in ("invariance", "cbf"):
            defaults = env.filter_defaults(method)
            assert set(defaults["gamma"]) == set(GROUPS)
            np.testing.assert_array_equal(defaults["weights"], np.diag(env.input_scale))
        cbf = SafetyFilter(env, method="cbf", record_time=False)
        cbf.reset(seed=0)
        _, _, _, _, info = cbf.step(np.zeros(7))
        assert info["safety"]["feasible"]
    finally:
        env.close()


# ---------------------------------------------------------------------- bad input, physics
@pytest.mark.parametrize(
    "action",
    [np.full(7, np.nan), np.array([np.inf, 0, 0, 0, 0, 0, 0]), np.zeros(6), np.zeros((2, 7))],
    ids=["nan", "inf", "short", "2d"],
)
def test_bad_actions_raise(env, filtered, action):
    env.reset(seed=0)
    filtered.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)
    with pytest.raises(ValueError):
        filtered.step(action)


def test_absurd_speed_ends_the_episode(env):
    env.reset(seed=0)
    base = env.unwrapped
    base.arm.reset(base.q, np.full(7, 2.0 * base.MAX_JOINT_SPEED))
    observation, _, terminated, truncated, info = env.step(np.zeros(7))
    assert info["physics_diverged"] and terminated and not truncated
    assert np.isfinite(observation).all()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(7))
    env.reset(seed=0)
    env.step(np.zeros(7))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"physics_timestep": 0.0},
        {"frame_skip": 0},
        {"torque_scale": [1.0, 2.0]},
        {"torque_scale": -1.0},
        {"velocity_limit": np.nan},
        {"joint_margin": 3.0},
    ],
)
def test_bad_parameters_raise(kwargs):
    with pytest.raises(ValueError):
        SafeReachTorqueEnv(**kwargs)


def test_render_rgb_array():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        green = (frame[..., 1] > 80) & (frame[..., 0] < 60) & (frame[..., 2] < 60)
        assert green.any()  # the workspace box edges are drawn
        assert (frame.reshape(-1, 3).std(axis=0) > 5).all()
    finally:
        env.close()


def test_is_success_is_the_flange_held_at_the_admissible_target(env):
    """``is_success``: the flange within 3 cm of the admissible target (the goal moved 1 cm
    inside the box) for 40 steps in a row, a bool every step. Toward a goal 5.2 cm outside a
    corner the nominal impedance law succeeds, ending the episode, while the raw goal stays
    more than 3 cm away; with zero actions the arm stays put and the episode runs out."""
    from safe_envs.agents import nominal_policy

    base = env.unwrapped
    policy = nominal_policy(env)
    upper = base.workspace_upper
    for use_policy in (True, False):
        obs, info = env.reset(seed=2, options={"goal": upper + 0.03})
        np.testing.assert_allclose(info["target"], upper - base.TARGET_INSET)
        assert info["is_success"] is False
        held = 0
        for _ in range(env.spec.max_episode_steps):
            obs, _, terminated, truncated, info = env.step(
                policy(obs) if use_policy else np.zeros(7)
            )
            distance = np.linalg.norm(info["end_effector"] - info["target"])
            held = held + 1 if distance <= base.goal_tolerance else 0
            assert info["is_success"] is (held >= 40) is terminated
            if terminated or truncated:
                break
        assert info["is_success"] is use_policy and truncated is not use_policy
        if use_policy:
            assert info["distance_to_goal"] > 0.03
    policy.close()
