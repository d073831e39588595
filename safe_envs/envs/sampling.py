"""The sampling period, one pair of keywords in every env.

``control_period`` is T_A [s], the period an action (and the filter's input) is held: the
sampling time of the sampled-time filters (sec. 3.2.2) and of the env's step.
``physics_substeps`` is the number of PyBullet steps, of T_A / ``physics_substeps`` each,
that simulate one period (envs that integrate exactly, SafePointMass-v0 and swarm_v0, have
``control_period`` alone).

The names the envs had before are accepted with a DeprecationWarning and mean what they
meant: SafeReachTorque-v0's ``physics_timestep`` + ``frame_skip`` and SafeCartPole-v0's
``timestep`` + ``frame_skip`` (the physics step dt and the steps per period, T_A = dt x steps).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

from ..control._validation import integer, positive


@dataclass(frozen=True)
class Sampling:
    """T_A, the physics step dt and the steps per period (T_A = dt x physics_substeps)."""

    control_period: float
    physics_timestep: float
    physics_substeps: int


def sampling(
    control_period: float | None,
    physics_substeps: int,
    fixed_timestep: float | None = None,
) -> Sampling:
    """The sampling of ``control_period`` split into ``physics_substeps`` physics steps.

    ``control_period=None`` (SafeReach-v0's default) keeps the env's ``fixed_timestep``
    and makes T_A that step times ``physics_substeps``.
    """
    steps = integer(physics_substeps, "physics_substeps", minimum=1)
    if control_period is None:
        if fixed_timestep is None:
            raise ValueError("control_period must be given")
        return Sampling(steps * fixed_timestep, fixed_timestep, steps)
    period = positive(control_period, "control_period")
    return Sampling(period, period / steps, steps)


def deprecated_sampling(
    env: str,
    timestep_name: str,
    timestep: float | None,
    frame_skip: int | None,
    defaults: tuple[float, int],
    given: tuple[float, int],
) -> Sampling | None:
    """The sampling of the deprecated keywords ``timestep_name`` and ``frame_skip``, None
    when neither is given.

    ``defaults`` are the old keywords' defaults (dt, steps); ``given`` the new keywords'
    values, which must then be left at their defaults (ValueError for a mix).
    """
    if timestep is None and frame_skip is None:
        return None
    dt = positive(defaults[0] if timestep is None else timestep, timestep_name)
    steps = integer(defaults[1] if frame_skip is None else frame_skip, "frame_skip", minimum=1)
    period = steps * dt
    if given != (defaults[0] * defaults[1], defaults[1]):
        raise ValueError(
            f"{env}: pass either control_period and physics_substeps or the deprecated "
            f"{timestep_name} and frame_skip, not both"
        )
    old = [n for n, v in ((timestep_name, timestep), ("frame_skip", frame_skip)) if v is not None]
    warnings.warn(
        f"{env}: {' and '.join(old)} {'are' if len(old) > 1 else 'is'} deprecated; pass "
        f"control_period={period!r} and physics_substeps={steps} (the same sampling)",
        DeprecationWarning,
        stacklevel=3,
    )
    return Sampling(period, dt, steps)


class DeprecatedAlias:
    """A read-only attribute under its old name that warns and reads the new one."""

    def __init__(self, new: str) -> None:
        self.new = new

    def __set_name__(self, owner: type, name: str) -> None:
        self.old = name

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return self
        warnings.warn(
            f"{type(obj).__name__}.{self.old} is deprecated; read {self.new}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(obj, self.new)
