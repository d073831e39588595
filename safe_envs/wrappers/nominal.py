"""The check both filters make of a policy's nominal action before filtering it."""

from __future__ import annotations

import numpy as np


def check_nominal(
    action: np.ndarray,
    u_nominal: np.ndarray,
    max_action: float,
    owner: str,
    agent: str | None = None,
) -> None:
    """ValueError naming the filter ``owner`` (and the ``agent``) when a component of the
    nominal ``action`` exceeds ``max_action`` or its nominal input ``u_nominal`` overflowed.

    The filters keep the constraints for bounded nominal inputs, not for any (docs/envs.md,
    ``max_action``), so an absurd action is refused before anything is filtered or stepped.
    """
    peak = float(np.max(np.abs(action), initial=0.0))
    if peak > max_action:
        raise ValueError(
            f"{_whose(owner, agent)} {action} exceeds max_action={max_action:g} (largest "
            f"|component|: {peak:.3g}); the filter keeps the constraints only for bounded "
            "nominal inputs "
            "(pass max_action= to change it)"
        )
    if not np.isfinite(u_nominal).all():
        raise ValueError(
            f"{_whose(owner, agent)} {action} gives a non-finite nominal input {u_nominal} "
            "(overflow)"
        )


def _whose(owner: str, agent: str | None) -> str:
    return f"{owner}: the nominal action" + ("" if agent is None else f" of {agent}")
