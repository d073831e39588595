"""Steps per second of every env, bare and under the SafetyFilter, measured in the same run.

Usage::

    safe-envs benchmark envs [--steps 1000] [--rounds 7] [--envs SafeReach-v0 ...]
    safe-envs benchmark envs --quick    # smoke run: 100 steps, 2 rounds
    safe-envs benchmark envs --method cbf --continuous   # + the filter with sampled=False

``python scripts/benchmark_envs.py`` takes the same options.

Bare and filtered envs step through the same random actions in alternating blocks (this
machine is noisy: alternation exposes both to the same load); the table prints the median
time per step of each, their ratio against its target (:data:`RATIO_TARGETS`) and the
median time of the filter itself (linearization + filter, ``info["safety"]["solve_time"]``).

Then the natively vectorized SafePointMass-v0 (:mod:`safe_envs.envs.point_mass_vector`,
``--vector N`` envs, 1024 by default, 0 to skip): env-steps per second bare and behind each
filter, in alternating blocks, against :data:`VECTOR_TARGET`.
"""

from __future__ import annotations

import argparse
import time
import warnings
from typing import Any, cast

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the ids)
from safe_envs._registration import ENVS
from safe_envs.wrappers import SafetyFilter

#: wrapped / bare step time per env and method (issue 19)
RATIO_TARGETS = {
    ("safe_envs/SafeReachTorque-v0", "invariance"): 1.5,
    ("safe_envs/SafeReachTorque-v0", "cbf"): 2.0,
}
#: untimed steps of each env before the timed blocks
WARMUP_STEPS = 50
#: the default target of the other envs
RATIO_TARGET = 1.1
#: env-steps per second of the vectorized SafePointMass-v0 behind a filter, N = 1024
VECTOR_TARGET, VECTOR_SIZE = 200_000.0, 1024
#: untimed vector steps of each vectorized env first (of its 1000-step episodes)
VECTOR_WARMUP = 200


def vector_benchmark(num_envs: int, steps: int, rounds: int) -> dict[str, float]:
    """Env-steps per second of the vectorized SafePointMass-v0, bare and behind each filter,
    median over ``rounds`` alternating blocks of ``steps`` vector steps."""
    rng = np.random.default_rng(0)
    envs = {}
    for name in ("none", "invariance", "cbf"):
        env = gym.make_vec(
            "safe_envs/SafePointMass-v0",
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            filter=name,
        )
        env.reset(seed=0)
        envs[name] = env
    actions = rng.uniform(-1.0, 1.0, (steps, num_envs, 2))
    # Untimed: the compiled kernels' cache loads, and the episodes move on from their start
    # (obstacles far away), where the filters have less to do than later.
    for env in envs.values():
        for action in rng.uniform(-1.0, 1.0, (VECTOR_WARMUP, num_envs, 2)):
            env.step(action)
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(rounds):
        for name, env in envs.items():
            start = time.perf_counter()
            for action in actions:
                env.step(action)
            rates[name].append(steps * num_envs / (time.perf_counter() - start))
    for env in envs.values():
        env.close()
    return {name: float(np.median(values)) for name, values in rates.items()}


def _block(env: gym.Env, actions: np.ndarray, solve_times: list[float] | None) -> float:
    """Seconds per step over one block of actions (resets excluded from the timing)."""
    total = 0.0
    for action in actions:
        start = time.perf_counter()
        _, _, terminated, truncated, info = env.step(action)
        total += time.perf_counter() - start
        if solve_times is not None:
            solve_times.append(info["safety"]["solve_time"])
        if terminated or truncated:
            env.reset()
    return total / len(actions)


