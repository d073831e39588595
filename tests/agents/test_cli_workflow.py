"""train -> evaluate -> render from the CLI, for one single-agent and one multi-agent env.

The runs are tiny (a few hundred steps); what is checked is the workflow: the files each
command writes, and that the numbers in them are the env's own (violations = the sum of
``info["cost"]`` of a replay with the same seeds).
"""

from __future__ import annotations

import csv
import json

import imageio.v2 as imageio
import pytest

from safe_envs.agents.envs import make_env
from safe_envs.agents.policies import act, act_all, load_policy
from safe_envs.cli import main

# one xdist worker runs this file (module fixture computed once)
pytestmark = pytest.mark.xdist_group("cli_workflow")

SINGLE = "safe_envs/SafeReach-v0"
MULTI = "safe_envs/swarm_v0"
SWARM_KWARGS = '{"scenario": "random", "n": 4, "max_cycles": 120}'


def _episodes(run) -> list[dict]:
    with (run / "episodes.csv").open() as handle:
        return list(csv.DictReader(handle))


def _replay_cost(env_id, spec, filter_name, seeds, env_kwargs=None) -> int:
    """Sum of info["cost"] over episodes with these seeds, stepped here, not by evaluate."""
    source = load_policy(spec, env_id=env_id)
    env = make_env(env_id, filter_name, env_kwargs)
    total = 0
    try:
        policy = source.bind(env)
        for seed in seeds:
            if hasattr(env, "possible_agents"):
                observations, _ = env.reset(seed=seed)
                while env.agents:
                    observations, _, _, _, infos = env.step(act_all(policy, observations))
                    total += sum(info["cost"] for info in infos.values())
            else:
                observation, _ = env.reset(seed=seed)
                done = False
                while not done:
                    observation, _, terminated, truncated, info = env.step(act(policy, observation))
                    total += info["cost"]
                    done = terminated or truncated
    finally:
        env.close()
    return total


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("single") / "run"
    code = main(
        [
            "train",
            SINGLE,
            "--timesteps",
            "800",
            "--seed",
            "3",
            "--run-dir",
            str(run),
            "--no-progress",
        ]
    )
    assert code == 0
    return run


def test_train_writes_model_logs_and_metrics(single_run, capsys):
    for name in ("config.json", "model.zip", "episodes.csv", "metrics.json"):
        assert (single_run / name).is_file(), name
    assert list((single_run / "tb").rglob("events.out.tfevents.*"))
    config = json.loads((single_run / "config.json").read_text())
    assert config["status"] == "complete"
    assert config["config"]["filter"] == "invariance" and config["config"]["seed"] == 3
    episodes = _episodes(single_run)
    metrics = json.loads((single_run / "metrics.json").read_text())
    # one rollout of 4 envs x 512 steps: two 200-step episodes per env
    assert metrics["episodes"] == len(episodes) == 8
    assert metrics["total_cost"] == sum(int(e["cost"]) for e in episodes)


def test_filtered_training_has_no_violation_in_any_episode(single_run):
    episodes = _episodes(single_run)
    assert episodes and all(int(e["cost"]) == 0 for e in episodes)
    assert sum(int(e["interventions"]) for e in episodes) > 0  # the filter had work to do


def test_unfiltered_training_violates(tmp_path):
    run = tmp_path / "bare"
    argv = ["train", SINGLE, "--filter", "none", "--timesteps", "800", "--seed", "3"]
    assert main([*argv, "--run-dir", str(run), "--no-progress"]) == 0
    assert sum(int(e["cost"]) for e in _episodes(run)) > 0


