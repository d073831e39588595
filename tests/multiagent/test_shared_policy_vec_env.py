"""PettingZoo envs with SB3 through :mod:`safe_envs.multiagent.vector`: seeded PPO runs repeat,
the terminal step's infos are that step's, time-limit ends are marked; each beside SuperSuit's
own SB3 recipe (``concat_vec_envs_v1(..., base_class="stable_baselines3")``), which does not
(SuperSuit 3.11; if a later SuperSuit fixes one, its demonstration here fails and the module
docstring needs updating)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pettingzoo.utils.wrappers import BaseParallelWrapper

supersuit = pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402

from safe_envs.multiagent import swarm_v0  # noqa: E402
from safe_envs.multiagent.vector import (  # noqa: E402
    SharedPolicyVecEnv,
    StepInfosOnly,
    shared_policy_vec_env,
)
from safe_envs.wrappers import SharedSafetyFilter  # noqa: E402

#: two agents swap places (sec. 5.3.1); 80 steps of 10 ms
SWAP = {"scenario": "swap", "max_cycles": 80}
PUSH = np.array([[1.0, 0.0], [1.0, 0.0]], dtype=np.float32)  # both toward +x: agent_1 hits the wall


def _plain_supersuit(make_parallel_env, copies: int = 1):
    """SuperSuit's documented SB3 recipe."""
    vec = supersuit.pettingzoo_env_to_vec_env_v1(make_parallel_env())
    return supersuit.concat_vec_envs_v1(vec, copies, base_class="stable_baselines3")


def test_public_module_imports_no_training_workflow():
    """Beyond SB3's VecEnv base and SuperSuit's vector envs, importing the module imports
    only itself (nothing of safe_envs.agents, no SB3 module the base does not bring)."""
    code = (
        "import sys\n"
        "import stable_baselines3.common.vec_env, supersuit.vector.sb3_vector_wrapper\n"
        "import pettingzoo.utils.wrappers, safe_envs.control, safe_envs.multiagent\n"
        "before = set(sys.modules)\n"
        "import safe_envs.multiagent.vector\n"
        "print(sorted(set(sys.modules) - before))\n"
        "print(sorted(m for m in sys.modules if m.startswith('safe_envs.agents')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert out == ["['safe_envs.multiagent.vector']", "[]"]


# --------------------------------------------------------------------------- 1. seeding
def _team():
    return SharedSafetyFilter(swarm_v0.parallel_env(scenario="random", n=3, max_cycles=40))


def _ppo_parameters(make_vec, seed: int) -> dict:
    vec = make_vec(_team)
    try:
        model = PPO("MlpPolicy", vec, seed=seed, n_steps=32, batch_size=48, n_epochs=2)
        model.learn(192)
        return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    finally:
        vec.close()


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)


def test_seeded_ppo_learns_the_same_parameters_twice():
    """``PPO(..., seed=s)`` behind the shared filter: the same seed gives the same
    parameters, another seed others (the seed reaches the env's layout, not only torch)."""
    first = _ppo_parameters(shared_policy_vec_env, 3)
    assert _same(first, _ppo_parameters(shared_policy_vec_env, 3))
    assert not _same(first, _ppo_parameters(shared_policy_vec_env, 4))


def test_seed_resets_copy_k_with_seed_plus_k():
    vec = shared_policy_vec_env(_team, copies=2)
    try:
        assert vec.seed(7) == [7, 7, 7, 8, 8, 8]
        observations = vec.reset()
    finally:
        vec.close()
    for k in range(2):
        env = swarm_v0.parallel_env(scenario="random", n=3, max_cycles=40)
        try:
            expected, _ = env.reset(seed=7 + k)
        finally:
            env.close()
        np.testing.assert_array_equal(
            observations[3 * k : 3 * k + 3], np.stack(list(expected.values()))
        )


def test_plain_supersuit_refuses_ppo_seed():
    """Demonstration: SuperSuit's SB3 wrapper forwards ``seed`` to its ConcatVecEnv, which
    has none."""
    vec = _plain_supersuit(_team)
    try:
        with pytest.raises(AttributeError, match="'ConcatVecEnv' object has no attribute 'seed'"):
            PPO("MlpPolicy", vec, seed=3, n_steps=32, batch_size=48)
    finally:
        vec.close()


# --------------------------------------------------------------- 2. the terminal step's infos
def _direct_costs() -> tuple[np.ndarray, np.ndarray]:
    """Per agent: the cost summed over the bare swap episode under PUSH, and the last step's."""
    env = swarm_v0.parallel_env(**SWAP)
    try:
        env.reset(seed=0)
        total, last = np.zeros(2), None
        while env.agents:
            *_, infos = env.step({a: PUSH[i] for i, a in enumerate(env.possible_agents)})
            last = np.array([infos[a]["cost"] for a in env.possible_agents], dtype=float)
            total += last
    finally:
        env.close()
    return total, last


def _vec_costs(vec, copies: int) -> tuple[np.ndarray, list]:
    """Cost summed over the first episode's steps of every slot, and the terminal infos."""
    vec.reset()
    total = np.zeros(vec.num_envs)
    for _ in range(SWAP["max_cycles"]):
        vec.step_async(np.tile(PUSH, (copies, 1)))
        _, _, dones, infos = vec.step_wait()
        total += [info["cost"] for info in infos]
    assert dones.all()
    return total, infos


