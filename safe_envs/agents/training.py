"""Train stable-baselines3 agents on any safe_envs env, with the safety filter in the loop.

With ``filter="invariance"`` or ``"cbf"`` the filter sits between the learner and the env
during training (the safe way: every explored action is made safe before it is applied, and
the learner sees the filtered transition); with ``"none"`` the agent learns bare and can be
filtered at deployment (``evaluate --filter``). Multi-agent envs are trained with parameter
sharing: SuperSuit turns the (filtered) ParallelEnv into a vector env with one slot per agent,
so one policy acts for every agent.

Single-agent envs run as ``n_envs`` copies (a hyperparameter, fixed per env in the TOML
files), each behind its own filter, in worker processes (at most one per usable core and per
copy; ``vec_env = "auto"``: one per idle core, none when fewer than two are idle) or in
this process (:mod:`safe_envs.agents.vector`). What a run computes depends on the seed, the
hyperparameters (``n_envs`` among them), ``torch_threads`` and the installed versions, not on
the number of cores or workers (docs/workflow.md, "Same seed, same run").

A run directory holds ``config.json`` (everything needed to rebuild env and policy, and the
run's status), ``model.zip``, ``episodes.csv`` (one row per training episode, see
:mod:`safe_envs.agents.episodes`), ``metrics.json`` (their summary), ``tb/`` (TensorBoard)
and ``checkpoints/``.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:
    import gymnasium as gym
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.vec_env import VecEnv

    from .episodes import EpisodeRecord

from .envs import check_env_id, check_filter, env_name, is_multiagent, make_env
from .episodes import aggregate
from .extras import require
from .hyperparams import (
    TRAINER_KEYS,
    VEC_ENVS,
    algorithm_spec,
    check_algorithm,
    load_hyperparams,
)

CONFIG = "config.json"
MODEL = "model.zip"
EPISODES = "episodes.csv"
METRICS = "metrics.json"
#: running mean / variance of the observations of a ``normalize = true`` run
NORMALIZATION = "normalization.npz"
#: timesteps of a run whose hyperparameters state no ``total_timesteps`` budget
DEFAULT_TIMESTEPS = 20_000


@dataclass
class TrainConfig:
    """One training run; saved as ``config.json`` in its run directory.

    Attributes:
        env_id: a safe_envs id (:func:`~safe_envs.agents.envs.env_ids`).
        algo: ``"ppo"``, ``"sac"``, ``"td3"`` or ``"ppo_lagrangian"``.
        filter: ``"none"``, ``"invariance"`` or ``"cbf"`` during training.
        timesteps: environment steps to train (in multi-agent envs: agent-steps); None: the
            budget ``total_timesteps`` of the hyperparameters (else ``DEFAULT_TIMESTEPS``).
        seed: seeds the learner, the env resets and the filter.
        env_kwargs, filter_kwargs: passed to :func:`~safe_envs.agents.envs.make_env`.
        hyperparams: the resolved hyperparameters (:func:`load_hyperparams` by default).
        checkpoint_every: save ``checkpoints/model_<steps>_steps.zip`` this often (0: never).
    """

    env_id: str
    algo: str = "ppo"
    filter: str = "invariance"
    timesteps: int | None = None
    seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    filter_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] | None = None
    checkpoint_every: int = 0

    def __post_init__(self) -> None:
        self.env_id = check_env_id(self.env_id)
        self.algo = check_algorithm(self.algo)
        check_filter(self.filter)
        if self.hyperparams is None:
            self.hyperparams = load_hyperparams(self.algo, self.env_id, filter=self.filter)
        check_trainer_keys(self.hyperparams, self.algo)
        if self.timesteps is None:
            self.timesteps = self.hyperparams.get("total_timesteps", DEFAULT_TIMESTEPS)
        if _not_positive_int(self.timesteps):
            raise ValueError(f"timesteps must be a positive integer, got {self.timesteps!r}")
        self.timesteps = int(self.timesteps)
        if is_multiagent(self.env_id):
            params = self.hyperparams
            if params.get("goal_observation", False) or params.get("her", False):
                raise ValueError(
                    f"goal_observation and her are for single-agent envs, not {self.env_id}"
                )
            if params.get("vec_env", "auto") == "subproc":
                raise ValueError(
                    f"{self.env_id} runs its teams in one process (parameter sharing); "
                    "vec_env must be auto or dummy"
                )
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if int(self.checkpoint_every) != self.checkpoint_every or self.checkpoint_every < 0:
            raise ValueError(
                f"checkpoint_every must be a non-negative integer, got {self.checkpoint_every!r}"
            )

    @property
    def params(self) -> dict[str, Any]:
        """:attr:`hyperparams` once resolved (after construction: never None)."""
        return self.hyperparams if self.hyperparams is not None else {}

    def default_run_dir(self, root: str | Path = "runs") -> Path:
        name = env_name(self.env_id)
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        return Path(root) / f"{name}-{self.algo}-{self.filter}-s{self.seed}-{stamp}"


def _not_positive_int(value: Any) -> bool:
    return isinstance(value, bool) or not isinstance(value, int) or value < 1


def check_trainer_keys(params: Mapping[str, Any], algo: str) -> None:
    """ValueError naming a trainer key (:data:`TRAINER_KEYS`) of the wrong type or one that
    does not apply to ``algo``."""
    for key in ("n_envs", "torch_threads", "total_timesteps"):
        if key in params and _not_positive_int(params[key]):
            raise ValueError(f"{key} must be a positive integer, got {params[key]!r}")
    for key in ("normalize", "normalize_reward", "goal_observation", "her"):
        if key in params and not isinstance(params[key], bool):
            raise ValueError(f"{key} must be true or false, got {params[key]!r}")
    vec_env = params.get("vec_env", "auto")
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {', '.join(VEC_ENVS)}, got {vec_env!r}")
    if params.get("her", False) and not algorithm_spec(algo).off_policy:
        raise ValueError(f"her needs an off-policy algorithm (sac, td3), not {algo}")
    if "action_noise_std" in params and algo != "td3":
        raise ValueError(f"action_noise_std is a TD3 hyperparameter, not one of {algo}")
    std = params.get("action_noise_std", 0.1)
    if isinstance(std, bool) or not isinstance(std, int | float) or std < 0:
        raise ValueError(f"action_noise_std must be a non-negative number, got {std!r}")


def observes_goals(params: Mapping[str, Any]) -> bool:
    """Whether a run with ``params`` observes Dict goals (``goal_observation`` or ``her``)."""
    return bool(params.get("goal_observation", False) or params.get("her", False))


def normalization_flags(params: Mapping[str, Any], algo: str) -> tuple[bool, bool]:
    """(observations, rewards) that VecNormalize scales: ``normalize`` and
    ``normalize_reward``, the latter by default as ``normalize`` for on-policy algorithms
    and off for off-policy ones (their replay buffer keeps the raw rewards, scaled with the
    statistics of the moment they are sampled)."""
    obs = bool(params.get("normalize", False))
    reward = params.get("normalize_reward", obs and not algorithm_spec(algo).off_policy)
    return obs, bool(reward)


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    status: str  # "complete" or "interrupted" ("failed" runs raise)
    timesteps: int
    episodes: int
    cost: int
    wall_time: float


@contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """torch with ``count`` threads inside the block, the caller's count again after it."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(int(count))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def one_torch_thread() -> None:
    """For worker processes that share the cores: one torch thread each."""
    import torch

    torch.set_num_threads(1)


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """The class of ``algo`` (:data:`~safe_envs.agents.hyperparams.ALGORITHM_SPECS`)."""
    import importlib

    module, _, name = algorithm_spec(algo).target.partition(":")
    return getattr(importlib.import_module(module), name)


