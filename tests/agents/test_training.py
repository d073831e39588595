"""Training runs record what the env reported: the episode file against the env's own infos,
single-agent and multi-agent (parameter sharing), copies of a team, time limits, seeds (the
same parameters in worker processes or not), the learner's threads, budgets, run
directories, normalization, checkpoints, and SAC + HER on goal observations."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.callbacks import BaseCallback

import safe_envs.agents.evaluation as evaluation
import safe_envs.agents.training as training
from safe_envs.agents.envs import make_env
from safe_envs.agents.parameter_sharing import shared_policy_vec_env
from safe_envs.agents.policies import load_policy
from safe_envs.agents.training import TrainConfig, train
from safe_envs.cli import main
from safe_envs.envs.point_mass import SafePointMassEnv
from safe_envs.wrappers import GoalObservation, SafetyFilter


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


def _parameters(run) -> dict:
    from stable_baselines3 import PPO

    return PPO.load(run / "model.zip", device="cpu").policy.state_dict()


def test_same_seed_same_run_other_seed_other_run(tmp_path):
    """Same seed and n_envs: the same episodes and bit-identical parameters, whether the two
    copies run in two worker processes or in this one; another seed: another run."""
    runs = (("a", "7", "subproc"), ("b", "7", "subproc"), ("d", "7", "dummy"), ("c", "8", "auto"))
    for name, seed, vec in runs:
        assert _train_cli(tmp_path / name, "--seed", seed, "--vec", vec) == 0
    a, b, d, c = ((tmp_path / n / "episodes.csv").read_text() for n in "abdc")
    assert a == b == d and a.count("\n") > 2
    assert a != c
    reference = _parameters(tmp_path / "a")
    for name in "bd":
        other = _parameters(tmp_path / name)
        assert all(torch.equal(reference[k], other[k]) for k in reference)
    changed = _parameters(tmp_path / "c")
    assert not all(torch.equal(reference[k], changed[k]) for k in reference)


def test_the_learner_thread_count_is_pinned_and_restored(tmp_path):
    before = torch.get_num_threads()
    seen = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(torch.get_num_threads())
            return True

    config = TrainConfig(
        "safe_envs/SafeCartPole-v0",
        timesteps=64,
        hyperparams={"n_envs": 1, "n_steps": 64, "batch_size": 64, "torch_threads": 1},
    )
    train(config, tmp_path / "run", callbacks=[Probe()])
    assert seen and set(seen) == {1}
    assert torch.get_num_threads() == before


def test_the_budget_is_the_tomls_unless_timesteps_are_given():
    from safe_envs.agents.hyperparams import load_hyperparams

    config = TrainConfig("safe_envs/SafeReach-v0")
    assert config.timesteps == load_hyperparams("ppo", "safe_envs/SafeReach-v0")["total_timesteps"]
    assert TrainConfig("safe_envs/SafeReach-v0", timesteps=123).timesteps == 123
    assert TrainConfig("safe_envs/SafeReach-v0", hyperparams={}).timesteps == 20_000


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


class GoalPointMass(SafePointMassEnv):
    """SafePointMass-v0 with the goal interface (sparse goal reward)."""

    def achieved_goal(self):
        return self.position.copy()

    def desired_goal(self):
        return self.goal.copy()

    def goal_reward(self, achieved_goal, desired_goal, info=None):
        distance = np.linalg.norm(np.asarray(achieved_goal) - desired_goal, axis=-1)
        return -(distance > self.goal_tolerance).astype(np.float32)


def _goal_point_mass(monkeypatch):
    """Training and evaluation build GoalPointMass (50-step episodes) for every env id."""

    def make(env_id, filter_name="none", env_kwargs=None, filter_kwargs=None, **kw):
        env = gym.wrappers.TimeLimit(GoalPointMass(obstacles=1), 50)
        if filter_name != "none":
            env = SafetyFilter(env, method=filter_name, record_time=False)
        if kw.get("goal_observation", False):
            env = GoalObservation(env, reward="goal" if kw.get("goal_reward") else "env")
        return env

    monkeypatch.setattr(training, "make_env", make)
    monkeypatch.setattr(evaluation, "make_env", make)


def test_sac_with_her_trains_saves_and_evaluates_on_goal_observations(monkeypatch, tmp_path):
    """her = true: Dict observations (GoalObservation outside the filter), HerReplayBuffer,
    normalized observations per key; the episode file holds the env's own returns (not the
    goal reward the learner got); the run loads as a goal-conditioned policy whose saved
    statistics scale each key exactly as VecNormalize did, and it evaluates."""
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    _goal_point_mass(monkeypatch)
    hyperparams = {
        "n_envs": 2,
        "vec_env": "dummy",
        "her": True,
        "normalize": True,
        "learning_starts": 100,
        "batch_size": 64,
        "policy_kwargs": {"net_arch": [32, 32]},
    }
    config = TrainConfig(
        "safe_envs/SafePointMass-v0", "sac", "invariance", 300, 0, hyperparams=hyperparams
    )
    run = tmp_path / "run"
    seen = {}

    class Probe(BaseCallback):
        def _on_training_start(self) -> None:
            seen["buffer"] = type(self.model.replay_buffer)
            seen["policy"] = type(self.model.policy).__name__

        def _on_step(self) -> bool:
            return True

    result = train(config, run, callbacks=[Probe()])
    assert result.status == "complete" and result.cost == 0 and result.episodes == 6
    assert seen == {"buffer": HerReplayBuffer, "policy": "MultiInputPolicy"}
    returns = [float(r["episode_return"]) for r in _rows(run)]
    assert not all(r.is_integer() for r in returns)  # the goal reward sums to integers
    stats = np.load(run / "normalization.npz")
    assert {"mean.achieved_goal", "mean.desired_goal", "mean.observation"} <= set(stats.files)
    source = load_policy(run)
    assert source.goal_observation and type(source.model).__name__ == "NormalizedPolicy"
    env = GoalObservation(SafetyFilter(gym.wrappers.TimeLimit(GoalPointMass(obstacles=1), 50)))
    reference = VecNormalize(DummyVecEnv([lambda: env]))
    try:
        for key in ("observation", "achieved_goal", "desired_goal"):
            reference.obs_rms[key].mean = stats[f"mean.{key}"]
            reference.obs_rms[key].var = stats[f"var.{key}"]
        observation, _ = env.reset(seed=3)
        observation, *_ = env.step(np.ones(2, dtype=np.float32))
        scaled = source.model.normalize(observation)
        expected = reference.normalize_obs(observation)
        for key in scaled:
            np.testing.assert_allclose(scaled[key], expected[key], rtol=1e-6)
            assert not np.allclose(scaled[key], observation[key])
    finally:
        reference.close()
    summary = evaluation.evaluate(source, episodes=1).summary()
    assert summary["episodes"] == 1 and summary["violations"] == 0


def test_her_needs_an_off_policy_algorithm_and_a_single_agent_env():
    """(Every packaged single-agent env has the goal interface; the wrapper's refusal of an
    env without it is tested in tests/wrappers/test_goal_observation.py.)"""
    with pytest.raises(ValueError, match="her needs an off-policy algorithm"):
        TrainConfig("safe_envs/SafeReach-v0", "ppo", hyperparams={"her": True})
    with pytest.raises(ValueError, match="single-agent"):
        TrainConfig("safe_envs/swarm_v0", "sac", hyperparams={"her": True})


def test_normalized_rewards_are_for_on_policy_learners_by_default():
    from safe_envs.agents.training import normalization_flags

    assert normalization_flags({"normalize": True}, "ppo") == (True, True)
    assert normalization_flags({"normalize": True}, "sac") == (True, False)
    assert normalization_flags({"normalize": True, "normalize_reward": True}, "td3") == (
        True,
        True,
    )
    assert normalization_flags({}, "ppo") == (False, False)
