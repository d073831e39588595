"""PettingZoo ParallelEnvs as one stable-baselines3 VecEnv, for parameter sharing.

:func:`shared_policy_vec_env` (the class :class:`SharedPolicyVecEnv`) gives every agent of
``copies`` ParallelEnvs one slot of an SB3 ``VecEnv``, so that one policy acts for every agent
and SB3 trains it on all their transitions; the filter goes inside, in the factory::

    vec = shared_policy_vec_env(lambda: SharedSafetyFilter(swarm_v0.parallel_env(n=4)))
    PPO("MlpPolicy", vec, seed=0).learn(10_000)

SuperSuit does the conversion (``supersuit.vector.MarkovVectorEnv``: one slot per agent and
an automatic reset when the episode ends; ``ConcatVecEnv``: several copies). SuperSuit's own
SB3 recipe, ``concat_vec_envs_v1(pettingzoo_env_to_vec_env_v1(env), n,
base_class="stable_baselines3")``, departs from SB3's own vector envs in three ways (read in
SuperSuit 3.11's ``supersuit/vector``; tests/multiagent/test_shared_policy_vec_env.py
demonstrates each), which this class fixes:

1. **Seeding.** SuperSuit's ``SB3VecEnvWrapper`` inherits ``seed`` from SB3's
   ``VecEnvWrapper``, which calls ``self.venv.seed(seed)``; that venv is SuperSuit's
   ``ConcatVecEnv``, a Gymnasium ``VectorEnv`` without ``seed``, so ``PPO(..., seed=s)``
   (whose ``set_random_seed`` calls ``env.seed(s)``) raises ``AttributeError:
   'ConcatVecEnv' object has no attribute 'seed'``; without a seed, ``reset()`` resets the
   envs unseeded. Here ``seed(s)`` is kept for the next ``reset()``, which resets copy k
   with seed ``s + k`` (as SB3's ``DummyVecEnv`` seeds env k); the automatic resets after
   it continue each env's own random stream. Same seed, same run.
2. **The terminal step's infos.** When every agent is done, ``MarkovVectorEnv.step`` resets
   the ParallelEnv and hands on ``{**step_info, **reset_info}`` per agent: the next
   episode's reset infos overwrite the terminal step's keys. The safe_envs envs report
   ``cost``, ``constraint_margin``, ``is_success``, ... at reset too, so the last step's
   cost would be replaced by that of the next episode's first state, and an episode that
   ends in a violation would be logged without it. Here each ParallelEnv is wrapped in
   :class:`StepInfosOnly` (outside the user's stack), whose ``reset`` hands SuperSuit empty
   infos: the terminal step's infos are that step's (plus ``terminal_observation``), and the
   reset's infos go to ``reset_infos``, where SB3's ``DummyVecEnv`` keeps them.
3. **Time limits.** ``SB3VecEnvWrapper.step_wait`` returns ``dones = terminations |
   truncations`` without ``info["TimeLimit.truncated"]``, which SB3's own vector envs set
   and its algorithms read to bootstrap a time-limit end from ``terminal_observation``
   (PPO's ``collect_rollouts``, the replay buffer's ``handle_timeout_termination``): a
   truncated episode would be learned as if its last state were terminal. Here every slot
   that ends gets ``TimeLimit.truncated = truncated and not terminated``.

Besides: every copy is built by the factory (``concat_vec_envs_v1`` copies one env by
cloudpickle, which for the safe_envs envs means rebuilding and replaying it), and
``get_attr("render_mode")`` is answered (SuperSuit forwards it to ``ConcatVecEnv``, which
has no ``get_attr``). Episodes must end for all agents of a copy at once (MarkovVectorEnv
refuses agent removal; SuperSuit's ``black_death`` is not used here).

Importing this module imports SuperSuit's vector envs and SB3's ``VecEnv`` base (which loads
SB3, and with it torch), nothing of :mod:`safe_envs.agents`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from ..control._validation import integer

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

try:
    from supersuit.vector import ConcatVecEnv, MarkovVectorEnv
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper
except ImportError as error:
    raise ImportError(
        f"safe_envs.multiagent.vector needs supersuit and stable-baselines3 ({error.name} is "
        "missing): pip install 'safe-envs[training]' (or pip install supersuit "
        "stable-baselines3)"
    ) from error

__all__ = ["SharedPolicyVecEnv", "StepInfosOnly", "shared_policy_vec_env"]


class StepInfosOnly(BaseParallelWrapper):
    """``env`` whose ``reset`` returns empty infos; the reset's own are in ``reset_infos``.

    SuperSuit's ``MarkovVectorEnv`` merges the infos of the reset that follows an episode
    over that episode's last step infos; with this wrapper there is nothing to merge.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        self.reset_infos: dict[Any, dict] = {}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        observations, self.reset_infos = self.env.reset(seed=seed, options=options)
        return observations, {agent: {} for agent in observations}


