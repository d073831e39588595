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


def test_is_success_is_arrival_and_ends_the_episode(make):
    """``is_success`` becomes True on the step that terminates the episode (within
    goal_tolerance), not before; ``distance_to_goal`` is the distance after the step."""
    from safe_envs.agents import nominal_policy

    env = make(ENV_ID)
    base = env.unwrapped
    policy = nominal_policy(env)
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False
    for _ in range(env.spec.max_episode_steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        distance = np.linalg.norm(base.goal - info["position"])
        assert info["distance_to_goal"] == pytest.approx(distance, abs=1e-12)
        assert info["is_success"] is terminated
        if terminated or truncated:
            break
    assert terminated and info["distance_to_goal"] < base.goal_tolerance
