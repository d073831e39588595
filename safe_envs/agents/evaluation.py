"""Evaluate a policy in a (filtered) env: return, success, violations, filter interventions.

:func:`evaluate` runs K seeded episodes and counts with the same :class:`EpisodeTally` as
training, so the violations it reports are exactly the sum of ``info["cost"]`` over the
steps. In a multi-agent env each agent's episode is one record (one shared policy acts for
all agents). With ``trace=True`` the first episode's constraint values and trajectory are
kept for plots (:mod:`safe_envs.agents.plots`). :func:`episode_steps` is the one loop that
steps an episode, for evaluation and for videos.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .envs import make_env
from .episodes import EpisodeRecord, EpisodeTally, aggregate
from .geometry import goal_points, trajectory_point
from .policies import Policy, PolicySource, act, act_all

#: evaluation episodes of a training seed s are seeded from EVALUATION_SEED + 1000 s, apart
#: from the seeds training resets with
EVALUATION_SEED = 10_000


def evaluation_seed(training_seed: int) -> int:
    """The first evaluation seed for a policy trained with ``training_seed``."""
    return EVALUATION_SEED + 1_000 * int(training_seed)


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
        """Aggregates over the records (agent-episodes in multi-agent envs: return and success
        rate per agent; ``episodes_with_violations`` counts episodes in which any agent
        violated)."""
        return {
            "policy": self.label,
            "env": self.env_id,
            "filter": self.filter,
            "episodes": self.episodes,
            "agents": self.agents,
            **aggregate(self.records),
            "episodes_with_violations": self._episodes_violating(),
            **self.extra,
        }

    def _episodes_violating(self) -> int:
        """Episodes with a violation by any agent (records come in blocks of ``agents``)."""
        costs = np.array([r.cost for r in self.records]).reshape(self.episodes, self.agents)
        return int((costs > 0).any(axis=1).sum())

    def as_dict(self) -> dict[str, Any]:
        return {
            "summary": self.summary(),
            "episodes": [r.as_dict() for r in self.records],
        }


def episode_steps(
    env: Any,
    policy: Policy,
    seed: int,
    deterministic: bool = True,
    max_steps: int | None = None,
    after_reset: Callable[[], None] | None = None,
) -> Iterator[tuple[dict[Any, float], dict[Any, dict[str, Any]]]]:
    """Reset ``env`` with ``seed`` (then call ``after_reset``) and step one episode of
    ``policy``; yields each step's rewards and infos, keyed by agent (a single-agent env has
    the one key None)."""
    multi = hasattr(env, "possible_agents")
    observation, _ = env.reset(seed=seed)
    if after_reset is not None:
        after_reset()
    steps = 0
    while True:
        if multi:
            observation, rewards, _, _, infos = env.step(
                act_all(policy, observation, deterministic)
            )
            done = not env.agents
        else:
            action = act(policy, observation, deterministic)
            observation, reward, terminated, truncated, info = env.step(action)
            rewards, infos, done = {None: reward}, {None: info}, terminated or truncated
        yield rewards, infos
        steps += 1
        if done or (max_steps is not None and steps >= max_steps):
            return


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

    Filter and options default to the run's own, updated by those given
    (:meth:`~safe_envs.agents.policies.PolicySource.deployment`). A stochastic policy
    (``deterministic=False``) samples from a generator seeded with ``seed``.
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    filter_name, env_kwargs, filter_kwargs = source.deployment(
        filter_name, env_kwargs, filter_kwargs
    )
    # A goal-conditioned policy observes goals; the env keeps its own reward (the return
    # column is the same reward for every policy).
    env = make_env(
        source.env_id,
        filter_name,
        env_kwargs,
        filter_kwargs,
        goal_observation=source.goal_observation,
    )
    try:
        with source.acting():
            return _evaluate(
                source, env, filter_name, episodes, seed, deterministic, trace, max_steps
            )
    finally:
        env.close()


def _evaluate(
    source: PolicySource,
    env: Any,
    filter_name: str,
    episodes: int,
    seed: int,
    deterministic: bool,
    trace: bool,
    max_steps: int | None,
) -> Evaluation:
    """The episodes of :func:`evaluate` in the built ``env``."""
    policy = source.bind(env, seed)
    base = env.unwrapped
    agents = list(getattr(env, "possible_agents", [None]))
    records: list[EpisodeRecord] = []
    kept = None
    for k in range(int(episodes)):
        tallies = {agent: EpisodeTally() for agent in agents}
        recorder = _Recorder(base) if trace and k == 0 else None
        record = (lambda r=recorder: r.add(base)) if recorder is not None else None
        steps = episode_steps(env, policy, seed + k, deterministic, max_steps, record)
        for rewards, infos in steps:
            for agent, reward in rewards.items():
                tallies[agent].add(reward, infos[agent])
            if recorder is not None:
                recorder.add(base)
        records.extend(t.finish() for t in tallies.values())
        if recorder is not None:
            kept = recorder.trace()
    return Evaluation(
        source.label, source.env_id, filter_name, records, int(episodes), seed, kept, len(agents)
    )


class _Recorder:
    def __init__(self, base: Any) -> None:
        self.period = float(base.control_period)
        self.groups = tuple(base.constraint_groups)
        self.h: list[np.ndarray] = []
        self.points: list[np.ndarray] = []
        self.goals: list[np.ndarray] = []

    def add(self, base: Any) -> None:
        self.h.append(np.asarray(base.constraint_values(), dtype=float))
        self.points.append(trajectory_point(base))
        self.goals.append(goal_points(base))

    def trace(self) -> Trace:
        return Trace(
            time=np.arange(len(self.h)) * self.period,
            h=np.array(self.h),
            groups=self.groups,
            points=np.array(self.points),
            goals=np.unique(np.concatenate(self.goals), axis=0),
        )
