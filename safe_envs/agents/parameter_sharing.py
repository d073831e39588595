"""Parameter sharing: a PettingZoo ParallelEnv as an SB3 VecEnv with one slot per agent.

SuperSuit does the conversion (``pettingzoo_env_to_vec_env_v1`` and ``concat_vec_envs_v1``);
its SB3 wrapper forwards ``seed()`` to a vector env that has none (SB3 seeds every env it
trains on), so :class:`SeededVecEnv` keeps the seed for the next reset, as SB3's own vector
envs do.
"""

from __future__ import annotations

from collections.abc import Callable

from .extras import require


def shared_policy_vec_env(make_parallel_env: Callable, copies: int = 1):
    """``copies`` ParallelEnvs from ``make_parallel_env`` as one SB3 VecEnv with
    ``copies * agents`` slots (every agent of every copy acts through the one policy)."""
    supersuit = require("supersuit", "multi-agent training")
    vec = supersuit.pettingzoo_env_to_vec_env_v1(make_parallel_env())
    if copies > 1:
        vec = supersuit.concat_vec_envs_v1(vec, copies, num_cpus=0, base_class="gymnasium")
    return _seeded_class()(vec)


def _seeded_class():
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededVecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper whose ``seed(s)`` seeds the next reset."""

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

    return SeededVecEnv
