"""The task ceiling of SafePointMass-v0 and SafeCartPole-v0.

A task definition is fair when a good controller can always meet it behind the safety
filter. This measures it: the env's nominal controller (:func:`~safe_envs.agents.
nominal_policy`) behind the invariance filter and behind the CBF filter, over ``--episodes``
seeds per env (default 50, seeds ``--first-seed`` on), against the target of at least
:data:`TARGET_SUCCESS` success with no violation. Printed beside it, for reference:

* the same controller without a filter (its violations show what the filter prevents);
* the zero action ("do nothing"), whose return must stay below the nominal controller's
  (the reward has no do-nothing optimum);
* on SafeCartPole-v0, an aggressive LQR (Q = diag(300, 1, 1, 1), R = 0.01): the nominal
  LQR never comes near the constraints on this task (largest pole speed under 0.3 of
  2 rad/s, the cart inside its targets' range), so this one shows the filter at work: on
  its own it exceeds the pole-velocity bound, behind a filter it keeps it with the same
  success. Its failures are its own: toward a target 0.37-0.52 m away its first push
  tips the pole past 12 degrees within 5-7 steps, with or without a filter (6 of seeds
  1000-1049).

Columns: success rate (``info["is_success"]`` of each episode's last step) and the target;
violations (the sum of ``info["cost"]``); infeasible filter steps; the largest h per
constraint group over all steps (``<= 0`` admissible; SafePointMass allows its obstacles
1 mm, the O(T^3) prediction error its docstring states); mean return and length; the
fraction of steps the filter corrected.

Usage: ``python -m safe_envs.experiments.task_ceiling_pm_cp [--episodes 50]
[--first-seed 1000] [--envs SafePointMass-v0 SafeCartPole-v0] [--out DIR]`` (about 3 min
on one core at the defaults). Exit status 0 when every nominal run behind a filter meets
the target with no violation, 1 otherwise.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

from ..agents.episodes import EpisodeTally, aggregate
from ..agents.nominal import nominal_policy
from ..envs.base import SafeEnv
from ..wrappers import SafetyFilter
from .reporting import markdown_table, write_tables

#: the success rate the nominal controller must reach behind each filter
TARGET_SUCCESS = 0.95
#: the env ids this module measures
ENV_IDS = ("safe_envs/SafePointMass-v0", "safe_envs/SafeCartPole-v0")
#: the methods the ceiling is measured behind (None: no filter, for reference)
METHODS = ("invariance", "cbf", None)
#: the aggressive cart-pole LQR of the extra rows
AGGRESSIVE_LQR = {"weights": (300.0, 1.0, 1.0, 1.0), "force_weight": 0.01}


@dataclass(frozen=True)
class Case:
    """One row: a controller on an env behind a filter (or none).

    Attributes:
        env_id: the registered id.
        controller: ``"nominal"``, ``"aggressive"`` (SafeCartPole's LQR of
            :data:`AGGRESSIVE_LQR`) or ``"zero"`` (the zero action).
        method: the filter's method, or None for the bare env.
        judged: held to :data:`TARGET_SUCCESS` and zero violations.
    """

    env_id: str
    controller: str
    method: str | None
    judged: bool = False

    @property
    def label(self) -> str:
        return {"nominal": "nominal", "aggressive": "aggressive LQR", "zero": "zero action"}[
            self.controller
        ]


@dataclass
class Result:
    """The measured numbers of one case (see the module docstring for the columns)."""

    case: Case
    summary: dict[str, Any]
    worst: dict[str, float]
    seconds: float
    failed_seeds: list[int] = field(default_factory=list)

    @property
    def meets_target(self) -> bool:
        rate = self.summary["success_rate"] or 0.0
        return rate >= TARGET_SUCCESS and self.summary["violations"] == 0


def cases(env_ids: Iterable[str] = ENV_IDS) -> list[Case]:
    """The rows measured for ``env_ids``: the nominal controller behind each filter (judged)
    and bare, the zero action bare and behind the invariance filter, and on SafeCartPole the
    aggressive LQR behind each filter and bare."""
    rows: list[Case] = []
    for env_id in env_ids:
        rows += [Case(env_id, "nominal", m, judged=m is not None) for m in METHODS]
        if env_id.endswith("SafeCartPole-v0"):
            rows += [Case(env_id, "aggressive", m) for m in METHODS]
        rows += [Case(env_id, "zero", None), Case(env_id, "zero", "invariance")]
    return rows


def make_env(case: Case) -> gym.Env:
    """The env of ``case``, behind its filter when it has one."""
    env = gym.make(case.env_id)
    if case.method is not None:
        env = SafetyFilter(env, method=case.method, record_time=False)
    return env


def measure(case: Case, seeds: Sequence[int]) -> Result:
    """Run one episode per seed of ``case`` and count (:class:`Result`)."""
    env = make_env(case)
    start = time.perf_counter()
    try:
        base = cast(SafeEnv, env.unwrapped)
        groups = np.asarray(base.constraint_groups, dtype=object)
        names = list(dict.fromkeys(base.constraint_groups))
        worst = dict.fromkeys(names, -np.inf)
        if case.controller == "zero":
            policy = None
        else:
            kwargs = AGGRESSIVE_LQR if case.controller == "aggressive" else {}
            policy = nominal_policy(env, **kwargs)
        zero = np.zeros(cast(tuple[int, ...], env.action_space.shape))  # (a Box)
        tally, records, failed = EpisodeTally(), [], []
        for seed in seeds:
            obs, _ = env.reset(seed=int(seed))
            while True:
                action = zero if policy is None else policy(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                tally.add(cast(float, reward), info)  # (the envs' rewards are floats)
                h = base.constraint_values()
                for name in names:
                    worst[name] = max(worst[name], float(h[groups == name].max()))
                if terminated or truncated:
                    break
            record = tally.finish()
            records.append(record)
            if not record.success:
                failed.append(int(seed))
    finally:
        env.close()
    return Result(case, aggregate(records), worst, time.perf_counter() - start, failed)


def _row(result: Result, episodes: int) -> list[str]:
    s, case = result.summary, result.case
    worst = ", ".join(f"{g} {v:.2g}" for g, v in result.worst.items())
    return [
        case.env_id.removeprefix("safe_envs/"),
        result.case.label,
        case.method or "none",
        f"{s['success_rate']:.2f}",
        f">= {TARGET_SUCCESS:.2f}" if case.judged else "-",
        str(s["violations"]),
        str(s["infeasible"]),
        worst,
        f"{s['return_mean']:.1f}",
        f"{s['steps'] / episodes:.0f}",
        f"{s['intervention_rate']:.3f}",
    ]


HEADER = (
    "env",
    "controller",
    "filter",
    "success",
    "target",
    "violations",
    "infeasible",
    "worst h per group",
    "return",
    "steps",
    "corrected",
)


def table(results: Sequence[Result], episodes: int) -> str:
    """The markdown table of ``results`` (``steps``: the mean episode length)."""
    return markdown_table(HEADER, [_row(r, episodes) for r in results])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m safe_envs.experiments.task_ceiling_pm_cp",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--episodes", type=int, default=50, help="seeds per row (50)")
    parser.add_argument("--first-seed", type=int, default=1000, help="first seed (1000)")
    parser.add_argument(
        "--envs",
        nargs="+",
        default=[e.removeprefix("safe_envs/") for e in ENV_IDS],
        choices=[e.removeprefix("safe_envs/") for e in ENV_IDS],
        help="which envs (both)",
    )
    parser.add_argument("--out", type=Path, default=None, help="also write table.md/json here")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    results = []
    for case in cases(f"safe_envs/{e}" for e in args.envs):
        result = measure(case, seeds)
        results.append(result)
        print(
            f"{case.env_id} {case.label} / {case.method or 'none'}: success "
            f"{result.summary['success_rate']:.2f}"
            + (f" (target >= {TARGET_SUCCESS:.2f})" if case.judged else "")
            + f", violations {result.summary['violations']}, {result.seconds:.0f} s",
            flush=True,
        )
    text = (
        f"Task ceiling, {args.episodes} episodes per row (seeds {seeds.start}-{seeds.stop - 1})"
        f"\n\n{table(results, args.episodes)}\n"
    )
    failed = [
        f"{r.case.env_id} {r.case.label} / {r.case.method}: seeds {r.failed_seeds}"
        for r in results
        if r.case.judged and r.failed_seeds
    ]
    if failed:
        text += "\nFailed episodes of the judged rows:\n" + "\n".join(f"- {f}" for f in failed)
    print("\n" + text)
    if args.out is not None:
        data = [
            {
                "env_id": r.case.env_id,
                "controller": r.case.controller,
                "filter": r.case.method,
                "judged": r.case.judged,
                "target_success": TARGET_SUCCESS if r.case.judged else None,
                "worst_h": r.worst,
                "failed_seeds": r.failed_seeds,
                "seconds": r.seconds,
                **r.summary,
            }
            for r in results
        ]
        write_tables(args.out, text, {"seeds": list(seeds), "rows": data})
    return 0 if all(r.meets_target for r in results if r.case.judged) else 1


if __name__ == "__main__":
    raise SystemExit(main())
