"""``safe-envs baselines``: the grid, the aggregate with its verdict against issue 20's
targets, the learning curves, and one tiny run end to end."""

import json
import math

import numpy as np
import pytest

from safe_envs.agents import baselines
from safe_envs.agents.baselines import (
    BaselineSpec,
    aggregate,
    learning_curve,
    render_table,
)


def _result(seed, success, training_violations, filter_name="invariance", **extra):
    return {
        "env_id": "safe_envs/SafeReach-v0",
        "algo": "ppo",
        "learner": "ppo",
        "filter": filter_name,
        "seed": seed,
        "success_rate": success,
        "return_mean": -1.0 - seed,
        "training_violations": training_violations,
        "evaluation_violations": 0,
        "wall_time": 120.0,
        "steps_per_second": 100.0 + seed,
        **extra,
    }


def test_the_default_grid_is_every_env_learner_and_filter():
    tasks = BaselineSpec().tasks()
    assert len(tasks) == 5 * 3 * 3 * 3
    assert {t["env_id"] for t in tasks} == set(baselines.ENVS)
    assert baselines.learner_name("safe_envs/SafeReach-v0", "sac") == "sac+her"
    assert baselines.learner_name("safe_envs/swarm_v0", "sac") == "sac"
    assert baselines.learner_name("safe_envs/SafeReach-v0", "sac", her=False) == "sac"


@pytest.mark.parametrize(
    "kwargs",
    [dict(timesteps=0), dict(timesteps=2.5), dict(episodes=0), dict(seeds=()), dict(seeds=(-1,))],
)
def test_bad_specs_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        BaselineSpec(**kwargs)


def test_aggregate_gives_mean_interval_and_verdict():
    rows = aggregate([_result(0, 1.0, 0), _result(1, 0.9, 0), _result(2, 0.95, 0)])
    (row,) = rows
    assert row["seeds"] == 3 and row["failed"] == 0
    assert row["success_rate"] == pytest.approx(0.95)
    # Student t, 2 degrees of freedom: t = 4.303, s = 0.05
    assert row["success_rate_ci95"] == pytest.approx(4.303 * 0.05 / math.sqrt(3), rel=1e-3)
    assert row["wall_time"] == pytest.approx(2.0), "minutes"
    assert row["meets_target"]


@pytest.mark.parametrize(
    "results",
    [
        [_result(0, 1.0, 0), _result(1, 0.85, 0)],  # one seed below 0.9
        [_result(0, 1.0, 0), _result(1, 1.0, 3)],  # violations while learning behind a filter
        [_result(0, 1.0, 0), {**_result(1, 1.0, 0), "error": "ValueError: x"}],  # a failed seed
    ],
)
def test_the_target_is_met_only_on_every_seed(results):
    (row,) = aggregate(results)
    assert not row["meets_target"]
    assert "not met" in render_table([row])


def test_an_unfiltered_learner_is_the_comparison_without_a_target():
    """The targets are the filtered learners' (success behind the filter, 0 violations while
    learning); an unfiltered row that succeeds while violating is neither met nor not met."""
    (row,) = aggregate([_result(0, 0.95, 40, "none"), _result(1, 0.92, 7, "none")])
    assert row["meets_target"] is None
    assert "no target (unfiltered)" in render_table([row])


def test_learning_curve_means_each_span_and_accumulates_violations():
    episodes = {
        "timesteps": np.array([10.0, 20.0, 60.0, 100.0]),
        "episode_return": np.array([1.0, 3.0, 5.0, 7.0]),
        "cost": np.array([1.0, 0.0, 2.0, 0.0]),
    }
    curve = learning_curve(episodes, 100)
    assert len(curve["timesteps"]) == baselines.CURVE_POINTS
    assert curve["timesteps"][-1] == 100
    spans = np.array(curve["timesteps"])
    first = np.flatnonzero(spans >= 10)[0]
    assert curve["return"][first] == 1.0
    assert curve["violations"][-1] == 3
    assert math.isnan(curve["return"][1])


def test_a_tiny_run_writes_the_table_the_json_and_the_curves(tmp_path):
    data = baselines.run_baselines(_tiny_spec(), tmp_path, log=lambda line: None)
    (result,) = data["results"]
    assert "error" not in result
    assert result["training_violations"] == 0 and result["evaluation_violations"] == 0
    assert result["timesteps"] >= 200 and result["steps_per_second"] > 0
    stored = json.loads((tmp_path / "baselines.json").read_text())
    assert render_table(stored["aggregate"]) in (tmp_path / "baselines.md").read_text()
    assert (tmp_path / "curves-SafeCartPole-v0.png").stat().st_size > 10_000


