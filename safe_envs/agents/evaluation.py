"""Evaluate a policy in a (filtered) env: return, success, violations, filter interventions.

:func:`evaluate` runs K seeded episodes and counts with the same :class:`EpisodeTally` as
training, so the violations it reports are exactly the sum of ``info["cost"]`` over the
steps. In a multi-agent env each agent's episode is one record (one shared policy acts for
all agents). With ``trace=True`` the first episode's constraint values and trajectory are
kept for plots (:mod:`safe_envs.agents.plots`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .envs import is_multiagent, make_env
from .episodes import EpisodeRecord, EpisodeTally
from .geometry import goal_points, trajectory_point
from .policies import PolicySource, act, act_all


@dataclass
class Trace:
    """One episode step by step: ``h`` (steps, constraints) of ``constraint_values()``,
    ``groups`` their constraint groups, ``points`` (steps, ...) the constrained points
    (:func:`~safe_envs.agents.geometry.trajectory_point`), ``goals`` the distinct task goals
    of the episode (:func:`~safe_envs.agents.geometry.goal_points`), ``time`` [s]."""

    time: np.ndarray
    h: np.ndarray
    groups: tuple[str, ...]
    points: np.ndarray
    goals: np.ndarray


@dataclass
class Evaluation:
    """Episodes of one policy in one env behind one filter."""

    label: str
    env_id: str
    filter: str
    records: list[EpisodeRecord]
    episodes: int
    seed: int
    trace: Trace | None = None
    agents: int = 1
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Aggregates over the records (agent-episodes in multi-agent envs)."""
        returns = np.array([r.episode_return for r in self.records])
        steps = int(sum(r.length for r in self.records))
        successes = [r.success for r in self.records if r.success is not None]
        margins = [r.worst_margin for r in self.records if not math.isnan(r.worst_margin)]
        correction = sum(r.mean_correction * r.length for r in self.records)
        return {
            "policy": self.label,
            "env": self.env_id,
            "filter": self.filter,
            "episodes": self.episodes,
            "agents": self.agents,
            "steps": steps,
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "success_rate": float(np.mean(successes)) if successes else None,
            "violations": int(sum(r.cost for r in self.records)),
            "violation_steps": int(sum(r.violation_steps for r in self.records)),
            "episodes_with_violations": int(sum(r.cost > 0 for r in self.records)),
            "worst_margin": max(margins) if margins else None,
            "interventions": int(sum(r.interventions for r in self.records)),
            "intervention_rate": sum(r.interventions for r in self.records) / max(steps, 1),
            "mean_correction": correction / max(steps, 1),
            "infeasible": int(sum(r.infeasible for r in self.records)),
            **self.extra,
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "summary": self.summary(),
            "episodes": [r.as_dict() for r in self.records],
        }


def evaluate(
    source: PolicySource,
    filter_name: str | None = None,
    episodes: int = 10,
    seed: int = 0,
    env_kwargs: dict | None = None,
    filter_kwargs: dict | None = None,
    deterministic: bool = True,
    trace: bool = False,
    max_steps: int | None = None,
) -> Evaluation:
    """Run ``episodes`` episodes (seeds ``seed``, ``seed + 1``, ...) of ``source``'s policy.

    ``filter_name`` defaults to the filter the run was trained with ("none" for named
    policies); ``env_kwargs`` / ``filter_kwargs`` to the run's own.
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    config = source.config
    if filter_name is None:
        filter_name = source.trained_filter or "none"
    if env_kwargs is None:
        env_kwargs = dict(config.env_kwargs) if config is not None else {}
    if filter_kwargs is None:
        same = config is not None and config.filter == filter_name
        filter_kwargs = dict(config.filter_kwargs) if same else {}
    env = make_env(source.env_id, filter_name, env_kwargs, filter_kwargs)
    try:
        policy = source.bind(env, seed)
        run = _run_parallel if is_multiagent(source.env_id) else _run_single
        records: list[EpisodeRecord] = []
        kept = None
        for k in range(int(episodes)):
            episode_records, steps = run(
                env, policy, seed + k, deterministic, trace and k == 0, max_steps
            )
            records.extend(episode_records)
            if steps is not None:
                kept = steps
        agents = len(env.possible_agents) if hasattr(env, "possible_agents") else 1
    finally:
        env.close()
    return Evaluation(
        source.label, source.env_id, filter_name, records, int(episodes), seed, kept, agents
    )


def _run_single(env, policy, seed, deterministic, keep, max_steps):
    tally = EpisodeTally()
    base = env.unwrapped
    observation, _ = env.reset(seed=seed)
    recorder = _Recorder(base, base.control_period) if keep else None
    steps = 0
    while True:
        action = act(policy, observation, deterministic)
        observation, reward, terminated, truncated, info = env.step(action)
        tally.add(reward, info)
        steps += 1
        if recorder is not None:
            recorder.add(base)
        if terminated or truncated or (max_steps is not None and steps >= max_steps):
            break
    return [tally.finish()], recorder.trace() if recorder else None


def _run_parallel(env, policy, seed, deterministic, keep, max_steps):
    base = env.unwrapped
    observations, _ = env.reset(seed=seed)
    tallies = {a: EpisodeTally() for a in env.possible_agents}
    recorder = _Recorder(base, base.control_period) if keep else None
    steps = 0
    while env.agents:
        actions = act_all(policy, observations, deterministic)
        observations, rewards, _, _, infos = env.step(actions)
        for agent, reward in rewards.items():
            tallies[agent].add(reward, infos[agent])
        steps += 1
        if recorder is not None:
            recorder.add(base)
        if max_steps is not None and steps >= max_steps:
            break
    return [t.finish() for t in tallies.values()], recorder.trace() if recorder else None


class _Recorder:
    def __init__(self, base, period: float):
        self.period = float(period)
        self.groups = tuple(base.constraint_groups)
        self.h: list[np.ndarray] = [np.asarray(base.constraint_values(), dtype=float)]
        self.points: list[np.ndarray] = [trajectory_point(base)]
        self.goals: list[np.ndarray] = [goal_points(base)]

    def add(self, base) -> None:
        self.h.append(np.asarray(base.constraint_values(), dtype=float))
        self.points.append(trajectory_point(base))
        self.goals.append(goal_points(base))

    def trace(self) -> Trace:
        steps = len(self.h)
        return Trace(
            time=np.arange(steps) * self.period,
            h=np.array(self.h),
            groups=self.groups,
            points=np.array(self.points),
            goals=np.unique(np.concatenate(self.goals), axis=0),
        )
