"""Figures of the compare report: constraint values over time, trajectories with the
constraint geometry, learning curves with cumulative violations (matplotlib, ``plots``
extra; imported only when a figure is drawn)."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .envs import make_env
from .evaluation import Evaluation, Trace
from .extras import require
from .geometry import draw_constraints, robot_rows

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _figure(
    rows: int, cols: int, figsize: tuple[float, float], **kw: Any
) -> tuple[Figure, np.ndarray]:
    """A matplotlib Figure (no pyplot: the caller's backend is left alone) and its axes."""
    require("matplotlib", "figures")
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(rows, cols, squeeze=False, **kw)


def plot_constraint_values(evaluations: Sequence[Evaluation], path: str | Path) -> Path:
    """Per constraint group, the largest h of the group over the first evaluated episode
    of each evaluation (h <= 0 admissible; the dashed line is the boundary)."""
    traced = [e for e in evaluations if e.trace is not None]
    # (traced: every evaluation has its trace)
    groups = list(dict.fromkeys(cast(Trace, traced[0].trace).groups)) if traced else []
    fig, axes = _figure(max(len(groups), 1), 1, (7, 2.4 * max(len(groups), 1)), sharex=True)
    for ax, group in zip(axes[:, 0], groups, strict=True):
        for evaluation in traced:
            trace = cast(Trace, evaluation.trace)
            mask = np.asarray(trace.groups) == group
            ax.plot(trace.time, trace.h[:, mask].max(axis=1), label=_label(evaluation), lw=1.2)
        ax.axhline(0.0, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"max h: {group}")
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Constraint values (h <= 0 admissible), first evaluation episode", fontsize=10)
    return _save(fig, path)


def plot_trajectories(
    evaluations: Sequence[Evaluation], path: str | Path, env_kwargs: Mapping | None = None
) -> Path:
    """One panel per evaluation: the constrained points' paths over the admissible region
    (robots solid, moving constraint centres such as the hand dotted)."""
    traced = [e for e in evaluations if e.trace is not None]
    cols = min(len(traced), 3)
    rows = int(np.ceil(len(traced) / cols))
    fig, axes = _figure(rows, cols, (4.2 * cols, 4 * rows))
    env = make_env(traced[0].env_id, "none", env_kwargs)
    try:
        env.reset(seed=traced[0].seed)
        base = env.unwrapped
        robots = robot_rows(base)
        for ax, evaluation in zip(axes.flat, traced, strict=False):
            trace = cast(Trace, evaluation.trace)  # (traced)
            points = trace.points
            draw_constraints(ax, base)
            for j in range(points.shape[1]):
                robot = j < robots
                ax.plot(
                    points[:, j, 0],
                    points[:, j, 1],
                    lw=1.3 if robot else 0.9,
                    ls="-" if robot else ":",
                    color=None if robot else "tab:red",
                )
                if robot:
                    ax.plot(*points[0, j], "o", ms=3, color="k")
            goals = trace.goals
            if len(goals):
                ax.plot(goals[:, 0], goals[:, 1], "*", ms=9, color="tab:green", label="goal")
            ax.set_title(_label(evaluation), fontsize=9)
            ax.set_aspect("auto")
        for ax in list(axes.flat)[len(traced) :]:
            ax.axis("off")
    finally:
        env.close()
    fig.suptitle(
        "Trajectories (o start, * goal) with the constraint geometry\n(dashed: admissible "
        "bounds; dotted: moving obstacle or hand centres)",
        fontsize=10,
    )
    return _save(fig, path)


def read_episodes(run_dir: str | Path) -> dict[str, np.ndarray]:
    """The columns of a run's ``episodes.csv`` as arrays."""
    with (Path(run_dir) / "episodes.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    keys = rows[0].keys() if rows else ()
    out = {}
    for key in keys:
        try:
            out[key] = np.array([float(r[key]) if r[key] != "" else np.nan for r in rows])
        except ValueError:
            continue
    return out


def plot_learning_curves(runs: Mapping[str, str | Path], path: str | Path) -> Path:
    """Episode return and cumulative violations (sum of ``info["cost"]``) over training
    timesteps, one line per run."""
    fig, axes = _figure(2, 1, (7, 5.5), sharex=True)
    top, bottom = axes[:, 0]
    window = 1
    for label, run in runs.items():
        data = read_episodes(run)
        if not data:
            continue
        steps = data["timesteps"]
        returns = data["episode_return"]
        window = max(1, min(10, len(returns) // 5))
        smooth = np.convolve(returns, np.ones(window) / window, mode="valid")
        top.plot(steps[window - 1 :], smooth, label=label)
        bottom.plot(steps, np.cumsum(data["cost"]), label=label)
    top.set_ylabel(f"episode return\n(mean of {window})" if runs else "episode return")
    bottom.set_ylabel("cumulative violations")
    bottom.set_xlabel("training timesteps")
    top.legend(fontsize=8)
    fig.suptitle("Learning curves", fontsize=10)
    return _save(fig, path)


def _label(evaluation: Evaluation) -> str:
    return f"{evaluation.label} / filter {evaluation.filter}"


def _save(fig: Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out
