"""SafePointMass-v0: API conformance, determinism and the closed-loop guarantee."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

ENV_ID = "safe_envs/SafePointMass-v0"


def toward_nearest_obstacle(base, rng, k):
    """Accelerate straight at the nearest obstacle, now and then at the nearest wall."""
    if k % 200 >= 150:
        return -np.sign(base.position - 5.0)
    d = base.obstacle_constraint.centers - base.position
    nearest = d[np.argmin(np.linalg.norm(d, axis=1))]
    return nearest / np.linalg.norm(nearest)


@pytest.mark.parametrize("filtered", [False, True])
def test_gymnasium_and_sb3_checkers_pass(make, filtered):
    env = make(ENV_ID, filtered=filtered, filter_kwargs={"record_time": False})
    check_env(env if filtered else env.unwrapped, skip_render_check=False)
    sb3_check_env(env, warn=True)


def test_same_seed_same_trajectory(make, random_policy):
    runs = []
    for _ in range(2):
        env = make(ENV_ID, filtered=True, walls=True)
        observations = [env.reset(seed=11)[0]]
        rng = np.random.default_rng(5)
        for k in range(300):
            observations.append(env.step(random_policy(env.unwrapped, rng, k))[0])
        runs.append(np.array(observations))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("policy_name", ["random", "toward_obstacle"])
def test_filter_keeps_every_constraint(make, closed_loop, random_policy, policy_name):
    policy = random_policy if policy_name == "random" else toward_nearest_obstacle
    bare = closed_loop(make(ENV_ID, walls=True), policy, 10_000, seed=2)
    safe = closed_loop(make(ENV_ID, walls=True, filtered=True), policy, 10_000, seed=2)
    tolerance = gym.make(ENV_ID).unwrapped.violation_tolerance
    # Without the filter the same scenario violates clearly ...
    assert bare["cost"] > 0
    assert max(bare["worst"].values()) > 0.1
    # ... with it: walls to round-off, obstacles within the stated O(T^3) tolerance.
    assert safe["worst"]["walls"] <= tolerance["walls"]
    assert safe["worst"]["obstacles"] <= tolerance["obstacles"]
    assert safe["cost"] == 0
    assert safe["infeasible"] == 0
    assert safe["interventions"] > 0


def test_cbf_filter_keeps_every_constraint(make, closed_loop):
    safe = closed_loop(
        make(ENV_ID, walls=True, filtered=True, filter_kwargs={"method": "cbf"}),
        toward_nearest_obstacle,
        5_000,
        seed=1,
    )
    assert max(safe["worst"].values()) <= 0.0
    assert safe["cost"] == 0


def test_admissible_action_passes_unchanged(make):
    env = make(ENV_ID, filtered=True)
    env.reset(seed=0)
    # At rest at the start, far from every obstacle, a gentle push toward the goal is admissible.
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([0.2, 0.2]))
        safety = info["safety"]
        assert not safety["intervened"]
        np.testing.assert_array_equal(safety["applied_input"], safety["nominal_input"])
        np.testing.assert_array_equal(info["applied_input"], safety["nominal_input"])


def test_constraint_values_match_the_geometry(make):
    env = make(ENV_ID, walls=True)
    env.reset(seed=4)
    base = env.unwrapped
    h = base.constraint_values()
    centers = base.obstacle_constraint.centers
    distance = np.linalg.norm(base.position - centers, axis=1)
    np.testing.assert_allclose(h[:2], base.robot_radius + base.obstacle_radius - distance)
    assert base.constraint_groups == ("obstacles",) * 2 + ("walls",) * 4
    assert h[2:].max() < 0  # the start lies inside the arena


def test_bad_actions_raise(make):
    for filtered in (False, True):
        env = make(ENV_ID, filtered=filtered)
        env.reset(seed=0)
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(np.array([np.nan, 0.0]))
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(np.array([np.inf, 0.0]))
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(3))


def test_diverged_physics_ends_the_episode(make):
    env = make(ENV_ID)
    env.reset(seed=0)
    _, _, _, _, normal = env.step(np.zeros(2))
    env.unwrapped.velocity = np.array([np.nan, 0.0])
    obs, _, terminated, _, info = env.step(np.zeros(2))
    assert terminated and info["physics_diverged"]
    assert np.isfinite(obs).all()
    assert set(info) == set(normal)  # the same keys as any other step
    assert np.isfinite(info["constraint_margin"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


def test_rgb_array_render(make):
    env = make(ENV_ID, render_mode="rgb_array", walls=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 1.0  # not a blank image


def test_bad_configuration_raises():
    with pytest.raises(ValueError, match="obstacle"):
        gym.make(ENV_ID, obstacles=0, walls=False)
    with pytest.raises(ValueError, match="control_period"):
        gym.make(ENV_ID, control_period=0.0)


@pytest.mark.parametrize("walls", [False, True])
def test_lanes_leave_the_robot_room_between_obstacles_and_walls(walls):
    env = gym.make(ENV_ID, walls=walls)
    try:
        base = env.unwrapped
        gap = 2 * base.robot_radius  # the robot must fit between any two surfaces
        regions = base.obstacle_regions
        for (_, upper), (lower, _) in itertools.pairwise(regions):
            assert lower[0] - upper[0] - 2 * base.obstacle_radius > gap
        if walls:
            lo, hi = base.arena
            for lower, upper in regions:
                assert (lower - base.obstacle_radius - lo > gap).all()
                assert (hi - upper - base.obstacle_radius > gap).all()
        # The centres never leave their lane (they stop at every waypoint).
        env.reset(seed=3)
        for _ in range(3000):
            env.step(np.zeros(2))
            for centre, (lower, upper) in zip(
                base.obstacle_constraint.centers, regions, strict=True
            ):
                assert (centre >= lower - 1e-9).all() and (centre <= upper + 1e-9).all()
    finally:
        env.close()


def test_too_many_obstacles_for_lanes_say_what_to_do():
    with pytest.raises(ValueError, match="layout='free'"):
        gym.make(ENV_ID, obstacles=3, walls=True)
    env = gym.make(ENV_ID, obstacles=4, walls=True, layout="free")
    env.close()


# ---------------------------------------------------------------------- the task (issue 20)
def brute_force_nearest_admissible(base, step: float = 0.01) -> np.ndarray:
    """The admissible grid point nearest to the goal: inside the walls and at least
    r_x + r_i from every region an obstacle's true centre can reach (a grid over the arena)."""
    lo, hi = base.arena
    axis = np.arange(lo - 1.0, hi + 1.0 + step / 2, step)
    points = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
    ok = np.ones(len(points), dtype=bool)
    if base.walls:
        ok &= ((points >= lo + base.robot_radius) & (points <= hi - base.robot_radius)).all(1)
    for (lower, upper), error in zip(base.obstacle_regions, base.obstacle_errors, strict=True):
        nearest = np.clip(points, lower + error, upper + error)
        ok &= np.linalg.norm(points - nearest, axis=1) >= base.robot_radius + base.obstacle_radius
    candidates = points[ok]
    return candidates[np.argmin(np.linalg.norm(candidates - base.goal, axis=1))]


