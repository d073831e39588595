"""Training throughput: steps per second of one algorithm on one env behind one filter, for
several vector-env layouts (``vec:n_envs[:workers]``), each a real ``train`` run.

Two rates per run: ``steps/s`` over the whole run (starting the workers, building the model,
saving included: what a user waits for) and ``steady steps/s`` from the first step to the
last (learning and stepping only). The load average before and after each run is printed
beside it: on a shared machine it says how much of the machine the run had. Same as
``safe-envs benchmark training``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

DEFAULT_RUNS = ("dummy:1", "subproc:2")


def parse_layout(text: str) -> tuple[str, int, int | None]:
    """``"subproc:4:2"`` -> (vec_env, n_envs, workers or None)."""
    parts = text.split(":")
    if len(parts) not in (2, 3) or parts[0] not in ("dummy", "subproc"):
        raise argparse.ArgumentTypeError(f"expected dummy|subproc:N_ENVS[:WORKERS], got {text!r}")
    try:
        numbers = [int(p) for p in parts[1:]]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers in {text!r}") from None
    if any(n < 1 for n in numbers):
        raise argparse.ArgumentTypeError(f"expected positive integers in {text!r}")
    return parts[0], numbers[0], numbers[1] if len(numbers) == 2 else None


def measure(
    env_id: str,
    filter_name: str,
    algo: str,
    layout: tuple[str, int, int | None],
    timesteps: int,
    seed: int,
) -> dict:
    """One training run of ``timesteps`` with ``layout``; its rates and the load around it."""
    from stable_baselines3.common.callbacks import BaseCallback

    from ..agents import training
    from ..agents.hyperparams import load_hyperparams
    from ..agents.vector import worker_count

    vec_env, n_envs, workers = layout
    params = load_hyperparams(
        algo, env_id, overrides={"n_envs": n_envs, "vec_env": vec_env}, filter=filter_name
    )
    config = training.TrainConfig(env_id, algo, filter_name, timesteps, seed, hyperparams=params)
    marks: dict[str, float] = {}

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if "first" not in marks:
                marks["first"], marks["first_steps"] = time.perf_counter(), self.num_timesteps
            return True

        def _on_training_end(self) -> None:
            marks["last"], marks["last_steps"] = time.perf_counter(), self.num_timesteps

    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "run"
        result = training.train(config, run, callbacks=[Clock()], workers=workers)
    steady = (marks["last_steps"] - marks["first_steps"]) / (marks["last"] - marks["first"])
    processes = 0 if vec_env == "dummy" else (workers or worker_count(n_envs))
    return {
        "layout": f"{vec_env}, {n_envs} env{'s' if n_envs > 1 else ''}, {processes} workers",
        "steps": result.timesteps,
        "wall": result.wall_time,
        "rate": result.timesteps / result.wall_time,
        "steady": steady,
        "load": (load_before, os.getloadavg()[0]),
        "violations": result.cost,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="safe_envs/SafeReach-v0")
    parser.add_argument("--filter", default="invariance", choices=("none", "invariance", "cbf"))
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--timesteps", type=int, default=30_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--runs",
        nargs="+",
        type=parse_layout,
        default=[parse_layout(r) for r in DEFAULT_RUNS],
        metavar="VEC:N_ENVS[:WORKERS]",
        help="layouts to compare, in this order (default: " + " ".join(DEFAULT_RUNS) + ")",
    )
    parser.add_argument("--quick", action="store_true", help="400 timesteps per run")
    args = parser.parse_args(argv)
    timesteps = 400 if args.quick else args.timesteps
    print(
        f"{args.algo} on {args.env}, filter {args.filter}, {timesteps} timesteps per run, "
        f"{os.cpu_count()} cores\n"
    )
    rows = [
        measure(args.env, args.filter, args.algo, layout, timesteps, args.seed)
        for layout in args.runs
    ]
    base = rows[0]
    print("| vector env | steps | wall [s] | steps/s | steady steps/s | ratio | load 1-min |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['layout']} | {row['steps']} | {row['wall']:.1f} | {row['rate']:.0f} | "
            f"{row['steady']:.0f} | {row['steady'] / base['steady']:.2f} | "
            f"{row['load'][0]:.2f} -> {row['load'][1]:.2f} |"
        )
    print("\nratio: steady steps/s over the first row's; violations while training:", end=" ")
    print(", ".join(str(row["violations"]) for row in rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
