"""The Gymnasium wrapper that puts a safety filter between a policy and a safe_envs env."""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping, Sequence
from typing import Any, SupportsFloat, cast

import gymnasium as gym
import numpy as np

from ..control import AugmentedInvarianceControl, CorrectiveControl
from ..control._validation import boolean, finite, positive_bound, probability
from ..control.augmented import augment_rows, augmented_pseudo_input_rates
from ..control.corrective import Method
from ..control.report import FilterReport
from ..control.rows import ConstraintRows
from ..control.satisfaction import (
    SatisfactionSpec,
    Scenario,
    satisfaction_type,
)
from ..envs.base import SafeEnv
from . import contract
from .batched import FilteredInput, FilterRequest
from .nominal import check_nominal
from .stack import check_stack

METHODS: tuple[Method, ...] = ("invariance", "cbf")
#: step of the forward difference that gives a' and b' for augmented invariance control [s]
RATE_STEP = 1e-6
#: relative step in chi of the difference d b~ / d chi that gives the augmented rows' rates
CHI_STEP = 1e-3
#: parameters that may be given per constraint group (a mapping group -> value)
ROW_PARAMETERS = ("gamma", "mu", "zeta_a", "zeta_b")
#: parameters passed to :class:`~safe_envs.control.CorrectiveControl` unchanged
PASSED_ON = ("weights", "input_lower", "input_upper", "solver", "analytic", "tolerance")
AUGMENTED_ONLY = ("k0",)
#: bound on the nominal action, max_i |a_i| (action units), for envs that do not give one
MAX_ACTION = 10.0


