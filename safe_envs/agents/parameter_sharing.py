"""Parameter sharing: a PettingZoo ParallelEnv as an SB3 VecEnv with one slot per agent.

SuperSuit does the conversion: ``MarkovVectorEnv`` (one vector slot per agent, automatic
reset when the episode ends) and ``ConcatVecEnv`` (several copies of the team). Around it:

* every copy is built by the factory (SuperSuit's ``concat_vec_envs_v1`` copies one env by
  pickling it, which for these envs means rebuilding and replaying it; building is direct);
* the reset that ends an episode does not overwrite that episode's last infos (SuperSuit
  merges the reset's infos over them; the safe_envs envs return full infos at reset, so the
  last step's ``cost``, ``constraint_margin`` and ``is_success`` would be lost);
* :class:`SeededVecEnv` takes SB3's ``seed()`` for the next reset (SuperSuit's SB3 wrapper
  forwards it to a vector env that has none) and marks time-limit ends with
  ``info["TimeLimit.truncated"]``, so SB3 bootstraps them instead of treating them as
  terminal states.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .extras import require


def shared_policy_vec_env(make_parallel_env: Callable, copies: int = 1):
    """``copies`` ParallelEnvs from ``make_parallel_env`` as one SB3 VecEnv with
    ``copies * agents`` slots (every agent of every copy acts through the one policy)."""
    require("supersuit", "multi-agent training")
    from supersuit.vector import ConcatVecEnv, MarkovVectorEnv

    def one_copy():
        return MarkovVectorEnv(_step_infos_only(make_parallel_env()))

    return _seeded_class()(ConcatVecEnv([one_copy] * int(copies)))


def _step_infos_only(env):
    """``env`` whose ``reset`` returns empty infos (the reset's own are in ``reset_infos``)."""
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    class StepInfosOnly(BaseParallelWrapper):
        reset_infos: dict = {}  # noqa: RUF012 - replaced per instance at every reset

        def reset(self, seed=None, options=None):
            observations, self.reset_infos = self.env.reset(seed=seed, options=options)
            return observations, {agent: {} for agent in observations}

    return StepInfosOnly(env)


def _seeded_class():
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededVecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper: ``seed(s)`` seeds the next reset; time-limit ends are
        marked ``TimeLimit.truncated``."""

        _next_seed: int | None = None

        def seed(self, seed: int | None = None):
            self._next_seed = seed
            return [seed] * self.num_envs

        def get_attr(self, attr_name, indices=None):
            if attr_name == "render_mode":  # SuperSuit's vector env does not forward it
                return [getattr(self.venv, "render_mode", None)] * self.num_envs
            return super().get_attr(attr_name, indices)

        def reset(self):
            seed, self._next_seed = self._next_seed, None
            observations, self.reset_infos = self.venv.reset(seed=seed)
            return observations

        def step_wait(self):
            observations, rewards, terminations, truncations, infos = self.venv.step_wait()
            terminations = np.asarray(terminations, dtype=bool)
            truncations = np.asarray(truncations, dtype=bool)
            dones = terminations | truncations
            for i in np.flatnonzero(dones):
                infos[i]["TimeLimit.truncated"] = bool(truncations[i] and not terminations[i])
            return observations, rewards, dones, infos

    return SeededVecEnv
