"""The catalog behind ``safe-envs reproduce`` / ``benchmark``: every entry imports and has
``main``; every reproduction's quick run writes a markdown table, JSON and a PNG figure under
``--out``; every benchmark's quick run prints its table; the scripts are thin shims."""

from __future__ import annotations

import ast
import importlib
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from safe_envs.experiments import catalog
from safe_envs.experiments.catalog import BENCHMARKS, REPRODUCTIONS, Entry

# one xdist worker runs this file (the session's quick runs computed once)
pytestmark = pytest.mark.xdist_group("quick_reproduction")

ROOT = Path(__file__).resolve().parents[2]
ENTRIES = {
    **{f"reproduce {name}": entry for name, entry in REPRODUCTIONS.items()},
    **{f"benchmark {name}": entry for name, entry in BENCHMARKS.items()},
}


def test_names():
    assert set(REPRODUCTIONS) == {"chattering", "pendulum", "examples", "uncertainty", "multiagent"}
    assert set(BENCHMARKS) == {"filter", "envs", "swarm", "traps", "training", "uncertainty"}


@pytest.mark.parametrize("entry", ENTRIES.values(), ids=ENTRIES.keys())
def test_entry_imports_and_has_main(entry: Entry):
    assert isinstance(entry.quick, tuple) and all(isinstance(a, str) for a in entry.quick)
    assert entry.summary and "\n" not in entry.summary
    module = importlib.import_module(entry.module)
    assert callable(module.main)
    assert list(inspect.signature(module.main).parameters) == ["argv"]


def test_catalog_imports_no_entry_module():
    """Importing the catalog (what the CLI does to list names) loads none of its modules."""
    modules = sorted({e.module for e in ENTRIES.values()})
    code = (
        "import sys, safe_envs.experiments.catalog\n"
        f"print([m for m in {modules!r} if m in sys.modules])"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert result.stdout.strip() == "[]"


@pytest.mark.parametrize("name", REPRODUCTIONS)
def test_reproduction_quick_run_writes_table_json_and_figure(name, quick_reproduction):
    run = quick_reproduction(name)
    assert run.status == 0
    table = (run.out / "table.md").read_text()
    assert table.startswith("# ") and "\n|--" in table  # a title and a markdown table
    assert json.loads((run.out / "table.json").read_text())
    figures = sorted(run.out.glob("*.png"))
    assert figures and all(f.stat().st_size > 10_000 for f in figures)
    # The tables go to stdout as well.
    first_row = next(line for line in table.splitlines() if line.startswith("| "))
    assert first_row in run.stdout
    assert "argv[0]" not in run.stdout


@pytest.mark.parametrize("name", BENCHMARKS)
def test_benchmark_quick_run_prints_a_table(name, capfd):
    status = catalog.run(BENCHMARKS[name], list(BENCHMARKS[name].quick))
    out = capfd.readouterr().out
    assert status == 0
    lines = out.splitlines()
    # A table: a header line and several rows with numbers.
    assert len(lines) >= 4
    assert sum(any(c.isdigit() for c in line) for line in lines) >= 3


#: scripts that are shims over a package module outside the catalog
OTHER_SHIMS = {"soak": "safe_envs.reliability.soak"}


def test_scripts_are_shims_over_catalog_modules():
    """Each scripts/*.py imports ``main`` from a catalog module (or the soak's) and does
    nothing else."""
    modules = {e.module for e in ENTRIES.values()}
    scripts = sorted((ROOT / "scripts").glob("*.py"))
    assert {s.stem for s in scripts} == {
        *(f"reproduce_{n}" for n in REPRODUCTIONS),
        *(f"benchmark_{n}" for n in BENCHMARKS),
        *OTHER_SHIMS,
    }
    for script in scripts:
        if script.stem in OTHER_SHIMS:
            tree = ast.parse(script.read_text())
            imports = [n for n in tree.body if isinstance(n, ast.ImportFrom)]
            assert [i.module for i in imports] == [OTHER_SHIMS[script.stem]], script.name
            continue
        tree = ast.parse(script.read_text())
        imports = [n for n in tree.body if isinstance(n, ast.ImportFrom)]
        assert len(imports) == 1, script.name
        assert imports[0].module in modules, script.name
        assert [a.name for a in imports[0].names] == ["main"], script.name
        kind, name = script.stem.split("_", 1)
        catalog_name = {"reproduce": REPRODUCTIONS, "benchmark": BENCHMARKS}[kind]
        assert catalog_name[name].module == imports[0].module


def test_script_runs_as_documented(tmp_path):
    """``python scripts/reproduce_examples.py --help`` still parses the module's options."""
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "reproduce_examples.py"), "--help"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        check=True,
    )
    assert "--out" in result.stdout and "--duration" in result.stdout


def test_benchmark_envs_times_the_continuous_filter_in_the_same_blocks(capfd):
    from safe_envs.benchmarks import envs

    argv = ["--steps", "20", "--rounds", "2", "--envs", "SafeCartPole-v0"]
    assert envs.main([*argv, "--method", "cbf", "--continuous"]) == 0
    lines = capfd.readouterr().out.splitlines()
    header = next(line for line in lines if line.startswith("env "))
    row = next(line for line in lines if line.startswith("safe_envs/SafeCartPole-v0"))
    assert header.endswith("cont. us samp./cont.  verdict")
    assert row.split()[-1] in ("meets", "MISSES")
    values = [float(v) for v in row.split()[1:-1]]  # ... ratio, target, filter us, cont.
    assert len(values) == 9 and all(v > 0 for v in values)
    assert values[-1] == pytest.approx(values[-3] / values[-2], rel=1e-2)


def test_the_swarm_benchmark_grades_against_the_issues_targets():
    from types import SimpleNamespace

    from safe_envs.benchmarks.swarm import verdicts

    def run(n, hostile, seconds):
        return SimpleNamespace(n=n, sharing="distributed", hostile=hostile, times=seconds)

    lines = verdicts(
        [
            run(10, False, [0.001] * 3),
            run(1000, False, [0.030] * 3),  # 30 ms: growth exponent log(30)/log(100) = 0.74
            run(50, True, [0.004, 0.004, 0.060]),
        ]
    )
    assert "- n = 1000, distributed: median 30.0 ms vs target <= 20 ms: MISSES by 1.5x" in lines
    assert "- growth exponent n = 10 -> 1000, distributed: 0.74 vs target <= 1.1: meets" in lines
    assert (
        "- hostile n = 50, distributed: median 4.00 ms vs target <= 5 ms: meets; max 60.0 ms "
        "vs target <= 50 ms: MISSES by 1.2x" in lines
    )
