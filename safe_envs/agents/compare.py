"""``safe-envs compare``: the same env learned and run with filter none / invariance / cbf
(and the nominal controller), side by side, as a markdown report with figures and a video.

Per filter one training run (in parallel worker processes); then every trained policy is
evaluated behind the filter it learned with, the bare-trained one also behind a filter (the
"train bare, filter at deployment" route), and the nominal controller behind each filter.
``DIR/report.md`` holds the tables and figures, ``DIR/results.json`` the numbers,
``DIR/runs/<filter>/`` the runs, ``DIR/video.mp4`` the first filtered policy.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from .envs import check_env_id, check_filter
from .evaluation import Evaluation, evaluate, evaluation_seed
from .extras import MissingExtra
from .policies import load_policy
from .tables import markdown_table
from .training import TrainConfig, TrainResult, one_torch_thread, train

TRAINING_COLUMNS = (
    ("filter", "trained with filter"),
    ("status", "status"),
    ("timesteps", "timesteps"),
    ("episodes", "episodes"),
    ("total_cost", "violations"),
    ("episodes_with_violations", "episodes violating"),
    ("worst_margin", "worst h"),
    ("wall_time", "wall time [s]"),
)


def _train_job(config: dict, run_dir: str) -> TrainResult:
    one_torch_thread()
    return train(TrainConfig(**config), run_dir, overwrite=True)


def _evaluate_job(spec: str, env_id: str, filter_name: str, label: str, kw: dict) -> Evaluation:
    one_torch_thread()
    evaluation = evaluate(load_policy(spec, env_id=env_id), filter_name, trace=True, **kw)
    evaluation.label = label
    return evaluation


def compare(
    env_id: str,
    out_dir: str | Path,
    algo: str = "ppo",
    filters: Sequence[str] = ("none", "invariance", "cbf"),
    timesteps: int = 20_000,
    seed: int = 0,
    episodes: int = 10,
    nominal: bool = True,
    video: bool = True,
    workers: int | None = None,
    env_kwargs: dict | None = None,
    filter_kwargs: dict | None = None,
    hyperparams: dict | None = None,
    filter_hyperparams: Mapping[str, dict] | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train, evaluate, plot and report (see the module docstring); returns the results.

    ``filter_kwargs`` apply to both filters (e.g. ``{"sharing": "centralized"}``); the runs
    in ``OUT/runs/`` are replaced. ``hyperparams``: one set for every filter (None: the
    packaged TOMLs' for each filter); ``filter_hyperparams``: a set per filter, over it."""
    env_id = check_env_id(env_id)
    filters = list(dict.fromkeys(check_filter(f) for f in filters))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or min(len(filters), os.cpu_count() or 1)
    start = time.perf_counter()
    context = get_context("spawn")
    configs = {
        f: TrainConfig(
            env_id,
            algo,
            f,
            timesteps,
            seed,
            env_kwargs=dict(env_kwargs or {}),
            filter_kwargs=dict(filter_kwargs or {}) if f != "none" else {},
            hyperparams=(filter_hyperparams or {}).get(f, hyperparams),
        )
        for f in filters
    }
    log(f"training {algo} on {env_id} with filters {', '.join(filters)} ({workers} workers)")
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        futures = {
            f: pool.submit(_train_job, asdict(c), str(out / "runs" / f)) for f, c in configs.items()
        }
        results = {}
        for f, future in futures.items():
            results[f] = future.result()
            r = results[f]
            log(
                f"  trained with filter {f}: {r.episodes} episodes, {r.cost} violations, "
                f"{r.wall_time:.0f} s"
            )
        jobs = _evaluation_jobs(env_id, algo, filters, out, nominal)
        kw = {"episodes": episodes, "seed": evaluation_seed(seed)}
        log(f"evaluating {len(jobs)} policy / filter pairs, {episodes} episodes each")
        evaluations = list(pool.map(_evaluate_job, *zip(*[(*j, kw) for j in jobs], strict=True)))
    summaries = [e.summary() for e in evaluations]
    training = [
        {"filter": f, **json.loads((out / "runs" / f / "metrics.json").read_text())}
        for f in filters
    ]
    figures = _figures(out, evaluations, filters, env_kwargs, log)
    video_path = None
    filtered = [f for f in filters if f != "none"]
    if video and filtered:
        from .video import record_video

        video_path = out / "video.mp4"
        source = load_policy(out / "runs" / filtered[0])
        record_video(source, video_path, seed=evaluation_seed(seed))
        log(f"video of the policy trained with filter {filtered[0]}: {video_path}")
    wall = time.perf_counter() - start
    results_data = {
        "env": env_id,
        "algo": algo,
        "timesteps": timesteps,
        "seed": seed,
        "evaluation": summaries,
        "training": training,
        "wall_time": wall,
    }
    (out / "results.json").write_text(json.dumps(results_data, indent=2) + "\n")
    report = _report(results_data, figures, video_path, out)
    (out / "report.md").write_text(report)
    log("")
    log(markdown_table(summaries))
    log("")
    log(f"report: {out / 'report.md'} ({wall:.0f} s)")
    return results_data


