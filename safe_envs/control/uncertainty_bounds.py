"""Bounds of Lemma 4.1 / 4.2 for uncertain positions of the constraint primitives.

The uncertain parameter is a translation Delta of the constraint's geometry (a sphere's
centre, a half-space's plane), constant in time, known to lie in a ball of radius rho around
the nominal value: surely (robust, D_rob, Assumption 4.1) or with probability p (the ball D_p
of Assumption 4.2, e.g. r_pr = p^alpha r_max of (4.34)). For that set the functions here
return the bounds (4.13) on Delta_h, Delta_h', Delta_a and Delta_b of (4.4)-(4.7).

Spheres (sec. 4.5.2, (4.36)-(4.40)): with e = p - c the direction n = e / ||e|| of the true
centre lies in the cone of half-angle phi^max = asin(rho / ||e_bar||) around the nominal
direction n_bar (4.40) -- the thesis bounds the change of n by sqrt(2 (1 - cos phi^max)).
Here each term is bounded by its exact extreme over that cone instead: for a vector v at the
angle theta to n_bar, n.v ranges over ||v|| [cos(min(theta + phi, pi)), cos(max(theta - phi,
0))]. That is never looser than the thesis's bounds (tests/control/test_uncertain_bounds.py
checks it) and equal to them in the worst direction. With the centre's velocity and
acceleration known (Delta constant, so c' = c_bar', c'' = c_bar''):

* h = r - ||e||: |Delta_h| <= rho;
* h' = -n.e': Delta_h' within the cone range of n.e' (e' = p' - c');
* a = -n^T A: |Delta_a_j| within the cone range of n.A_j (A_j: column j of the input map);
* b = -n.(c_drift - c'') - ||e'_perp||^2 / ||e|| with e'_perp the part of e' normal to n:
  the first term within its cone range, the second from the cone range of n.e' and
  ||e|| within [||e_bar|| - rho, ||e_bar|| + rho] (each factor at its extreme: valid, not
  exact, since the two extremes need not occur for the same centre).
  (The thesis's (4.37) has a wrong sign on its last term; the bound of sec. 4.5.2 holds
  either way and is looser than this one.)
"""

from __future__ import annotations

import numpy as np

from .rows import UncertaintyBounds

_D_MIN = 1e-12


