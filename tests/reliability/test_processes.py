"""Processes and resources (issue 7): pickling, SB3 SubprocVecEnv, make / reset / close cycles,
determinism across processes and runs.

Every env runs bare and behind its safety filter: the four Gymnasium envs from ``gym.make``
(with Gymnasium's own wrappers) and ``SafetyFilter``, ``swarm_v0`` / ``dual_arm_v0`` and
``SharedSafetyFilter``. The default tests are short versions of the ``slow`` ones.
"""

from __future__ import annotations

import copy
import functools
import gc
import hashlib
import multiprocessing
import os
import pickle
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401  (registers the env ids)
from safe_envs._registration import ENVS
from safe_envs.envs.simulation import connected_clients
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

# one xdist worker runs this file (module fixture computed once)
pytestmark = pytest.mark.xdist_group("processes")

TEAMS = {"swarm_v0": swarm_v0, "dual_arm_v0": dual_arm_v0}
#: (kind, name, filtered) of every env
SINGLE = [("single", env_id, filtered) for env_id in ENVS for filtered in (False, True)]
MULTI = [("multi", name, filtered) for name in TEAMS for filtered in (False, True)]
CONFIGS = SINGLE + MULTI
#: entries of the infos that are wall-clock times, so differ from run to run
WALL_CLOCK = ("solve_time",)
#: modules the forkserver imports once, so that SubprocVecEnv workers start in a fraction of a
#: second (forked from it) instead of importing torch and the envs each (~20 s for 8 here)
PRELOAD = ["safe_envs.wrappers", "stable_baselines3.common.vec_env.subproc_vec_env"]


def config_id(config: tuple[str, str, bool]) -> str:
    _, name, filtered = config
    return f"{name.rsplit('/', 1)[-1]}-{'filtered' if filtered else 'bare'}"


def make_env(kind: str, name: str, filtered: bool):
    """The env of a config: ``gym.make`` (+ SafetyFilter) or ``parallel_env`` (+ shared)."""
    if kind == "single":
        env = gym.make(name)
        return SafetyFilter(env) if filtered else env
    env = TEAMS[name].parallel_env()
    return SharedSafetyFilter(env) if filtered else env


def random_actions(env, kind: str, rng: np.random.Generator):
    """A uniform action in the action space (float32, as a policy gives it)."""
    if kind == "single":
        return rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
    return {
        agent: rng.uniform(-1.0, 1.0, env.action_space(agent).shape).astype(np.float32)
        for agent in env.possible_agents
    }


def episode_over(kind: str, terminated, truncated) -> bool:
    if kind == "single":
        return bool(terminated or truncated)
    return any(terminated.values()) or any(truncated.values())


def leaves(value: Any, path: str = "") -> Iterator[tuple[str, np.ndarray]]:
    """Every number of a nested result as (path, array), wall-clock entries left out, in a
    fixed order: what two runs must agree on exactly."""
    if isinstance(value, dict):
        for key in value:  # insertion order: the env's own
            if key not in WALL_CLOCK:
                yield from leaves(value[key], f"{path}/{key}")
    elif isinstance(value, list | tuple):
        for k, item in enumerate(value):
            yield from leaves(item, f"{path}/{k}")
    elif isinstance(value, str):
        yield path, np.frombuffer(value.encode(), dtype=np.uint8)
    else:
        yield path, np.asarray(value if value is not None else np.nan)


