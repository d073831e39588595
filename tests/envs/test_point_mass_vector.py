"""The natively vectorized SafePointMass-v0 (vector_entry_point): the trajectories, rewards
and infos of SyncVectorEnv over the single env (behind its SafetyFilter), bit for bit, and the
filter's guarantee in closed loop."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.envs.point_mass_vector import SafePointMassVectorEnv
from safe_envs.wrappers import SafetyFilter

ID = "safe_envs/SafePointMass-v0"


def sync(filter_name: str, n: int, horizon: int) -> Any:
    wrappers = [] if filter_name == "none" else [lambda env: SafetyFilter(env, method=filter_name)]
    return gym.make_vec(
        ID, num_envs=n, vectorization_mode="sync", wrappers=wrappers, max_episode_steps=horizon
    )


def native(filter_name: str, n: int, horizon: int, **kwargs: Any) -> Any:
    return gym.make_vec(
        ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        filter=filter_name,
        max_episode_steps=horizon,
        **kwargs,
    )


def pushes(n: int, steps: int, seed: int = 1) -> list[np.ndarray]:
    """Saturated pushes, redrawn every 40 steps, with noise: the filters intervene."""
    rng = np.random.default_rng(seed)
    out, push = [], rng.choice([-4.0, 4.0], (n, 2))
    for t in range(steps):
        if t % 40 == 0:
            push = rng.choice([-4.0, 4.0], (n, 2))
        out.append(push + rng.uniform(-1.0, 1.0, (n, 2)))
    return out


def run(env: Any, actions: list[np.ndarray], seed: int = 7) -> list[Any]:
    out = [env.reset(seed=seed)]
    for action in actions:
        out.append(env.step(action))
    env.close()
    return out


def assert_same(a: Any, b: Any, path: str = "") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, tuple | list):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, (path, a.dtype, b.dtype)
        if a.dtype == object:
            assert a.tolist() == b.tolist(), path
        else:
            assert np.array_equal(a, b), (path, a, b)


@pytest.mark.parametrize("filter_name", ["none", "invariance", "cbf"])
def test_the_native_vector_env_is_sync_vector_env_of_the_single_env_bit_for_bit(filter_name):
    actions = pushes(3, 160)
    reference = run(sync(filter_name, 3, 60), actions)
    assert_same(reference, run(native(filter_name, 3, 60), actions))
    assert sum(int((s[2] | s[3]).any()) for s in reference[1:]) >= 2  # auto-resets ran
    if filter_name != "none":
        assert sum(int(s[4]["safety"]["intervened"].sum()) for s in reference[1:]) > 50


def test_it_is_the_default_vectorization_of_the_id_and_seeds_like_sync():
    env = gym.make_vec(ID, num_envs=2)
    assert isinstance(env.unwrapped, SafePointMassVectorEnv)
    first, _ = env.reset(seed=[3, 4])
    again, _ = native("none", 2, 1000).reset(seed=3)
    np.testing.assert_array_equal(first, again)  # env i of seed s is seeded s + i
    env.close()


def test_behind_the_filter_no_constraint_is_violated_while_the_bare_envs_are():
    """Closed loop, saturated pushes toward walls and obstacles, 16 envs x 600 steps."""
    actions = pushes(16, 600, seed=11)
    costs = {}
    for name in ("none", "invariance"):
        steps = run(native(name, 16, 1000), actions, seed=5)
        costs[name] = sum(int(s[4]["cost"].sum()) for s in steps[1:])
    assert costs["invariance"] == 0
    assert costs["none"] > 100


def test_bad_arguments_and_actions_are_refused_by_name():
    with pytest.raises(ValueError, match="filter must be one of"):
        native("augmented", 2, 10)
    with pytest.raises(ValueError, match="render_mode"):
        native("none", 2, 10, render_mode="rgb_array")
    with pytest.raises(ValueError, match="need a filter"):
        native("none", 2, 10, filter_kwargs={"gamma": -3.0})
    with pytest.raises(ValueError, match="vector env's own argument 'filter'"):
        native("cbf", 2, 10, filter_kwargs={"method": "invariance"})
    with pytest.raises(ValueError, match="gamma"):
        native("invariance", 2, 10, filter_kwargs={"gamma": 3.0})
    env = native("invariance", 2, 10)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 2)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"actions\[1\] contains NaN"):
        env.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"actions\[0\].*max_action"):
        env.step(np.array([[11.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2, 3])