class SafetyFilter(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Filter every action through invariance control or CBF-based control.

    Each step: the policy's action is mapped to the env's physical nominal input u_nominal
    (force, torque, acceleration), the env linearizes its constraints at the current state
    (:meth:`~safe_envs.envs.base.SafeEnv.safety_rows`), :class:`~safe_envs.control.
    CorrectiveControl` returns u_safe, and the env is stepped with the action that applies
    u_safe. Action and observation spaces are unchanged; the applied action may lie outside
    the action space when the filter needs more than the policy's range (the envs do not clip).

    Args:
        env: a safe_envs env, possibly wrapped in wrappers that hand each action on unchanged,
            once (``gym.make``'s TimeLimit, OrderEnforcing, PassiveEnvChecker; Monitor,
            RecordEpisodeStatistics, observation and reward wrappers). A wrapper that changes
            or repeats actions (any ``gymnasium.ActionWrapper``: ClipAction, RescaleAction,
            ...; RepeatAction, MaxAndSkipObservation) belongs outside the filter and is
            refused here (ValueError naming it); one the check cannot know (a user's own that
            changes the action in ``step``) is refused at its first step, before anything is
            simulated (:class:`~safe_envs.wrappers.stack.UnapprovedActionError`), see
            :mod:`safe_envs.wrappers.stack`.
        method: ``"invariance"`` (sampled-time invariance control, sec. 3.2.2, by default),
            ``"cbf"`` (CBF-based control (3.72)/(3.74)), ``"augmented"`` (augmented invariance
            control, sec. 3.2.1: the applied input is continuous, its rate is filtered), or a
            mapping from constraint group to ``"invariance"`` / ``"cbf"`` to mix both per
            constraint (Remark 3.15).
        sampled: invariance rows use the sampled-time conditions of sec. 3.2.2 with
            T_A = the env's control period, and CBF rows also hold (3.74) at the end of each
            interval (:mod:`~safe_envs.control.sampled_barrier`) (True); or the
            continuous-time laws at the sampling instants (False, for comparison: invariance
            control chatters, and both may overshoot between samples).
        record_time: also put the wall-clock ``solve_time`` into ``info["safety"]`` (off by
            default: timings differ from run to run, and infos must repeat exactly for the
            same seed and actions -- Gymnasium's ``check_env`` compares the infos of two
            identical steps). The time of the last step is always in
            :attr:`last_solve_time`.
        gamma, mu, zeta_a, zeta_b: method parameters, each a scalar or a mapping from
            constraint group to value; omitted ones take the env's defaults
            (:meth:`~safe_envs.envs.base.SafeEnv.filter_defaults`). For ``"augmented"``,
            gamma applies to the augmented rows (relative degree r + 1) and ``k0`` is the gain
            of augmented nominal control (3.47).
        satisfaction: for envs whose constraint geometry is uncertain
            (:attr:`~safe_envs.envs.base.SafeEnv.uncertainty` non-empty, e.g.
            ``SafePointMass-v0`` with ``obstacle_uncertainty``): ``"robust"`` (Def. 4.1,
            Theorems 4.2/4.3; the default, needs a bounded model), ``"probabilistic"``
            (Def. 4.4, Theorems 4.5/4.6, with ``p``), ``"scenario"`` (Def. 4.6, Theorems
            4.8/4.9, with ``p`` and ``beta``: N_i scenarios per constraint, redrawn at every
            reset from the wrapper's generator, seeded by ``reset(seed=...)``),
            ``"nominal"`` (ignore the uncertainty: the filter trusts the nominal geometry),
            an instance of :class:`~safe_envs.control.satisfaction.Robust` /
            ``Probabilistic`` / ``Scenario``, or a mapping from uncertain group to any of
            these (groups it leaves out are robust; mixes share one QP, Theorem 4.10).
        p, beta: satisfaction probability and confidence for the names above (0.9, 0.1:
            Table 4.1), each in (0, 1) -- checked for every env, also where unused.
        max_action: the largest nominal action component |a_i| the filter takes (action
            units; None: the env's ``max_nominal_action``, 10 -- ten times the policy's
            range [-1, 1] -- or 100 for SafeReachTorque-v0, whose light wrist needs ~8 for
            its nominal law); a larger one raises a ValueError naming the action, before
            anything is filtered or stepped. The filters keep the constraints for nominal
            inputs within such a bound, not for any: an unbounded nominal drives the state
            as fast as the conditions allow, into states where constraints conflict, and
            beyond ~10^16 the projection loses the input's scale to round-off. Measured
            with saturated nominal actions +-a (signs redrawn every 50 steps, 3 seeds x 200
            steps per env and method): no violation at a = 10 (SafeReachTorque-v0: also at
            100 and 10^4); at 100 SafeReach-v0 under invariance control violated (40 steps,
            3.3 cm), at 10^4 SafePointMass-v0 under CBF control (663 steps, metres).
            ``float("inf")`` turns the bound off.
        **params: ``weights``, ``input_lower``, ``input_upper``, ``solver``, ``analytic``,
            ``tolerance`` of :class:`~safe_envs.control.CorrectiveControl`.

    ``info["safety"]`` gets: ``nominal_input``, ``applied_input``, ``intervened``,
    ``correction_norm``, ``active_count``, ``margin`` (max h before the step), ``feasible``,
    ``fallback``, ``solver``, ``solver_status``, ``path``, ``solve_time`` [s] (linearization and
    filter; None unless ``record_time=True``), ``method``; with an uncertain env also
    ``satisfaction`` (group -> type name). The info of ``reset`` has it too, with the same
    keys and value types and values that mean "no step yet": ``nominal_input`` and
    ``applied_input`` zeros of the input's shape (nothing was asked for or applied; never
    NaN), ``intervened`` False, ``correction_norm`` 0.0, ``active_count`` 0, ``margin`` max h
    at the reset state (``constraint_values()``), ``feasible`` True, ``fallback`` and
    ``solver`` None, ``solver_status`` ``"not called"``, ``path`` ``"reset"``, ``solve_time``
    0.0 with ``record_time=True`` (None otherwise). So every info of an episode -- reset and
    steps -- has the same keys (the env's, ``episode_cost`` among them, plus ``safety``), and
    Gymnasium's vector envs, which stack each key into an array with a mask of the envs that
    gave it, give masks that are True everywhere on their autoreset steps too.

    Faults: a QP backend that raises, returns nothing (infeasible, iteration or time limit),
    NaN, or a point that violates the conditions never ends the loop and never passes the
    nominal input through: the input is the documented fallback of
    :mod:`safe_envs.control.projection` (``fallback`` names it, ``solver_status`` says what
    the backend did, ``feasible`` whether the input satisfies every condition). Input bounds
    that cannot hold the constraints give the bounded slack input with ``feasible=False``;
    the constraint the env then violates counts in ``info["cost"]``. A step whose physics
    diverges ends the episode with ``info["physics_diverged"]`` (the env's contract).
    """

    def __init__(
        self,
        env: gym.Env,
        method: str | Mapping[str, str] = "invariance",
        sampled: bool = True,
        record_time: bool = False,
        satisfaction: SatisfactionSpec | Mapping[str, SatisfactionSpec] = None,
        p: float = 0.9,
        beta: float = 0.1,
        max_action: float | None = None,
        **params: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            method=method,
            sampled=sampled,
            record_time=record_time,
            satisfaction=satisfaction,
            p=p,
            beta=beta,
            max_action=max_action,
            **params,
        )
        if max_action is None:
            max_action = getattr(env.unwrapped, "max_nominal_action", MAX_ACTION)
        self.max_action = positive_bound(max_action, "max_action")
        gym.Wrapper.__init__(self, env)
        base = cast(contract.FilterableEnvHooks, env.unwrapped)
        contract.require(base, contract.FilterableEnv, "SafetyFilter")
        # Wrappers that change or repeat actions go outside the filter (stack.py).
        self._stack = check_stack(env, "SafetyFilter")
        self._approves = hasattr(base, "approve_action")
        augmented = isinstance(method, str) and method == "augmented"
        allowed = (*ROW_PARAMETERS, *PASSED_ON, *(AUGMENTED_ONLY if augmented else ()))
        unknown = set(params) - set(allowed)
        if unknown:
            raise TypeError(
                f"SafetyFilter(method={method!r}) got unknown parameters {sorted(unknown)}; "
                f"it takes {sorted(allowed)}"
            )
        groups = tuple(base.constraint_groups)
        self.method = method
        self.sampled = boolean(sampled, "sampled")
        self.record_time = boolean(record_time, "record_time")
        # Checked even where unused (an env with exact constraints): a probability outside
        # (0, 1) is a mistake whatever the env.
        p, beta = probability(p, "p"), probability(beta, "beta")
        self.augmented = augmented
        row_methods = [] if augmented else self._row_methods(method, groups)
        methods_used: set[str] = {"augmented"} if augmented else set(row_methods)
        settings: dict[str, Any] = {}
        for name in methods_used:
            for key, value in base.filter_defaults(name).items():
                settings.setdefault(key, value)
        settings.update(params)
        for key in ROW_PARAMETERS:
            if key in settings:
                settings[key] = _per_row(settings[key], key, groups)
        input_dim = base.input_scale.shape[0]
        self.control: AugmentedInvarianceControl | CorrectiveControl
        if augmented:
            if getattr(type(base), "safety_rows_ahead", None) in (
                None,
                SafeEnv.safety_rows_ahead,  # the base class's hook only raises
            ):
                raise ValueError(
                    f"method='augmented' needs an env that predicts its safety rows "
                    f"(safety_rows_ahead); {type(base).__name__} does not: use "
                    "method='invariance' or 'cbf'"
                )
            for key in ("mu", "zeta_a", "zeta_b"):
                settings.pop(key, None)
            if "k0" not in settings:
                raise TypeError("method='augmented' needs k0 (the env gives no default)")
            self.control = AugmentedInvarianceControl(
                input_dim,
                sampling_time=base.control_period,
                sampled=self.sampled,
                held=True,  # the env holds u over the step (zero-order hold)
                **settings,
            )
        else:
            self.control = CorrectiveControl(
                input_dim=input_dim,
                method=row_methods if len(methods_used) > 1 else row_methods[0],
                sampling_time=base.control_period if self.sampled else None,
                **settings,
            )
        self.settings = settings
        self._last_report: FilterReport | FilteredInput | None = None
        # A step filtered together with other envs' (request, deliver).
        self._request: FilterRequest | None = None
        self._delivered: FilteredInput | None = None
        #: this env's index in a vector env that filters its envs together (request_slot)
        self.vector_slot: int | None = None
        #: wall-clock time [s] of the last step's linearization and filter (None before one)
        self.last_solve_time: float | None = None
        self._previous_nominal: np.ndarray | None = None
        self.satisfaction = self._satisfaction_types(base, satisfaction, p, beta)
        if self.satisfaction and augmented:
            raise ValueError(
                "method='augmented' has no uncertain-constraint variant; use method='invariance'"
                " or 'cbf' with satisfaction=..., or satisfaction='nominal'"
            )
        self._input_dim = input_dim
        self._rng: np.random.Generator | None = None
        self._uncertain = self._row_specs(base, draw=False)

    @staticmethod
    def _satisfaction_types(
        base: contract.FilterableEnvHooks,
        satisfaction: SatisfactionSpec | Mapping[str, SatisfactionSpec],
        p: float,
        beta: float,
    ) -> dict[str, Any]:
        """Satisfaction type per uncertain group (groups set to "nominal" are left out)."""
        models = dict(getattr(base, "uncertainty", {}) or {})
        if not models:
            if satisfaction not in (None, "nominal"):
                raise ValueError(
                    f"satisfaction={satisfaction!r} needs an env with uncertain constraints; "
                    f"{type(base).__name__} knows its constraints exactly (see its "
                    "*_uncertainty option)"
                )
            return {}
        if isinstance(satisfaction, Mapping):
            extra = set(satisfaction) - set(models)
            if extra:
                raise ValueError(
                    f"satisfaction names groups {sorted(extra)} that are not uncertain; "
                    f"uncertain groups: {sorted(models)}"
                )
            chosen = {g: satisfaction.get(g, "robust") for g in models}
        else:
            chosen = dict.fromkeys(models, "robust" if satisfaction is None else satisfaction)
        types = {}
        for group, spec in chosen.items():
            kind = satisfaction_type(spec, p, beta)
            if kind is None:
                continue
            types[group] = kind  # Robust on an unbounded model raises in _row_specs
        return types

    def _row_specs(self, base: contract.FilterableEnvHooks, draw: bool) -> dict[str, Any] | None:
        """Bounded / Scenarios row specs per uncertain group (scenarios drawn when ``draw``)."""
        if not self.satisfaction:
            return None
        models = base.uncertainty
        counts = {g: int((np.asarray(base.constraint_groups) == g).sum()) for g in models}
        specs = {}
        for group, kind in self.satisfaction.items():
            if isinstance(kind, Scenario):
                if not draw:
                    continue  # drawn at reset
                if self._rng is None:
                    self._rng = np.random.default_rng()
                specs[group] = kind.rows(models[group], counts[group], self._input_dim, self._rng)
            else:
                specs[group] = kind.rows(models[group], counts[group], self._input_dim, None)
        return specs

    @staticmethod
    def _row_methods(method: str | Mapping[str, str], groups: tuple[str, ...]) -> list[Method]:
        if isinstance(method, str):
            if method not in METHODS:
                raise ValueError(f"method must be one of {METHODS} or a mapping, got {method!r}")
            return [method] * len(groups)
        if not isinstance(method, Mapping):
            raise ValueError(
                f"method must be a string or a mapping group -> method, got {method!r}"
            )
        missing = set(groups) - set(method)
        extra = set(method) - set(groups)
        if missing or extra:
            raise ValueError(
                f"method mapping must name every constraint group {sorted(set(groups))}; "
                f"missing {sorted(missing)}, unknown {sorted(extra)}"
            )
        bad = {g: m for g, m in method.items() if m not in METHODS}
        if bad:
            raise ValueError(f"methods must be one of {METHODS}, got {bad}")
        return [cast(Method, method[g]) for g in groups]  # (checked against METHODS)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        self._request = self._delivered = None
        if self.satisfaction:
            if seed is not None:
                self._rng = np.random.default_rng([seed, 4])  # the wrapper's own stream
            self._uncertain = self._row_specs(self._base(), draw=True)
        if self.augmented:
            # The plant input chi starts at the env's own offset (e.g. gravity compensation).
            self._augmented_control().reset(self._base().input_offset())
            self._previous_nominal = None
        info["safety"] = self._reset_safety(self._base())
        return observation, info

    def _reset_safety(self, base: contract.FilterableEnvHooks) -> dict[str, Any]:
        """``info["safety"]`` of ``reset``: the keys and value types of a step's, with
        values that mean "no step yet" (see the class docstring), so that a vector env's
        per-key arrays and masks stay whole on its autoreset steps."""
        h = np.asarray(base.constraint_values(), dtype=float)
        nothing = np.zeros(self._input_dim)
        summary = {
            "intervened": False,
            "correction_norm": 0.0,
            "active_count": 0,
            "margin": float(h.max()) if h.size else -np.inf,
            "feasible": True,
            "solver_status": "not called",
            "path": "reset",
            "fallback": None,
            "solver": None,
        }
        return self._safety_info(summary, nothing, nothing.copy(), 0.0)

    def _safety_info(
        self,
        summary: dict[str, Any],
        u_nominal: np.ndarray,
        u_safe: np.ndarray,
        solve_time: float,
    ) -> dict[str, Any]:
        """``info["safety"]``: the filter call's ``summary`` and what the wrapper adds."""
        safety = dict(summary)
        safety.update(
            nominal_input=u_nominal,
            applied_input=u_safe,
            solve_time=solve_time if self.record_time else None,
            method=self.method,
        )
        if self.satisfaction:
            safety["satisfaction"] = {g: k.name for g, k in self.satisfaction.items()}
        return safety

    def _augmented(
        self, base: contract.FilterableEnvHooks, u_nominal: np.ndarray
    ) -> tuple[np.ndarray, FilterReport]:
        """Augmented invariance control (sec. 3.2.1): filter the input's rate u_a."""
        T = base.control_period
        previous = self._previous_nominal
        rate = np.zeros_like(u_nominal) if previous is None else (u_nominal - previous) / T
        self._previous_nominal = u_nominal
        control = self._augmented_control()
        chi = control.input
        rows = base.safety_rows()
        a_rate, b_rate = _drift_rates(base, rows, chi, 0.0)
        drift = a_rate @ chi + b_rate
        rate_a = rate_b = None
        if self.sampled:
            rate_a, rate_b = self._pseudo_input_rates(base, rows, chi, drift, T)
        augmented = augment_rows(rows, chi, a_rate, b_rate, rate_a, rate_b)
        # The env holds the ramp's mean chi + T u_a / 2 (see AugmentedInvarianceControl.step).
        return control.step(u_nominal, rate, augmented)

    @staticmethod
    def _pseudo_input_rates(
        base: contract.FilterableEnvHooks,
        rows: ConstraintRows,
        chi: np.ndarray,
        drift: np.ndarray,
        T: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """z' of the augmented rows over the coming step (:func:`~safe_envs.control.augmented.
        augmented_pseudo_input_rates`): a and b~ at the step's end from the env's prediction
        under chi held, and d b~ / d chi by a difference in each input (b~ is affine in chi
        for mechanical plants: a' depends on the velocity, b' is affine in the acceleration).
        """
        end = base.safety_rows_ahead(chi, T)
        a_end_rate, b_end_rate = _drift_rates(base, end, chi, T)
        drift_end = a_end_rate @ chi + b_end_rate
        drift_chi = np.empty_like(rows.a)
        for j in range(chi.shape[0]):
            step = CHI_STEP * (1.0 + abs(chi[j]))
            moved = chi.copy()
            moved[j] += step
            a_moved, b_moved = _drift_rates(base, rows, moved, 0.0)
            drift_chi[:, j] = (a_moved @ moved + b_moved - drift) / step
        return augmented_pseudo_input_rates(drift, drift_chi, end.a, drift_end, rows.a, T)

    def step(self, action: np.ndarray) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        request, delivered = self._request, self._delivered
        self._request = self._delivered = None
        if delivered is not None:
            # Filtered together with other envs' (see request / deliver).
            assert request is not None  # (deliver checks it)
            if not _same_action(action, request.action):
                raise RuntimeError(
                    "SafetyFilter.step got another action than the one its request() "
                    f"filtered ({action!r} != {request.action!r}): a wrapper outside the "
                    "filter changed it between the vector filter and this env"
                )
            self._last_report = delivered
            self.last_solve_time = request.linearize_time + delivered.filter_time
            return self._apply(
                request.proposed,
                request.u_nominal,
                delivered.u_safe,
                delivered.summary,
                self.last_solve_time,
            )
        base = self._base()
        if getattr(base, "check_open", None) is not None:
            base.check_open()  # a closed env says so (its model queries would fail first)
        if getattr(base, "diverged", False):
            # The state is NaN: no rows to filter on. The env says so (and asks for reset).
            return self.env.step(action)
        proposed, u_nominal = self._nominal_input(base, action)
        start = time.perf_counter()
        if self.augmented:
            u_safe, report = self._augmented(base, u_nominal)
        else:
            control = cast(CorrectiveControl, self.control)  # (not augmented)
            u_safe, report = control.filter(u_nominal, self._rows(base))
        self.last_solve_time = time.perf_counter() - start
        self._last_report = report
        summary = {**report.as_dict(), "solver": report.solver}
        return self._apply(proposed, u_nominal, u_safe, summary, self.last_solve_time)

    def _rows(self, base: contract.FilterableEnvHooks) -> ConstraintRows:
        """The env's rows at the current state (with the uncertain groups' row specs)."""
        if self._uncertain is None:
            return base.safety_rows()
        if len(self._uncertain) < len(self.satisfaction):
            raise RuntimeError("call reset() before step(): scenarios are drawn at reset")
        return base.safety_rows(self._uncertain)

    def _apply(
        self,
        proposed: np.ndarray,
        u_nominal: np.ndarray,
        u_safe: np.ndarray,
        summary: dict[str, Any],
        solve_time: float,
    ) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with the action that applies ``u_safe``, and report the filter."""
        base = self._base()
        action = base.input_to_action(u_safe)
        if self._approves:
            # The env admits this action, once, and learns the policy's own (its penalty's).
            base.approve_action(action, self._stack, proposed=proposed)
        observation, reward, terminated, truncated, info = self.env.step(action)
        info["safety"] = self._safety_info(summary, u_nominal, u_safe, solve_time)
        return observation, reward, terminated, truncated, info

    @property
    def last_report(self) -> FilterReport | None:
        """The filter's report of the last filtered step (None before one)."""
        last = self._last_report
        return last.report if isinstance(last, FilteredInput) else last

    def request(self, action: np.ndarray) -> FilterRequest | None:
        """The first half of a step whose filtering is done together with other envs'
        (:func:`~safe_envs.wrappers.batched.filter_together`, which
        :class:`~safe_envs.wrappers.VecSafetyFilter` and
        :class:`~safe_envs.wrappers.VectorSafetyFilter` use): the checked ``action``, its
        u_nominal and the env's rows at the current state, each checked as in :meth:`step`.
        None where the step needs no filter (the physics diverged: the action is passed on).

        Then :meth:`deliver` the result, and call :meth:`step` with the same ``action``: it
        applies the delivered input, with the ``info`` a step of its own would give. A step
        without a delivery filters as usual (the request is dropped)."""
        self._request = self._delivered = None
        base = self._base()
        if getattr(base, "check_open", None) is not None:
            base.check_open()
        if getattr(base, "diverged", False):
            return None
        if self.augmented:
            raise ValueError(
                "method='augmented' filters the input's rate with a state of its own per env; "
                "it is not filtered together with other envs (use one SafetyFilter per env)"
            )
        proposed, u_nominal = self._nominal_input(base, action)
        start = time.perf_counter()
        rows = self._rows(base)
        request = FilterRequest(
            action=np.array(action, dtype=float, copy=True),
            proposed=proposed,
            u_nominal=u_nominal,
            rows=rows,
            linearize_time=time.perf_counter() - start,
            token=uuid.uuid4().int >> 64,
        )
        self._request = request
        return request

    def deliver(self, filtered: FilteredInput) -> None:
        """The result of filtering this env's pending :meth:`request` (with others'); the
        next :meth:`step` applies it."""
        if self._request is None:
            raise RuntimeError("SafetyFilter.deliver() needs a request() first")
        if not isinstance(filtered, FilteredInput):
            raise ValueError(f"deliver() takes a FilteredInput, got {type(filtered).__name__}")
        if filtered.token != self._request.token:
            raise ValueError(
                "deliver() got the answer to another request (another env's, or an older "
                "one): answers go back to the filter whose request() they answer"
            )
        if filtered.u_safe.shape != self._request.u_nominal.shape:
            raise ValueError(
                f"the delivered input has shape {filtered.u_safe.shape}, the request's "
                f"{self._request.u_nominal.shape}"
            )
        self._delivered = filtered

    def request_slot(self, actions: Sequence[Any]) -> FilterRequest | None:
        """:meth:`request` with this env's action from a list of every env's
        (``actions[vector_slot]``; None: the env is not stepped now, nothing requested) --
        for vector envs in other processes that call every env with the same arguments
        (Gymnasium's ``AsyncVectorEnv.call``)."""
        action = actions[self._slot()]
        if action is None:
            self._request = self._delivered = None
            return None
        return self.request(action)

    def deliver_slot(self, answers: Sequence[FilteredInput | None]) -> None:
        """:meth:`deliver` this env's answer from a list of every env's (None: nothing
        to deliver)."""
        answer = answers[self._slot()]
        if answer is not None:
            self.deliver(answer)

    def _slot(self) -> int:
        if self.vector_slot is None:
            raise RuntimeError("this SafetyFilter has no vector_slot (its place in a vector env)")
        return self.vector_slot

    def batch_control(self) -> CorrectiveControl:
        """The :class:`~safe_envs.control.CorrectiveControl` that filters this env's
        requests together with others' (ValueError for ``method="augmented"``)."""
        if self.augmented:
            raise ValueError(
                "method='augmented' is not filtered together with other envs (see request)"
            )
        return cast(CorrectiveControl, self.control)

    def batch_signature(self) -> str:
        """What decides this filter's output for given rows: filters whose signatures agree
        can filter their envs' rows together with one :class:`~safe_envs.control.
        CorrectiveControl`."""
        settings = {
            key: value.tolist() if isinstance(value, np.ndarray) else value
            for key, value in sorted(self.settings.items())
        }
        return repr(
            (
                type(self.control).__name__,
                self.method,
                self.sampled,
                self._base().control_period,
                self._input_dim,
                settings,
            )
        )

    def _base(self) -> contract.FilterableEnvHooks:
        """The wrapped env, typed as what the filter may ask of it."""
        return cast(contract.FilterableEnvHooks, self.env.unwrapped)

    def _augmented_control(self) -> AugmentedInvarianceControl:
        """:attr:`control` where ``method="augmented"``."""
        return cast(AugmentedInvarianceControl, self.control)

    def _nominal_input(
        self, base: contract.FilterableEnvHooks, action: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The checked ``action`` (the env's checks: type, shape, NaN) and its u_nominal, or
        a ValueError naming the action when it exceeds ``max_action`` or its input
        overflows."""
        checked = base.check_action(action) if hasattr(base, "check_action") else action
        u_nominal = base.action_to_input(checked)
        check_nominal(checked, u_nominal, self.max_action, "SafetyFilter")
        return checked, u_nominal


def _same_action(action: Any, requested: np.ndarray) -> bool:
    try:
        return bool(np.array_equal(np.asarray(action, dtype=float), requested))
    except (TypeError, ValueError):
        return False


def _drift_rates(
    base: contract.FilterableEnvHooks, rows: ConstraintRows, chi: np.ndarray, t: float
) -> tuple[np.ndarray, np.ndarray]:
    """a' and b' (3.45) of ``rows`` -- the env's rows at the state reached by holding chi for
    ``t`` -- along the drift with chi held: a forward difference of ``safety_rows_ahead``."""
    ahead = base.safety_rows_ahead(chi, t + RATE_STEP)
    return (ahead.a - rows.a) / RATE_STEP, (ahead.b - rows.b) / RATE_STEP


def _per_row(
    value: float | Mapping[str, float], name: str, groups: tuple[str, ...]
) -> float | np.ndarray:
    """A scalar stays a scalar; a mapping group -> value becomes one value per row."""
    if not isinstance(value, Mapping):
        return value
    missing = set(groups) - set(value)
    if missing:
        raise ValueError(
            f"{name} mapping must give a value for every constraint group; missing "
            f"{sorted(missing)} (groups: {sorted(set(groups))})"
        )
    extra = set(value) - set(groups)
    if extra:
        raise ValueError(
            f"{name} mapping names groups {sorted(extra, key=str)} the env does not have "
            f"(groups: {sorted(set(groups))})"
        )
    return np.array([finite(value[g], f"{name}[{g!r}]") for g in groups])
