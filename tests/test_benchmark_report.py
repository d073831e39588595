"""docs/benchmark.md is what safe_envs/benchmarks/report.py renders from docs/benchmark.json,
and a report run replaces the sections it ran and keeps the others."""

from __future__ import annotations

import json
from pathlib import Path

from safe_envs.benchmarks import report
from safe_envs.experiments.catalog import BENCHMARKS

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_the_page_is_what_its_json_renders():
    data = json.loads((DOCS / "benchmark.json").read_text())
    assert (DOCS / "benchmark.md").read_text() == report.render(data)
    assert [s["name"] for s in data["sections"]] == [
        n for n in BENCHMARKS if n in {s["name"] for s in data["sections"]}
    ]
    for section in data["sections"]:
        assert section["name"] in BENCHMARKS and section["output"]
        assert section["commit"] and section["date"] and section["machine"]


def test_a_run_replaces_its_sections_and_keeps_the_others(tmp_path, monkeypatch):
    def fake(name: str, quick: bool) -> dict:
        return {
            "name": name,
            "module": BENCHMARKS[name].module,
            "summary": BENCHMARKS[name].summary,
            "command": f"safe-envs benchmark {name}",
            "date": "2026-12-25 00:00 UTC",
            "commit": "abc1234",
            "machine": "test",
            "seconds": 1.0,
            "status": 0,
            "output": f"{name} measured {'quick' if quick else 'full'}",
        }

    monkeypatch.setattr(report, "run_section", fake)
    page = tmp_path / "benchmark.md"
    assert report.write_report(page, ["traps", "filter"]) == 0
    assert report.write_report(page, ["filter"], quick=True) == 0
    data = json.loads(page.with_suffix(".json").read_text())
    assert [s["name"] for s in data["sections"]] == ["filter", "traps"]  # catalog order
    assert data["sections"][0]["output"] == "filter measured quick"
    assert data["sections"][1]["output"] == "traps measured full"
    assert page.read_text() == report.render(data)
