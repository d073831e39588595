"""swarm_v0: PettingZoo conformance, the thesis's layouts, constraints, costs, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

from safe_envs.multiagent import swarm_v0


@pytest.fixture
def make():
    opened = []

    def _make(**kwargs):
        env = swarm_v0.parallel_env(**kwargs)
        opened.append(env)
        return env

    yield _make
    for env in opened:
        env.close()


def pd_actions(env, stiffness=10.0, damping=7.0):
    """Table 5.1's PD law toward each agent's goal, plus the scenario's constant pushes."""
    u = stiffness * (env.goals - env.position) - damping * env.velocity + env.pushes
    return {a: u[i] / env.max_acceleration for i, a in enumerate(env.possible_agents)}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "swap"},
        {"scenario": "trap"},
        {"scenario": "corners"},
        {"scenario": "circle", "n": 5},
        {"scenario": "corridor"},
        {"scenario": "random", "n": 7, "start_noise": 0.01},
    ],
)
def test_parallel_and_aec_api_tests_pass(make, kwargs):
    parallel_api_test(make(**kwargs), num_cycles=100)
    aec = swarm_v0.env(**kwargs)
    try:
        api_test(aec, num_cycles=30)
    finally:
        aec.close()


def test_layouts_are_the_thesis_ones(make):
    swap = make(scenario="swap")
    swap.reset(seed=0)
    np.testing.assert_allclose(swap.position, [[-1.0, 0.0], [1.0, 0.1]])  # Table 5.1
    np.testing.assert_allclose(swap.goals, [[1.0, 0.0], [-1.0, 0.1]])
    assert swap.radius == 0.2
    trap = make(scenario="trap")
    trap.reset(seed=0)
    s3 = np.sqrt(3.0)
    np.testing.assert_allclose(trap.pushes, [[0, 0], [0, -2], [s3, 1], [-s3, 1]])  # Table 5.2
    corners = make(scenario="corners")
    corners.reset(seed=0)
    assert corners.n == 6
    np.testing.assert_allclose(corners.pushes[5], [3.0, 3.0])


def test_same_seed_same_trajectory(make):
    runs = []
    for _ in range(2):
        env = make(scenario="random", n=8, start_noise=0.05)
        env.reset(seed=3)
        states = []
        for _ in range(50):
            env.step(pd_actions(env))
            states.append(env.position.copy())
        runs.append(np.array(states))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = make(scenario="random", n=8, start_noise=0.05)
    other.reset(seed=4)
    assert not np.allclose(other.position, runs[0][0])


def test_constraints_and_costs(make):
    env = make(scenario="circle", n=6)
    env.reset(seed=0)
    h = env.constraint_values()
    pairs = 6 * 5 // 2
    assert h.shape == (pairs + 4 * 6,)
    assert env.constraint_groups.count("agents") == pairs
    assert (h <= 0).all()  # the start is admissible
    # Unfiltered PD control runs the antipodal agents into each other through the centre.
    worst, costs = -np.inf, 0
    for _ in range(300):
        _, _, _, _, infos = env.step(pd_actions(env))
        h = env.constraint_values()
        worst = max(worst, h[:pairs].max())
        violated = h > env._tolerances
        # info cost counts each agent's violated constraints
        for i, name in enumerate(env.possible_agents):
            involved = (env._row_agents == i).any(axis=1)
            assert infos[name]["cost"] == int(violated[involved].sum())
        costs += sum(info["cost"] for info in infos.values())
        if not env.agents:
            break
    assert worst > 0.1 and costs > 0


def test_agents_reach_their_goals_and_the_episode_terminates(make):
    env = make(scenario="swap", max_cycles=2000)
    env.reset(seed=0)  # plain PD: the discs pass through each other (no filter, cost > 0)
    for _ in range(2000):
        _, _, terminations, truncations, infos = env.step(pd_actions(env))
        if any(terminations.values()) or any(truncations.values()):
            break
    assert all(terminations.values()) and not any(truncations.values())
    assert all(info["at_goal"] for info in infos.values())
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


@pytest.mark.parametrize(
    "actions, match",
    [
        ({"agent_0": [0.0, 0.0]}, "missing"),
        ({"agent_0": [0.0, 0.0, 0.0], "agent_1": [0.0, 0.0]}, "shape"),
        ({"agent_0": [np.nan, 0.0], "agent_1": [0.0, 0.0]}, "NaN"),
    ],
)
def test_bad_actions_are_named(make, actions, match):
    env = make(scenario="swap")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(actions)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"scenario": "maze"}, "scenario must be one of"),
        ({"scenario": "swap", "n": 3}, "has 2 agents"),
        ({"scenario": "random", "n": 1}, "n must be"),
        ({"scenario": "swap", "priorities": [1.0]}, "priorities"),
        ({"scenario": "swap", "render_mode": "video"}, "render_mode"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        swarm_v0.parallel_env(**kwargs).close()


def test_render_shows_the_scene(make):
    env = make(scenario="corners", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image


def test_every_agent_succeeds_and_success_is_absent_without_goals(make):
    # reached and held per agent: tests/multiagent/test_swarm_task.py
    env = make(scenario="swap", max_cycles=2000)
    _, infos = env.reset(seed=0)
    assert not any(info["is_success"] for info in infos.values())
    for _ in range(2000):
        _, _, terminations, truncations, infos = env.step(pd_actions(env))
        if any(terminations.values()) or any(truncations.values()):
            break
    assert all(info["is_success"] for info in infos.values())
    for scenario in ("trap", "corners"):  # constant pushes, no goals: no success to report
        _, infos = make(scenario=scenario).reset(seed=0)
        assert all("is_success" not in info for info in infos.values())


@pytest.mark.parametrize("n", [6, 80])  # all pairs, and the k-d tree path
def test_constraint_margin_is_the_largest_h_of_the_agents_constraints(n):
    env = swarm_v0.parallel_env(scenario="random", n=n, max_cycles=20)
    try:
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(10):
            actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
            _, _, _, _, infos = env.step(actions)
        base = env.unwrapped
        h = base.constraint_values()
        rows = base._row_agents
        for i, name in enumerate(base.possible_agents):
            mine = (rows == i).any(axis=1)
            assert infos[name]["constraint_margin"] == pytest.approx(h[mine].max(), abs=1e-12)
    finally:
        env.close()
