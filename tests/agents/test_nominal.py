"""Nominal controllers as policies: each performs its env's task (against a zero-action
baseline), batches like single calls, and the multi-agent ones match ``nominal_inputs()``."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs.agents import NominalPolicy, nominal_policy
from safe_envs.agents.nominal import (
    CartPoleBalance,
    DualArmImpedance,
    PointMassPD,
    ReachImpedance,
    ReachTorqueImpedance,
    SwarmPD,
    SwarmPush,
)
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

#: float32 observations carry positions of ~1 m to ~6e-8 m; times the gains over the action
#: scale (at most 200 N/m / 30 N and 10 1/s^2 / 5 m/s^2) and a few terms: below 1e-5
FLOAT32_ACTION_TOL = 1e-5


@pytest.fixture
def opened():
    """A list that closes every env (and policy) put into it."""
    things: list = []
    yield things
    for thing in things:
        thing.close()


def episode(env, policy, seed: int, options: dict | None = None, steps: int | None = None):
    """Run ``policy`` (None: zero actions) for one episode; the last step's info and
    whether it terminated."""
    obs, info = env.reset(seed=seed, options=options)
    terminated = truncated = False
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(steps or env.spec.max_episode_steps):
        action = zero if policy is None else policy(obs)
        obs, _, terminated, truncated, info = env.step(action)
        assert isinstance(info["is_success"], bool)
        if terminated or truncated:
            break
    return info, terminated


def admissible_distance(base, lower, upper) -> float:
    """The flange's distance to the env's admissible target (the goal moved into the box)."""
    flange = base.achieved_goal()
    assert (base.target >= lower).all() and (base.target <= upper).all()
    return float(np.linalg.norm(flange - base.target))


def sample_observations(env, policy, steps: int = 12, seed: int = 0) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    rows = [obs]
    for _ in range(steps - 1):
        obs, *_ = env.step(policy(obs))
        rows.append(obs)
    return np.stack(rows)


def check_batching(policy: NominalPolicy, observations: np.ndarray) -> None:
    """Batched predict == per-row predict; shapes, dtype, the SB3 signature."""
    batch, state = policy.predict(observations)
    assert state is None
    assert batch.shape == (len(observations), policy.action_dim) and batch.dtype == np.float32
    for row, action in zip(observations, batch, strict=True):
        single, _ = policy.predict(row, state=None, episode_start=None, deterministic=True)
        assert single.shape == (policy.action_dim,) and single.dtype == np.float32
        np.testing.assert_allclose(single, action, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(policy(row), single)
    with pytest.raises(ValueError, match="entries"):
        policy.predict(observations[:, :-1])
    with pytest.raises(ValueError, match="shape"):
        policy.predict(observations[None])


# ---------------------------------------------------------------------- single-agent
def test_reach_impedance_reaches_the_admissible_goal(opened):
    """Without pushes: the task met (the flange held within 3 cm of the admissible target,
    the episode ending there) in every episode, and with the success switched off (a hold
    window longer than the episode) the law ends within 1 cm of the target; the zero action
    stays where it starts."""
    env = gym.make("safe_envs/SafeReach-v0", push_force=0.0)
    endless = gym.make("safe_envs/SafeReach-v0", push_force=0.0, hold_steps=10**6)
    opened += [env, endless]
    base = env.unwrapped
    policy = nominal_policy(env)
    assert isinstance(policy, ReachImpedance) and policy.name == "impedance"
    lower, upper = base.workspace.lower, base.workspace.upper
    nominal, zero = [], []
    for seed in range(3):
        info, terminated = episode(env, policy, seed)
        assert info["is_success"] and terminated
        episode(endless, policy, seed)
        nominal.append(admissible_distance(endless.unwrapped, lower, upper))
        info, _ = episode(env, None, seed)
        assert not info["is_success"]
        zero.append(admissible_distance(base, lower, upper))
    assert max(nominal) < 0.01, nominal  # measured: 2-3 mm (<= 4.5 mm over 12 seeds)
    assert min(zero) > 0.1, zero
    check_batching(policy, sample_observations(env, policy))


def test_reach_impedance_is_compliant_under_pushes(opened):
    """With the human's pushes (the default env) the law gives way and returns: far closer
    to the goal on average than the zero action, which the pushes drive off."""
    env = gym.make("safe_envs/SafeReach-v0")
    opened.append(env)
    base = env.unwrapped
    policy = nominal_policy(env)
    lower, upper = base.workspace.lower, base.workspace.upper
    nominal = [
        (episode(env, policy, s), admissible_distance(base, lower, upper))[1] for s in (0, 1)
    ]
    zero = [(episode(env, None, s), admissible_distance(base, lower, upper))[1] for s in (0, 1)]
    assert np.mean(nominal) < 0.1 * np.mean(zero), (nominal, zero)


def test_reach_torque_impedance_reaches_goals_inside_and_outside_the_box(opened):
    env = gym.make("safe_envs/SafeReachTorque-v0")
    opened.append(env)
    base = env.unwrapped
    policy = nominal_policy(env)
    opened.append(policy)
    assert isinstance(policy, ReachTorqueImpedance) and policy.name == "impedance"
    endless = gym.make("safe_envs/SafeReachTorque-v0", hold_steps=10**6)  # no success
    opened.append(endless)
    lower, upper = base.workspace_lower, base.workspace_upper
    for seed, goal in ((0, None), (1, None), (2, upper + 0.03)):  # the last: an outside corner
        options = None if goal is None else {"goal": goal}
        info, terminated = episode(env, policy, seed, options)
        assert info["is_success"] and terminated, seed
        episode(endless, policy, seed, options)
        assert admissible_distance(endless.unwrapped, lower, upper) < 0.015  # <= 8.3 mm
        info, _ = episode(env, None, seed, options)
        assert not info["is_success"]
        assert admissible_distance(base, lower, upper) > 0.1
    check_batching(policy, sample_observations(env, policy))


def test_reach_torque_impedance_is_2_24_with_its_own_model(opened):
    """The action is (J^T (K e - D p') + C q') / torque_scale with the env's J and C q'
    (the controller's own PyBullet model of the URDF), computed from the observation; a
    pickled copy opens its own model and gives the same actions."""
    env = gym.make("safe_envs/SafeReachTorque-v0")
    opened.append(env)
    base = env.unwrapped
    policy = ReachTorqueImpedance(base, project_goal=False)
    opened.append(policy)
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, *_ = env.step(rng.uniform(-0.5, 0.5, 7))
    arm = base.arm
    force = 200.0 * (base.target - base.ee_position) - 80.0 * base.ee_velocity
    coriolis = arm.bias(base.q, base.dq) - arm.gravity(base.q)
    expected = (arm.jacobian(base.q).T @ force + coriolis) / base.input_scale
    np.testing.assert_allclose(policy(obs), expected, rtol=1e-4, atol=1e-4)  # float32 obs
    copy = pickle.loads(pickle.dumps(policy))
    opened.append(copy)
    np.testing.assert_array_equal(copy(obs), policy(obs))


def test_cart_pole_balance_keeps_the_pole_up_and_reaches_the_target(opened):
    env = gym.make("safe_envs/SafeCartPole-v0")
    opened.append(env)
    base = env.unwrapped
    policy = nominal_policy(env)
    assert isinstance(policy, CartPoleBalance) and policy.name == "balance"
    assert policy.observation_dim == env.observation_space.shape[0]
    # a PD on the angle (pushing toward the lean) and a slower one on the cart position
    assert policy.gain[2] < policy.gain[0] < 0 and policy.gain[3] < 0
    for seed in range(3):
        info, terminated = episode(env, policy, seed)
        assert not terminated and info["is_success"]  # balanced 500 steps, held at s*
        assert abs(base.admissible_target - base.q[0]) < 0.01
        _, terminated = episode(env, None, seed)
        assert terminated  # the unbalanced pole falls past 12 degrees
    check_batching(policy, sample_observations(env, policy))


def test_point_mass_pd_arrives_at_the_goal(opened):
    env = gym.make("safe_envs/SafePointMass-v0")
    opened.append(env)
    policy = nominal_policy(env)
    assert isinstance(policy, PointMassPD) and policy.name == "pd"
    info, terminated = episode(env, policy, 0)
    assert terminated and info["is_success"]  # reached and held g*: after 392 of 1000 steps
    assert info["distance_to_goal"] < env.unwrapped.goal_tolerance
    info, terminated = episode(env, None, 0)
    assert not terminated and info["distance_to_goal"] > 14.0
    observations = sample_observations(env, policy)
    check_batching(policy, observations)
    # Near the goal it is the plain PD law K_P (goal - p) - K_D p'.
    near = observations.astype(float).copy()
    near[:, 4:6] = [0.3, -0.2]
    u = 1.0 * near[:, 4:6] - 2.0 * near[:, 2:4]
    assert np.abs(u / 2.0).max() < 1.0  # below the saturation
    np.testing.assert_allclose(policy(near), u / 2.0, rtol=1e-6)
    # Far away and shoved backwards: the action saturates at 1, its direction kept.
    shoved = near[:1].copy()
    shoved[:, 2:4], shoved[:, 4:6] = [-8.0, -1.0], [6.0, 6.0]
    wanted = 2.0 * (3.0 * np.array([1.0, 1.0]) / np.sqrt(2.0) - [-8.0, -1.0]) / 2.0
    np.testing.assert_allclose(policy(shoved)[0], wanted / np.abs(wanted).max(), rtol=1e-6)
    unbounded = nominal_policy(env, max_action=None)
    np.testing.assert_allclose(unbounded(shoved)[0], wanted, rtol=1e-6)


# ---------------------------------------------------------------------- multi-agent
def swarm_nominal_actions(env) -> np.ndarray:
    actions = env.input_to_action(env.nominal_inputs())
    return np.stack([actions[a] for a in env.possible_agents])


def test_swarm_pd_is_nominal_inputs_and_arrives(opened):
    env = swarm_v0.parallel_env(scenario="swap", max_cycles=2000)
    opened.append(env)
    policy = nominal_policy(env)
    assert isinstance(policy, SwarmPD) and policy.name == "pd"
    observations, infos = env.reset(seed=0)
    for _ in range(2000):
        actions = {a: policy(observations[a]) for a in env.agents}
        # float32 observations: the same law to their rounding
        stacked = np.stack([actions[a] for a in env.possible_agents])
        np.testing.assert_allclose(stacked, swarm_nominal_actions(env), atol=FLOAT32_ACTION_TOL)
        observations, _, terminations, truncations, infos = env.step(actions)
        if any(terminations.values()) or any(truncations.values()):
            break
    assert all(terminations.values()) and all(i["is_success"] for i in infos.values())
    # the zero action leaves both agents at their starts, 2 m from the goals
    _, infos = env.reset(seed=0)
    for _ in range(100):
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert not any(i["is_success"] for i in infos.values())


def test_swarm_pd_batches_over_agents(opened):
    env = swarm_v0.parallel_env(scenario="random", n=10)
    opened.append(env)
    policy = nominal_policy(env)
    observations, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        observations, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    stacked = np.stack([observations[a] for a in env.possible_agents])
    np.testing.assert_allclose(policy(stacked), swarm_nominal_actions(env), atol=FLOAT32_ACTION_TOL)
    check_batching(policy, stacked)
    as_dict = policy(observations)  # a mapping agent -> observation gives agent -> action
    assert set(as_dict) == set(observations)
    np.testing.assert_array_equal(as_dict["agent_3"], policy(observations["agent_3"]))


@pytest.mark.parametrize("scenario", ["trap", "corners"])
def test_swarm_push_scenarios_get_their_constant_accelerations(opened, scenario):
    """Table 5.2's pushes, identified by each agent's goal anchor: exactly the actions of
    nominal_inputs() (they are constants; float32 is the only rounding), start noise too."""
    env = swarm_v0.parallel_env(scenario=scenario, start_noise=0.02)
    opened.append(env)
    policy = nominal_policy(env)
    assert isinstance(policy, SwarmPush) and policy.name == "push"
    observations, infos = env.reset(seed=1)
    assert "is_success" not in infos["agent_0"]  # no goals, no success
    for _ in range(30):
        actions = {a: policy(observations[a]) for a in env.agents}
        stacked = np.stack([actions[a] for a in env.possible_agents])
        np.testing.assert_array_equal(stacked, swarm_nominal_actions(env).astype(np.float32))
        observations, *_ = env.step(actions)
    foreign = observations["agent_0"].copy()
    foreign[4:6] += 0.5
    with pytest.raises(ValueError, match="matches no agent"):
        policy(foreign)


def test_dual_arm_impedance_is_nominal_inputs_but_the_reference_acceleration(opened):
    """The law of nominal_inputs() from the observation, without M_p p_ref'' (unobserved):
    equal to float32 rounding once that term is taken out, and within the documented bound
    (0.002 s^2 action units) of the full law."""
    time_scale = 3.0
    env = dual_arm_v0.parallel_env(task="trajectory", time_scale=time_scale)
    opened.append(env)
    policy = nominal_policy(env)
    assert isinstance(policy, DualArmImpedance) and policy.name == "impedance"
    observations, _ = env.reset(seed=0)
    bound = 0.002 * time_scale**2
    largest = 0.0
    for _ in range(60):
        actions = {a: policy(observations[a]) for a in env.agents}
        stacked = np.stack([actions[a] for a in env.possible_agents])
        full = np.stack(list(env.input_to_action(env.nominal_inputs()).values()))
        without = full - env.virtual_mass * env.target_acceleration / env.max_force
        np.testing.assert_allclose(stacked, without, atol=FLOAT32_ACTION_TOL)
        largest = max(largest, float(np.abs(stacked - full).max()))
        observations, *_ = env.step(actions)
    assert 0 < largest <= bound + FLOAT32_ACTION_TOL
    check_batching(policy, np.stack(list(observations.values())))


def test_dual_arm_impedance_reaches_goals(opened):
    """task="goals" (references at rest: the law is exact), no pushes: both flanges on their
    goals (is_success) after 3 s; with zero actions neither is."""
    env = dual_arm_v0.parallel_env(task="goals", human=False, goal_period=10.0)
    opened.append(env)
    policy = nominal_policy(env)
    for use_policy in (True, False):
        observations, _ = env.reset(seed=3)
        for _ in range(300):
            actions = {
                a: policy(observations[a]) if use_policy else np.zeros(3) for a in env.agents
            }
            exact = env.input_to_action(env.nominal_inputs())
            if use_policy:
                for a in env.agents:
                    np.testing.assert_allclose(actions[a], exact[a], atol=FLOAT32_ACTION_TOL)
            observations, _, _, _, infos = env.step(actions)
        success = [infos[a]["is_success"] for a in env.possible_agents]
        assert all(success) if use_policy else not any(success)


# ---------------------------------------------------------------------- the factory
def test_nominal_policy_sees_through_wrappers_and_vector_envs(opened):
    env = SafetyFilter(gym.make("safe_envs/SafeCartPole-v0"), record_time=False)
    opened.append(env)
    assert isinstance(nominal_policy(env), CartPoleBalance)
    shared = SharedSafetyFilter(swarm_v0.parallel_env(scenario="swap"))
    opened.append(shared)
    assert isinstance(nominal_policy(shared), SwarmPD)
    vector = gym.make_vec("safe_envs/SafeCartPole-v0", num_envs=2, vectorization_mode="sync")
    opened.append(vector)
    policy = nominal_policy(vector)
    observations, _ = vector.reset(seed=0)
    for _ in range(50):
        observations, _, terminated, _, _ = vector.step(policy(observations))
        assert not terminated.any()
    custom = nominal_policy(env, weights=(10.0, 1.0, 10.0, 1.0))
    assert abs(custom.gain[0]) > abs(nominal_policy(env).gain[0])


def test_unknown_env_is_a_type_error_naming_the_supported_ones(opened):
    env = gym.make("CartPole-v1")
    opened.append(env)
    with pytest.raises(TypeError, match=r"SafeCartPole-v0.*dual_arm_v0"):
        nominal_policy(env)
