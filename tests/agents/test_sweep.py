"""``safe-envs sweep`` on a local Ray instance: a tiny grid, aggregated with intervals."""

from __future__ import annotations

import json
import math
import sys

import pytest

from safe_envs.agents.sweep import aggregate, confidence_interval


def test_confidence_interval_is_the_student_t_interval():
    mean, half = confidence_interval([1.0, 2.0, 3.0])
    assert mean == 2.0
    assert half == pytest.approx(4.302652729911275 * 1.0 / math.sqrt(3))  # t_0.975,2
    assert math.isnan(confidence_interval([5.0])[1])


def test_aggregate_groups_by_algorithm_and_filter():
    results = [
        {
            "algo": "ppo",
            "filter": f,
            "seed": s,
            "return_mean": r,
            "success_rate": None,
            "violations": v,
            "intervention_rate": 0.0,
            "training_cost": None,
        }
        for f, s, r, v in [("none", 0, 1.0, 4), ("none", 1, 3.0, 6), ("cbf", 0, 2.0, 0)]
    ]
    rows = {row["filter"]: row for row in aggregate(results)}
    assert rows["none"]["seeds"] == 2 and rows["none"]["return_mean"] == 2.0
    assert rows["none"]["violations"] == 5.0 and rows["cbf"]["violations"] == 0.0
    assert rows["none"]["success_rate"] is None and rows["cbf"]["seeds"] == 1


def test_sweep_on_local_ray(tmp_path, capsys):
    pytest.importorskip("ray")
    from safe_envs.cli import main

    out = tmp_path / "sweep"
    argv = ["sweep", "SafeCartPole-v0", "--filters", "none", "invariance", "--seeds", "0", "1"]
    argv += [
        "--timesteps",
        "500",
        "--episodes",
        "1",
        "--set",
        "n_envs=1",
        "--set",
        "batch_size=250",
    ]
    argv += ["--num-cpus", "2"]
    assert main([*argv, "--out", str(out)]) == 0
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["results"]) == 4
    rows = {row["filter"]: row for row in data["aggregate"]}
    assert rows["none"]["seeds"] == rows["invariance"]["seeds"] == 2
    assert all(r["training_cost"] == 0 for r in data["results"] if r["filter"] == "invariance")
    for result in data["results"]:
        assert (tmp_path / "sweep" / "runs" / f"ppo-{result['filter']}-s{result['seed']}").is_dir()
    table = (out / "sweep.md").read_text()
    assert "±" in table and "| ppo | invariance | 2 |" in table
    assert "sweep.md" in capsys.readouterr().out


def test_sweep_without_ray_says_how_to_install(monkeypatch, capsys):
    from safe_envs.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError

    assert main(["sweep", "SafeCartPole-v0", "--policy", "zero"]) == 2
    assert "pip install 'safe-envs[sweep]'" in capsys.readouterr().err
