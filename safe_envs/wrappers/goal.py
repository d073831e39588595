"""Goal-conditioned observations (``observation``, ``achieved_goal``, ``desired_goal``), the
form hindsight experience replay needs (SB3's ``HerReplayBuffer``, gymnasium-robotics'
``GoalEnv``).

An env with a reaching task offers the goal interface on its class:

* ``achieved_goal() -> ndarray``: what the task measures (e.g. the flange position [m]);
* ``desired_goal() -> ndarray``: the admissible target success is judged against;
* ``goal_reward(achieved_goal, desired_goal, info)``: the goal part of the reward,
  vectorized over leading batch dimensions (HER calls it, as this wrapper's
  ``compute_reward``, on a batch of relabeled goals). The env does not call it
  ``compute_reward`` itself: SB3's ``check_env`` would take the env, whose observation is a
  flat ``Box``, for a Dict-observation GoalEnv;
* ``goal_tolerance: float``: the success radius;
* optionally ``goal_space``: a ``Box`` for the goals, where ``achieved_goal()`` cannot be
  asked before the first reset (otherwise its shape is read at construction).

:class:`GoalObservation` changes only what the policy observes (and, with
``reward="goal"``, the reward); the action reaches the env unchanged. A safety filter
therefore wraps the env and ``GoalObservation`` goes outside it, ``GoalObservation(
SafetyFilter(env))``: the filter keeps seeing the env it protects, and the wrappers between a
filter and its env stay the ones that hand actions on (:mod:`safe_envs.wrappers.stack`).
"""

from __future__ import annotations

import math
from typing import Any, Literal, Protocol, SupportsFloat, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: the methods and attribute an env offers for goal-conditioned observations
GOAL_INTERFACE = ("achieved_goal", "desired_goal", "goal_reward", "goal_tolerance")
REWARDS = ("env", "goal")


class GoalEnv(Protocol):
    """The goal interface of the module docstring (for type checkers: :class:`GoalObservation`
    checks that the members are there)."""

    goal_tolerance: float

    def achieved_goal(self) -> np.ndarray:
        """What the task measures."""

    def desired_goal(self) -> np.ndarray:
        """The admissible target."""

    def goal_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any
    ) -> np.ndarray | float:
        """The goal part of the reward, vectorized over leading batch dimensions."""


def has_goal_interface(env: gym.Env) -> bool:
    """Whether ``env.unwrapped`` offers every member of :data:`GOAL_INTERFACE`."""
    base = env.unwrapped
    return all(hasattr(base, name) for name in GOAL_INTERFACE)


class GoalObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Dict observations ``{"observation", "achieved_goal", "desired_goal"}`` from an env
    with the goal interface (module docstring); ``compute_reward`` is this wrapper's method
    too, so a vector env reaches it (``env_method("compute_reward", ...)``, as SB3's HER
    calls it).

    Args:
        env: an env whose ``unwrapped`` has the goal interface, bare or behind a
            :class:`~safe_envs.wrappers.SafetyFilter` (put this wrapper outside the filter).
        reward: ``"env"`` (default): the env's own reward, unchanged; ``"goal"``: the reward
            is ``compute_reward(achieved_goal, desired_goal, info)`` after each step, the
            reward HER gives its relabeled transitions, so that real and relabeled ones are
            rewarded alike; the env's own reward is kept in ``info["env_reward"]``.

    The goals are float32, unbounded ``Box`` spaces; ``observation`` is the env's own.
    """

    def __init__(self, env: gym.Env, reward: Literal["env", "goal"] = "env") -> None:
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        gym.utils.RecordConstructorArgs.__init__(self, reward=reward)
        gym.ObservationWrapper.__init__(self, env)
        base = cast(GoalEnv, env.unwrapped)
        missing = [name for name in GOAL_INTERFACE if not hasattr(base, name)]
        if missing:
            raise ValueError(
                f"GoalObservation: {type(base).__name__} has no {', '.join(missing)} (the goal "
                f"interface: {', '.join(GOAL_INTERFACE)}); its task is not goal-conditioned"
            )
        tolerance = base.goal_tolerance
        if (
            isinstance(tolerance, bool)
            or not isinstance(tolerance, int | float | np.floating | np.integer)
            or not math.isfinite(float(tolerance))
            or tolerance <= 0
        ):
            raise ValueError(
                f"GoalObservation: {type(base).__name__}.goal_tolerance must be a positive "
                f"finite number, got {tolerance!r}"
            )
        if not isinstance(env.observation_space, spaces.Box):
            raise ValueError(
                "GoalObservation: the env's observation space must be a Box, got "
                f"{env.observation_space}"
            )
        self.reward_kind = reward
        goal = self._goal_space(base)
        self.observation_space = spaces.Dict(
            {
                "observation": env.observation_space,
                "achieved_goal": goal,
                "desired_goal": goal,
            }
        )

    @staticmethod
    def _goal_space(base: GoalEnv) -> spaces.Box:
        given = getattr(base, "goal_space", None)
        if given is not None:
            if not isinstance(given, spaces.Box) or len(given.shape) != 1:
                raise ValueError(
                    f"GoalObservation: {type(base).__name__}.goal_space must be a 1-D Box, "
                    f"got {given!r}"
                )
            shape = given.shape
        else:
            try:
                achieved = np.asarray(base.achieved_goal(), dtype=float)
                desired = np.asarray(base.desired_goal(), dtype=float)
            except Exception as error:  # which one does not matter here
                raise ValueError(
                    f"GoalObservation: {type(base).__name__}.achieved_goal() / desired_goal() "
                    f"cannot be read before the first reset ({type(error).__name__}: "
                    f"{error}); give the env a goal_space (a Box)"
                ) from None
            if achieved.ndim != 1 or achieved.shape != desired.shape:
                raise ValueError(
                    f"GoalObservation: achieved_goal() and desired_goal() must be 1-D arrays of "
                    f"one shape, got {achieved.shape} and {desired.shape}"
                )
            shape = achieved.shape
        return spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)

    def observation(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        base = cast(GoalEnv, self.env.unwrapped)
        space = cast(spaces.Dict, self.observation_space)
        return {
            "observation": observation,
            "achieved_goal": self._goal(base.achieved_goal(), "achieved_goal", space),
            "desired_goal": self._goal(base.desired_goal(), "desired_goal", space),
        }

    @staticmethod
    def _goal(value: Any, key: str, space: spaces.Dict) -> np.ndarray:
        goal = np.asarray(value, dtype=np.float32)
        if goal.shape != space[key].shape:
            raise ValueError(
                f"GoalObservation: {key} has shape {goal.shape}, not {space[key].shape}"
            )
        return goal

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        goal_observation = self.observation(observation)
        if self.reward_kind == "goal":
            info["env_reward"] = reward
            reward = float(
                np.asarray(
                    self.compute_reward(
                        goal_observation["achieved_goal"], goal_observation["desired_goal"], info
                    )
                ).reshape(())
            )
        return goal_observation, reward, terminated, truncated, info

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any
    ) -> np.ndarray | float:
        """The env's ``goal_reward`` (the goal part of its reward, vectorized), under the
        name SB3's HER and gymnasium-robotics' ``GoalEnv`` call."""
        return cast(GoalEnv, self.env.unwrapped).goal_reward(achieved_goal, desired_goal, info)

    @property
    def goal_tolerance(self) -> float:
        return float(cast(GoalEnv, self.env.unwrapped).goal_tolerance)
