"""Exact projections onto polygons in the plane, for many agents at once (m = 2).

The distributed shared filter (sec. 5.1.2) solves one small projection (5.3) per agent; in a
swarm of disc robots each has a two-dimensional input and a handful of conditions. The
minimizer of ||u - u_nominal|| over a non-empty polygon {u : G u <= h} is u_nominal itself,
the foot of the perpendicular on one edge line, or a vertex where two lines meet, so the
exact solution is the nearest feasible one among those 1 + k + k (k - 1) / 2 candidates. All
agents' candidates are checked in one vectorized pass; an agent with no feasible candidate
has an empty polygon (it is trapped, Def. 5.6) and goes to the general projection.
"""

from __future__ import annotations

import numpy as np

#: lines whose normals span less than this (|det| of the unit normals) do not meet
_PARALLEL = 1e-12


def project_polygons(
    u_nominal: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    valid: np.ndarray,
    tolerance: float = 1e-9,
    bound: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points of the polygons G_a u <= h_a to u_nominal_a, for every agent a.

    Args:
        u_nominal: ``(A, 2)``.
        G: ``(A, k, 2)`` condition rows (padded).
        h: ``(A, k)`` right-hand sides.
        valid: ``(A, k)`` which rows are real (padding rows are ignored).
        tolerance: relative slack of the feasibility check, as in :class:`~.projection.Projector`.
        bound: the input bound |u_k| <= bound (its four lines among the rows), or None.
            Candidates are clipped onto it before they are checked: a vertex of a condition
            and a bound line lands a rounding error off the line (1.9e-9 beyond a bound of
            19.6, --hypothesis-seed=5550123), and the bounds hold exactly, as the
            :class:`~.projection.Projector` snaps its points onto them.

    Returns ``(u, found)``: the projections ``(A, 2)`` and whether a feasible candidate
    exists (where it does not, ``u`` is u_nominal and the polygon is empty up to tolerance).
    """
    A, k, _ = G.shape
    norms = np.sqrt(np.einsum("akm,akm->ak", G, G))
    usable = valid & (norms > 0)
    scale = np.where(usable, 1.0 / np.where(norms > 0, norms, 1.0), 0.0)
    N, c = G * scale[..., None], h * scale  # unit normals, distances
    candidates = [u_nominal[:, None, :]]
    # Feet of the perpendiculars on each line.
    excess = np.einsum("akm,am->ak", N, u_nominal) - c
    candidates.append(u_nominal[:, None, :] - N * excess[..., None])
    # Vertices: the intersection of every pair of lines.
    i, j = np.triu_indices(k, 1)
    if i.size:
        a1, a2 = N[:, i], N[:, j]
        det = a1[..., 0] * a2[..., 1] - a1[..., 1] * a2[..., 0]
        meet = np.abs(det) > _PARALLEL
        inv = np.where(meet, 1.0 / np.where(meet, det, 1.0), 0.0)
        c1, c2 = c[:, i], c[:, j]
        x = (c1 * a2[..., 1] - c2 * a1[..., 1]) * inv
        y = (a1[..., 0] * c2 - a2[..., 0] * c1) * inv
        vertex = np.stack((x, y), axis=-1)
        vertex = np.where(meet[..., None], vertex, np.inf)  # never chosen
        candidates.append(vertex)
    points = np.concatenate(candidates, axis=1)  # (A, C, 2)
    if bound is not None:
        points = np.where(np.isfinite(points), np.clip(points, -bound, bound), points)
    finite = np.isfinite(points).all(axis=2)
    safe_points = np.where(finite[..., None], points, 0.0)
    residual = np.einsum("akm,acm->ack", G, safe_points) - h[:, None, :]
    slack = tolerance * (
        1.0 + np.abs(h)[:, None, :] + np.einsum("akm,acm->ack", np.abs(G), np.abs(safe_points))
    )
    ok = ((residual <= slack) | ~valid[:, None, :]).all(axis=2) & finite
    # Rows with a zero normal: feasible only where 0 <= h.
    zero = valid & ~usable & (h < -tolerance)
    ok &= ~zero.any(axis=1, keepdims=True)
    distance = np.einsum(
        "acm,acm->ac", safe_points - u_nominal[:, None], safe_points - u_nominal[:, None]
    )
    distance = np.where(ok, distance, np.inf)
    best = np.argmin(distance, axis=1)
    found = np.isfinite(distance[np.arange(A), best])
    u = np.where(found[:, None], safe_points[np.arange(A), best], u_nominal)
    return u, found