def cone_range(
    direction: np.ndarray, vectors: np.ndarray, cos_phi: np.ndarray, sin_phi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Range of n.v over unit vectors n within the angle phi of the unit ``direction``.

    Args:
        direction: ``(k, d)`` unit vectors n_bar.
        vectors: ``(k, j, d)`` vectors v (j per direction).
        cos_phi, sin_phi: ``(k,)`` cosine and sine of the cone half-angles phi in [0, pi].

    With cos(theta) = n_bar.v / ||v||: sup n.v = ||v|| cos(max(theta - phi, 0)) and
    inf n.v = ||v|| cos(min(theta + phi, pi)). Returns ``(low, high)``, each ``(k, j)``: the
    inf and the sup minus n_bar.v (low <= 0 <= high).
    """
    squared = np.einsum("kjd,kjd->kj", vectors, vectors)
    norms = np.sqrt(squared)
    nominal = np.einsum("kd,kjd->kj", direction, vectors)  # ||v|| cos(theta)
    across = np.sqrt(np.maximum(squared - nominal * nominal, 0.0))  # ||v|| sin(theta)
    c, s = cos_phi[:, None], sin_phi[:, None]
    turned = nominal * (c - 1.0)  # ||v|| cos(theta -+ phi) - n_bar.v = turned +- spread
    spread = across * s
    limit = norms * c
    high = np.where(nominal < limit, turned + spread, norms - nominal)  # theta > phi
    low = np.where(nominal > -limit, turned - spread, -norms - nominal)  # theta + phi < pi
    return np.minimum(low, 0.0), np.maximum(high, 0.0)


def sphere_bounds(
    sign: float,
    e: np.ndarray,
    de: np.ndarray | None,
    w: np.ndarray,
    input_map: np.ndarray,
    radius: np.ndarray,
) -> UncertaintyBounds:
    """Bounds for spheres h = sign (r - ||e||) whose centres lie within ``radius`` of nominal.

    Args:
        sign: +1 for ``keep="out"``, -1 for ``keep="in"``.
        e: ``(k, d)`` p - c_bar. de: ``(k, d)`` p' - c_bar' for order-2 kinematics, None for
            order 1.
        w: ``(k, d)`` the vector whose projection on n enters b with the sign ``-sign``:
            c_drift - c'' (order 2) or c_drift - c' (order 1).
        input_map: A, ``(d, m)``.
        radius: ``(k,)`` rho.
    """
    k = e.shape[0]
    d_bar = np.maximum(np.sqrt(np.einsum("kd,kd->k", e, e)), _D_MIN)
    n_bar = e / d_bar[:, None]
    # phi^max = asin(rho / ||e_bar||) (4.40); any direction once the centre may reach p.
    inside = radius < d_bar
    sin_phi = np.where(inside, radius / d_bar, 0.0)
    cos_phi = np.where(inside, np.sqrt(1.0 - sin_phi * sin_phi), -1.0)
    # Every vector n is projected on: the input map's columns, w, and e'.
    columns = [input_map.T[None].repeat(k, axis=0), w[:, None, :]]
    if de is not None:
        columns.append(de[:, None, :])
    low, high = cone_range(n_bar, np.concatenate(columns, axis=1), cos_phi, sin_phi)
    m = input_map.shape[1]
    a_abs = np.maximum(-low[:, :m], high[:, :m])
    # Delta_h: ||e|| moves by at most rho (and stays >= 0).
    # keep out, h = r - ||e||: Delta_h in [-rho, min(rho, ||e_bar||)]; keep in: negated.
    dh_up = radius if sign < 0 else np.minimum(radius, d_bar)
    dh_down = np.minimum(radius, d_bar) if sign < 0 else radius
    h_min, h_max = -dh_down, dh_up
    # First part of b: -sign n.w.
    if sign > 0:
        b_min, b_max = -high[:, m], -low[:, m]
    else:
        b_min, b_max = low[:, m], high[:, m]
    if de is None:
        return UncertaintyBounds(
            h_min[:, None], h_max[:, None], a_abs, np.minimum(b_min, 0), np.maximum(b_max, 0)
        )
    # h' = -sign n.e'.
    if sign > 0:
        dh_min, dh_max = -high[:, m + 1], -low[:, m + 1]
    else:
        dh_min, dh_max = low[:, m + 1], high[:, m + 1]
    # Second part of b: -sign ||e'_perp||^2 / ||e|| with ||e'_perp||^2 = ||e'||^2 - (n.e')^2,
    # (n.e') within its cone range and ||e|| within [||e_bar|| - rho, ||e_bar|| + rho].
    speed2 = np.einsum("kd,kd->k", de, de)
    radial = np.einsum("kd,kd->k", n_bar, de)
    lo_r, hi_r = radial + low[:, m + 1], radial + high[:, m + 1]
    largest_radial2 = np.maximum(lo_r * lo_r, hi_r * hi_r)
    smallest_radial2 = np.where((lo_r <= 0) & (hi_r >= 0), 0.0, np.minimum(lo_r**2, hi_r**2))
    nominal = np.maximum(speed2 - radial * radial, 0.0) / d_bar
    largest = np.maximum(speed2 - smallest_radial2, 0.0) / np.maximum(d_bar - radius, _D_MIN)
    smallest = np.maximum(speed2 - largest_radial2, 0.0) / (d_bar + radius)
    if sign > 0:  # the term is -||e'_perp||^2/||e|| in [-largest, -smallest]
        b_min, b_max = b_min - largest + nominal, b_max - smallest + nominal
    else:  # +||e'_perp||^2/||e|| in [smallest, largest]
        b_min, b_max = b_min + smallest - nominal, b_max + largest - nominal
    return UncertaintyBounds(
        np.column_stack((h_min, dh_min)),
        np.column_stack((h_max, dh_max)),
        a_abs,
        np.minimum(b_min, 0.0),
        np.maximum(b_max, 0.0),
    )


def half_space_bounds(
    normals: np.ndarray, radius: np.ndarray, order: int, m: int
) -> UncertaintyBounds:
    """Bounds for h = N (p - Delta) - o with ||Delta|| <= rho: |Delta_h_i| <= rho ||N_i||.

    A translation leaves h', a and b unchanged.
    """
    spread = radius * np.linalg.norm(normals, axis=1)
    count = normals.shape[0]
    width = 1 if order == 1 else 2
    lo = np.zeros((count, width))
    hi = np.zeros((count, width))
    lo[:, 0], hi[:, 0] = -spread, spread
    zero = np.zeros(count)
    return UncertaintyBounds(lo, hi, np.zeros((count, m)), zero, zero.copy())
