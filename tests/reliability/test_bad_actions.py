"""Hostile input at the env and filter boundary, for every env (issue 18, items 2-4 and 12).

* Huge finite actions (1e6 .. 1e308): never a NaN / inf observation or reward, never a raw
  OverflowError, never a non-finite number into a PyBullet call; a state that is no longer
  representable (float32 observation, h, reward) ends the episode with
  ``physics_diverged``, and an input that overflows is not simulated at all.
* Behind the filters: a nominal action beyond ``max_action`` is refused with a ValueError
  naming it; within the bound the constraints hold in closed loop, where an unbounded
  nominal breaks them (the control run).
* ``reset(options=...)`` with unknown keys or a non-dict, actions that are not real numbers,
  and ``reset`` / ``step`` after ``close()``: a clear error naming the env.
* Making, stepping, rendering and closing every env prints nothing on stdout.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from pybullet_utils.bullet_client import BulletClient

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs.control import CorrectiveControl
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

ENV_IDS = [
    "safe_envs/SafeReach-v0",
    "safe_envs/SafeReachTorque-v0",
    "safe_envs/SafeCartPole-v0",
    "safe_envs/SafePointMass-v0",
]
MULTI = {"swarm_v0": swarm_v0, "dual_arm_v0": dual_arm_v0}
MAGNITUDES = (1e6, 1e30, 1e100, 1e300, 1.7e308)
ROOT = Path(__file__).resolve().parents[2]


def _finite(value) -> bool:
    """Whether every number in ``value`` (nested lists, tuples, arrays) is finite."""
    if isinstance(value, bool | int | str | bytes) or value is None:
        return True
    if isinstance(value, float):
        return bool(np.isfinite(value))
    if isinstance(value, np.ndarray | np.generic):
        return value.dtype.kind not in "fc" or bool(np.isfinite(value).all())
    if isinstance(value, list | tuple):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


@pytest.fixture
def pybullet_calls(monkeypatch):
    """The PyBullet calls of every env client made in the test that got a non-finite
    number: ``(name, args, kwargs)``."""
    found: list[tuple] = []
    original = BulletClient.__getattr__  # every env's client is one

    def checked(self, name):
        attribute = original(self, name)
        if not callable(attribute):
            return attribute

        def call(*args, **kwargs):
            if not (_finite(args) and _finite(kwargs)):
                found.append((name, args, kwargs))
            return attribute(*args, **kwargs)

        return call

    monkeypatch.setattr(BulletClient, "__getattr__", checked)
    return found


@pytest.fixture
def opened():
    """A list whose envs are closed at teardown."""
    envs: list = []
    yield envs
    for env in envs:
        env.close()


def _pattern(n: int) -> np.ndarray:
    return np.where(np.arange(n) % 2, -1.0, 1.0)


# ---------------------------------------------------------------------- item 3: bare envs
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_huge_actions_never_give_inf_or_reach_pybullet(env_id, opened, pybullet_calls):
    env = gym.make(env_id)
    opened.append(env)
    base = env.unwrapped
    signs = _pattern(env.action_space.shape[0])
    for magnitude in (*MAGNITUDES, -1.7e308):
        obs, _ = env.reset(seed=1234)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # no overflow warnings either
            for _ in range(5):
                previous, h_before = obs, base.constraint_values()
                obs, reward, terminated, truncated, info = env.step(magnitude * signs)
                assert np.isfinite(obs).all() and np.isfinite(reward), (magnitude, obs)
                if info["physics_diverged"]:
                    assert terminated and reward == 0.0
                    np.testing.assert_array_equal(obs, previous)
                    if abs(magnitude) > 1e308:  # u overflowed: nothing was simulated
                        np.testing.assert_array_equal(base.constraint_values(), h_before)
                    with pytest.raises(RuntimeError, match="reset"):
                        env.step(np.zeros_like(signs))
                    break
                if terminated or truncated:
                    break
        if abs(magnitude) > 1e308:
            assert info["physics_diverged"], magnitude
    assert not pybullet_calls, pybullet_calls[:3]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_an_env_continues_exactly_after_a_diverged_episode(env_id, opened):
    """After huge actions and reset(seed), the trajectory is a fresh env's: the blow-up left
    nothing behind in PyBullet."""
    used, fresh = gym.make(env_id), gym.make(env_id)
    opened.extend((used, fresh))
    n = used.action_space.shape[0]
    used.reset(seed=0)
    for _ in range(5):
        *_, info = used.step(1e300 * _pattern(n))
        if info["physics_diverged"]:
            break
    runs = []
    for env in (used, fresh):
        obs, _ = env.reset(seed=3)
        trajectory = [obs]
        for k in range(4):
            trajectory.append(env.step(np.full(n, 0.3 * (-1) ** k))[0])
        runs.append(np.array(trajectory))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_state_beyond_float32_ends_the_episode_instead_of_an_inf_observation(opened):
    """SafePointMass-v0, step([1e300] * 2): the float64 state (~4e296 m) is finite, its float32
    observation is not (before: inf observation, physics_diverged=False)."""
    env = gym.make("safe_envs/SafePointMass-v0")
    opened.append(env)
    obs0, _ = env.reset(seed=1234)
    obs, reward, terminated, _, info = env.step([1e300, 1e300])
    assert info["physics_diverged"] and terminated and reward == 0.0
    np.testing.assert_array_equal(obs, obs0)


def test_a_huge_cart_force_is_no_overflow_error(opened):
    """SafeCartPole-v0 with a 1e300 action raised a raw OverflowError (a Python float ** 2)."""
    env = gym.make("safe_envs/SafeCartPole-v0")
    opened.append(env)
    env.reset(seed=0)
    obs, reward, terminated, _, info = env.step([1e300])
    assert np.isfinite(obs).all() and np.isfinite(reward)
    assert info["physics_diverged"] and terminated


@pytest.mark.parametrize("name", sorted(MULTI))
def test_huge_multiagent_actions_never_give_inf_or_reach_pybullet(name, opened, pybullet_calls):
    env = MULTI[name].parallel_env()
    opened.append(env)
    shape = env.action_space(env.possible_agents[0]).shape
    for magnitude in (*MAGNITUDES, -1.7e308):
        observations, _ = env.reset(seed=1234)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            for _ in range(5):
                previous = observations
                actions = {a: magnitude * _pattern(shape[0]) for a in env.agents}
                observations, rewards, terminations, _, infos = env.step(actions)
                for agent, obs in observations.items():
                    assert np.isfinite(obs).all() and np.isfinite(rewards[agent]), magnitude
                if any(info["physics_diverged"] for info in infos.values()):
                    assert all(terminations.values()) and not env.agents
                    for agent, obs in observations.items():
                        np.testing.assert_array_equal(obs, previous[agent])
                    break
        if magnitude >= 1e100:  # the state leaves float32's range at once
            assert all(info["physics_diverged"] for info in infos.values()), magnitude
    assert not pybullet_calls, pybullet_calls[:3]


# ---------------------------------------------------------------------- item 2: filtered
@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_a_filter_refuses_a_nominal_action_beyond_max_action(method, opened):
    """Filtered SafePointMass-v0 (reset(seed=1234), step([1e100, 1e100]) applied ~4e84 and
    handed on inf observations before): the action is named, nothing is stepped."""
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0"), method=method, record_time=False)
    opened.append(env)
    env.reset(seed=1234)
    base = env.unwrapped
    h = base.constraint_values()
    for magnitude in (11.0, 1e6, 1e16, 1e40, 1e100, 1e300, 1.7e308):
        with pytest.raises(ValueError, match=r"nominal action .* exceeds max_action=10"):
            env.step([magnitude, -magnitude])
        np.testing.assert_array_equal(base.constraint_values(), h)
    *_, info = env.step([10.0, -10.0])  # at the bound: filtered as ever
    assert info["cost"] == 0 and info["safety"]["feasible"]
    with pytest.raises(ValueError, match="max_action must be"):
        SafetyFilter(base, max_action=float("nan"))


def _saturated_run(env, magnitude: float, seed: int, steps: int) -> tuple[int, bool]:
    """Violations and whether every observation was finite, under nominal actions
    +-magnitude whose signs are redrawn every 25 steps (a hostile, bang-bang policy)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n = env.action_space.shape[0]
    cost, finite = 0, True
    for k in range(steps):
        if k % 25 == 0:
            signs = rng.choice([-1.0, 1.0], size=n)
        obs, _, terminated, truncated, info = env.step(magnitude * signs)
        cost += info["cost"]
        finite &= bool(np.isfinite(obs).all())
        if terminated or truncated:
            env.reset(seed=seed + 1000 + k)
    return cost, finite


