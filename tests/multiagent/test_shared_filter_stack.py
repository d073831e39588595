"""Wrapper stacks around SharedSafetyFilter: PettingZoo / SuperSuit action wrappers go outside
the filter (docs/workflow.md, "Wrapper stacks: inside or outside the filter").

Inside, a wrapper that changes or repeats the joint action the filter made safe is refused at
construction; a user's own BaseParallelWrapper that changes it in ``step`` is refused at the
first step, before anything is simulated. Outside, each keeps the guarantee on swarm_v0
under saturated actions; inside with both checks switched off (the filter before), the same
run violates.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import supersuit as ss
from pettingzoo.utils import aec_to_parallel, parallel_to_aec
from pettingzoo.utils import wrappers as pz
from pettingzoo.utils.wrappers import BaseParallelWrapper

from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SharedSafetyFilter, stack
from safe_envs.wrappers import shared_safety_filter as shared_filter_module


class CostCounter(BaseParallelWrapper):
    """Sums the agents' ``info["cost"]`` over every step of the env (a pass-through)."""

    def __init__(self, env):
        super().__init__(env)
        self.cost = 0
        self.steps = 0

    def step(self, actions):
        result = self.env.step(actions)
        self.cost += sum(info["cost"] for info in result[4].values())
        self.steps += 1
        return result


#: action wrappers of SuperSuit and PettingZoo, each refused inside the filter
REFUSED = {
    "clip_actions_v0": ss.clip_actions_v0,
    "scale_actions_v0": lambda env: ss.scale_actions_v0(env, 2.0),
    "sticky_actions_v0": lambda env: ss.sticky_actions_v0(env, 0.9),
    "frame_skip_v0": lambda env: ss.frame_skip_v0(env, 4),
    "pad_action_space_v0": ss.pad_action_space_v0,
    "nan_noop_v0": lambda env: ss.nan_noop_v0(env, np.zeros(2)),
    "nan_zeros_v0": ss.nan_zeros_v0,
    "nan_random_v0": ss.nan_random_v0,
    "action_lambda_v1": lambda env: ss.action_lambda_v1(env, lambda a, s: a, lambda s: s),
    "ClipOutOfBoundsWrapper": pz.ClipOutOfBoundsWrapper,
    "ScaleActionParallelV1": lambda env: pz.ScaleActionParallelV1(env, 2.0),
    "StickyActionParallelV1": lambda env: pz.StickyActionParallelV1(env, 0.9),
    "FrameSkipParallelV1": lambda env: pz.FrameSkipParallelV1(env, 4),
    "PadActionSpaceParallelV1": pz.PadActionSpaceParallelV1,
    "NanNoopParallelV1": lambda env: pz.NanNoopParallelV1(env, np.zeros(2, np.float32)),
    "NanRandomParallelV1": pz.NanRandomParallelV1,
    "NanZerosParallelV1": pz.NanZerosParallelV1,
}

#: those that change the actions of a finite joint action (the NaN wrappers and padding of
#: equal spaces do nothing to the filter's actions, but belong outside it all the same);
#: SuperSuit's frame_skip_v0 cannot step swarm_v0 (it needs ``unwrapped.np_random``)
UNSAFE_INSIDE = (
    "clip_actions_v0",
    "scale_actions_v0",
    "sticky_actions_v0",
    "ClipOutOfBoundsWrapper",
    "ScaleActionParallelV1",
    "StickyActionParallelV1",
    "FrameSkipParallelV1",
)


@pytest.fixture
def opened():
    envs: list = []

    def _opened(env):
        envs.append(env)
        return env

    yield _opened
    for env in envs:
        env.close()


