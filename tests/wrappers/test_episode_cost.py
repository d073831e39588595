"""The episode's cost where standard logging reads it (issue 23, item 2).

SB3's ``Monitor(info_keywords=...)`` (and rl-zoo3's ``monitor_kwargs``, which pass through
``make_vec_env``) copy the named keys from the final step's info only, so
``info_keywords=("cost",)`` logged the last step's count. Every info carries
``episode_cost``, the sum of ``info["cost"]`` over the steps since reset: these tests check it
against the sum of the per-step costs through SB3's ``Monitor`` (monitor.csv and
``info["episode"]``), ``make_vec_env`` / ``DummyVecEnv``, Gymnasium's
``RecordEpisodeStatistics`` (single env and ``make_vec``), a diverged-physics step, and the
multi-agent envs (per agent; through the parameter-sharing VecEnv and ``VecMonitor``). Each
scenario is run bare, where it violates, and behind the filter, where it is 0.
"""

from __future__ import annotations

import csv
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RecordEpisodeStatistics
from gymnasium.wrappers.vector import RecordEpisodeStatistics as VectorRecordEpisodeStatistics
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecMonitor

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs.agents.parameter_sharing import shared_policy_vec_env
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

ENV_ID = "safe_envs/SafePointMass-v0"
#: 100 steps pushing into the corner: the walls are crossed after ~50 (two per step after)
EPISODE = {"walls": True, "max_episode_steps": 100}
INTO_THE_CORNER = np.array([-1.0, -1.0])


def _logged(directory: Path) -> list[int]:
    """The ``episode_cost`` column of every monitor.csv in ``directory`` (without pandas,
    which SB3's ``load_results`` needs): Monitor writes a JSON comment line, then a header."""
    values = []
    for path in sorted(Path(directory).glob("*monitor.csv")):
        with path.open() as file:
            file.readline()
            values += [int(row["episode_cost"]) for row in csv.DictReader(file)]
    return values


def _point_mass(filtered: bool) -> gym.Env:
    env = gym.make(ENV_ID, **EPISODE)
    return SafetyFilter(env) if filtered else env


def _episode(env: gym.Env, seed: int) -> tuple[list[int], dict]:
    """Per-step costs and the final info of one episode pushing into the corner."""
    _, info = env.reset(seed=seed)
    assert info["episode_cost"] == 0  # no step yet
    costs = []
    while True:
        _, _, terminated, truncated, info = env.step(INTO_THE_CORNER)
        costs.append(info["cost"])
        assert info["episode_cost"] == sum(costs)  # a running sum, in every step's info
        if terminated or truncated:
            return costs, info


@pytest.mark.parametrize("filtered", [False, True])
def test_sb3_monitor_logs_the_episodes_cost(tmp_path, filtered):
    env = Monitor(_point_mass(filtered), str(tmp_path / "run"), info_keywords=("episode_cost",))
    try:
        episodes = [_episode(env, seed) for seed in (0, 1)]
    finally:
        env.close()
    sums = [sum(costs) for costs, _ in episodes]
    for (_, info), total in zip(episodes, sums, strict=True):
        assert info["episode"]["episode_cost"] == total
        assert type(info["episode_cost"]) is type(info["cost"]) is int  # a count, as cost
    logged = _logged(tmp_path)
    assert logged == sums
    if filtered:
        assert sums == [0, 0]
    else:  # the scenario violates, and the last step's cost is not the episode's
        assert min(sums) > 50
        assert all(costs[-1] < sum(costs) for costs, _ in episodes)


