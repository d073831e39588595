"""Augmented invariance control (thesis sec. 3.2.1) with a single integrator, v = 1.

The plant input becomes the state of an integrator chi' = u_a, u = chi (3.42), so A_a = I and
b_a = 0. Invariance control then acts on u_a against the augmented rows of relative degree
r_i + 1 (Lemma 3.4, (3.45)-(3.46)) and the applied input u = chi is continuous: switching moves
to its derivative. Augmented nominal control (3.47) for v = 1 is

    u_nominal,a = u_nominal' - k0 (u - u_nominal),   k0 > 0 (Lemma 3.5).

The filter is stateful (chi); call :meth:`reset` at the start of every episode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_vector, boolean, positive
from .corrective import CorrectiveControl
from .report import FilterReport
from .rows import ConstraintRows


def augment_rows(
    rows: ConstraintRows, chi: ArrayLike, a_rate: ArrayLike, b_rate: ArrayLike
) -> ConstraintRows:
    """Rows of the augmented system (3.45) from the plant's rows.

    With h^(r) = a chi + b along the augmented system, h^(r+1) = a u_a + (a' chi + b'), so the
    chain gains the state a chi + b, the input row stays a (A_a = I) and b~ = a' chi + b'.

    Args:
        rows: the plant's rows at the current state (input u = chi).
        chi: the current plant input.
        a_rate, b_rate: time derivatives a' ``(l, m)`` and b' ``(l,)`` along the augmented
            system's drift.
    """
    chi = as_vector(chi, "chi", rows.input_dim)
    a_rate = np.asarray(a_rate, dtype=float).reshape(rows.a.shape)
    b_rate = as_vector(b_rate, "b_rate", rows.count)
    width = rows.derivatives.shape[1] + 1
    derivatives = np.zeros((rows.count, width))
    derivatives[:, : width - 1] = rows.derivatives
    top = rows.a @ chi + rows.b
    derivatives[np.arange(rows.count), rows.relative_degree] = top
    return ConstraintRows(
        derivatives, rows.a, a_rate @ chi + b_rate, rows.relative_degree + 1, rows.groups
    )


class AugmentedInvarianceControl:
    """Continuous-input invariance control by augmentation with one integrator (Example 3.8).

    Args:
        input_dim: m.
        k0: gain of augmented nominal control (3.47), k0 > 0 makes s + k0 Hurwitz.
        sampling_time: step T of the integrator chi (forward Euler) and of the sampled-time
            invariance conditions when ``sampled`` is True.
        gamma: gamma_i < 0 of the augmented invariance functions (units of h^(r+1)).
        sampled: use the sampled-time conditions (sec. 3.2.2) on the augmented rows.
        **kwargs: further :class:`CorrectiveControl` options (weights, solver, ...).
    """

    def __init__(
        self,
        input_dim: int,
        k0: float,
        sampling_time: float,
        gamma=-10.0,
        sampled: bool = True,
        initial_input=None,
        **kwargs,
    ):
        k0 = positive(k0, "k0 (Lemma 3.5: s + k0 Hurwitz)")
        sampling_time = positive(sampling_time, "sampling_time")
        sampled = boolean(sampled, "sampled")
        for key in ("method", "boundedness", "sampling_time"):
            if key in kwargs:
                raise ValueError(
                    f"{key!r} is fixed by augmented invariance control (invariance conditions "
                    "on the augmented rows, sampled or not); it cannot be passed through"
                )
        self.k0 = float(k0)
        self.dt = float(sampling_time)
        self.inner = CorrectiveControl(
            input_dim,
            method="invariance",
            gamma=gamma,
            sampling_time=self.dt if sampled else None,
            **kwargs,
        )
        self.input_dim = self.inner.input_dim
        self.reset(initial_input)

    def reset(self, initial_input: ArrayLike | None = None) -> None:
        """Start a new episode with u = chi = ``initial_input`` (zero when omitted)."""
        self.chi = (
            np.zeros(self.input_dim)
            if initial_input is None
            else as_vector(initial_input, "initial_input", self.input_dim).copy()
        )
        self.rate = np.zeros(self.input_dim)

    @property
    def input(self) -> np.ndarray:
        """The integrator state chi: the plant input at the current sampling instant.

        After :meth:`step`, :attr:`rate` holds u_a, the slope of chi over the step just
        decided.
        """
        return self.chi.copy()

    def nominal_rate(self, u_nominal: ArrayLike, u_nominal_rate: ArrayLike) -> np.ndarray:
        """Augmented nominal control (3.47) for v = 1."""
        return u_nominal_rate - self.k0 * (self.chi - u_nominal)

    def step(
        self, u_nominal, u_nominal_rate, augmented_rows: ConstraintRows
    ) -> tuple[np.ndarray, FilterReport]:
        """Return the input to hold over the coming step and advance chi by one step.

        ``augmented_rows`` are the rows of the augmented system at (x[k], chi[k]), e.g. from
        :func:`augment_rows` or a model's Lie derivatives of the augmented dynamics.

        The integrator makes chi ramp from chi[k] to chi[k+1] = chi[k] + T u_a over the step;
        the sampled-time conditions predict the constraints for that ramp. A plant that holds
        its input constant over the step (zero-order hold) gets the ramp's mean
        chi[k] + T u_a / 2: with it, a constraint of relative degree 1 reaches at t_{k+1}
        exactly the state the prediction assumed (and is linear in between), while one of
        relative degree 2 differs by T^3/12 * a u_a, so there the guarantee holds only up to
        that term. A plant that can follow the ramp itself uses :attr:`input` and
        :attr:`rate`, and then the sampled-time guarantee holds exactly.
        """
        u_no = as_vector(u_nominal, "u_nominal", self.input_dim)
        u_no_rate = as_vector(u_nominal_rate, "u_nominal_rate", self.input_dim)
        u_a, report = self.inner.filter(self.nominal_rate(u_no, u_no_rate), augmented_rows)
        held = self.chi + (0.5 * self.dt) * u_a
        self.rate = u_a
        self.chi = self.chi + self.dt * u_a
        return held, report