def _tiny_spec(**changes):
    spec = dict(
        envs=("safe_envs/SafeCartPole-v0",),
        algos=("ppo",),
        filters=("invariance",),
        seeds=(0,),
        timesteps=200,
        episodes=1,
        overrides={"n_steps": 50, "batch_size": 50, "n_envs": 2},
    )
    return BaselineSpec(**{**spec, **changes})


def test_a_second_run_reuses_what_is_done_and_trains_what_changed(tmp_path, monkeypatch):
    first = baselines.run_baselines(_tiny_spec(), tmp_path, log=lambda line: None)
    trained = []
    real = baselines.run_task

    def counting(spec, task, out):
        trained.append((task["seed"], spec.timesteps))
        return real(spec, task, out)

    monkeypatch.setattr(baselines, "run_task", counting)
    lines = []
    again = baselines.run_baselines(_tiny_spec(), tmp_path, log=lines.append)
    assert trained == [] and "1 of 1 tasks already done" in lines[0]
    assert again["results"] == json.loads(json.dumps(first["results"]))
    # A second seed is trained; the first is kept.
    grown = baselines.run_baselines(_tiny_spec(seeds=(0, 1)), tmp_path, log=lambda line: None)
    assert trained == [(1, 200)] and [r["seed"] for r in grown["results"]] == [0, 1]
    # Another budget is another result: trained again.
    baselines.run_baselines(_tiny_spec(timesteps=250), tmp_path, log=lambda line: None)
    assert trained[1:] == [(0, 250)]
    # fresh: every task again.
    baselines.run_baselines(_tiny_spec(), tmp_path, log=lambda line: None, fresh=True)
    assert trained[2:] == [(0, 200)]
    # A new task definition (here: another default hold reward) is another result too.
    from safe_envs.envs.cart_pole import SafeCartPoleEnv

    init = SafeCartPoleEnv.__init__
    names = init.__code__.co_varnames[: init.__code__.co_argcount][-len(init.__defaults__) :]
    changed = [
        0.25 if n == "hold_reward" else d for n, d in zip(names, init.__defaults__, strict=True)
    ]
    assert changed != list(init.__defaults__)
    monkeypatch.setattr(init, "__defaults__", tuple(changed))
    baselines.run_baselines(_tiny_spec(), tmp_path, log=lambda line: None)
    assert trained[3:] == [(0, 200)]


def test_the_best_run_per_env_and_filter_is_the_pretrained_one():
    results = [
        _result(0, 0.8, 0),
        _result(1, 0.95, 4),
        _result(2, 0.95, 0),
        _result(3, 1.0, 0, "none"),
        {**_result(4, 1.0, 0), "error": "ValueError: x"},
    ]
    best = baselines.best_runs(results)
    assert best[("safe_envs/SafeReach-v0", "invariance")]["seed"] == 2
    assert ("safe_envs/SafeReach-v0", "none") not in best  # unfiltered learners: not shipped


def test_safereach_is_judged_on_its_wall_time_too():
    (fast,) = aggregate([_result(0, 1.0, 0, wall_time=19 * 60.0)])
    (slow,) = aggregate([_result(0, 1.0, 0, wall_time=21 * 60.0)])
    assert fast["meets_target"] and not slow["meets_target"]
    assert "SafeReach-v0 <= 20 min" in render_table([slow])


def test_an_exported_policy_loads_as_pretrained(tmp_path, monkeypatch, capsys):
    from safe_envs.agents import pretrained
    from safe_envs.agents.policies import load_policy
    from safe_envs.cli import main

    data = baselines.run_baselines(_tiny_spec(), tmp_path / "out", log=lambda line: None)
    (path,) = baselines.export_best(data, tmp_path / "out", tmp_path / "pretrained")
    assert path == tmp_path / "pretrained" / "SafeCartPole-v0" / "invariance"
    assert sorted(p.name for p in path.iterdir()) == [
        "config.json",
        "model.zip",
        "provenance.json",
    ]
    assert pretrained.provenance(path)["success_rate"] == data["results"][0]["success_rate"]
    monkeypatch.setattr(pretrained, "ROOT", tmp_path / "pretrained")
    source = load_policy("pretrained:SafeCartPole-v0", filter_name="invariance")
    assert source.trained_filter == "invariance" and source.run_dir is None
    assert load_policy("pretrained:SafeCartPole-v0").trained_filter == "invariance"
    with pytest.raises(
        ValueError,
        match=r"no pretrained policy for SafeCartPole-v0 trained "
        r"with filter cbf; pretrained policies: pretrained:SafeCartPole-v0 "
        r"\(invariance\)",
    ):
        load_policy("pretrained:SafeCartPole-v0", filter_name="cbf")
    with pytest.raises(ValueError, match="no pretrained policy for SafePointMass-v0"):
        load_policy("pretrained:SafePointMass-v0")
    monkeypatch.chdir(tmp_path)
    argv = ["evaluate", "pretrained:SafeCartPole-v0", "--filter", "invariance", "--episodes", "1"]
    assert main(argv) == 0
    assert (tmp_path / "evaluation.json").is_file(), "written here, not into the package"