@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_nominal_actions_at_the_bound_keep_the_constraints_where_unbounded_ones_do_not(
    method, opened
):
    """Closed loop on SafePointMass-v0: saturated hostile nominal actions at max_action (10)
    never violate, over several seeds; the same policy at 10^4 with the bound switched off
    (the scenario without the fix) violates under CBF control."""
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0"), method=method, record_time=False)
    opened.append(env)
    for seed in range(3):
        cost, finite = _saturated_run(env, env.max_action, seed, 200)
        assert cost == 0 and finite, seed
    if method == "cbf":
        unbounded = SafetyFilter(
            gym.make("safe_envs/SafePointMass-v0"),
            method=method,
            record_time=False,
            max_action=float("inf"),
        )
        opened.append(unbounded)
        costs = [_saturated_run(unbounded, 1e4, seed, 200)[0] for seed in range(3)]
        assert sum(costs) > 0


def test_corrective_control_blames_an_overflowing_nominal_input_not_the_rows(opened):
    """CorrectiveControl alone (no wrapper bound): a 1e300 nominal on SafePointMass-v0's finite
    rows was reported as "constraint rows contain NaN or inf (check the state / kinematics)"."""
    env = gym.make("safe_envs/SafePointMass-v0").unwrapped
    opened.append(env)
    env.reset(seed=1234)
    rows = env.safety_rows()
    control = CorrectiveControl(2, sampling_time=env.control_period, gamma=-50.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(ValueError, match=r"u_nominal .* is too large for the filter"):
            control.filter(np.array([1e300, 1e300]), rows)


def test_a_shared_filter_refuses_a_nominal_action_beyond_max_action(opened):
    env = SharedSafetyFilter(swarm_v0.parallel_env(scenario="swap"), record_time=False)
    opened.append(env)
    env.reset(seed=0)
    for magnitude in (1001.0, 1e20, 1e300, 1.7e308):
        actions = {"agent_0": np.zeros(2), "agent_1": np.array([magnitude, 0.0])}
        with pytest.raises(ValueError, match=r"nominal action of agent_1 .* exceeds max_action"):
            env.step(actions)
    env.step({"agent_0": np.full(2, 1000.0), "agent_1": np.full(2, -1000.0)})


@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_shared_nominal_actions_at_the_bound_keep_the_constraints(method, opened):
    """Closed loop on swarm_v0 (6 random discs): saturated hostile nominal actions at
    max_action (1000) never violate and never give inf, over several seeds."""
    env = SharedSafetyFilter(
        swarm_v0.parallel_env(scenario="random", n=6), method=method, record_time=False
    )
    opened.append(env)
    for seed in range(2):
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        for k in range(150):
            if not env.agents:
                env.reset(seed=seed + 1000 + k)
            if k % 25 == 0:
                signs = {a: rng.choice([-1.0, 1.0], size=2) for a in env.possible_agents}
            actions = {a: env.max_action * signs[a] for a in env.agents}
            observations, _, _, _, infos = env.step(actions)
            assert all(np.isfinite(o).all() for o in observations.values())
            assert sum(info["cost"] for info in infos.values()) == 0, (seed, k)


# ---------------------------------------------------------------------- item 4: API misuse
def _all_envs():
    for env_id in ENV_IDS:
        yield env_id.split("/")[1], lambda env_id=env_id: gym.make(env_id).unwrapped
    for name, module in MULTI.items():
        yield name, module.parallel_env


ALL = dict(_all_envs())
ENV_NAMES = {
    "SafeReach-v0": "SafeReachEnv",
    "SafeReachTorque-v0": "SafeReachTorqueEnv",
    "SafeCartPole-v0": "SafeCartPoleEnv",
    "SafePointMass-v0": "SafePointMassEnv",
    "swarm_v0": "swarm_v0",
    "dual_arm_v0": "dual_arm_v0",
}


@pytest.mark.parametrize("name", sorted(ALL))
def test_bad_reset_options_are_named(name, opened):
    env = ALL[name]()
    opened.append(env)
    with pytest.raises(ValueError, match=rf"{ENV_NAMES[name]}: unknown reset options \['bogus'\]"):
        env.reset(options={"bogus": 1})
    with pytest.raises(TypeError, match=rf"{ENV_NAMES[name]}: reset options must be a dict"):
        env.reset(options="string")
    env.reset(seed=0, options={})
    env.reset(seed=0, options=None)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "bad",
    ["dict", "string", "strings", "complex", "object"],
)
def test_actions_that_are_not_real_numbers_are_refused(env_id, bad, opened):
    env = gym.make(env_id)
    opened.append(env)
    env.reset(seed=0)
    n = env.action_space.shape[0]
    action = {
        "dict": {"force": np.zeros(n)},
        "string": "0" * n,
        "strings": ["0.1"] * n,
        "complex": np.full(n, 0.1 + 0.5j),
        "object": [None] * n,
    }[bad]
    name = ENV_NAMES[env_id.split("/")[1]]
    with pytest.raises(TypeError, match=rf"{name}: the action must be an array of real numbers"):
        env.step(action)
    filtered = SafetyFilter(gym.make(env_id), record_time=False)
    opened.append(filtered)
    filtered.reset(seed=0)
    with pytest.raises(TypeError, match=rf"{name}: the action must be an array of real numbers"):
        filtered.step(action)


