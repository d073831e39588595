"""Reset infos have the keys of step infos, ``"safety"`` included (issue 23, item 5).

Gymnasium's vector envs stack each info key into an array with a mask ``_key`` of the envs
that gave it; on an autoreset step the resetting env hands on its reset info, so a key that
only step infos had (the filter's ``safety``, the env's ``applied_input``) got a mask False
for it, and a reset value of another type than the steps' (None where the steps have a
float) cannot go into the array the first env's value made. Here: the key sets (nested
``safety`` keys too) and the value kinds of reset and step infos are equal for every env,
bare and filtered, single- and multi-agent; a SyncVectorEnv of filtered envs whose episodes
end at different steps has every mask True at every step; and the reset's ``safety`` says
"no step yet" (zeros, no intervention, the reset state's margin, path ``"reset"``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs.control import BallUncertainty
from safe_envs.control.shared.priorities import PriorityWeights
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

ENV_IDS = sorted(i for i in gym.registry if i.startswith("safe_envs/"))
#: the filter configurations whose ``safety`` differs in its keys or value types
FILTERS = {
    "bare": None,
    "invariance": {},
    "cbf": {"method": "cbf"},
    "record_time": {"record_time": True},
}


def _kinds(info: dict) -> dict:
    """Key -> what a vector env's stacking depends on: the numpy kind and shape of numbers
    and arrays (bool, int, float), nested dicts as dicts; other values (None, strings) go
    into object arrays and stack whatever they are."""
    out = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _kinds(value)
        elif isinstance(value, bool | int | float | np.number | np.ndarray):
            array = np.asarray(value)
            out[key] = (array.dtype.kind, array.shape)
        else:
            out[key] = "object"
    return out


#: keys whose step values are themselves None or a number, step by step (the mean weight of
#: an agent's shared conditions, None without one)
EITHER_NONE_OR_NUMBER = ("weight_share",)


def _assert_same_kinds(reset: dict, step: dict) -> None:
    """The same keys at every level; where a step has a number or an array, the reset has
    one of the same kind and shape (a None there would become NaN in a float array, or turn
    the array into an object array, depending on which env a vector env stacks first);
    values that are None or strings (``fallback``, ``solver``) may be either."""
    kinds_reset, kinds_step = _kinds(reset), _kinds(step)

    def compare(a: dict, b: dict, where: str) -> None:
        assert set(a) == set(b), (where, sorted(set(a) ^ set(b)))
        for key in a:
            if isinstance(a[key], dict) or isinstance(b[key], dict):
                compare(a[key], b[key], f"{where}[{key!r}]")
            elif b[key] != "object" and key not in EITHER_NONE_OR_NUMBER:
                assert a[key] == b[key], (f"{where}[{key!r}]", a[key], b[key])

    compare(kinds_reset, kinds_step, "info")


def _filtered(env_id: str, config: str, **env_kwargs) -> gym.Env:
    env = gym.make(env_id, **env_kwargs)
    kwargs = FILTERS[config]
    return env if kwargs is None else SafetyFilter(env, **kwargs)


@pytest.mark.parametrize("config", sorted(FILTERS))
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_and_step_infos_have_the_same_keys(env_id, config):
    env = _filtered(env_id, config)
    try:
        _, reset = env.reset(seed=0)
        for _ in range(3):
            *_, step = env.step(env.action_space.sample())
            _assert_same_kinds(reset, step)
    finally:
        env.close()


@pytest.mark.parametrize(
    "env_id, env_kwargs, filter_kwargs",
    [
        ("safe_envs/SafeCartPole-v0", {}, {"method": "augmented"}),
        (
            "safe_envs/SafePointMass-v0",
            {"obstacle_uncertainty": BallUncertainty(0.1, 2)},
            {"satisfaction": "robust"},
        ),
        (
            "safe_envs/SafePointMass-v0",
            {"walls": True},
            {"method": {"obstacles": "cbf", "walls": "invariance"}},
        ),
    ],
    ids=["augmented", "uncertain", "mixed"],
)
def test_reset_and_step_infos_have_the_same_keys_for_other_filters(
    env_id, env_kwargs, filter_kwargs
):
    env = SafetyFilter(gym.make(env_id, **env_kwargs), **filter_kwargs)
    try:
        _, reset = env.reset(seed=0)
        *_, step = env.step(env.action_space.sample())
        _assert_same_kinds(reset, step)
    finally:
        env.close()


def test_the_reset_safety_info_means_no_step_yet():
    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0", walls=True))
    try:
        _, info = env.reset(seed=3)
        safety = info["safety"]
        h = env.unwrapped.constraint_values()
    finally:
        env.close()
    for key in ("nominal_input", "applied_input"):
        np.testing.assert_array_equal(safety[key], np.zeros(2))  # nothing asked or applied
    np.testing.assert_array_equal(info["applied_input"], np.zeros(2))
    assert safety["intervened"] is False and safety["feasible"] is True
    assert safety["correction_norm"] == 0.0 and safety["active_count"] == 0
    assert safety["margin"] == h.max() == info["constraint_margin"]
    assert safety["path"] == "reset" and safety["solver_status"] == "not called"
    assert safety["fallback"] is None and safety["solver"] is None
    assert info["episode_cost"] == 0


@pytest.mark.parametrize("autoreset", ["NEXT_STEP", "SAME_STEP"])
@pytest.mark.parametrize("record_time", [False, True])
def test_sync_vector_env_masks_are_true_for_every_key_at_every_step(autoreset, record_time):
    """Episodes of 7, 11 and 13 steps: autoresets fall on steps where the other envs step,
    so a reset info's missing key (or a None where a step has a float) shows."""

    def make(length: int):
        return lambda: SafetyFilter(
            gym.make("safe_envs/SafePointMass-v0", walls=True, max_episode_steps=length),
            record_time=record_time,
        )

    mode = gym.vector.AutoresetMode[autoreset]
    venv = gym.vector.SyncVectorEnv([make(n) for n in (7, 11, 13)], autoreset_mode=mode)
    masks_seen = 0
    autoresets = 0

    def check(infos: dict, where: str) -> int:
        count = 0
        for key, value in infos.items():
            if key.startswith("_"):
                assert value.all(), (where, key, value)
                count += 1
            elif isinstance(value, dict) and key != "final_obs":
                count += check(value, f"{where}[{key!r}]")
        return count

    try:
        _, infos = venv.reset(seed=0)
        masks_seen += check(infos, "reset")
        rng = np.random.default_rng(0)
        done = np.zeros(3, dtype=bool)
        for k in range(40):
            if mode is gym.vector.AutoresetMode.NEXT_STEP:
                autoresets += int(done.sum())
            actions = rng.uniform(-1.0, 1.0, size=(3, 2))
            _, _, terminated, truncated, infos = venv.step(actions)
            done = terminated | truncated
            if mode is gym.vector.AutoresetMode.SAME_STEP:
                autoresets += int(done.sum())
                infos = {k: v for k, v in infos.items() if k not in ("final_info", "_final_info")}
                infos.pop("final_obs", None)
                infos.pop("_final_obs", None)
            masks_seen += check(infos, f"step {k}")
    finally:
        venv.close()
    assert autoresets >= 8  # 40 steps of 7-, 11- and 13-step episodes
    assert masks_seen > 40 * 20  # the env's keys and the nested safety keys, every step


