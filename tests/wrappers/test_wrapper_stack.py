"""Wrapper stacks around SafetyFilter: action wrappers go outside the filter (docs/workflow.md,
"Wrapper stacks: inside or outside the filter").

Inside, a wrapper that changes or repeats the action the filter made safe is refused at
construction (safe_envs.wrappers.stack.check_stack) or, where construction cannot see it (a
user's own wrapper), at the first step, before anything is simulated (ActionGuard). Outside,
every Gymnasium action wrapper keeps the guarantee; the same wrapper inside, with both checks
switched off (what the filter did before), violates the constraints.
"""

from __future__ import annotations

import ast
import copy
import importlib.util
import pickle
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import wrappers as W
from stable_baselines3.common.monitor import Monitor

import safe_envs  # noqa: F401
from safe_envs.wrappers import SafetyFilter, stack
from safe_envs.wrappers import safety_filter as safety_filter_module

POINT_MASS = "safe_envs/SafePointMass-v0"
CART_POLE = "safe_envs/SafeCartPole-v0"


class CostCounter(gym.Wrapper):
    """Sums ``info["cost"]`` over every step of the env (a pass-through of the user's own)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.cost = 0
        self.steps = 0

    def step(self, action):
        result = self.env.step(action)
        self.cost += result[4]["cost"]
        self.steps += 1
        return result


class Tripled(gym.ActionWrapper):
    """A user's own ActionWrapper."""

    def action(self, action):
        return 3.0 * np.asarray(action)


#: every Gymnasium action wrapper that applies to a Box action space (and a user's
#: ActionWrapper), each with the env in which, inside the filter, it was measured to violate
ACTION_WRAPPERS = {
    "ClipAction": (POINT_MASS, lambda env: W.ClipAction(env)),
    "RescaleAction": (CART_POLE, lambda env: W.RescaleAction(env, -0.5, 0.5)),
    "TransformAction": (
        CART_POLE,
        lambda env: W.TransformAction(env, lambda a: 1.5 * a, env.action_space),
    ),
    "DiscretizeAction": (POINT_MASS, lambda env: W.DiscretizeAction(env, 3, multidiscrete=True)),
    "StickyAction": (POINT_MASS, lambda env: W.StickyAction(env, repeat_action_probability=0.9)),
    "RepeatAction": (POINT_MASS, lambda env: W.RepeatAction(env, 4)),
    "MaxAndSkipObservation": (POINT_MASS, lambda env: W.MaxAndSkipObservation(env, skip=4)),
    "Tripled": (CART_POLE, Tripled),
}


@pytest.fixture
def opened():
    """``opened(env)`` -> env, closed at teardown."""
    envs: list = []

    def _opened(env):
        envs.append(env)
        return env

    yield _opened
    for env in envs:
        env.close()


def saturated_run(env, counter: CostCounter, steps: int = 500, seed: int = 0) -> int:
    """Saturated actions (each component at a bound of the policy's action space, signs
    redrawn every 50 steps), resetting at episode ends; the cost over every env step."""
    rng = np.random.default_rng(seed)
    space = env.action_space
    if isinstance(space, gym.spaces.Box) and not np.isfinite(space.high).all():
        space = env.unwrapped.action_space  # ClipAction's own space is unbounded
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for k in range(steps):
        if k % 50 == 0:
            upper = rng.choice([False, True], space.shape)
        if isinstance(space, gym.spaces.MultiDiscrete):
            action = np.where(upper, space.nvec - 1, 0)
        else:
            action = np.where(upper, space.high, space.low).astype(space.dtype)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return counter.cost


@pytest.mark.parametrize("name", list(ACTION_WRAPPERS))
def test_an_action_wrapper_inside_the_filter_is_refused_with_its_name(name, opened):
    env_id, wrap = ACTION_WRAPPERS[name]
    env = opened(wrap(gym.make(env_id)))
    with pytest.raises(ValueError, match=rf"^SafetyFilter: {name} sits between the filter") as e:
        SafetyFilter(env)
    assert f"put it outside the filter: {name}(SafetyFilter(env), ...)" in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("name", list(ACTION_WRAPPERS))
def test_an_action_wrapper_outside_the_filter_keeps_the_guarantee(name, opened, monkeypatch):
    """Outside: 0 violations under saturated actions. Inside with the checks switched off
    (the filter before this test), the same run violates: the scenario is real."""
    env_id, wrap = ACTION_WRAPPERS[name]
    counter = CostCounter(gym.make(env_id))
    outside = opened(wrap(SafetyFilter(counter)))
    assert saturated_run(outside, counter) == 0

    monkeypatch.setattr(
        safety_filter_module, "check_stack", lambda env, name: stack.FilterStack(name, "", (), ())
    )
    monkeypatch.setattr(stack.ActionGuard, "admit", lambda self, action: None)
    unguarded = CostCounter(gym.make(env_id))
    inside = opened(SafetyFilter(wrap(unguarded)))
    assert saturated_run(inside, unguarded) > 0