def saturated_run(env, counter: CostCounter, steps: int, seed: int = 0) -> int:
    """Saturated actions (each component at a bound of the agent's action space, signs
    redrawn every 50 steps), resetting at episode ends; the cost over every env step."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    agents = env.unwrapped.possible_agents
    for k in range(steps):
        if k % 50 == 0:
            signs = {a: rng.choice([-1.0, 1.0], env.action_space(a).shape) for a in agents}
        env.step({a: signs[a] * env.action_space(a).high for a in env.agents})
        if not env.agents:
            env.reset()
    return counter.cost


@pytest.mark.parametrize("name", list(REFUSED))
def test_an_action_wrapper_inside_the_shared_filter_is_refused_with_its_name(name, opened):
    env = opened(REFUSED[name](swarm_v0.parallel_env(n=4)))
    with pytest.raises(ValueError, match=rf"^SharedSafetyFilter: {name} sits between") as e:
        SharedSafetyFilter(env)
    assert f"put it outside the filter: {name}(SharedSafetyFilter(env), ...)" in str(e.value)
    assert "\n" not in str(e.value)


def test_an_action_wrapper_on_the_aec_form_is_refused_too(opened):
    env = opened(aec_to_parallel(ss.clip_actions_v0(swarm_v0.env(n=4))))
    with pytest.raises(ValueError, match="clip_actions_v0 sits between the filter and the env"):
        SharedSafetyFilter(env)


@pytest.mark.parametrize("name", UNSAFE_INSIDE)
def test_an_action_wrapper_outside_the_shared_filter_keeps_the_guarantee(name, opened, monkeypatch):
    """Outside: 0 violations under saturated actions. Inside with the checks switched off
    (the filter before this test), the same run violates: the scenario is real."""
    wrap = REFUSED[name]
    steps = 100 if name == "FrameSkipParallelV1" else 300
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the clipping wrappers warn at every clipped action
        counter = CostCounter(swarm_v0.parallel_env())
        outside = opened(wrap(SharedSafetyFilter(counter)))
        assert saturated_run(outside, counter, steps) == 0

        monkeypatch.setattr(
            shared_filter_module,
            "check_stack",
            lambda env, name: stack.FilterStack(name, "", (), ()),
        )
        monkeypatch.setattr(stack.ActionGuard, "admit", lambda self, action: None)
        unguarded = CostCounter(swarm_v0.parallel_env())
        inside = opened(SharedSafetyFilter(wrap(unguarded)))
        assert saturated_run(inside, unguarded, steps) > 0


#: bookkeeping, observation and reward wrappers: allowed inside the filter
PASS_THROUGH = {
    "BaseParallelWrapper": BaseParallelWrapper,
    "AEC form with OrderEnforcingWrapper": lambda env: aec_to_parallel(
        pz.OrderEnforcingWrapper(parallel_to_aec(env))
    ),
    "black_death_v3": ss.black_death_v3,
    "agent_indicator_v0": ss.agent_indicator_v0,
    "dtype_v0": lambda env: ss.dtype_v0(env, np.float64),
    "frame_stack_v1": lambda env: ss.frame_stack_v1(env, 2),
    "delay_observations_v0": lambda env: ss.delay_observations_v0(env, 2),
    "clip_reward_v0": ss.clip_reward_v0,
    "BlackDeathParallelV4": pz.BlackDeathParallelV4,
    "ClipRewardParallelV1": pz.ClipRewardParallelV1,
    "FlattenObservationParallelV1": pz.FlattenObservationParallelV1,
    "AgentIndicatorParallelV1": pz.AgentIndicatorParallelV1,
    "FrameStackV3": lambda env: pz.FrameStackV3(env, 2),
    "MultiEpisodeParallelEnv": lambda env: pz.MultiEpisodeParallelEnv(env, 2),
}


@pytest.mark.parametrize("name", list(PASS_THROUGH))
def test_pass_through_wrappers_inside_the_shared_filter_keep_working(name, opened):
    counter = CostCounter(swarm_v0.parallel_env(n=4))
    env = opened(SharedSafetyFilter(PASS_THROUGH[name](counter)))
    assert saturated_run(env, counter, steps=60) == 0
    assert counter.steps == 60


def test_the_aec_form_with_pettingzoos_default_wrappers_keeps_working(opened):
    env = opened(SharedSafetyFilter(aec_to_parallel(swarm_v0.env(n=4))))
    names = [type(layer).__name__ for layer in stack.layers(env.env)]
    # swarm_v0.env() wraps raw_env() in OrderEnforcingWrapper, and parallel_to_aec adds its own
    assert names == [
        "aec_to_parallel_wrapper",
        "OrderEnforcingWrapper",
        "OrderEnforcingWrapper",
        "parallel_to_aec_wrapper",
    ]
    env.reset(seed=0)
    for _ in range(20):
        env.step({a: np.ones(2) for a in env.agents})


class Doubled(BaseParallelWrapper):
    """A user's wrapper that changes the joint action in ``step``."""

    def step(self, actions):
        return self.env.step({a: 2.0 * np.asarray(v) for a, v in actions.items()})


