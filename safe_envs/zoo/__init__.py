"""rl-baselines3-zoo on the safe_envs ids, behind the safety filter.

``python -m safe_envs.zoo SCRIPT [ARGS ...]`` imports :mod:`safe_envs` (which registers the
``safe_envs/...`` ids with Gymnasium) and then runs the zoo's ``SCRIPT`` (``train``,
``enjoy`` or ``record_video``) in the same process with ``ARGS``, exactly as ``python -m
rl_zoo3.SCRIPT ARGS`` would. The zoo's ``record_video`` has no ``--gym-packages`` option, so
run directly it cannot find our ids (``KeyError: 'safe_envs/SafePointMass-v0'``).

For ``train`` on one of our ids without ``--conf-file``, the package's config for the algorithm
(:func:`config_path`, e.g. ``safe_envs/zoo/ppo.yml``) is used: it puts
:class:`~safe_envs.wrappers.SafetyFilter` on the env, logs each episode's cost in the Monitor
file and adds :class:`~safe_envs.agents.callbacks.SafetyMetricsCallback`. See docs/rl-zoo.md.

rl_zoo3 is optional: ``pip install 'safe-envs[zoo]'``.
"""

from __future__ import annotations

import argparse
import runpy
import sys
from collections.abc import Sequence
from pathlib import Path

#: script name -> the zoo's module that runs it as ``__main__``
SCRIPTS = {
    "train": "rl_zoo3.train",
    "enjoy": "rl_zoo3.enjoy",
    "record_video": "rl_zoo3.record_video",
}
CONFIG_DIR = Path(__file__).resolve().parent
USAGE = (
    "usage: python -m safe_envs.zoo {" + ",".join(SCRIPTS) + "} [ARGS ...]  "
    "(ARGS: the zoo's own, e.g. --algo ppo --env safe_envs/SafePointMass-v0)"
)


def shipped_algorithms() -> tuple[str, ...]:
    """Algorithms with a zoo config in the package (``safe_envs/zoo/<algo>.yml``)."""
    return tuple(sorted(path.stem for path in CONFIG_DIR.glob("*.yml")))


def config_path(algo: str = "ppo") -> Path:
    """The package's rl-baselines3-zoo config for ``algo``: pass it as ``--conf-file``."""
    path = CONFIG_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(
            f"no zoo config for algo {algo!r} in safe_envs (shipped: "
            f"{', '.join(shipped_algorithms())}): copy one, change its hyperparameters and "
            "pass it with --conf-file (docs/rl-zoo.md)"
        )
    return path


def _config_ids(path: Path) -> set[str]:
    import yaml

    with path.open() as handle:
        return set(yaml.safe_load(handle))


def zoo_argv(script: str, args: Sequence[str]) -> list[str]:
    """The zoo's arguments for ``script``: ``args``, plus ``--conf-file`` with the package's
    config when ``script`` is ``train``, none is given, and the env is one of its ids."""
    args = list(args)
    if script != "train":
        return args
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default="ppo")  # the zoo's defaults
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-conf", "--conf-file", default=None)
    known, _ = parser.parse_known_args(args)
    if known.conf_file is not None or known.algo not in shipped_algorithms():
        return args
    path = config_path(known.algo)
    if known.env not in _config_ids(path):
        return args
    print(f"safe_envs.zoo: --conf-file {path}", file=sys.stderr)
    return [*args, "--conf-file", str(path)]


def main(argv: Sequence[str] | None = None) -> None:
    """Run the zoo's script ``argv[0]`` with ``argv[1:]``, the safe_envs ids registered."""
    from ..agents.extras import require

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return
    script, args = argv[0], argv[1:]
    if script not in SCRIPTS:
        raise ValueError(f"unknown zoo script {script!r}: use one of {', '.join(SCRIPTS)}")
    require("rl_zoo3", "python -m safe_envs.zoo (rl-baselines3-zoo)")
    import safe_envs  # noqa: F401  (registers the ids)

    module = SCRIPTS[script]
    saved = sys.argv
    sys.argv = [module, *zoo_argv(script, args)]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        sys.argv = saved