def _evaluation_jobs(
    env_id: str, algo: str, filters: Sequence[str], out: Path, nominal: bool
) -> list[tuple[str, str, str, str]]:
    jobs = [(str(out / "runs" / f), env_id, f, f"{algo} (trained with {f})") for f in filters]
    filtered = [f for f in filters if f != "none"]
    if "none" in filters and filtered:
        jobs.append((str(out / "runs" / "none"), env_id, filtered[0], f"{algo} (trained bare)"))
    if nominal:
        jobs.extend(("nominal", env_id, f, "nominal") for f in filters)
    return jobs


def _figures(
    out: Path,
    evaluations: Sequence[Evaluation],
    filters: Sequence[str],
    env_kwargs: dict[str, Any] | None,
    log: Callable[[str], None],
) -> dict[str, Path]:
    from . import plots

    figures = {}
    try:
        runs = {f"trained with {f}": out / "runs" / f for f in filters}
        figures["learning"] = plots.plot_learning_curves(runs, out / "learning_curves.png")
        trained = [e for e in evaluations if e.label.endswith(f"with {e.filter})")]
        figures["constraints"] = plots.plot_constraint_values(
            evaluations, out / "constraint_values.png"
        )
        figures["trajectories"] = plots.plot_trajectories(
            trained, out / "trajectories.png", env_kwargs
        )
    except MissingExtra as error:
        log(f"no figures: {error}")
    return figures


def _report(data: dict, figures: dict[str, Path], video: Path | None, out: Path) -> str:
    lines = [
        f"# {data['env']}: {data['algo']} with and without the safety filter",
        "",
        f"{data['timesteps']} training timesteps per run, seed {data['seed']}; "
        f"evaluation episodes seeded from {evaluation_seed(data['seed'])}. "
        "Violations count the constraint-steps with h above the env's tolerance "
        '(the sum of `info["cost"]`); worst h is the largest constraint value seen '
        "(<= 0 admissible).",
        "",
        "## Evaluation",
        "",
        markdown_table(data["evaluation"]),
        "",
        "## Training",
        "",
        markdown_table(data["training"], TRAINING_COLUMNS),
        "",
    ]
    titles = {
        "learning": "Learning curves and cumulative violations while learning",
        "constraints": "Constraint values over time",
        "trajectories": "Trajectories with the constraint geometry",
    }
    for key, title in titles.items():
        if key in figures:
            lines += [f"## {title}", "", f"![{title}]({figures[key].relative_to(out)})", ""]
    if video is not None:
        lines += ["## Video", "", f"[{video.name}]({video.relative_to(out)})", ""]
    lines.append(f"Wall time: {data['wall_time']:.0f} s.")
    return "\n".join(lines) + "\n"