def benchmark(
    env_id: str, steps: int, rounds: int, method: str = "invariance", continuous: bool = False
) -> dict:
    """Median time per step of ``env_id`` bare and filtered, and of the filter itself; with
    ``continuous`` also of the filter with ``sampled=False`` (the continuous-time laws at the
    sampling instants), in the same alternating blocks."""
    bare = gym.make(env_id)
    filtered = SafetyFilter(gym.make(env_id), method=method, record_time=True)
    rng = np.random.default_rng(0)
    bare.reset(seed=0)
    filtered.reset(seed=0)
    other = None
    if continuous:
        other = SafetyFilter(gym.make(env_id), method=method, sampled=False, record_time=True)
        other.reset(seed=0)
    bare_times: list[float] = []
    filtered_times: list[float] = []
    solve_times: list[float] = []
    other_solve_times: list[float] = []
    # Untimed warm-up: the first filter calls of a process load the compiled kernels
    # (numba's cache, ~0.1-0.2 s), which a short block would count as step time.
    warmup = rng.uniform(-1.0, 1.0, (WARMUP_STEPS, *cast(tuple[int, ...], bare.action_space.shape)))
    for env in (bare, filtered, other):
        if env is not None:
            _block(env, warmup, None)
    for _ in range(rounds):
        shape = cast(tuple[int, ...], bare.action_space.shape)  # (a Box)
        actions = rng.uniform(-1.0, 1.0, (steps, *shape))
        bare_times.append(_block(bare, actions, None))
        filtered_times.append(_block(filtered, actions, solve_times))
        if other is not None:
            _block(other, actions, other_solve_times)
    for env in (bare, filtered, other):
        if env is not None:
            env.close()
    t_bare, t_filtered = float(np.median(bare_times)), float(np.median(filtered_times))
    row: dict[str, Any] = {
        "env": env_id,
        "method": method,
        "bare_us": 1e6 * t_bare,
        "filtered_us": 1e6 * t_filtered,
        "bare_sps": 1.0 / t_bare,
        "filtered_sps": 1.0 / t_filtered,
        "ratio": t_filtered / t_bare,
        "filter_us": 1e6 * float(np.median(solve_times)),
    }
    if other is not None:
        row["continuous_filter_us"] = 1e6 * float(np.median(other_solve_times))
        row["sampled_ratio"] = row["filter_us"] / row["continuous_filter_us"]
    return row


def main(argv: list[str] | None = None) -> int:
    """Time every env (or ``--envs``) bare and filtered; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="steps per block")
    parser.add_argument("--rounds", type=int, default=7, help="alternating blocks per env")
    parser.add_argument("--envs", nargs="*", default=None, help="env ids (default: all)")
    parser.add_argument("--method", default="invariance", choices=["invariance", "cbf"])
    parser.add_argument(
        "--continuous",
        action="store_true",
        help="also time the filter with sampled=False in the same blocks (the price of the "
        "sampled-time conditions)",
    )
    parser.add_argument(
        "--vector",
        type=int,
        default=VECTOR_SIZE,
        help="envs of the vectorized SafePointMass-v0 run (0: skip it)",
    )
    parser.add_argument("--quick", action="store_true", help="smoke run: 100 steps, 2 rounds")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.rounds = 100, 2
    if args.steps < 1 or args.rounds < 1:
        parser.error("need steps >= 1 and rounds >= 1")
    warnings.simplefilter("ignore")
    env_ids = args.envs or list(ENVS)
    env_ids = [e if e.startswith("safe_envs/") else f"safe_envs/{e}" for e in env_ids]
    extra = f" {'cont. us':>9} {'samp./cont.':>11}" if args.continuous else ""
    print(
        f"{'env':<30} {'bare us':>9} {'filtered us':>12} {'bare sps':>9} {'filt. sps':>9} "
        f"{'ratio':>6} {'target':>7} {'filter us':>10}{extra} {'verdict':>8}"
    )
    for env_id in env_ids:
        r = benchmark(env_id, args.steps, args.rounds, args.method, args.continuous)
        extra = ""
        if args.continuous:
            extra = f" {r['continuous_filter_us']:9.1f} {r['sampled_ratio']:11.2f}"
        target = RATIO_TARGETS.get((env_id, args.method), RATIO_TARGET)
        verdict = "meets" if r["ratio"] <= target else "MISSES"
        print(
            f"{env_id:<30} {r['bare_us']:9.1f} {r['filtered_us']:12.1f} {r['bare_sps']:9.0f} "
            f"{r['filtered_sps']:9.0f} {r['ratio']:6.2f} {target:7.1f} "
            f"{r['filter_us']:10.1f}{extra} {verdict:>8}"
        )
    print(
        f"{args.method}; medians over {args.rounds} alternating blocks of {args.steps} steps; "
        "target: the largest filtered / bare ratio wanted (issue 19)"
    )
    if args.vector > 0:
        vector_steps = max(args.steps // 10, 2)
        rates = vector_benchmark(args.vector, vector_steps, args.rounds)
        print()
        print(
            f"SafePointMass-v0 vectorized (vector_entry_point), N = {args.vector}: env-steps/s, "
            f"medians over {args.rounds} alternating blocks of {vector_steps} vector steps after "
            f"{VECTOR_WARMUP} untimed ones"
        )
        for name, rate in rates.items():
            goal = "" if name == "none" else f" vs target >= {VECTOR_TARGET:,.0f}"
            verdict = "" if name == "none" else (": meets" if rate >= VECTOR_TARGET else ": MISSES")
            print(f"- {name}: {rate:,.0f}{goal}{verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
