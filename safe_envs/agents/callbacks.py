"""The SB3 callback that records every training episode's safety metrics as it ends."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, TextIO, cast

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from .episodes import FIELDS, EpisodeRecord, EpisodeTally

EPISODE_COLUMNS = ("episode", "timesteps", *FIELDS)


class SafetyMetricsCallback(BaseCallback):
    """Write one row per finished training episode to ``path`` (a new CSV, flushed per row,
    so an interrupted run keeps every episode it finished; ``path=None``: no file, the
    episodes are kept in :attr:`records`) and log to TensorBoard:
    ``safety/cumulative_cost`` and ``safety/episodes_violating`` (exact running totals), and
    ``safety/episode_cost``, ``safety/episode_worst_margin``, ``safety/episode_interventions``
    (means over the episodes that ended since the last log write; every episode is in the
    CSV).

    In a multi-agent run (one vectorized slot per agent) every agent's episode is a row.
    Returns are the env's own rewards (``info["env_reward"]`` where
    :class:`~safe_envs.wrappers.GoalObservation` replaced the reward by the goal reward).

    rl-baselines3-zoo builds callbacks from its config file with fixed keyword arguments, so a
    fixed ``path`` there would be shared by every run; its configs leave ``path`` out and
    read the episodes' cost from its Monitor file instead (docs/rl-zoo.md).
    """

    def __init__(self, path: str | Path | None = None) -> None:
        super().__init__()
        self.path = None if path is None else Path(path)
        self.records: list[EpisodeRecord] = []
        self.cumulative_cost = 0
        self.episodes_violating = 0
        self._tallies: list[EpisodeTally] = []
        self._handle: TextIO | None = None
        self._writer: Any = None  # a csv writer (typeshed names its type privately)

    def _on_training_start(self) -> None:
        self._tallies = [EpisodeTally() for _ in range(self.training_env.num_envs)]
        if self.path is None:
            return
        handle = self._handle = self.path.open("w", newline="")
        self._writer = csv.writer(handle)
        self._writer.writerow(EPISODE_COLUMNS)
        handle.flush()

    def _on_step(self) -> bool:
        env = self.training_env
        # The env's own rewards: not VecNormalize's scaled ones, nor the goal reward that
        # GoalObservation(reward="goal") hands the learner (it keeps the env's in the info).
        raw = env.get_original_reward() if isinstance(env, VecNormalize) else self.locals["rewards"]
        rewards = np.asarray(raw).reshape(-1)
        dones = np.asarray(self.locals["dones"]).reshape(-1)
        for i, info in enumerate(self.locals["infos"]):
            tally = self._tallies[i]
            tally.add(info.get("env_reward", rewards[i]), info)
            if dones[i]:
                self._write(tally.finish())
        return True

    def _write(self, record: EpisodeRecord) -> None:
        self.records.append(record)
        self.cumulative_cost += record.cost
        if self._writer is not None:
            row = record.as_dict()
            self._writer.writerow(
                [len(self.records), self.num_timesteps, *(row[field] for field in FIELDS)]
            )
            cast(TextIO, self._handle).flush()  # (opened with the writer)
        self.episodes_violating += record.cost > 0
        self.logger.record("safety/cumulative_cost", self.cumulative_cost)
        self.logger.record("safety/episodes_violating", self.episodes_violating)
        self.logger.record_mean("safety/episode_cost", record.cost)
        self.logger.record_mean("safety/episode_worst_margin", record.worst_margin)
        self.logger.record_mean("safety/episode_interventions", record.interventions)

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
