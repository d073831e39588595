"""The loop a worker process of :class:`~safe_envs.agents.vector.ProcessVecEnv` runs.

One worker holds a block of envs and steps them one after another; the parent talks to it
over one pipe, one message per vector step. This module imports neither stable-baselines3
nor torch (a worker that only steps envs has no use for them: importing torch costs seconds
and about 200 MB per process); the parent sends the env factories pickled with cloudpickle.

Requests are ``(command, data)``; every reply is ``(True, result)`` or, when the command
raised, ``(False, (exception type name, message, formatted traceback))``, so that an env's
error reaches the parent with its traceback instead of ending the worker silently.
"""

from __future__ import annotations

import signal
import sys
import traceback
from multiprocessing.connection import Connection
from typing import Any

import cloudpickle
import gymnasium as gym


def is_wrapped(env: gym.Env, class_name: str) -> bool:
    """Whether a wrapper of class ``class_name`` (``module.qualname``, the class or one of its
    bases) is around ``env``, ``env`` included. By name: the parent asks for SB3's Monitor,
    and unpickling that class would import SB3 and torch here."""
    layer = env
    while True:
        if any(f"{c.__module__}.{c.__qualname__}" == class_name for c in type(layer).__mro__):
            return True
        if not isinstance(layer, gym.Wrapper):
            return False
        layer = layer.env


def step_and_reset(env: gym.Env, action: Any) -> tuple[Any, float, bool, dict, dict | None]:
    """One step in SB3's VecEnv convention: ``done`` is terminated or truncated,
    ``info["TimeLimit.truncated"]`` marks a time limit, and an episode that ends is reset at
    once, its last observation kept in ``info["terminal_observation"]``; the reset's info is
    returned apart (None when there was no reset)."""
    observation, reward, terminated, truncated, info = env.step(action)
    done = bool(terminated or truncated)
    info["TimeLimit.truncated"] = bool(truncated and not terminated)
    reset_info = None
    if done:
        info["terminal_observation"] = observation
        observation, reset_info = env.reset()
    return observation, float(reward), done, info, reset_info


def run(remote: Connection, parent_remote: Connection, factories: bytes) -> None:
    """Build the envs from the pickled list of factories, then answer requests until
    ``close`` (or until the parent goes away)."""
    parent_remote.close()
    # Ctrl-C in a terminal reaches the whole process group; the parent stops the workers
    # itself (after saving what it has), so a worker must not die under it on SIGINT.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    envs: list[gym.Env] = []
    try:
        envs = [factory() for factory in cloudpickle.loads(factories)]
        _one_torch_thread()
        remote.send((True, (envs[0].observation_space, envs[0].action_space)))
    except BaseException as error:  # reported to the parent, which raises
        _send_error(remote, error)
        _close_all(envs)
        remote.close()
        return
    while True:
        try:
            command, data = remote.recv()
        except (EOFError, OSError):  # the parent is gone
            break
        if command == "close":
            _close_all(envs)
            remote.send((True, None))
            break
        try:
            remote.send((True, _answer(envs, command, data)))
        except (BrokenPipeError, OSError):
            break
        except BaseException as error:  # reported to the parent
            _send_error(remote, error)
    remote.close()


def _answer(envs: list[gym.Env], command: str, data: Any) -> Any:
    if command == "step":
        # The reset info of an env that did not reset is None; the parent keeps the last
        # one, as SB3's vector envs do.
        return [step_and_reset(env, action) for env, action in zip(envs, data, strict=True)]
    if command == "filtered_step":
        # (safe_envs.wrappers imports neither SB3 nor torch)
        from ..wrappers.batched import safety_filter_of, step_filtered

        step_filtered([safety_filter_of(env, "VecSafetyFilter") for env in envs], data)
        return [step_and_reset(env, action) for env, action in zip(envs, data, strict=True)]
    if command == "reset":
        out = []
        for env, (seed, options) in zip(envs, data, strict=True):
            out.append(env.reset(seed=seed, **({"options": options} if options else {})))
        return out
    local, payload = data
    chosen = [envs[i] for i in local]
    if command == "env_method":
        name, args, kwargs = payload
        return [env.get_wrapper_attr(name)(*args, **kwargs) for env in chosen]
    if command == "get_attr":
        return [env.get_wrapper_attr(payload) for env in chosen]
    if command == "has_attr":
        return [_has_attr(env, payload) for env in chosen]
    if command == "set_attr":
        name, value = payload
        for env in chosen:
            setattr(env, name, value)
        return None
    if command == "is_wrapped":
        return [is_wrapped(env, payload) for env in chosen]
    if command == "render":
        return [env.render() for env in chosen]
    raise ValueError(f"unknown worker command {command!r}")


def _has_attr(env: gym.Env, name: str) -> bool:
    try:
        env.get_wrapper_attr(name)
    except AttributeError:
        return False
    return True


def _one_torch_thread() -> None:
    """An env that imported torch computes with one thread: the worker shares the cores with
    the other workers and the learner."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _send_error(remote: Connection, error: BaseException) -> None:
    text = "".join(traceback.format_exception(error))
    try:
        remote.send((False, (type(error).__name__, str(error), text)))
    except (BrokenPipeError, OSError):
        pass


def _close_all(envs: list[gym.Env]) -> None:
    for env in envs:
        try:
            env.close()
        except Exception:  # closing the others matters more
            pass


__all__ = ["is_wrapped", "run", "step_and_reset"]