@pytest.mark.parametrize("name", sorted(MULTI))
def test_multiagent_actions_that_are_not_real_numbers_name_the_agent(name, opened):
    env = MULTI[name].parallel_env()
    opened.append(env)
    env.reset(seed=0)
    shape = env.action_space(env.possible_agents[0]).shape
    last = env.possible_agents[-1]
    for bad in ("0.1", np.full(shape, 0.1 + 0.5j), {"x": 1.0}):
        actions = {a: np.zeros(shape) for a in env.possible_agents}
        actions[last] = bad
        with pytest.raises(TypeError, match=rf"{name}: the action of {last} must be an array"):
            env.step(actions)


@pytest.mark.parametrize("name", sorted(ALL))
def test_a_closed_env_says_so(name):
    env = ALL[name]()
    env.reset(seed=0)
    env.close()
    env.close()  # twice is harmless
    label = ENV_NAMES[name]
    with pytest.raises(RuntimeError, match=rf"{label}: the env is closed"):
        env.reset(seed=0)
    if name in MULTI:
        actions = {a: np.zeros(env.action_space(a).shape) for a in env.possible_agents}
    else:
        actions = np.zeros(env.action_space.shape)
    with pytest.raises(RuntimeError, match=rf"{label}: the env is closed"):
        env.step(actions)
    with pytest.raises(RuntimeError, match=rf"{label}: the env is closed"):
        env.render()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_closed_env_behind_gym_make_and_the_filter_says_so(env_id):
    env = SafetyFilter(gym.make(env_id), record_time=False)
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="the env is closed"):
        env.step(np.zeros(env.action_space.shape))
    with pytest.raises(RuntimeError, match="the env is closed"):
        env.reset(seed=0)


