"""rl-baselines3-zoo as a supported path (docs/rl-zoo.md): the zoo's own train / enjoy /
record_video on our ids through ``python -m safe_envs.zoo``, with the package's config.

The zoo runs in child processes: importing rl_zoo3 replaces gymnasium's TimeLimit for the
whole process, which must not leak into the other tests (tests/agents/zoo_probe.py is what the
child loads). A tiny budget: short episodes and a strong actuator, so the untrained policy
meets the constraints within a few episodes -- the bare run violates, the filtered one does not.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import safe_envs  # noqa: F401
from safe_envs.agents.extras import MissingExtra
from safe_envs.zoo import config_path, main, zoo_argv

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
ENV_ID = "safe_envs/SafePointMass-v0"
RUN_NAME = "safe_envs-SafePointMass-v0"  # the zoo's folder name for the id
ENV_KWARGS = ["max_episode_steps:100", "max_acceleration:10.0"]
TINY = ["n_envs:1", "n_steps:64", "batch_size:64", "n_epochs:1", "normalize:True"]
TIMESTEPS = "320"  # 5 rollouts of 64 steps: 3 finished episodes of 100 steps

FILTER = "safe_envs.wrappers.safety_filter.SafetyFilter"
# What the zoo puts under the filter: its Monitor and gym.make's own wrappers (the zoo's
# import replaces TimeLimit by its subclass); nothing that changes actions.
BOOKKEEPING = [
    "stable_baselines3.common.monitor.Monitor",
    "rl_zoo3.gym_patches.PatchedTimeLimit",
    "gymnasium.wrappers.common.OrderEnforcing",
    "gymnasium.wrappers.common.PassiveEnvChecker",
    "safe_envs.envs.point_mass.SafePointMassEnv",
]
ABOVE = [
    "stable_baselines3.common.vec_env.vec_normalize.VecNormalize",
    "stable_baselines3.common.vec_env.dummy_vec_env.DummyVecEnv",
]

# One worker runs the module: its fixture (the zoo's runs) is built once.
pytestmark = pytest.mark.xdist_group("rl_zoo")
needs_zoo = pytest.mark.skipif(
    importlib.util.find_spec("rl_zoo3") is None,
    reason="rl-baselines3-zoo is not installed: pip install 'safe-envs[zoo]'",
)


def child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(HERE)])}


def monitor_rows(run: Path) -> list[dict[str, str]]:
    with (run / "0.monitor.csv").open() as handle:
        next(handle)  # the JSON header line
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def zoo(tmp_path_factory):
    """One child process: the filtered training run, the same run with the filter taken out of
    the config, then the zoo's enjoy on the filtered run."""
    tmp = tmp_path_factory.mktemp("zoo")

    def train(name: str, *extra: str) -> list[str]:
        # The config's callback, and a probe that records the training env's stack.
        probe = {"zoo_probe.WrapperStackProbe": {"path": str(tmp / f"{name}.json")}}
        callbacks = f"callback:['safe_envs.agents.callbacks.SafetyMetricsCallback', {probe!r}]"
        return [
            *f"train --algo ppo --env {ENV_ID} --seed 0 --eval-freq -1 -n {TIMESTEPS}".split(),
            *("-f", str(tmp / name), "--env-kwargs", *ENV_KWARGS),
            *("--hyperparams", *TINY, callbacks, *extra),
        ]

    job = {
        "commands": [
            train("filtered"),
            train("bare", "env_wrapper:None"),
            [
                *f"enjoy --algo ppo --env {ENV_ID} -n 150 --no-render -f".split(),
                str(tmp / "filtered"),
            ],
        ],
        "log_folder": str(tmp / "filtered"),
        "algo": "ppo",
        "env_id": ENV_ID,
        "out": str(tmp / "found.json"),
    }
    done = subprocess.run(
        [sys.executable, str(HERE / "zoo_probe.py"), json.dumps(job)],
        env=child_env(),
        cwd=tmp,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    runs = {name: tmp / name / "ppo" / f"{RUN_NAME}_1" for name in ("filtered", "bare")}
    probes = {name: json.loads((tmp / f"{name}.json").read_text()) for name in runs}
    found = json.loads((tmp / "found.json").read_text())
    return {
        "tmp": tmp,
        "runs": runs,
        "probes": probes,
        "found": found,
        "stdout": done.stdout,
    }


@needs_zoo
def test_zoo_train_puts_the_filter_directly_on_the_env(zoo):
    """The config's env_wrapper puts SafetyFilter on top of the zoo's Monitor and gym.make's
    wrappers only; VecNormalize sits above it. Taken out, the stack is the zoo's bare one."""
    filtered, bare = zoo["probes"]["filtered"]["stack"], zoo["probes"]["bare"]["stack"]
    assert filtered["env"] == [FILTER, *BOOKKEEPING]
    assert filtered["vec"] == ABOVE
    assert bare["env"] == BOOKKEEPING


@needs_zoo
def test_zoo_training_behind_the_filter_keeps_the_constraints(zoo):
    """Same seed, same budget: the bare run violates the constraints, the filtered one
    intervenes and has no violation -- in the probe's tally of the training infos, in the
    Monitor file, and in the shipped callback's logged safety metrics."""
    filtered, bare = zoo["probes"]["filtered"]["episodes"], zoo["probes"]["bare"]["episodes"]
    assert len(filtered) == len(bare) == 3
    assert sum(e["cost"] for e in bare) > 0
    assert sum(e["interventions"] for e in bare) == 0
    assert [e["cost"] for e in filtered] == [0, 0, 0]
    assert sum(e["interventions"] for e in filtered) > 0

    run = zoo["runs"]["filtered"]
    assert (run / f"{RUN_NAME}.zip").is_file()
    assert (run / RUN_NAME / "vecnormalize.pkl").is_file()
    rows = monitor_rows(run)
    assert len(rows) == 3
    # The Monitor column is each episode's total cost (not its last step's).
    for name, episodes in (("filtered", filtered), ("bare", bare)):
        column = [int(float(r["episode_cost"])) for r in monitor_rows(zoo["runs"][name])]
        assert column == [e["cost"] for e in episodes]
    # SafetyMetricsCallback from the config (no path: the zoo's logger only) logged its rows.
    assert zoo["stdout"].count("episode_interventions") >= 2


@needs_zoo
def test_zoo_playback_acts_behind_the_run_filter(zoo):
    """enjoy and record_video rebuild the run's env from its saved config: the same stack,
    the filter on top, the saved VecNormalize statistics above."""
    assert zoo["found"]["playback_stack"]["env"] == [FILTER, *BOOKKEEPING]
    assert zoo["found"]["playback_stack"]["vec"] == ABOVE
    assert "Mean episode length" in zoo["stdout"]  # enjoy's summary


@needs_zoo
def test_zoo_config_filters_every_single_agent_env(zoo):
    stacks = zoo["found"]["config_wrappers"]
    assert set(stacks) == {
        "safe_envs/SafeReach-v0",
        "safe_envs/SafeReachTorque-v0",
        "safe_envs/SafeCartPole-v0",
        "safe_envs/SafePointMass-v0",
    }
    for names in stacks.values():
        assert names[:-1] == [FILTER, *BOOKKEEPING[1:-1]]  # on gym.make's own wrappers


@needs_zoo
def test_zoo_record_video_runs_on_our_ids(zoo):
    """``python -m rl_zoo3.record_video`` cannot find our ids (it has no --gym-packages);
    ``python -m safe_envs.zoo record_video`` registers them first."""
    videos = zoo["tmp"] / "videos"
    done = subprocess.run(
        [
            *(sys.executable, "-m", "safe_envs.zoo"),
            *f"record_video --algo ppo --env {ENV_ID} -n 40".split(),
            *("-f", str(zoo["tmp"] / "filtered"), "-o", str(videos)),
        ],
        env=child_env(),
        cwd=zoo["tmp"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (video,) = videos.glob("*.mp4")
    import imageio.v3 as iio

    frames = iio.imread(video)
    assert frames.shape[0] >= 40 and frames.shape[-1] == 3
    assert frames.std() > 1.0  # a scene, not a blank frame


def test_zoo_without_rl_zoo3_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rl_zoo3", None)  # import rl_zoo3 raises ImportError
    with pytest.raises(MissingExtra, match=r"pip install 'safe-envs\[zoo\]'"):
        main(["record_video", "--env", ENV_ID])


def test_zoo_rejects_unknown_scripts():
    with pytest.raises(ValueError, match=r"unknown zoo script 'plot'.*train, enjoy, record_video"):
        main(["plot"])


def test_zoo_train_uses_the_package_config_only_for_our_ids():
    pytest.importorskip("yaml")  # PyYAML reads the config (rl_zoo3 brings it)
    path = str(config_path("ppo"))
    args = ["--algo", "ppo", "--env", ENV_ID]
    assert zoo_argv("train", args) == [*args, "--conf-file", path]
    assert zoo_argv("train", ["--env", ENV_ID]) == ["--env", ENV_ID, "--conf-file", path]
    mine = [*args, "-conf", "mine.yml"]
    assert zoo_argv("train", mine) == mine
    assert zoo_argv("train", ["--env", "CartPole-v1"]) == ["--env", "CartPole-v1"]
    sac = ["--algo", "sac", "--env", ENV_ID]
    assert zoo_argv("train", sac) == sac  # no shipped config: the zoo's own
    assert zoo_argv("enjoy", args) == args
    with pytest.raises(ValueError, match=r"no zoo config for algo 'sac'.*--conf-file"):
        config_path("sac")


def test_metrics_callback_without_a_path_keeps_the_episodes_and_writes_no_file(
    tmp_path, monkeypatch
):
    """The zoo builds callbacks from fixed config kwargs: SafetyMetricsCallback() needs none."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from safe_envs.agents.callbacks import SafetyMetricsCallback
    from safe_envs.wrappers import SafetyFilter

    monkeypatch.chdir(tmp_path)
    vec = make_vec_env(lambda: SafetyFilter(gym.make(ENV_ID, max_episode_steps=50)), seed=0)
    callback = SafetyMetricsCallback()
    model = PPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(128, callback=callback)
    vec.close()
    assert [record.length for record in callback.records] == [50, 50]
    assert list(tmp_path.iterdir()) == []
