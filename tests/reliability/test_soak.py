"""The default soak: every env x filter x hostile policy on a small budget. Filtered runs
keep every guaranteed constraint (within the env's stated tolerance) with finite inputs;
the same scenarios bare do violate."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from safe_envs.agents.envs import env_ids
from safe_envs.reliability.adversaries import Adversary
from safe_envs.reliability.soak import COLUMNS, Combination, combinations, main, run_soak

# one xdist worker runs this file (module fixture computed once)
pytestmark = pytest.mark.xdist_group("soak")

STEPS_PER_COMBINATION = 120


@pytest.fixture(scope="module")
def rows():
    grid = combinations()
    return run_soak(STEPS_PER_COMBINATION * len(grid), workers=1, log=lambda *_: None)


def test_the_grid_covers_every_env_filter_and_policy():
    grid = combinations()
    assert {c.env_id for c in grid} == set(env_ids())
    assert {c.filter for c in grid} == {"none", "invariance", "cbf"}
    assert {c.policy for c in grid if "swarm" in c.env_id} == {
        "saturated",
        "random",
        "seek",
        "collide",
    }
    assert Combination("safe_envs/SafeReach-v0", "cbf", "random", "pushes") in grid
    assert Combination("safe_envs/SafeReach-v0", "invariance", "random", "lunge") in grid


def test_filtered_runs_keep_every_constraint_with_finite_inputs(rows):
    filtered = [r for r in rows if r["filter"] != "none"]
    assert all("error" not in r for r in rows), [r.get("error") for r in rows]
    for row in filtered:
        assert row["steps"] == STEPS_PER_COMBINATION
        assert row["violations"] == 0, row
        assert row["non_finite"] == 0 and row["diverged"] == 0, row
        assert row["filter_median_us"] > 0 and row["filter_worst_us"] >= row["filter_median_us"]
    # the adversaries made the filters work
    assert sum(r["interventions"] for r in filtered) > 0.3 * len(filtered) * STEPS_PER_COMBINATION


def test_the_same_scenarios_bare_violate(rows):
    bare = [r for r in rows if r["filter"] == "none"]
    for env_id in env_ids():
        name = env_id.split("/")[-1]
        assert sum(r["violations"] for r in bare if r["env"] == name) > 0, name
    seek = [r for r in bare if r["policy"] == "seek"]
    assert all(r["violations"] > 0 for r in seek)  # the constraint seeker always gets there


def test_every_row_reports_every_column(rows):
    for row in rows:
        for key, _ in COLUMNS:
            assert key in row, key


def test_adversaries_act_inside_the_action_box():
    import numpy as np

    from safe_envs.agents.envs import make_env

    for env_id, policy in (("safe_envs/SafeReach-v0", "seek"), ("safe_envs/swarm_v0", "collide")):
        env = make_env(env_id, "none", {"n": 4} if "swarm" in env_id else None)
        try:
            env.reset(seed=0)
            action = Adversary(policy, env, np.random.default_rng(0)).act()
            values = (
                np.concatenate([np.ravel(a) for a in action.values()])
                if isinstance(action, dict)
                else np.ravel(action)
            )
            assert np.abs(values).max() == pytest.approx(1.0)
        finally:
            env.close()


def test_soak_command_writes_its_table(tmp_path, capsys):
    out = tmp_path / "soak"
    argv = ["--steps", "60", "--envs", "SafeCartPole-v0", "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    data = json.loads((out / "table.json").read_text())
    assert data["summary"]["steps"] == 54 and len(data["rows"]) == 9  # 9 combinations x 6
    assert (out / "table.md").read_text().startswith("# Soak")
    assert "filtered_violations" in capsys.readouterr().out


def test_a_broken_combination_is_a_row_not_a_crash(monkeypatch, tmp_path):
    import safe_envs.reliability.soak as soak

    def broken(combo, steps, seed=0):
        raise RuntimeError("boom")

    monkeypatch.setattr(soak, "run_combination", broken)
    argv = ["--steps", "9", "--envs", "SafeCartPole-v0", "--workers", "1", "--out", str(tmp_path)]
    assert soak.main(argv) == 1
    data = json.loads((tmp_path / "table.json").read_text())
    assert len(data["rows"]) == 9 and all(r["error"] == "RuntimeError: boom" for r in data["rows"])
    assert len(data["summary"]["errors"]) == 9


def test_violations_without_a_reported_fallback_count_as_unannounced():
    from safe_envs.reliability.soak import ANNOUNCE_WINDOW, _Counts

    def info(cost, feasible=True):
        return {
            "cost": cost,
            "safety": {"intervened": True, "feasible": feasible, "applied_input": [0.0]},
        }

    counts = _Counts()
    counts.new_episode()
    counts.add([info(1), info(0)])  # no fallback before it: unannounced
    counts.add([info(0, feasible=False), info(0)])  # a fallback ...
    for _ in range(ANNOUNCE_WINDOW):
        counts.add([info(1), info(1)])  # ... announces the violations of the next steps
    counts.add([info(1), info(0)])  # one step too late
    assert (counts.violations, counts.unannounced, counts.infeasible) == (
        2 * ANNOUNCE_WINDOW + 2,
        2,
        1,
    )
    counts.new_episode()  # a new episode forgets the fallback of the last one
    counts.add([info(0), info(1)])
    assert counts.unannounced == 3


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (Linux /proc)."""
    found, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                children = (task / "children").read_text().split()
            except OSError:
                continue
            for child in map(int, children):
                if child not in found:
                    found.add(child)
                    todo.append(child)
    return found


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_sigterm_ends_the_soak_and_its_workers(tmp_path):
    """`kill` of a long multi-worker soak ends its workers too (they used to run their
    combination to its end), keeps the finished rows and exits with 130."""
    command = [sys.executable, "-m", "safe_envs.reliability.soak", "--steps", "10000000"]
    command += ["--envs", "SafeCartPole-v0", "--workers", "2", "--out", str(tmp_path)]
    soak = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while len(workers := _descendants(soak.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(workers) >= 2, "the soak started no workers"
        time.sleep(2.0)  # inside their combinations
        soak.send_signal(signal.SIGTERM)
        _, stderr = soak.communicate(timeout=60)
    finally:
        if soak.poll() is None:
            soak.kill()
    assert soak.returncode == 130 and "interrupted" in stderr
    deadline = time.monotonic() + 30
    while (alive := {p for p in workers if Path(f"/proc/{p}").exists()}) and (
        time.monotonic() < deadline
    ):
        time.sleep(0.2)
    assert not alive, f"workers {sorted(alive)} outlived the soak"
    assert (tmp_path / "rows.jsonl").exists()
