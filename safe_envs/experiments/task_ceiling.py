"""The task's ceiling: how often the nominal controller succeeds behind a filter.

A task a learner is asked to solve must be one a good controller can always meet. This
measures that: the env's nominal controller (:func:`~safe_envs.agents.nominal_policy`, which
aims at the admissible target the env reports) runs ``episodes`` seeded episodes of the
registered horizon behind the filter, and the table gives the share of episodes that ended in
``info["is_success"]`` (with its 95 % Wilson interval) beside the target of 95 %, the
constraint violations (the sum of ``info["cost"]``), the median step of success, and the
mean return of the nominal controller and of the zero action (doing nothing must not be the
better one). Usage::

    python -m safe_envs.experiments.task_ceiling --env SafeReach-v0 --filter invariance \
        --episodes 50

Seed k of an episode is ``seed + k``; the same arguments print the same table.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:
    import gymnasium as gym

    from ..agents.nominal import NominalPolicy

#: the share of episodes the nominal controller must succeed in behind a filter
TARGET_SUCCESS = 0.95
COLUMNS = (
    ("env", "env"),
    ("filter", "filter"),
    ("episodes", "episodes"),
    ("success", "success"),
    ("interval", "95 % interval"),
    ("target", "target"),
    ("violations", "violations"),
    ("median_success_step", "median step of success"),
    ("nominal_return", "nominal return"),
    ("zero_return", "zero-action return"),
)


@dataclass(frozen=True)
class Ceiling:
    """One row of the table (see the module docstring)."""

    env: str
    filter: str
    episodes: int
    successes: int
    violations: int
    median_success_step: float
    nominal_return: float
    zero_return: float | None

    @property
    def success(self) -> float:
        return self.successes / self.episodes

    @property
    def interval(self) -> tuple[float, float]:
        """Wilson's 95 % score interval of the success rate."""
        return wilson_interval(self.successes, self.episodes)

    def row(self) -> dict[str, Any]:
        low, high = self.interval
        return {
            **asdict(self),
            "success": f"{self.success:.2f} ({self.successes}/{self.episodes})",
            "interval": f"{low:.2f}-{high:.2f}",
            "target": f">= {TARGET_SUCCESS:.2f}",
        }


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson's score interval for a binomial proportion (95 % at the default ``z``)."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials!r}")
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def run_episode(
    env: gym.Env, policy: NominalPolicy | None, seed: int
) -> tuple[bool, int, float, int]:
    """One episode of ``policy`` (None: the zero action): (success, steps, return, cost)."""
    obs, _ = env.reset(seed=seed)
    zero = np.zeros(cast(tuple[int, ...], env.action_space.shape), dtype=np.float32)  # (a Box)
    info: dict[str, Any]
    total, cost, steps, info = 0.0, 0, 0, {}
    terminated = truncated = False
    while not (terminated or truncated):
        action = zero if policy is None else policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        cost += int(info["cost"])
        steps += 1
    return bool(info.get("is_success", False)), steps, total, cost


def measure_ceiling(
    env_id: str,
    filter_name: str = "invariance",
    episodes: int = 50,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    zero_episodes: int | None = None,
) -> Ceiling:
    """The nominal controller of ``env_id`` behind ``filter_name`` over ``episodes`` seeds,
    and (``zero_episodes``, default: the same number; 0: not measured) the zero action's
    mean return on the first of those seeds."""
    from ..agents import nominal_policy
    from ..agents.envs import check_env_id, make_env
    from ..control._validation import integer

    episodes = integer(episodes, "episodes", minimum=1)
    zero_episodes = (
        episodes if zero_episodes is None else integer(zero_episodes, "zero_episodes", 0)
    )
    env = make_env(check_env_id(env_id), filter_name, env_kwargs)
    policy = nominal_policy(env)
    try:
        runs = [run_episode(env, policy, seed + k) for k in range(episodes)]
        zero = [run_episode(env, None, seed + k)[2] for k in range(zero_episodes)]
    finally:
        policy.close()
        env.close()
    success_steps = [steps for ok, steps, _, _ in runs if ok]
    return Ceiling(
        env=env_id.split("/")[-1],
        filter=filter_name,
        episodes=episodes,
        successes=sum(ok for ok, *_ in runs),
        violations=sum(cost for *_, cost in runs),
        median_success_step=float(np.median(success_steps)) if success_steps else float("nan"),
        nominal_return=float(np.mean([ret for _, _, ret, _ in runs])),
        zero_return=float(np.mean(zero)) if zero else None,
    )


def main(argv: Sequence[str] | None = None) -> int:
    from ..agents.tables import markdown_table

    parser = argparse.ArgumentParser(
        prog="python -m safe_envs.experiments.task_ceiling", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--env", nargs="+", default=["SafeReach-v0"], help="env id(s)")
    parser.add_argument(
        "--filter", nargs="+", default=["invariance", "cbf"], help="none, invariance, cbf"
    )
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument(
        "--zero-episodes",
        type=int,
        default=None,
        help="episodes of the zero action (default: --episodes)",
    )
    args = parser.parse_args(argv)
    header = markdown_table([], COLUMNS)
    print(header, flush=True)
    for env_id in args.env:
        for filter_name in args.filter:
            result = measure_ceiling(
                env_id, filter_name, args.episodes, args.seed, zero_episodes=args.zero_episodes
            )
            # one row at a time, as each is measured (a long run shows progress)
            print(markdown_table([result.row()], COLUMNS).splitlines()[-1], flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
