"""What test_rl_zoo.py runs inside rl-baselines3-zoo's process.

Importing rl_zoo3 replaces gymnasium's TimeLimit for the whole process (rl_zoo3.gym_patches),
so the test process never imports it: the zoo runs in a child process, and this module is
what the child loads -- as a callback named in the zoo's config, and as the script that runs
several zoo commands in one process.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from safe_envs.agents.episodes import EpisodeTally


def qualified_name(obj: object) -> str:
    return f"{type(obj).__module__}.{type(obj).__qualname__}"


def vec_stack(vec_env) -> tuple[list[str], object]:
    """Names of the VecEnv wrappers from the outermost in, and the innermost VecEnv."""
    names = []
    while isinstance(vec_env, VecEnvWrapper):
        names.append(qualified_name(vec_env))
        vec_env = vec_env.venv
    names.append(qualified_name(vec_env))
    return names, vec_env


def env_stack(env: gym.Env) -> list[str]:
    """Names of an env's wrappers from the outermost in, the base env last."""
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(qualified_name(env))
        env = env.env
    names.append(qualified_name(env))
    return names


def stack(vec_env) -> dict:
    vec_names, base = vec_stack(vec_env)
    return {"vec": vec_names, "env": env_stack(base.envs[0])}


class WrapperStackProbe(BaseCallback):
    """Writes to ``path`` (JSON) the training env's wrapper stack as the zoo built it, and the
    infos of every finished episode added up with the package's own :class:`EpisodeTally`."""

    def __init__(self, path: str):
        super().__init__()
        self.path = Path(path)
        self.episodes: list[dict] = []

    def _on_training_start(self) -> None:
        self.tallies = [EpisodeTally() for _ in range(self.training_env.num_envs)]

    def _on_step(self) -> bool:
        for i, info in enumerate(self.locals["infos"]):
            self.tallies[i].add(0.0, info)
            if self.locals["dones"][i]:
                self.episodes.append(self.tallies[i].finish().as_dict())
        return True

    def _on_training_end(self) -> None:
        result = {"stack": stack(self.training_env), "episodes": self.episodes}
        self.path.write_text(json.dumps(result))


def playback_stack(log_folder: str, algo: str, env_id: str) -> dict:
    """The stack that the zoo's enjoy and record_video build for the latest run: its saved
    config through rl_zoo3's create_test_env, as those scripts call it."""
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import create_test_env, get_model_path, get_saved_hyperparams

    name = EnvironmentName(env_id)
    _, _, log_path = get_model_path(0, log_folder, algo, name)
    hyperparams, stats_path = get_saved_hyperparams(str(Path(log_path) / name))
    vec = create_test_env(
        env_id, stats_path=stats_path, should_render=False, hyperparams=hyperparams
    )
    try:
        return stack(vec)
    finally:
        vec.close()


def config_wrappers(config: str) -> dict:
    """For every id in a zoo config, the stack its ``env_wrapper`` builds around gym.make."""
    import yaml
    from rl_zoo3.utils import get_wrapper_class

    stacks = {}
    with open(config) as handle:
        for env_id, hyperparams in yaml.safe_load(handle).items():
            if "/" not in env_id:
                continue  # a YAML anchor block, not an env
            env = get_wrapper_class(hyperparams)(gym.make(env_id))
            stacks[env_id] = env_stack(env)
            env.close()
    return stacks


if __name__ == "__main__":
    # argv[1]: JSON {"commands": zoo command lines, run in order, "log_folder", "algo", "env_id"
    # of the run to play back, "out": the JSON file for what is found after the commands}.
    from safe_envs.zoo import config_path, main

    job = json.loads(sys.argv[1])
    for command in job["commands"]:
        main(command)
    found = {
        "playback_stack": playback_stack(job["log_folder"], job["algo"], job["env_id"]),
        "config_wrappers": config_wrappers(str(config_path(job["algo"]))),
    }
    Path(job["out"]).write_text(json.dumps(found))
