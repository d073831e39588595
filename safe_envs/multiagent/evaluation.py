"""Episode metrics of multi-agent runs: safety, success, deadlocks, effort and filter cost.

:func:`run_episode` steps a (possibly filtered) safe_envs ParallelEnv with a policy -- the
env's own nominal control by default -- and measures what every multi-agent evaluation
reports (:class:`EpisodeMetrics`); :func:`summarize` aggregates episodes into rates.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pettingzoo import ParallelEnv

#: an agent slower than this [m/s] counts as at rest
REST_SPEED = 1e-2
#: a deadlock: agents short of their goals, all at rest for this long [s] at the end
DEADLOCK_WINDOW = 1.0


@dataclass(frozen=True)
class EpisodeMetrics:
    """What one episode showed.

    Attributes:
        agents: number of agents.
        steps: env steps run.
        safe_rate: fraction of agents never in violation (``info["cost"]`` always 0).
        success_rate: fraction of agents at their goals at the end (None for envs without
            goals: no ``at_goal`` in the infos).
        deadlock: the episode ended with agents short of their goals and everyone at rest
            for the last ``DEADLOCK_WINDOW`` seconds (needs an env with ``velocity``).
        makespan: time until every agent was at its goal at once [s] (None if never).
        worst_h: the largest constraint value seen (<= 0 admissible).
        violations: agent-steps with cost > 0.
        mean_correction: mean ||u_safe - u_nominal|| over agents and steps (0 unfiltered).
        trap_events: times an agent became trapped (Def. 5.6) with its given community.
        reassignments: times an agent's community was changed by Algorithm 2 (onsets).
        infeasible: agent-steps the filter had to fall back.
        filter_time_per_agent: median filter time per step divided by the agents [s].
        progress: mean reduction of the distance to the goal per agent [m] (None without
            ``distance_to_goal`` in the infos).
    """

    agents: int
    steps: int
    safe_rate: float
    success_rate: float | None
    deadlock: bool
    makespan: float | None
    worst_h: float
    violations: int
    mean_correction: float
    trap_events: int
    reassignments: int
    infeasible: int
    filter_time_per_agent: float | None
    progress: float | None

    def as_dict(self) -> dict:
        return asdict(self)


def nominal_policy(env: ParallelEnv) -> Callable[[dict], dict]:
    """The env's nominal control (``nominal_inputs``) as a policy: observations -> actions."""
    base = env.unwrapped

    def policy(_observations: dict) -> dict:
        return base.input_to_action(base.nominal_inputs())

    return policy


def run_episode(
    env: ParallelEnv,
    policy: Callable[[dict], dict] | None = None,
    seed: int | None = None,
    max_steps: int | None = None,
) -> EpisodeMetrics:
    """Run one episode of ``env`` (a ParallelEnv, bare or wrapped) and measure it."""
    base = env.unwrapped
    policy = nominal_policy(env) if policy is None else policy
    observations, infos = env.reset(seed=seed)
    names = list(base.possible_agents)
    n = len(names)
    T = float(base.control_period)
    window = max(1, round(DEADLOCK_WINDOW / T))
    start_distance = np.array([infos[a].get("distance_to_goal", np.nan) for a in names])
    violated = np.zeros(n, dtype=bool)
    worst, violations, corrections, times = -np.inf, 0, [], []
    trap_events = reassignments = infeasible = 0
    was_trapped = np.zeros(n, dtype=bool)
    was_reassigned = np.zeros(n, dtype=bool)
    recent_speed: list[float] = []
    makespan = None
    steps = 0
    limit = max_steps if max_steps is not None else np.inf
    while base.agents and steps < limit:
        observations, _, _, _, infos = env.step(policy(observations))
        steps += 1
        worst = max(worst, float(np.max(base.constraint_values())))
        cost = np.array([infos[a]["cost"] for a in names])
        violated |= cost > 0
        violations += int((cost > 0).sum())
        safety = [infos[a].get("safety") for a in names]
        if safety[0] is not None:
            corrections.append(np.mean([s["correction_norm"] for s in safety]))
            trapped = np.array([s["trapped"] for s in safety])
            moved = np.array([s["reassigned"] for s in safety])
            trap_events += int((trapped & ~was_trapped).sum())
            reassignments += int((moved & ~was_reassigned).sum())
            was_trapped, was_reassigned = trapped, moved
            infeasible += sum(not s["feasible"] for s in safety)
            if safety[0]["solve_time"] is not None:
                times.append(safety[0]["solve_time"] / n)
        at_goal = np.array([infos[a].get("at_goal", False) for a in names])
        if makespan is None and at_goal.all():
            makespan = steps * T
        if hasattr(base, "velocity"):
            moving = ~at_goal
            speed = np.linalg.norm(base.velocity[moving], axis=1).max() if moving.any() else 0.0
            recent_speed.append(float(speed))
            recent_speed = recent_speed[-window:]
    goals = all("at_goal" in infos[a] for a in names)
    at_goal = np.array([infos[a].get("at_goal", False) for a in names])
    end_distance = np.array([infos[a].get("distance_to_goal", np.nan) for a in names])
    progress = start_distance - end_distance
    deadlock = bool(
        goals
        and not at_goal.all()
        and len(recent_speed) == window
        and max(recent_speed) < REST_SPEED
    )
    return EpisodeMetrics(
        agents=n,
        steps=steps,
        safe_rate=float(1.0 - violated.mean()),
        success_rate=float(at_goal.mean()) if goals else None,
        deadlock=deadlock,
        makespan=makespan,
        worst_h=worst,
        violations=violations,
        mean_correction=float(np.mean(corrections)) if corrections else 0.0,
        trap_events=trap_events,
        reassignments=reassignments,
        infeasible=infeasible,
        filter_time_per_agent=float(np.median(times)) if times else None,
        progress=float(progress.mean()) if np.isfinite(progress).all() else None,
    )


def summarize(episodes: Sequence[EpisodeMetrics]) -> dict:
    """Rates and means over episodes (makespan: mean over the episodes that finished)."""
    if not episodes:
        raise ValueError("summarize needs at least one episode")
    spans = [e.makespan for e in episodes if e.makespan is not None]
    times = [e.filter_time_per_agent for e in episodes if e.filter_time_per_agent is not None]
    return {
        "episodes": len(episodes),
        "safe_rate": float(np.mean([e.safe_rate for e in episodes])),
        "success_rate": _mean([e.success_rate for e in episodes]),
        "deadlock_rate": float(np.mean([e.deadlock for e in episodes])),
        "makespan": float(np.mean(spans)) if spans else None,
        "finished": len(spans),
        "worst_h": float(max(e.worst_h for e in episodes)),
        "violations": int(sum(e.violations for e in episodes)),
        "mean_correction": float(np.mean([e.mean_correction for e in episodes])),
        "trap_events": int(sum(e.trap_events for e in episodes)),
        "reassignments": int(sum(e.reassignments for e in episodes)),
        "infeasible": int(sum(e.infeasible for e in episodes)),
        "filter_time_per_agent": float(np.median(times)) if times else None,
        "progress": _mean([e.progress for e in episodes]),
    }


def _mean(values: Iterable[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None
