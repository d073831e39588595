"""SafetyFilter on envs whose obstacle / hand positions are uncertain (thesis ch. 4).

The env draws a constant error per episode; the filter is told the nominal geometry and the
uncertainty model. Each guarantee is tested in closed loop against the same runs with the
uncertainty ignored (``satisfaction="nominal"``), which do violate.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from safe_envs.control import BallUncertainty, GaussianUncertainty, RadialUncertainty
from safe_envs.control.satisfaction import Probabilistic, Scenario
from safe_envs.wrappers import SafetyFilter

POINT_MASS = "safe_envs/SafePointMass-v0"
REACH = "safe_envs/SafeReach-v0"


def seek_obstacle(base, rng, k):
    """Drive at the nearest nominal obstacle centre (what the robot observes)."""
    d = base.obstacle_estimate.centers - base.position
    j = int(np.argmin(np.linalg.norm(d, axis=1)))
    return np.clip(d[j] / np.linalg.norm(d[j]) - 0.5 * base.velocity, -1.0, 1.0)


def seek_hand(base, rng, k):
    """Push the virtual mass at the tracked hand centre, with some damping."""
    d = base.hand_estimate.centers[0] - base.desired_position
    return np.clip(3.0 * d / max(np.linalg.norm(d), 1e-9) - 2.0 * base.desired_velocity, -1, 1)


def test_robust_point_mass_keeps_true_obstacles(make, closed_loop):
    """6 seeds x 3 episodes of 400 steps: 18 error draws per obstacle."""
    kwargs = dict(obstacle_uncertainty=BallUncertainty(0.25, 2), max_episode_steps=400)
    violating = []
    for seed in range(6):
        robust = closed_loop(make(POINT_MASS, True, {}, **kwargs), seek_obstacle, 1200, seed)
        assert robust["worst"]["obstacles"] <= 1e-3, seed  # the env's tolerance (O(T^3))
        assert robust["worst"]["walls"] <= 1e-9
        assert robust["infeasible"] == 0 and robust["cost"] == 0
        nominal = closed_loop(
            make(POINT_MASS, True, {"satisfaction": "nominal"}, **kwargs),
            seek_obstacle,
            1200,
            seed,
        )
        violating.append(nominal["worst"]["obstacles"])
    # Told only the nominal centres, the same policy runs into the true obstacles.
    assert sum(v > 1e-3 for v in violating) >= 4 and max(violating) > 0.05, violating


@pytest.mark.parametrize("satisfaction", ["robust", "scenario"])
def test_reach_keeps_the_true_hand(make, closed_loop, satisfaction):
    kwargs = dict(hand_uncertainty=BallUncertainty(0.04, 3), max_episode_steps=300)
    worst_nominal = -np.inf
    for seed in range(3):
        filtered = {"satisfaction": satisfaction}
        run = closed_loop(make(REACH, True, filtered, **kwargs), seek_hand, 600, seed)
        assert run["worst"]["hand"] <= 1e-3, (seed, run)
        assert run["worst"]["workspace"] <= 1e-9
        assert run["infeasible"] == 0
        nominal = closed_loop(
            make(REACH, True, {"satisfaction": "nominal"}, **kwargs), seek_hand, 600, seed
        )
        worst_nominal = max(worst_nominal, nominal["worst"]["hand"])
    assert worst_nominal > 5e-3


def test_default_env_is_exact_and_unchanged(make):
    """Without an uncertainty option the env has no uncertain groups and the rows are those
    of the true geometry; the same seed gives the same observations as before the option."""
    env = make(POINT_MASS)
    base = env.unwrapped
    env.reset(seed=3)
    assert base.uncertainty == {}
    assert base.obstacle_estimate is base.obstacle_constraint
    with pytest.raises(ValueError, match="needs an env with uncertain constraints"):
        SafetyFilter(make(POINT_MASS), satisfaction="robust")


def test_true_centre_is_nominal_plus_a_constant_error(make):
    env = make(POINT_MASS, obstacle_uncertainty=RadialUncertainty(0.5, 5.0))
    base = env.unwrapped
    env.reset(seed=1)
    error = base.obstacle_errors.copy()
    assert (np.linalg.norm(error, axis=1) <= 0.5).all() and np.abs(error).max() > 0
    for _ in range(30):
        obs, *_ = env.step(np.zeros(2))
        np.testing.assert_allclose(
            base.obstacle_constraint.centers, base.obstacle_estimate.centers + error
        )
        # The observation carries the nominal centres (the sensor's view).
        np.testing.assert_allclose(
            obs[10:14], (base.obstacle_estimate.centers - base.position).ravel(), atol=1e-5
        )
    env.reset(seed=1)
    np.testing.assert_array_equal(base.obstacle_errors, error)  # same seed, same error


def test_satisfaction_types_reach_the_rows(make):
    model = RadialUncertainty(0.5, 1.0)
    env = make(POINT_MASS, obstacle_uncertainty=model)
    for satisfaction, rows_expected in (
        ("robust", 2 + 4),
        (Probabilistic(0.9), 2 + 4),
        (Scenario(0.9, 0.1), 2 * 87 + 4),
    ):
        wrapped = SafetyFilter(env, satisfaction=satisfaction, record_time=False)
        wrapped.reset(seed=0)
        _, _, _, _, info = wrapped.step(np.zeros(2))
        rows = env.unwrapped.safety_rows(wrapped._uncertain)
        assert rows.count == rows_expected
        name = satisfaction if isinstance(satisfaction, str) else satisfaction.name
        assert info["safety"]["satisfaction"] == {"obstacles": name}
        if name != "scenario":
            bound = rows.uncertainty.derivative_max[:2, 0]
            expected = model.bound if name == "robust" else model.radius(0.9)
            np.testing.assert_allclose(bound, expected)


def test_scenarios_are_redrawn_at_reset_and_repeat_with_the_seed(make):
    env = make(POINT_MASS, obstacle_uncertainty=RadialUncertainty(0.5, 1.0))
    wrapped = SafetyFilter(env, satisfaction="scenario", record_time=False)
    wrapped.reset(seed=5)
    first = wrapped._uncertain["obstacles"].offsets.copy()
    wrapped.reset()
    second = wrapped._uncertain["obstacles"].offsets.copy()
    wrapped.reset(seed=5)
    np.testing.assert_array_equal(wrapped._uncertain["obstacles"].offsets, first)
    assert not np.array_equal(first, second)

    def trajectory():
        wrapped.reset(seed=11)
        return [wrapped.step(np.array([0.8, 0.6]))[0] for _ in range(100)]

    np.testing.assert_array_equal(trajectory(), trajectory())


def test_unbounded_model_needs_probabilistic_or_scenario(make):
    env = make(POINT_MASS, obstacle_uncertainty=GaussianUncertainty(0.01 * np.eye(2)))
    with pytest.raises(ValueError, match="unbounded"):
        SafetyFilter(env)
    wrapped = SafetyFilter(env, satisfaction={"obstacles": "probabilistic"}, p=0.95)
    wrapped.reset(seed=0)
    rows = env.unwrapped.safety_rows(wrapped._uncertain)
    np.testing.assert_allclose(rows.uncertainty.derivative_max[:2, 0], 0.1 * np.sqrt(5.991), 1e-3)


@pytest.mark.parametrize(
    "kwargs, filter_kwargs, match",
    [
        ({"obstacle_uncertainty": BallUncertainty(0.1, 3)}, None, "2-dimensional"),
        ({"obstacle_uncertainty": 0.1}, None, "uncertainty model"),
        ({"obstacle_uncertainty": BallUncertainty(0.1, 2)}, {"satisfaction": "best"}, "one of"),
        (
            {"obstacle_uncertainty": BallUncertainty(0.1, 2)},
            {"satisfaction": {"walls": "robust"}},
            "not uncertain",
        ),
        (
            {"obstacle_uncertainty": BallUncertainty(0.1, 2)},
            {"method": "augmented"},
            "augmented",
        ),
    ],
)
def test_bad_uncertainty_options_are_named(kwargs, filter_kwargs, match):
    with pytest.raises(ValueError, match=match):
        env = gym.make(POINT_MASS, **kwargs)
        try:
            SafetyFilter(env, **(filter_kwargs or {}))
        finally:
            env.close()


def test_cbf_with_robust_obstacles(make, closed_loop):
    """Robust CBF control (4.18): the true obstacles are kept. Its conditions are more
    conservative than the exact CBF's, and near a wall the exact wall CBF can then conflict
    with the braking they demand (measured: 1 step in 3600); such steps are reported and
    use a fallback."""
    kwargs = dict(obstacle_uncertainty=BallUncertainty(0.25, 2), max_episode_steps=400)
    infeasible = 0
    for seed in range(3):
        run = closed_loop(
            make(POINT_MASS, True, {"method": "cbf"}, **kwargs), seek_obstacle, 1200, seed
        )
        assert run["worst"]["obstacles"] <= 1e-3
        assert run["fallbacks"] == run["infeasible"]
        infeasible += run["infeasible"]
    assert infeasible <= 5


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        (POINT_MASS, {"obstacle_uncertainty": RadialUncertainty(0.5, 5.0)}),
        (REACH, {"hand_uncertainty": BallUncertainty(0.03, 3)}),
    ],
)
@pytest.mark.parametrize("satisfaction", ["robust", "scenario"])
def test_checkers_pass_with_uncertainty(make, env_id, kwargs, satisfaction):
    from gymnasium.utils.env_checker import check_env

    filter_kwargs = {"record_time": False, "satisfaction": satisfaction}
    env = make(env_id, filtered=True, filter_kwargs=filter_kwargs, **kwargs)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)
