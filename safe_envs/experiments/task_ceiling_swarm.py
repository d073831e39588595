"""The task ceiling of swarm_v0: the nominal controller behind the filter.

A task definition is fair when a good controller can always meet it behind the safety
filter. This measures it for the swarm: Table 5.1's PD law of each agent toward its
admissible goal (:class:`~safe_envs.agents.nominal.SwarmPD`, from the agents' observations)
behind :class:`~safe_envs.wrappers.SharedSafetyFilter` (its default method, invariance
control, and default sharing), one episode per seed (default 20 seeds from 1000, the
``"random"`` scenario at its default n = 10 agents), against the targets: at least
:data:`TARGET_AT_GOALS` of the agents at their goals and no collision. Printed beside it, for
reference: the same controller without a filter (its collisions show what the filter
prevents) and the zero action ("do nothing") behind the filter, whose return must stay below
the nominal controller's (the reward has no do-nothing optimum).

Columns: ``at goals`` (the fraction of agents whose task is met -- reached and held, the
env's ``info[agent]["is_success"]`` at the episode's last step -- over all agents of all
episodes) and its target; ``at goal at end`` (within ``goal_tolerance`` at the last step,
``info[agent]["at_goal"]``); ``collisions`` (steps x pairs with h_ij above the env's
tolerance for pairs, 1 mm) and its target 0; ``other violations`` (walls, obstacles);
``worst pair h`` (the largest h_ij of every step, <= 0: apart); ``return`` (per agent, mean);
``steps`` (mean episode length); ``corrected`` (the fraction of agent-steps the filter
changed).

Usage: ``python -m safe_envs.experiments.task_ceiling_swarm [--episodes 20] [--first-seed
1000] [--n 10] [--scenario random] [--out DIR]`` (about 30 s on one core at the defaults).
Exit status 0 when the judged row meets both targets, 1 otherwise.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..agents.nominal import SwarmPD
from ..multiagent import swarm_v0
from ..multiagent.scenarios import SCENARIOS
from ..wrappers import SharedSafetyFilter
from .reporting import markdown_table, write_tables

#: the fraction of agents at their goals the nominal controller must reach behind the filter
TARGET_AT_GOALS = 0.95
#: what a row runs: (controller, filtered, judged)
ROWS = (("nominal", True, True), ("nominal", False, False), ("zero", True, False))


@dataclass(frozen=True)
class Case:
    """One row: a controller on the swarm, behind the default shared filter or bare.

    Attributes:
        controller: ``"nominal"`` (:class:`~safe_envs.agents.nominal.SwarmPD`) or ``"zero"``.
        filtered: behind ``SharedSafetyFilter`` (its defaults) or not.
        judged: held to :data:`TARGET_AT_GOALS` and zero collisions.
        scenario, n: the swarm's layout (``swarm_v0.parallel_env``'s arguments).
    """

    controller: str
    filtered: bool
    judged: bool = False
    scenario: str = "random"
    n: int | None = None

    @property
    def label(self) -> str:
        return f"{self.controller} / {'shared filter' if self.filtered else 'none'}"


@dataclass
class Result:
    """The measured numbers of one case (see the module docstring for the columns)."""

    case: Case
    at_goals: float
    at_goal_at_end: float
    collisions: int
    other_violations: int
    worst_pair: float
    return_mean: float
    steps_mean: float
    corrected: float | None
    seconds: float
    failed_seeds: list[int] = field(default_factory=list)

    @property
    def meets_target(self) -> bool:
        return self.at_goals >= TARGET_AT_GOALS and self.collisions == 0


def measure(case: Case, seeds: Sequence[int]) -> Result:
    """Run one episode per seed of ``case`` and count (:class:`Result`)."""
    base = swarm_v0.parallel_env(scenario=case.scenario, n=case.n)
    env = SharedSafetyFilter(base, record_time=False) if case.filtered else base
    start = time.perf_counter()
    try:
        groups = np.asarray(base.constraint_groups, dtype=object)
        pair = groups == "agents"
        tolerances = base._tolerances
        policy = SwarmPD(base) if case.controller == "nominal" else None
        zero = np.zeros(2)
        success, at_goal, returns, lengths, failed = [], [], [], [], []
        collisions = other = corrected = agent_steps = 0
        worst = -np.inf
        for seed in seeds:
            observations, _ = env.reset(seed=int(seed))
            total, steps = 0.0, 0
            while env.agents:
                actions: dict[str, np.ndarray] = {
                    a: zero if policy is None else policy(observations[a]) for a in env.agents
                }
                observations, rewards, _, _, infos = env.step(actions)
                total += sum(rewards.values())
                steps += 1
                h = base.constraint_values()
                violated = h > tolerances
                collisions += int(violated[pair].sum())
                other += int(violated[~pair].sum())
                if pair.any():
                    worst = max(worst, float(h[pair].max()))
                if case.filtered:
                    corrected += sum(bool(i["safety"]["intervened"]) for i in infos.values())
                    agent_steps += len(infos)
            met = [bool(infos[a]["is_success"]) for a in base.possible_agents]
            success += met
            at_goal += [bool(infos[a]["at_goal"]) for a in base.possible_agents]
            returns.append(total / base.n)
            lengths.append(steps)
            if not all(met):
                failed.append(int(seed))
    finally:
        env.close()
    return Result(
        case,
        float(np.mean(success)),
        float(np.mean(at_goal)),
        collisions,
        other,
        worst,
        float(np.mean(returns)),
        float(np.mean(lengths)),
        corrected / agent_steps if agent_steps else None,
        time.perf_counter() - start,
        failed,
    )


HEADER = (
    "controller / filter",
    "at goals",
    "target",
    "at goal at end",
    "collisions",
    "target",
    "other violations",
    "worst pair h",
    "return",
    "steps",
    "corrected",
)


def _row(result: Result) -> list[str]:
    judged = result.case.judged
    return [
        result.case.label,
        f"{result.at_goals:.3f}",
        f">= {TARGET_AT_GOALS:.2f}" if judged else "-",
        f"{result.at_goal_at_end:.3f}",
        str(result.collisions),
        "0" if judged else "-",
        str(result.other_violations),
        f"{result.worst_pair:.2g}",
        f"{result.return_mean:.1f}",
        f"{result.steps_mean:.0f}",
        "-" if result.corrected is None else f"{result.corrected:.3f}",
    ]


def table(results: Sequence[Result]) -> str:
    """The markdown table of ``results``."""
    return markdown_table(HEADER, [_row(r) for r in results])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m safe_envs.experiments.task_ceiling_swarm",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--episodes", type=int, default=20, help="seeds per row (20)")
    parser.add_argument("--first-seed", type=int, default=1000, help="first seed (1000)")
    parser.add_argument("--n", type=int, default=None, help="agents (the scenario's default)")
    parser.add_argument(
        "--scenario",
        default="random",
        choices=[s for s in SCENARIOS if s not in ("trap", "corners")],
        help="layout with goals (random)",
    )
    parser.add_argument("--out", type=Path, default=None, help="also write table.md/json here")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    results = []
    for controller, filtered, judged in ROWS:
        case = Case(controller, filtered, judged, args.scenario, args.n)
        result = measure(case, seeds)
        results.append(result)
        print(
            f"swarm_v0 {case.label}: agents at goals {result.at_goals:.3f}"
            + (f" (target >= {TARGET_AT_GOALS:.2f})" if judged else "")
            + f", collisions {result.collisions}"
            + (" (target 0)" if judged else "")
            + f", {result.seconds:.0f} s",
            flush=True,
        )
    probe = swarm_v0.parallel_env(scenario=args.scenario, n=args.n)
    agents = probe.n
    probe.close()
    text = (
        f"swarm_v0 task ceiling, scenario {args.scenario!r}, {agents} agents, "
        f"{args.episodes} episodes per row (seeds {seeds.start}-{seeds.stop - 1})"
        f"\n\n{table(results)}\n"
    )
    failed = [
        f"{r.case.label}: seeds {r.failed_seeds}"
        for r in results
        if r.case.judged and r.failed_seeds
    ]
    if failed:
        text += "\nEpisodes of the judged row with an agent short of its goal:\n"
        text += "\n".join(f"- {f}" for f in failed)
    print("\n" + text)
    if args.out is not None:
        data: list[dict[str, Any]] = [
            {
                "controller": r.case.controller,
                "filtered": r.case.filtered,
                "judged": r.case.judged,
                "target_at_goals": TARGET_AT_GOALS if r.case.judged else None,
                "at_goals": r.at_goals,
                "at_goal_at_end": r.at_goal_at_end,
                "collisions": r.collisions,
                "other_violations": r.other_violations,
                "worst_pair_h": r.worst_pair,
                "return_mean": r.return_mean,
                "steps_mean": r.steps_mean,
                "corrected": r.corrected,
                "failed_seeds": r.failed_seeds,
                "seconds": r.seconds,
            }
            for r in results
        ]
        write_tables(args.out, text, {"seeds": list(seeds), "agents": agents, "rows": data})
    return 0 if all(r.meets_target for r in results if r.case.judged) else 1


if __name__ == "__main__":
    raise SystemExit(main())
