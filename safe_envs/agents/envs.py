"""Every env the workflow knows, by one id, bare or behind a safety filter.

Single-agent ids are the Gymnasium ids registered on ``import safe_envs``; the multi-agent
PettingZoo envs get ids of the same shape (``safe_envs/swarm_v0``, ``safe_envs/dual_arm_v0``)
so that the CLI, training and evaluation take one kind of name. ``filter`` is ``"none"``
(the bare env), ``"invariance"`` (sampled-time invariance control, sec. 3.2.2) or ``"cbf"``
(sec. 3.3); multi-agent envs get :class:`~safe_envs.wrappers.SharedSafetyFilter` with
``sharing`` (distributed by default, Theorem 5.1).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym

if TYPE_CHECKING:
    from pettingzoo import ParallelEnv

from .._registration import ENVS

#: id -> module with ``parallel_env(**kwargs)``
MULTIAGENT_ENVS = {
    "safe_envs/swarm_v0": "safe_envs.multiagent.swarm_v0",
    "safe_envs/dual_arm_v0": "safe_envs.multiagent.dual_arm_v0",
}
FILTERS = ("none", "invariance", "cbf")
SHARING = ("distributed", "centralized", "independent")


def env_ids() -> tuple[str, ...]:
    """Every id :func:`make_env` takes: the Gymnasium ids, then the multi-agent ones."""
    return (*ENVS, *MULTIAGENT_ENVS)


def check_env_id(env_id: str) -> str:
    """The full id for ``env_id`` (the ``safe_envs/`` prefix may be left out), or a
    ValueError listing the valid ids."""
    name = str(env_id)
    full = name if name.startswith("safe_envs/") else f"safe_envs/{name}"
    if full not in env_ids():
        raise ValueError(f"unknown env {env_id!r}; choose from {', '.join(env_ids())}")
    return full


def env_name(env_id: str) -> str:
    """The id without its ``safe_envs/`` prefix (for directory names)."""
    return check_env_id(env_id).split("/")[-1]


def check_filter(name: str) -> str:
    """``name`` if it is one of :data:`FILTERS`; ValueError with the choices otherwise."""
    if name not in FILTERS:
        raise ValueError(f"unknown filter {name!r}; choose from {', '.join(FILTERS)}")
    return name


def task_definition(env_id: str) -> dict[str, Any]:
    """What defines the task of ``env_id`` when it is built with no keywords: its class,
    the keyword defaults of its constructor (reward weights, tolerances, ...) and, for a
    Gymnasium env, the registration's keywords and horizon. A change to any of them can
    change what a learner reaches, so a recorded result names the definition it ran on."""
    import inspect

    env_id = check_env_id(env_id)
    if env_id in MULTIAGENT_ENVS:
        env_class = importlib.import_module(MULTIAGENT_ENVS[env_id]).parallel_env.env_class
        registered: dict[str, Any] = {}
    else:
        spec = gym.spec(env_id)
        # (the package registers its envs by entry-point string)
        env_class = gym.envs.registration.load_env_creator(cast(str, spec.entry_point))
        registered = {"kwargs": dict(spec.kwargs), "max_episode_steps": spec.max_episode_steps}
    defaults = {
        name: parameter.default
        for name, parameter in inspect.signature(env_class).parameters.items()
        if parameter.default is not inspect.Parameter.empty and name != "render_mode"
    }
    return {
        "class": f"{env_class.__module__}.{env_class.__qualname__}",
        **registered,
        "defaults": defaults,
    }


def is_multiagent(env_id: str) -> bool:
    """Whether ``env_id`` is a PettingZoo env (trained with parameter sharing)."""
    return check_env_id(env_id) in MULTIAGENT_ENVS


def make_env(
    env_id: str,
    filter_name: str = "none",
    env_kwargs: Mapping[str, Any] | None = None,
    filter_kwargs: Mapping[str, Any] | None = None,
    render_mode: str | None = None,
    goal_observation: bool = False,
    goal_reward: bool = False,
) -> gym.Env | ParallelEnv:
    """The env ``env_id`` behind the filter ``filter_name``: a Gymnasium env (single-agent
    ids, with their registered time limit) or a PettingZoo ParallelEnv (multi-agent ids).

    ``filter_kwargs`` go to :class:`~safe_envs.wrappers.SafetyFilter` /
    :class:`~safe_envs.wrappers.SharedSafetyFilter` (for the latter ``sharing`` among them);
    wall-clock filter times are left out of the infos so that a seed fixes them exactly.
    ``goal_observation``: a :class:`~safe_envs.wrappers.GoalObservation` outside the filter
    (Dict observations for goal-conditioned policies and HER; single-agent envs with the goal
    interface), with ``goal_reward`` its ``reward="goal"`` (the reward HER relabels with).
    """
    env_id = check_env_id(env_id)
    check_filter(filter_name)
    if not isinstance(goal_observation, bool) or not isinstance(goal_reward, bool):
        raise ValueError("goal_observation and goal_reward must be true or false")
    if goal_reward and not goal_observation:
        raise ValueError("goal_reward needs goal_observation")
    if goal_observation and env_id in MULTIAGENT_ENVS:
        raise ValueError(
            f"goal-conditioned observations (GoalObservation, HER) are for single-agent envs, "
            f"not {env_id}"
        )
    kwargs = dict(env_kwargs or {})
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    options = dict(filter_kwargs or {})
    if filter_name == "none" and options:
        raise ValueError(f"filter options {sorted(options)} need a filter (invariance or cbf)")
    options.setdefault("record_time", False)
    if env_id in MULTIAGENT_ENVS:
        from ..wrappers import SharedSafetyFilter

        sharing = options.pop("sharing", "distributed")
        if sharing not in SHARING:
            raise ValueError(f"unknown sharing {sharing!r}; choose from {', '.join(SHARING)}")
        module = importlib.import_module(MULTIAGENT_ENVS[env_id])
        env = _construct(env_id, module.parallel_env, kwargs)
        if filter_name == "none":
            return env
        options.update(method=filter_name, sharing=sharing)
        return _construct("SharedSafetyFilter", SharedSafetyFilter, options, env, is_filter=True)
    env = _construct(env_id, gym.make, kwargs, env_id)
    if filter_name != "none":
        from ..wrappers import SafetyFilter

        options["method"] = filter_name
        env = _construct("SafetyFilter", SafetyFilter, options, env, is_filter=True)
    if not goal_observation:
        return env
    from ..wrappers import GoalObservation

    try:
        return GoalObservation(env, reward="goal" if goal_reward else "env")
    except ValueError as error:
        env.close()
        raise ValueError(f"{env_id}: {error}") from None


def _construct(
    name: str,
    factory: Callable[..., Any],
    kwargs: dict[str, Any],
    *args: Any,
    is_filter: bool = False,
) -> Any:
    """``factory(*args, **kwargs)``; a bad keyword becomes a ValueError naming ``name``.

    For a filter (``is_filter``) the env is closed when its filter cannot be built."""
    try:
        return factory(*args, **kwargs)
    except TypeError as error:
        if is_filter:
            args[0].close()
            raise ValueError(f"{name}: {error}") from None
        if "argument" not in str(error):
            raise
        raise ValueError(f"{name}: {error} (env kwargs given: {sorted(kwargs)})") from None
    except ValueError:
        if is_filter:
            args[0].close()
        raise
