"""dual_arm_v0: PettingZoo conformance, the safety contract's rows, the thesis's crossing."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

from safe_envs.control.shared.agent_rows import AgentRows
from safe_envs.multiagent import dual_arm_v0

#: the crossing configuration: the thesis's references, five times as fast
CROSSING = {"task": "trajectory", "time_scale": 5.0, "human": False}


@pytest.fixture
def make():
    opened = []

    def _make(**kwargs):
        env = dual_arm_v0.parallel_env(**kwargs)
        opened.append(env)
        return env

    yield _make
    for env in opened:
        env.close()


def random_actions(env, rng):
    return {a: rng.uniform(-1.0, 1.0, 3) for a in env.possible_agents}


def nominal_actions(env):
    return env.input_to_action(env.nominal_inputs())


@pytest.mark.parametrize("task", ["trajectory", "goals"])
def test_parallel_and_aec_api_tests_pass(make, task):
    parallel_api_test(make(task=task), num_cycles=100)
    aec = dual_arm_v0.env(task=task)
    try:
        api_test(aec, num_cycles=30)
    finally:
        aec.close()


def test_same_seed_same_run(make):
    runs = []
    for _ in range(2):
        env = make(task="goals", push_force=30.0, goal_period=0.5)
        observations, _ = env.reset(seed=5)
        rng = np.random.default_rng(2)
        states = [observations["left"]]
        for _ in range(150):
            observations, *_ = env.step(random_actions(env, rng))
            states.append(np.concatenate([observations[a] for a in env.possible_agents]))
        runs.append((np.array(states[1:]), env.goals.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    other = make(task="goals")
    other.reset(seed=6)
    assert not np.allclose(other.goals, runs[0][1])


def test_goals_are_renewed_on_a_clock_inside_the_box(make):
    env = make(task="goals", goal_period=0.3)
    env.reset(seed=2)
    lower, upper = dual_arm_v0.WORKSPACE_LOWER, dual_arm_v0.WORKSPACE_UPPER
    drawn = [env.goals.copy()]
    for _ in range(100):  # 1 s: three renewals
        env.step(nominal_actions(env))
        if not np.array_equal(env.goals, drawn[-1]):
            drawn.append(env.goals.copy())
    assert len(drawn) == 4
    for goals in drawn:
        assert ((goals > lower) & (goals < upper)).all()
        assert np.linalg.norm(goals[0] - goals[1]) >= env.sphere_radius + 0.05


def _h_at(env, position, velocity):
    """constraint_values() with p_des, p_des' set to the given state (then restored)."""
    saved = env.desired_position, env.desired_velocity
    env.desired_position, env.desired_velocity = position, velocity
    try:
        return env.constraint_values()
    finally:
        env.desired_position, env.desired_velocity = saved


