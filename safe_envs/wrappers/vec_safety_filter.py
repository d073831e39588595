"""An SB3 ``VecEnvWrapper`` that filters the steps of all its envs in one call.

Needs stable-baselines3 (the ``training`` extra); :mod:`safe_envs.wrappers` imports this
module only when :class:`VecSafetyFilter` is asked for.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ..control.corrective import CorrectiveControl
from .batched import FilteredInput, filter_together, safety_filter_of, step_filtered

NAME = "VecSafetyFilter"


class VecSafetyFilter(VecEnvWrapper):
    """Filter the actions of every env of an SB3 vector env together.

    Each env is built behind its own :class:`~safe_envs.wrappers.SafetyFilter`, all with the
    same settings, e.g. ``make_vec_env("safe_envs/SafeReach-v0", n_envs=8,
    wrapper_class=SafetyFilter, wrapper_kwargs={"method": "cbf"})``; this wrapper then runs
    their filter calls as one :meth:`~safe_envs.control.CorrectiveControl.filter_batch` per
    vector step (:mod:`safe_envs.wrappers.batched`). Observations, rewards, dones and infos
    (``info["safety"]`` included) are those of the same vector env without this wrapper --
    every env filtered on its own -- bit for bit; only ``solve_time`` (with
    ``record_time=True``) differs: the env's linearization and its share of the batch.

    Where the filtering runs:

    * ``DummyVecEnv`` (and :class:`~safe_envs.agents.vector.SeededDummyVecEnv`): here;
    * :class:`~safe_envs.agents.vector.ProcessVecEnv` (``safe-envs train``'s): each worker
      filters its block of envs together, with no extra messages;
    * ``SubprocVecEnv``: here, two extra round trips per step (the rows come back from each
      process, the safe inputs go out); it pays only where the filter costs more than that.

    Put it directly on the vector env; wrappers that change observations or rewards
    (``VecNormalize``, ``VecMonitor``, ...) go outside it. Refused (ValueError): another
    vector env, envs without exactly one SafetyFilter, filters with different settings,
    ``method="augmented"`` (its state is per env).
    """

    def __init__(self, venv: VecEnv) -> None:
        from ..agents.vector import ProcessVecEnv

        if isinstance(venv, VecEnvWrapper):
            raise ValueError(
                f"{NAME} goes directly on the DummyVecEnv / SubprocVecEnv, under "
                f"{type(venv).__name__} (put that wrapper outside {NAME})"
            )
        self._filters: list[Any] = []
        self._control: CorrectiveControl | None = None
        if isinstance(venv, DummyVecEnv):
            self._where = "here"
            self._filters = [safety_filter_of(env, NAME) for env in venv.envs]
            signatures = [f.batch_signature() for f in self._filters]
            self._check_methods(self._filters[0].augmented)
        elif isinstance(venv, (ProcessVecEnv, SubprocVecEnv)):
            self._where = "workers" if isinstance(venv, ProcessVecEnv) else "processes"
            if not venv.has_attr("batch_signature"):
                raise ValueError(
                    f"{NAME} needs every env behind a SafetyFilter: build each env with its "
                    "filter, e.g. make_vec_env(env_id, n_envs, wrapper_class=SafetyFilter, "
                    "wrapper_kwargs={'method': 'cbf'})"
                )
            signatures = venv.env_method("batch_signature")
            self._check_methods(bool(venv.get_attr("augmented", indices=[0])[0]))
            if isinstance(venv, ProcessVecEnv):
                venv.filter_in_workers()
            else:
                self._control = venv.env_method("batch_control", indices=[0])[0]
        else:
            raise ValueError(
                f"{NAME} filters the envs of a DummyVecEnv, SubprocVecEnv or "
                f"safe_envs ProcessVecEnv, not of a {type(venv).__name__}"
            )
        if len(set(signatures)) > 1:
            raise ValueError(
                f"{NAME} filters its envs with one set of filter settings; the envs' "
                f"SafetyFilters differ: {sorted(set(signatures))}"
            )
        super().__init__(venv)
        self._actions: np.ndarray | None = None

    @staticmethod
    def _check_methods(augmented: bool) -> None:
        if augmented:
            raise ValueError(
                f"{NAME} cannot batch method='augmented' (a filter state per env); wrap "
                "each env in its SafetyFilter alone"
            )

    def reset(self) -> VecEnvObs:
        observation = self.venv.reset()
        self.reset_infos = self.venv.reset_infos
        return observation

    def step_async(self, actions: np.ndarray) -> None:
        if self._where == "here":
            step_filtered(self._filters, list(actions))
        elif self._where == "processes":
            self._filter_in_main(actions)
        self.venv.step_async(actions)

    def _filter_in_main(self, actions: np.ndarray) -> None:
        """SubprocVecEnv: every env's request, one batch here, every answer back."""
        venv = self.venv
        assert isinstance(venv, SubprocVecEnv) and self._control is not None
        for remote, action in zip(venv.remotes, actions, strict=True):
            remote.send(("env_method", ("request", (action,), {})))
        requests = [remote.recv() for remote in venv.remotes]
        asked = [i for i, request in enumerate(requests) if request is not None]
        answers: list[FilteredInput | None] = [None] * len(requests)
        filtered = filter_together(self._control, [requests[i] for i in asked])
        for i, answer in zip(asked, filtered, strict=True):
            answers[i] = answer.detached()
        for i in asked:
            venv.remotes[i].send(("env_method", ("deliver", (answers[i],), {})))
        for i in asked:
            venv.remotes[i].recv()

    def step_wait(self) -> VecEnvStepReturn:
        result = self.venv.step_wait()
        self.reset_infos = self.venv.reset_infos  # (SB3's wrappers leave theirs empty)
        return result


__all__ = ["VecSafetyFilter"]
