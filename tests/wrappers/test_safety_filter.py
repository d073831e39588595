"""SafetyFilter: a Gymnasium wrapper that composes, keeps spaces, and reports what it did."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import safe_envs  # noqa: F401
from safe_envs.wrappers import SafetyFilter

POINT_MASS = "safe_envs/SafePointMass-v0"
REACH = "safe_envs/SafeReach-v0"

SAFETY_KEYS = {
    "nominal_input",
    "applied_input",
    "intervened",
    "correction_norm",
    "active_count",
    "margin",
    "feasible",
    "fallback",
    "solver",
    "solver_status",
    "path",
    "solve_time",
    "method",
}


def toward_obstacle(base, rng, k):
    d = base.obstacle_constraint.centers[0] - base.position
    return d / np.linalg.norm(d)


def test_spaces_unchanged_and_info_complete(make):
    bare = make(POINT_MASS)
    env = make(POINT_MASS, filtered=True, filter_kwargs={"record_time": True})
    assert env.action_space == bare.action_space
    assert env.observation_space == bare.observation_space
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert SAFETY_KEYS <= set(info["safety"])
    assert info["safety"]["solve_time"] > 0
    assert info["safety"]["solve_time"] == env.last_solve_time
    assert info["safety"]["method"] == "invariance"


def test_wall_clock_time_is_opt_in_and_always_an_attribute(make):
    env = make(POINT_MASS, filtered=True)
    env.reset(seed=0)
    assert env.last_solve_time is None
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["safety"]["solve_time"] is None  # infos repeat exactly by default
    assert env.last_solve_time > 0


def test_intervention_is_reported_consistently(make):
    env = make(POINT_MASS, filtered=True)
    env.reset(seed=0)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    seen = 0
    for k in range(1500):
        _, _, terminated, truncated, info = env.step(toward_obstacle(base, rng, k))
        s = info["safety"]
        correction = np.linalg.norm(s["applied_input"] - s["nominal_input"])
        assert s["correction_norm"] == pytest.approx(correction, abs=1e-12)
        assert s["intervened"] == (correction > 0)
        np.testing.assert_allclose(info["applied_input"], s["applied_input"], atol=1e-12)
        seen += s["intervened"]
        if terminated or truncated:
            env.reset()
    assert seen > 0


def test_composes_with_gymnasium_wrappers(make):
    env = gym.wrappers.RecordEpisodeStatistics(
        gym.wrappers.NormalizeObservation(SafetyFilter(gym.make(POINT_MASS)))
    )
    try:
        env.reset(seed=0)
        for _ in range(20):
            _, _, _, _, info = env.step(env.action_space.sample())
        assert "safety" in info
    finally:
        env.close()


def test_spec_rebuilds_the_wrapper_stack():
    env = SafetyFilter(gym.make(POINT_MASS, walls=False), method="cbf", mu=5.0)
    try:
        rebuilt = gym.make(env.spec)
        try:
            assert isinstance(rebuilt, SafetyFilter)
            assert rebuilt.method == "cbf" and rebuilt.settings["mu"] == 5.0
            assert not rebuilt.unwrapped.walls
        finally:
            rebuilt.close()
    finally:
        env.close()


def _make_filtered():
    return SafetyFilter(gym.make(POINT_MASS))


@pytest.mark.parametrize("vec_cls", [DummyVecEnv, SubprocVecEnv])
def test_runs_in_sb3_vector_envs(vec_cls):
    kwargs = {"start_method": "spawn"} if vec_cls is SubprocVecEnv else {}
    vec = vec_cls([_make_filtered, _make_filtered], **kwargs)
    try:
        vec.seed(0)
        vec.reset()
        for _ in range(30):
            _, _, _, infos = vec.step(np.array([vec.action_space.sample() for _ in range(2)]))
        assert all("safety" in info for info in infos)
    finally:
        vec.close()


def test_constructor_arguments_pickle():
    env = SafetyFilter(gym.make(POINT_MASS), method="invariance", gamma=-40.0)
    try:
        spec = pickle.loads(pickle.dumps(env.spec))
        assert spec.additional_wrappers[-1].kwargs["gamma"] == -40.0
    finally:
        env.close()


def test_per_group_methods_and_parameters(make):
    env = make(
        REACH,
        filtered=True,
        filter_kwargs={
            "method": {"workspace": "invariance", "hand": "cbf"},
            "gamma": {"workspace": -18.0, "hand": -10.0},
            "mu": 10.0,
        },
    )
    control = env.control
    assert control.method == ["invariance"] * 6 + ["cbf"]
    params = control._params(7)
    np.testing.assert_array_equal(params.gamma, [-18.0] * 6 + [-10.0])
    env.reset(seed=0)
    for _ in range(20):
        env.step(env.action_space.sample())


@pytest.mark.parametrize(
    ("env_id", "kwargs", "error", "match"),
    [
        (POINT_MASS, {"method": "magic"}, ValueError, "method"),
        (REACH, {"method": {"workspace": "cbf"}}, ValueError, "missing"),
        (REACH, {"gamma": {"workspace": -1.0}}, ValueError, "every constraint group"),
        (POINT_MASS, {"gama": -1.0}, TypeError, "unknown parameters"),
        (POINT_MASS, {"method": "invariance", "k0": 5.0}, TypeError, "unknown parameters"),
        (POINT_MASS, {"gamma": 1.0}, ValueError, "negative"),
        ("CartPole-v1", {}, TypeError, "safe_envs env"),
        # The torque-controlled arm cannot predict its rows, which augmented control needs.
        (
            "safe_envs/SafeReachTorque-v0",
            {"method": "augmented", "k0": 5.0},
            ValueError,
            "method='invariance' or 'cbf'",
        ),
    ],
)
def test_bad_arguments_are_named(env_id, kwargs, error, match):
    env = gym.make(env_id)
    try:
        with pytest.raises(error, match=match):
            SafetyFilter(env, **kwargs)
    finally:
        env.close()


def test_filter_is_deterministic(make, random_policy):
    infos = []
    for _ in range(2):
        env = make(POINT_MASS, filtered=True, filter_kwargs={"record_time": False})
        env.reset(seed=7)
        rng = np.random.default_rng(3)
        run = []
        for k in range(200):
            run.append(
                env.step(toward_obstacle(env.unwrapped, rng, k))[4]["safety"]["applied_input"]
            )
        infos.append(np.array(run))
    np.testing.assert_array_equal(infos[0], infos[1])


def test_continuous_time_law_overshoots_where_sampled_does_not(make, closed_loop):
    """The continuous switching law of sec. 3.1 run at the env's 50 Hz leaves the walls
    between samples; the sampled-time method of sec. 3.2.2 does not (Fig. 3.4)."""

    def at_wall(base, rng, k):
        return np.array([1.0, 1.0]) if (k // 150) % 2 == 0 else np.array([-1.0, -1.0])

    kw = {"walls": True, "obstacles": 0}
    sampled = closed_loop(make(POINT_MASS, filtered=True, **kw), at_wall, 3000)
    continuous = closed_loop(
        make(POINT_MASS, filtered=True, filter_kwargs={"sampled": False}, **kw), at_wall, 3000
    )
    assert sampled["worst"]["walls"] <= 1e-9
    assert continuous["worst"]["walls"] > 1e-4


def test_augmented_keeps_walls_with_a_continuous_input(make, closed_loop):
    """Augmented invariance control (sec. 3.2.1): with a smooth nominal input the applied
    input stays smooth; standard invariance control switches to braking in one step."""

    def bang(base, rng, k):
        phase = np.cos(2.0 * np.pi * k / 400.0)
        return np.array([phase, -phase])

    kw = {"walls": True, "obstacles": 0}
    jumps = {}
    for method in ("invariance", "augmented"):
        env = make(POINT_MASS, filtered=True, filter_kwargs={"method": method}, **kw)
        env.reset(seed=0)
        previous, largest, worst = None, 0.0, -np.inf
        for k in range(3000):
            _, _, terminated, truncated, info = env.step(bang(env.unwrapped, None, k))
            u = info["safety"]["applied_input"]
            if previous is not None:
                largest = max(largest, float(np.abs(u - previous).max()))
            previous = u
            worst = max(worst, info["constraint_margin"])
            if terminated or truncated:
                env.reset()
                previous = None
        jumps[method] = largest
        assert worst <= 1e-3, method
    # Augmented control moves the input by T u_a per step, with u_a of the order of gamma
    # (-500 m/s^3 here): braking is spread over several steps instead of one jump.
    assert jumps["augmented"] < 2.0 * 0.02 * 500.0
    assert jumps["augmented"] < 0.5 * jumps["invariance"]


def test_augmented_takes_k0():
    env = SafetyFilter(gym.make(POINT_MASS), method="augmented", k0=5.0)
    try:
        assert env.control.k0 == 5.0
    finally:
        env.close()
