"""Vector envs for training: many envs stepped in a few worker processes, seeded so that the
result does not depend on how many cores the machine has.

SB3's ``SubprocVecEnv`` gives every env its own process. :class:`ProcessVecEnv` splits the
``n_envs`` envs into ``workers`` contiguous blocks, one process each, which steps its block
one env after another; the parent sends one message per worker and vector step. The number
of envs is a hyperparameter (it changes the data the learner sees: how many episodes run in
parallel, what a rollout holds); the number of workers is a property of the machine
(:func:`worker_count`: ``min(n_envs, usable cores)``; the training workflow's ``auto``
counts only idle cores, :func:`spare_cores`) and changes nothing but the speed,
because every env is stepped with the same actions from the same seed wherever it runs
(``tests/agents/test_vector.py`` checks this bit for bit against ``DummyVecEnv``).

Each env's seed is derived from the run's seed by :func:`env_seeds` (``SeedSequence``
children), not ``seed + index`` as SB3's ``VecEnv.seed`` does: with ``seed + index`` the
runs of seeds 0 and 1 share all envs but one, so the seeds of a table would not be
independent samples.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from . import vec_worker

#: how long a worker may take to close its envs and exit before it is terminated [s]
CLOSE_TIMEOUT = 30.0


class WorkerError(RuntimeError):
    """An env raised in a worker process; the message carries the worker's traceback,
    :attr:`kind` the exception's type name and :attr:`reason` its message."""

    def __init__(self, message: str, kind: str = "", reason: str = "") -> None:
        super().__init__(message)
        self.kind = kind
        self.reason = reason


def env_seeds(seed: int, n_envs: int) -> list[int]:
    """The reset seed of each of ``n_envs`` envs of a run seeded with ``seed``: independent
    streams (``numpy.random.SeedSequence(seed).spawn``), the same on every machine, and the
    first ``k`` the same for any ``n_envs >= k``."""
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    children = np.random.SeedSequence(int(seed)).spawn(int(n_envs))
    return [int(child.generate_state(1, dtype=np.uint32)[0]) for child in children]


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it, which a
    container or ``taskset`` can make fewer than ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def spare_cores() -> int:
    """Usable cores that other processes leave idle: :func:`usable_cores` minus the 1-minute
    load average beyond this process's own 1 (``os.getloadavg``), rounded, at least 1.

    Measured on 2 shared cores at a load of 4-7 (docs/workflow.md): stepping envs in worker
    processes costs about 0.3 ms more CPU per env step than in this one (pipes, pickled infos,
    wake-ups), and when no core is idle each round trip also waits for the scheduler, so two
    workers stepped SafeReach-v0 at 0.4-0.85x the rate of this process alone."""
    cores = usable_cores()
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # pragma: no cover - no load average on this OS
        return cores
    return max(1, min(cores, round(cores - max(0.0, load - 1.0))))


def worker_count(n_envs: int, cores: int | None = None) -> int:
    """Worker processes for ``n_envs`` envs: one per usable core, at most one per env."""
    return max(1, min(int(n_envs), usable_cores() if cores is None else int(cores)))


class DerivedSeeds:
    """``seed(s)`` gives env ``i`` the seed ``env_seeds(s, n)[i]`` for its next reset
    (SB3's models call ``env.seed(seed)`` when they are built)."""

    num_envs: int
    _seeds: list[int | None]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is None:
            seed = int(np.random.default_rng().integers(2**32 - 1))
        self._seeds = list(env_seeds(seed, self.num_envs))
        return self._seeds


class SeededDummyVecEnv(DerivedSeeds, DummyVecEnv):
    """SB3's ``DummyVecEnv`` (every env in this process) with :func:`env_seeds`."""


