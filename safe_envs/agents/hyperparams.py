"""Hyperparameters per algorithm and env, read from the TOML files in ``hyperparams/``.

Each file (``ppo.toml``, ``sac.toml``, ``td3.toml``) has a ``[default]`` table and one table
per env id that overrides it key by key. The trainer takes out what is not an argument of the
SB3 algorithm (``TRAINER_KEYS``) and passes the rest on.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .envs import env_ids

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ALGORITHMS = ("ppo", "sac", "td3", "ppo_lagrangian")
#: keys the trainer reads itself: vectorized copies, the policy class, TD3's noise, and
#: ``normalize`` (observations and rewards scaled by running statistics, SB3's VecNormalize)
TRAINER_KEYS = ("n_envs", "policy", "action_noise_std", "normalize")
DATA = Path(__file__).with_name("hyperparams")


def check_algorithm(algo: str) -> str:
    """The lower-case algorithm name; ValueError with the choices for an unknown one."""
    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")
    return name


def load_hyperparams(
    algo: str,
    env_id: str,
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The hyperparameters of ``algo`` for ``env_id``: ``[default]``, then the env's table,
    then ``overrides``. ``path``: a TOML file of the same layout instead of the packaged one.
    """
    algo = check_algorithm(algo)
    file = Path(path) if path is not None else DATA / f"{algo}.toml"
    try:
        with file.open("rb") as handle:
            tables = tomllib.load(handle)
    except FileNotFoundError:
        raise ValueError(f"hyperparameter file {str(file)!r} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"hyperparameter file {str(file)!r} is not valid TOML: {error}") from None
    unknown = sorted(set(tables) - {"default", *env_ids()})
    if unknown:
        raise ValueError(
            f"hyperparameter file {str(file)!r} has tables {unknown} that name no env; "
            f"tables are [default] and env ids: {', '.join(env_ids())}"
        )
    params = dict(tables.get("default", {}))
    params.update(tables.get(env_id, {}))
    params.update(overrides or {})
    return params


def parse_assignments(items: list[str] | None) -> dict[str, Any]:
    """``["key=value", ...]`` from the command line, each value read as a TOML value
    (``1e-3``, ``true``, ``[64, 64]``, ``"text"``), bare words as strings."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"expected key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        out[key.strip()] = value
    return out
