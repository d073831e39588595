"""``safe-envs compare`` end to end on a tiny budget: report, figures, video, numbers."""

from __future__ import annotations

import json

from safe_envs.cli import main


def test_compare_writes_the_report_with_figures_and_video(tmp_path, capsys):
    out = tmp_path / "report"
    argv = ["compare", "SafeReach-v0", "--filters", "none", "invariance", "--timesteps", "800"]
    assert main([*argv, "--episodes", "1", "--out", str(out)]) == 0
    for name in (
        "report.md",
        "results.json",
        "video.mp4",
        "learning_curves.png",
        "constraint_values.png",
        "trajectories.png",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    rows = {(r["policy"], r["filter"]): r for r in results["evaluation"]}
    assert set(rows) == {
        ("ppo (trained with none)", "none"),
        ("ppo (trained with invariance)", "invariance"),
        ("ppo (trained bare)", "invariance"),
        ("nominal", "none"),
        ("nominal", "invariance"),
    }
    for (_, filter_name), row in rows.items():
        if filter_name == "invariance":
            assert row["violations"] == 0
    training = {t["filter"]: t for t in results["training"]}
    assert training["invariance"]["total_cost"] == 0
    assert training["none"]["total_cost"] > 0  # unfiltered exploration leaves the box
    report = (out / "report.md").read_text()
    assert "![Learning curves" in report and "(video.mp4)" in report
    assert "| ppo (trained with invariance) | invariance |" in report
    assert "| ppo (trained with invariance) | invariance |" in capsys.readouterr().out
