"""Which wrappers may sit between a safety filter and its env, and the check that the env
applies the action the filter made safe.

The filters' guarantee is about the input the env applies: at each sampling instant the
filter computes u_safe from the env's rows at the current state and hands the env the action
that applies it, held for one control period T_A (the sampled-time conditions of sec. 3.2.2,
(3.74) at the interval's end). A wrapper between the two that changes that action (clips,
rescales, discretizes, adds noise, repeats an old one) applies another input, and one that
steps the env several times per action holds it for several periods; either way the
guarantee is gone, and nothing says so. Such wrappers belong outside the filter, where they
change the policy's action before the filter sees it: ``RescaleAction(SafetyFilter(env),
-1, 1)``.

Two checks keep it so:

* at construction, :func:`check_stack` walks the wrappers from the env given to the filter
  down to ``env.unwrapped`` and refuses (``ValueError`` naming the wrapper and the fix) every
  wrapper known to change or repeat actions (:func:`action_change`);
* at every step, the filter tells the env the action it approved
  (``env.unwrapped.approve_action``), and the env's ``step`` refuses, before anything is
  simulated, an action that is not the approved one or a second step for one approval
  (:class:`ActionGuard`, :class:`UnapprovedActionError`). This catches what construction
  cannot see: a user's own wrapper that changes the action in ``step``.

An env that no filter has approved an action for steps as it always did.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np

#: deeper than any real wrapper stack; a chain this long is taken to be a loop
MAX_DEPTH = 64

#: wrappers (``module.qualname`` of the class or one of its bases) that step the env several
#: times per action, read from the installed sources; named, not imported (optional packages)
REPEATS_ACTIONS = frozenset(
    {
        "gymnasium.wrappers.stateful_action.RepeatAction",
        "gymnasium.wrappers.stateful_observation.MaxAndSkipObservation",
        "gymnasium.wrappers.atari_preprocessing.AtariPreprocessing",  # frame_skip
        "pettingzoo.utils.wrappers.frame_skip.FrameSkipV1",
        "pettingzoo.utils.wrappers.frame_skip.FrameSkipParallelV1",
        "supersuit.generic_wrappers.frame_skip.frame_skip_gym",
        "supersuit.generic_wrappers.frame_skip.StepAltWrapper",  # frame_skip_aec
        "supersuit.generic_wrappers.frame_skip.frame_skip_par",
        "stable_baselines3.common.atari_wrappers.MaxAndSkipEnv",
        "rl_zoo3.wrappers.FrameSkip",
    }
)

#: wrappers that change the actions stepped through them without being a
#: ``gymnasium.ActionWrapper`` (every one of which changes them: that is what it is for)
CHANGES_ACTIONS = frozenset(
    {
        "gymnasium.wrappers.array_conversion.ArrayConversion",  # JaxToNumpy, NumpyToTorch, ...
        "pettingzoo.utils.wrappers.clip_out_of_bounds.ClipOutOfBoundsWrapper",
        "pettingzoo.utils.wrappers.clip_out_of_bounds._ClipOutOfBoundsParallelWrapper",
        "pettingzoo.utils.wrappers.nan_noop.NanNoopV1",
        "pettingzoo.utils.wrappers.nan_noop.NanNoopParallelV1",
        "pettingzoo.utils.wrappers.nan_random.NanRandomV1",
        "pettingzoo.utils.wrappers.nan_random.NanRandomParallelV1",
        "pettingzoo.utils.wrappers.nan_zeros.NanZerosV1",
        "pettingzoo.utils.wrappers.nan_zeros.NanZerosParallelV1",
        "pettingzoo.utils.wrappers.pad_action_space.PadActionSpaceV1",
        "pettingzoo.utils.wrappers.pad_action_space.PadActionSpaceParallelV1",
        "pettingzoo.utils.wrappers.scale_action.ScaleActionV1",
        "pettingzoo.utils.wrappers.scale_action.ScaleActionParallelV1",
        "pettingzoo.utils.wrappers.sticky_action.StickyActionV1",
        "pettingzoo.utils.wrappers.sticky_action.StickyActionParallelV1",
        # action_lambda_v1 and what SuperSuit builds on it: clip_actions_v0,
        # scale_actions_v0, nan_noop_v0, nan_zeros_v0, pad_action_space_v0
        "supersuit.lambda_wrappers.action_lambda.aec_action_lambda",
        "supersuit.lambda_wrappers.action_lambda.gym_action_lambda",
        "stable_baselines3.common.atari_wrappers.StickyActionEnv",
        "rl_zoo3.wrappers.ActionNoiseWrapper",
        "rl_zoo3.wrappers.ActionSmoothingWrapper",
    }
)

#: SuperSuit's wrappers that apply a per-agent modifier (``modify_action`` among its hooks)
SUPERSUIT_MODIFIED = frozenset(
    {
        "supersuit.generic_wrappers.utils.shared_wrapper_util.shared_wrapper_gym",
        "supersuit.generic_wrappers.utils.shared_wrapper_util.shared_wrapper_aec",
        "supersuit.generic_wrappers.utils.shared_wrapper_util.shared_wrapper_parr",
    }
)
SUPERSUIT_IDENTITY = "supersuit.generic_wrappers.utils.base_modifier.BaseModifier"
#: SuperSuit's AEC wrappers apply ``_modify_action``; its observation lambda's is the identity
SUPERSUIT_AEC_BASE = "supersuit.utils.base_aec_wrapper.BaseWrapper"
SUPERSUIT_OBSERVATION_ACTION = (
    "supersuit.lambda_wrappers.observation_lambda.aec_observation_lambda._modify_action"
)

#: ``step`` methods (``module.qualname``) read in the installed sources and found to hand the
#: action on unchanged, once: bookkeeping, observation and reward wrappers. They only sharpen
#: the run-time error (the wrappers not in it are named as the suspects); the construction
#: check does not use them.
PASSES_ACTIONS = frozenset(
    {
        "gymnasium.core.Wrapper.step",
        "gymnasium.core.ObservationWrapper.step",
        "gymnasium.core.RewardWrapper.step",
        "gymnasium.wrappers.common.TimeLimit.step",
        "gymnasium.wrappers.common.OrderEnforcing.step",
        "gymnasium.wrappers.common.PassiveEnvChecker.step",
        "gymnasium.wrappers.common.RecordEpisodeStatistics.step",
        "gymnasium.wrappers.common.Autoreset.step",
        "gymnasium.wrappers.rendering.RecordVideo.step",
        "gymnasium.wrappers.rendering.RenderCollection.step",
        "gymnasium.wrappers.rendering.HumanRendering.step",
        "gymnasium.wrappers.stateful_observation.TimeAwareObservation.step",
        "gymnasium.wrappers.stateful_observation.FrameStackObservation.step",
        "gymnasium.wrappers.stateful_reward.NormalizeReward.step",
        "stable_baselines3.common.monitor.Monitor.step",
        "sb3_contrib.common.wrappers.time_feature.TimeFeatureWrapper.step",
        "safe_envs.wrappers.goal.GoalObservation.step",
        "rl_zoo3.gym_patches.PatchedTimeLimit.step",
        "pettingzoo.utils.wrappers.base.BaseWrapper.step",
        "pettingzoo.utils.wrappers.base_parallel.BaseParallelWrapper.step",
        "pettingzoo.utils.wrappers.order_enforcing.OrderEnforcingWrapper.step",
        "pettingzoo.utils.conversions.aec_to_parallel_wrapper.step",
        "pettingzoo.utils.conversions.parallel_to_aec_wrapper.step",
        "pettingzoo.utils.wrappers.assert_out_of_bounds.AssertOutOfBoundsWrapper.step",
        "pettingzoo.utils.wrappers.agent_indicator.AgentIndicatorParallelV1.step",
        "pettingzoo.utils.wrappers.black_death.BlackDeathParallelV4.step",
        "pettingzoo.utils.wrappers.clip_reward.ClipRewardV1.step",
        "pettingzoo.utils.wrappers.clip_reward.ClipRewardParallelV1.step",
        "pettingzoo.utils.wrappers.color_reduction.ColorReductionObservationParallelV1.step",
        "pettingzoo.utils.wrappers.delay_observation.DelayObservationV1.step",
        "pettingzoo.utils.wrappers.delay_observation.DelayObservationParallelV1.step",
        "pettingzoo.utils.wrappers.dtype.DtypeObservationParallelV1.step",
        "pettingzoo.utils.wrappers.flatten.FlattenObservationParallelV1.step",
        "pettingzoo.utils.wrappers.frame_stack._FrameStackAEC.step",
        "pettingzoo.utils.wrappers.frame_stack._FrameStackParallel.step",
        "pettingzoo.utils.wrappers.max_observation.MaxObservationV1.step",
        "pettingzoo.utils.wrappers.max_observation.MaxObservationParallelV1.step",
        "pettingzoo.utils.wrappers.multi_episode_env.MultiEpisodeEnv.step",
        "pettingzoo.utils.wrappers.multi_episode_parallel_env.MultiEpisodeParallelEnv.step",
        "pettingzoo.utils.wrappers.record_video_parallel.RecordVideoParallel.step",
        "supersuit.lambda_wrappers.observation_lambda.gym_observation_lambda.step",
        "supersuit.lambda_wrappers.reward_lambda.aec_reward_lambda.step",
        "supersuit.lambda_wrappers.reward_lambda.gym_reward_lambda.step",
        "supersuit.multiagent_wrappers.black_death.black_death_par.step",
    }
)

#: wrapper classes by the name users make them with (SuperSuit's functions, PettingZoo's
#: factories that return a private class)
DISPLAY_NAMES = {
    "supersuit.generic_wrappers.frame_skip.frame_skip_gym": "frame_skip_v0",
    "supersuit.generic_wrappers.frame_skip.frame_skip_aec": "frame_skip_v0",
    "supersuit.generic_wrappers.frame_skip.frame_skip_par": "frame_skip_v0",
    "supersuit.multiagent_wrappers.black_death.black_death_par": "black_death_v3",
    "pettingzoo.utils.wrappers.clip_out_of_bounds._ClipOutOfBoundsParallelWrapper": (
        "ClipOutOfBoundsWrapper"
    ),
    "pettingzoo.utils.wrappers.frame_stack._FrameStackAEC": "FrameStackV3",
    "pettingzoo.utils.wrappers.frame_stack._FrameStackParallel": "FrameStackV3",
}


class UnapprovedActionError(RuntimeError):
    """An env behind a safety filter was stepped with an action the filter did not approve
    (a wrapper between them changed it), or twice for one approval (a wrapper repeated it,
    or the env was stepped around the filter). Raised before anything is simulated."""


def qualified_name(obj: Any) -> str:
    """``module.qualname`` of a class or function."""
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _names(layer: Any) -> set[str]:
    return {qualified_name(cls) for cls in type(layer).__mro__}


def _definition(layer: Any, method: str) -> str | None:
    """``module.qualname`` of the ``method`` that ``layer`` runs (None: an instance
    attribute, or no such method)."""
    if method in getattr(layer, "__dict__", {}):
        return None
    for cls in type(layer).__mro__:
        if method in vars(cls):
            return qualified_name(vars(cls)[method])
    return None


def _own(layer: Any, name: str) -> Any:
    """``layer``'s own attribute ``name`` (None if it has none): PettingZoo's wrappers hand
    unknown attributes down to the env they wrap, so ``getattr`` would find an inner one."""
    return getattr(layer, "__dict__", {}).get(name)


def inner(layer: Any) -> Any | None:
    """The env that wrapper ``layer`` steps: ``.env`` (Gymnasium, PettingZoo, SuperSuit
    wrappers, ``parallel_to_aec``) or ``.aec_env`` (``aec_to_parallel``); None for an env."""
    for attribute in ("env", "aec_env"):
        wrapped = _own(layer, attribute)
        if wrapped is not None and wrapped is not layer:
            return wrapped
    return None


def layers(env: Any) -> list[Any]:
    """The wrappers from ``env`` (included) down to ``env.unwrapped`` (excluded)."""
    base = env.unwrapped
    found: list[Any] = []
    layer = env
    while layer is not base and layer is not None:
        if len(found) == MAX_DEPTH:
            raise ValueError(f"the wrapper stack of {type(base).__name__} is a loop")
        found.append(layer)
        layer = inner(layer)
    return found


def display_name(layer: Any) -> str:
    """The name a user knows the wrapper by: the class name, or for SuperSuit's function
    wrappers the function that built it (``clip_actions_v0``, ``sticky_actions_v0``)."""
    change_action = _own(layer, "change_action_fn")
    built_by = change_action or _modifier(layer)
    if built_by is not None:
        name = qualified_name(built_by)
        if name.startswith("supersuit.") and ".<locals>." in name:
            return name.split(".<locals>.")[0].rsplit(".", 1)[-1]
        if change_action is not None:
            return "action_lambda_v1"
    return DISPLAY_NAMES.get(qualified_name(type(layer)), type(layer).__name__)


def _modifier(layer: Any) -> type | None:
    if not _names(layer) & SUPERSUIT_MODIFIED:
        return None
    modifier = _own(layer, "modifier_class")
    if modifier is None and _own(layer, "modifier") is not None:
        modifier = type(_own(layer, "modifier"))
    return modifier


def action_change(layer: Any) -> str | None:
    """What wrapper ``layer`` does to the actions stepped through it, if anything:
    ``"changes"`` (a ``gymnasium.ActionWrapper``, one of :data:`CHANGES_ACTIONS`, a SuperSuit
    wrapper whose modifier has its own ``modify_action``), ``"repeats"`` (one of
    :data:`REPEATS_ACTIONS`), or None. The safety filters themselves are None: a filter inside
    another hands the env its own approved action."""
    from .safety_filter import SafetyFilter
    from .shared_safety_filter import SharedSafetyFilter

    if isinstance(layer, SafetyFilter | SharedSafetyFilter):
        return None
    names = _names(layer)
    if names & REPEATS_ACTIONS:
        return "repeats"
    if isinstance(layer, gym.ActionWrapper) or names & CHANGES_ACTIONS:
        return "changes"
    modifier = _modifier(layer)
    if modifier is not None:
        for cls in modifier.__mro__:
            if "modify_action" in vars(cls):
                return None if qualified_name(cls) == SUPERSUIT_IDENTITY else "changes"
    return None


def passes_actions(layer: Any) -> bool:
    """Whether ``layer`` is known to hand each action on unchanged, once: its ``step`` is one
    of :data:`PASSES_ACTIONS`, or it is a SuperSuit wrapper whose action hook is the identity
    (a modifier without its own ``modify_action``, an observation lambda)."""
    if action_change(layer) is not None:
        return False
    if _modifier(layer) is not None:
        return True  # action_change found the identity modify_action
    if SUPERSUIT_AEC_BASE in _names(layer):
        return _definition(layer, "_modify_action") == SUPERSUIT_OBSERVATION_ACTION
    return _definition(layer, "step") in PASSES_ACTIONS


@dataclass(frozen=True)
class FilterStack:
    """A filter's view of the wrappers between it and its env, for the run-time errors."""

    #: ``"SafetyFilter"`` / ``"SharedSafetyFilter"``
    filter_name: str
    #: the env's class name
    env_name: str
    #: the wrappers between filter and env, outermost first (display names)
    between: tuple[str, ...]
    #: those of them not known to pass actions through (:func:`passes_actions`)
    suspects: tuple[str, ...]

    def _where(self) -> str:
        if not self.between:
            return f"nothing sits between {self.filter_name} and {self.env_name}"
        where = f"between {self.filter_name} and {self.env_name}: {', '.join(self.between)}"
        if self.suspects:
            where += f"; not known to pass actions through: {', '.join(self.suspects)}"
        return where

    def changed(self) -> str:
        """The error for a step with another action than the approved one."""
        culprit = self.suspects[0] if self.suspects else "Wrapper"
        return (
            f"{self.filter_name}: {self.env_name} was stepped with another action than the "
            f"one the filter made safe, so a wrapper between them changed it ({self._where()});"
            f" it was not simulated. Put action-changing wrappers outside the filter: "
            f"{culprit}({self.filter_name}(env), ...)"
        )

    def repeated(self) -> str:
        """The error for a step without a new approved action."""
        culprit = self.suspects[0] if self.suspects else "Wrapper"
        return (
            f"{self.filter_name}: {self.env_name} was stepped again without a new action from "
            f"the filter (its guarantee is for one control period per action it made safe), so "
            f"a wrapper between them repeats actions or the env is stepped around the filter "
            f"({self._where()}); this step was not simulated. Put repeating wrappers outside "
            f"the filter: {culprit}({self.filter_name}(env), ...), and step the env only "
            f"through the filter (or make a new env)"
        )


