"""Agents and the workflow around them: nominal controllers usable as policies, training
with stable-baselines3 (filter in the loop), evaluation, comparison reports, videos, sweeps.

The command line (``safe-envs``, :mod:`safe_envs.cli`) is a thin layer over these functions;
stable-baselines3, matplotlib, imageio and Ray are imported only by what needs them.
"""

from .envs import env_ids, make_env
from .evaluation import Evaluation, evaluate
from .nominal import NominalPolicy, nominal_policy
from .policies import load_policy
from .training import TrainConfig, TrainResult, train

__all__ = [
    "Evaluation",
    "NominalPolicy",
    "TrainConfig",
    "TrainResult",
    "env_ids",
    "evaluate",
    "load_policy",
    "make_env",
    "nominal_policy",
    "train",
]
