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
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from .envs import check_env_id, check_filter, is_multiagent, make_env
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
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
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
        if self.hyperparams is None:
            self.hyperparams = load_hyperparams(self.algo, self.env_id)

    def default_run_dir(self, root: str | Path = "runs") -> Path:
        name = self.env_id.split("/")[-1]
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        return Path(root) / f"{name}-{self.algo}-{self.filter}-s{self.seed}-{stamp}"


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    status: str  # "complete" or "interrupted"
    timesteps: int
    episodes: int
    cost: int
    wall_time: float


def algorithm_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[check_algorithm(algo)]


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
    except TypeError as error:
        raise ValueError(f"bad {config.algo} hyperparameters: {error}") from None


def train(
    config: TrainConfig,
    run_dir: str | Path | None = None,
    progress_bar: bool = False,
    callbacks: list | None = None,
) -> TrainResult:
    """Train ``config`` into ``run_dir`` (default ``runs/<env>-<algo>-<filter>-s<seed>-<time>``).

    Ctrl-C (KeyboardInterrupt) ends training early: the model so far, the finished episodes
    and the metrics are saved and the run's status is ``"interrupted"``.
    """
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    from .callbacks import SafetyMetricsCallback

    run = Path(run_dir) if run_dir is not None else config.default_run_dir()
    run.mkdir(parents=True, exist_ok=True)
    n_envs = int(config.hyperparams.get("n_envs", 1))
    _write_config(run, config, status="running")
    start = time.perf_counter()
    vec = make_vec_env(
        config.env_id, config.filter, n_envs, config.seed, config.env_kwargs, config.filter_kwargs
    )
    if config.hyperparams.get("normalize", False):
        from stable_baselines3.common.vec_env import VecNormalize

        vec = VecNormalize(vec, gamma=float(config.hyperparams.get("gamma", 0.99)))
    metrics = SafetyMetricsCallback(run / EPISODES)
    status = "interrupted"
    model = None
    try:
        model = build_model(config, vec, tensorboard_log=str(run / "tb"))
        chain = [metrics, *(callbacks or [])]
        if config.checkpoint_every > 0:
            every = max(1, config.checkpoint_every // vec.num_envs)
            chain.append(CheckpointCallback(every, str(run / "checkpoints"), name_prefix="model"))
        try:
            model.learn(
                config.timesteps,
                callback=CallbackList(chain),
                tb_log_name=config.algo,
                progress_bar=progress_bar,
            )
            status = "complete"
        except KeyboardInterrupt:
            status = "interrupted"
    finally:
        metrics.close()
        wall = time.perf_counter() - start
        steps = int(model.num_timesteps) if model is not None else 0
        if model is not None:
            model.save(run / MODEL)
            save_normalization(vec, run / NORMALIZATION)
        summary = summarize_training(metrics.records, steps, wall, status)
        (run / METRICS).write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
        _write_config(run, config, status=status, timesteps_done=steps, wall_time=wall)
        vec.close()
    return TrainResult(run, status, steps, len(metrics.records), metrics.cumulative_cost, wall)


def save_normalization(vec, path: Path) -> None:
    """The observation statistics of a VecNormalize ``vec`` (nothing for other envs)."""
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(vec, VecNormalize):
        rms = vec.obs_rms
        np.savez(path, mean=rms.mean, var=rms.var, clip=vec.clip_obs, epsilon=vec.epsilon)


class NormalizedPolicy:
    """A model trained on normalized observations, acting on the env's own ones."""

    def __init__(self, model, path: str | Path):
        data = np.load(path)
        self.model = model
        self.mean, self.var = data["mean"], data["var"]
        self.clip, self.epsilon = float(data["clip"]), float(data["epsilon"])

    def normalize(self, observation):
        scaled = (np.asarray(observation) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.model.predict(self.normalize(observation), state, episode_start, deterministic)


def summarize_training(records, timesteps: int, wall: float, status: str) -> dict[str, Any]:
    """``metrics.json``: what the training episodes showed."""
    returns = [r.episode_return for r in records]
    margins = [r.worst_margin for r in records if not math.isnan(r.worst_margin)]
    last = returns[-10:]
    return {
        "status": status,
        "timesteps": timesteps,
        "wall_time": wall,
        "episodes": len(records),
        "total_cost": int(sum(r.cost for r in records)),
        "episodes_with_violations": int(sum(r.cost > 0 for r in records)),
        "worst_margin": max(margins) if margins else None,
        "interventions": int(sum(r.interventions for r in records)),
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


def read_status(run_dir: str | Path) -> dict[str, Any]:
    return json.loads((Path(run_dir) / CONFIG).read_text())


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