def test_the_issue_cases_are_refused_and_their_fix_is_safe(opened):
    """The two stacks of issue 23: each refused as it was written, safe the other way round."""
    for env_id, wrap in (
        (POINT_MASS, W.ClipAction),
        (CART_POLE, lambda env: W.RescaleAction(env, -0.5, 0.5)),
    ):
        with pytest.raises(ValueError, match="sits between the filter and the env"):
            SafetyFilter(opened(wrap(gym.make(env_id))))
        counter = CostCounter(gym.make(env_id))
        assert saturated_run(opened(wrap(SafetyFilter(counter))), counter) == 0


#: bookkeeping, observation and reward wrappers: allowed inside the filter
PASS_THROUGH = {
    "TimeLimit": lambda env: W.TimeLimit(env, 50),
    "OrderEnforcing": W.OrderEnforcing,
    "PassiveEnvChecker": W.PassiveEnvChecker,
    "Monitor": Monitor,
    "RecordEpisodeStatistics": W.RecordEpisodeStatistics,
    "Autoreset": W.Autoreset,
    "TransformObservation": lambda env: W.TransformObservation(
        env, lambda o: 2.0 * o, env.observation_space
    ),
    "DtypeObservation": lambda env: W.DtypeObservation(env, np.float64),
    "FrameStackObservation": lambda env: W.FrameStackObservation(env, 2),
    "TimeAwareObservation": W.TimeAwareObservation,
    "ClipReward": lambda env: W.ClipReward(env, -1.0, 1.0),
    "NormalizeReward": W.NormalizeReward,
    "CostCounter": CostCounter,
}


@pytest.mark.parametrize("name", list(PASS_THROUGH))
def test_pass_through_wrappers_inside_the_filter_keep_working(name, opened):
    counter = CostCounter(gym.make(POINT_MASS))
    env = opened(SafetyFilter(PASS_THROUGH[name](counter)))
    assert saturated_run(env, counter, steps=120) == 0
    assert counter.steps == 120


def test_the_default_gym_make_stack_and_rendering_wrappers_keep_working(opened):
    env = opened(SafetyFilter(gym.make(POINT_MASS, render_mode="rgb_array_list")))
    names = [type(layer).__name__ for layer in stack.layers(env.env)]
    assert names == ["RenderCollection", "TimeLimit", "OrderEnforcing", "PassiveEnvChecker"]
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    assert len(env.render()) == 4  # the reset's frame and one per step


def test_a_filter_inside_a_filter_is_no_action_changing_wrapper(opened):
    counter = CostCounter(gym.make(CART_POLE))
    env = opened(SafetyFilter(SafetyFilter(counter), method="cbf"))
    assert saturated_run(env, counter, steps=200) == 0


class Doubled(gym.Wrapper):
    """A user's wrapper that changes the action in ``step`` (no ActionWrapper)."""

    def step(self, action):
        return self.env.step(2.0 * action)


class ClippedInPlace(gym.Wrapper):
    """Changes the very array it was given, and hands that on."""

    def step(self, action):
        np.clip(action, -0.5, 0.5, out=action)
        return self.env.step(action)


class SteppedTwice(gym.Wrapper):
    """A user's own frame skip."""

    def step(self, action):
        self.env.step(action)
        return self.env.step(action)


def state_of(base) -> tuple:
    return (
        base.constraint_values().copy(),
        np.array(base._observation()),
        len(base.__dict__["_history"].actions),
    )


def assert_same_state(a: tuple, b: tuple) -> None:
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]


@pytest.mark.parametrize("wrapper", [Doubled, ClippedInPlace])
def test_a_users_wrapper_that_changes_the_action_is_refused_before_the_physics_moves(
    wrapper, opened
):
    env = opened(SafetyFilter(wrapper(gym.make(POINT_MASS))))
    env.reset(seed=0)
    before = state_of(env.unwrapped)
    with pytest.raises(stack.UnapprovedActionError) as e:
        env.step(np.ones(2))  # saturated: the safe action is not inside [-0.5, 0.5]
    message = str(e.value)
    assert message.startswith("SafetyFilter: SafePointMassEnv was stepped with another action")
    assert f"between SafetyFilter and SafePointMassEnv: {wrapper.__name__}, TimeLimit" in message
    assert f"not known to pass actions through: {wrapper.__name__}" in message
    assert f"{wrapper.__name__}(SafetyFilter(env), ...)" in message
    assert "\n" not in message
    assert_same_state(state_of(env.unwrapped), before)


def test_a_users_wrapper_that_steps_twice_is_refused_before_the_second_step(opened):
    env = opened(SafetyFilter(SteppedTwice(gym.make(POINT_MASS))))
    reference = opened(SafetyFilter(gym.make(POINT_MASS)))
    env.reset(seed=0)
    reference.reset(seed=0)
    with pytest.raises(stack.UnapprovedActionError, match="stepped again without a new action"):
        env.step(np.ones(2))
    reference.step(np.ones(2))  # only the approved step was simulated
    assert_same_state(state_of(env.unwrapped), state_of(reference.unwrapped))


