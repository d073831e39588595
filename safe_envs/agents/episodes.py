"""Per-episode safety and task metrics, from the infos every safe_envs env returns.

One :class:`EpisodeTally` follows one env (or, in a multi-agent env, one agent) and adds up
each step's ``info``: ``cost`` (constraints violated this step), ``constraint_margin`` (the
largest h, ``<= 0`` admissible), the filter's ``info["safety"]`` (``intervened``,
``correction_norm``, ``feasible``) and ``is_success`` at the episode's end. Training (the
metrics callback) and evaluation count with the same code, so their numbers agree.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

#: columns of an episode record, in file order
FIELDS = (
    "episode_return",
    "length",
    "cost",
    "violation_steps",
    "worst_margin",
    "interventions",
    "mean_correction",
    "infeasible",
    "success",
)


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode.

    Attributes:
        episode_return: sum of rewards.
        length: steps.
        cost: sum of ``info["cost"]`` (constraint-steps in violation).
        violation_steps: steps with ``info["cost"] > 0``.
        worst_margin: largest ``info["constraint_margin"]`` (max h; > 0 is outside the
            admissible set; NaN if the env gives no margin).
        interventions: steps on which the filter changed the input (0 without a filter).
        mean_correction: mean ||u_safe - u_nominal|| over the steps (0 without a filter).
        infeasible: steps on which the filter's conditions could not all hold (fallback).
        success: ``info["is_success"]`` of the last step (None if the env has none).
    """

    episode_return: float
    length: int
    cost: int
    violation_steps: int
    worst_margin: float
    interventions: int
    mean_correction: float
    infeasible: int
    success: bool | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class EpisodeTally:
    """Adds up the steps of one running episode."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self.episode_return = 0.0
        self.length = 0
        self.cost = 0
        self.violation_steps = 0
        self.worst_margin = -math.inf
        self.interventions = 0
        self.correction = 0.0
        self.infeasible = 0
        self.success: bool | None = None
        self._has_margin = False

    def add(self, reward: float, info: Mapping[str, Any]) -> None:
        self.episode_return += float(reward)
        self.length += 1
        cost = int(info.get("cost", 0))
        self.cost += cost
        self.violation_steps += cost > 0
        margin = info.get("constraint_margin")
        if margin is not None:
            self._has_margin = True
            self.worst_margin = max(self.worst_margin, float(margin))
        safety = info.get("safety")
        if safety:
            self.interventions += bool(safety.get("intervened", False))
            self.correction += float(safety.get("correction_norm", 0.0))
            self.infeasible += not safety.get("feasible", True)
        if "is_success" in info:
            self.success = bool(info["is_success"])

    def finish(self) -> EpisodeRecord:
        """The record of the episode so far; the tally starts over."""
        record = EpisodeRecord(
            episode_return=self.episode_return,
            length=self.length,
            cost=self.cost,
            violation_steps=self.violation_steps,
            worst_margin=self.worst_margin if self._has_margin else math.nan,
            interventions=self.interventions,
            mean_correction=self.correction / self.length if self.length else 0.0,
            infeasible=self.infeasible,
            success=self.success,
        )
        self.clear()
        return record


def aggregate(records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """Totals and means over records: what training's ``metrics.json`` and an evaluation's
    summary share."""
    steps = sum(r.length for r in records)
    successes = [r.success for r in records if r.success is not None]
    margins = [r.worst_margin for r in records if not math.isnan(r.worst_margin)]
    returns = [r.episode_return for r in records]
    mean = sum(returns) / len(returns) if returns else None
    return {
        "steps": int(steps),
        "return_mean": mean,
        "return_std": (
            math.sqrt(sum((x - mean) ** 2 for x in returns) / len(returns))
            if mean is not None  # (there are returns)
            else None
        ),
        "success_rate": sum(successes) / len(successes) if successes else None,
        "violations": int(sum(r.cost for r in records)),
        "violation_steps": int(sum(r.violation_steps for r in records)),
        "worst_margin": max(margins) if margins else None,
        "interventions": int(sum(r.interventions for r in records)),
        "intervention_rate": sum(r.interventions for r in records) / max(steps, 1),
        "mean_correction": sum(r.mean_correction * r.length for r in records) / max(steps, 1),
        "infeasible": int(sum(r.infeasible for r in records)),
    }
