"""Algorithm 1 of the thesis (sec. 3.2.2): corrective control in sampled systems.

The input u_c of (3.57) holds the conditions of the rows in B_max, and which rows must be in
B_max depends on u_c: the extended active set B_act,chat (3.52) holds the rows whose
invariance function could reach zero within the interval under the pseudo input z = a u_c + b.
Algorithm 1 resolves the circle: start from the nominal input with B_max empty, add
B_act,chat(z) to B_max, project again with z_c,i of (3.53) for every row of B_max, and repeat
until B_act,chat(z) lies in B_max.

:func:`grow_maximum_active_set` is that loop, for both filters: :class:`~.corrective.
CorrectiveControl` (one plant) and :class:`~.shared.SharedCorrectiveControl` (the stacked inputs of
several agents). They differ in how they project (3.57) together with their other conditions,
and in how the pseudo input over the interval follows from the input (robust |u| terms,
rates of moving rows); those come in as the callables ``pseudo_input`` and ``project``.

Termination: a row enters B_max only while it is outside it, so every round that does not
stop adds at least one row, and after at most l rounds (l rows) B_max = B and nothing is left
to add -- the thesis's own argument that B_max converges "as it maximally contains all
constraints". No round cap is needed, and no row is ever left unhandled.

A Phi^max that is NaN or +inf stops the filter with a ValueError (NaN would read as "not
active" and switch a row off): it names the nominal input when the rows are finite (the
pseudo input a u + b overflowed), else the rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np

from .invariance import corrective_pseudo_input
from .sampled import adapted_gamma, max_invariance_over_interval

Solution = TypeVar("Solution")


class ChainRows(Protocol):
    """What Algorithm 1 reads of the rows: the chains (3.6)-(3.8) and h^(r) = a u + b."""

    derivatives: np.ndarray
    relative_degree: np.ndarray
    a: np.ndarray
    b: np.ndarray


def sampled_pseudo_input(
    phi: np.ndarray,
    derivatives: np.ndarray,
    relative_degree: np.ndarray,
    gamma: np.ndarray,
    sampling_time: float,
) -> np.ndarray:
    """z_c,i[k] of (3.53): (3.16) where Phi_i[k] >= 0, the adapted gamma_hat_i elsewhere.

    Rows enter B_max only once they are (or would become) active; a row in B_max with
    Phi_i[k] < 0 keeps gamma_hat_i for the rest of Algorithm 1, which keeps Phi_i^max <= 0.
    """
    below = phi < 0
    if below.all():  # the usual case: rows about to become active during the step (3.54)
        return adapted_gamma(derivatives, relative_degree, gamma, sampling_time)
    z_c = corrective_pseudo_input(phi, derivatives, relative_degree, gamma)
    if below.any():
        z_c[below] = adapted_gamma(
            derivatives[below], relative_degree[below], gamma[below], sampling_time
        )
    return z_c


def grow_maximum_active_set(
    rows: ChainRows,
    phi: np.ndarray,
    gamma: np.ndarray,
    sampling_time: float,
    start: Solution,
    pseudo_input: Callable[[Solution], np.ndarray],
    project: Callable[[np.ndarray, np.ndarray], Solution],
    u_nominal: np.ndarray,
    excluded: np.ndarray | None = None,
) -> tuple[Solution, np.ndarray, int]:
    """Algorithm 1: grow B_max until the extended active set (3.52) of the input lies in it.

    Args:
        rows: the constraint rows (for robust rows: their worst instance, (4.15)).
        phi: ``(l,)`` Phi_i[k], the invariance functions at t_k.
        gamma: ``(l,)`` gamma_i < 0.
        sampling_time: T_A.
        start: the solution without invariance conditions (the nominal input, or its
            projection onto the conditions that hold regardless of B_max).
        pseudo_input: solution -> ``(l,)`` the z_i that bound Phi_i^max over the interval.
        project: ``(B_max mask, z_c)`` -> the solution of (3.57) with z_c,i for i in B_max.
        u_nominal: the nominal input, named in the error when z overflows.
        excluded: rows that never enter B_max (CBF rows, Remark 3.15), or None.

    Returns:
        ``(solution, B_max mask, rounds)``: the last solution, the rows whose conditions it
        holds, and the projections made (0 when the start stood).
    """
    derivatives, relative_degree = rows.derivatives, rows.relative_degree
    count = phi.shape[0]
    in_b_max = np.zeros(count, dtype=bool)
    z_c = np.empty(count)
    solution, rounds = start, 0
    while True:
        z = pseudo_input(solution)
        phi_max = max_invariance_over_interval(
            derivatives, relative_degree, gamma, z, sampling_time, phi
        )
        if excluded is not None:
            phi_max[excluded] = -np.inf
        phi_max[in_b_max] = -np.inf
        top = phi_max.max() if count else -np.inf
        if math.isnan(top) or top == math.inf:
            raise not_finite_error(rows, u_nominal)
        if top < 0:
            return solution, in_b_max, rounds
        new = phi_max >= 0
        in_b_max |= new
        z_c[new] = sampled_pseudo_input(
            phi[new], derivatives[new], relative_degree[new], gamma[new], sampling_time
        )
        solution = project(in_b_max, z_c)
        rounds += 1


def not_finite_error(rows: ChainRows, u_nominal: np.ndarray) -> ValueError:
    """The error for a NaN / inf invariance function: the input's or the rows'."""
    finite = (
        np.isfinite(rows.derivatives).all()
        and np.isfinite(rows.a).all()
        and np.isfinite(rows.b).all()
    )
    if finite:
        return ValueError(
            f"u_nominal {u_nominal} is too large for the filter: the pseudo input "
            "a u + b (or the invariance function over the step) overflows, "
            "while the constraint rows are finite"
        )
    return ValueError("constraint rows contain NaN or inf (check the state / kinematics)")