def test_stepping_the_env_around_its_filter_is_refused(opened):
    filtered = opened(SafetyFilter(gym.make(POINT_MASS)))
    filtered.reset(seed=0)
    filtered.step(np.ones(2))
    before = state_of(filtered.unwrapped)
    with pytest.raises(stack.UnapprovedActionError, match="stepped around the filter"):
        filtered.env.step(np.ones(2))
    assert_same_state(state_of(filtered.unwrapped), before)
    filtered.step(np.ones(2))  # the filter goes on


def test_an_env_without_a_filter_steps_as_before(opened):
    env = opened(SteppedTwice(Doubled(gym.make(POINT_MASS))))
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.ones(2))
    assert len(env.unwrapped.__dict__["_history"].actions) == 10


def test_a_pass_through_that_copies_or_lists_the_action_is_admitted(opened):
    class Listed(gym.Wrapper):
        def step(self, action):
            return self.env.step(list(np.array(action, copy=True)))

    counter = CostCounter(gym.make(POINT_MASS))
    env = opened(SafetyFilter(Listed(counter)))
    assert saturated_run(env, counter, steps=100) == 0


def test_copies_and_pickles_of_a_filtered_stack_continue_exactly(opened):
    env = opened(SafetyFilter(gym.make(POINT_MASS)))
    env.reset(seed=3)
    for _ in range(20):
        env.step(np.ones(2))
    copied = opened(copy.deepcopy(env))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the replay reproduces the state
        base_copy = pickle.loads(pickle.dumps(env.unwrapped))
    opened(base_copy)
    for _ in range(20):
        a = env.step(np.ones(2))[0]
        b = copied.step(np.ones(2))[0]
        np.testing.assert_array_equal(a, b)
    base_copy.step(np.ones(2))  # the copy of the bare env has no filter attached


def _defined_in_source(name: str) -> bool:
    """Whether ``module.Class`` (or ``module.Class.method``) is defined in the installed
    source file, found without importing anything (importing rl_zoo3 patches TimeLimit,
    and gymnasium's ArrayConversion needs an optional package)."""
    parts = name.split(".")
    for split in range(len(parts) - 1, 0, -1):
        top = importlib.util.find_spec(parts[0])
        if top is None:
            return False
        folder = Path(top.submodule_search_locations[0])
        inner = folder.joinpath(*parts[1:split])
        for path in (inner.with_suffix(".py"), inner / "__init__.py"):
            if path.is_file():
                tree = ast.parse(path.read_text())
                return _defines(tree, parts[split:])
    return False


def _defines(tree: ast.AST, names: list[str]) -> bool:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.ClassDef | ast.FunctionDef) and node.name == names[0]:
            return len(names) == 1 or _defines(node, names[1:])
    return False


def test_every_wrapper_the_check_names_exists_in_the_installed_packages():
    """The lists name classes by module path (nothing is imported): they must not go stale."""
    names = (
        stack.REPEATS_ACTIONS
        | stack.CHANGES_ACTIONS
        | stack.SUPERSUIT_MODIFIED
        | stack.PASSES_ACTIONS
        | {stack.SUPERSUIT_IDENTITY, stack.SUPERSUIT_AEC_BASE, stack.SUPERSUIT_OBSERVATION_ACTION}
        | set(stack.DISPLAY_NAMES)
    )
    missing = sorted(name for name in names if not _defined_in_source(name))
    assert not missing


def test_the_guard_compares_numbers_exactly():
    """Bytes first (the same array, a copy), values otherwise (a list, -0.0 for 0.0); float32
    rounding, an in-place change, a missing agent or a second step are refused."""
    where = stack.FilterStack("SafetyFilter", "Env", (), ())
    guard = stack.ActionGuard()
    approved = np.array([0.1, -0.0, 3.0])
    for same in (approved, approved.copy(), [0.1, -0.0, 3.0], np.array([0.1, 0.0, 3.0])):
        guard.approve(approved, where)
        guard.admit(same)
    for other in (approved.astype(np.float32), np.array([0.1, 0.0, 3.5]), approved[:2], None):
        guard.approve(approved, where)
        with pytest.raises(stack.UnapprovedActionError, match="another action"):
            guard.admit(other)
    guard.approve(approved, where)
    approved[2] = 4.0  # changed in place after the approval
    with pytest.raises(stack.UnapprovedActionError, match="another action"):
        guard.admit(approved)
    joint = {"a": np.ones(2), "b": np.zeros(2)}
    guard.approve(joint, where)
    guard.admit({"b": np.zeros(2), "a": np.ones(2)})  # the order of the agents is no matter
    with pytest.raises(stack.UnapprovedActionError, match="stepped again without a new action"):
        guard.admit(joint)
    guard.approve(joint, where)
    with pytest.raises(stack.UnapprovedActionError, match="another action"):
        guard.admit({"a": np.ones(2)})