@pytest.mark.parametrize("filtered", [False, True])
def test_make_vec_env_monitor_kwargs_log_the_episodes_cost(tmp_path, filtered):
    """rl-zoo3's path: ``make_vec_env(..., monitor_kwargs=...)`` puts the Monitor inside the
    env wrapper (the filter here) and DummyVecEnv hands the final step's info on."""
    venv = make_vec_env(
        ENV_ID,
        n_envs=2,
        seed=0,
        env_kwargs=EPISODE,
        wrapper_class=SafetyFilter if filtered else None,
        monitor_dir=str(tmp_path),
        monitor_kwargs={"info_keywords": ("episode_cost",)},
    )
    try:
        venv.reset()
        running = np.zeros(2, dtype=int)
        ended = []
        for _ in range(150):
            _, _, dones, infos = venv.step(np.tile(INTO_THE_CORNER, (2, 1)))
            for i, info in enumerate(infos):
                running[i] += info["cost"]
                if dones[i]:
                    assert info["episode"]["episode_cost"] == running[i]
                    ended.append(int(running[i]))
                    running[i] = 0  # the next step is the new episode's first
    finally:
        venv.close()
    assert len(ended) == 2
    assert sorted(_logged(tmp_path)) == sorted(ended)
    assert ended == [0, 0] if filtered else min(ended) > 50


@pytest.mark.parametrize("filtered", [False, True])
def test_record_episode_statistics_ends_with_the_episodes_cost(filtered):
    env = RecordEpisodeStatistics(_point_mass(filtered))
    try:
        costs, info = _episode(env, 0)
    finally:
        env.close()
    assert "episode" in info and info["episode"]["l"] == len(costs)
    assert info["episode_cost"] == sum(costs)
    assert sum(costs) == 0 if filtered else sum(costs) > 50


@pytest.mark.parametrize("autoreset", ["next_step", "same_step"])
@pytest.mark.parametrize("filtered", [False, True])
def test_make_vec_gives_the_episodes_cost_on_its_last_step(filtered, autoreset):
    """Gymnasium's SyncVectorEnv (make_vec) under the vector RecordEpisodeStatistics: the
    step that ends an env's episode (next-step autoreset), or its ``final_info`` (same-step),
    has the episode's cost; the reset that follows starts at 0."""
    mode = gym.vector.AutoresetMode[autoreset.upper()]
    wrappers = [SafetyFilter] if filtered else []
    venv = VectorRecordEpisodeStatistics(
        gym.make_vec(
            ENV_ID,
            num_envs=2,
            vectorization_mode="sync",
            vector_kwargs={"autoreset_mode": mode},
            wrappers=wrappers,
            **EPISODE,
        )
    )
    try:
        _, infos = venv.reset(seed=0)
        np.testing.assert_array_equal(infos["episode_cost"], [0, 0])
        running = np.zeros(2, dtype=int)
        restart = np.zeros(2, dtype=bool)
        ended = []
        for _ in range(205):
            _, _, terminated, truncated, infos = venv.step(np.tile(INTO_THE_CORNER, (2, 1)))
            done = terminated | truncated
            for i in range(2):
                if restart[i]:  # next-step autoreset: this info is the reset's
                    assert infos["episode_cost"][i] == 0
                    running[i] = 0
                    continue
                if mode is gym.vector.AutoresetMode.SAME_STEP and done[i]:
                    final = infos["final_info"]
                    running[i] += final["cost"][i]
                    assert final["episode_cost"][i] == running[i]
                    assert infos["episode_cost"][i] == 0  # the new episode's reset info
                    ended.append(int(running[i]))
                    running[i] = 0
                    continue
                running[i] += infos["cost"][i]
                assert infos["episode_cost"][i] == running[i]
                if done[i]:
                    assert infos["_episode"][i]  # RecordEpisodeStatistics ended it here
                    ended.append(int(running[i]))
            restart = done if mode is gym.vector.AutoresetMode.NEXT_STEP else restart
    finally:
        venv.close()
    assert len(ended) == 4
    assert ended == [0] * 4 if filtered else min(ended) > 50


@pytest.mark.parametrize("filtered", [False, True])
def test_a_diverged_step_keeps_the_episodes_cost(tmp_path, filtered):
    """The diverged step repeats the last finite info, its cost included: that cost is the
    step's, so ``episode_cost`` counts it and stays the sum the user sees."""
    env = gym.make(ENV_ID, walls=True)
    if filtered:
        env = SafetyFilter(env, max_action=float("inf"))
    env = Monitor(env, str(tmp_path / "run"), info_keywords=("episode_cost",))
    try:
        env.reset(seed=0)
        costs = []
        for _ in range(70):  # the bare env crosses the walls after ~50 steps
            *_, info = env.step(INTO_THE_CORNER)
            costs.append(info["cost"])
        # A state beyond float32 (the filter, its bound lifted, applies ~4e84 [m/s^2]).
        with np.errstate(over="ignore"):
            _, _, terminated, _, info = env.step([1e100, 1e100])
        costs.append(info["cost"])
    finally:
        env.close()
    assert terminated and info["physics_diverged"]
    assert info["episode_cost"] == info["episode"]["episode_cost"] == sum(costs)
    assert _logged(tmp_path) == [sum(costs)]
    assert sum(costs) == 0 if filtered else costs[-1] == 2 and sum(costs) > 20


