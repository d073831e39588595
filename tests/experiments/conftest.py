"""One quick run per reproduction, shared by the tests that check its files and numbers."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from safe_envs.experiments import catalog


@dataclass(frozen=True)
class QuickRun:
    """Outcome of ``catalog.run(entry, [*entry.quick, "--out", out])``."""

    status: int
    out: Path
    stdout: str  # file descriptor 1 (C-level output included), captured with capfd
    wall: float


@pytest.fixture(scope="session")
def _quick_runs() -> dict[str, QuickRun]:
    return {}


@pytest.fixture
def quick_reproduction(capfd, tmp_path_factory, _quick_runs):
    """``quick_reproduction(name)`` -> :class:`QuickRun` of REPRODUCTIONS[name]'s quick argv
    (run once per session; later calls return the first run)."""

    def run(name: str) -> QuickRun:
        if name not in _quick_runs:
            entry = catalog.REPRODUCTIONS[name]
            out = tmp_path_factory.mktemp(f"quick_{name}")
            capfd.readouterr()
            start = time.perf_counter()
            status = catalog.run(entry, [*entry.quick, "--out", str(out)])
            wall = time.perf_counter() - start
            _quick_runs[name] = QuickRun(status, out, capfd.readouterr().out, wall)
        return _quick_runs[name]

    return run
