"""``safe-envs baselines``: the published table of what learners reach on every env, behind
every filter: each env x algorithm x filter x seed trained with the packaged
hyperparameters and budgets, evaluated behind the filter it learned with, aggregated into
mean and 95 % interval over seeds, with learning curves.

The grid runs here, one task after the other (each training using the idle cores through
its vector env) or ``parallel`` tasks at a time in worker processes (``safe-envs baselines``:
one per usable core), or on Ray (``ray=True``: a local instance, or ``address`` of a
cluster), one task per CPU. The results are written to ``OUT/baselines.json``
(every task, its learning curve, the aggregate), ``OUT/baselines.md`` (the tables, the
targets beside the figures) and ``OUT/curves-<env>.png``. The same seed gives the same table
on any core count: the number of vector-env copies is fixed per env (the TOMLs), the learner
runs one torch thread, and worker processes only change where the copies step.

SAC runs with hindsight experience replay (``sac+her``) on envs with the goal interface
(:mod:`safe_envs.wrappers.goal`), plain SAC elsewhere (swarm_v0).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .envs import check_env_id, check_filter, env_name, is_multiagent
from .hyperparams import check_algorithm, load_hyperparams
from .sweep import confidence_interval, mean_ci_text, ray_map
from .tables import markdown_table

#: the grid of the published table (docs/baselines.md)
ENVS = (
    "safe_envs/SafeReach-v0",
    "safe_envs/SafeReachTorque-v0",
    "safe_envs/SafePointMass-v0",
    "safe_envs/SafeCartPole-v0",
    "safe_envs/swarm_v0",
)
ALGOS = ("ppo", "sac", "ppo_lagrangian")
FILTERS = ("none", "invariance", "cbf")

#: the bar per env: success in evaluation (swarm_v0: the fraction of agents at their
#: goals), and 0 violations while learning behind a filter
SUCCESS_TARGET = 0.9

#: the wall-clock bar per env [min] (SafeReach-v0: >= 90 % within 20 min)
WALL_LIMIT_MINUTES = {"SafeReach-v0": 20.0}

#: points of a learning curve (training timesteps at which it is read)
CURVE_POINTS = 25


@dataclass(frozen=True)
class BaselineSpec:
    """The grid and its budgets. ``timesteps`` None: each env's budget from its TOML
    (``total_timesteps``); ``episodes``: evaluation episodes per trained policy."""

    envs: tuple[str, ...] = ENVS
    algos: tuple[str, ...] = ALGOS
    filters: tuple[str, ...] = FILTERS
    seeds: tuple[int, ...] = (0, 1, 2)
    timesteps: int | None = None
    episodes: int = 20
    her: bool = True
    overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.timesteps is not None and (
            isinstance(self.timesteps, bool) or int(self.timesteps) != self.timesteps
        ):
            raise ValueError(f"timesteps must be a positive integer, got {self.timesteps!r}")
        if self.timesteps is not None and self.timesteps < 1:
            raise ValueError(f"timesteps must be a positive integer, got {self.timesteps!r}")
        if isinstance(self.episodes, bool) or int(self.episodes) != self.episodes:
            raise ValueError(f"episodes must be a positive integer, got {self.episodes!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be a positive integer, got {self.episodes!r}")
        if not self.seeds:
            raise ValueError("seeds: give at least one")
        for seed in self.seeds:
            if isinstance(seed, bool) or int(seed) != seed or seed < 0:
                raise ValueError(f"seeds must be non-negative integers, got {seed!r}")

    def tasks(self) -> list[dict[str, Any]]:
        envs = tuple(check_env_id(e) for e in self.envs)
        algos = tuple(check_algorithm(a) for a in self.algos)
        filters = tuple(check_filter(f) for f in self.filters)
        return [
            {"env_id": e, "algo": a, "filter": f, "seed": int(s)}
            for e in envs
            for a in algos
            for f in filters
            for s in self.seeds
        ]


def learner_name(env_id: str, algo: str, her: bool = True) -> str:
    """The table's name of the learner: ``sac+her`` (``td3+her``) where it learns from
    relabeled goals."""
    return f"{algo}+her" if uses_her(env_id, algo, her) else algo


def uses_her(env_id: str, algo: str, her: bool = True) -> bool:
    """SAC with HER on the single-agent envs (each has the goal interface)."""
    return her and algo in ("sac", "td3") and not is_multiagent(env_id)


def run_task(
    spec: BaselineSpec, task: dict[str, Any], out: str, workers: int | None = None
) -> dict[str, Any]:
    """One grid point: train, evaluate behind the filter it learned with; a flat result
    with the learning curve. ``workers``: the vector env's processes (None: one per idle
    core); it changes the speed, never the result."""
    from ..benchmarks.report import commit
    from .evaluation import evaluate, evaluation_seed
    from .plots import read_episodes
    from .policies import load_policy
    from .training import TrainConfig, train

    env_id, algo = task["env_id"], task["algo"]
    code = commit()  # the code this point runs on (a result names it)
    hyperparams, timesteps = task_hyperparams(spec, task)
    config = TrainConfig(
        env_id, algo, task["filter"], timesteps, task["seed"], hyperparams=hyperparams
    )
    learner = learner_name(env_id, algo, spec.her)
    run_dir = task_run_dir(out, task, learner)
    started = time.perf_counter()
    trained = train(config, run_dir, overwrite=True, workers=workers)
    wall = time.perf_counter() - started
    summary = evaluate(
        load_policy(run_dir), task["filter"], spec.episodes, evaluation_seed(task["seed"])
    ).summary()
    episodes = read_episodes(run_dir)
    return {
        **task,
        "learner": learner,
        "budget": task_budget(spec, task),
        "commit": code,
        "timesteps": trained.timesteps,
        "wall_time": wall,
        "steps_per_second": trained.timesteps / wall if wall > 0 else math.nan,
        "training_violations": int(trained.cost),
        "success_rate": summary["success_rate"],
        "return_mean": summary["return_mean"],
        "evaluation_violations": int(summary["violations"]),
        "curve": learning_curve(episodes, trained.timesteps),
    }


def task_run_dir(out: str | Path, task: dict[str, Any], learner: str) -> Path:
    return (
        Path(out)
        / "runs"
        / env_name(task["env_id"])
        / (f"{learner}-{task['filter']}-s{task['seed']}")
    )


def task_hyperparams(spec: BaselineSpec, task: dict[str, Any]) -> tuple[dict[str, Any], int]:
    """The hyperparameters a task trains with (the TOMLs', HER where it applies, the spec's
    overrides) and its training budget."""
    env_id, algo = task["env_id"], task["algo"]
    overrides = dict(spec.overrides)
    if uses_her(env_id, algo, spec.her):
        overrides["her"] = True
    hyperparams = load_hyperparams(algo, env_id, None, overrides, task["filter"])
    return hyperparams, spec.timesteps or int(hyperparams["total_timesteps"])


def task_budget(spec: BaselineSpec, task: dict[str, Any]) -> dict[str, Any]:
    """What fixes a task's result besides its grid point: the hyperparameters it trains
    with (budget included), the evaluation episodes and the env's task definition
    (:func:`~safe_envs.agents.envs.task_definition`: a new reward weight or tolerance is a
    new task). A result is reused by a later run into the same directory only if its
    budget is this one."""
    from .envs import task_definition

    hyperparams, timesteps = task_hyperparams(spec, task)
    return {
        "timesteps": timesteps,
        "episodes": spec.episodes,
        "hyperparams": _digest(hyperparams),
        "task": _digest(task_definition(task["env_id"])),
    }


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:16]


def reusable(previous: Sequence[dict[str, Any]], spec: BaselineSpec) -> dict[tuple, dict]:
    """The finished results of an earlier run into the same directory that this ``spec``
    would compute again unchanged (same grid point, same :func:`task_budget`)."""
    found = {}
    for r in previous:
        if "error" in r or "budget" not in r:
            continue
        task = {k: r[k] for k in ("env_id", "algo", "filter", "seed")}
        try:
            same = r["budget"] == task_budget(spec, task)
        except ValueError:
            continue
        if same:
            found[_key(task)] = r
    return found


def _key(task: dict[str, Any]) -> tuple:
    return (task["env_id"], task["algo"], task["filter"], int(task["seed"]))


def learning_curve(episodes: dict[str, np.ndarray], timesteps: int) -> dict[str, list]:
    """Return (mean of the episodes that ended in each of :data:`CURVE_POINTS` equal spans
    of training; NaN where none ended) and cumulative violations, at the spans' ends."""
    edges = np.linspace(0, timesteps, CURVE_POINTS + 1)
    if not episodes:
        return {
            "timesteps": edges[1:].tolist(),
            "return": [math.nan] * CURVE_POINTS,
            "violations": [0] * CURVE_POINTS,
        }
    steps, returns, costs = episodes["timesteps"], episodes["episode_return"], episodes["cost"]
    means, violations = [], []
    for lo, hi in itertools.pairwise(edges):
        inside = (steps > lo) & (steps <= hi)
        means.append(float(returns[inside].mean()) if inside.any() else math.nan)
        violations.append(int(costs[steps <= hi].sum()))
    return {"timesteps": edges[1:].tolist(), "return": means, "violations": violations}


