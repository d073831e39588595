"""``safe-envs sweep``: many seeds and configurations of train + evaluate (or of evaluate
alone) as Ray tasks, aggregated into one table of means with 95 % confidence intervals.

A local Ray instance is started by default (``num_cpus`` of it); ``address`` joins an
existing cluster (``"auto"``, or ``ray://host:10001``), whose nodes need safe-envs installed
with the same version. Each task trains into ``OUT/runs/<algo>-<filter>-s<seed>`` on the node
that runs it, evaluates the policy behind the filter it learned with, and returns the
summaries; the driver writes ``OUT/sweep.json`` and ``OUT/sweep.md``.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .envs import check_env_id, check_filter
from .extras import require
from .hyperparams import check_algorithm, load_hyperparams
from .tables import markdown_table

#: metrics aggregated over seeds: (key in the task's result, column title)
METRICS = (
    ("return_mean", "return"),
    ("success_rate", "success"),
    ("violations", "violations (eval)"),
    ("intervention_rate", "interventions"),
    ("training_cost", "violations (training)"),
)


@dataclass(frozen=True)
class SweepSpec:
    """The grid: every algorithm x filter x seed (``policy`` set: filter x seed, no training)."""

    env_id: str
    algos: tuple[str, ...] = ("ppo",)
    filters: tuple[str, ...] = ("none", "invariance")
    seeds: tuple[int, ...] = (0, 1, 2)
    timesteps: int = 20_000
    episodes: int = 10
    policy: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    hyperparams_file: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    filter_kwargs: dict[str, Any] = field(default_factory=dict)

    def tasks(self) -> list[dict[str, Any]]:
        env_id = check_env_id(self.env_id)
        for f in self.filters:
            check_filter(f)
        algos = ("-",) if self.policy is not None else tuple(map(check_algorithm, self.algos))
        return [
            {"env_id": env_id, "algo": a, "filter": f, "seed": int(s)}
            for a in algos
            for f in self.filters
            for s in self.seeds
        ]


def run_task(spec: SweepSpec, task: dict[str, Any], out: str) -> dict[str, Any]:
    """One grid point: train (unless ``spec.policy``) and evaluate; a flat result dict."""
    from .evaluation import evaluate, evaluation_seed
    from .policies import load_policy
    from .training import TrainConfig, one_torch_thread, train

    one_torch_thread()
    result = dict(task)
    filter_kwargs = dict(spec.filter_kwargs) if task["filter"] != "none" else {}
    if spec.policy is not None:
        source = load_policy(spec.policy, env_id=task["env_id"])
        result["training_cost"] = None
    else:
        hyperparams = load_hyperparams(
            task["algo"], task["env_id"], spec.hyperparams_file, spec.overrides, task["filter"]
        )
        config = TrainConfig(
            task["env_id"],
            task["algo"],
            task["filter"],
            spec.timesteps,
            task["seed"],
            env_kwargs=dict(spec.env_kwargs),
            filter_kwargs=filter_kwargs,
            hyperparams=hyperparams,
        )
        run_dir = Path(out) / "runs" / f"{task['algo']}-{task['filter']}-s{task['seed']}"
        trained = train(config, run_dir, overwrite=True)
        result["training_cost"] = trained.cost
        result["run_dir"] = str(trained.run_dir)
        source = load_policy(run_dir)
    summary = evaluate(
        source,
        task["filter"],
        spec.episodes,
        evaluation_seed(task["seed"]),
        env_kwargs=dict(spec.env_kwargs),
        filter_kwargs=filter_kwargs,
    ).summary()
    result.update(
        {
            k: summary[k]
            for k in (
                "return_mean",
                "success_rate",
                "violations",
                "intervention_rate",
                "worst_margin",
            )
        }
    )
    return result


def confidence_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and half-width of the Student-t interval (NaN half-width for one value)."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None], dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    mean = float(x.mean())
    if x.size < 2:
        return mean, math.nan
    half = stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
    return mean, float(half)


def aggregate(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (algo, filter): seeds, failed tasks, and mean ± 95 % CI of every metric
    over the tasks that finished."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in results:
        groups[(r["algo"], r["filter"])].append(r)
    rows = []
    for (algo, filter_name), tasks in groups.items():
        members = [m for m in tasks if "error" not in m]
        row: dict[str, Any] = {
            "algo": algo,
            "filter": filter_name,
            "seeds": len(members),
            "failed": len(tasks) - len(members),
        }
        for key, _ in METRICS:
            values = [m[key] for m in members if m.get(key) is not None]
            mean, half = confidence_interval(values)
            row[key] = mean if values else None
            row[f"{key}_ci95"] = half if values else None
            row[f"{key}_text"] = mean_ci_text(mean, half) if values else "-"
        rows.append(row)
    return rows


def mean_ci_text(mean: float, half: float) -> str:
    from .tables import format_value

    if math.isnan(half):
        return format_value(mean)
    return f"{format_value(mean)} ± {format_value(half)}"


def ray_map(
    task_function: Callable[[Any, dict[str, Any], str], dict[str, Any]],
    spec: Any,
    tasks: Sequence[dict[str, Any]],
    out: str,
    address: str | None = None,
    num_cpus: int | None = None,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """``task_function(spec, task, out)`` of every task as Ray tasks, one CPU each, on a
    local Ray instance (``num_cpus`` of it) or the cluster at ``address``; the results in
    the order of ``tasks``, a failed task as the task with its ``error``."""
    ray = require("ray", "sweep")
    started_here = not ray.is_initialized()
    if started_here:
        try:
            if address is not None:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, RuntimeError) as error:
            where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
            raise ValueError(f"cannot start or reach {where}: {error}") from None
    try:
        remote = ray.remote(num_cpus=1)(task_function)
        log(f"{len(tasks)} tasks on Ray ({ray.cluster_resources().get('CPU', 0):.0f} CPUs)")
        refs = [remote.remote(spec, t, out) for t in tasks]
        results = []
        for task, ref in zip(tasks, refs, strict=True):
            try:
                results.append(ray.get(ref))
            except ray.exceptions.RayTaskError as error:  # one bad grid point loses only itself
                cause = error.cause if error.cause is not None else error
                results.append({**task, "error": f"{type(cause).__name__}: {cause}"})
                log(f"  task {task} failed: {results[-1]['error']}")
    finally:
        if started_here:
            ray.shutdown()
    return results


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    address: str | None = None,
    num_cpus: int | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run every task of ``spec`` on Ray; write and return the per-task results and the
    aggregate."""
    if spec.policy is not None and Path(spec.policy).exists():  # workers have another cwd
        spec = replace(spec, policy=str(Path(spec.policy).resolve()))
    tasks = spec.tasks()
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    results = ray_map(run_task, spec, tasks, str(out), address, num_cpus, log)
    rows = aggregate(results)
    columns = [("algo", "algo"), ("filter", "filter"), ("seeds", "seeds"), ("failed", "failed")]
    columns += [(f"{key}_text", title) for key, title in METRICS]
    table = markdown_table(rows, columns)
    data = {"spec": asdict(spec), "results": results, "aggregate": rows}
    (out / "sweep.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
    (out / "sweep.md").write_text(
        f"# Sweep of {spec.env_id}\n\nMean ± 95 % confidence half-width over seeds "
        f"(Student t).\n\n{table}\n"
    )
    log(table)
    log(f"written: {out / 'sweep.md'}, {out / 'sweep.json'}")
    return data
