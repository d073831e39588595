"""Adversarial soak: every env x every filter x hostile policies, measured.

Each combination runs seeded episodes until its step budget is spent, with a policy of
:mod:`safe_envs.reliability.adversaries` (and env variants with strong human pushes or
fast hand lunges), and reports: steps, violations of the guaranteed quantities (the sum
of ``info["cost"]``, i.e. constraint-steps above the env's stated tolerance), those of them
not announced by an infeasible safety QP in their step or the ``ANNOUNCE_WINDOW`` steps
before (a filter whose QP was feasible throughout let them through), the worst h,
interventions, infeasible steps and the fallbacks used, physics divergences, non-finite
actions or observations, the median and worst filter time, and the growth of the process's
resident memory from the first to the last episode. Filter "none" runs the same scenario
bare, to show it does violate.

``safe-envs soak`` / ``python scripts/soak.py``: ``--steps`` in total, spread over the
combinations and over ``--workers`` processes. Default: 2 x 10^5 steps (a few minutes); the
long run of docs/reliability.md is ``--steps 10000000``. Each finished combination is
appended to ``OUT/rows.jsonl`` at once, so an interrupted run keeps what it finished.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn, cast

import numpy as np

from ..agents.envs import env_ids, is_multiagent, make_env
from ..agents.tables import markdown_table
from .adversaries import MULTI_POLICIES, SINGLE_POLICIES, Adversary

FILTERS = ("none", "invariance", "cbf")
#: a violation counts as announced when its step or one of the steps this many before it
#: (same episode) reported an infeasible safety QP (a fallback was used)
ANNOUNCE_WINDOW = 100
#: env -> variant -> env kwargs; every variant runs with the random policy only, the
#: default variant with every policy
VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "safe_envs/SafeReach-v0": {
        "default": {},
        "pushes": {"push_force": 80.0},
        # fast lunges at the end effector: peak hand speeds up to 2.8 m/s (default 1.3)
        "lunge": {"hand_speed": (0.8, 1.5), "lunge_share": 0.8},
    },
    "safe_envs/SafeReachTorque-v0": {"default": {}},
    "safe_envs/SafeCartPole-v0": {"default": {}},
    "safe_envs/SafePointMass-v0": {"default": {}},
    "safe_envs/swarm_v0": {"default": {"scenario": "random", "n": 12}},
    "safe_envs/dual_arm_v0": {"default": {"task": "goals"}, "pushes": {"push_force": 80.0}},
}
COLUMNS = (
    ("env", "env"),
    ("variant", "variant"),
    ("policy", "policy"),
    ("filter", "filter"),
    ("steps", "steps"),
    ("violations", "violations"),
    ("unannounced", "unannounced"),
    ("worst_margin", "worst h"),
    ("intervention_rate", "interventions"),
    ("infeasible", "infeasible"),
    ("fallbacks_text", "fallbacks"),
    ("diverged", "diverged"),
    ("non_finite", "non-finite"),
    ("filter_median_us", "filter median us"),
    ("filter_worst_us", "filter worst us"),
    ("memory_growth_mb", "memory growth MB"),
)


@dataclass(frozen=True)
class Combination:
    """One soak run: env (with a variant's kwargs), filter, policy."""

    env_id: str
    filter: str
    policy: str
    variant: str = "default"

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return dict(VARIANTS[self.env_id][self.variant])


def combinations(
    envs: list[str] | None = None,
    filters: list[str] | None = None,
    policies: list[str] | None = None,
) -> list[Combination]:
    """The grid: for each env its default variant with every policy (those of multi-agent
    envs include ``collide``) and the other variants with ``random``, each behind every
    filter."""
    out = []
    for env_id in envs or env_ids():
        names = MULTI_POLICIES if is_multiagent(env_id) else SINGLE_POLICIES
        chosen = [p for p in names if policies is None or p in policies]
        for variant in VARIANTS[env_id]:
            for policy in chosen if variant == "default" else [p for p in chosen if p == "random"]:
                for filter_name in filters or FILTERS:
                    out.append(Combination(env_id, filter_name, policy, variant))
    return out


def resident_mb() -> float:
    """The process's resident memory [MB] (Linux /proc; the peak elsewhere)."""
    try:
        with open("/proc/self/statm") as handle:
            pages = int(handle.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):  # pragma: no cover - not Linux
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@dataclass
class _Counts:
    steps: int = 0
    episodes: int = 0
    violations: int = 0
    worst_margin: float = -np.inf
    interventions: int = 0
    infeasible: int = 0
    diverged: int = 0
    non_finite: int = 0
    unannounced: int = 0
    fallbacks: Counter = field(default_factory=Counter)
    times: list = field(default_factory=list)
    last_infeasible: float = -np.inf  # the step of the episode's last infeasible report

    def new_episode(self) -> None:
        self.episodes += 1
        self.last_infeasible = -np.inf

    def add(self, infos: list[dict]) -> None:
        self.steps += 1
        violations = sum(int(i.get("cost", 0)) for i in infos)
        self.violations += violations
        margins = [i["constraint_margin"] for i in infos if "constraint_margin" in i]
        if margins:
            self.worst_margin = max(self.worst_margin, max(margins))
        self.diverged += any(i.get("physics_diverged", False) for i in infos)
        safety = [i["safety"] for i in infos if "safety" in i]
        if safety:
            self.interventions += any(s["intervened"] for s in safety)
            if not all(s["feasible"] for s in safety):
                self.infeasible += 1
                self.last_infeasible = self.steps
            for s in safety:
                if s.get("fallback"):
                    self.fallbacks[s["fallback"]] += 1
                if not np.all(np.isfinite(s["applied_input"])):
                    self.non_finite += 1
            if safety[0].get("solve_time") is not None:
                self.times.append(safety[0]["solve_time"])
        if violations and self.steps - self.last_infeasible > ANNOUNCE_WINDOW:
            self.unannounced += violations


def run_combination(combo: Combination, steps: int, seed: int = 0) -> dict[str, Any]:
    """Soak one combination for ``steps`` env steps; the measured row."""
    options = {"record_time": True} if combo.filter != "none" else None
    env = make_env(combo.env_id, combo.filter, combo.env_kwargs, options)
    counts = _Counts()
    rng = np.random.default_rng([seed, 7])
    start = time.perf_counter()
    memory_start = None
    try:
        adversary = Adversary(combo.policy, env, rng)
        while counts.steps < steps:
            observation, _ = env.reset(seed=seed + counts.episodes)
            if memory_start is None:
                memory_start = resident_mb()
            counts.new_episode()
            while counts.steps < steps:
                observation, terminated, truncated, infos = _step(env, adversary.act())
                counts.add(infos)
                if not _finite(observation):
                    counts.non_finite += 1
                if terminated or truncated:
                    break
    finally:
        env.close()
    wall = time.perf_counter() - start
    times = np.array(counts.times) * 1e6
    return {
        **asdict(combo),
        "env": combo.env_id.split("/")[-1],
        "steps": counts.steps,
        "episodes": counts.episodes,
        "violations": counts.violations,
        "unannounced": counts.unannounced,
        "worst_margin": float(counts.worst_margin),
        "interventions": counts.interventions,
        "intervention_rate": counts.interventions / max(counts.steps, 1),
        "infeasible": counts.infeasible,
        "fallbacks": dict(counts.fallbacks),
        "fallbacks_text": ", ".join(f"{k} {v}" for k, v in counts.fallbacks.items()) or "-",
        "diverged": counts.diverged,
        "non_finite": counts.non_finite,
        "filter_median_us": float(np.median(times)) if times.size else None,
        "filter_worst_us": float(times.max()) if times.size else None,
        # (measured at the first reset)
        "memory_growth_mb": resident_mb() - cast(float, memory_start),
        "wall_time": wall,
    }


def _step(env: Any, action: Any) -> tuple[Any, bool, bool, list[dict[str, Any]]]:
    """One step; infos as a list (one per agent), ``terminated`` / ``truncated`` for all."""
    if hasattr(env, "possible_agents"):
        observations, _, terminations, _, infos = env.step(action)
        done = not env.agents
        return observations, done and any(terminations.values()), done, list(infos.values())
    observation, _, terminated, truncated, info = env.step(action)
    return observation, terminated, truncated, [info]


def _finite(observation: np.ndarray | dict[str, np.ndarray]) -> bool:
    if isinstance(observation, dict):
        return all(np.isfinite(o).all() for o in observation.values())
    return bool(np.isfinite(observation).all())


def _job(combo: Combination, steps: int, seed: int) -> dict[str, Any]:
    """:func:`run_combination`; an exception becomes an ``error`` row (one broken
    combination does not end the soak)."""
    try:
        return run_combination(combo, steps, seed)
    except Exception as exc:  # the soak reports whatever broke
        return {
            **asdict(combo),
            "env": combo.env_id.split("/")[-1],
            "steps": 0,
            "error": f"{type(exc).__name__}: {exc}",
        }


def run_soak(
    total_steps: int,
    workers: int = 1,
    seed: int = 0,
    envs: list[str] | None = None,
    filters: list[str] | None = None,
    policies: list[str] | None = None,
    log: Callable[[str], None] = print,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Every combination with ``total_steps / combinations`` steps, on ``workers``
    processes; the rows in grid order. ``on_row(row)`` is called as each one finishes."""
    grid = combinations(envs, filters, policies)
    per = max(1, int(total_steps) // len(grid))
    log(f"soak: {len(grid)} combinations x {per} steps on {workers} worker(s)")
    done = on_row or (lambda row: None)
    if workers <= 1:
        rows = []
        for combo in grid:
            rows.append(_job(combo, per, seed))
            done(rows[-1])
        return rows
    # multiprocessing's Pool, not ProcessPoolExecutor: leaving the block (done, Ctrl-C, or
    # SIGTERM through main) terminates the workers, where an executor's workers would run
    # their combination (up to an hour in the long run) to its end after the parent died.
    with get_context("spawn").Pool(workers) as pool:
        slots: list[dict[str, Any] | None] = [None] * len(grid)
        jobs = [(k, combo, per, seed) for k, combo in enumerate(grid)]
        for k, row in pool.imap_unordered(_indexed_job, jobs):
            slots[k] = row
            done(row)
        return cast(list[dict[str, Any]], slots)  # (every slot filled)


def _indexed_job(job: tuple[int, Combination, int, int]) -> tuple[int, dict[str, Any]]:
    k, combo, steps, seed = job
    return k, _job(combo, steps, seed)


def _raise_interrupt(signum: int, frame: FrameType | None) -> NoReturn:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200_000, help="env steps in total")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--envs", nargs="+", default=None, metavar="ENV")
    parser.add_argument("--filters", nargs="+", choices=FILTERS, default=None)
    parser.add_argument("--policies", nargs="+", choices=sorted(set(MULTI_POLICIES)), default=None)
    parser.add_argument("--out", type=Path, default=Path("results/soak"))
    args = parser.parse_args(argv)
    if args.steps < 1 or args.workers < 1 or args.seed < 0:
        parser.error("--steps and --workers must be positive, --seed non-negative")
    envs = None
    if args.envs:
        from ..agents.envs import check_env_id

        try:
            envs = [check_env_id(e) for e in args.envs]
        except ValueError as error:
            parser.error(str(error))
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    # Each finished combination is kept at once: an interrupted long run keeps what it did.
    with open(args.out / "rows.jsonl", "w") as partial:

        def keep(row: dict[str, Any]) -> None:
            partial.write(json.dumps(row) + "\n")
            partial.flush()

        # `kill` (SIGTERM) stops like Ctrl-C: the workers end, the finished rows stay.
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            rows = run_soak(
                args.steps, args.workers, args.seed, envs, args.filters, args.policies, on_row=keep
            )
        except KeyboardInterrupt:
            print(f"soak: interrupted; finished rows in {args.out / 'rows.jsonl'}", file=sys.stderr)
            return 130
        finally:
            signal.signal(signal.SIGTERM, previous)
    wall = time.perf_counter() - start
    table = markdown_table(rows, COLUMNS)
    filtered = [r for r in rows if r["filter"] != "none"]
    summary = {
        "steps": sum(r["steps"] for r in rows),
        "filtered_steps": sum(r["steps"] for r in filtered),
        "filtered_violations": sum(r.get("violations", 0) for r in filtered),
        "filtered_unannounced": sum(r.get("unannounced", 0) for r in filtered),
        "filtered_infeasible": sum(r.get("infeasible", 0) for r in filtered),
        "bare_violations": sum(r.get("violations", 0) for r in rows if r["filter"] == "none"),
        "non_finite": sum(r.get("non_finite", 0) for r in rows),
        "errors": [
            f"{r['env']} {r['policy']} {r['filter']}: {r['error']}" for r in rows if "error" in r
        ],
        "wall_time": wall,
        "workers": args.workers,
        "seed": args.seed,
    }
    print(table)
    print()
    print(json.dumps(summary, indent=2))
    (args.out / "table.md").write_text(f"# Soak, {summary['steps']} steps\n\n{table}\n")
    (args.out / "table.json").write_text(
        json.dumps({"summary": summary, "rows": rows}, indent=2) + "\n"
    )
    print(f"written: {args.out / 'table.md'}, {args.out / 'table.json'}")
    return 1 if summary["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