MULTIAGENT = pytest.mark.parametrize(
    "module, kwargs, steps",
    [
        (swarm_v0, {"scenario": "swap", "max_cycles": 150}, 150),
        (dual_arm_v0, {"max_cycles": 3000}, 3000),
    ],
    ids=["swarm_v0", "dual_arm_v0"],
)


def _nominal_actions(env) -> dict:
    base = env.unwrapped
    return base.input_to_action(base.nominal_inputs())


@MULTIAGENT
@pytest.mark.parametrize("filtered", [False, True])
def test_each_agent_ends_with_its_own_episodes_cost(module, kwargs, steps, filtered):
    """The thesis's nominal control without the filter violates (each agent counts the
    constraints involving it); ``episode_cost`` is each agent's own running sum."""
    env = module.parallel_env(**kwargs)
    if filtered:
        env = SharedSafetyFilter(env)
    try:
        _, infos = env.reset(seed=0)
        assert {name: info["episode_cost"] for name, info in infos.items()} == dict.fromkeys(
            env.possible_agents, 0
        )
        sums = dict.fromkeys(env.possible_agents, 0)
        for _ in range(steps):
            _, _, _, _, infos = env.step(_nominal_actions(env))
            for name, info in infos.items():
                sums[name] += info["cost"]
                assert info["episode_cost"] == sums[name]
                assert type(info["episode_cost"]) is type(info["cost"]) is int
        assert not env.agents  # the episode has ended
    finally:
        env.close()
    if filtered:
        assert set(sums.values()) == {0}
    else:
        assert min(sums.values()) > 0


@pytest.mark.parametrize("module", [swarm_v0, dual_arm_v0], ids=["swarm_v0", "dual_arm_v0"])
def test_a_diverged_multiagent_step_keeps_the_episodes_cost(module):
    env = module.parallel_env()
    try:
        env.reset(seed=0)
        sums = dict.fromkeys(env.possible_agents, 0)
        for magnitude in (1.0, 1.0, 1e300):
            actions = {name: np.full(env.action_space(name).shape, magnitude) for name in sums}
            *_, infos = env.step(actions)
            for name, info in infos.items():
                sums[name] += info["cost"]
                assert info["episode_cost"] == sums[name]
        assert all(info["physics_diverged"] for info in infos.values())
    finally:
        env.close()


def test_vec_monitor_logs_each_agents_episode_cost_through_parameter_sharing(tmp_path):
    """Multi-agent training's VecEnv (one slot per agent, automatic reset): SB3's
    ``VecMonitor(info_keywords=("episode_cost",))`` logs each agent's episode cost."""
    venv = VecMonitor(
        shared_policy_vec_env(lambda: swarm_v0.parallel_env(scenario="swap", max_cycles=150)),
        str(tmp_path / "run"),
        info_keywords=("episode_cost",),
    )
    try:
        venv.seed(0)
        venv.reset()
        base = venv.venv.venv.vec_envs[0].par_env.unwrapped
        running = np.zeros(venv.num_envs, dtype=int)
        logged = []
        for _ in range(150):
            u = base.nominal_inputs()
            _, _, dones, infos = venv.step(u / base.max_acceleration)
            for i, info in enumerate(infos):
                running[i] += info["cost"]
                if dones[i]:
                    assert info["episode"]["episode_cost"] == running[i]
                    logged.append(int(running[i]))
        assert dones.all()
    finally:
        venv.close()
    assert min(logged) > 0  # the bare swap collides
    assert sorted(_logged(tmp_path)) == sorted(logged)