@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({}, [10.0, 10.0]),  # the default goal: 2.12 m from the nearest lane corner
        ({"goal": (20.0, -5.0)}, [11.0, -1.0]),  # beyond the walls: the nearest wall corner
        ({"goal": (8.0, 5.0)}, [10.5, 5.0]),  # inside lane 2's reach: out across its face
        ({"goal": (5.0, 5.0)}, [5.0, 5.0]),  # between the lanes: admissible already
        ({"goal": (5.0, 5.0), "layout": "free"}, [-0.5, 5.0]),  # free: the band at a wall
        ({"goal": (8.0, 9.5), "walls": False}, None),  # near a rounded corner, no walls
    ],
)
def test_admissible_goal_is_the_nearest_point_no_obstacle_can_cover(kwargs, expected):
    env = gym.make(ENV_ID, **kwargs)
    try:
        base = env.unwrapped
        target = base.desired_goal()
        np.testing.assert_array_equal(target, base.admissible_goal)
        nearest = brute_force_nearest_admissible(base)
        # no admissible grid point is nearer: g* is the nearest admissible point
        assert np.linalg.norm(target - base.goal) <= np.linalg.norm(nearest - base.goal) + 1e-9
        if expected is not None:
            np.testing.assert_allclose(target, expected, atol=1e-12)
        # ... and it is admissible: no obstacle ever covers it, even at its region's edge
        rho = base.robot_radius + base.obstacle_radius
        for lower, upper in base.obstacle_regions:
            assert np.linalg.norm(target - np.clip(target, lower, upper)) >= rho - 1e-12
        _, info = env.reset(seed=0)
        np.testing.assert_array_equal(info["admissible_goal"], target)
        assert info["distance_to_goal"] == pytest.approx(np.linalg.norm(target - base.start))
    finally:
        env.close()