@pytest.mark.parametrize("name", sorted(MULTI))
def test_a_closed_env_behind_the_shared_filter_says_so(name):
    env = SharedSafetyFilter(MULTI[name].parallel_env(), record_time=False)
    env.reset(seed=0)
    env.close()
    actions = {a: np.zeros(env.action_space(a).shape) for a in env.possible_agents}
    with pytest.raises(RuntimeError, match=rf"{name}: the env is closed"):
        env.step(actions)
    with pytest.raises(RuntimeError, match=rf"{name}: the env is closed"):
        env.reset(seed=0)


# ---------------------------------------------------------------------- item 12: stdout
def test_making_every_env_prints_nothing_on_stdout():
    """PyBullet's ``argv[0]=`` (printed from C on fd 1 at every client creation) is gone:
    a fresh interpreter that imports safe_envs, makes, resets, steps, renders and closes
    every env, bare and filtered, writes nothing to stdout."""
    script = textwrap.dedent(
        """
        import gymnasium as gym
        import numpy as np
        import safe_envs
        from safe_envs.multiagent import dual_arm_v0, swarm_v0
        from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

        for env_id in ENV_IDS:
            for filtered in (False, True):
                env = gym.make(env_id, render_mode="rgb_array")
                env = SafetyFilter(env, record_time=False) if filtered else env
                env.reset(seed=0)
                env.step(np.zeros(env.action_space.shape))
                env.render()
                env.close()
        for module in (swarm_v0, dual_arm_v0):
            for filtered in (False, True):
                env = module.parallel_env(render_mode="rgb_array")
                env = SharedSafetyFilter(env, record_time=False) if filtered else env
                env.reset(seed=0)
                env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
                env.render()
                env.close()
        """
    )
    script = f"ENV_IDS = {ENV_IDS!r}\n{script}"
    environment = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=environment,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout == "", done.stdout[:500]
