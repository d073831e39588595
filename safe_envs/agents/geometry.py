"""The constrained points of each env and the constraint geometry around them, in a plane.

:func:`trajectory_point` gives, per env, the points whose constraints the filter keeps,
projected to the plane a figure shows (rows of a ``(points, 2)`` array);
:func:`draw_constraints` draws that plane's admissible region. Envs: SafeReach-v0 (top view
of the virtual mass p_des and the hand centre, workspace box), SafeReachTorque-v0 (flange,
its box), SafeCartPole-v0 (the phase plane of cart position and pole speed: both
constraints are a rectangle there), SafePointMass-v0 (robot and obstacle centres, walls),
swarm_v0 (every agent, walls and obstacle rectangles), dual_arm_v0 (both p_des, top view).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes

#: axis labels per env class
LABELS = {
    "SafeReachEnv": ("x [m]", "y [m]"),
    "SafeReachTorqueEnv": ("x [m]", "y [m]"),
    "SafeCartPoleEnv": ("cart position s [m]", "pole speed [rad/s]"),
    "SafePointMassEnv": ("x [m]", "y [m]"),
    "SwarmParallelEnv": ("x [m]", "y [m]"),
    "DualArmParallelEnv": ("x [m]", "y [m]"),
}


def trajectory_point(base: Any) -> np.ndarray:
    """``(points, 2)``: the first row is the robot (or the agents, one row each), further
    rows moving constraint centres (hand, obstacles). Empty for an unknown env."""
    kind = type(base).__name__
    if kind == "SafeReachEnv":
        rows = [base.desired_position[:2]]
        if base.hand_enabled:
            rows.append(base.hand_constraint.centers[0, :2])
        return np.array(rows, dtype=float)
    if kind == "SafeReachTorqueEnv":
        return np.array([base.ee_position[:2]], dtype=float)
    if kind == "SafeCartPoleEnv":
        return np.array([[base.q[0], base.dq[1]]], dtype=float)
    if kind == "SafePointMassEnv":
        rows = [base.position]
        if base.n_obstacles:
            rows.extend(base.obstacle_constraint.centers[:, :2])
        return np.array(rows, dtype=float)
    if kind == "SwarmParallelEnv":
        return np.array(base.position, dtype=float)
    if kind == "DualArmParallelEnv":
        return np.array(base.desired_position[:, :2], dtype=float)
    return np.zeros((0, 2))


def goal_points(base: Any) -> np.ndarray:
    """``(goals, 2)``: the task's goal(s) in the same plane (none for unknown envs and tasks
    without goals)."""
    kind = type(base).__name__
    if kind in ("SafeReachEnv", "SafeReachTorqueEnv"):
        return np.array([base.goal[:2]], dtype=float)
    if kind == "SafeCartPoleEnv":
        return np.array([[base.target, 0.0]])
    if kind == "SafePointMassEnv":
        return np.array([base.goal], dtype=float)
    if kind == "SwarmParallelEnv" and not base.layout.pushes.any():
        return np.array(base.goals, dtype=float)
    return np.zeros((0, 2))


def robot_rows(base: Any) -> int:
    """How many leading rows of :func:`trajectory_point` are robots (the rest: obstacles)."""
    kind = type(base).__name__
    if kind in ("SwarmParallelEnv", "DualArmParallelEnv"):
        return len(base.possible_agents)
    return 1


#: a point of the drawn plane
_Pair = tuple[float, float] | np.ndarray


def draw_constraints(ax: Axes, base: Any) -> None:
    """Draw the admissible region of :func:`trajectory_point`'s plane on ``ax``."""
    from matplotlib.patches import Rectangle

    kind = type(base).__name__
    style = {"fill": False, "edgecolor": "0.3", "linewidth": 1.2, "linestyle": "--"}

    def box(lower: _Pair, upper: _Pair, **kw: Any) -> None:
        width, height = upper[0] - lower[0], upper[1] - lower[1]
        # matplotlib's stub asks for a tuple; any pair of numbers is a corner
        ax.add_patch(Rectangle(lower, width, height, **{**style, **kw}))  # type: ignore[arg-type]

    if kind == "SafeReachEnv":
        box(base.workspace.lower[:2], base.workspace.upper[:2])
    elif kind == "SafeReachTorqueEnv":
        box(base.workspace_lower[:2], base.workspace_upper[:2])
    elif kind == "SafeCartPoleEnv":
        v = base.max_pole_velocity
        box((-base.track_limit, -v), (base.track_limit, v))
    elif kind == "SafePointMassEnv" and base.walls:
        r = base.robot_radius
        low, high = base.arena[0] + r, base.arena[1] - r
        box((low, low), (high, high))
    elif kind == "SwarmParallelEnv":
        box(base._wall_lower, base._wall_upper)
        for lower, upper in base.obstacles:
            box(lower, upper, fill=True, facecolor="0.85", linestyle="-")
    ax.set_xlabel(LABELS.get(kind, ("", ""))[0])
    ax.set_ylabel(LABELS.get(kind, ("", ""))[1])
