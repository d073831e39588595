"""Training runs record what the env reported: the episode file against the env's own infos,
single-agent and multi-agent (parameter sharing), copies of a team, time limits, seeds,
run directories, normalization and checkpoints."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.utils.wrappers import BaseParallelWrapper

import safe_envs.agents.training as training
from safe_envs.agents.envs import make_env
from safe_envs.agents.parameter_sharing import shared_policy_vec_env
from safe_envs.agents.policies import load_policy
from safe_envs.agents.training import TrainConfig, train
from safe_envs.cli import main


def _rows(run) -> list[dict]:
    with (run / "episodes.csv").open() as handle:
        return list(csv.DictReader(handle))


class _SingleRecorder(gym.Wrapper):
    def __init__(self, env, log):
        super().__init__(env)
        self.log = log

    def reset(self, **kwargs):
        self.log.append([])
        return self.env.reset(**kwargs)

    def step(self, action):
        out = self.env.step(action)
        self.log[-1].append((out[1], out[4]))
        return out


class _ParallelRecorder(BaseParallelWrapper):
    def __init__(self, env, log):
        super().__init__(env)
        self.log = log

    def reset(self, seed=None, options=None):
        self.log.append([])
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        out = self.env.step(actions)
        self.log[-1].append((out[1], out[4]))
        return out


def _recording(monkeypatch, recorder):
    """Every env training makes is recorded: one list of episodes (lists of steps) per env."""
    logs: list[list] = []
    real = training.make_env

    def make(*args, **kwargs):
        logs.append([])
        return recorder(real(*args, **kwargs), logs[-1])

    monkeypatch.setattr(training, "make_env", make)
    return logs


def _expected(steps, agent=None):
    """cost sum, worst margin, last success of one recorded episode (one agent's view)."""
    infos = [info if agent is None else info[agent] for _, info in steps]
    rewards = [r if agent is None else r[agent] for r, _ in steps]
    return (
        sum(rewards),
        sum(i["cost"] for i in infos),
        max(i["constraint_margin"] for i in infos),
        infos[-1].get("is_success"),
    )


def _check(row, expected):
    episode_return, cost, margin, success = expected
    assert float(row["episode_return"]) == pytest.approx(episode_return, rel=1e-6, abs=1e-6)
    assert int(row["cost"]) == cost
    assert float(row["worst_margin"]) == pytest.approx(margin, abs=1e-9)
    assert row["success"] == ("" if success is None else str(success))


def test_single_agent_episode_file_is_the_envs_own_infos(monkeypatch, tmp_path):
    logs = _recording(monkeypatch, _SingleRecorder)
    config = TrainConfig(
        "safe_envs/SafeReach-v0",
        filter="none",
        timesteps=600,
        seed=2,
        hyperparams={"policy": "MlpPolicy", "n_envs": 1, "n_steps": 200, "batch_size": 200},
    )
    train(config, tmp_path / "run")
    (log,) = logs
    rows = _rows(tmp_path / "run")
    finished = [steps for steps in log if len(steps) == 200]
    assert len(rows) == len(finished) == 3
    assert sum(int(r["cost"]) for r in rows) > 0  # bare exploration leaves the box
    for row, steps in zip(rows, finished, strict=True):
        _check(row, _expected(steps))


@pytest.mark.parametrize("copies", [1, 2])
def test_multiagent_episode_file_is_the_envs_own_infos(monkeypatch, tmp_path, copies):
    """With parameter sharing every agent-episode is a row, and its last step's cost, margin
    and success are those of that step, not of the reset that follows it."""
    logs = _recording(monkeypatch, _ParallelRecorder)
    kwargs = {"scenario": "circle", "n": 3, "max_cycles": 40}
    config = TrainConfig(
        "safe_envs/swarm_v0",
        filter="none",
        timesteps=240 * copies,
        seed=1,
        env_kwargs=kwargs,
        hyperparams={"policy": "MlpPolicy", "n_envs": copies, "n_steps": 80, "batch_size": 80},
    )
    train(config, tmp_path / "run")
    rows = _rows(tmp_path / "run")
    assert len(logs) == copies  # every copy built by the factory, none by pickling
    by_copy = [[steps for steps in log if len(steps) == 40] for log in logs]
    agents = [f"agent_{i}" for i in range(3)]
    assert all(len(episodes) == 2 for episodes in by_copy)
    assert len(rows) == 3 * 2 * copies
    # Episodes end on the same step in every copy; rows come in slot order.
    expected = []
    for k in range(2):
        for c in range(copies):
            expected.extend(_expected(by_copy[c][k], a) for a in agents)
    for row, want in zip(rows, expected, strict=True):
        _check(row, want)


def test_last_step_infos_survive_the_reset_and_time_limits_are_marked():
    """At the step that ends an episode the vector env resets the team; the infos handed to
    the learner are still those of that step (checked key by key against what the env
    returned), with ``TimeLimit.truncated`` and the terminal observation."""
    log: list = []
    vec = shared_policy_vec_env(
        lambda: _ParallelRecorder(
            make_env("safe_envs/swarm_v0", "none", {"scenario": "circle", "n": 3, "max_cycles": 4}),
            log,
        )
    )
    try:
        vec.seed(0)
        vec.reset()
        for _ in range(4):
            vec.step_async(np.ones((3, 2)))  # all toward +x: the margins change every step
            _, _, dones, infos = vec.step_wait()
        assert dones.all() and len(log) == 2  # the episode, and the reset after it
        _, last = log[0][-1]
        for i, info in enumerate(infos):
            assert info["TimeLimit.truncated"] and "terminal_observation" in info
            env_info = last[f"agent_{i}"]
            for key in ("cost", "constraint_margin", "is_success", "distance_to_goal"):
                assert info[key] == env_info[key], key
    finally:
        vec.close()


def _train_cli(run, *extra):
    argv = ["train", "SafeCartPole-v0", "--timesteps", "600", "--run-dir", str(run)]
    return main(
        [
            *argv,
            "--set",
            "n_envs=2",
            "--set",
            "n_steps=150",
            "--set",
            "batch_size=150",
            "--no-progress",
            *extra,
        ]
    )


def test_same_seed_same_run_other_seed_other_run(tmp_path):
    for name, seed in (("a", "7"), ("b", "7"), ("c", "8")):
        assert _train_cli(tmp_path / name, "--seed", seed) == 0
    a, b, c = ((tmp_path / n / "episodes.csv").read_text() for n in "abc")
    assert a == b and a.count("\n") > 2
    assert a != c


def test_multiagent_same_seed_same_run(tmp_path):
    files = []
    for name in ("a", "b"):
        argv = ["train", "swarm_v0", "--env-kwargs", '{"n": 3, "max_cycles": 40}']
        argv += ["--timesteps", "240", "--set", "n_steps=80", "--set", "batch_size=80"]
        assert main([*argv, "--seed", "4", "--run-dir", str(tmp_path / name), "--no-progress"]) == 0
        files.append((tmp_path / name / "episodes.csv").read_text())
    assert files[0] == files[1] and files[0].count("\n") > 3


def test_a_run_directory_is_one_run(tmp_path, capsys):
    run = tmp_path / "run"
    assert _train_cli(run, "--seed", "1") == 0
    first = _rows(run)
    assert _train_cli(run, "--seed", "2") == 2
    assert "already holds a run" in capsys.readouterr().err
    assert _train_cli(run, "--seed", "2", "--overwrite") == 0
    second = _rows(run)
    assert [r["episode"] for r in second] == [str(i + 1) for i in range(len(second))]
    assert second != first
    assert json.loads((run / "metrics.json").read_text())["episodes"] == len(second)


def test_normalized_runs_act_with_vecnormalize_statistics(tmp_path):
    """The saved statistics scale observations exactly as SB3's VecNormalize did; the
    checkpoints carry their own; a model file without them is refused."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    run = tmp_path / "run"
    argv = ["--set", "normalize=true", "--checkpoint-every", "300"]
    assert _train_cli(run, *argv) == 0
    source = load_policy(run)
    stats = np.load(run / "normalization.npz")
    env = make_env("safe_envs/SafeCartPole-v0", "invariance")
    reference = VecNormalize(DummyVecEnv([lambda: make_env("safe_envs/SafeCartPole-v0")]))
    try:
        reference.obs_rms.mean, reference.obs_rms.var = stats["mean"], stats["var"]
        observation, _ = env.reset(seed=0)
        policy = source.bind(env)
        np.testing.assert_allclose(
            policy.normalize(observation), reference.normalize_obs(observation), rtol=1e-6
        )
        assert not np.allclose(policy.normalize(observation), observation)
    finally:
        env.close()
        reference.close()
    checkpoints = sorted((run / "checkpoints").glob("model_*_steps.zip"))
    assert checkpoints
    checkpoint = load_policy(checkpoints[0], env_id="SafeCartPole-v0", algo="ppo")
    assert type(checkpoint.model).__name__ == "NormalizedPolicy"
    for stale in (run / "checkpoints").glob("*vecnormalize*"):
        stale.unlink()
    with pytest.raises(ValueError, match="normalized observations"):
        load_policy(checkpoints[0], env_id="SafeCartPole-v0", algo="ppo")


def test_stochastic_evaluation_is_seeded(tmp_path):
    from safe_envs.agents.evaluation import evaluate

    run = tmp_path / "run"
    assert _train_cli(run) == 0
    returns = [
        evaluate(load_policy(run), episodes=1, seed=5, deterministic=False).summary()["return_mean"]
        for _ in range(2)
    ]
    assert returns[0] == returns[1]


def test_a_failing_run_says_failed(tmp_path, capsys):
    run = tmp_path / "run"
    assert _train_cli(run, "--set", "learning_rate=abc") == 2
    assert "bad ppo hyperparameters" in capsys.readouterr().err
    status = json.loads((run / "config.json").read_text())
    assert status["status"] == "failed" and "learning" in status["error"]
    assert not math.isnan(status["wall_time"])