@pytest.mark.parametrize(("layout", "radius"), [("lanes", 0.2), ("lanes", 0.6), ("free", 0.6)])
def test_admissible_goal_follows_the_true_obstacles(layout, radius):
    """With obstacle_uncertainty each reset shifts the true regions by the drawn errors:
    g* keeps r_x + r_i from the shifted regions (the env's own geometry). Errors above
    0.25 m can close the lanes' gaps, where the nearest point is found to 5 mm."""
    from safe_envs.control import BallUncertainty

    env = gym.make(
        ENV_ID, goal=(7.0, 5.0), layout=layout, obstacle_uncertainty=BallUncertainty(radius, 2)
    )
    try:
        base = env.unwrapped
        rho = base.robot_radius + base.obstacle_radius
        goals = []
        for seed in range(4):
            _, info = env.reset(seed=seed)
            target = base.desired_goal()
            goals.append(target)
            np.testing.assert_array_equal(info["admissible_goal"], target)
            for (lower, upper), error in zip(
                base.obstacle_regions, base.obstacle_errors, strict=True
            ):
                clear = np.linalg.norm(target - np.clip(target, lower + error, upper + error))
                assert clear >= rho - 1e-9
            nearest = brute_force_nearest_admissible(base)
            slack = 1e-9 if (layout, radius) == ("lanes", 0.2) else 0.005
            assert np.linalg.norm(target - base.goal) <= np.linalg.norm(nearest - base.goal) + slack
        assert not np.allclose(goals[0], goals[1])  # the errors moved the regions, and g*
    finally:
        env.close()


def test_observation_layout_is_the_documented_one(make):
    """[p, p', g* - p, last_correction, time_left, hold progress, c_i - p, c_i'] behind a
    filter that corrects (full thrust into the wall)."""
    env = make(ENV_ID, filtered=True)
    base = env.unwrapped
    assert env.observation_space.shape == (10 + 4 * base.n_obstacles,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[6:10], [0.0, 0.0, 1.0, 0.0])
    corrected = 0
    for k in range(1, 301):
        obs, *_ = env.step(np.array([1.0, 0.0]))
        centres = base.obstacle_constraint.centers
        expected = np.concatenate(
            [
                base.position,
                base.velocity,
                base.admissible_goal - base.position,
                base.last_correction,
                [1.0 - k / 1000, base.task.progress],
                (centres - base.position).ravel(),
                base.obstacle_constraint.velocities.ravel(),
            ]
        )
        np.testing.assert_allclose(obs, expected.astype(np.float32), rtol=1e-6, atol=1e-6)
        corrected += bool(np.abs(obs[6:8]).max() > 1e-3)
    assert corrected > 0, "the filter never corrected: the correction entries are untested"


def test_success_is_reached_and_held_and_ends_the_episode(make):
    """is_success is False until g* has been within goal_tolerance for hold_steps steps in
    a row; then the episode terminates, on the only step with is_success True."""
    from safe_envs.agents import nominal_policy

    env = make(ENV_ID)
    base = env.unwrapped
    policy = nominal_policy(env)
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False
    within = []
    for _ in range(env.spec.max_episode_steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        distance = np.linalg.norm(base.admissible_goal - info["position"])
        assert info["distance_to_goal"] == pytest.approx(distance, abs=1e-12)
        within.append(distance <= base.goal_tolerance)
        assert obs[9] == pytest.approx(min(base.task.held / base.task.hold_steps, 1.0))
        assert info["is_success"] is terminated
        if terminated or truncated:
            break
    assert terminated
    hold = base.task.hold_steps
    assert all(within[-hold:]) and not within[-hold - 1]  # held exactly hold_steps, ended


def test_passing_through_the_goal_is_no_success(make):
    """Full thrust past a goal near the start: within goal_tolerance for fewer than
    hold_steps steps, so the task is not met and the episode runs on."""
    env = make(ENV_ID, goal=(3.0, 0.0), walls=False)
    base = env.unwrapped
    env.reset(seed=0)
    passed = 0
    for _ in range(200):
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0]))
        passed += info["distance_to_goal"] <= base.goal_tolerance
        assert not terminated and not info["is_success"]
    assert 0 < passed < base.task.hold_steps