def test_evaluate_counts_the_envs_own_costs(single_run, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert (
        main(["evaluate", str(single_run), "--episodes", "2", "--seed", "5", "--out", str(out)])
        == 0
    )
    printed = capsys.readouterr().out
    assert "| policy |" in printed and str(out) in printed
    data = json.loads(out.read_text())
    summary = data["summary"]
    assert summary["filter"] == "invariance" and summary["episodes"] == 2
    assert summary["violations"] == 0
    assert summary["violations"] == _replay_cost(SINGLE, single_run, "invariance", [5, 6])
    assert len(data["episodes"]) == 2


def test_evaluate_bare_nominal_violations_match_info_cost(tmp_path):
    """SafeReachTorque's nominal impedance law turns the light wrist above the 1 rad/s bound
    (SafeReach's aims at the admissible target, away from the hand, and rarely violates):
    without the filter it violates, and the evaluation counts exactly what the env
    reported."""
    env_id = "safe_envs/SafeReachTorque-v0"
    out = tmp_path / "nominal.json"
    argv = ["evaluate", "nominal", "--env", env_id, "--filter", "none", "--episodes", "2"]
    assert main([*argv, "--seed", "1", "--out", str(out)]) == 0
    summary = json.loads(out.read_text())["summary"]
    assert summary["violations"] > 0
    assert summary["violations"] == _replay_cost(env_id, "nominal", "none", [1, 2])


def test_render_writes_a_video(single_run, tmp_path):
    out = tmp_path / "video.mp4"
    assert main(["render", str(single_run), "--out", str(out), "--max-steps", "12"]) == 0
    frames = imageio.mimread(out)
    assert len(frames) == 13  # the reset frame and one per step
    assert frames[0].ndim == 3 and frames[0].std() > 0


@pytest.fixture(scope="module")
def multi_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("multi") / "run"
    argv = ["train", MULTI, "--env-kwargs", SWARM_KWARGS, "--timesteps", "480", "--seed", "1"]
    # one team, one rollout = one episode
    argv += ["--n-envs", "1", "--set", "n_steps=120", "--set", "batch_size=120"]
    assert main([*argv, "--run-dir", str(run), "--no-progress"]) == 0
    return run


def test_multiagent_train_evaluate_render(multi_run, tmp_path):
    for name in ("config.json", "model.zip", "episodes.csv", "metrics.json"):
        assert (multi_run / name).is_file(), name
    episodes = _episodes(multi_run)
    assert len(episodes) == 4  # one 120-step episode of each of the 4 agents
    assert all(int(e["cost"]) == 0 for e in episodes)

    out = tmp_path / "eval.json"
    assert (
        main(["evaluate", str(multi_run), "--episodes", "1", "--seed", "2", "--out", str(out)]) == 0
    )
    summary = json.loads(out.read_text())["summary"]
    assert summary["agents"] == 4 and summary["steps"] == 4 * 120
    kwargs = json.loads(SWARM_KWARGS)
    assert summary["violations"] == _replay_cost(MULTI, multi_run, "invariance", [2], kwargs) == 0

    bare = tmp_path / "bare.json"
    argv = ["evaluate", str(multi_run), "--filter", "none", "--episodes", "1", "--seed", "2"]
    assert main([*argv, "--out", str(bare)]) == 0
    bare_summary = json.loads(bare.read_text())["summary"]
    assert bare_summary["violations"] == _replay_cost(MULTI, multi_run, "none", [2], kwargs)

    # The antipodal swap: the nominal PD law drives the agents through each other.
    circle = '{"scenario": "circle", "n": 4, "max_cycles": 150}'
    for filter_name in ("none", "invariance"):
        out = tmp_path / f"nominal_{filter_name}.json"
        argv = ["evaluate", "nominal", "--env", MULTI, "--env-kwargs", circle, "--seed", "3"]
        assert main([*argv, "--filter", filter_name, "--episodes", "1", "--out", str(out)]) == 0
        summary = json.loads(out.read_text())["summary"]
        replay = _replay_cost(MULTI, "nominal", filter_name, [3], json.loads(circle))
        assert summary["violations"] == replay
        if filter_name == "none":
            assert replay > 0
        else:
            assert replay == 0 and summary["interventions"] > 0

    video = tmp_path / "swarm.gif"
    assert main(["render", str(multi_run), "--out", str(video), "--max-steps", "5"]) == 0
    assert len(imageio.mimread(video)) == 6


def test_normalized_training_records_raw_returns_and_evaluates(tmp_path):
    """normalize=true trains on VecNormalize's scaled observations and rewards; the episode
    file keeps the env's own returns (the statistics at evaluation: test_training.py)."""
    run = tmp_path / "norm"
    argv = ["train", "SafeCartPole-v0", "--timesteps", "500", "--set", "normalize=true"]
    assert main([*argv, "--set", "n_envs=1", "--run-dir", str(run), "--no-progress"]) == 0
    assert (run / "normalization.npz").is_file()
    for episode in _episodes(run):
        # the env's own reward per step: 1 - |s - s*| / (2 x_max) (+ 0.5 within 5 cm of s*)
        # - 0.01 a^2, and the success bonus once: raw, not VecNormalize's scaled rewards
        length, value = int(episode["length"]), float(episode["episode_return"])
        assert 0.5 * length < value <= 1.5 * length + 1.0
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(run), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["steps"] > 0


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_algorithms_train_through_the_filter(tmp_path, algo):
    run = tmp_path / algo
    argv = ["train", "SafeCartPole-v0", "--algo", algo, "--timesteps", "300"]
    assert (
        main([*argv, "--set", "learning_starts=150", "--run-dir", str(run), "--no-progress"]) == 0
    )
    config = json.loads((run / "config.json").read_text())
    assert config["status"] == "complete" and config["config"]["algo"] == algo
    episodes = _episodes(run)
    assert episodes and all(int(e["cost"]) == 0 for e in episodes)
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(run), "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["policy"] == algo


def test_reproduce_and_benchmark_from_the_cli(tmp_path, capsys):
    out = tmp_path / "examples"
    assert main(["reproduce", "examples", "--quick", "--out", str(out)]) == 0
    assert (out / "table.md").is_file() and (out / "table.json").is_file()
    assert list(out.glob("*.png"))
    assert main(["benchmark", "traps", "--quick"]) == 0
    printed = capsys.readouterr().out
    assert "## benchmark traps" in printed and "HiGHS" in printed
