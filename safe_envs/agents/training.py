"""Train stable-baselines3 agents on any safe_envs env, with the safety filter in the loop.

With ``filter="invariance"`` or ``"cbf"`` the filter sits between the learner and the env
during training (the safe way: every explored action is made safe before it is applied, and
the learner sees the filtered transition); with ``"none"`` the agent learns bare and can be
filtered at deployment (``evaluate --filter``). Multi-agent envs are trained with parameter
sharing: SuperSuit turns the (filtered) ParallelEnv into a vector env with one slot per agent,
so one policy acts for every agent.

A run directory holds ``config.json`` (everything needed to rebuild env and policy, and the
run's status), ``model.zip``, ``episodes.csv`` (one row per training episode, see
:mod:`safe_envs.agents.episodes`), ``metrics.json`` (their summary), ``tb/`` (TensorBoard)
and ``checkpoints/``.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from .envs import check_env_id, check_filter, env_name, is_multiagent, make_env
from .episodes import aggregate
from .extras import require
from .hyperparams import TRAINER_KEYS, check_algorithm, load_hyperparams

CONFIG = "config.json"
MODEL = "model.zip"
EPISODES = "episodes.csv"
METRICS = "metrics.json"
#: running mean / variance of the observations of a ``normalize = true`` run
NORMALIZATION = "normalization.npz"


@dataclass
class TrainConfig:
    """One training run; saved as ``config.json`` in its run directory.

    Attributes:
        env_id: a safe_envs id (:func:`~safe_envs.agents.envs.env_ids`).
        algo: ``"ppo"``, ``"sac"``, ``"td3"`` or ``"ppo_lagrangian"``.
        filter: ``"none"``, ``"invariance"`` or ``"cbf"`` during training.
        timesteps: environment steps to train (in multi-agent envs: agent-steps).
        seed: seeds the learner, the env resets and the filter.
        env_kwargs, filter_kwargs: passed to :func:`~safe_envs.agents.envs.make_env`.
        hyperparams: the resolved hyperparameters (:func:`load_hyperparams` by default).
        checkpoint_every: save ``checkpoints/model_<steps>_steps.zip`` this often (0: never).
    """

    env_id: str
    algo: str = "ppo"
    filter: str = "invariance"
    timesteps: int = 20_000
    seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    filter_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] | None = None
    checkpoint_every: int = 0

    def __post_init__(self) -> None:
        self.env_id = check_env_id(self.env_id)
        self.algo = check_algorithm(self.algo)
        check_filter(self.filter)
        if int(self.timesteps) != self.timesteps or self.timesteps < 1:
            raise ValueError(f"timesteps must be a positive integer, got {self.timesteps!r}")
        self.timesteps = int(self.timesteps)
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if int(self.checkpoint_every) != self.checkpoint_every or self.checkpoint_every < 0:
            raise ValueError(
                f"checkpoint_every must be a non-negative integer, got {self.checkpoint_every!r}"
            )
        if self.hyperparams is None:
            self.hyperparams = load_hyperparams(self.algo, self.env_id)
        check_trainer_keys(self.hyperparams, self.algo)

    def default_run_dir(self, root: str | Path = "runs") -> Path:
        name = env_name(self.env_id)
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        return Path(root) / f"{name}-{self.algo}-{self.filter}-s{self.seed}-{stamp}"


def check_trainer_keys(params: Mapping[str, Any], algo: str) -> None:
    """ValueError naming a trainer key (:data:`TRAINER_KEYS`) of the wrong type."""
    n_envs = params.get("n_envs", 1)
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    normalize = params.get("normalize", False)
    if not isinstance(normalize, bool):
        raise ValueError(f"normalize must be true or false, got {normalize!r}")
    if "action_noise_std" in params and algo != "td3":
        raise ValueError(f"action_noise_std is a TD3 hyperparameter, not one of {algo}")
    std = params.get("action_noise_std", 0.1)
    if isinstance(std, bool) or not isinstance(std, int | float) or std < 0:
        raise ValueError(f"action_noise_std must be a non-negative number, got {std!r}")


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    status: str  # "complete" or "interrupted" ("failed" runs raise)
    timesteps: int
    episodes: int
    cost: int
    wall_time: float


def one_torch_thread() -> None:
    """For worker processes that share the cores: one torch thread each."""
    import torch

    torch.set_num_threads(1)


def algorithm_class(algo: str):
    """The stable-baselines3 class of ``algo``."""
    from stable_baselines3 import PPO, SAC, TD3

    from .lagrangian import PPOLagrangian

    classes = {"ppo": PPO, "sac": SAC, "td3": TD3, "ppo_lagrangian": PPOLagrangian}
    return classes[check_algorithm(algo)]


def make_vec_env(
    env_id: str,
    filter_name: str,
    n_envs: int,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
    filter_kwargs: Mapping[str, Any] | None = None,
):
    """An SB3 VecEnv of ``n_envs`` copies (multi-agent: ``n_envs`` teams, one slot per
    agent), each behind ``filter_name``, with episode statistics (Monitor)."""
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor

    def build():
        return make_env(env_id, filter_name, env_kwargs, filter_kwargs)

    if not is_multiagent(env_id):
        return sb3_make_vec_env(build, n_envs=n_envs, seed=seed)
    from .parameter_sharing import shared_policy_vec_env

    vec = VecMonitor(shared_policy_vec_env(build, n_envs))
    vec.seed(seed)
    return vec


def build_model(config: TrainConfig, vec, tensorboard_log: str | None):
    """The SB3 model for ``config`` on ``vec``."""
    params = {k: v for k, v in config.hyperparams.items() if k not in TRAINER_KEYS}
    policy = config.hyperparams.get("policy", "MlpPolicy")
    if config.algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        std = float(config.hyperparams.get("action_noise_std", 0.1))
        k = vec.action_space.shape[0]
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


def train(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    progress_bar: bool = False,
    callbacks: list | None = None,
    overwrite: bool = False,
) -> TrainResult:
    """Train ``config`` into ``run_dir`` (default ``runs/<env>-<algo>-<filter>-s<seed>-<time>``).

    A directory that already holds a run is refused unless ``overwrite`` (then it is emptied
    first: a run directory is one run). Ctrl-C (KeyboardInterrupt) ends training early: the
    model so far, the finished episodes and the metrics are saved and the run's status is
    ``"interrupted"``; any other error is saved as status ``"failed"`` with the error, and
    raised.
    """
    require("stable_baselines3", "training")
    require("tensorboard", "TensorBoard logging")
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from .callbacks import SafetyMetricsCallback

    run = prepare_run_dir(run_dir if run_dir is not None else config.default_run_dir(), overwrite)
    _write_config(run, config, status="running")
    start = time.perf_counter()
    metrics = SafetyMetricsCallback(run / EPISODES)
    status, error, model, vec = "interrupted", None, None, None
    try:
        vec = make_vec_env(
            config.env_id,
            config.filter,
            config.hyperparams.get("n_envs", 1),
            config.seed,
            config.env_kwargs,
            config.filter_kwargs,
        )
        if config.hyperparams.get("normalize", False):
            vec = VecNormalize(vec, gamma=float(config.hyperparams.get("gamma", 0.99)))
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
            config.timesteps,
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


def save_normalization(vec, path: Path) -> None:
    """The observation statistics of a VecNormalize ``vec`` (nothing for other envs)."""
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(vec, VecNormalize):
        rms = vec.obs_rms
        np.savez(path, mean=rms.mean, var=rms.var, clip=vec.clip_obs, epsilon=vec.epsilon)


def summarize_training(records, timesteps: int, wall: float, status: str) -> dict[str, Any]:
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
