"""Hyperparameters per algorithm and env, read from the TOML files in ``hyperparams/``.

Each file (``ppo.toml``, ``sac.toml``, ``td3.toml``; ``<algo>.toml`` for every algorithm of
:data:`ALGORITHM_SPECS`) has a ``[default]`` table and one table per env id that overrides it
key by key; an env table's ``filter.<name>`` sub-table
(``["safe_envs/SafePointMass-v0".filter.cbf]``) overrides that env's values for training
behind that filter. A file may start with ``extends = "ppo"``: it then holds only what
differs from that algorithm's file (its ``[default]`` over the other's ``[default]``, its env
tables over the other's env tables, and an env table of either over both defaults). The
trainer takes out what is not an argument of the algorithm's class (:data:`TRAINER_KEYS`) and
passes the rest on.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .envs import FILTERS, check_filter, env_ids

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


@dataclass(frozen=True)
class AlgorithmSpec:
    """Where an algorithm's class lives (``"module:Class"``, imported when it is used) and
    whether it learns off-policy from a replay buffer (SAC, TD3: HER applies, rewards are
    not normalized by default)."""

    target: str
    off_policy: bool


#: every algorithm the workflow trains; another one is a line here and a TOML file
ALGORITHM_SPECS: dict[str, AlgorithmSpec] = {
    "ppo": AlgorithmSpec("stable_baselines3:PPO", off_policy=False),
    "sac": AlgorithmSpec("stable_baselines3:SAC", off_policy=True),
    "td3": AlgorithmSpec("stable_baselines3:TD3", off_policy=True),
    "ppo_lagrangian": AlgorithmSpec("safe_envs.agents.lagrangian:PPOLagrangian", off_policy=False),
}
ALGORITHMS = tuple(ALGORITHM_SPECS)
#: keys the trainer reads itself (docs/workflow.md): ``total_timesteps`` (the budget when no
#: timesteps are given), ``n_envs`` (vectorized copies), ``vec_env`` (``auto`` / ``dummy`` /
#: ``subproc``), ``torch_threads`` (the learner's), ``policy``, ``normalize`` and
#: ``normalize_reward`` (SB3's VecNormalize), ``goal_observation`` and ``her``
#: (goal-conditioned Dict observations, HER's replay buffer), TD3's ``action_noise_std``
TRAINER_KEYS = (
    "total_timesteps",
    "n_envs",
    "vec_env",
    "torch_threads",
    "policy",
    "normalize",
    "normalize_reward",
    "goal_observation",
    "her",
    "action_noise_std",
)
VEC_ENVS = ("auto", "dummy", "subproc")
DATA = Path(__file__).with_name("hyperparams")


def check_algorithm(algo: str) -> str:
    """The lower-case algorithm name; ValueError with the choices for an unknown one."""
    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")
    return name


def algorithm_spec(algo: str) -> AlgorithmSpec:
    """The :class:`AlgorithmSpec` of ``algo`` (ValueError for an unknown one)."""
    return ALGORITHM_SPECS[check_algorithm(algo)]


def load_hyperparams(
    algo: str,
    env_id: str,
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    filter: str | None = None,
) -> dict[str, Any]:
    """The hyperparameters of ``algo`` for ``env_id`` behind ``filter``: ``[default]``, then
    the env's table, then its ``filter.<filter>`` sub-table (none when ``filter`` is None),
    then ``overrides``. ``path``: a TOML file of the same layout instead of the packaged one
    (its ``extends`` names a packaged file).
    """
    algo = check_algorithm(algo)
    file = Path(path) if path is not None else DATA / f"{algo}.toml"
    default, own = _tables(file, env_id, seen=())
    per_filter = own.pop("filter", {})
    default.pop("filter", None)
    params = {**default, **own}
    if filter is not None:
        params.update(per_filter.get(check_filter(filter), {}))
    params.update(overrides or {})
    return params


def _tables(file: Path, env_id: str, seen: tuple[str, ...]) -> tuple[dict, dict]:
    """The ``[default]`` table and ``env_id``'s table of ``file``, merged over those of the
    file it ``extends``."""
    try:
        with file.open("rb") as handle:
            tables = tomllib.load(handle)
    except FileNotFoundError:
        raise ValueError(f"hyperparameter file {str(file)!r} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"hyperparameter file {str(file)!r} is not valid TOML: {error}") from None
    base = tables.pop("extends", None)
    unknown = sorted(set(tables) - {"default", *env_ids()})
    if unknown:
        raise ValueError(
            f"hyperparameter file {str(file)!r} has tables {unknown} that name no env; "
            f"tables are [default] and env ids: {', '.join(env_ids())}"
        )
    default, own = dict(tables.get("default", {})), dict(tables.get(env_id, {}))
    if "filter" in default:
        raise ValueError(
            f"hyperparameter file {str(file)!r}: filter tables belong in an env's table "
            f'(["{env_id}".filter.cbf]), not in [default]'
        )
    _check_filter_tables(file, env_id, own.get("filter", {}))
    if base is None:
        return default, own
    if not isinstance(base, str) or base not in ALGORITHMS:
        raise ValueError(
            f"hyperparameter file {str(file)!r}: extends must name an algorithm "
            f"({', '.join(ALGORITHMS)}), got {base!r}"
        )
    if base in seen:
        raise ValueError(f"hyperparameter files extend each other in a loop: {(*seen, base)}")
    base_default, base_own = _tables(DATA / f"{base}.toml", env_id, (*seen, base))
    filters = base_own.get("filter", {})
    merged = {
        f: {**filters.get(f, {}), **own.get("filter", {}).get(f, {})}
        for f in {*filters, *own.get("filter", {})}
    }
    own = {**base_own, **own, **({"filter": merged} if merged else {})}
    return {**base_default, **default}, own


def _check_filter_tables(file: Path, env_id: str, tables: Any) -> None:
    """An env table's ``filter`` entry is a table of tables named by filters."""
    if not isinstance(tables, dict) or not all(isinstance(t, dict) for t in tables.values()):
        raise ValueError(
            f"hyperparameter file {str(file)!r}: {env_id}'s filter entry must hold tables "
            f'named by filters (["{env_id}".filter.cbf]), got {tables!r}'
        )
    unknown = sorted(set(tables) - set(FILTERS))
    if unknown:
        raise ValueError(
            f"hyperparameter file {str(file)!r}: {env_id} has filter tables {unknown}; "
            f"filters are {', '.join(FILTERS)}"
        )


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
