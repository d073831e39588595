"""Parameter sharing for the training workflow: :func:`shared_policy_vec_env` turns the
(filtered) ParallelEnv into the SB3 VecEnv that ``safe-envs train`` learns on.

The implementation is public in :mod:`safe_envs.multiagent.vector` (usable without the
workflow); this module names it for the workflow, and says which extra is missing
(:class:`~safe_envs.agents.extras.MissingExtra`) when SuperSuit is not installed.
"""

from __future__ import annotations

from .extras import require

require("supersuit", "multi-agent training")

from ..multiagent.vector import (  # noqa: E402 - after the check of the extra
    SharedPolicyVecEnv,
    StepInfosOnly,
    shared_policy_vec_env,
)

__all__ = ["SharedPolicyVecEnv", "StepInfosOnly", "shared_policy_vec_env"]
