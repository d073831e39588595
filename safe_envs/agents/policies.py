"""What can act in an env: a trained run, a saved SB3 model, or a named policy.

``load_policy`` takes a run directory (``config.json`` + ``model.zip``, as written by
:func:`~safe_envs.agents.training.train`), the path of an SB3 ``.zip`` (with its algorithm and
env), or one of ``POLICY_NAMES``: ``"nominal"`` (the env's nominal controller,
:mod:`safe_envs.agents.nominal`), ``"random"`` (uniform actions, seeded) or ``"zero"``.
Every policy acts through SB3's ``predict(observation, deterministic=...)``; in a multi-agent
env one policy acts for every agent (parameter sharing), on the agents' stacked observations.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import gymnasium as gym
    from gymnasium import spaces
    from pettingzoo import ParallelEnv

from .envs import check_env_id
from .hyperparams import ALGORITHMS, algorithm_spec, check_algorithm
from .pretrained import PREFIX, is_pretrained, pretrained_dir
from .training import (
    CONFIG,
    MODEL,
    NORMALIZATION,
    TrainConfig,
    algorithm_class,
    load_config,
    torch_threads,
)

POLICY_NAMES = ("nominal", "random", "zero")
#: one observation (or a batch): an array, or a goal-conditioned dict of arrays
Observation = np.ndarray | dict[str, np.ndarray]


class Policy(Protocol):
    """What acts in an env: stable-baselines3's ``predict`` (its models, the named policies,
    :class:`NormalizedPolicy`, the nominal controllers)."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Any, Any]:
        """``(action, state)`` for ``observation``."""
        ...


#: the keys of a goal-conditioned observation (:class:`~safe_envs.wrappers.GoalObservation`)
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


class RandomPolicy:
    """Uniform actions in the action space, from its own seeded generator."""

    name = "random"

    def __init__(self, action_space: spaces.Box, seed: int | None = None) -> None:
        self.low = np.asarray(action_space.low, dtype=float)
        self.high = np.asarray(action_space.high, dtype=float)
        self.rng = np.random.default_rng(seed)

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        batch = np.asarray(observation).shape[:-1]
        action = self.rng.uniform(self.low, self.high, size=(*batch, self.low.shape[0]))
        return action.astype(np.float32), None


class ZeroPolicy:
    name = "zero"

    def __init__(self, action_space: spaces.Box) -> None:
        self.dim = action_space.shape[0]

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        batch = np.asarray(observation).shape[:-1]
        return np.zeros((*batch, self.dim), dtype=np.float32), None


