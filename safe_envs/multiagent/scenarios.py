"""Start and goal layouts of the swarm (thesis sec. 5.3.1, 5.3.2 and common benchmarks).

Each layout gives start positions, goals (for PD-like tasks) or nominal accelerations (the
constant pushes of Table 5.2), the arena half-width and the agent radius. All units SI.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

SCENARIOS = ("swap", "trap", "corners", "circle", "corridor", "random")


@dataclass(frozen=True)
class Layout:
    """A swarm scenario.

    Attributes:
        starts: ``(n, 2)`` initial positions.
        goals: ``(n, 2)`` goal positions.
        pushes: ``(n, 2)`` the constant nominal accelerations of Table 5.2 (zeros elsewhere).
        arena: half-width L of the square arena [-L, L]^2 (walls).
        radius: r_ag.
        obstacles: ``(k, 2, 2)`` axis-aligned rectangles ``[lower, upper]`` the discs keep
            out of (e.g. the walls of a corridor).
        priorities: the scenario's task priorities (Def. 5.1), or None for all equal.
    """

    starts: np.ndarray
    goals: np.ndarray
    pushes: np.ndarray
    arena: float
    radius: float
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    priorities: np.ndarray | None = None


def layout(name: str, n: int | None, rng: np.random.Generator, start_noise: float = 0.0) -> Layout:
    """The layout ``name`` (one of :data:`SCENARIOS`) for ``n`` agents where n is free."""
    if name == "swap":  # sec. 5.3.1, Table 5.1
        starts = np.array([[-1.0, 0.0], [1.0, 0.1]])
        goals = np.array([[1.0, 0.0], [-1.0, 0.1]])
        out = Layout(starts, goals, np.zeros((2, 2)), 2.0, 0.2)
    elif name == "trap":  # Fig. 5.8a, Table 5.2: the inner agent held, the others pushed in
        s3 = np.sqrt(3.0)
        starts = np.array([[0.0, 0.0], [0.0, 1.0], [-s3 / 2, -0.5], [s3 / 2, -0.5]])
        pushes = np.array([[0.0, 0.0], [0.0, -2.0], [s3, 1.0], [-s3, 1.0]])
        # Fig. 5.3: fixed priorities, the inner agent lowest (each its own community)
        out = Layout(starts, starts.copy(), pushes, 2.0, 0.2, priorities=np.arange(1.0, 5.0))
    elif name == "corners":  # Fig. 5.8b, Table 5.2, walls at +-1.5 m
        starts = np.array(
            [[1.3, 1.3], [1.3, 0.9], [0.9, 1.3], [-1.3, -1.3], [-0.9, -0.9], [0.0, 0.0]]
        )
        pushes = np.array(
            [[-1.0, -1.0], [0.0, 2.0], [2.0, 0.0], [2.0, 2.0], [-1.0, -1.0], [3.0, 3.0]]
        )
        # Fig. 5.10: the agent from the middle is in a higher community than the others
        priorities = np.array([1.0, 2.0, 3.0, 1.0, 2.0, 4.0])
        out = Layout(starts, starts.copy(), pushes, 1.5, 0.2, priorities=priorities)
    elif name == "circle":  # antipodal swap on a circle
        n = 8 if n is None else n
        radius = 0.2
        ring = max(1.5, 1.3 * n * radius / np.pi)  # room for the discs on the ring
        angle = 2 * np.pi * np.arange(n) / n
        starts = ring * np.column_stack((np.cos(angle), np.sin(angle)))
        out = Layout(starts, -starts, np.zeros((n, 2)), ring + 1.0, radius)
    elif name == "corridor":
        # Head-on swap through a corridor 1.5 discs wide between two rooms: the discs cannot
        # pass inside it. Agent 1 is 2 cm off the axis, so a disc pushed back into its room
        # slides aside.
        starts = np.array([[-2.5, 0.0], [2.5, 0.02]])
        goals = np.array([[2.5, 0.0], [-2.5, 0.02]])
        walls = np.array([[[-1.0, 0.3], [1.0, 3.0]], [[-1.0, -3.0], [1.0, -0.3]]])
        out = Layout(starts, goals, np.zeros((2, 2)), 3.0, 0.2, obstacles=walls)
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
        out = replace(out, starts=starts)
    return out


def _spread(rng: np.random.Generator, n: int, half: float, gap: float) -> np.ndarray:
    """n points in [-half, half]^2 at least ``gap`` apart (rejection sampling, in batches)."""
    points = np.zeros((0, 2))
    for _ in range(200):
        candidates = rng.uniform(-half, half, (max(2 * (n - len(points)), 8), 2))
        for p in candidates:  # accept in order, each against the points accepted so far
            if points.shape[0] and (np.sum((points - p) ** 2, axis=1) < gap * gap).any():
                continue
            points = np.vstack((points, p))
            if points.shape[0] == n:
                return points
    raise ValueError(f"{n} agents do not fit into the random arena; use fewer")
