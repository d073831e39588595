"""The catalog of reproductions and benchmarks that ``safe-envs reproduce`` / ``benchmark`` run.

Every entry names a module with ``main(argv: list[str] | None = None) -> int``; nothing is
imported until :func:`run` is called. A reproduction's ``main`` accepts ``--out DIR`` (default
``results/<name>``) and writes there its tables as markdown (``table.md``) and JSON
(``table.json``) and its figures as PNG; a benchmark's ``main`` prints its tables. ``quick`` is
the argv of a smoke run (seconds, at most about a minute on 2 cores).

Example::

    from safe_envs.experiments.catalog import REPRODUCTIONS, run

    run(REPRODUCTIONS["chattering"], [*REPRODUCTIONS["chattering"].quick, "--out", "tmp"])
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class Entry:
    """One runnable reproduction or benchmark.

    Attributes:
        module: import path of the module whose ``main(argv) -> int`` runs it.
        summary: one line: what it reproduces or measures (thesis table / figure) and how
            long the default run takes.
        quick: argv of a smoke run of a few seconds to about a minute.
    """

    module: str
    summary: str
    quick: tuple[str, ...] = ()


REPRODUCTIONS: dict[str, Entry] = {
    "chattering": Entry(
        "safe_envs.experiments.chattering",
        "Table 3.2 / Fig. 3.9: sampled-time vs continuous invariance control, chattering and "
        "violations at three tilted planes (60 s per run, about 40 s)",
        ("--duration", "2"),
    ),
    "pendulum": Entry(
        "safe_envs.experiments.pendulum",
        "Table 3.1 / Fig. 3.6: augmented vs standard invariance control on the cart-pole "
        "pendulum (3 s at T = 0.2 ms, about 10 s)",
        ("--duration", "1.5"),
    ),
    "examples": Entry(
        "safe_envs.experiments.examples",
        "Fig. 3.4 double integrator, sampled vs continuous; Examples 3.6 / 3.7 (Fig. 3.3) with "
        "Theorem 3.3's boundedness condition (about 10 s)",
        ("--duration", "4", "--fig34-duration", "2"),
    ),
    "uncertainty": Entry(
        "safe_envs.experiments.uncertainty",
        "Tables 4.3 / 4.4, Fig. 4.2: robust, probabilistic and scenario invariance control "
        "among uncertain moving discs (1000 trajectories, a few minutes)",
        ("--duration", "3", "--trajectories", "40", "--scenario-sets", "2"),
    ),
    "multiagent": Entry(
        "safe_envs.experiments.multiagent",
        "Tables 5.1 / 5.2, Figs. 5.7-5.10: shared constraints on swarm_v0 (swap, trap, corners) "
        "and extra scenarios (about 10 min)",
        ("--quick",),
    ),
}

BENCHMARKS: dict[str, Entry] = {
    "filter": Entry(
        "safe_envs.benchmarks.filter",
        "CorrectiveControl.filter latency vs a bare qpsolvers / DAQP solve of the same QP "
        "(10,000 calls per column, about 1 min)",
        ("--quick",),
    ),
    "envs": Entry(
        "safe_envs.benchmarks.envs",
        "steps per second of every env, bare vs under the SafetyFilter, and of the vectorized "
        "SafePointMass-v0 (about 1 min)",
        ("--quick",),
    ),
    "swarm": Entry(
        "safe_envs.benchmarks.swarm",
        "shared filter time per step on swarm_v0 for n = 10 ... 1000 agents (about 2 min)",
        ("--quick",),
    ),
    "traps": Entry(
        "safe_envs.benchmarks.traps",
        "trap test of Theorem 5.2 (Farkas LP) vs scipy's HiGHS (about 20 s)",
        ("--quick",),
    ),
    "training": Entry(
        "safe_envs.benchmarks.training",
        "training steps per second, PPO on SafeReach-v0 behind the invariance filter, in "
        "this process (DummyVecEnv, 1 env) vs worker processes (2 envs) (about 5 min)",
        ("--quick",),
    ),
    "uncertainty": Entry(
        "safe_envs.benchmarks.uncertainty",
        "per-step cost of robust / probabilistic / scenario filters of sec. 4.5 vs the exact "
        "one, per call and closed loop (Table 4.2's comparison, about 2 min)",
        ("--quick",),
    ),
}


def run(entry: Entry, argv: list[str]) -> int:
    """Import ``entry.module`` and return ``main(list(argv))``, its exit status."""
    module = importlib.import_module(entry.module)
    status = module.main(list(argv))
    return 0 if status is None else int(status)


__all__ = ["BENCHMARKS", "REPRODUCTIONS", "Entry", "run"]