def make_vec_env(
    env_id: str,
    filter_name: str,
    n_envs: int,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
    filter_kwargs: Mapping[str, Any] | None = None,
    vec_env: str = "auto",
    workers: int | None = None,
    goal_observation: bool = False,
    goal_reward: bool = False,
) -> VecEnv:
    """An SB3 VecEnv of ``n_envs`` copies (multi-agent: ``n_envs`` teams, one slot per
    agent), each behind ``filter_name``, with episode statistics (VecMonitor), seeded with
    ``seed`` (env ``i`` of a single-agent env: :func:`~safe_envs.agents.vector.env_seeds`).

    Single-agent: ``vec_env="subproc"`` steps the copies in ``workers`` processes (default
    :func:`~safe_envs.agents.vector.worker_count`: one per usable core, at most ``n_envs``),
    each copy and its filter built inside its worker; ``"dummy"`` steps them in this process;
    ``"auto"`` is ``subproc`` with one worker per idle core
    (:func:`~safe_envs.agents.vector.spare_cores`) when there are at least two, else
    ``dummy`` (on a machine that is already busy, worker processes slow training down). The
    same seed gives the same transitions with any of them. Filtered copies (``n_envs > 1``)
    are filtered together, in one call per step and worker (:class:`~safe_envs.wrappers.
    VecSafetyFilter`): the transitions of copies filtered one by one. ``goal_observation`` /
    ``goal_reward``: see :func:`~safe_envs.agents.envs.make_env`."""
    from stable_baselines3.common.vec_env import VecMonitor

    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be one of {', '.join(VEC_ENVS)}, got {vec_env!r}")

    if not is_multiagent(env_id):
        from .vector import ProcessVecEnv, SeededDummyVecEnv, spare_cores, worker_count

        env_kwargs, filter_kwargs = dict(env_kwargs or {}), dict(filter_kwargs or {})

        def build() -> gym.Env:
            return make_env(
                env_id,
                filter_name,
                env_kwargs,
                filter_kwargs,
                goal_observation=goal_observation,
                goal_reward=goal_reward,
            )

        if workers is not None:
            processes = int(workers)
        else:
            processes = worker_count(n_envs, spare_cores() if vec_env == "auto" else None)
        kind = vec_env if vec_env != "auto" else ("subproc" if processes > 1 else "dummy")
        vec: VecEnv
        if kind == "subproc":
            vec = ProcessVecEnv([build] * n_envs, workers=processes)
        else:
            vec = SeededDummyVecEnv([build] * n_envs)
        if filter_name != "none" and n_envs > 1:
            from ..wrappers.vec_safety_filter import VecSafetyFilter

            # The copies' filter calls in one batch (per worker); the same transitions.
            vec = VecSafetyFilter(vec)
        vec = VecMonitor(vec)
        vec.seed(seed)
        return vec
    from .parameter_sharing import shared_policy_vec_env

    def build_team() -> Any:
        return make_env(env_id, filter_name, env_kwargs, filter_kwargs)

    team = VecMonitor(shared_policy_vec_env(build_team, n_envs))
    team.seed(seed)
    return team


