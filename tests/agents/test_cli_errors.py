"""Bad input to the CLI: one line naming the problem and the valid choices, exit status 2;
an interrupted training keeps what it saved."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from safe_envs.cli import main


def _error_line(capsys, argv) -> str:
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["train", "safe_envs/NoSuchEnv-v0"], "safe_envs/SafeReach-v0"),
        (["train", "SafeReach-v0", "--algo", "a2c"], "'ppo', 'sac', 'td3'"),
        (["train", "SafeReach-v0", "--filter", "magic"], "'none', 'invariance', 'cbf'"),
        (["train", "SafeReach-v0", "--timesteps", "-5"], "positive integer"),
        (["train", "SafeReach-v0", "--env-kwargs", "{bad"], "not JSON"),
        (["train", "SafeReach-v0", "--frobnicate"], "unrecognized arguments: --frobnicate"),
        (["evaluate", "nominal", "--env", "swarm"], "safe_envs/swarm_v0"),
        (["evaluate", "no/such/run"], "nominal, random, zero"),
        (["evaluate", "nominal"], "needs an env"),
        (["render", "nominal", "--env", "SafeCartPole-v0", "--out", "x.avi"], ".mp4, .gif"),
        (["reproduce", "nonsense"], "chattering"),
        (["benchmark", "nonsense"], "filter"),
        (["compare", "SafeReach-v0", "--filters", "none", "bogus"], "'invariance'"),
        (["sweep", "SafeReach-v0", "--algo", "dqn"], "'ppo'"),
        (["frobnicate"], "'train'"),
        (["train", "SafeCartPole-v0", "--seed", "-1"], "seed >= 0"),
        (["sweep", "SafeCartPole-v0", "--seeds", "0", "-3"], "seed >= 0"),
        (["train", "SafeCartPole-v0", "--set", "n_envs=0"], "n_envs must be a positive"),
        (["train", "SafeCartPole-v0", "--set", "normalize=no"], "normalize must be true or false"),
        (["train", "SafeCartPole-v0", "--set", "action_noise_std=0.1"], "TD3 hyperparameter"),
        (["train", "SafeCartPole-v0", "--her"], "her needs an off-policy algorithm"),
        (["train", "SafeCartPole-v0", "--vec", "threads"], "'auto', 'dummy', 'subproc'"),
        (["train", "SafeCartPole-v0", "--set", "vec_env=ray"], "vec_env must be one of"),
        (["train", "SafeCartPole-v0", "--set", "torch_threads=0"], "torch_threads must be a"),
        (["train", "SafeCartPole-v0", "--n-envs", "0"], "positive integer"),
        (["train", "swarm_v0", "--vec", "subproc"], "parameter sharing"),
        (["train", "SafeCartPole-v0", "--checkpoint-every", "-5"], "positive integer"),
        (["evaluate", "zero", "--env", "SafeCartPole-v0", "--out", "."], "is a directory"),
        (
            [
                "evaluate",
                "zero",
                "--env",
                "SafeCartPole-v0",
                "--filter",
                "invariance",
                "--filter-kwargs",
                '{"nosuch": 1}',
            ],
            "SafetyFilter",
        ),
        (
            [
                "evaluate",
                "zero",
                "--env",
                "swarm_v0",
                "--filter",
                "cbf",
                "--filter-kwargs",
                '{"sharing": "telepathic"}',
            ],
            "distributed, centralized, independent",
        ),
    ],
)
def test_bad_input_is_one_line_with_the_choices(capsys, argv, expected):
    line = _error_line(capsys, argv)
    assert expected in line
    assert line.startswith("safe-envs")


def test_bad_hyperparameter_names_the_algorithm(capsys, tmp_path):
    argv = ["train", "SafeCartPole-v0", "--set", "no_such_option=1", "--timesteps", "10"]
    line = _error_line(capsys, [*argv, "--run-dir", str(tmp_path / "r"), "--no-progress"])
    assert "bad ppo hyperparameters" in line and "no_such_option" in line


def test_her_with_an_on_policy_algorithm(capsys, tmp_path):
    argv = ["train", "SafeCartPole-v0", "--algo", "ppo", "--her", "--timesteps", "10"]
    line = _error_line(capsys, [*argv, "--run-dir", str(tmp_path / "r"), "--no-progress"])
    assert "her needs an off-policy algorithm" in line


def test_a_hyperparameter_file_with_a_table_for_no_env(capsys, tmp_path):
    file = tmp_path / "hp.toml"
    file.write_text('[default]\npolicy = "MlpPolicy"\n["SafeReach-v0"]\nn_steps = 8\n')
    line = _error_line(capsys, ["train", "SafeReach-v0", "--hyperparams", str(file)])
    assert "name no env" in line and "safe_envs/SafeReach-v0" in line


def test_unknown_env_kwarg_is_reported(capsys, tmp_path):
    argv = ["evaluate", "zero", "--env", "SafeCartPole-v0", "--env-kwargs", '{"track_limit": -1}']
    line = _error_line(capsys, argv)
    assert "track_limit" in line


def test_every_subcommand_has_help(capsys):
    for command in ("train", "evaluate", "compare", "render", "benchmark", "reproduce", "sweep"):
        with pytest.raises(SystemExit) as stop:
            main([command, "--help"])
        assert stop.value.code == 0
        assert "usage: safe-envs " + command in capsys.readouterr().out


def test_installed_entry_point_runs():
    done = subprocess.run(["safe-envs", "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0
    assert "train" in done.stdout and "sweep" in done.stdout


@pytest.mark.parametrize("vec", ["dummy", "subproc"])
def test_interrupted_training_keeps_what_it_saved(tmp_path, vec):
    """Ctrl-C in the middle of a long run: the model, the finished episodes and the metrics
    are on disk, the status says interrupted, and the saved model evaluates (with the envs in
    this process, and in worker processes, which the interrupted parent stops)."""
    run = tmp_path / "run"
    argv = ["train", "SafeCartPole-v0", "--timesteps", "1000000", "--run-dir", str(run)]
    argv += ["--vec", vec]
    process = subprocess.Popen(
        [sys.executable, "-m", "safe_envs.cli", *argv, "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        # faulthandler: SIGABRT dumps every thread's stack, should the run not stop
        env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"},
        # Ctrl-C as a terminal delivers it: a shell's background job (as pytest may be run)
        # ignores SIGINT, and a child inherits that, so Python would not raise on it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        episodes = run / "episodes.csv"
        while time.monotonic() < deadline:
            if episodes.is_file() and episodes.read_text().count("\n") >= 3:
                break
            assert process.poll() is None, process.stdout.read()
            time.sleep(0.2)
        else:
            pytest.fail("no 2 finished episodes in 120 s")
        process.send_signal(signal.SIGINT)
        try:
            output, _ = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGABRT)
            stacks, _ = process.communicate(timeout=30)
            pytest.fail(f"training still running 60 s after SIGINT; its threads:\n{stacks}")
    finally:
        process.kill()
    assert process.returncode == 130, output
    assert "interrupted" in output and str(run) in output
    status = json.loads((run / "config.json").read_text())
    assert status["status"] == "interrupted" and 0 < status["timesteps_done"] < 1_000_000
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and metrics["episodes"] >= 2
    assert (run / "model.zip").is_file()
    assert main(["evaluate", str(run), "--episodes", "1", "--out", str(tmp_path / "e.json")]) == 0


def test_unknown_env_keyword_names_the_env(capsys):
    argv = ["evaluate", "zero", "--env", "SafeCartPole-v0", "--env-kwargs", '{"nosuch": 1}']
    line = _error_line(capsys, argv)
    assert "SafeCartPole-v0" in line and "nosuch" in line
