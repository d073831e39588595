"""The README's quickstart: one command, ``safe-envs baselines --quickstart``,
that learns SafeReach-v0 with PPO twice, side by side -- without a filter and with invariance
control in the loop -- on the baseline table's code (:mod:`safe_envs.agents.baselines`), and
prints the table the README shows.

``safe-envs baselines --quickstart --readme README.md`` also writes that table into the
README between the :data:`BEGIN` and :data:`END` markers, and ``docs/quickstart.json`` keeps
the results it came from. Tests hold the README to the code: the table must be what
:func:`render_quickstart` makes of the stored results, a run at a small budget must print
the stored small table, and (``-m slow``) a run at the README's budget must print the
README's numbers.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from .baselines import BaselineSpec
from .tables import markdown_table

#: what the README's command runs
QUICKSTART = BaselineSpec(
    envs=("safe_envs/SafeReach-v0",),
    algos=("ppo",),
    filters=("none", "invariance"),
    seeds=(0,),
    timesteps=300_000,
    episodes=20,
)
COMMAND = "safe-envs baselines --quickstart"
#: the budget of the default suite's check that the code still prints the stored small table
SMALL = replace(QUICKSTART, timesteps=2_000, episodes=2)

#: the learning curves the README shows, under docs/
FIGURE = "img/quickstart_curves.png"

BEGIN = "<!-- quickstart table: written by `safe-envs baselines --quickstart --readme` -->"
END = "<!-- end of quickstart table -->"

#: the README table's columns; the wall-clock ones vary from run to run and machine to
#: machine, the others are fixed by the seed (:data:`SEEDED`)
COLUMNS = (
    ("learner", "learner"),
    ("filter", "filter"),
    ("timesteps", "timesteps"),
    ("training_violations", "violations while learning"),
    ("success_rate", "success (20 episodes)"),
    ("return_mean", "return"),
    ("evaluation_violations", "violations in evaluation"),
    ("wall_minutes", "wall [min]"),
    ("steps_per_second", "steps/s"),
)
SEEDED = tuple(key for key, _ in COLUMNS if key not in ("wall_minutes", "steps_per_second"))


def rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**r, "wall_minutes": r["wall_time"] / 60} for r in results if "error" not in r]


def render_quickstart(
    results: list[dict[str, Any]], columns: Sequence[tuple[str, str]] = COLUMNS
) -> str:
    """The README's table of the quickstart's results (one row per training run)."""
    return markdown_table(rows(results), list(columns))


def seeded_table(results: list[dict[str, Any]]) -> str:
    """The columns a seed fixes (no wall clock): what the drift tests compare."""
    return render_quickstart(results, [c for c in COLUMNS if c[0] in SEEDED])


def _block(text: str) -> re.Match:
    match = re.search(re.escape(BEGIN) + r"\n(.*?)\n?" + re.escape(END), text, re.DOTALL)
    if match is None:
        raise ValueError(f"no quickstart table markers ({BEGIN!r} ... {END!r})")
    return match


def readme_block(text: str) -> str:
    """What stands between the markers of a README's ``text``; ValueError without them."""
    return _block(text).group(1)


def readme_text(record: dict[str, Any]) -> str:
    """What the README shows between its markers for a quickstart ``record``
    (``docs/quickstart.json``): the table and the command's wall time."""
    minutes = record["wall_time"] / 60
    return (
        f"{render_quickstart(record['results'])}\n\n"
        f"The command took {minutes:.1f} min of wall clock (both trainings side by side, "
        "their evaluations, the report)."
    )


def write_readme(path: str | Path, record: dict[str, Any]) -> None:
    """Replace what stands between the README's markers with :func:`readme_text`."""
    path = Path(path)
    text = path.read_text()
    start, end = _block(text).span()
    path.write_text(f"{text[:start]}{BEGIN}\n{readme_text(record)}\n{END}{text[end:]}")


def stored_results(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The results of a baseline run without their learning curves."""
    return [{k: v for k, v in r.items() if k != "curve"} for r in data["results"]]


def write_record(
    readme: str | Path, data: dict[str, Any], out: str | Path, wall_time: float
) -> Path:
    """Write the quickstart's table into ``readme`` and its record, ``docs/quickstart.json``
    beside it: the results (without curves), the command's ``wall_time`` [s] (what the
    README promises to keep under 10 min) and the results of a run at the :data:`SMALL`
    budget (made here, into ``out/small``), which the default test suite repeats; the
    learning curves go to ``docs/`` :data:`FIGURE`."""
    from .baselines import run_baselines

    small = run_baselines(SMALL, Path(out) / "small", log=lambda line: None, fresh=True)
    docs = Path(readme).resolve().parent / "docs"
    curves = Path(out) / "curves-SafeReach-v0.png"
    if curves.is_file():
        (docs / "img").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(curves, docs / FIGURE)
    path = docs / "quickstart.json"
    record = {
        "command": COMMAND,
        "wall_time": wall_time,
        "results": stored_results(data),
        "small": {"spec": asdict(SMALL), "results": stored_results(small)},
    }
    path.write_text(json.dumps(record, indent=1, default=str) + "\n")
    write_readme(readme, record)
    return path


__all__ = ["COMMAND", "QUICKSTART", "render_quickstart", "seeded_table", "write_readme"]