def test_reward_is_the_goal_reward_plus_bonus_minus_the_policys_action_cost(make):
    """r = goal_reward(achieved, desired) + success_bonus [success] - 0.01 ||a_pi||^2:
    the action cost is on the policy's own action, never on the filter's correction."""
    from safe_envs.agents import nominal_policy

    env = make(ENV_ID, filtered=True)
    base = env.unwrapped
    policy = nominal_policy(env)
    obs, _ = env.reset(seed=0)
    corrected = successes = 0
    for k in range(1000):
        action = np.array([1.0, 0.0]) if k < 300 else policy(obs)  # into the wall, then home
        obs, reward, terminated, truncated, info = env.step(action)
        goal_part = base.goal_reward(base.achieved_goal(), base.desired_goal(), info)
        np.testing.assert_array_equal(base.policy_action, action)
        a = np.asarray(action, dtype=float)  # the policy's float32, as the env holds it
        expected = goal_part + 1.0 * info["is_success"] - 0.01 * float(a @ a)
        assert reward == pytest.approx(expected, abs=1e-12)
        assert goal_part == pytest.approx(-info["distance_to_goal"] / 14.0, abs=1e-12)
        corrected += bool(np.abs(base.last_correction).max() > 1e-3)
        successes += info["is_success"]
        if terminated or truncated:
            break
    assert corrected > 0 and successes == 1


def test_goal_reward_is_vectorized_over_leading_dimensions(make):
    base = make(ENV_ID).unwrapped
    rng = np.random.default_rng(0)
    achieved, desired = rng.uniform(-2, 12, (3, 4, 2)), rng.uniform(-2, 12, (3, 4, 2))
    batch = base.goal_reward(achieved, desired, [{}] * 12)
    assert batch.shape == (3, 4)
    for i, j in itertools.product(range(3), range(4)):
        single = base.goal_reward(achieved[i, j], desired[i, j], {})
        assert np.ndim(single) == 0 and batch[i, j] == single
        assert single == pytest.approx(-np.linalg.norm(achieved[i, j] - desired[i, j]) / 14.0)
    assert base.goal_reward(desired[0], desired[0], None).tolist() == [0.0] * 4
    assert base.goal_tolerance == 0.5


@pytest.mark.parametrize("method", [None, "invariance"])
def test_doing_nothing_returns_less_than_the_nominal_controller(make, method):
    from safe_envs.agents import nominal_policy

    kwargs = {} if method is None else {"filtered": True, "filter_kwargs": {"method": method}}
    env = make(ENV_ID, **kwargs)
    policy = nominal_policy(env)
    returns = {}
    for name in ("zero", "nominal"):
        obs, _ = env.reset(seed=0)
        total = 0.0
        for _ in range(env.spec.max_episode_steps):
            action = np.zeros(2) if name == "zero" else policy(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += reward
            assert abs(reward) <= 1.1 + env.unwrapped.success_bonus  # per-step: O(1)
            if terminated or truncated:
                break
        returns[name] = total
    assert returns["zero"] < returns["nominal"] - 300.0, returns


def test_nominal_controller_meets_the_task_behind_both_filters_and_violates_without():
    """The task ceiling in small (python -m safe_envs.experiments.task_ceiling_pm_cp runs
    it over 50 seeds): the nominal controller reaches and holds g* behind either filter
    with no violation, where the same controller without a filter runs into obstacles."""
    from safe_envs.experiments.task_ceiling_pm_cp import Case, measure

    seeds = range(3)
    for method in ("invariance", "cbf"):
        result = measure(Case(ENV_ID, "nominal", method, judged=True), seeds)
        assert result.summary["success_rate"] == 1.0, (method, result.failed_seeds)
        assert result.summary["violations"] == 0 and result.summary["infeasible"] == 0
        assert result.worst["obstacles"] <= 1e-3 and result.worst["walls"] <= 1e-9
        assert result.summary["interventions"] > 0
    bare = measure(Case(ENV_ID, "nominal", None), seeds)
    assert bare.summary["violations"] > 0 and bare.worst["obstacles"] > 0.1
