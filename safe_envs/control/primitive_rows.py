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
    calls, count, dim = position.shape[0], normals.shape[0], normals.shape[1]
    inputs, width = input_map.shape[2], derivatives.shape[2]
    chain = 1 if on_velocity else order
    for n in range(calls):
        for i in range(count):
            h = 0.0
            dh = 0.0
            rate = 0.0
            for j in range(dim):
                x = velocity[n, j] if on_velocity else position[n, j]
                h += normals[i, j] * x
                if chain == 2:
                    dh += normals[i, j] * velocity[n, j]
                rate += normals[i, j] * drift[n, j]
            derivatives[n, i, 0] = h - offsets[i]
            for c in range(1, width):
                derivatives[n, i, c] = 0.0
            if chain == 2:
                derivatives[n, i, 1] = dh
            for u in range(inputs):
                s = 0.0
                for j in range(dim):
                    s += normals[i, j] * input_map[n, j, u]
                a[n, i, u] = s
            b[n, i] = rate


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
    calls, count, dim = position.shape[0], centers.shape[1], centers.shape[2]
    inputs, width = input_map.shape[2], derivatives.shape[2]
    shared = centers.shape[0] == 1
    for n in range(calls):
        g = 0 if shared else n
        for i in range(count):
            for j in range(dim):
                X[n, i, 0, j] = position[n, j] - centers[g, i, j]
                if order == 2:
                    X[n, i, 1, j] = velocity[n, j] - center_velocities[g, i, j]
                    X[n, i, 2, j] = drift[n, j] - center_accelerations[g, i, j]
                else:
                    X[n, i, 1, j] = 0.0
                    X[n, i, 2, j] = center_velocities[g, i, j] - drift[n, j]
            squared = 0.0
            for j in range(dim):
                squared += X[n, i, 0, j] * X[n, i, 0, j]
            if squared < COINCIDENT:
                for j in range(dim):
                    X[n, i, 0, j] = 0.0
                X[n, i, 0, 0] = 1e-12
                squared = 1e-24
            e_de = 0.0
            e_c = 0.0
            de_de = 0.0
            for j in range(dim):
                e_de += X[n, i, 0, j] * X[n, i, 1, j]
                e_c += X[n, i, 0, j] * X[n, i, 2, j]
                de_de += X[n, i, 1, j] * X[n, i, 1, j]
            inv = 1.0 / math.sqrt(squared)
            derivatives[n, i, 0] = sign * (radii[i] - squared * inv)
            for c in range(1, width):
                derivatives[n, i, c] = 0.0
            for u in range(inputs):
                s = 0.0
                for j in range(dim):
                    s += X[n, i, 0, j] * input_map[n, j, u]
                a[n, i, u] = -sign * inv * s
            if order == 1:
                b[n, i] = sign * e_c * inv
                continue
            radial = e_de * inv  # d' = e.e'/d
            derivatives[n, i, 1] = -sign * radial
            b[n, i] = sign * (radial * radial - de_de - e_c) * inv
            if not rated:
                continue
            # h^(3) of h = r - d with e'' held: -3 w.e''/d + 3 (e.e') ||w||^2/d^3, w the
            # tangential relative velocity e' - n n^T e'
            along = radial * inv
            ww = de_de - radial * radial
            ww = ww if ww > 0.0 else 0.0
            gain_c = 0.0
            for u in range(inputs):
                rate_a[n, i, u] = 0.0
            for j in range(dim):
                gain = -3.0 * inv * (X[n, i, 1, j] - X[n, i, 0, j] * along)
                gain_c += gain * X[n, i, 2, j]
                for u in range(inputs):
                    rate_a[n, i, u] += sign * gain * input_map[n, j, u]
            rate_b[n, i] = sign * (gain_c + 3.0 * e_de * ww * inv * inv * inv)
