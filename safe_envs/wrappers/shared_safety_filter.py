"""The PettingZoo wrapper that puts shared corrective control between agents and their env."""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from ..control._validation import (
    boolean,
    nearly_active_threshold,
    nonnegative,
    positive_bound,
)
from ..control.culling import BarrierCulling
from ..control.invariance import invariance_function
from ..control.shared.agent_rows import AgentRows
from ..control.shared.communities import priority_communities
from ..control.shared.control import SHARING, SharedCorrectiveControl, SharedReport
from ..control.shared.priorities import PriorityWeights, nearly_active_count, priority_shares
from . import contract
from .nominal import check_nominal
from .stack import check_stack

METHODS = ("invariance", "cbf")
#: parameters passed to :class:`~safe_envs.control.shared.control.SharedCorrectiveControl` unchanged
PASSED_ON = (
    "gamma",
    "mu",
    "zeta_a",
    "zeta_b",
    "input_limit",
    "solver",
    "analytic",
    "tolerance",
)
#: bound on each agent's nominal action, max_i |a_i| (action units), for envs without one
MAX_ACTION = 1000.0


class SharedSafetyFilter(BaseParallelWrapper):
    """Filter the joint action of all agents through shared corrective control (ch. 5).

    Each step: the agents' actions become physical nominal inputs
    (``action_to_input``), the env linearizes its environmental and inter-agent constraints
    (``safety_rows``, culled to the pairs whose condition can bind), the priorities and priority
    communities are set (below), :class:`~safe_envs.control.shared.control.SharedCorrectiveControl`
    returns the safe inputs, and the env is stepped with the actions that apply them.

    Args:
        env: a safe_envs multi-agent ParallelEnv (``swarm_v0``, ``dual_arm_v0``), possibly
            wrapped in wrappers that hand each joint action on unchanged, once (PettingZoo's
            conversions and order enforcing, observation and reward wrappers). PettingZoo /
            SuperSuit wrappers that change or repeat actions (``clip_actions_v0``,
            ``scale_actions_v0``, ``sticky_actions_v0``, ``frame_skip_v0``,
            ``ClipOutOfBoundsWrapper``, ...) belong outside the filter and are refused here
            (ValueError naming them); a user's own that changes the actions in ``step`` is
            refused at its first step, before anything is simulated
            (:class:`~safe_envs.wrappers.stack.UnapprovedActionError`).
        method: ``"invariance"`` (sampled-time invariance control, sec. 3.2.2, by default)
            or ``"cbf"`` (sec. 3.3).
        sharing: ``"distributed"`` (Theorem 5.1, with priorities), ``"centralized"``
            (sec. 5.1.1) or ``"independent"`` (every agent enforces every constraint alone).
        sampled: sampled time with T_A = the env's control period: the sampled-time
            invariance control of sec. 3.2.2, and CBF rows that also hold (3.74) at the end of
            each interval (:mod:`~safe_envs.control.sampled_barrier`); False for the
            continuous-time laws evaluated at the sampling instants.
        communities: how priorities map to priority communities (Def. 5.2): None -- every
            distinct priority value is its own community (the lowest evades alone);
            ``"shared"`` -- one community, the effort is split by the weights (5.6); the
            boundaries s_0 < s_1 < ... of Def. 5.2; or ``"default"``: the env's
            ``default_communities`` (the communities of its thesis experiments: ``"shared"``
            for ``dual_arm_v0``, sec. 5.3.3's 1/3 : 2/3 split of c = (2, 1)), None where it
            has none (``swarm_v0``: sec. 5.3.1-5.3.2 put each agent in its own community).
        priority_weights: the weights omega of the priority shares (5.9) as a
            :class:`~safe_envs.control.shared.priorities.PriorityWeights` or mapping criterion ->
            weight. The criteria are the env's task priorities (``"task"``), the number of
            nearly active constraints (Def. 5.7) of each agent, and whatever the env's
            ``priority_criteria()`` gives (external force, joint limits, manipulability).
            None: the task priorities alone.
        trap_handling: Algorithm 2 when an agent is trapped (distributed only; traps are
            detected by Farkas' lemma, Theorem 5.2, and reported either way).
        hold_communities: keep re-assigned communities while the emergency community stays
            nearly active (see :class:`~safe_envs.control.shared.control.SharedCorrectiveControl`).
        joint_fallback: solve an emergency community jointly when Algorithm 2 ends with an
            agent still trapped (``info[agent]["safety"]["joint"]``; beyond the thesis).
        threshold: the margin |Phi_th| >= 0 of the nearly active constraints (Def. 5.7: nearly
            active when Phi >= -threshold), Table 5.2: 0.05 m. Def. 5.7 calls Phi_th negative
            and Table 5.3 lists -0.025 m, which is threshold=0.025; a negative value is
            refused (ValueError) rather than read with either sign.
        cull: build inter-agent rows only for the pairs whose condition can bind this step,
            by the method's rule (see ``_culled_rows``); the safe inputs are the same.
        record_time: also put the wall-clock filter time into the infos (off by default, so
            that infos repeat exactly for the same seed and actions); the time of the last
            step is always in :attr:`last_solve_time`.
        max_action: the largest nominal action component |a_i| of any agent the filter
            takes (action units; None: the env's ``max_nominal_action``, 1000 times the
            policy's range [-1, 1]: swarm_v0's PD law toward the goals asks for 100 with
            1,000 random discs);
            a larger one raises a ValueError naming the agent, before anything is filtered
            or stepped. With random saturated nominal actions +-a (2 seeds x 200 steps per
            env and method) none violated at a = 10^4; at 10^20 dual_arm_v0 under
            invariance control did in 474 agent-steps. ``float("inf")`` turns the bound off.
        **params: ``gamma``, ``mu``, ``zeta_a``, ``zeta_b`` (a number or a mapping from
            constraint group to number; the env's ``filter_defaults`` otherwise),
            ``input_limit`` (bound on each input component, see
            :class:`~safe_envs.control.shared.control.SharedCorrectiveControl`), ``solver``,
            ``analytic``, ``tolerance``.

    ``infos[agent]["safety"]``: ``intervened``, ``correction_norm``, ``conditions``,
    ``feasible``, ``fallback``, ``solver_status`` (the QP backend's answer for the agent's
    projection, ``"not called"`` when none ran; a failed backend gives the fallback input and
    says so here), ``priority``, ``community``, ``weight_share`` (mean weight
    w_ij of its shared conditions), ``trapped`` (before re-assignment), ``reassigned``,
    ``nominal_input``, ``applied_input``, ``solve_time`` (the whole filter call [s], None unless
    ``record_time=True``) and
    ``method`` / ``sharing``. ``last_report`` keeps the full
    :class:`~safe_envs.control.shared.control.SharedReport`. The infos of ``reset`` have
    ``"safety"`` too, with the same keys and value types and values that mean "no step yet":
    ``nominal_input`` and ``applied_input`` zeros (never NaN), ``intervened``, ``trapped``,
    ``reassigned`` and ``joint`` False, ``correction_norm`` 0.0, ``conditions`` 0,
    ``feasible`` True, ``fallback`` and ``weight_share`` None (no shared condition yet),
    ``solver_status`` ``"not called"``, ``solve_time`` 0.0 with ``record_time=True`` (None
    otherwise), and the ``priority`` and ``community`` the filter gives the agent at the
    reset state. So an agent's infos have the same keys at reset and at every step.
    """

    def __init__(
        self,
        env: ParallelEnv,
        method: str = "invariance",
        sharing: str = "distributed",
        sampled: bool = True,
        communities: str | Sequence[float] | None = "default",
        priority_weights: PriorityWeights | Mapping[str, float] | None = None,
        trap_handling: bool = True,
        hold_communities: bool = True,
        joint_fallback: bool = True,
        threshold: float = 0.05,
        cull: bool = True,
        record_time: bool = False,
        max_action: float | None = None,
        **params: Any,
    ) -> None:
        super().__init__(env)
        if max_action is None:
            max_action = getattr(env.unwrapped, "max_nominal_action", MAX_ACTION)
        self.max_action = positive_bound(max_action, "max_action")
        base = env.unwrapped
        contract.require(base, contract.SharedFilterableEnv, "SharedSafetyFilter")
        # Wrappers that change or repeat actions go outside the filter (stack.py).
        self._stack = check_stack(env, "SharedSafetyFilter")
        self._approves = hasattr(base, "approve_action")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if sharing not in SHARING:
            raise ValueError(f"sharing must be one of {SHARING}, got {sharing!r}")
        unknown = set(params) - set(PASSED_ON)
        if unknown:
            raise TypeError(
                f"SharedSafetyFilter got unknown parameters {sorted(unknown)}; it takes "
                f"{sorted(PASSED_ON)} besides its named arguments"
            )
        if isinstance(communities, str) and communities == "default":
            communities = getattr(base, "default_communities", None)
        if isinstance(communities, str) and communities != "shared":
            raise ValueError(
                "communities must be None, 'shared', 'default' or community boundaries, got "
                f"{communities!r}"
            )
        self.boundaries = (0.0, np.inf) if communities == "shared" else communities
        if self.boundaries is not None:
            priority_communities(np.ones(1), self.boundaries)  # checks the boundaries now
        self.priority_weights = _priority_weights(priority_weights, base)
        settings = dict(base.filter_defaults(method)) if hasattr(base, "filter_defaults") else {}
        if not sampled:
            settings.pop("sampling_time", None)
        elif "sampling_time" not in settings:
            settings["sampling_time"] = base.control_period
        settings.update(params)
        self.method, self.sharing = method, sharing
        self.threshold = nearly_active_threshold(threshold)
        sampled = boolean(sampled, "sampled")
        hold_communities = boolean(hold_communities, "hold_communities")
        # Envs whose safety_rows take the filter's braking rate cull far pairs (swarm_v0).
        culls = "deceleration" in inspect.signature(base.safety_rows).parameters
        self.cull = boolean(cull, "cull") and culls
        self.record_time = boolean(record_time, "record_time")
        self.control = SharedCorrectiveControl(
            len(base.possible_agents),
            base.input_dim,
            method=method,
            sharing=sharing,
            trap_handling=trap_handling,
            hold_communities=hold_communities,
            joint_fallback=joint_fallback,
            threshold=threshold,
            **settings,
        )
        self.settings = settings
        self.last_report: SharedReport | None = None
        #: wall-clock time [s] of the last step's rows and filter call (None before one)
        self.last_solve_time: float | None = None

    def _priorities(self, base: contract.SharedFilterableEnv, rows: AgentRows | None) -> np.ndarray:
        task = np.asarray(getattr(base, "priorities", np.ones(self.control.n)), dtype=float)
        if self.priority_weights is None:
            return task
        criteria = {"task": task}
        weights = self.priority_weights
        if weights.get("nearly_active", 0.0) > 0:
            rows = cast(AgentRows, rows)  # (the callers build rows where this counts)
            gamma = self.control.per_row("gamma", rows.groups)
            phi = invariance_function(rows.derivatives, rows.relative_degree, gamma)
            criteria["nearly_active"] = nearly_active_count(phi, rows.involved(), self.threshold)
        if hasattr(base, "priority_criteria"):
            criteria.update(base.priority_criteria())
        # Criteria the weights leave out do not count; a weight without its criterion raises.
        return priority_shares({k: v for k, v in criteria.items() if k in weights}, weights)

    def _culled_rows(
        self, base: contract.SharedFilterableEnv, u_nominal: np.ndarray
    ) -> tuple[AgentRows, np.ndarray | None]:
        """The env's rows culled to the pairs whose condition can bind this step, for the
        method in use, and the priorities where the culling needed them first (else None).

        Invariance control: the pairs within the invariance function's braking reach at
        |gamma| (the smallest, where gamma is per group), at the input limit. CBF: those,
        and every pair whose condition (3.74) some admissible input breaks
        (:class:`~safe_envs.control.culling.BarrierCulling`): the smallest share of a
        condition an agent can carry comes from the priorities (weights (5.6)), so they are
        set first; where they count nearly active constraints, from rows culled for
        invariance control, which keep every nearly active pair (Def. 5.7).
        """
        gamma = self.control.parameters["gamma"]
        decel = -max(gamma.values()) if isinstance(gamma, dict) else -gamma
        limit = self.control.input_limit  # |u_j,k| <= limit: ||u_j|| <= limit sqrt(m)
        acceleration = None if limit is None else limit * math.sqrt(base.input_dim)
        culling = {"deceleration": decel, "threshold": self.threshold, "acceleration": acceleration}
        if self.method != "cbf" or acceleration is None:
            return base.safety_rows(**culling), None
        if "barrier" not in inspect.signature(base.safety_rows).parameters:
            return base.safety_rows(), None  # no CBF culling rule: every pair
        priorities = None
        if self.sharing == "distributed":
            needs_rows = (self.priority_weights or {}).get("nearly_active", 0.0) > 0
            rows = base.safety_rows(**culling) if needs_rows else None
            priorities = self._priorities(base, rows)
            share = float(priorities.min() / (priorities.min() + priorities.max()))
        else:  # centralized: the joint condition; independent: each agent carries it alone
            share = 0.5 if self.sharing == "centralized" else 1.0
        known = acceleration
        if self.sharing == "independent":  # the others' nominal inputs, not clipped
            norms = np.sqrt(np.einsum("ij,ij->i", u_nominal, u_nominal))
            known = max(acceleration, float(norms.max(initial=0.0)))
        params = self.control.parameters
        barrier = BarrierCulling(
            mu=params["mu"],
            zeta_a=params["zeta_a"],
            zeta_b=params["zeta_b"],
            share=share,
            known_input=known,
            sampling_time=self.control.sampling_time,
        )
        return base.safety_rows(**culling, barrier=barrier), priorities

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        self.control.reset()
        self.last_report = None
        self.last_solve_time = None
        observations, infos = self.env.reset(seed=seed, options=options)
        base = self.env.unwrapped
        for j, summary in enumerate(self._reset_summaries(base)):
            name = base.possible_agents[j]
            if name in infos:
                nothing = np.zeros(base.input_dim)
                infos[name]["safety"] = self._safety_info(summary, nothing, nothing.copy(), 0.0)
        return observations, infos

    def _reset_summaries(self, base: contract.SharedFilterableEnv) -> list[dict[str, Any]]:
        """Each agent's part of ``infos[agent]["safety"]`` at reset: the keys and value types
        of :meth:`~safe_envs.control.shared.control.SharedReport.agent`, with values that mean "no
        step yet" -- and the priority and community the filter gives the agent at the reset
        state (class docstring)."""
        rows = priorities = None
        if (self.priority_weights or {}).get("nearly_active", 0.0) > 0:
            # Def. 5.7 counts the nearly active constraints: the rows a step would build.
            if self.cull:
                idle = np.zeros((len(base.possible_agents), base.input_dim))
                rows, priorities = self._culled_rows(base, idle)
            else:
                rows = base.safety_rows()
        if priorities is None:
            priorities = self._priorities(base, rows)
        communities = priority_communities(priorities, self.boundaries)
        return [
            {
                "intervened": False,
                "correction_norm": 0.0,
                "conditions": 0,
                "feasible": True,
                "fallback": None,
                "solver_status": "not called",
                "priority": float(priorities[j]),
                "community": int(communities[j]),
                "weight_share": None,
                "trapped": False,
                "reassigned": False,
                "joint": False,
            }
            for j in range(len(base.possible_agents))
        ]

    def _safety_info(
        self,
        summary: dict[str, Any],
        u_nominal: np.ndarray,
        u_safe: np.ndarray,
        solve_time: float | None,
    ) -> dict[str, Any]:
        """``infos[agent]["safety"]``: the agent's part of the filter call's report and what
        the wrapper adds."""
        safety = dict(summary)
        safety.update(
            nominal_input=u_nominal,
            applied_input=u_safe,
            solve_time=solve_time if self.record_time else None,
            method=self.method,
            sharing=self.sharing,
        )
        return safety

    def step(
        self, actions: dict[str, np.ndarray]
    ) -> tuple[
        dict[str, Any],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        base = self.env.unwrapped
        if getattr(base, "check_open", None) is not None:
            base.check_open()  # a closed env says so (its model queries would fail first)
        if not base.agents:
            # The episode has ended (or the physics diverged): nothing to filter; the env
            # says so and asks for reset().
            return self.env.step(actions)
        u_nominal = self._nominal_inputs(base, actions)
        start = time.perf_counter()
        priorities = None
        if self.cull:
            rows, priorities = self._culled_rows(base, u_nominal)
        else:
            rows = base.safety_rows()
        if priorities is None:
            priorities = self._priorities(base, rows)
        communities = priority_communities(priorities, self.boundaries)
        u_safe, report = self.control.filter(u_nominal, rows, priorities, communities)
        self.last_solve_time = time.perf_counter() - start
        self.last_report = report
        safe_actions = base.input_to_action(u_safe)
        if self._approves:
            # The env admits these, once, and learns the policies' own (their penalties').
            base.approve_action(safe_actions, self._stack, proposed=base.input_to_action(u_nominal))
        observations, rewards, terminations, truncations, infos = self.env.step(safe_actions)
        for j, name in enumerate(base.possible_agents):
            if name not in infos:
                continue
            infos[name]["safety"] = self._safety_info(
                report.agent(j), u_nominal[j], u_safe[j], self.last_solve_time
            )
        return observations, rewards, terminations, truncations, infos

    def _nominal_inputs(
        self, base: contract.SharedFilterableEnv, actions: dict[str, np.ndarray]
    ) -> np.ndarray:
        """u_nominal of the joint action (the env's checks), or a ValueError naming the
        agent whose action exceeds ``max_action`` or whose input overflows."""
        u_nominal = base.action_to_input(actions)  # checks keys, types, shapes, NaN
        for j, name in enumerate(base.possible_agents):
            action = np.asarray(actions[name], dtype=float)
            check_nominal(action, u_nominal[j], self.max_action, "SharedSafetyFilter", name)
        return u_nominal


def _priority_weights(
    value: PriorityWeights | Mapping[str, float] | None, base: contract.SharedFilterableEnv
) -> dict[str, float] | None:
    """The weights omega of (5.9) by criterion, checked against the criteria the env has."""
    if value is None:
        return None
    if isinstance(value, PriorityWeights):
        weights = value.as_dict()
    elif isinstance(value, Mapping):
        weights = {k: nonnegative(v, f"priority_weights[{k!r}]") for k, v in value.items()}
    else:
        raise TypeError(f"priority_weights must be PriorityWeights or a mapping, got {value!r}")
    own = base.priority_criteria() if hasattr(base, "priority_criteria") else {}
    available = {"task", "nearly_active", *own}
    known = available | set(PriorityWeights().as_dict())
    unknown = sorted((k for k in weights if k not in known), key=str)
    if unknown:
        raise ValueError(
            f"priority_weights names {unknown}, which are no priority criteria; the weights "
            f"omega of (5.9) are per criterion, one of {sorted(known)} (per-agent task "
            "priorities are the env's priorities=...)"
        )
    absent = sorted(k for k, w in weights.items() if w and k not in available)
    if absent:
        raise ValueError(
            f"priority_weights gives the criteria {absent} non-zero weights, but "
            f"{type(base).__name__} has no such criterion (it has {sorted(available)})"
        )
    return {str(k): float(v) for k, v in weights.items()}