def _start_infos() -> list[dict]:
    """The reset infos of the swap (its start is fixed), per agent."""
    env = swarm_v0.parallel_env(**SWAP)
    try:
        _, infos = env.reset(seed=0)
    finally:
        env.close()
    return [infos[a] for a in env.possible_agents]


def test_terminal_step_infos_carry_that_steps_cost():
    """A hostile policy drives agent_1 into the wall of the bare env: every violating step
    counts, the terminal one too, in each slot of two copies; the reset's infos are in
    ``reset_infos``."""
    total, last = _direct_costs()
    assert last[1] > 0 and total[1] > last[1]  # the episode violates up to its last step
    vec = shared_policy_vec_env(lambda: swarm_v0.parallel_env(**SWAP), copies=2)
    try:
        summed, infos = _vec_costs(vec, 2)
        reset_infos = vec.reset_infos
    finally:
        vec.close()
    np.testing.assert_array_equal(summed, np.tile(total, 2))
    assert [info["cost"] for info in infos] == [*last, *last]
    assert reset_infos == _start_infos() * 2


def test_plain_supersuit_hands_the_next_episodes_reset_infos_on_the_terminal_step():
    """Demonstration: SuperSuit merges the reset's infos over the terminal step's, so the
    last step's cost is that of the next episode's start (0 here) and the episode's sum is
    short by the terminal step's."""
    total, last = _direct_costs()
    vec = _plain_supersuit(lambda: swarm_v0.parallel_env(**SWAP))
    try:
        summed, infos = _vec_costs(vec, 1)
    finally:
        vec.close()
    start = [info["cost"] for info in _start_infos()]
    assert [info["cost"] for info in infos] == start == [0, 0]
    np.testing.assert_array_equal(summed, total - last)


# -------------------------------------------------------------------------- 3. time limits
class _LastStep(BaseParallelWrapper):
    """Keeps the observations of the last step."""

    observations: dict | None = None

    def step(self, actions):
        out = self.env.step(actions)
        self.observations = out[0]
        return out


def _run_to_the_end(make_vec, policy) -> tuple[np.ndarray, list, dict | None]:
    """Step ``policy(base)`` until the first episode ends; the dones, the infos and the
    observations the env returned at that step (None where ``make_vec`` copied the env)."""
    env = _LastStep(swarm_v0.parallel_env(**{**SWAP, "max_cycles": 400}))
    vec = make_vec(lambda: env)
    try:
        vec.reset()
        dones = np.zeros(vec.num_envs, dtype=bool)
        while not dones.any():
            vec.step_async(np.stack(list(policy(env.unwrapped).values())).astype(np.float32))
            _, _, dones, infos = vec.step_wait()
    finally:
        vec.close()
    return dones, infos, env.observations


def _push(base):
    return {a: PUSH[i] for i, a in enumerate(base.possible_agents)}


def _nominal(base):  # Table 5.1's PD law: both agents arrive (terminated)
    return base.input_to_action(base.nominal_inputs())


@pytest.mark.parametrize(
    ("policy", "truncated"), [(_push, True), (_nominal, False)], ids=["time_limit", "arrival"]
)
def test_episode_ends_are_marked_as_sb3_marks_them(policy, truncated):
    dones, infos, last = _run_to_the_end(shared_policy_vec_env, policy)
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is truncated
        np.testing.assert_array_equal(info["terminal_observation"], last[f"agent_{i}"])


def test_plain_supersuit_drops_time_limit_truncated():
    """Demonstration: a time-limit end reaches SB3 as a plain ``done``."""
    dones, infos, _ = _run_to_the_end(_plain_supersuit, _push)
    assert dones.all() and all("TimeLimit.truncated" not in info for info in infos)


# ----------------------------------------------------------------------------- bad input
def test_bad_input_is_named():
    env = swarm_v0.parallel_env(**SWAP)
    try:
        with pytest.raises(TypeError, match="got an env: pass a function"):
            shared_policy_vec_env(env)
    finally:
        env.close()
    with pytest.raises(ValueError, match="copies must be an integer >= 1"):
        shared_policy_vec_env(lambda: swarm_v0.parallel_env(**SWAP), copies=0)
    with pytest.raises(TypeError, match="must return a PettingZoo ParallelEnv"):
        shared_policy_vec_env(lambda: swarm_v0.env(**SWAP))


def test_a_copy_that_fails_releases_those_built():
    built: list = []

    def factory():
        if built:
            raise RuntimeError("second copy")
        built.append(swarm_v0.parallel_env(**SWAP))
        return built[-1]

    with pytest.raises(RuntimeError, match="second copy"):
        SharedPolicyVecEnv(factory, copies=2)
    with pytest.raises(RuntimeError, match="close"):
        built[0].reset()


def test_training_workflow_uses_the_public_class():
    from safe_envs.agents import parameter_sharing

    assert parameter_sharing.shared_policy_vec_env is shared_policy_vec_env
    assert parameter_sharing.SharedPolicyVecEnv is SharedPolicyVecEnv
    assert parameter_sharing.StepInfosOnly is StepInfosOnly