def check_stack(env: Any, filter_name: str) -> FilterStack:
    """Refuse the wrappers between a filter and its env that change or repeat actions.

    ``env`` is what the filter wraps; every layer down to ``env.unwrapped`` is checked with
    :func:`action_change`. ValueError naming the first such wrapper (outermost first) and the
    fix; otherwise the :class:`FilterStack` for the run-time errors.
    """
    stack = layers(env)
    for layer in stack:
        change = action_change(layer)
        if change is None:
            continue
        name = display_name(layer)
        what = (
            "changes the actions the filter made safe"
            if change == "changes"
            else "steps the env several times per action the filter made safe (the "
            "guarantee is for one control period)"
        )
        raise ValueError(
            f"{filter_name}: {name} sits between the filter and the env and {what}; put it "
            f"outside the filter: {name}({filter_name}(env), ...)"
        )
    base = env.unwrapped
    names = tuple(display_name(layer) for layer in stack)
    suspects = tuple(display_name(layer) for layer in stack if not passes_actions(layer))
    return FilterStack(filter_name, type(base).__name__, names, suspects)


#: an action's bytes, dtype and shape
_Snapshot = tuple[bytes, np.dtype, tuple[int, ...]]


class ActionGuard:
    """The action a filter approved for its env's next step (the run-time check).

    :meth:`approve` keeps a snapshot of the action (its bytes: a wrapper that changes the
    array in place is caught too); :meth:`admit`, called by the env's ``step`` before it
    simulates anything, compares exactly and consumes the approval. A wrapper that hands the
    action on, whether the same array, a copy or a list of the same numbers, gives identical
    values. Cost per step: a bytes copy and comparison per array (about 1 us per agent).
    """

    __slots__ = ("_approved", "_pending", "_stack")

    def __init__(self) -> None:
        self._approved: _Snapshot | dict[Any, _Snapshot] | None = None
        self._pending = False
        self._stack: FilterStack | None = None

    def approve(self, action: Any, stack: FilterStack) -> None:
        """``action`` (an array, or a dict agent -> array) is the next step's."""
        if isinstance(action, Mapping):
            self._approved = {key: _snapshot(value) for key, value in action.items()}
        else:
            self._approved = _snapshot(action)
        self._pending = True
        self._stack = stack

    def admit(self, action: Any) -> None:
        """UnapprovedActionError unless ``action`` is the approved one, once."""
        if not self._pending:
            # (admit is asked only after a first approval, which set the stack)
            raise UnapprovedActionError(cast(FilterStack, self._stack).repeated())
        self._pending = False
        approved = self._approved
        if isinstance(approved, dict):
            same = (
                isinstance(action, Mapping)
                and action.keys() == approved.keys()
                and all(_matches(approved[key], value) for key, value in action.items())
            )
        else:
            same = not isinstance(action, Mapping) and _matches(cast(_Snapshot, approved), action)
        if not same:
            raise UnapprovedActionError(cast(FilterStack, self._stack).changed())


def _snapshot(value: Any) -> _Snapshot:
    """The bytes, dtype and shape of an action (a copy: later changes in place are seen)."""
    array = value if type(value) is np.ndarray else np.asarray(value)
    return array.tobytes(), array.dtype, array.shape


def _matches(snapshot: _Snapshot, value: Any) -> bool:
    """``value`` has the snapshot's numbers: the same bytes (the usual case, cheap), or
    else the same values (a list, another dtype holding them exactly, -0.0 for 0.0)."""
    data, dtype, shape = snapshot
    if type(value) is np.ndarray and value.dtype == dtype and value.shape == shape:
        if value.tobytes() == data:
            return True
    try:
        return bool(np.array_equal(np.frombuffer(data, dtype).reshape(shape), value))
    except (TypeError, ValueError):  # not comparable as numbers: not the approved action
        return False
