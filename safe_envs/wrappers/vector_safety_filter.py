"""A Gymnasium vector wrapper that filters the steps of all its envs in one call."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv, VectorWrapper

from .batched import FilteredInput, FilterRequest, filter_together, safety_filter_of, step_filtered

NAME = "VectorSafetyFilter"


class VectorSafetyFilter(VectorWrapper):
    """Filter the actions of every env of a Gymnasium vector env together.

    The Gymnasium counterpart of :class:`~safe_envs.wrappers.VecSafetyFilter`: each env is
    built behind its own :class:`~safe_envs.wrappers.SafetyFilter` with the same settings,
    e.g. ``gym.make_vec("safe_envs/SafeReach-v0", num_envs=8, vectorization_mode="sync",
    wrappers=[lambda env: SafetyFilter(env, method="cbf")])``, and this wrapper runs their
    filter calls as one :meth:`~safe_envs.control.CorrectiveControl.filter_batch` per step.
    The results (infos with their masks included) are those of the vector env without it,
    bit for bit, but for ``solve_time`` (see :class:`~safe_envs.wrappers.VecSafetyFilter`).

    ``SyncVectorEnv`` filters here; ``AsyncVectorEnv`` here too, with two extra round trips
    per step (rows in, safe inputs out). Envs that the vector env resets instead of
    stepping (``AutoresetMode.NEXT_STEP``, the default) are left out of the batch. Put it
    directly on the vector env (ValueError otherwise, as for envs without exactly one
    SafetyFilter, filters with different settings, or ``method="augmented"``).
    """

    def __init__(self, env: VectorEnv) -> None:
        if isinstance(env, VectorWrapper):
            raise ValueError(
                f"{NAME} goes directly on the SyncVectorEnv / AsyncVectorEnv, under "
                f"{type(env).__name__} (put that wrapper outside {NAME})"
            )
        self._filters: list[Any] = []
        if isinstance(env, SyncVectorEnv):
            self._filters = [safety_filter_of(sub, NAME) for sub in env.envs]
            signatures = [f.batch_signature() for f in self._filters]
            augmented = self._filters[0].augmented
        elif isinstance(env, AsyncVectorEnv):
            try:
                signatures = list(env.call("batch_signature"))
            except AttributeError:
                raise ValueError(
                    f"{NAME} needs every env behind a SafetyFilter: build each env with its "
                    "filter (gym.make_vec(..., wrappers=[SafetyFilter]))"
                ) from None
            augmented = bool(env.get_attr("augmented")[0])
            env.set_attr("vector_slot", list(range(env.num_envs)))
        else:
            raise ValueError(
                f"{NAME} filters the envs of a SyncVectorEnv or AsyncVectorEnv, not of a "
                f"{type(env).__name__}"
            )
        if augmented:
            raise ValueError(
                f"{NAME} cannot batch method='augmented' (a filter state per env); wrap "
                "each env in its SafetyFilter alone"
            )
        if len(set(signatures)) > 1:
            raise ValueError(
                f"{NAME} filters its envs with one set of filter settings; the envs' "
                f"SafetyFilters differ: {sorted(set(signatures))}"
            )
        super().__init__(env)
        self._next_step = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP) in (
            AutoresetMode.NEXT_STEP,
            AutoresetMode.NEXT_STEP.value,
        )
        self._resetting = np.zeros(env.num_envs, dtype=bool)
        self._control = None if self._filters else env.call("batch_control")[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        mask = None if options is None else options.get("reset_mask")
        if mask is None:
            self._resetting[:] = False
        else:
            self._resetting[np.asarray(mask, dtype=bool)] = False
        return observation, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        skip = self._resetting if self._next_step else np.zeros_like(self._resetting)
        if self._filters:
            step_filtered(self._filters, list(actions), list(skip))
        else:
            self._filter_across(actions, skip)
        observation, reward, terminated, truncated, info = self.env.step(actions)
        self._resetting = np.logical_or(terminated, truncated)
        return observation, reward, terminated, truncated, info

    def _filter_across(self, actions: Any, skip: np.ndarray) -> None:
        """AsyncVectorEnv: every env's request, one batch here, every answer back."""
        env = self.env
        assert isinstance(env, AsyncVectorEnv)  # (checked in __init__)
        wanted = [None if s else np.asarray(a) for a, s in zip(actions, skip, strict=True)]
        requests: list[FilterRequest | None] = list(env.call("request_slot", wanted))
        asked = [i for i, request in enumerate(requests) if request is not None]
        answers: list[FilteredInput | None] = [None] * len(requests)
        assert self._control is not None
        filtered = filter_together(self._control, [cast(FilterRequest, requests[i]) for i in asked])
        for i, answer in zip(asked, filtered, strict=True):
            answers[i] = answer.detached()
        env.call("deliver_slot", answers)


__all__ = ["VectorSafetyFilter"]
