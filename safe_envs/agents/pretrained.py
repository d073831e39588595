"""Pretrained policies shipped in the package: per env and filter (each learnt behind its
filter) the best policy of the baseline table (:mod:`safe_envs.agents.baselines`), so that
``safe-envs evaluate pretrained:SafeReach-v0 --filter invariance`` and ``safe-envs render``
work offline, without training first.

Each one is a trimmed run directory, ``pretrained/<EnvName>/<filter>/``: the run's
``config.json``, ``model.zip`` and (if it normalized observations) ``normalization.npz``,
plus ``provenance.json`` saying where it came from and what it measured (algorithm, seed,
budget, evaluation success) and, under ``evaluated``, the same evaluation run again by the
code that exported it (:func:`evaluate_again`: the table's figures come from the code each
grid point ran on, and a later change of rounding in a filter or an env moves a return a
little). :func:`export_pretrained` writes them from a baseline run; :func:`pretrained_dir`
finds one; ``safe-envs pretrained --evaluate`` runs the packaged policies' evaluations again
and records them (after such a change).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from .envs import check_env_id, check_filter, env_name
from .training import CONFIG, MODEL, NORMALIZATION

#: the spec prefix: ``pretrained:<env>``
PREFIX = "pretrained:"
#: where the packaged policies live
ROOT = Path(__file__).with_name("pretrained")
PROVENANCE = "provenance.json"
#: the filter a spec without one picks, in this order of preference
PREFERENCE = ("invariance", "cbf", "none")


def is_pretrained(spec: str | Path) -> bool:
    return str(spec).startswith(PREFIX)


def available(root: Path | None = None) -> dict[str, tuple[str, ...]]:
    """Env name -> the filters a pretrained policy exists for (in ``root``, default
    :data:`ROOT`)."""
    root = ROOT if root is None else Path(root)
    if not root.is_dir():
        return {}
    found = {}
    for env_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        filters = tuple(f for f in PREFERENCE if (env_dir / f / MODEL).is_file())
        if filters:
            found[env_dir.name] = filters
    return found


def _listing(root: Path | None) -> str:
    found = available(root)
    if not found:
        return "no pretrained policies are installed"
    return "pretrained policies: " + "; ".join(
        f"{PREFIX}{name} ({', '.join(filters)})" for name, filters in found.items()
    )


def pretrained_dir(spec: str, filter_name: str | None = None, root: Path | None = None) -> Path:
    """The packaged run directory of ``pretrained:<env>`` trained with ``filter_name``
    (None: the first of invariance, cbf, none that exists). ValueError naming what exists
    when there is none."""
    if not is_pretrained(spec):
        raise ValueError(f"{spec!r} does not start with {PREFIX!r}")
    name = env_name(check_env_id(str(spec)[len(PREFIX) :]))
    if filter_name is not None:
        check_filter(filter_name)
    filters = available(root).get(name, ())
    if filter_name is None and filters:
        filter_name = filters[0]
    if filter_name not in filters:
        wanted = f" trained with filter {filter_name}" if filter_name else ""
        raise ValueError(f"no pretrained policy for {name}{wanted}; {_listing(root)}")
    return (ROOT if root is None else Path(root)) / name / filter_name


def provenance(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / PROVENANCE
    return json.loads(path.read_text()) if path.is_file() else {}


def export_pretrained(run_dir: str | Path, dest_root: str | Path, record: dict[str, Any]) -> Path:
    """Copy the policy of the run in ``run_dir`` to ``dest_root/<EnvName>/<filter>/`` with
    ``record`` (what the baseline table measured for it) as its provenance; the run's
    episodes, TensorBoard logs and checkpoints stay behind. Returns the new directory."""
    run = Path(run_dir)
    if not (run / CONFIG).is_file() or not (run / MODEL).is_file():
        raise ValueError(f"{str(run)!r} holds no finished run ({CONFIG} and {MODEL})")
    config = json.loads((run / CONFIG).read_text())
    env_id, filter_name = config["config"]["env_id"], config["config"]["filter"]
    dest = Path(dest_root) / env_name(env_id) / filter_name
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    for name in (CONFIG, MODEL, NORMALIZATION):
        if (run / name).is_file():
            shutil.copy2(run / name, dest / name)
    (dest / PROVENANCE).write_text(json.dumps(record, indent=2, default=str) + "\n")
    return dest


def evaluate_again(
    run_dir: str | Path, record: dict[str, Any], code: str | None = None
) -> dict[str, Any]:
    """The evaluation of ``record`` (its filter, episodes and seed) of the policy in
    ``run_dir``, run by this checkout: ``{commit, episodes, success_rate, return_mean,
    violations}``; ``code``: the commit to record (default: the checkout's now)."""
    from ..benchmarks.report import commit
    from .evaluation import evaluate, evaluation_seed
    from .policies import load_policy

    episodes = record["budget"]["episodes"]
    summary = evaluate(
        load_policy(run_dir), record["filter"], episodes, evaluation_seed(record["seed"])
    ).summary()
    return {
        "commit": commit() if code is None else code,
        "episodes": episodes,
        "success_rate": summary["success_rate"],
        "return_mean": summary["return_mean"],
        "violations": summary["violations"],
    }


def record_evaluations(root: Path | None = None, log: Any = print) -> list[Path]:
    """Run every packaged policy's evaluation again and write it into its provenance
    (``evaluated``); returns the provenance files."""
    from ..benchmarks.report import commit

    root = ROOT if root is None else Path(root)
    code = commit()  # before the first record makes the checkout dirty
    written = []
    for name, filters in available(root).items():
        for filter_name in filters:
            run = root / name / filter_name
            record = provenance(run)
            record["evaluated"] = evaluate_again(run, record, code)
            (run / PROVENANCE).write_text(json.dumps(record, indent=2, default=str) + "\n")
            log(f"{name} / {filter_name}: {record['evaluated']}")
            written.append(run / PROVENANCE)
    return written


__all__ = [
    "PREFIX",
    "available",
    "evaluate_again",
    "export_pretrained",
    "is_pretrained",
    "pretrained_dir",
    "record_evaluations",
]
