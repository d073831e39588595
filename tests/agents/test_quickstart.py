"""The README's quickstart table is what the code prints: the table is the rendering of
the stored record, a run at a small budget repeats the record's small table, and (slow) a
run at the README's budget repeats the README's numbers. The record itself shows what the
quickstart claims: a filtered learner that succeeds beside an unfiltered one that violates."""

import json
from pathlib import Path

import pytest

from safe_envs.agents import baselines, quickstart
from safe_envs.cli import main

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RECORD = ROOT / "docs" / "quickstart.json"


def _record():
    return json.loads(RECORD.read_text())


def test_the_readme_table_is_the_rendering_of_the_record():
    assert quickstart.readme_block(README.read_text()) == quickstart.readme_text(_record())
    assert quickstart.COMMAND in README.read_text()


def test_the_record_shows_a_filtered_learner_succeeding_beside_a_violating_unfiltered_one():
    results = {r["filter"]: r for r in _record()["results"]}
    assert set(results) == {"none", "invariance"}
    for r in results.values():
        assert r["budget"]["timesteps"] == quickstart.QUICKSTART.timesteps
        assert r["budget"]["episodes"] == quickstart.QUICKSTART.episodes
    filtered, bare = results["invariance"], results["none"]
    assert filtered["success_rate"] >= 0.8
    assert filtered["training_violations"] == 0 and filtered["evaluation_violations"] == 0
    assert bare["training_violations"] > 0
    assert _record()["wall_time"] <= 10 * 60, "the README's <= 10 min"


def test_a_run_at_the_small_budget_prints_the_recorded_small_table(tmp_path):
    small = _record()["small"]
    assert small["spec"]["timesteps"] == quickstart.SMALL.timesteps
    data = baselines.run_baselines(quickstart.SMALL, tmp_path, log=lambda line: None)
    assert quickstart.seeded_table(data["results"]) == quickstart.seeded_table(small["results"])


@pytest.mark.slow
def test_the_readme_command_prints_the_readme_numbers(tmp_path):
    data = baselines.run_baselines(quickstart.QUICKSTART, tmp_path, log=lambda line: None)
    expected = quickstart.seeded_table(_record()["results"])
    assert quickstart.seeded_table(data["results"]) == expected


def test_the_readme_block_needs_its_markers_and_is_rewritten_in_place(tmp_path):
    with pytest.raises(ValueError, match="no quickstart table markers"):
        quickstart.readme_block("| a |\n|---|\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{quickstart.BEGIN}\n{quickstart.END}\nrest\n")
    record = {"wall_time": 90.0, "results": []}
    quickstart.write_readme(readme, record)
    quickstart.write_readme(readme, record)  # again: the same text, once
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("rest\n")
    assert text.count("The command took 1.5 min") == 1
    assert quickstart.readme_block(text) == quickstart.readme_text(record)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--quickstart", "--envs", "SafeCartPole-v0"], "--quickstart fixes its grid; drop --envs"),
        (
            ["--readme", "README.md"],
            "--readme writes the quickstart's table: it needs --quickstart",
        ),
        (
            ["--quickstart", "--readme", "README.md", "--no-train"],
            "--readme records a whole timed run of the quickstart; drop --no-train",
        ),
        (
            ["--quickstart", "--readme", "README.md", "--timesteps", "10"],
            "--readme records the quickstart at its own settings; drop --timesteps",
        ),
    ],
)
def test_conflicting_quickstart_options_are_named(argv, message, capsys):
    assert main(["baselines", *argv]) == 2
    assert message in capsys.readouterr().err