#: aggregated per (env, learner, filter): (result key, column title)
METRICS = (
    ("success_rate", "success"),
    ("return_mean", "return"),
    ("training_violations", "violations while learning"),
    ("evaluation_violations", "violations in evaluation"),
    ("wall_time", "wall [min]"),
    ("steps_per_second", "steps/s"),
)


def aggregate(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (env, learner, filter), in the order of the results: seeds, failed
    tasks, mean and 95 % Student-t half-width of every metric, and the verdict against the
    targets (success >= :data:`SUCCESS_TARGET` on every seed; behind a filter also 0
    violations while learning and, where :data:`WALL_LIMIT_MINUTES` names the env, a
    training within that wall time, on every seed)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in results:
        groups[(r["env_id"], r.get("learner", r["algo"]), r["filter"])].append(r)
    rows = []
    for (env_id, learner, filter_name), tasks in groups.items():
        done = [t for t in tasks if "error" not in t]
        row: dict[str, Any] = {
            "env": env_name(env_id),
            "learner": learner,
            "filter": filter_name,
            "seeds": len(done),
            "failed": len(tasks) - len(done),
        }
        for key, _ in METRICS:
            values = [t[key] for t in done if t.get(key) is not None]
            if key == "wall_time":
                values = [v / 60 for v in values]
            mean, half = confidence_interval(values)
            row[key] = mean if values else None
            row[f"{key}_ci95"] = half if values else None
            row[f"{key}_text"] = mean_ci_text(mean, half) if values else "-"
        limit = WALL_LIMIT_MINUTES.get(row["env"])
        # The targets are the filtered learners'; an unfiltered one is the comparison (its
        # violations are what the filter removes), with no target of its own: None.
        row["meets_target"] = (
            None
            if filter_name == "none"
            else bool(done)
            and not row["failed"]
            and all(
                (t["success_rate"] or 0) >= SUCCESS_TARGET
                and t["training_violations"] == 0
                and (limit is None or t["wall_time"] <= 60 * limit)
                for t in done
            )
        )
        rows.append(row)
    return rows


#: the table's columns: (row key, title)
COLUMNS = (
    ("env", "env"),
    ("learner", "learner"),
    ("filter", "filter"),
    ("seeds", "seeds"),
    *((f"{key}_text", title) for key, title in METRICS),
    (
        "verdict",
        f"target: success >= {SUCCESS_TARGET}, filtered 0 violations while learning"
        + "".join(f", {env} <= {m:g} min" for env, m in WALL_LIMIT_MINUTES.items()),
    ),
)


def render_table(rows: Sequence[dict[str, Any]]) -> str:
    """The markdown table of :func:`aggregate`'s rows (what the docs and README show)."""
    verdicts = {True: "met", False: "not met", None: "no target (unfiltered)"}
    shown = [{**r, "verdict": verdicts[r["meets_target"]]} for r in rows]
    return markdown_table(shown, list(COLUMNS))


def _code_lines(results: Sequence[dict[str, Any]]) -> list[str]:
    """Which commits the grid points ran on (a point trained before results named their
    commit says so): a change of rounding in a filter or an env moves a trajectory, so a
    point is reproduced bit for bit on its own commit."""
    counts: dict[str, int] = {}
    for r in results:
        if "error" not in r:
            key = r.get("commit", "not recorded")
            counts[key] = counts.get(key, 0) + 1
    if not counts:
        return []
    listed = ", ".join(f"{code} ({n})" for code, n in sorted(counts.items()))
    return [f"Grid points per commit they ran on: {listed}.", ""]


def render_report(data: dict[str, Any]) -> str:
    """``baselines.md``: how it was made, the table, the figures."""
    spec = data["spec"]
    budget = (
        f"{spec['timesteps']:,} timesteps per run"
        if spec["timesteps"]
        else "each env's budget (`total_timesteps` in the TOMLs)"
    )
    lines = [
        "# Baselines",
        "",
        "Generated by `safe-envs baselines` (`safe_envs/agents/baselines.py`); do not edit by "
        "hand. Mean ± 95 % interval (Student t) over the seeds "
        f"{', '.join(map(str, spec['seeds']))}; {budget}; {spec['episodes']} evaluation "
        "episodes per policy, behind the filter it learned with. Violations count "
        'constraint-steps above the env\'s tolerance (the sum of `info["cost"]`). The seed '
        "fixes every column but wall time and steps/s, which are the training's alone and "
        "depend on the machine and its load (`--parallel`: trainings side by side, one per "
        "core).",
        "",
        render_table(data["aggregate"]),
        "",
        "What success means per env (each env's docstring, docs/envs.md): SafeReach-v0 and "
        "SafeReachTorque-v0 the flange held within 3 cm of the admissible goal for 10 steps; "
        "SafePointMass-v0 the disc held within 0.5 m of its admissible goal for 50 steps; "
        "SafeCartPole-v0 the pole balanced for the full episode and the cart held at its "
        "target for the last 50 steps; swarm_v0 the fraction of agents that held their "
        "goals (parameter sharing, 10 agents).",
        "",
        *_code_lines(data["results"]),
        *_missing_lines(data["results"]),
    ]
    for env in dict.fromkeys(r["env"] for r in data["aggregate"]):
        figure = data.get("figures", {}).get(env)
        if figure:
            lines += [f"![Learning curves of {env}]({figure})", ""]
    return "\n".join(lines)


def _missing_lines(results: Sequence[dict[str, Any]]) -> list[str]:
    """The points of the full grid (:class:`BaselineSpec`'s defaults) without a finished
    result, per env, learner and filter."""
    have = {_key(r) for r in results if "error" not in r}
    missing: dict[tuple, list[int]] = defaultdict(list)
    full = BaselineSpec()
    for task in full.tasks():
        if _key(task) not in have:
            learner = learner_name(task["env_id"], task["algo"], full.her)
            missing[(env_name(task["env_id"]), learner, task["filter"])].append(task["seed"])
    if not missing:
        return []
    count = sum(len(seeds) for seeds in missing.values())
    lines = [
        f"Not yet run: {count} of {len(full.tasks())} points of the full grid (every env x "
        f"{', '.join(ALGOS)} x {', '.join(FILTERS)} x seeds "
        f"{', '.join(map(str, full.seeds))}):",
        "",
    ]
    for (env, learner, filter_name), seeds in missing.items():
        lines.append(f"- {env} / {learner} / {filter_name}: seeds {', '.join(map(str, seeds))}")
    return [*lines, ""]


def plot_curves(results: Sequence[dict[str, Any]], env_id: str, path: Path) -> Path:
    """Return and cumulative violations against training steps, mean over seeds, one line
    per learner and filter."""
    from .plots import _figure, _save

    fig, axes = _figure(2, 1, (7.5, 6), sharex=True)
    top, bottom = axes[:, 0]
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in results:
        if r["env_id"] == env_id and "error" not in r:
            groups[f"{r['learner']} / {r['filter']}"].append(r["curve"])
    for label, curves in groups.items():
        steps = np.asarray(curves[0]["timesteps"])
        returns = np.array([c["return"] for c in curves], dtype=float)
        with warnings.catch_warnings():  # a span in which no seed's episode ended: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            returns = np.nanmean(returns, axis=0)
        violations = np.mean(np.array([c["violations"] for c in curves], dtype=float), axis=0)
        top.plot(steps, returns, label=label)
        bottom.plot(steps, violations, label=label)
    top.set_ylabel("episode return\n(mean over seeds)")
    bottom.set_ylabel("cumulative violations\n(mean over seeds)")
    bottom.set_xlabel("training timesteps")
    top.legend(fontsize=7, ncol=2)
    fig.suptitle(f"Learning curves: {env_name(env_id)}", fontsize=10)
    return _save(fig, path)


def run_baselines(
    spec: BaselineSpec,
    out_dir: str | Path,
    ray: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
    log: Callable[[str], None] = print,
    fresh: bool = False,
    parallel: int = 1,
    train_missing: bool = True,
) -> dict[str, Any]:
    """Run every task of ``spec`` (here, or on Ray), write and return the results.

    A task whose result ``out_dir/baselines.json`` already holds at the same budget
    (:func:`reusable`) is not trained again unless ``fresh``, so a grid stopped midway (or
    grown by more envs or seeds) goes on where it was; results there of tasks outside
    ``spec`` are kept in the file and the table. ``parallel`` > 1 trains that many tasks at
    a time in worker processes here, each stepping its envs in its own process (on a machine
    with as many cores: one task per core); the results are the same. ``train_missing``
    False trains nothing: the table of what ``out_dir`` holds.
    """
    if isinstance(parallel, bool) or int(parallel) != parallel or parallel < 1:
        raise ValueError(f"parallel must be a positive integer, got {parallel!r}")
    tasks = spec.tasks()
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    previous = [] if fresh else _previous_results(out)
    done = reusable(previous, spec)
    wanted = {_key(t) for t in tasks}
    others = [r for r in previous if "error" not in r and _key(r) not in wanted]
    todo = [t for t in tasks if _key(t) not in done] if train_missing else []
    reused = sum(_key(t) in done for t in tasks)
    if reused:
        log(f"baselines: {reused} of {len(tasks)} tasks already done in {out}")
    if not train_missing and reused < len(tasks):
        log(f"baselines: {len(tasks) - reused} tasks not trained (train_missing=False)")
    kept = [*others, *(done[_key(t)] for t in tasks if _key(t) in done)]
    if ray or address is not None:
        results = [*kept, *ray_map(run_task, spec, todo, str(out), address, num_cpus, log)]
    elif parallel > 1 and len(todo) > 1:
        results = list(kept)
        for result in _pooled(spec, todo, str(out), parallel, log):
            results.append(result)
            _write(out, spec, results, figures={})
    else:
        results = list(kept)
        for k, task in enumerate(todo, 1):
            log(f"baselines: task {k}/{len(todo)}: {task}")
            try:
                results.append(run_task(spec, task, str(out)))
            except (ValueError, RuntimeError) as error:  # one bad grid point loses itself
                results.append({**task, "error": f"{type(error).__name__}: {error}"})
                log(f"  failed: {results[-1]['error']}")
            _write(out, spec, results, figures={})  # what has finished survives a stop
    results = sorted(results, key=_order)
    figures = {}
    for env_id in dict.fromkeys(r["env_id"] for r in results):
        if any(r["env_id"] == env_id and "error" not in r for r in results):
            path = plot_curves(results, env_id, out / f"curves-{env_name(env_id)}.png")
            figures[env_name(env_id)] = path.name
    data = _write(out, spec, results, figures)
    log(render_table(data["aggregate"]))
    log(f"written: {out / 'baselines.md'}, {out / 'baselines.json'}")
    return data


def write_report(data: dict[str, Any], report: str | Path) -> Path:
    """The published copy of a baseline run: ``report`` (e.g. ``docs/baselines.md``), its
    record ``report`` with suffix ``.json`` (what the drift test renders again) and the
    learning curves in ``img/`` beside it. Returns the record's path."""
    report = Path(report)
    images = report.parent / "img"
    images.mkdir(parents=True, exist_ok=True)
    figures = {}
    for env_id in dict.fromkeys(r["env_id"] for r in data["results"]):
        if any(r["env_id"] == env_id and "error" not in r for r in data["results"]):
            name = f"baselines-{env_name(env_id)}.png"
            plot_curves(data["results"], env_id, images / name)
            figures[env_name(env_id)] = f"img/{name}"
    published = {**data, "figures": figures}
    record = report.with_suffix(".json")
    record.write_text(json.dumps(published, indent=1, default=str) + "\n")
    report.write_text(render_report(published))
    return record


def _pooled_task(spec: BaselineSpec, task: dict[str, Any], out: str) -> dict[str, Any]:
    from .training import one_torch_thread

    one_torch_thread()
    try:
        return run_task(spec, task, out, workers=1)
    except (ValueError, RuntimeError) as error:  # one bad grid point loses itself
        return {**task, "error": f"{type(error).__name__}: {error}"}


def _pooled(
    spec: BaselineSpec,
    tasks: Sequence[dict[str, Any]],
    out: str,
    parallel: int,
    log: Callable[[str], None],
) -> Iterator[dict[str, Any]]:
    """The results of ``tasks``, ``parallel`` at a time in worker processes, as they end."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(min(parallel, len(tasks)), mp_context=mp.get_context(method)) as pool:
        futures = {pool.submit(_pooled_task, spec, t, out): t for t in tasks}
        for k, future in enumerate(as_completed(futures), 1):
            result = future.result()
            log(f"baselines: finished {k}/{len(tasks)}: {futures[future]}")
            if "error" in result:
                log(f"  failed: {result['error']}")
            yield result


def _previous_results(out: Path) -> list[dict[str, Any]]:
    path = out / "baselines.json"
    if not path.is_file():
        return []
    return list(json.loads(path.read_text()).get("results", []))


def _order(result: dict[str, Any]) -> tuple:
    """The grid's order: env, algorithm, filter as the module's tuples list them, seed."""

    def rank(values: tuple, value: str) -> int:
        return values.index(value) if value in values else len(values)

    return (
        rank(ENVS, result["env_id"]),
        result["env_id"],
        rank(ALGOS, result["algo"]),
        result["algo"],
        rank(FILTERS, result["filter"]),
        int(result["seed"]),
    )


def best_runs(results: Sequence[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """Per (env, filter) the finished result to ship as the pretrained policy: the highest
    evaluation success, then the fewest violations while learning, then the highest return.
    Only filtered learners: a pretrained policy is shipped to act behind its filter, and an
    unfiltered learner's policy is the comparison that violates."""
    best: dict[tuple[str, str], tuple] = {}
    for r in results:
        if "error" in r or r["filter"] == "none":
            continue
        ret = r["return_mean"]
        rank = (
            r["success_rate"] or 0.0,
            -r["training_violations"],
            -math.inf if ret is None else ret,
        )
        key = (r["env_id"], r["filter"])
        if key not in best or rank > best[key][0]:
            best[key] = (rank, r)
    return {key: r for key, (_, r) in best.items()}


def export_best(data: dict[str, Any], out_dir: str | Path, dest_root: str | Path) -> list[Path]:
    """Copy the :func:`best_runs` policies of a baseline run in ``out_dir`` to
    ``dest_root`` (the package's ``pretrained`` folder) with what the table measured, and
    the same evaluation run again by this checkout
    (:func:`~safe_envs.agents.pretrained.evaluate_again`)."""
    from ..benchmarks.report import commit
    from .pretrained import evaluate_again, export_pretrained

    code = commit()  # before the first copy makes the checkout dirty
    written = []
    for r in best_runs(data["results"]).values():
        record = {k: v for k, v in r.items() if k != "curve"}
        run = task_run_dir(out_dir, r, r["learner"])
        record["evaluated"] = evaluate_again(run, record, code)
        written.append(export_pretrained(run, dest_root, record))
    return written


def _write(
    out: Path, spec: BaselineSpec, results: Sequence[dict[str, Any]], figures: dict[str, Any]
) -> dict[str, Any]:
    data = {
        "spec": asdict(spec),
        "results": list(results),
        "aggregate": aggregate(results),
        "figures": figures,
    }
    (out / "baselines.json").write_text(json.dumps(data, indent=1, default=str) + "\n")
    (out / "baselines.md").write_text(render_report(data))
    return data
