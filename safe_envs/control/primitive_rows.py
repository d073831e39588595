"""The rows of the constraint primitives of :mod:`.constraints`, compiled (numba): one pass
over N calls' kinematics that writes h and its derivatives, a and b (3.1) -- and, for spheres
along constant-map kinematics, the pseudo input's rate (Lemma 3.7's S_a, S_b) -- straight into
the caller's arrays.

Every linearization of a primitive goes through these kernels: one call (N = 1), a batch of
calls (:meth:`~.constraints.ConstraintSet.linearize_batch`), every scenario of an uncertain
sphere (sec. 4.3) and the bounded rows of Lemma 4.1 (which also read the stacked rows e, e',
c - eta'' the sphere kernel leaves in ``X``). A call and the same call inside a batch run the
same loops in the same order, so their rows agree bit for bit. In numpy the same rows took
~25 array operations on 1-7 numbers per sphere group (20 us per call, most of it overhead).

Shapes: ``position``, ``velocity``, ``drift`` ``(N, d)``, ``input_map`` ``(N, d, m)``; the
outputs ``derivatives`` ``(N, k, w)`` (w >= the rows' relative degree; the kernels write
columns 0 ... r - 1 and zero the rest), ``a`` ``(N, k, m)``, ``b`` ``(N, k)``.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

_jit: Any = numba.njit(cache=True, nogil=True)  # (compiled functions are untyped to mypy)

#: below this squared distance to a sphere's centre the direction e / ||e|| is undefined; any
#: unit direction keeps the rows finite, the kernel takes e = (1e-12, 0, ...)
COINCIDENT = 1e-24


@_jit
def linear_row(
    normal: np.ndarray,
    offset: float,
    on_velocity: bool,
    n: int,
    row: int,
    position: np.ndarray,
    velocity: np.ndarray,
    input_map: np.ndarray,
    drift: np.ndarray,
    order: int,
    derivatives: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
) -> None:
    """Row ``row`` of call ``n``: h = normal . x - offset with x = p (r = order, h' =
    normal . p' for order 2) or x = p' (r = 1); a = normal A, b = normal . c."""
    dim, inputs, width = normal.shape[0], input_map.shape[2], derivatives.shape[2]
    chain = 1 if on_velocity else order
    h = 0.0
    dh = 0.0
    rate = 0.0
    for j in range(dim):
        x = velocity[n, j] if on_velocity else position[n, j]
        h += normal[j] * x
        if chain == 2:
            dh += normal[j] * velocity[n, j]
        rate += normal[j] * drift[n, j]
    derivatives[n, row, 0] = h - offset
    for c in range(1, width):
        derivatives[n, row, c] = 0.0
    if chain == 2:
        derivatives[n, row, 1] = dh
    for u in range(inputs):
        s = 0.0
        for j in range(dim):
            s += normal[j] * input_map[n, j, u]
        a[n, row, u] = s
    b[n, row] = rate


@_jit
def linear_rows(
    normals: np.ndarray,
    offsets: np.ndarray,
    on_velocity: bool,
    position: np.ndarray,
    velocity: np.ndarray,
    input_map: np.ndarray,
    drift: np.ndarray,
    order: int,
    derivatives: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
) -> None:
    """Rows of h = N x - o with x = p (half-spaces, boxes, (2.6), (3.76)-(3.81): r = order,
    h' = N p' for order 2) or x = p' (velocity limits (3.2)-(3.3): r = 1); a = N A, b = N c.
    ``velocity`` is read only for order 2 or ``on_velocity``."""
    for n in range(position.shape[0]):
        for i in range(normals.shape[0]):
            linear_row(
                normals[i],
                offsets[i],
                on_velocity,
                n,
                i,
                position,
                velocity,
                input_map,
                drift,
                order,
                derivatives,
                a,
                b,
            )


@_jit
def sphere_row(
    center: np.ndarray,
    center_velocity: np.ndarray,
    center_acceleration: np.ndarray,
    radius: float,
    sign: float,
    n: int,
    row: int,
    position: np.ndarray,
    velocity: np.ndarray,
    input_map: np.ndarray,
    drift: np.ndarray,
    order: int,
    derivatives: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    rated: bool,
    rate_a: np.ndarray,
    rate_b: np.ndarray,
    e: np.ndarray,
) -> None:
    """Row ``row`` of call ``n`` of the sphere (``center``, its velocity and acceleration
    (d,), ``radius``) by :func:`sphere_rows`' formulas; ``e`` ``(3, d)`` receives e, e',
    c - eta'' (order 1: e, 0, eta' - c)."""
    dim, inputs, width = center.shape[0], input_map.shape[2], derivatives.shape[2]
    for j in range(dim):
        e[0, j] = position[n, j] - center[j]
        if order == 2:
            e[1, j] = velocity[n, j] - center_velocity[j]
            e[2, j] = drift[n, j] - center_acceleration[j]
        else:
            e[1, j] = 0.0
            e[2, j] = center_velocity[j] - drift[n, j]
    squared = 0.0
    for j in range(dim):
        squared += e[0, j] * e[0, j]
    if squared < COINCIDENT:
        for j in range(dim):
            e[0, j] = 0.0
        e[0, 0] = 1e-12
        squared = 1e-24
    e_de = 0.0
    e_c = 0.0
    de_de = 0.0
    for j in range(dim):
        e_de += e[0, j] * e[1, j]
        e_c += e[0, j] * e[2, j]
        de_de += e[1, j] * e[1, j]
    inv = 1.0 / math.sqrt(squared)
    derivatives[n, row, 0] = sign * (radius - squared * inv)
    for c in range(1, width):
        derivatives[n, row, c] = 0.0
    for u in range(inputs):
        s = 0.0
        for j in range(dim):
            s += e[0, j] * input_map[n, j, u]
        a[n, row, u] = -sign * inv * s
    if order == 1:
        b[n, row] = sign * e_c * inv
        return
    radial = e_de * inv  # d' = e.e'/d
    derivatives[n, row, 1] = -sign * radial
    b[n, row] = sign * (radial * radial - de_de - e_c) * inv
    if not rated:
        return
    # h^(3) of h = r - d with e'' held: -3 w.e''/d + 3 (e.e') ||w||^2/d^3, w the
    # tangential relative velocity e' - n n^T e'
    along = radial * inv
    ww = de_de - radial * radial
    ww = ww if ww > 0.0 else 0.0
    gain_c = 0.0
    for u in range(inputs):
        rate_a[n, row, u] = 0.0
    for j in range(dim):
        gain = -3.0 * inv * (e[1, j] - e[0, j] * along)
        gain_c += gain * e[2, j]
        for u in range(inputs):
            rate_a[n, row, u] += sign * gain * input_map[n, j, u]
    rate_b[n, row] = sign * (gain_c + 3.0 * e_de * ww * inv * inv * inv)


@_jit
def sphere_rows(
    centers: np.ndarray,
    center_velocities: np.ndarray,
    center_accelerations: np.ndarray,
    radii: np.ndarray,
    sign: float,
    position: np.ndarray,
    velocity: np.ndarray,
    input_map: np.ndarray,
    drift: np.ndarray,
    order: int,
    derivatives: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    rated: bool,
    rate_a: np.ndarray,
    rate_b: np.ndarray,
    X: np.ndarray,
) -> None:
    """Rows of spheres h = sign (r - ||e||), e = p - eta, (2.9)-(2.10), (3.83)-(3.85), with
    centres, their velocities and accelerations ``(1, k, d)`` (the same in every call) or
    ``(N, k, d)`` (each call its own).

    Order 2 (r = 2): h' = -sign d' with d' = e^T e'/d, and h'' = a u + b = -sign d'' with
    d'' = e^T e''/d + ||e'||^2/d - (e^T e')^2/d^3, e'' = A u + c - eta'': a = -sign e^T A/d,
    b = sign ((e^T e')^2/d^2 - ||e'||^2 - e^T (c - eta''))/d. Order 1 (r = 1): h' = a u + b
    with a = -sign e^T A/d, b = sign e^T (eta' - c)/d.
    ``X`` ``(N, k, 3, d)`` receives the rows e, e', c - eta'' (order 1: e, 0, eta' - c) that
    the bounds of Lemma 4.1 read. With ``rated`` (order 2, A and c constant while u is held):
    ``rate_a`` ``(N, k, m)``, ``rate_b`` ``(N, k)`` of h^(3) = rate_a u + rate_b, the rate
    of the pseudo input over the interval that Lemma 3.7's S_a, S_b bound
    (:func:`~.constraints.sphere_rate_terms`).
    """
    shared = centers.shape[0] == 1
    for n in range(position.shape[0]):
        g = 0 if shared else n
        for i in range(centers.shape[1]):
            sphere_row(
                centers[g, i],
                center_velocities[g, i],
                center_accelerations[g, i],
                radii[i],
                sign,
                n,
                i,
                position,
                velocity,
                input_map,
                drift,
                order,
                derivatives,
                a,
                b,
                rated,
                rate_a,
                rate_b,
                X[n, i],
            )


@_jit
def set_rows(
    normals: np.ndarray,
    offsets: np.ndarray,
    on_velocity: np.ndarray,
    linear_at: np.ndarray,
    centers: np.ndarray,
    center_velocities: np.ndarray,
    center_accelerations: np.ndarray,
    radii: np.ndarray,
    sign: float,
    sphere_at: int,
    position: np.ndarray,
    velocity: np.ndarray,
    input_map: np.ndarray,
    drift: np.ndarray,
    order: int,
    derivatives: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    rated: bool,
    rate_a: np.ndarray,
    rate_b: np.ndarray,
) -> None:
    """All rows of a set of linear primitives (their rows stacked in ``normals``,
    ``offsets``, ``on_velocity``, written to rows ``linear_at``) and at most one sphere group
    (``centers`` ``(1 or N, k, d)``, written from row ``sphere_at``; k = 0: none) on one
    kinematics, in one call: :func:`linear_row` and :func:`sphere_row` over the calls."""
    shared = centers.shape[0] == 1
    e = np.empty((3, position.shape[1]))
    for n in range(position.shape[0]):
        for i in range(normals.shape[0]):
            linear_row(
                normals[i],
                offsets[i],
                on_velocity[i],
                n,
                linear_at[i],
                position,
                velocity,
                input_map,
                drift,
                order,
                derivatives,
                a,
                b,
            )
        g = 0 if shared else n
        for i in range(centers.shape[1]):
            sphere_row(
                centers[g, i],
                center_velocities[g, i],
                center_accelerations[g, i],
                radii[i],
                sign,
                n,
                sphere_at + i,
                position,
                velocity,
                input_map,
                drift,
                order,
                derivatives,
                a,
                b,
                rated,
                rate_a,
                rate_b,
                e,
            )