class ProcessVecEnv(DerivedSeeds, VecEnv):
    """``len(env_fns)`` envs in ``workers`` processes (default :func:`worker_count`).

    Each worker builds its envs from their factories (pickled with cloudpickle: closures and
    lambdas are fine) and steps them in order; observations, rewards, dones and infos are
    those of SB3's ``DummyVecEnv`` for the same envs and actions (the same auto-reset,
    ``terminal_observation``, ``TimeLimit.truncated`` and ``reset_infos`` (each env's last
    reset), rewards as
    float32, observations in their space's dtype). ``env_method`` / ``get_attr`` /
    ``set_attr`` reach the envs through ``get_wrapper_attr``, so a wrapper's method (e.g.
    :meth:`~safe_envs.wrappers.GoalObservation.compute_reward`, which SB3's HER calls) is
    found as in SB3's own vector envs. An exception in a worker is raised in the parent as
    :class:`WorkerError` with the worker's traceback.

    Args:
        env_fns: one factory per env.
        workers: number of processes (at most one per env).
        start_method: ``multiprocessing`` start method; default ``"forkserver"`` where it
            exists (safe with the learner's threads, as in SB3), else ``"spawn"``.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int | None = None,
        start_method: str | None = None,
    ) -> None:
        n = len(env_fns)
        if n < 1:
            raise ValueError("ProcessVecEnv needs at least one env factory")
        if workers is None:
            workers = worker_count(n)
        if isinstance(workers, bool) or int(workers) != workers or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        workers = min(int(workers), n)
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        context = mp.get_context(start_method)
        self.blocks = [list(map(int, b)) for b in np.array_split(np.arange(n), workers)]
        #: env index -> (worker, position in its block)
        self._where = [(w, k) for w, block in enumerate(self.blocks) for k in range(len(block))]
        self.remotes: list[Any] = []
        self.processes: list[Any] = []
        self._pending: set[int] = set()
        self._step_command = "step"
        self.closed = False
        self.waiting = False
        try:
            for block in self.blocks:
                parent, child = context.Pipe()
                factories = cloudpickle.dumps([env_fns[i] for i in block])
                # typeshed's BaseContext lacks Process; every context get_context gives has it
                process = context.Process(  # type: ignore[attr-defined]
                    target=vec_worker.run, args=(child, parent, factories), daemon=True
                )
                process.start()
                child.close()
                self.remotes.append(parent)
                self.processes.append(process)
                self._pending.add(len(self.remotes) - 1)
            replies = self._gather()
        except WorkerError as error:
            self._shutdown()
            if error.kind in ("ValueError", "TypeError"):  # bad arguments: the user's to fix
                raise ValueError(error.reason) from None
            raise
        except BaseException:
            self._shutdown()
            raise
        observation_space, action_space = replies[0]
        super().__init__(n, observation_space, action_space)

    # ------------------------------------------------------------------ messaging
    def _send(self, worker: int, command: str, data: Any) -> None:
        self.remotes[worker].send((command, data))
        self._pending.add(worker)

    def _receive(self, worker: int) -> Any:
        try:
            ok, payload = self.remotes[worker].recv()
        except EOFError:
            self._pending.discard(worker)
            process = self.processes[worker]
            process.join(1.0)
            raise WorkerError(
                f"worker {worker} exited (code {process.exitcode}) without replying; with the "
                "'spawn' or 'forkserver' start method the script that builds the vector env "
                'needs `if __name__ == "__main__":` around it'
            ) from None
        self._pending.discard(worker)
        if not ok:
            name, message, text = payload
            raise WorkerError(f"{name} in worker {worker}: {message}\n{text}", name, message)
        return payload

    def _gather(self) -> list[Any]:
        """Every worker's reply in order; the first error is raised after all replied."""
        replies, error = [], None
        for w in range(len(self.remotes)):
            try:
                replies.append(self._receive(w))
            except WorkerError as exc:
                error = error or exc
                replies.append(None)
        if error is not None:
            raise error
        return replies

    # ------------------------------------------------------------------ VecEnv
    def filter_in_workers(self) -> None:
        """From now on each worker filters its block's steps together, in one
        :meth:`~safe_envs.control.CorrectiveControl.filter_batch` per step
        (:func:`safe_envs.wrappers.batched.step_filtered`; every env must be behind a
        :class:`~safe_envs.wrappers.SafetyFilter`). :class:`~safe_envs.wrappers.
        VecSafetyFilter` calls this; the results do not change."""
        self._step_command = "filtered_step"

    def step_async(self, actions: np.ndarray) -> None:
        for w, block in enumerate(self.blocks):
            self._send(w, self._step_command, [actions[i] for i in block])
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        try:
            results = [r for reply in self._gather() for r in reply]
        finally:
            self.waiting = False
        observations, rewards, dones, infos, reset_infos = zip(*results, strict=True)
        for i, reset_info in enumerate(reset_infos):
            if reset_info is not None:  # an env that did not reset keeps its last reset info
                self.reset_infos[i] = reset_info
        return (
            self._stack(observations),
            np.array(rewards, dtype=np.float32),
            np.array(dones, dtype=bool),
            list(infos),
        )

    def reset(self) -> VecEnvObs:
        for w, block in enumerate(self.blocks):
            self._send(w, "reset", [(self._seeds[i], self._options[i]) for i in block])
        results = [r for reply in self._gather() for r in reply]
        observations, infos = zip(*results, strict=True)
        self.reset_infos = list(infos)
        self._reset_seeds()
        self._reset_options()
        return self._stack(observations)

    def _stack(self, observations: Sequence[Any]) -> VecEnvObs:
        space = self.observation_space
        if isinstance(space, spaces.Dict):
            return {
                key: np.stack([np.asarray(o[key], dtype=sub.dtype) for o in observations])
                for key, sub in space.spaces.items()
            }
        return np.stack([np.asarray(o, dtype=space.dtype) for o in observations])

    def _per_env(self, command: str, payload: Any, indices: VecEnvIndices) -> list[Any]:
        """``command`` with ``payload`` for the envs at ``indices``, answers in their order."""
        chosen = list(self._get_indices(indices))
        by_worker: dict[int, list[int]] = {}
        for i in chosen:
            w, k = self._where[i]
            by_worker.setdefault(w, []).append(k)
        for w, local in by_worker.items():
            self._send(w, command, (local, payload))
        answers: dict[int, list[Any]] = {}
        error = None
        for w in by_worker:
            try:
                answers[w] = self._receive(w) or []
            except WorkerError as exc:
                error = error or exc
        if error is not None:
            raise error
        if command == "set_attr":
            return []
        position = {w: 0 for w in by_worker}
        out = []
        for i in chosen:
            w, _ = self._where[i]
            out.append(answers[w][position[w]])
            position[w] += 1
        return out

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        return self._per_env("env_method", (method_name, method_args, method_kwargs), indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        answers = self._per_env("has_attr", attr_name, indices)
        if not all(answers):
            raise AttributeError(f"the envs have no attribute {attr_name!r}")
        return self._per_env("get_attr", attr_name, indices)

    def has_attr(self, attr_name: str) -> bool:
        return all(self._per_env("has_attr", attr_name, None))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._per_env("set_attr", (attr_name, value), indices)

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        name = f"{wrapper_class.__module__}.{wrapper_class.__qualname__}"
        return self._per_env("is_wrapped", name, indices)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self._per_env("render", None, None)

    def close(self) -> None:
        if self.closed:
            return
        self._shutdown()

    def _shutdown(self) -> None:
        """Ask each worker to close its envs, and wait; a worker that does not exit in
        CLOSE_TIMEOUT is terminated. A pipe whose reply was still owed (a step interrupted by
        Ctrl-C) is not read again: the interrupt may have cut a message in half, and a read
        after that takes the rest for a length header and blocks."""
        self.closed = True
        deadline = time.monotonic() + CLOSE_TIMEOUT
        cut = set(self._pending)
        self._pending.clear()
        for remote in self.remotes:
            try:
                remote.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for w, remote in enumerate(self.remotes):
            if w in cut:
                continue
            try:
                if remote.poll(max(0.0, deadline - time.monotonic())):
                    remote.recv()
            except Exception:  # a reply cut by Ctrl-C: the worker goes anyway
                pass
        for process in self.processes:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.terminate()
                process.join(5.0)
        for remote in self.remotes:
            remote.close()


__all__ = [
    "DerivedSeeds",
    "ProcessVecEnv",
    "SeededDummyVecEnv",
    "WorkerError",
    "env_seeds",
    "spare_cores",
    "usable_cores",
    "worker_count",
]