def assert_same(first: Any, second: Any) -> None:
    """Equal structure and bit-for-bit equal numbers (NaN equal to NaN)."""
    a, b = list(leaves(first)), list(leaves(second))
    assert [p for p, _ in a] == [p for p, _ in b], "different keys / structure"
    for (path, x), (_, y) in zip(a, b, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape, f"{path}: {x!r} != {y!r}"
        assert np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"), f"{path}: {x!r} != {y!r}"


def digest(value: Any) -> str:
    """SHA-256 of :func:`leaves` (paths, dtypes, shapes and bytes)."""
    h = hashlib.sha256()
    for path, arr in leaves(value):
        h.update(f"{path}|{arr.dtype.str}|{arr.shape}|".encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def trajectory(kind: str, name: str, filtered: bool, seed: int, steps: int) -> list:
    """Reset with ``seed``, then ``steps`` seeded random actions (resetting, unseeded, at
    episode ends): every reset's and step's results, in order."""
    env = make_env(kind, name, filtered)
    rng = np.random.default_rng([seed, 1])
    try:
        out: list = [env.reset(seed=seed)]
        for _ in range(steps):
            result = env.step(random_actions(env, kind, rng))
            out.append(result)
            if episode_over(kind, result[2], result[3]):
                out.append(env.reset())
        return out
    finally:
        env.close()


def trajectories(configs: list, seed: int, steps: int) -> list:
    return [trajectory(*config, seed=seed, steps=steps) for config in configs]


def rss_mb() -> float:
    """Resident memory of this process [MB] (``/proc/self/statm``, Linux)."""
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def zombie_children() -> list[int]:
    """Pids of this process's children that exited and were never waited for."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] == "Z" and int(fields[1]) == os.getpid():
            found.append(int(entry.name))
    return found


def still_there(pids: list[int]) -> list[int]:
    """Of ``pids``, those still in the process table: running, or exited and not reaped."""
    return [pid for pid in pids if Path(f"/proc/{pid}").exists()]


@pytest.fixture
def clients():
    """The connected PyBullet client ids when the test starts; asserts none is left open."""
    before = connected_clients()
    yield before
    assert connected_clients() == before, "the test left PyBullet clients connected"


# ---------------------------------------------------------------------- pickling
@pytest.mark.parametrize("config", CONFIGS, ids=config_id)
def test_pickled_env_continues_the_same_trajectory(config, clients):
    """Pickled mid-episode (after an episode end and a reset), the copy has its own client
    and then gives exactly the observations, rewards, flags and infos of the original."""
    kind = config[0]
    env = make_env(*config)
    copy_ = None
    try:
        rng = np.random.default_rng(3)
        env.reset(seed=11)
        for _ in range(25):
            if episode_over(kind, *env.step(random_actions(env, kind, rng))[2:4]):
                env.reset()
        copy_ = pickle.loads(pickle.dumps(env))
        base, twin = env.unwrapped, copy_.unwrapped
        assert twin is not base and twin.sim.client._client != base.sim.client._client
        assert len(connected_clients()) == len(clients) + 2
        if kind == "single":
            assert twin.spec == base.spec
            assert twin.np_random.bit_generator.state == base.np_random.bit_generator.state
        for _ in range(40):
            action = random_actions(env, kind, rng)
            first, second = env.step(action), copy_.step(copy.deepcopy(action))
            assert_same(first, second)
            if episode_over(kind, *first[2:4]):
                assert_same(env.reset(), copy_.reset())
        assert_same(env.unwrapped.constraint_values(), copy_.unwrapped.constraint_values())
    finally:
        env.close()
        if copy_ is not None:
            copy_.close()
            assert copy_.unwrapped.sim.closed


@pytest.mark.parametrize("config", [SINGLE[4], MULTI[0]], ids=config_id)  # cart-pole, swarm: cheap
def test_pickle_before_reset_keeps_configuration_and_rng(config, clients):
    """An env never reset: the copy has the same arguments and Generator state, so the same
    unseeded reset."""
    kind, name, _ = config
    kwargs = {"physics_substeps": 3} if kind == "single" else {"n": 5, "start_noise": 0.01}
    env = gym.make(name, **kwargs) if kind == "single" else TEAMS[name].parallel_env(**kwargs)
    twin = pickle.loads(pickle.dumps(env))
    try:
        if kind == "single":
            assert twin.unwrapped.physics_substeps == 3
        else:
            assert twin.possible_agents == env.possible_agents and twin.n == 5
        assert_same(env.reset(), twin.reset())  # no seed: from each Generator as it was
        assert_same(env.reset(), twin.reset())
    finally:
        env.close()
        twin.close()


def test_aec_form_pickles(clients):
    """PettingZoo's AEC form (``swarm_v0.env()``) round-trips mid-cycle too."""
    env = swarm_v0.env(n=3)
    env.reset(seed=2)
    for _ in range(7):  # two full cycles and one agent of the third
        env.step(np.full(2, 0.5, dtype=np.float32))
    twin = pickle.loads(pickle.dumps(env))
    try:
        for _ in range(5):
            assert twin.agent_selection == env.agent_selection
            assert_same(env.last(), twin.last())
            env.step(np.full(2, -0.5, dtype=np.float32))
            twin.step(np.full(2, -0.5, dtype=np.float32))
    finally:
        env.close()
        twin.close()


def test_deepcopy_and_closed_env(clients):
    """``copy.deepcopy`` takes the same path; a closed env unpickles closed (no client)."""
    env = make_env("single", "safe_envs/SafePointMass-v0", True)
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    try:
        assert_same(env.step(np.ones(2)), twin.step(np.ones(2)))
        assert isinstance(twin, SafetyFilter) and twin.control is not env.control
    finally:
        env.close()
        twin.close()
    again = pickle.loads(pickle.dumps(twin))
    assert again.unwrapped.sim.closed and connected_clients() == clients


def test_state_changed_outside_step_warns(clients):
    """A replay cannot know about state written from outside: the round trip says so."""
    env = gym.make("safe_envs/SafePointMass-v0")
    env.reset(seed=0)
    env.step(np.zeros(2))
    env.unwrapped.velocity = env.unwrapped.velocity + 0.1
    with pytest.warns(RuntimeWarning, match="did not reproduce"):
        twin = pickle.loads(pickle.dumps(env))
    env.close()
    twin.close()


# ---------------------------------------------------------------------- SubprocVecEnv
def _single_worker_env(env_id: str, filtered: bool) -> gym.Env:
    return ClientCount(make_env("single", env_id, filtered))


class ClientCount(gym.Wrapper):
    """Answers ``env_method("open_clients")`` in a SubprocVecEnv worker."""

    def open_clients(self) -> int:
        return len(connected_clients())


@pytest.fixture(scope="module")
def forkserver():
    """SB3's default start method, with the heavy imports preloaded in the server."""
    multiprocessing.set_forkserver_preload([*PRELOAD, __name__])
    return "forkserver"


def run_subproc_vec_env(env_id: str, filtered: bool, steps: int, start_method: str) -> dict:
    """8 workers, ``steps`` steps of all 8 with random actions (SB3 resets at episode ends);
    the workers' client counts before and after their envs close, and their exit codes."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    start = time.perf_counter()
    venv = SubprocVecEnv(
        [functools.partial(_single_worker_env, env_id, filtered)] * 8, start_method=start_method
    )
    started = time.perf_counter()
    try:
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        shape = (venv.num_envs, *venv.action_space.shape)
        episodes = 0
        for _ in range(steps):
            _, _, dones, infos = venv.step(rng.uniform(-1.0, 1.0, shape).astype(np.float32))
            episodes += int(dones.sum())
            assert all(info["cost"] >= 0 for info in infos)
        stepped = time.perf_counter()
        open_before = venv.env_method("open_clients")
        venv.env_method("close")
        open_after = venv.env_method("open_clients")
    finally:
        venv.close()
    return {
        "start_s": started - start,
        "step_s": stepped - started,
        "close_s": time.perf_counter() - stepped,
        "episodes": episodes,
        "open_before": open_before,
        "open_after": open_after,
        "exitcodes": [p.exitcode for p in venv.processes],
        "pids": [p.pid for p in venv.processes],
    }


def check_subproc(result: dict) -> None:
    assert result["open_before"] == [1] * 8  # one client per env, filtered or not
    assert result["open_after"] == [0] * 8
    assert result["exitcodes"] == [0] * 8
    assert still_there(result["pids"]) == [] and zombie_children() == []


@pytest.mark.parametrize(
    "config", [SINGLE[1], SINGLE[4], SINGLE[7]], ids=config_id
)  # an arm with filter, cart-pole bare, point mass with filter
def test_subproc_vec_env_short(config, forkserver, clients):
    result = run_subproc_vec_env(config[1], config[2], 100, forkserver)
    check_subproc(result)


@pytest.mark.slow
@pytest.mark.parametrize("config", SINGLE, ids=config_id)
def test_subproc_vec_env_10k_steps(config, forkserver, clients):
    """10^4 steps of each of the 8 workers (8 x 10^4 env steps), closing cleanly."""
    result = run_subproc_vec_env(config[1], config[2], 10_000, forkserver)
    print(config_id(config), {k: v for k, v in result.items() if k.endswith("_s")})
    check_subproc(result)
    assert result["episodes"] >= 8  # every worker reset at least once


def _team_worker(name: str, filtered: bool, seed: int, steps: int, results) -> None:
    """One process: the parameter-sharing VecEnv of one team (what SB3 trains on), ``steps``
    random steps, closed; reports the client counts around the close."""
    from safe_envs.agents.parameter_sharing import shared_policy_vec_env

    venv = shared_policy_vec_env(functools.partial(make_env, "multi", name, filtered))
    venv.seed(seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    shape = (venv.num_envs, *venv.action_space.shape)
    episodes = 0
    for _ in range(steps):
        _, _, dones, _ = venv.step(rng.uniform(-1.0, 1.0, shape).astype(np.float32))
        episodes += int(dones.all())
    before = len(connected_clients())
    venv.close()
    results.put((seed, before, len(connected_clients()), episodes))


def run_team_processes(name: str, filtered: bool, steps: int, start_method: str) -> dict:
    """8 processes, each stepping one team ``steps`` times through parameter sharing."""
    pytest.importorskip("supersuit")
    context = multiprocessing.get_context(start_method)
    results = context.Queue()
    start = time.perf_counter()
    workers = [
        context.Process(target=_team_worker, args=(name, filtered, seed, steps, results))
        for seed in range(8)
    ]
    for worker in workers:
        worker.start()
    reports = sorted(results.get(timeout=600) for _ in workers)
    for worker in workers:
        worker.join(timeout=60)
    return {
        "wall_s": time.perf_counter() - start,
        "reports": reports,
        "exitcodes": [w.exitcode for w in workers],
        "pids": [w.pid for w in workers],
    }


def check_teams(result: dict) -> None:
    assert [(before, after) for _, before, after, _ in result["reports"]] == [(1, 0)] * 8
    assert result["exitcodes"] == [0] * 8
    assert still_there(result["pids"]) == [] and zombie_children() == []


def test_team_processes_short(forkserver, clients):
    check_teams(run_team_processes("swarm_v0", True, 50, forkserver))


@pytest.mark.slow
@pytest.mark.parametrize("config", MULTI, ids=config_id)
def test_team_processes_10k_steps(config, forkserver, clients):
    result = run_team_processes(config[1], config[2], 10_000, forkserver)
    print(config_id(config), f"{result['wall_s']:.1f} s", result["reports"])
    check_teams(result)
    assert all(episodes >= 1 for *_, episodes in result["reports"])


# ---------------------------------------------------------------------- resources
#: RSS growth allowed over the measured cycles [MB]: allocator noise (glibc keeps freed pages,
#: Python's arenas fragment). Measured over cycles 100-1000: <= 0.3 MB for most envs, 2.2 MB
#: for dual_arm_v0 in a test session (flat, +0.02 MB, over 3,000 cycles in a fresh process);
#: one leaked client would be ~28 MB, a 4 KB leak per cycle 3.6 MB
RSS_TOLERANCE_MB = 4.0


def make_reset_close(config, cycles: int, warm_up: int) -> dict:
    """``cycles`` make / reset / close cycles; the client count before and after, the RSS
    after ``warm_up`` cycles (first imports, PyBullet's URDF cache) and at the end."""
    gc.collect()
    before, rss = len(connected_clients()), {}
    start = time.perf_counter()
    for k in range(cycles):
        env = make_env(*config)
        env.reset(seed=k)
        env.close()
        if k + 1 in (warm_up, cycles):
            gc.collect()
            rss[k + 1] = rss_mb()
    return {
        "clients": (before, len(connected_clients())),
        "rss_mb": rss,
        "s_per_cycle": (time.perf_counter() - start) / cycles,
    }


def bare(configs):
    return [c for c in configs if not c[2]]


@pytest.mark.parametrize("config", bare(CONFIGS), ids=config_id)
def test_make_reset_close_cycles_short(config, clients):
    """25 cycles: a leaked client per cycle would add ~400 MB over the last 15 (measured
    growth: <= 2.5 MB, the first-use allocations of dual_arm_v0 in a fresh process)."""
    result = make_reset_close(config, 25, warm_up=10)
    assert result["clients"][1] == result["clients"][0]
    assert result["rss_mb"][25] - result["rss_mb"][10] < RSS_TOLERANCE_MB


@pytest.mark.slow
@pytest.mark.parametrize("config", bare(CONFIGS), ids=config_id)
def test_make_reset_close_1000_cycles(config, clients):
    result = make_reset_close(config, 1000, warm_up=100)
    print(config_id(config), result)
    assert result["clients"][1] == result["clients"][0]
    assert result["rss_mb"][1000] - result["rss_mb"][100] < RSS_TOLERANCE_MB


# ---------------------------------------------------------------------- determinism
def _in_fresh_interpreter(seed: int, steps: int, hash_seed: str) -> list[str]:
    """Digests of every config's trajectory from a new ``python`` (own PYTHONHASHSEED)."""
    code = (
        "import sys; sys.path[:0] = sys.argv[1:2]; import test_processes as t; "
        f"print('digests:', *(t.digest(x) for x in t.trajectories(t.CONFIGS, {seed}, {steps})))"
    )
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    done = subprocess.run(
        [sys.executable, "-c", code, str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=True,
    )
    # PyBullet prints to stdout from C when a client connects: take the one line of ours
    (line,) = (x for x in done.stdout.splitlines() if x.startswith("digests:"))
    return line.split()[1:]


def check_determinism(seed: int, steps: int) -> None:
    here = trajectories(CONFIGS, seed, steps)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        there = pool.apply(trajectories, (CONFIGS, seed, steps))
    for config, first, second in zip(CONFIGS, here, there, strict=True):
        try:
            assert_same(first, second)
        except AssertionError as error:
            raise AssertionError(f"{config_id(config)}: {error}") from None
    expected = [digest(x) for x in here]
    for hash_seed in ("1", "2"):
        found = _in_fresh_interpreter(seed, steps, hash_seed)
        wrong = [config_id(c) for c, a, b in zip(CONFIGS, expected, found, strict=True) if a != b]
        assert not wrong, f"PYTHONHASHSEED={hash_seed}: other trajectories for {wrong}"


def test_same_seed_same_trajectory_across_processes():
    check_determinism(seed=5, steps=60)


@pytest.mark.slow
def test_same_seed_same_trajectory_across_processes_long():
    check_determinism(seed=6, steps=1500)