MULTIAGENT = pytest.mark.parametrize(
    "module, kwargs",
    [(swarm_v0, {"scenario": "random", "n": 4}), (dual_arm_v0, {"max_cycles": 40})],
    ids=["swarm_v0", "dual_arm_v0"],
)


@MULTIAGENT
@pytest.mark.parametrize(
    "filter_kwargs",
    [None, {}, {"method": "cbf"}, {"sharing": "centralized"}, {"record_time": True}],
    ids=["bare", "invariance", "cbf", "centralized", "record_time"],
)
def test_multiagent_reset_and_step_infos_have_the_same_keys(module, kwargs, filter_kwargs):
    env = module.parallel_env(**kwargs)
    if filter_kwargs is not None:
        env = SharedSafetyFilter(env, **filter_kwargs)
    try:
        _, reset = env.reset(seed=0)
        assert set(reset) == set(env.possible_agents)
        rng = np.random.default_rng(0)
        for _ in range(3):
            actions = {a: rng.uniform(-1, 1, env.action_space(a).shape) for a in env.agents}
            *_, step = env.step(actions)
            for agent in env.possible_agents:
                _assert_same_kinds(reset[agent], step[agent])
    finally:
        env.close()


@pytest.mark.parametrize(
    "module, kwargs, weights",
    [
        (swarm_v0, {"scenario": "trap"}, PriorityWeights(task=1.0, nearly_active=0.5)),
        (dual_arm_v0, {"max_cycles": 40}, PriorityWeights.table_5_3()),
    ],
    ids=["swarm_v0", "dual_arm_v0"],
)
def test_the_reset_gives_the_priorities_of_the_reset_state(module, kwargs, weights):
    """The first step's filter call sets the priorities at the reset state: the reset's
    ``safety`` says the same, with dynamic criteria (5.9) and nearly active counts too."""
    env = SharedSafetyFilter(module.parallel_env(**kwargs), priority_weights=weights)
    try:
        _, reset = env.reset(seed=1)
        base = env.unwrapped
        nominal = base.input_to_action(base.nominal_inputs())
        *_, step = env.step(nominal)
    finally:
        env.close()
    for agent in env.possible_agents:
        assert reset[agent]["safety"]["priority"] == step[agent]["safety"]["priority"]
        assert reset[agent]["safety"]["intervened"] is False
        np.testing.assert_array_equal(reset[agent]["safety"]["applied_input"], 0.0)
    priorities = [reset[a]["safety"]["priority"] for a in env.possible_agents]
    assert len(set(priorities)) > 1  # not one value for every agent: the criteria count
