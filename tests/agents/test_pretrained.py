"""The packaged pretrained policies (issue 20 item 5) load offline and do what their
provenance says the baseline table measured: the same success and return on the same
evaluation seeds, no violation behind their filter."""

import pytest

from safe_envs.agents import pretrained
from safe_envs.agents.evaluation import evaluate, evaluation_seed
from safe_envs.agents.policies import load_policy
from safe_envs.cli import main

# A swarm_v0 episode is 1000 steps of 10 agents: its 20 recorded episodes run under -m slow.
PACKAGED = [
    pytest.param(env, f, marks=[pytest.mark.slow] if env.endswith("_v0") else [])
    for env, filters in pretrained.available().items()
    for f in filters
]


def test_the_package_ships_a_filtered_safereach_policy():
    assert "invariance" in pretrained.available()["SafeReach-v0"]


def test_a_pretrained_policy_renders_offline(tmp_path, capsys):
    out = tmp_path / "reach.gif"
    argv = ["render", "pretrained:SafeReach-v0", "--filter", "invariance", "--out", str(out)]
    assert main([*argv, "--max-steps", "3"]) == 0
    assert out.stat().st_size > 1000
    assert "written" in capsys.readouterr().out


@pytest.mark.parametrize("env, filter_name", PACKAGED)
def test_a_pretrained_policy_repeats_its_recorded_evaluation(env, filter_name):
    source = load_policy(f"{pretrained.PREFIX}{env}", filter_name=filter_name)
    record = pretrained.provenance(pretrained.pretrained_dir(f"pretrained:{env}", filter_name))
    assert source.trained_filter == filter_name == record["filter"]
    again = record["evaluated"]  # the table's evaluation, run again by the exporting code
    assert again["episodes"] == record["budget"]["episodes"]
    summary = evaluate(
        source, filter_name, again["episodes"], evaluation_seed(record["seed"])
    ).summary()
    assert summary["success_rate"] == again["success_rate"]
    assert summary["return_mean"] == pytest.approx(again["return_mean"], rel=1e-9)
    assert summary["violations"] == again["violations"]
    if filter_name != "none":
        assert summary["violations"] == 0
    # and it is the table's policy: the same successes as when the table measured it
    assert again["success_rate"] == pytest.approx(record["success_rate"], abs=0.05)


def test_pretrained_files_are_small():
    for path in pretrained.ROOT.rglob("*"):
        if path.is_file():
            assert path.stat().st_size < 400_000, path


def test_an_evaluation_does_not_depend_on_the_callers_torch_threads():
    """The policy acts with its run's torch_threads: without that, 2 threads summed the
    swarm's batched matrix products in another order and its recorded return drifted."""
    import torch

    source = load_policy("pretrained:swarm_v0", filter_name="invariance")
    before = torch.get_num_threads()
    returns = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            summary = evaluate(source, "invariance", 1, 11, max_steps=300).summary()
            returns.append(summary["return_mean"])
            assert torch.get_num_threads() == threads, "the caller's threads are restored"
    finally:
        torch.set_num_threads(before)
    assert returns[0] == returns[1]


def test_the_pretrained_command_lists_each_policy_with_its_evaluation(capsys):
    assert main(["pretrained"]) == 0
    out = capsys.readouterr().out
    for env, filters in pretrained.available().items():
        for f in filters:
            assert f"pretrained:{env} --filter {f}:" in out
    assert "evaluated at" in out and "over 20 episodes" in out