def _check_rows_against_finite_differences(env, u, delta=2e-3):
    """h, h' and h'' = sum_k a u + b of safety_rows() against central differences of
    constraint_values() along the exact virtual-mass motion under the held input u
    (Richardson-extrapolated from steps delta and delta / 2: error O(delta^4))."""
    rows = env.safety_rows()
    p, v = env.desired_position.copy(), env.desired_velocity.copy()
    acceleration = u / env.virtual_mass

    def h(s):
        return _h_at(env, p + s * v + (0.5 * s * s) * acceleration, v + s * acceleration)

    def differences(step):
        before, now, after = h(-step), h(0.0), h(step)
        return (after - before) / (2 * step), (after - 2 * now + before) / step**2

    coarse, fine = differences(delta), differences(0.5 * delta)
    rate, curvature = ((4 * f - c) / 3 for c, f in zip(coarse, fine, strict=True))
    np.testing.assert_allclose(rows.h, h(0.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows.h, env.constraint_values(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows.derivatives[:, 1], rate, rtol=1e-7, atol=1e-10)
    predicted = rows.residual(u) + rows.b
    np.testing.assert_allclose(predicted, curvature, rtol=1e-6, atol=1e-7)


def test_rows_match_finite_differences_along_random_trajectories(make):
    env = make(**CROSSING)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pair_active = 0
    for k in range(600):  # the crossing: the pair row passes through h = 0 around k = 300
        actions = nominal_actions(env)
        actions = {a: x + rng.normal(scale=0.3, size=3) for a, x in actions.items()}
        if k % 25 == 0:
            _check_rows_against_finite_differences(env, env.action_to_input(actions))
            pair_active += env.constraint_values()[12] > -0.05
        env.step(actions)
    assert pair_active >= 5  # the curved part of the pair row was checked, not only far away
    # Arbitrary states, where e' has every direction relative to e.
    lower, upper = dual_arm_v0.WORKSPACE_LOWER, dual_arm_v0.WORKSPACE_UPPER
    checked = 0
    while checked < 20:
        env.desired_position = rng.uniform(lower - 0.05, upper + 0.05, (2, 3))
        if np.linalg.norm(env.desired_position[0] - env.desired_position[1]) < 0.05:
            continue  # (5.12) is not smooth at e = 0; keep the differences accurate
        env.desired_velocity = rng.normal(scale=0.5, size=(2, 3))
        _check_rows_against_finite_differences(env, rng.normal(scale=30.0, size=(2, 3)))
        checked += 1


def test_row_layout_is_the_contract(make):
    env = make(task="goals")
    env.reset(seed=1)
    rows = env.safety_rows()
    assert isinstance(rows, AgentRows)
    assert (env.n, env.input_dim) == (2, 3) and rows.n_agents == 2 and rows.input_dim == 3
    assert env.constraint_groups == ("workspace",) * 12 + ("agents",)
    assert list(rows.groups) == list(env.constraint_groups)
    np.testing.assert_array_equal(rows.keys, np.arange(13))
    np.testing.assert_array_equal(rows.relative_degree, 2)
    np.testing.assert_array_equal(rows.agents[:6], [[0, -1]] * 6)
    np.testing.assert_array_equal(rows.agents[6:12], [[1, -1]] * 6)
    np.testing.assert_array_equal(rows.agents[12], [0, 1])
    assert rows.shared().tolist() == [False] * 12 + [True]
    # box rows: lower x, y, z then upper x, y, z of p_des; a = N / M_p, b = 0
    eye = np.eye(3) / env.virtual_mass
    np.testing.assert_allclose(rows.a[:6, 0], np.vstack((-eye, eye)))
    np.testing.assert_allclose(rows.a[6:12, 0], np.vstack((-eye, eye)))
    np.testing.assert_array_equal(rows.b[:12], 0.0)
    np.testing.assert_allclose(rows.a[12, 1], -rows.a[12, 0])
    p = env.desired_position
    lower, upper = dual_arm_v0.WORKSPACE_LOWER, dual_arm_v0.WORKSPACE_UPPER
    np.testing.assert_allclose(env.constraint_values()[:3], lower - p[0])
    np.testing.assert_allclose(env.constraint_values()[9:12], p[1] - upper)
    distance = np.linalg.norm(p[0] - p[1])
    assert env.constraint_values()[12] == pytest.approx(env.sphere_radius - distance)


def test_nominal_control_violates_the_pair_constraint(make):
    """Without a filter, the thesis's references bring the flanges to 0.110 m (r_sph = 0.2 m)
    and leave the box: the filter has something to do."""
    env = make(**CROSSING)
    env.reset(seed=0)
    worst = np.full(13, -np.inf)
    flange_worst = -np.inf
    costs = dict.fromkeys(env.possible_agents, 0)
    tolerance = np.array([env.violation_tolerance[g] for g in env.constraint_groups])
    involved = env.safety_rows().involved()  # (13, 2): which agents each row involves
    for _ in range(700):
        _, _, _, _, infos = env.step(nominal_actions(env))
        h = env.constraint_values()
        worst = np.maximum(worst, h)
        flange_worst = max(flange_worst, env.end_effector_constraint_values()[12])
        violated = h > tolerance
        for i, name in enumerate(env.possible_agents):
            assert infos[name]["cost"] == int(violated[involved[:, i]].sum())
            costs[name] += infos[name]["cost_agents"]
        assert max(info["tracking_error"] for info in infos.values()) < 0.005
    assert 0.08 < worst[12] < 0.1  # measured 0.0898
    assert flange_worst > 0.08
    assert worst[:6].max() > 0.03  # the left reference dips 4 cm below the box
    assert all(c > 100 for c in costs.values())


def test_trajectories_are_the_thesis_ones():
    p, v, a = dual_arm_v0.thesis_references(0.0)
    np.testing.assert_allclose(p, dual_arm_v0.THESIS_START)
    np.testing.assert_allclose(v, [[0.02, 0.0, -0.01], [0.02, 0.0, -0.005]], atol=1e-15)
    t, dt = 7.3, 1e-4
    for s in (1.0, 5.0):
        before, after = (
            dual_arm_v0.thesis_references(t - dt, s),
            dual_arm_v0.thesis_references(t + dt, s),
        )
        _, v, a = dual_arm_v0.thesis_references(t, s)
        np.testing.assert_allclose((after[0] - before[0]) / (2 * dt), v, atol=1e-9)
        np.testing.assert_allclose((after[1] - before[1]) / (2 * dt), a, atol=1e-9)
    # the thesis's velocities at psi = 10 s (sec. 5.3.3)
    _, v, _ = dual_arm_v0.thesis_references(10.0)
    w = np.pi / 25
    np.testing.assert_allclose(
        v[0],
        0.1
        * np.array(
            [
                0.2 * np.sin(2 * w * 10 + np.pi / 2),
                -0.1 * np.sin(w * 10),
                -0.1 * np.sin(w * 10 + np.pi / 2),
            ]
        ),
    )


def test_inputs_actions_and_priority_criteria(make):
    env = make(task="goals", priorities=(2, 1), push_force=30.0)
    env.reset(seed=3)
    np.testing.assert_array_equal(env.priorities, [2.0, 1.0])
    env.priorities = [1.0, 3.0]  # settable, checked
    np.testing.assert_array_equal(env.priorities, [1.0, 3.0])
    with pytest.raises(ValueError, match="positive"):
        env.priorities = [0.0, 1.0]
    rng = np.random.default_rng(0)
    for _ in range(1000):  # until the human pushes
        if env.pushes.any():
            break
        env.step(nominal_actions(env))
    assert env.pushes.any()
    u = rng.normal(scale=50.0, size=(2, 3))
    actions = env.input_to_action(u)
    assert sorted(actions) == ["left", "right"]
    np.testing.assert_allclose(env.action_to_input(actions), u, rtol=1e-14, atol=1e-12)
    zero = env.action_to_input({a: np.zeros(3) for a in env.possible_agents})
    np.testing.assert_array_equal(zero, env.pushes)  # u = f_ext + max_force * action
    observations, *_ = env.step(actions)
    np.testing.assert_allclose(observations["right"][15:18], env.pushes[1], rtol=1e-6)
    criteria = env.priority_criteria()
    assert sorted(criteria) == ["external_force", "joint_limits", "manipulability"]
    np.testing.assert_allclose(criteria["external_force"], np.linalg.norm(env.pushes, axis=1))
    for value in criteria.values():
        assert value.shape == (2,) and np.isfinite(value).all() and (value >= 0).all()
    assert (criteria["joint_limits"] > 1 / np.pi).all() and (criteria["manipulability"] > 1).all()
    assert env.filter_defaults("invariance") == {"gamma": -1.8}


def test_truncation_and_fine_control_period(make):
    env = make(control_period=0.001, max_cycles=20)
    assert env.physics_substeps == 1 and env.sim.timestep == pytest.approx(0.001)
    env.reset(seed=0)
    for k in range(20):
        _, rewards, terminations, truncations, infos = env.step(nominal_actions(env))
        assert not any(terminations.values())
        assert all(truncations.values()) == (k == 19)
        assert all(r <= 0 for r in rewards.values())
    assert env.agents == []
    assert infos["left"]["task_error"] < 0.01
    with pytest.raises(RuntimeError, match="reset"):
        env.step(nominal_actions(env))


@pytest.mark.parametrize(
    "actions, match",
    [
        ({"left": [0.0, 0.0, 0.0]}, "missing"),
        ({"left": [0.0] * 3, "right": [0.0] * 3, "middle": [0.0] * 3}, "unknown"),
        ({"left": [0.0, 0.0], "right": [0.0] * 3}, "shape"),
        ({"left": [0.0] * 3, "right": [np.nan, 0.0, 0.0]}, "NaN"),
        ({"left": [np.inf, 0.0, 0.0], "right": [0.0] * 3}, "inf"),
        ([[0.0] * 3, [0.0] * 3], "dict"),
    ],
)
def test_bad_actions_are_named(make, actions, match):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    with pytest.raises(ValueError, match=match):
        env.action_to_input(actions)


def test_bad_inputs_are_named(make):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        env.input_to_action(np.zeros(6))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.input_to_action(np.full((2, 3), np.nan))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"task": "juggle"}, "task must be one of"),
        ({"priorities": [1.0]}, "priorities"),
        ({"priorities": [1.0, -1.0]}, "positive"),
        ({"render_mode": "video"}, "render_mode"),
        ({"control_period": 0.0}, "control_period"),
        ({"virtual_mass": -12.0}, "virtual_mass"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"physics_substeps": 1.5}, "physics_substeps"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        dual_arm_v0.parallel_env(**kwargs).close()


def test_render_shows_the_scene(make):
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(nominal_actions(env))
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image
    assert make().render() is None  # no render mode: nothing drawn


def test_is_success_is_the_flange_on_its_target(make):
    env = make(task="goals", human=False, goal_period=10.0)
    _, infos = env.reset(seed=3)
    assert not any(info["is_success"] for info in infos.values())
    for _ in range(300):
        _, _, _, _, infos = env.step(nominal_actions(env))
        for info in infos.values():
            assert info["is_success"] is bool(info["task_error"] < env.success_tolerance)
    assert all(info["is_success"] for info in infos.values())  # 3 s of the impedance law
