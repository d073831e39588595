"""Success as "reached and held": the task's error within a tolerance for a
number of consecutive steps. Judged against the target the constraints leave admissible, so
a controller that keeps the constraints can always meet it."""

from __future__ import annotations

import math

from .base import require_positive


class ReachAndHold:
    """Counts the consecutive steps whose task error is within ``tolerance``; the task is
    met once ``hold_steps`` of them follow each other (and stays met until :meth:`reset`).

    ``tolerance``: the error at or below which a step counts (e.g. metres to the admissible
    target); ``hold_steps``: how many such steps in a row make a success (>= 1).
    """

    def __init__(self, tolerance: float, hold_steps: int) -> None:
        require_positive(tolerance=tolerance)
        if isinstance(hold_steps, bool) or not isinstance(hold_steps, int) or hold_steps < 1:
            raise ValueError(f"hold_steps must be an int >= 1, got {hold_steps!r}")
        self.tolerance = float(tolerance)
        self.hold_steps = hold_steps
        self.reset()

    def reset(self) -> None:
        self.held = 0  # consecutive steps within tolerance, up to now
        self.succeeded = False

    def update(self, error: float) -> bool:
        """Count this step's ``error`` (NaN counts as outside); True once the task is met."""
        if math.isfinite(error) and error <= self.tolerance:
            self.held += 1
        else:
            self.held = 0
        if self.held >= self.hold_steps:
            self.succeeded = True
        return self.succeeded

    @property
    def progress(self) -> float:
        """The fraction of the hold window already held, in [0, 1] (an observation entry)."""
        return min(1.0, self.held / self.hold_steps)