class NormalizedPolicy:
    """A model trained on normalized observations (``normalize = true``), acting on the
    env's own ones with the statistics saved at training: ``normalization.npz`` of a run, or
    SB3's VecNormalize pickle of a checkpoint. For Dict observations (goal-conditioned runs)
    every key that VecNormalize scaled is scaled with its own statistics."""

    def __init__(self, model: Any, path: str | Path) -> None:
        self.model = model
        if Path(path).suffix == ".pkl":
            import pickle

            with open(path, "rb") as handle:
                saved = pickle.load(handle)
            rms = saved.obs_rms
            if isinstance(rms, dict):
                mean = {key: r.mean for key, r in rms.items()}
                var = {key: r.var for key, r in rms.items()}
            else:
                mean, var = rms.mean, rms.var
            clip, epsilon = saved.clip_obs, saved.epsilon
        else:
            data = np.load(path)
            clip, epsilon = data["clip"], data["epsilon"]
            if "mean" in data:
                mean, var = data["mean"], data["var"]
            else:
                keys = [name.split(".", 1)[1] for name in data.files if name.startswith("mean.")]
                mean = {key: data[f"mean.{key}"] for key in keys}
                var = {key: data[f"var.{key}"] for key in keys}
        if isinstance(mean, dict):
            self.mean = {key: np.asarray(value) for key, value in mean.items()}
            self.var = {key: np.asarray(value) for key, value in var.items()}
        else:
            self.mean, self.var = np.asarray(mean), np.asarray(var)
        self.clip, self.epsilon = float(clip), float(epsilon)

    def _scale(self, value: ArrayLike, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
        scaled = (np.asarray(value) - mean) / np.sqrt(var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def normalize(self, observation: Observation) -> Observation:
        """VecNormalize's observation scaling, (x - mean) / sqrt(var + epsilon), clipped
        (per key of a Dict observation; keys without statistics are handed on)."""
        if isinstance(self.mean, dict):
            observation = cast(dict[str, np.ndarray], observation)  # (Dict statistics)
            return {
                key: self._scale(value, self.mean[key], self.var[key])
                if key in self.mean
                else value
                for key, value in observation.items()
            }
        return self._scale(observation, self.mean, self.var)

    @property
    def observation_space(self) -> spaces.Space[Any]:
        return self.model.observation_space

    def predict(
        self,
        observation: Observation,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        return self.model.predict(self.normalize(observation), state, episode_start, deterministic)

    def set_random_seed(self, seed: int | None) -> None:
        self.model.set_random_seed(seed)


def normalization_for(model_file: Path) -> Path | None:
    """The saved observation statistics that belong to an SB3 ``.zip`` of a run (the run's
    ``normalization.npz``, or a checkpoint's VecNormalize pickle); None if the run did not
    normalize. ValueError if it did and they are missing."""
    folder = model_file.parent
    if folder.name == "checkpoints":
        stats = folder / model_file.name.replace("model_", "model_vecnormalize_").replace(
            ".zip", ".pkl"
        )
        run = folder.parent
    else:
        stats, run = folder / NORMALIZATION, folder
    if stats.is_file():
        return stats
    if (run / CONFIG).is_file() and load_config(run).params.get("normalize", False):
        raise ValueError(
            f"{str(model_file)!r} was trained on normalized observations, but "
            f"{stats.name} is missing next to it"
        )
    return None


@dataclass
class PolicySource:
    """Where a policy comes from; :meth:`bind` gives the object that acts in a given env.

    Attributes:
        label: how tables name it (``"ppo"``, ``"nominal"``, ...).
        env_id: the env it belongs to (a run's own env, or the one given).
        trained_filter: the filter a run was trained with (None for named policies).
        config: the run's :class:`TrainConfig` (None unless from a run directory).
        model: the loaded SB3 model (None for named policies, built by :meth:`bind`).
        goal_observation: whether it acts on goal-conditioned Dict observations
            (:class:`~safe_envs.wrappers.GoalObservation`; read from the model's observation
            space), so that its env is built with them.
    """

    label: str
    env_id: str
    trained_filter: str | None = None
    config: TrainConfig | None = None
    model: Any = None
    run_dir: Path | None = None
    goal_observation: bool = False

    def __post_init__(self) -> None:
        if self.model is not None:
            self.goal_observation = observes_goals(self.model.observation_space)

    def deployment(
        self,
        filter_name: str | None = None,
        env_kwargs: dict | None = None,
        filter_kwargs: dict | None = None,
    ) -> tuple[str, dict, dict]:
        """Filter, env and filter options to run in: the run's own, updated by the given
        ones. The filter defaults to the one the run was trained with ("none" for named
        policies); a different filter keeps only the run's ``sharing`` (multi-agent)."""
        config = self.config
        if filter_name is None:
            filter_name = self.trained_filter or "none"
        env = {**(config.env_kwargs if config is not None else {}), **(env_kwargs or {})}
        own: dict = dict(config.filter_kwargs) if config is not None else {}
        if config is not None and config.filter != filter_name:
            own = {k: v for k, v in own.items() if k == "sharing"}
        if filter_name == "none":
            own = {}
        return filter_name, env, {**own, **(filter_kwargs or {})}

    @contextmanager
    def acting(self) -> Iterator[None]:
        """While the policy acts: torch with the threads it was trained with (the run's
        ``torch_threads``, default 1). Another thread count sums a batch's matrix products
        in another order; in a multi-agent episode (one batch of all agents per step) the
        last bits differ and the trajectory drifts apart, so the same seed would not give
        the same evaluation."""
        if self.model is None:
            yield
            return
        params = self.config.params if self.config is not None else {}
        with torch_threads(params.get("torch_threads", 1)):
            yield

    def bind(self, env: gym.Env | ParallelEnv, seed: int | None = None) -> Policy:
        """The object with ``predict`` that acts in ``env`` (a model -- its sampling seeded
        with ``seed`` -- or a named policy built for this env)."""
        if self.model is not None:
            if seed is not None:
                self.model.set_random_seed(seed)
            return self.model
        space = _action_space(env)
        if self.label == "nominal":
            from .nominal import nominal_policy

            return nominal_policy(env)
        if self.label == "random":
            return RandomPolicy(space, seed)
        return ZeroPolicy(space)


def load_policy(
    spec: str | Path,
    env_id: str | None = None,
    algo: str | None = None,
    filter_name: str | None = None,
) -> PolicySource:
    """A :class:`PolicySource` for ``spec`` (run directory, SB3 ``.zip``, a name of
    ``POLICY_NAMES``, or ``pretrained:<env>``: the packaged policy of that env trained with
    ``filter_name``, :mod:`safe_envs.agents.pretrained`); ValueError with the valid forms
    otherwise."""
    text = str(spec)
    if is_pretrained(text):
        run = pretrained_dir(text, filter_name)
        source = load_policy(run, env_id=env_id)
        # The package's directory is not the user's to write in (evaluation.json).
        source.run_dir = None
        return source
    if text in POLICY_NAMES:
        if env_id is None:
            raise ValueError(f"policy {text!r} needs an env (--env ENV)")
        return PolicySource(label=text, env_id=check_env_id(env_id))
    path = Path(text)
    if path.is_dir() and (path / CONFIG).is_file():
        config = load_config(path)
        if env_id is not None and check_env_id(env_id) != config.env_id:
            raise ValueError(
                f"run {text!r} was trained on {config.env_id}, not {check_env_id(env_id)}"
            )
        if not (path / MODEL).is_file():
            raise ValueError(f"run {text!r} has no {MODEL} (training did not get to save one)")
        model = _load(config.algo, path / MODEL)
        return PolicySource(config.algo, config.env_id, config.filter, config, model, path)
    if path.is_file() and path.suffix == ".zip":
        if env_id is None or algo is None:
            raise ValueError(f"a model file {text!r} needs --env ENV and --algo {{ppo,sac,td3}}")
        model = _load(check_algorithm(algo), path)
        return PolicySource(check_algorithm(algo), check_env_id(env_id), model=model)
    raise ValueError(
        f"{text!r} is neither a run directory (with {CONFIG}), an SB3 model .zip "
        f"(with --algo from {', '.join(ALGORITHMS)}), a policy name "
        f"({', '.join(POLICY_NAMES)}), nor {PREFIX}<env>"
    )


def _load(algo: str, model_file: Path) -> Any:
    """The SB3 model in ``model_file``, with its observation statistics if it has them."""
    stats = normalization_for(model_file)
    # A policy that acts needs no replay buffer; HER's cannot be rebuilt without the env it
    # was trained in, so an off-policy model is loaded with SB3's default buffer instead.
    custom: dict[str, Any] | None = (
        {"replay_buffer_class": None, "replay_buffer_kwargs": {}}
        if algorithm_spec(algo).off_policy
        else None
    )
    try:
        model = algorithm_class(algo).load(model_file, device="cpu", custom_objects=custom)
    except (ValueError, KeyError, RuntimeError) as error:
        raise ValueError(f"cannot load {str(model_file)!r} as a {algo} model: {error}") from None
    return model if stats is None else NormalizedPolicy(model, stats)


def observes_goals(space: object) -> bool:
    """Whether ``space`` is :class:`~safe_envs.wrappers.GoalObservation`'s Dict space."""
    from gymnasium import spaces

    return isinstance(space, spaces.Dict) and set(space.spaces) == set(GOAL_KEYS)


def act(
    policy: Policy, observation: ArrayLike | dict[str, np.ndarray], deterministic: bool = True
) -> np.ndarray:
    """One action of ``policy`` for one observation (an array, or a dict of arrays)."""
    if not isinstance(observation, dict):
        observation = np.asarray(observation)
    action, _ = policy.predict(observation, deterministic=deterministic)
    return np.asarray(action)


def act_all(
    policy: Policy, observations: dict[str, np.ndarray], deterministic: bool = True
) -> dict[str, np.ndarray]:
    """Every agent's action from one shared policy (parameter sharing), batched."""
    names = list(observations)
    if not names:
        return {}
    actions, _ = policy.predict(
        np.stack([observations[a] for a in names]), deterministic=deterministic
    )
    return {a: np.asarray(actions[i]) for i, a in enumerate(names)}


# env: a gym.Env or a PettingZoo ParallelEnv (which has no type information)
def _action_space(env: Any) -> spaces.Box:
    if hasattr(env, "possible_agents"):
        return env.action_space(env.possible_agents[0])
    return env.action_space


__all__ = [
    "POLICY_NAMES",
    "NormalizedPolicy",
    "PolicySource",
    "RandomPolicy",
    "ZeroPolicy",
    "act",
    "act_all",
    "load_policy",
]