class SharedPolicyVecEnv(SB3VecEnvWrapper):
    """``copies`` ParallelEnvs from ``make_parallel_env`` as one SB3 VecEnv with ``copies *
    agents`` slots, copy by copy in ``possible_agents`` order (see the module docstring for
    what it changes against SuperSuit's SB3 wrapper).

    Args:
        make_parallel_env: builds one ParallelEnv (with its filter, e.g. ``lambda:
            SharedSafetyFilter(swarm_v0.parallel_env())``); called once per copy.
        copies: how many copies of the team.

    Attributes:
        parallel_envs: the copies, each wrapped in :class:`StepInfosOnly`.
        reset_infos: per slot, the infos of that slot's last reset (SB3's convention).
    """

    def __init__(self, make_parallel_env: Callable[[], ParallelEnv], copies: int = 1) -> None:
        if not callable(make_parallel_env):
            hint = (
                " (got an env: pass a function that builds one, e.g. lambda: ..., so that "
                "every copy is its own)"
                if isinstance(make_parallel_env, ParallelEnv)
                else f", got {type(make_parallel_env).__name__}"
            )
            raise TypeError(f"make_parallel_env must be a function returning a ParallelEnv{hint}")
        copies = integer(copies, "copies", minimum=1)
        self.parallel_envs: list[StepInfosOnly] = []

        def one_copy() -> Any:
            env = make_parallel_env()
            if not isinstance(env, ParallelEnv):
                getattr(env, "close", lambda: None)()  # built for this call: released
                raise TypeError(
                    "make_parallel_env must return a PettingZoo ParallelEnv (an AEC env: "
                    "pettingzoo.utils.conversions.aec_to_parallel), got "
                    f"{type(env).__name__}"
                )
            self.parallel_envs.append(StepInfosOnly(env))
            return MarkovVectorEnv(self.parallel_envs[-1])

        try:
            venv = ConcatVecEnv([one_copy] * copies)
        except BaseException:
            for env in self.parallel_envs:  # a copy that failed: release those built
                env.close()
            raise
        super().__init__(venv)
        #: (copy, agent) of every slot
        self._slots = [
            (k, a) for k, env in enumerate(self.parallel_envs) for a in env.possible_agents
        ]
        self.reset_infos: list[dict[str, Any]] = [{} for _ in self._slots]
        self._next_seed: int | None = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed the next :meth:`reset`: copy k with ``seed + k`` (None: unseeded)."""
        start = None if seed is None else integer(seed, "seed")
        self._next_seed = start
        return [None if start is None else start + k for k, _ in self._slots]

    def reset(self) -> np.ndarray:
        seed, self._next_seed = self._next_seed, None
        observations, _ = self.venv.reset(seed=seed)
        self.reset_infos = [self._reset_info(slot) for slot in range(self.num_envs)]
        return observations

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, terminations, truncations, infos = self.venv.step_wait()
        terminations = np.asarray(terminations, dtype=bool)
        truncations = np.asarray(truncations, dtype=bool)
        dones = terminations | truncations
        for slot in np.flatnonzero(dones):
            infos[slot]["TimeLimit.truncated"] = bool(truncations[slot] and not terminations[slot])
            self.reset_infos[slot] = self._reset_info(slot)  # the automatic reset's
        return observations, rewards, dones, infos

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [getattr(self.venv, "render_mode", None)] * self.num_envs
        return super().get_attr(attr_name, indices)

    def _reset_info(self, slot: int | np.integer) -> dict[str, Any]:
        copy, agent = self._slots[slot]
        return self.parallel_envs[copy].reset_infos.get(agent, {})


def shared_policy_vec_env(
    make_parallel_env: Callable[[], ParallelEnv], copies: int = 1
) -> SharedPolicyVecEnv:
    """``copies`` ParallelEnvs from ``make_parallel_env`` as one SB3 VecEnv with ``copies *
    agents`` slots (every agent of every copy acts through the one policy); see
    :class:`SharedPolicyVecEnv`."""
    return SharedPolicyVecEnv(make_parallel_env, copies)
