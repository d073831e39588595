"""The env-filter contract: what a safety filter may ask of the env it wraps.

:class:`~safe_envs.wrappers.SafetyFilter` (Gymnasium) needs an env that is a
:class:`FilterableEnv`, :class:`~safe_envs.wrappers.SharedSafetyFilter` (PettingZoo) one that is
a :class:`SharedFilterableEnv`. The package's envs implement them through their bases
(:class:`~safe_envs.envs.base.SafeEnv`, :class:`~safe_envs.multiagent.base.SafeParallelEnv`);
another env that implements them can be filtered too. The filters check the required members
when they are built (TypeError naming the first missing one, :func:`require`) and ask for the
optional ones only where the env has them:

* ``check_open()``: raises once the env is closed (the filter calls it before its rows);
* ``diverged``: True after a step that ended the episode with ``physics_diverged`` (the
  filter then passes the action on, and the env asks for ``reset()``);
* ``approve_action(action, stack, proposed=...)``: the env accepts the filtered action once,
  with the policy's own (:class:`~safe_envs.envs.base.ApprovedActions`);
* ``check_action(action)``, ``filter_defaults(method)``, ``max_nominal_action``,
  ``uncertainty``, ``safety_rows_ahead(chi, dt)`` (augmented invariance control);
  multi-agent: ``priorities``, ``priority_criteria()``, ``default_communities``, and the
  culling keywords of ``safety_rows`` (``deceleration``, ``threshold``, ``acceleration``,
  ``barrier``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ..control.rows import ConstraintRows
from ..control.shared.agent_rows import AgentRows
from ..control.uncertainty import UncertaintyModel

if TYPE_CHECKING:
    from .stack import FilterStack


@runtime_checkable
class FilterableEnv(Protocol):
    """A Gymnasium env that :class:`~safe_envs.wrappers.SafetyFilter` can filter.

    Attributes:
        constraint_groups: the group of each constraint row (keys of per-group parameters).
        control_period: T_A [s], the period an action is held (the sampled-time filters'
            sampling time).
        input_scale: ``(m,)`` physical input per unit action (its length is m).
    """

    constraint_groups: tuple[str, ...]
    control_period: float
    input_scale: np.ndarray

    def safety_rows(self, *args: Any, **kwargs: Any) -> ConstraintRows:
        """The constraint rows (3.1) at the current state."""

    def constraint_values(self) -> np.ndarray:
        """h of every constraint row at the current state (<= 0 admissible)."""

    def action_to_input(self, action: np.ndarray) -> np.ndarray:
        """The physical input u of an action."""

    def input_to_action(self, u: np.ndarray) -> np.ndarray:
        """The action that applies the physical input u."""


@runtime_checkable
class SharedFilterableEnv(Protocol):
    """A PettingZoo ParallelEnv that :class:`~safe_envs.wrappers.SharedSafetyFilter` can
    filter: ``safety_rows`` gives :class:`~safe_envs.control.shared.agent_rows.AgentRows`, the
    inputs are ``(n, input_dim)`` in ``possible_agents`` order."""

    possible_agents: list[str]
    input_dim: int
    control_period: float

    def safety_rows(self, *args: Any, **kwargs: Any) -> AgentRows:
        """The rows of every constraint, environmental and inter-agent (5.2)."""

    def action_to_input(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """``(n, input_dim)`` physical inputs of the agents' actions."""

    def input_to_action(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """The agents' actions that apply the inputs ``(n, input_dim)``."""


class FilterableEnvHooks(FilterableEnv, Protocol):
    """:class:`FilterableEnv` with the optional members of the module docstring, for type
    checkers only (:func:`require` does not ask for them; :class:`~safe_envs.wrappers.
    SafetyFilter` reads each where the env has it)."""

    diverged: bool
    max_nominal_action: float
    uncertainty: Mapping[str, UncertaintyModel]

    def check_open(self) -> None:
        """RuntimeError once the env is closed."""

    def check_action(self, action: np.ndarray) -> np.ndarray:
        """The action as a float array of the action space's shape (the env's checks)."""

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """Filter parameters that suit the env for ``method``."""

    def input_offset(self) -> np.ndarray:
        """The part of u that is not the policy's (augmented control starts chi there)."""

    def safety_rows_ahead(self, u: np.ndarray, dt: float) -> ConstraintRows:
        """The rows after holding ``u`` for ``dt`` (augmented invariance control)."""

    def approve_action(
        self, action: np.ndarray, stack: FilterStack, proposed: np.ndarray | None = None
    ) -> None:
        """The filtered action the next ``step`` must apply, and the policy's own."""


#: the members each filter checks when it is built, in the order it names a missing one
REQUIRED: dict[type, tuple[str, ...]] = {
    FilterableEnv: (
        "safety_rows",
        "action_to_input",
        "input_to_action",
        "constraint_groups",
        "constraint_values",
        "control_period",
        "input_scale",
    ),
    SharedFilterableEnv: (
        "safety_rows",
        "action_to_input",
        "input_to_action",
        "input_dim",
        "control_period",
        "possible_agents",
    ),
}


def require(env: object, contract: type, wrapper: str) -> None:
    """TypeError naming the first member of ``contract`` that ``env`` lacks."""
    for member in REQUIRED[contract]:
        if not hasattr(env, member):
            kind = "a safe_envs env" if contract is FilterableEnv else "a safe_envs multi-agent env"
            raise TypeError(
                f"{wrapper} needs {kind} (one with {member!r}, see safe_envs.wrappers.contract."
                f"{contract.__name__}); got {type(env).__name__}"
            )
