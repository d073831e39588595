"""The training vector envs: envs in worker processes step exactly as in this process, the
per-env seeds are independent of the core count, and a worker's error reaches the parent."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor

import safe_envs.agents.vector as vector
from safe_envs.agents.envs import make_env
from safe_envs.agents.vector import (
    ProcessVecEnv,
    SeededDummyVecEnv,
    WorkerError,
    env_seeds,
    worker_count,
)
from safe_envs.wrappers import SafetyFilter

ENV_ID = "safe_envs/SafeCartPole-v0"
EPISODE = 40  # short episodes: the runs below cross several auto-resets


def _filtered():
    return gym.wrappers.TimeLimit(make_env(ENV_ID, "invariance"), EPISODE)


def _same(a, b) -> bool:
    """Exact equality of infos: nested dicts, arrays (bitwise), numbers."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            np.array_equal(np.asarray(a), np.asarray(b))
            and np.asarray(a).dtype == np.asarray(b).dtype
        )
    return type(a) is type(b) and (a == b or (a != a and b != b))  # NaN equals NaN here


def test_env_seeds_are_independent_streams_whatever_the_count():
    seeds = env_seeds(3, 8)
    assert len(set(seeds)) == 8
    assert env_seeds(3, 4) == seeds[:4]  # more envs add streams, they do not move them
    assert not set(env_seeds(4, 8)) & set(seeds)  # seed + 1 shares no env (seed + idx would)
    assert env_seeds(3, 8) == seeds
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="non-negative integer"):
            env_seeds(bad, 2)


def test_one_worker_per_core_at_most_one_per_env():
    assert worker_count(8, cores=2) == 2
    assert worker_count(1, cores=16) == 1
    assert worker_count(3, cores=16) == 3
    assert worker_count(4) >= 1


@pytest.mark.parametrize(("load", "spare"), [(0.2, 4), (1.0, 4), (2.4, 3), (3.6, 1), (9.0, 1)])
def test_spare_cores_are_the_idle_ones(monkeypatch, load, spare):
    monkeypatch.setattr(vector, "usable_cores", lambda: 4)
    monkeypatch.setattr(vector.os, "getloadavg", lambda: (load, load, load))
    assert vector.spare_cores() == spare


@pytest.mark.parametrize(("load", "kind"), [(9.0, SeededDummyVecEnv), (0.0, ProcessVecEnv)])
def test_auto_uses_worker_processes_only_on_idle_cores(monkeypatch, load, kind):
    from safe_envs.agents.training import make_vec_env

    monkeypatch.setattr(vector, "usable_cores", lambda: 2)
    monkeypatch.setattr(vector.os, "getloadavg", lambda: (load, load, load))
    vec = make_vec_env(ENV_ID, "none", 3, 0, vec_env="auto")
    try:
        assert type(vec.venv) is kind
        if kind is ProcessVecEnv:
            assert len(vec.venv.processes) == 2
    finally:
        vec.close()


@pytest.mark.parametrize("workers", [1, 3])
def test_workers_step_exactly_as_one_process(workers):
    """Four filtered envs in 1 or 3 worker processes (blocks of 4 / 2+1+1) against SB3's
    DummyVecEnv with the same seeds and actions, over five episodes each: observations,
    rewards, dones, every info (the filter's report, terminal observations, time limits) and
    the reset infos are identical, bit for bit."""
    n = 4
    inside = SeededDummyVecEnv([_filtered] * n)
    apart = ProcessVecEnv([_filtered] * n, workers=workers)
    try:
        assert [len(b) for b in apart.blocks] == ([4] if workers == 1 else [2, 1, 1])
        assert inside.seed(11) == apart.seed(11) == env_seeds(11, n)
        first = inside.reset()
        np.testing.assert_array_equal(first, apart.reset())
        assert all(_same(a, b) for a, b in zip(inside.reset_infos, apart.reset_infos, strict=True))
        rng = np.random.default_rng(0)
        ends = interventions = 0
        for _ in range(5 * EPISODE):
            actions = rng.uniform(-1, 1, (n, *inside.action_space.shape)).astype(np.float32)
            obs_a, rew_a, done_a, info_a = inside.step(actions)
            obs_b, rew_b, done_b, info_b = apart.step(actions)
            np.testing.assert_array_equal(obs_a, obs_b)
            assert obs_a.dtype == obs_b.dtype and rew_a.dtype == rew_b.dtype
            np.testing.assert_array_equal(rew_a, rew_b)
            np.testing.assert_array_equal(done_a, done_b)
            assert all(_same(a, b) for a, b in zip(info_a, info_b, strict=True))
            assert all(
                _same(a, b) for a, b in zip(inside.reset_infos, apart.reset_infos, strict=True)
            )
            ends += int(done_a.sum())
            interventions += sum(bool(info["safety"]["intervened"]) for info in info_a)
        assert ends >= 5 * n  # time limits, and some falls before them
        assert interventions > 0  # the filters did work
    finally:
        inside.close()
        apart.close()


def test_attributes_and_methods_reach_the_right_env():
    """get_attr / set_attr / env_method / env_is_wrapped across the workers' blocks, answers
    in the order of the indices asked for."""
    vec = ProcessVecEnv([_filtered] * 3, workers=2)
    try:
        vec.set_attr("tag", "b", indices=[1])
        vec.set_attr("tag", "c", indices=[2])
        vec.set_attr("tag", "a", indices=[0])
        assert vec.get_attr("tag") == ["a", "b", "c"]
        assert vec.get_attr("tag", indices=[2, 0]) == ["c", "a"]
        assert vec.env_method("time_left", indices=[2, 1]) == [1.0, 1.0]
        assert vec.env_is_wrapped(SafetyFilter) == [True] * 3
        assert vec.env_is_wrapped(Monitor) == [False] * 3  # asked by name: no SB3 in workers
        assert not vec.has_attr("no_such_attribute")
        with pytest.raises(AttributeError, match="no_such_attribute"):
            vec.get_attr("no_such_attribute")
    finally:
        vec.close()


def _raises_on_build():
    raise ValueError("this env cannot be built")


def test_errors_in_workers_reach_the_parent():
    """A factory's ValueError is the parent's ValueError (bad arguments read as such); an
    env raising in a step is a WorkerError with the worker's traceback; either way every
    worker is gone after close."""
    with pytest.raises(ValueError, match="this env cannot be built"):
        ProcessVecEnv([_filtered, _raises_on_build], workers=2)
    vec = ProcessVecEnv([_filtered] * 2, workers=2)
    try:
        vec.reset()
        bad = np.full((2, *vec.action_space.shape), np.nan, dtype=np.float32)
        with pytest.raises(WorkerError, match=r"(?s)ValueError in worker 0.*Traceback"):
            vec.step(bad)
        # the workers still answer after an error
        assert vec.get_attr("control_period") == [0.02, 0.02]
    finally:
        vec.close()
    assert not any(p.is_alive() for p in vec.processes)


def test_close_while_a_step_is_under_way():
    """Ctrl-C between step_async and step_wait: close still collects the step and ends the
    workers, which have closed their envs."""
    vec = ProcessVecEnv([_filtered] * 2, workers=2)
    vec.reset()
    vec.step_async(np.zeros((2, *vec.action_space.shape), dtype=np.float32))
    vec.close()
    assert all(p.exitcode == 0 for p in vec.processes)
    vec.close()  # twice is fine
