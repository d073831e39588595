"""swarm_v0's task (issue 20, item 1): reach and hold per agent against the admissible
goals, reward on the agents' own actions, observation entries, and the task ceiling."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from safe_envs.agents.nominal import SwarmPD
from safe_envs.multiagent import swarm_v0
from safe_envs.wrappers import SharedSafetyFilter


@pytest.fixture
def opened():
    envs = []
    yield envs
    for env in envs:
        env.close()


def pd(env):
    """Table 5.1's PD law toward the admissible goals (the env's nominal_inputs)."""
    return env.input_to_action(env.nominal_inputs())


def test_observation_has_goal_correction_time_left_and_hold_progress(opened):
    env = swarm_v0.parallel_env(scenario="random", n=5, neighbours=3, max_cycles=200)
    opened.append(env)
    space = env.observation_space("agent_0")
    assert space.shape == (10 + 4 * 3 + 2,)
    observations, _ = env.reset(seed=3)
    for i, name in enumerate(env.possible_agents):
        obs = observations[name]
        offset = env.admissible_goals[i] - env.position[i]
        np.testing.assert_allclose(obs[4:6], offset, atol=1e-6)
        np.testing.assert_allclose(obs[-2:], np.tanh(offset / env.goal_scale), atol=1e-6)
        np.testing.assert_array_equal(obs[6:8], 0.0)  # no step, no correction
        assert obs[8] == 1.0 and obs[9] == 0.0
    for step in range(1, 11):
        observations, *_ = env.step(pd(env))
        assert observations["agent_0"][8] == pytest.approx(1.0 - step / 200)
        np.testing.assert_array_equal(observations["agent_0"][6:8], 0.0)  # no filter


def test_the_bent_goal_offset_resolves_the_tolerance_where_the_plain_one_does_not(opened):
    """obs[-2:] = tanh((g* - p) / goal_scale): near the goal it changes by the offset over
    goal_scale (4 per metre at 0.25 m), far away it saturates at +-1; 4:6 stays in metres."""
    env = swarm_v0.parallel_env(scenario="random", n=3, goal_scale=0.1)
    opened.append(env)
    env.reset(seed=0)
    goal = env.admissible_goals[0]
    for offset, expected in ((0.08, np.tanh(0.8)), (0.01, np.tanh(0.1)), (3.0, np.tanh(30.0))):
        env.position[0] = goal - np.array([offset, 0.0])
        obs = env._stacked_observations()[0]
        assert obs[4] == pytest.approx(offset, abs=1e-6)
        assert obs[-2] == pytest.approx(expected, abs=1e-6) and obs[-1] == pytest.approx(0.0)


def test_success_is_reached_and_held_once_and_latched(opened):
    env = swarm_v0.parallel_env(scenario="swap", max_cycles=2000, hold_steps=30)
    opened.append(env)
    env.reset(seed=0)
    held = np.zeros(2, dtype=int)
    met = np.zeros(2, dtype=bool)
    bonus_steps = np.zeros(2, dtype=int)
    while env.agents:
        observations, rewards, _, _, infos = env.step(pd(env))
        for i, name in enumerate(env.possible_agents):
            info = infos[name]
            distance = np.linalg.norm(env.position[i] - env.admissible_goals[i])
            assert info["distance_to_goal"] == pytest.approx(distance, abs=1e-12)
            assert info["at_goal"] is bool(distance <= env.goal_tolerance)
            held[i] = held[i] + 1 if info["at_goal"] else 0
            newly = not met[i] and held[i] >= 30
            met[i] |= held[i] >= 30
            assert info["is_success"] is bool(met[i])  # stays True once held
            assert observations[name][9] == pytest.approx(min(1.0, held[i] / 30))
            # reward: the dense goal part, the bonus on the step the task is met, the
            # action cost on the agent's own (here: applied) action
            a = env.policy_action[i]
            expected = -distance / env.distance_scale - 0.01 * a @ a + float(newly)
            assert rewards[name] == pytest.approx(expected, abs=1e-9)
            bonus_steps[i] += newly
    assert met.all() and (bonus_steps == 1).all()


def test_admissible_goals_are_the_goals_moved_inside_the_static_constraints(opened):
    env = swarm_v0.parallel_env(scenario="corridor")
    opened.append(env)
    r, limit = env.radius, env.layout.arena - env.radius
    # the built-in layouts' goals are admissible already
    np.testing.assert_array_equal(env.admissible_goals, env.layout.goals)
    # a goal beyond a wall moves to the wall's limit, one inside a corridor wall out of it
    goals = np.array([[5.0, 0.5], [0.0, 1.0]])
    moved = env._admissible_goals(replace(env.layout, goals=goals))
    np.testing.assert_allclose(moved[0], [limit, 0.5])
    (lower, upper) = env.obstacles[0]
    assert np.linalg.norm(moved[1] - np.clip(moved[1], lower, upper)) >= r * (1 - 1e-12)
    np.testing.assert_allclose(moved[1], [0.0, 0.3 - r])  # the nearest point: below it
    # the PD law and the observation head for g*
    env.reset(seed=0)
    env.admissible_goals = moved
    np.testing.assert_allclose(env.nominal_inputs(), 10.0 * (moved - env.position))


@pytest.mark.parametrize("scenario, n", [("random", 10), ("random", 40), ("circle", 30)])
def test_no_agent_holding_its_goal_covers_another_goal(opened, scenario, n):
    env = swarm_v0.parallel_env(scenario=scenario, n=n)
    opened.append(env)
    for seed in range(5):
        env.reset(seed=seed)
        g = env.admissible_goals
        gaps = np.linalg.norm(g[:, None] - g[None, :], axis=2)[np.triu_indices(n, 1)]
        # an agent anywhere within tolerance of its goal is 2 r_ag from every other goal
        assert gaps.min() - env.goal_tolerance >= 2 * env.radius


def test_goals_too_close_for_the_tolerance_are_refused():
    # the ring of 30 puts neighbouring goals 0.52 m apart: < 2 r_ag + 0.15 m
    with pytest.raises(ValueError, match="goal_tolerance"):
        swarm_v0.parallel_env(scenario="circle", n=30, goal_tolerance=0.15)


def test_penalty_is_on_the_proposed_action_and_the_correction_is_observed(opened):
    env = SharedSafetyFilter(swarm_v0.parallel_env(scenario="swap", max_cycles=600))
    opened.append(env)
    base = env.unwrapped
    env.reset(seed=0)
    corrected = 0
    while env.agents:
        proposed = pd(base)
        observations, rewards, _, _, infos = env.step(proposed)
        for i, name in enumerate(base.possible_agents):
            np.testing.assert_array_equal(base.policy_action[i], proposed[name])
            applied = infos[name]["safety"]["applied_input"] / base.max_acceleration
            np.testing.assert_allclose(base.last_correction[i], applied - proposed[name])
            np.testing.assert_allclose(
                observations[name][6:8], base.last_correction[i], rtol=1e-6, atol=1e-6
            )
            a = proposed[name]
            distance = infos[name]["distance_to_goal"]
            expected = -distance / base.distance_scale - 0.01 * a @ a
            bonus = rewards[name] - expected
            assert bonus == pytest.approx(0.0, abs=1e-9) or bonus == pytest.approx(1.0)
            corrected += bool(np.any(base.last_correction[i] != 0))
    assert corrected > 10  # the filter did correct: the penalty ignored it


def test_doing_nothing_is_not_optimal(opened):
    returns = {}
    for name in ("pd", "zero"):
        env = SharedSafetyFilter(swarm_v0.parallel_env(scenario="random", n=4, max_cycles=400))
        opened.append(env)
        base = env.unwrapped
        observations, _ = env.reset(seed=1)
        policy = SwarmPD(base)
        totals = np.zeros(base.n)
        while env.agents:
            if name == "pd":
                actions = {a: policy(observations[a]) for a in env.agents}
            else:
                actions = {a: np.zeros(2) for a in env.agents}
            observations, rewards, _, _, _ = env.step(actions)
            totals += [rewards[a] for a in base.possible_agents]
        returns[name] = totals
    assert (returns["zero"] < returns["pd"]).all(), returns  # for every agent


def test_nominal_meets_the_task_behind_the_filter_and_a_bare_run_collides():
    """The task ceiling in small (python -m safe_envs.experiments.task_ceiling_swarm runs 20
    seeds at n = 10): every agent reaches and holds its goal behind the shared filter with
    no collision; the same controller without a filter collides."""
    from safe_envs.experiments.task_ceiling_swarm import Case, measure

    seeds = range(3)
    result = measure(Case("nominal", True, True, "random", 6), seeds)
    assert result.at_goals == 1.0 and result.meets_target, result.failed_seeds
    assert result.collisions == 0 and result.other_violations == 0
    assert result.worst_pair <= 1e-3 and result.corrected > 0
    bare = measure(Case("nominal", False, False, "random", 6), seeds)
    assert bare.collisions > 0 and bare.worst_pair > 0.1
