"""Filtering many envs' steps in one call: the two halves of :meth:`SafetyFilter.step
<safe_envs.wrappers.SafetyFilter.step>` around one :meth:`~safe_envs.control.
CorrectiveControl.filter_batch`.

A step of N envs, each behind its own :class:`~safe_envs.wrappers.SafetyFilter` with the same
settings (:meth:`~safe_envs.wrappers.SafetyFilter.batch_signature`):

1. each filter's :meth:`~safe_envs.wrappers.SafetyFilter.request` checks its action and
   linearizes its env's constraints (a :class:`FilterRequest`);
2. :func:`filter_together` filters every request in one ``filter_batch`` call (the compiled
   kernel over the batch; the calls it declines go through the general path one by one);
3. each filter gets its :class:`FilteredInput` (:meth:`~safe_envs.wrappers.SafetyFilter.
   deliver`) and its env is stepped with the same action: it applies the delivered input.

``filter_batch`` gives what N ``filter`` calls give, bit for bit, so the trajectories and
``info["safety"]`` are those of N envs filtered one by one (``tests/wrappers/
test_vec_safety_filter.py``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from ..control.batch import BatchReport, RowBatch
from ..control.corrective import CorrectiveControl
from ..control.report import FilterReport
from ..control.rows import ConstraintRows

if TYPE_CHECKING:
    from .safety_filter import SafetyFilter


@dataclass(frozen=True)
class FilterRequest:
    """One env's half of a step filtered together with others (:meth:`SafetyFilter.request
    <safe_envs.wrappers.SafetyFilter.request>`).

    Attributes:
        action: the action as the filter got it (its step must get the same).
        proposed: the checked action (the policy's own, which the env charges its penalty on).
        u_nominal: ``(m,)`` the physical nominal input of ``proposed``.
        rows: the env's constraint rows at the current state.
        linearize_time: wall-clock time of the linearization [s].
        token: this request's random id; its answer carries it, so that an answer delivered
            to another env (or for an older request) is refused.
    """

    action: np.ndarray
    proposed: np.ndarray
    u_nominal: np.ndarray
    rows: ConstraintRows
    linearize_time: float
    token: int = 0


@dataclass(frozen=True)
class FilteredInput:
    """The filter's answer to one :class:`FilterRequest`.

    Attributes:
        u_safe: ``(m,)`` the safe input.
        summary: ``info["safety"]``'s part from the filter call (the keys of
            :meth:`~safe_envs.control.report.FilterReport.as_dict` and ``solver``).
        filter_time: this call's share of the batch's wall-clock time [s].
        batch, index: the batch's report and this call's place in it (``batch`` None when
            the report was built already, ``built``).
        token: the request's :attr:`FilterRequest.token`.
    """

    u_safe: np.ndarray
    summary: dict[str, Any]
    filter_time: float
    batch: BatchReport | None = None
    index: int = 0
    built: FilterReport | None = None
    token: int = 0

    @property
    def report(self) -> FilterReport:
        """The call's :class:`~safe_envs.control.report.FilterReport` (built when asked)."""
        if self.built is not None:
            return self.built
        assert self.batch is not None  # (one of the two is always given)
        return self.batch.report(self.index)

    def detached(self) -> FilteredInput:
        """This answer with its report built and without the batch (to send it to another
        process without the whole batch's arrays)."""
        return FilteredInput(
            self.u_safe, self.summary, self.filter_time, built=self.report, token=self.token
        )


def filter_together(
    control: CorrectiveControl, requests: Sequence[FilterRequest]
) -> list[FilteredInput]:
    """Filter N requests in one :meth:`~safe_envs.control.CorrectiveControl.filter_batch`
    call with ``control`` (the envs' filters share its settings). Requests whose rows do not
    stack with the others' (another row count) are filtered one by one."""
    if not requests:
        return []
    start = time.perf_counter()
    rows = [request.rows for request in requests]
    u_nominal = np.stack([request.u_nominal for request in requests])
    try:
        batch = RowBatch.stack(rows)
    except ValueError:  # rows of different shapes (e.g. a varying number of scenarios)
        return [_filter_one(control, request) for request in requests]
    u_safe, report = control.filter_batch(u_nominal, batch)
    summaries = report.as_dicts()
    share = (time.perf_counter() - start) / len(requests)
    return [
        FilteredInput(
            u_safe[e].copy(), summaries[e], share, batch=report, index=e, token=requests[e].token
        )
        for e in range(len(requests))
    ]


def _filter_one(control: CorrectiveControl, request: FilterRequest) -> FilteredInput:
    start = time.perf_counter()
    u_safe, report = control.filter(request.u_nominal, request.rows)
    summary = {**report.as_dict(), "solver": report.solver}
    elapsed = time.perf_counter() - start
    return FilteredInput(u_safe, summary, elapsed, built=report, token=request.token)


def safety_filter_of(env: gym.Env, where: str) -> SafetyFilter:
    """The one :class:`~safe_envs.wrappers.SafetyFilter` in ``env``'s wrapper stack, or a
    ValueError saying what ``where`` needs (also for a wrapper above the filter that is known
    to change or repeat actions, :func:`~safe_envs.wrappers.stack.action_change`; one that
    is not known to is caught at its first step, see :meth:`SafetyFilter.step
    <safe_envs.wrappers.SafetyFilter.step>`)."""
    from .safety_filter import SafetyFilter
    from .stack import action_change, display_name

    found = []
    layer: Any = env
    while True:
        if isinstance(layer, SafetyFilter):
            found.append(layer)
        elif not found and action_change(layer) is not None:
            # The vector filter filters the action the vector env is given: above the
            # filter it must arrive unchanged.
            raise ValueError(
                f"{where}: {display_name(layer)} {action_change(layer)} the actions above the "
                "SafetyFilter, so the filter would be asked for another action than the one "
                "it steps; give the vector env the actions that wrapper would make"
            )
        if not isinstance(layer, gym.Wrapper):
            break
        layer = layer.env
    if len(found) != 1:
        raise ValueError(
            f"{where} needs every env behind exactly one SafetyFilter, found {len(found)} in "
            f"{env}: build each env with its filter, e.g. make_vec_env(env_id, n_envs, "
            "wrapper_class=SafetyFilter, wrapper_kwargs={'method': 'cbf'})"
        )
    return found[0]


def step_filtered(
    filters: Sequence[SafetyFilter], actions: Sequence[Any], skip: Sequence[bool] | None = None
) -> None:
    """Steps 1-3 of the module docstring up to the envs' own steps, for filters in this
    process: request, filter together, deliver (``skip``: envs that are not stepped now)."""
    chosen = [
        (f, a)
        for k, (f, a) in enumerate(zip(filters, actions, strict=True))
        if not skip or not skip[k]
    ]
    pending = []
    for flt, action in chosen:
        request = flt.request(action)
        if request is not None:
            pending.append((flt, request))
    if not pending:
        return
    filtered = filter_together(pending[0][0].batch_control(), [request for _, request in pending])
    for (flt, _), answer in zip(pending, filtered, strict=True):
        flt.deliver(answer)


__all__ = [
    "FilterRequest",
    "FilteredInput",
    "filter_together",
    "safety_filter_of",
    "step_filtered",
]