class SteppedTwice(BaseParallelWrapper):
    def step(self, actions):
        self.env.step(actions)
        return self.env.step(actions)


def state_of(base) -> tuple:
    return (
        base.constraint_values().copy(),
        {a: np.array(o) for a, o in base._observations().items()},
        base.cycle,
        len(base.__dict__["_history"].actions),
    )


def assert_same_state(a: tuple, b: tuple) -> None:
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1].keys() == b[1].keys()
    for agent in a[1]:
        np.testing.assert_array_equal(a[1][agent], b[1][agent])
    assert a[2:] == b[2:]


@pytest.mark.parametrize("module", [swarm_v0, dual_arm_v0], ids=["swarm_v0", "dual_arm_v0"])
def test_a_users_wrapper_that_changes_the_actions_is_refused_before_the_physics_moves(
    module, opened
):
    env = opened(SharedSafetyFilter(Doubled(module.parallel_env())))
    env.reset(seed=0)
    base = env.unwrapped
    before = state_of(base)
    with pytest.raises(stack.UnapprovedActionError) as e:
        env.step({a: np.full(env.action_space(a).shape, 0.5) for a in env.agents})
    message = str(e.value)
    assert message.startswith(f"SharedSafetyFilter: {type(base).__name__} was stepped with")
    assert "not known to pass actions through: Doubled" in message
    assert "Doubled(SharedSafetyFilter(env), ...)" in message
    assert "\n" not in message
    assert_same_state(state_of(base), before)


def test_a_users_wrapper_that_steps_twice_is_refused_before_the_second_step(opened):
    env = opened(SharedSafetyFilter(SteppedTwice(swarm_v0.parallel_env(n=4))))
    reference = opened(SharedSafetyFilter(swarm_v0.parallel_env(n=4)))
    env.reset(seed=0)
    reference.reset(seed=0)
    actions = {a: np.ones(2) for a in env.agents}
    with pytest.raises(stack.UnapprovedActionError, match="stepped again without a new action"):
        env.step(actions)
    reference.step(actions)
    assert_same_state(state_of(env.unwrapped), state_of(reference.unwrapped))


def test_stepping_the_env_around_its_shared_filter_is_refused(opened):
    env = opened(SharedSafetyFilter(swarm_v0.parallel_env(n=4)))
    env.reset(seed=0)
    actions = {a: np.ones(2) for a in env.agents}
    env.step(actions)
    before = state_of(env.unwrapped)
    with pytest.raises(stack.UnapprovedActionError, match="stepped around the filter"):
        env.unwrapped.step(actions)
    assert_same_state(state_of(env.unwrapped), before)
    env.step(actions)


def test_copies_of_a_filtered_swarm_continue_exactly(opened):
    env = opened(SharedSafetyFilter(swarm_v0.parallel_env(n=4)))
    env.reset(seed=2)
    actions = {a: np.ones(2) for a in env.agents}
    for _ in range(10):
        env.step(actions)
    copied = opened(copy.deepcopy(env))
    for _ in range(10):
        a, b = env.step(actions)[0], copied.step(actions)[0]
        for agent in a:
            np.testing.assert_array_equal(a[agent], b[agent])
