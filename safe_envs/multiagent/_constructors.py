"""The module-level constructors every PettingZoo env module offers."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec, wrappers


def pettingzoo_constructors(env_class: type[ParallelEnv]) -> tuple[Callable, Callable, Callable]:
    """``(parallel_env, raw_env, env)`` for ``env_class``, as PettingZoo's own modules have:
    the ParallelEnv, its AEC form, and the AEC form with the order-enforcing wrapper."""

    def parallel_env(**kwargs: Any) -> ParallelEnv:
        return env_class(**kwargs)

    def raw_env(**kwargs: Any) -> Any:
        return parallel_to_aec(parallel_env(**kwargs))

    def env(**kwargs: Any) -> Any:
        return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))

    name = env_class.metadata.get("name", env_class.__name__)
    parallel_env.__doc__ = f"{name} as a PettingZoo ParallelEnv (keyword arguments: the class's)."
    raw_env.__doc__ = f"{name} in AEC form, without PettingZoo's checking wrappers."
    env.__doc__ = f"{name} in AEC form with PettingZoo's usual wrappers (order enforcing)."
    # what the workflow reads the task's defaults from (a function takes any attribute)
    parallel_env.env_class = env_class  # type: ignore[attr-defined]
    return parallel_env, raw_env, env
