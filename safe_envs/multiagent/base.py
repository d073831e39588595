"""What the multi-agent envs share: spaces as PettingZoo wants them, checked joint actions,
closing their PyBullet client, pickling (:class:`~safe_envs.envs.base.ReplayPickling`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..control.shared.agent_rows import AgentRows
from ..envs.base import ApprovedActions, ReplayPickling, check_reset_options, real_array

#: the reset option ``pettingzoo.test.parallel_api_test`` passes (``options={"options": 1}``)
#: to see that ``reset`` takes the argument: ignored, so that PettingZoo's own conformance
#: test passes; any other key raises
PETTINGZOO_PROBE = "options"


#: what a ParallelEnv's ``reset`` returns: observations and infos per agent
ParallelResetResult = tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]
#: what its ``step`` returns: observations, rewards, terminations, truncations, infos
ParallelStepResult = tuple[
    dict[str, np.ndarray],
    dict[str, float],
    dict[str, bool],
    dict[str, bool],
    dict[str, dict[str, Any]],
]


class SafeParallelEnv(ApprovedActions, ReplayPickling, ParallelEnv):
    """Base of ``swarm_v0`` and ``dual_arm_v0``: subclasses set ``_observation_space``,
    ``_action_space`` (one Box for every agent) and ``sim``.

    Pickling (and ``copy.deepcopy``) rebuild the env from its constructor arguments and
    replay the last ``reset`` and the joint actions since (see
    :class:`~safe_envs.envs.base.ReplayPickling`); subclasses' ``reset`` and ``step`` are
    recorded for that without doing anything themselves.
    """

    possible_agents: list[str]
    agents: list[str]

    _observation_space: spaces.Box
    _action_space: spaces.Box
    #: the largest nominal action component |a_i| of an agent that SharedSafetyFilter takes
    #: by default (its ``max_action``): swarm_v0's PD law toward the goals grows with the
    #: arena (at reset: ~13 for 20 random discs, 100 for 1,000, 141 for 2,000), and random
    #: saturated nominal actions of 10^4 violated nothing under either filter
    max_nominal_action: ClassVar[float] = 1000.0

    def observation_space(self, agent: str) -> spaces.Box:
        """The same space object for every agent and call (PettingZoo's convention)."""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    # ------------------------------------------------------ the hooks of the filter
    # What SharedSafetyFilter asks of a multi-agent env (safe_envs.wrappers.contract.
    # SharedFilterableEnv); each env implements them.
    #: inputs per agent (m of its (n, m) input array)
    input_dim: ClassVar[int]
    #: T_A [s], the period an action is held (the sampled-time filter's sampling time)
    control_period: float

    def safety_rows(self, *args: Any, **kwargs: Any) -> AgentRows:
        """The rows of every environmental and inter-agent constraint (5.2) at the state."""
        raise NotImplementedError

    def constraint_values(self) -> np.ndarray:
        """h of every constraint at the current state (<= 0 admissible)."""
        raise NotImplementedError

    def action_to_input(self, actions: Mapping[str, Any]) -> np.ndarray:
        """``(n, input_dim)`` physical inputs of the agents' actions."""
        raise NotImplementedError

    def input_to_action(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """The agents' actions that apply the inputs ``(n, input_dim)``."""
        raise NotImplementedError

    def stacked_actions(self, actions: Mapping[str, Any]) -> np.ndarray:
        """``(n, k)`` array of the agents' actions, in ``possible_agents`` order.

        ValueError naming the agent and the problem for a missing or unknown agent, a wrong
        shape, NaN or inf; TypeError naming the agent for an action that is not made of real
        numbers (strings, complex numbers, a dict). Not clipped: a filter may need more than
        the policy's range.
        """
        name = self.metadata["name"]
        if not isinstance(actions, Mapping):
            raise ValueError(f"{name}: actions must be a dict agent -> action, got {actions!r}")
        missing = set(self.possible_agents) - set(actions)
        if missing:
            raise ValueError(f"{name}: actions missing for {sorted(missing)}")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(
                f"{name}: actions for unknown agents {sorted(map(str, unknown))}; "
                f"agents: {self.possible_agents}"
            )
        shape = self._action_space.shape
        out = np.empty((len(self.possible_agents), *shape))
        for i, agent in enumerate(self.possible_agents):
            a = real_array(actions[agent], f"{name}: the action of {agent}")
            if a.shape != shape:
                raise ValueError(
                    f"{name}: action of {agent} must have shape {shape}, got {a.shape}"
                )
            if not np.isfinite(a).all():
                raise ValueError(f"{name}: action of {agent} contains NaN or inf: {a}")
            out[i] = a
        return out

    def _start_episode_costs(self, infos: dict[str, dict]) -> None:
        """``infos[agent]["episode_cost"]`` of ``reset``: no step yet, nothing counted (of
        the type of the agent's ``cost``, so that the sums keep it)."""
        self._episode_costs = {name: type(info["cost"])(0) for name, info in infos.items()}
        for name, info in infos.items():
            info["episode_cost"] = self._episode_costs[name]

    def _count_episode_costs(self, infos: dict[str, dict]) -> None:
        """Add each agent's ``cost`` of this step to its episode's and put the running sum
        into ``infos[agent]["episode_cost"]``: on the agent's last step, its episode's cost
        (what SB3's ``VecMonitor(info_keywords=("episode_cost",))`` logs per agent slot)."""
        for name, info in infos.items():
            self._episode_costs[name] = self._episode_costs[name] + info["cost"]
            info["episode_cost"] = self._episode_costs[name]

    @property
    def diverged(self) -> bool:
        """Whether the last step ended the episode with ``physics_diverged`` (the next
        ``step`` raises until ``reset``)."""
        return self._diverged

    def _begin_step(self) -> None:
        """The checks before a step: the env is open and has an episode running."""
        self.check_open()
        if not self.agents:
            name = self.metadata["name"]
            if self._diverged:
                raise RuntimeError(f"{name}: the state diverged in the last step; call reset()")
            raise RuntimeError(f"{name}: call reset() before step() (the episode has ended)")

    def _last_finite(self) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """The observations and infos of the last finite state, as a diverged step returns
        them (fresh copies, without ``physics_diverged`` set)."""
        raise NotImplementedError

    def _diverged_step(self) -> ParallelStepResult:
        """End the episode for every agent at the last finite state: its observations and
        infos (``physics_diverged`` set in each), zero rewards, terminated; the next
        ``step`` asks for ``reset()``. Never a NaN or inf observation."""
        self._diverged = True
        observations, infos = self._last_finite()
        for info in infos.values():
            info["physics_diverged"] = True
        self._count_episode_costs(infos)  # the last finite state's cost is this step's
        names = self.agents
        self.agents = []
        return (
            observations,
            dict.fromkeys(names, 0.0),
            dict.fromkeys(names, True),
            dict.fromkeys(names, False),
            infos,
        )

    def check_open(self) -> None:
        """RuntimeError naming the env once ``close()`` released its PyBullet client."""
        if self._is_closed():
            raise RuntimeError(
                f"{self.metadata['name']}: the env is closed (close() released its PyBullet "
                "client); make a new env"
            )

    def _checked_reset_options(self, options: Any) -> dict[str, Any]:
        """:func:`~safe_envs.envs.base.check_reset_options`: these envs take none (but
        ignore :data:`PETTINGZOO_PROBE`)."""
        if isinstance(options, Mapping) and PETTINGZOO_PROBE in options:
            options = {k: v for k, v in options.items() if k != PETTINGZOO_PROBE}
        return check_reset_options(self.metadata["name"], options, ())

    def close(self) -> None:
        """Release the PyBullet client (idempotent); ``reset`` / ``step`` / ``render``
        afterwards raise a RuntimeError naming the env."""
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()
