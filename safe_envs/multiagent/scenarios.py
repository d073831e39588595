"""Start and goal layouts of the swarm (thesis sec. 5.3.1, 5.3.2 and common benchmarks).

Each layout gives start positions, goals (for PD-like tasks) or nominal accelerations (the
constant pushes of Table 5.2), the arena half-width and the agent radius. All units SI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCENARIOS = ("swap", "trap", "corners", "circle", "corridor", "random")


@dataclass(frozen=True)
class Layout:
    """A swarm scenario.

    Attributes:
        starts: ``(n, 2)`` initial positions.
        goals: ``(n, 2)`` goal positions.
        pushes: ``(n, 2)`` the constant nominal accelerations of Table 5.2 (zeros elsewhere).
        arena: half-width L of the square arena [-L, L]^2 (walls), or None for no walls.
        radius: r_ag.
        corridor: half-width of a corridor along the x axis (walls at |y| = it), or None.
    """

    starts: np.ndarray
    goals: np.ndarray
    pushes: np.ndarray
    arena: float | None
    radius: float
    corridor: float | None = None


def layout(name: str, n: int | None, rng: np.random.Generator, start_noise: float = 0.0):
    """The layout ``name`` (one of :data:`SCENARIOS`) for ``n`` agents where n is free."""
    if name == "swap":  # sec. 5.3.1, Table 5.1
        starts = np.array([[-1.0, 0.0], [1.0, 0.1]])
        goals = np.array([[1.0, 0.0], [-1.0, 0.1]])
        out = Layout(starts, goals, np.zeros((2, 2)), 2.0, 0.2)
    elif name == "trap":  # Fig. 5.8a, Table 5.2: the inner agent held, the others pushed in
        s3 = np.sqrt(3.0)
        starts = np.array([[0.0, 0.0], [0.0, 1.0], [-s3 / 2, -0.5], [s3 / 2, -0.5]])
        pushes = np.array([[0.0, 0.0], [0.0, -2.0], [s3, 1.0], [-s3, 1.0]])
        out = Layout(starts, starts.copy(), pushes, 2.0, 0.2)
    elif name == "corners":  # Fig. 5.8b, Table 5.2, walls at +-1.5 m
        starts = np.array(
            [[1.3, 1.3], [1.3, 0.9], [0.9, 1.3], [-1.3, -1.3], [-0.9, -0.9], [0.0, 0.0]]
        )
        pushes = np.array(
            [[-1.0, -1.0], [0.0, 2.0], [2.0, 0.0], [2.0, 2.0], [-1.0, -1.0], [3.0, 3.0]]
        )
        out = Layout(starts, starts.copy(), pushes, 1.5, 0.2)
    elif name == "circle":  # antipodal swap on a circle
        n = 8 if n is None else n
        radius = 0.2
        ring = max(1.5, 1.3 * n * radius / np.pi)  # room for the discs on the ring
        angle = 2 * np.pi * np.arange(n) / n
        starts = ring * np.column_stack((np.cos(angle), np.sin(angle)))
        out = Layout(starts, -starts, np.zeros((n, 2)), ring + 1.0, radius)
    elif name == "corridor":  # head-on swap in a strip a little wider than two discs
        starts = np.array([[-2.0, 0.0], [2.0, 0.0]])
        out = Layout(starts, starts[::-1].copy(), np.zeros((2, 2)), 3.0, 0.2, corridor=0.45)
    elif name == "random":
        n = 10 if n is None else n
        radius = 0.2
        half = max(2.0, 0.8 * np.sqrt(n))
        starts = _spread(rng, n, half - radius, 4 * radius)
        goals = _spread(rng, n, half - radius, 4 * radius)
        out = Layout(starts, goals, np.zeros((n, 2)), half, radius)
    else:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {name!r}")
    if n is not None and out.starts.shape[0] != n:
        raise ValueError(f"scenario {name!r} has {out.starts.shape[0]} agents; n={n} given")
    if start_noise > 0:
        starts = out.starts + rng.uniform(-start_noise, start_noise, out.starts.shape)
        out = Layout(starts, out.goals, out.pushes, out.arena, out.radius, out.corridor)
    return out


def _spread(rng: np.random.Generator, n: int, half: float, gap: float) -> np.ndarray:
    """n points in [-half, half]^2 at least ``gap`` apart (rejection sampling)."""
    points: list[np.ndarray] = []
    for _ in range(200 * n):
        p = rng.uniform(-half, half, 2)
        if all(np.linalg.norm(p - q) >= gap for q in points):
            points.append(p)
            if len(points) == n:
                return np.array(points)
    raise ValueError(f"{n} agents do not fit into the random arena; use fewer")