def test_the_report_lists_what_the_full_grid_still_lacks(tmp_path):
    results = [{**_result(0, 1.0, 0), "curve": learning_curve({}, 100)}]
    data = {
        "spec": {"seeds": [0], "timesteps": None, "episodes": 20},
        "results": results,
        "aggregate": aggregate(results),
        "figures": {},
    }
    record = baselines.write_report(data, tmp_path / "baselines.md")
    text = (tmp_path / "baselines.md").read_text()
    assert f"Not yet run: {5 * 3 * 3 * 3 - 1} of 135 points" in text
    assert "- SafeReach-v0 / ppo / invariance: seeds 1, 2" in text
    assert "- SafeReach-v0 / ppo / none: seeds 0, 1, 2" in text
    assert "![Learning curves of SafeReach-v0](img/baselines-SafeReach-v0.png)" in text
    assert (tmp_path / "img" / "baselines-SafeReach-v0.png").is_file()
    assert baselines.render_report(json.loads(record.read_text())) == text


def test_the_published_table_is_the_rendering_of_its_record():
    from pathlib import Path

    docs = Path(__file__).resolve().parents[2] / "docs"
    record = json.loads((docs / "baselines.json").read_text())
    assert (docs / "baselines.md").read_text() == baselines.render_report(record)
    assert render_table(aggregate(record["results"])) in (docs / "baselines.md").read_text()
    for figure in record["figures"].values():
        assert (docs / figure).is_file()


def test_tasks_side_by_side_give_the_results_of_tasks_in_turn(tmp_path):
    spec = _tiny_spec(filters=("none", "invariance"))
    seeded = ("seed", "filter", "timesteps", "success_rate", "return_mean", "curve")
    in_turn = baselines.run_baselines(spec, tmp_path / "a", log=lambda line: None)
    lines = []
    pooled = baselines.run_baselines(spec, tmp_path / "b", log=lines.append, parallel=2)

    def fixed(data):  # as text: the curves hold NaN where no episode ended
        return json.dumps([{k: r[k] for k in seeded} for r in data["results"]])

    assert fixed(pooled) == fixed(in_turn)
    assert sum("finished" in line for line in lines) == 2
    with pytest.raises(ValueError, match="parallel must be a positive integer"):
        baselines.run_baselines(spec, tmp_path / "c", parallel=0)


def test_no_train_reports_what_is_there(tmp_path):
    baselines.run_baselines(_tiny_spec(), tmp_path, log=lambda line: None)
    lines = []
    data = baselines.run_baselines(
        _tiny_spec(seeds=(0, 1)), tmp_path, log=lines.append, train_missing=False
    )
    assert [r["seed"] for r in data["results"]] == [0]
    assert "1 of 2 tasks already done" in lines[0] and "1 tasks not trained" in lines[1]


def test_the_task_digest_is_the_same_in_another_process():
    """A recorded result is reused only at the same task digest: a default whose text held a
    memory address (an object without a value repr) would differ in every process, and each
    grid run would silently train everything again."""
    import subprocess
    import sys

    from safe_envs.agents.envs import env_ids, task_definition

    here = {env_id: baselines._digest(task_definition(env_id)) for env_id in env_ids()}
    code = (
        "import json; from safe_envs.agents import baselines; "
        "from safe_envs.agents.envs import env_ids, task_definition; "
        "print(json.dumps({e: baselines._digest(task_definition(e)) for e in env_ids()}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == here
    assert len(set(here.values())) == len(here)  # every env a task of its own


def test_the_report_says_which_commit_each_point_ran_on():
    from safe_envs.agents.baselines import _code_lines

    results = [{"commit": "abc1234"}, {"commit": "abc1234"}, {}, {"error": "x", "commit": "z"}]
    assert _code_lines(results) == [
        "Grid points per commit they ran on: abc1234 (2), not recorded (1).",
        "",
    ]