def build_model(config: TrainConfig, vec: VecEnv, tensorboard_log: str | None) -> BaseAlgorithm:
    """The SB3 model for ``config`` on ``vec``."""
    params = {k: v for k, v in config.params.items() if k not in TRAINER_KEYS}
    policy = config.params.get("policy", "MlpPolicy")
    if observes_goals(config.params) and policy == "MlpPolicy":
        policy = "MultiInputPolicy"  # the Dict observation's keys, concatenated
    if config.params.get("her", False):
        from stable_baselines3 import HerReplayBuffer

        params.setdefault("replay_buffer_class", HerReplayBuffer)
    if config.algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        std = float(config.params.get("action_noise_std", 0.1))
        k = cast(tuple[int, ...], vec.action_space.shape)[0]  # (TD3 acts in a Box)
        params.setdefault("action_noise", NormalActionNoise(np.zeros(k), std * np.ones(k)))
    try:
        return algorithm_class(config.algo)(
            policy,
            vec,
            seed=config.seed,
            device="cpu",
            verbose=0,
            tensorboard_log=tensorboard_log,
            **params,
        )
    except (TypeError, ValueError, AssertionError) as error:
        raise ValueError(f"bad {config.algo} hyperparameters: {error}") from None


def training_vec_env(config: TrainConfig, workers: int | None = None) -> VecEnv:
    """The vector env ``config`` trains on: :func:`make_vec_env` with its hyperparameters,
    behind VecNormalize when they normalize."""
    from stable_baselines3.common.vec_env import VecNormalize

    params = config.params
    her = bool(params.get("her", False))
    vec = make_vec_env(
        config.env_id,
        config.filter,
        params.get("n_envs", 1),
        config.seed,
        config.env_kwargs,
        config.filter_kwargs,
        vec_env=params.get("vec_env", "auto"),
        workers=workers,
        goal_observation=observes_goals(params),
        goal_reward=her,
    )
    norm_obs, norm_reward = normalization_flags(params, config.algo)
    if norm_obs or norm_reward:
        gamma = float(params.get("gamma", 0.99))
        vec = VecNormalize(vec, norm_obs=norm_obs, norm_reward=norm_reward, gamma=gamma)
    return vec


def train(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    progress_bar: bool = False,
    callbacks: list | None = None,
    overwrite: bool = False,
    workers: int | None = None,
) -> TrainResult:
    """Train ``config`` into ``run_dir`` (default ``runs/<env>-<algo>-<filter>-s<seed>-<time>``).

    ``workers``: processes for a ``subproc`` vector env (default one per usable core, at most
    ``n_envs``); it changes the speed, never the result.

    A directory that already holds a run is refused unless ``overwrite`` (then it is emptied
    first: a run directory is one run). Ctrl-C (KeyboardInterrupt) ends training early: the
    model so far, the finished episodes and the metrics are saved and the run's status is
    ``"interrupted"``; any other error is saved as status ``"failed"`` with the error, and
    raised.
    """
    require("stable_baselines3", "training")
    require("tensorboard", "TensorBoard logging")
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    from .callbacks import SafetyMetricsCallback

    run = prepare_run_dir(run_dir if run_dir is not None else config.default_run_dir(), overwrite)
    _write_config(run, config, status="running")
    start = time.perf_counter()
    metrics = SafetyMetricsCallback(run / EPISODES)
    status, error, model, vec = "interrupted", None, None, None
    # The learner's threads are a hyperparameter, not the machine's core count: another
    # thread count sums in another order, and the parameters drift apart (docs/workflow.md).
    with torch_threads(config.params.get("torch_threads", 1)):
        try:
            vec = training_vec_env(config, workers)
            model = build_model(config, vec, tensorboard_log=str(run / "tb"))
            chain = [metrics, *(callbacks or [])]
            if config.checkpoint_every > 0:
                every = max(1, config.checkpoint_every // vec.num_envs)
                chain.append(
                    CheckpointCallback(
                        every, str(run / "checkpoints"), name_prefix="model", save_vecnormalize=True
                    )
                )
            model.learn(
                cast(int, config.timesteps),  # (resolved at construction)
                callback=CallbackList(chain),
                tb_log_name=config.algo,
                progress_bar=progress_bar,
            )
            status = "complete"
        except KeyboardInterrupt:
            status = "interrupted"
        except BaseException as exc:
            status, error = "failed", f"{type(exc).__name__}: {exc}"
            raise
        finally:
            metrics.close()
            wall = time.perf_counter() - start
            steps = int(model.num_timesteps) if model is not None else 0
            if model is not None:
                model.save(run / MODEL)
                save_normalization(vec, run / NORMALIZATION)
            summary = summarize_training(metrics.records, steps, wall, status)
            (run / METRICS).write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
            state = {"status": status, "timesteps_done": steps, "wall_time": wall}
            _write_config(run, config, **state, **({"error": error} if error else {}))
            if vec is not None:
                vec.close()
    return TrainResult(run, status, steps, len(metrics.records), metrics.cumulative_cost, wall)


def prepare_run_dir(path: str | Path, overwrite: bool = False) -> Path:
    """``path`` as an empty directory for a new run; ValueError if it is a file, or already
    holds a run and ``overwrite`` is not set (then the old run is removed)."""
    run = Path(path)
    if run.exists() and not run.is_dir():
        raise ValueError(f"run directory {str(run)!r} is a file")
    if (run / CONFIG).exists():
        if not overwrite:
            raise ValueError(
                f"{str(run)!r} already holds a run; choose another --run-dir or pass --overwrite"
            )
        shutil.rmtree(run)
    elif run.is_dir() and any(run.iterdir()):
        raise ValueError(f"run directory {str(run)!r} is not empty and holds no run")
    run.mkdir(parents=True, exist_ok=True)
    return run


def save_normalization(vec: VecEnv | None, path: Path) -> None:
    """The observation statistics of a VecNormalize ``vec`` that scales observations
    (nothing otherwise): ``mean`` and ``var`` arrays, or for Dict observations
    ``mean.<key>`` / ``var.<key>`` per scaled key; ``clip`` and ``epsilon``."""
    from stable_baselines3.common.vec_env import VecNormalize

    if not isinstance(vec, VecNormalize) or not vec.norm_obs:
        return
    rms = vec.obs_rms
    if isinstance(rms, dict):
        arrays = {
            f"{stat}.{key}": getattr(r, stat) for key, r in rms.items() for stat in ("mean", "var")
        }
    else:
        arrays = {"mean": rms.mean, "var": rms.var}
    np.savez(path, clip=vec.clip_obs, epsilon=vec.epsilon, **arrays)


def summarize_training(
    records: Sequence[EpisodeRecord], timesteps: int, wall: float, status: str
) -> dict[str, Any]:
    """``metrics.json``: what the training episodes showed."""
    totals = aggregate(records)
    last = [r.episode_return for r in records[-10:]]
    return {
        "status": status,
        "timesteps": timesteps,
        "wall_time": wall,
        "episodes": len(records),
        "total_cost": totals["violations"],
        "episodes_with_violations": int(sum(r.cost > 0 for r in records)),
        "worst_margin": totals["worst_margin"],
        "interventions": totals["interventions"],
        "infeasible": totals["infeasible"],
        "mean_return_last_10": float(np.mean(last)) if last else None,
    }


def load_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` a run directory was trained with."""
    path = Path(run_dir) / CONFIG
    if not path.is_file():
        raise ValueError(f"{str(run_dir)!r} is not a run directory (no {CONFIG})")
    data = json.loads(path.read_text())
    names = {f for f in TrainConfig.__dataclass_fields__}
    return TrainConfig(**{k: v for k, v in data["config"].items() if k in names})


def _write_config(run: Path, config: TrainConfig, **state: Any) -> None:
    import safe_envs

    data = {
        "config": asdict(config),
        "safe_envs_version": safe_envs.__version__,
        **state,
    }
    tmp = run / (CONFIG + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    tmp.replace(run / CONFIG)
