"""SafePointMass-v0: a disc robot among moving spherical obstacles (thesis sec. 4.5 setup)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from ..control import Box, ConstraintRows, ConstraintSet, Kinematics, Spheres
from ..control._validation import as_vector, boolean, integer, nonnegative
from ..control.constraints import Constraint
from ..control.satisfaction import Bounded, Scenarios
from ..control.uncertainty import UncertaintyModel
from .base import SafeEnv, check_uncertainty, require_positive
from .simulation import GOAL_RGBA, OBSTACLE_RGBA, ROBOT_RGBA, WORKSPACE_RGBA, Simulation
from .task import ReachAndHold
from .trajectories import SEGMENTS, WaypointPath

#: alternating projections tried by :func:`nearest_admissible`
_PROJECTION_SWEEPS = 20
#: spacing [m] of the boundary points :func:`nearest_admissible` also compares
_BOUNDARY_SPACING = 0.005


def outside_rounded_box(
    point: np.ndarray, lower: np.ndarray, upper: np.ndarray, radius: float
) -> np.ndarray:
    """The point nearest to ``point`` (2-D) that lies at least ``radius`` from the box
    [``lower``, ``upper``] (``point`` itself when it already does).

    Within ``radius`` outside the box: along the direction from the box's nearest point;
    inside the box: out across the nearest face.
    """
    nearest = np.clip(point, lower, upper)
    offset = point - nearest
    distance = float(np.linalg.norm(offset))
    if distance >= radius:
        return point
    if distance > 0.0:
        return nearest + (radius / distance) * offset
    gaps = np.concatenate((point - lower, upper - point))  # to each face: lower x, y, upper x, y
    face = int(np.argmin(gaps))
    out = point.copy()
    axis = face % 2
    out[axis] = lower[axis] - radius if face < 2 else upper[axis] + radius
    return out


#: a point of the plane
_Point = np.ndarray | tuple[float, float]


def _segment(start: _Point, end: _Point, spacing: float) -> np.ndarray:
    count = max(2, int(np.ceil(np.linalg.norm(np.subtract(end, start)) / spacing)) + 1)
    return np.linspace(start, end, count)


def _rounded_box_boundary(
    lower: np.ndarray, upper: np.ndarray, radius: float, spacing: float
) -> np.ndarray:
    """Points along the boundary of the box grown by ``radius`` (4 sides, 4 quarter arcs)."""
    (x0, y0), (x1, y1) = lower, upper
    sides = [
        _segment((x0, y0 - radius), (x1, y0 - radius), spacing),
        _segment((x1 + radius, y0), (x1 + radius, y1), spacing),
        _segment((x1, y1 + radius), (x0, y1 + radius), spacing),
        _segment((x0 - radius, y1), (x0 - radius, y0), spacing),
    ]
    count = max(2, int(np.ceil(0.5 * np.pi * radius / spacing)) + 1)
    for (cx, cy), start in (((x1, y0), -0.5), ((x1, y1), 0.0), ((x0, y1), 0.5), ((x0, y0), 1.0)):
        angle = np.pi * np.linspace(start, start + 0.5, count)
        sides.append(np.column_stack((cx + radius * np.cos(angle), cy + radius * np.sin(angle))))
    return np.concatenate(sides)


def _admissible(
    points: np.ndarray,
    keep_out: Sequence[tuple[np.ndarray, np.ndarray]],
    radius: float,
    box: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """Which rows of ``points`` (n, 2) lie inside ``box`` and ``radius`` from every keep-out box
    (up to round-off, 1e-12 relative)."""
    ok = np.ones(len(points), dtype=bool)
    if box is not None:
        slack = 1e-12 * max(1.0, float(np.abs(np.concatenate(box)).max()))
        ok &= ((points >= box[0] - slack) & (points <= box[1] + slack)).all(axis=1)
    for lower, upper in keep_out:
        distance = np.linalg.norm(points - np.clip(points, lower, upper), axis=1)
        ok &= distance >= radius * (1.0 - 1e-12)
    return ok


def nearest_admissible(
    goal: np.ndarray,
    keep_out: list[tuple[np.ndarray, np.ndarray]],
    radius: float,
    box: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """The point nearest to ``goal`` (2-D) inside ``box`` (None: the plane) and at least
    ``radius`` from every box of ``keep_out``.

    Candidates: ``goal`` clipped into ``box`` and pushed out of each keep-out region in
    turn (:func:`outside_rounded_box`), repeated until admissible; and points every 5 mm
    along the boundary of each grown region and of ``box`` (the nearest point lies on one of
    them when ``goal`` is not admissible). The nearest admissible candidate is returned:
    exact when the grown regions are disjoint and apart from ``box``'s faces (SafePointMass's
    lanes: the projection is the nearest point), otherwise within the 5 mm spacing.
    ValueError if no candidate is admissible.
    """
    goal = np.asarray(goal, dtype=float)
    point = goal.copy()
    candidates = []
    for _ in range(_PROJECTION_SWEEPS):
        if box is not None:
            point = np.clip(point, box[0], box[1])
        for lower, upper in keep_out:
            point = outside_rounded_box(point, lower, upper, radius)
        if _admissible(point[None, :], keep_out, radius, box)[0]:
            if np.array_equal(point, goal):
                return point
            candidates.append(point[None, :])
            break
    for lower, upper in keep_out:
        candidates.append(_rounded_box_boundary(lower, upper, radius, _BOUNDARY_SPACING))
    if box is not None:
        (x0, y0), (x1, y1) = box
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        for start, end in itertools.pairwise(corners):
            candidates.append(_segment(start, end, _BOUNDARY_SPACING))
    points = np.concatenate(candidates)
    points = points[_admissible(points, keep_out, radius, box)]
    if not len(points):
        raise ValueError(
            f"no admissible target for the goal {goal}: the obstacles' regions and the walls "
            "leave no point that no obstacle can ever cover; use fewer or smaller obstacles, "
            "smaller obstacle errors or a larger arena"
        )
    return points[int(np.argmin(np.linalg.norm(points - goal, axis=1)))].copy()


class SafePointMassEnv(SafeEnv):
    """A disc of radius r_x = 1 m with double-integrator dynamics p'' = u in the plane.

    The robot starts at [0, 0] m and must reach the goal [10, 10] m (Table 4.1) among
    ``obstacles`` discs whose centres follow endless C2 splines through random waypoints,
    from rest to rest on minimum-jerk quintics (``obstacle_motion``; the C1 cubics of sec.
    4.5.3 on request); with ``walls=True`` the plane is closed by four walls. The
    double integrator is integrated exactly over each control period (zero-order hold);
    PyBullet holds the scene (robot, obstacles, walls, goal) and renders it. Action: the
    acceleration u = ``max_acceleration`` * action [m/s^2].

    Constraints (all relative degree 2 in the acceleration u):

    * ``obstacles``: h_i = (r_x + r_i) - ||p - c_i|| (4.29), one per obstacle, with the
      centre's velocity and acceleration known exactly;
    * ``walls`` (optional): the robot's centre stays in the arena shrunk by r_x.

    Sampled-time invariance control keeps the walls at h <= 0 up to round-off (linear: the
    prediction (3.6)-(3.9) is exact). For the obstacles h'' changes within a control period
    (the centre's jerk, the curvature of ||p - c_i||), an O(T^3) prediction error that
    ``violation_tolerance`` allows up to 1 mm (measured: docs/envs.md, "Why some tolerances
    are not round-off"). Obstacles move in lanes (``layout="lanes"``,
    :meth:`_obstacle_regions`), strips in x far enough apart, and from the walls, that the
    robot always fits between: no two constraints can pin it, and the filter stays feasible.
    ``layout="free"`` lets every obstacle roam the arena, where two of them (or one and a
    wall) can pinch the robot: the filter then reports ``info["safety"]["feasible"] = False``
    and its fallback, and the constraints may be violated (docs/envs.md, "Known limits").

    Task: reach and hold the *admissible goal* g* (:func:`nearest_admissible`), ``goal``
    moved to the nearest point inside the walls and at least r_x + r_i from every point the
    centre of obstacle i can ever occupy (its lane box, shifted by Delta_i with
    ``obstacle_uncertainty``): no obstacle can ever cover g*, so a controller that keeps the
    constraints can always reach and hold it (the default goal is admissible as it is). A
    robust or probabilistic filter keeps its margin from the *nominal* centres on top, so g*
    may lie inside what it admits by up to twice the margin; for margins below 0.25 m an
    admitted point stays within ``goal_tolerance`` of g* (derived). The episode terminates
    with ``info["is_success"] = True`` (the only step on which it is True) once ||p - g*||
    <= ``goal_tolerance`` for ``hold_steps`` consecutive steps
    (:class:`~safe_envs.envs.task.ReachAndHold`); truncated at the registered 1000 steps.

    Observation (float32), in this order:

    ======  ========================================================================
    0:2     p, the robot's position [m]
    2:4     p', its velocity [m/s]
    4:6     g* - p, the admissible goal relative to the robot [m]
    6:8     :attr:`last_correction`, applied minus the policy's action (0 without a filter)
    8       :meth:`time_left`, the fraction of the registered 1000 steps still to run
    9       hold progress: steps in a row within ``goal_tolerance``, / ``hold_steps``
    10:     c_i - p per obstacle (2 k numbers), then c_i' per obstacle (2 k) [m, m/s]: the
            nominal centres when ``obstacle_uncertainty`` is set
    ======  ========================================================================

    Reward per step: :meth:`goal_reward` = -||p - g*|| / ``distance_scale`` (the arena's
    side, 14 m: about -1 per step at the start, 0 at g*) + ``success_bonus`` on the step the
    task is met - ``action_cost`` ||a_pi||^2 of a_pi = :attr:`policy_action`, the policy's own
    action (a filter's correction is never charged): every step costs until the task is met.
    ``info``: ``position``, ``distance_to_goal`` (||p - g*|| after the step),
    ``admissible_goal`` (g*), ``is_success``. Goal interface (HER): :meth:`achieved_goal` = p,
    :meth:`desired_goal` = g*, :meth:`goal_reward` (vectorized over leading batch
    dimensions), :attr:`goal_tolerance` (the reward is not ``compute_reward``: docs/envs.md).

    Args:
        render_mode: ``"rgb_array"`` or ``"human"``.
        obstacles: number of moving obstacles.
        obstacle_radius: r_i [m]. obstacle_speed: mean speed of the obstacles [m/s].
        obstacle_motion: ``"minimum_jerk"`` (the default): each obstacle moves from rest to
            rest between its waypoints on minimum-jerk quintics, so its acceleration is
            continuous (zero at every waypoint) and its jerk bounded, as the sampled-time
            conditions assume (Lemma 3.7's bounded rates of a and b); ``"cubic"``: the
            cubics of sec. 4.5.3, whose acceleration jumps at every waypoint (from -6 D /
            t_T^2 at a segment's end to +6 D' / t_T'^2 at the next one's start) -- a jump
            the rows of the step before cannot see: PPO behind CBF, riding an obstacle's
            surface, was hit by one in 1.2M training steps (docs/envs.md).
        walls: close the arena with four walls (default; without them the filter's avoidance
            can shove an idle robot out of the arena, without bound).
        arena: (lower, upper) corner coordinate of the square arena [m].
        robot_radius: r_x [m].
        start: the robot's start position [m].
        max_acceleration: acceleration per unit action [m/s^2].
        control_period: T_A [s].
        goal: the goal [m] (the task's target is its admissible point g*, see above).
        goal_tolerance: largest ||p - g*|| [m] of a step that counts toward the hold.
        hold_steps: consecutive steps within ``goal_tolerance`` that meet the task (50:
            1 s at T_A = 0.02 s).
        success_bonus: reward on the step the task is met.
        action_cost: weight of ||a_pi||^2 in the reward (per action unit squared).
        layout: ``"lanes"`` (pinch-free, the default) or ``"free"`` (see above).
        obstacle_uncertainty: None (exact obstacles) or a 2-D model of :mod:`safe_envs.control`,
            e.g. ``RadialUncertainty(0.5, alpha=5)`` (4.30)-(4.33): an error Delta_i per
            obstacle and episode, the true centre c_bar_i(t) + Delta_i (4.30), the filter and
            the observation told c_bar_i (docs/uncertainty.md); lanes stay pinch-free for
            robust margins up to 0.25 m.
    """

    # an instance variable of gymnasium.Env (so no ClassVar here)
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}  # noqa: RUF012
    # an instance variable of SafeEnv (an env may set its own)
    violation_tolerance: dict[str, float] = {"obstacles": 1e-3, "walls": 1e-9}  # noqa: RUF012

    def __init__(
        self,
        render_mode: str | None = None,
        obstacles: int = 2,
        obstacle_radius: float = 1.0,
        obstacle_speed: float = 1.0,
        obstacle_motion: str = "minimum_jerk",
        walls: bool = True,
        arena: tuple[float, float] = (-2.0, 12.0),
        robot_radius: float = 1.0,
        start: tuple[float, float] = (0.0, 0.0),
        goal: tuple[float, float] = (10.0, 10.0),
        goal_tolerance: float = 0.5,
        max_acceleration: float = 2.0,
        control_period: float = 0.02,
        layout: str = "lanes",
        obstacle_uncertainty: UncertaintyModel | None = None,
        hold_steps: int = 50,
        success_bonus: float = 1.0,
        action_cost: float = 0.01,
    ) -> None:
        super().__init__(render_mode)
        if layout not in ("lanes", "free"):
            raise ValueError(f"layout must be 'lanes' or 'free', got {layout!r}")
        if obstacle_motion not in SEGMENTS:
            raise ValueError(
                f"obstacle_motion must be one of {', '.join(SEGMENTS)}, got {obstacle_motion!r}"
            )
        self.obstacle_motion = obstacle_motion
        obstacles = integer(obstacles, "obstacles", minimum=0)
        walls = boolean(walls, "walls")
        if obstacles == 0 and not walls:
            raise ValueError("SafePointMass needs at least one obstacle or walls=True")
        require_positive(
            obstacle_radius=obstacle_radius,
            obstacle_speed=obstacle_speed,
            robot_radius=robot_radius,
            max_acceleration=max_acceleration,
            control_period=control_period,
            goal_tolerance=goal_tolerance,
        )
        self.success_bonus = nonnegative(success_bonus, "success_bonus")
        self.action_cost = nonnegative(action_cost, "action_cost")
        self.task = ReachAndHold(float(goal_tolerance), integer(hold_steps, "hold_steps", 1))
        self.n_obstacles = int(obstacles)
        self.obstacle_radius = float(obstacle_radius)
        self.obstacle_speed = float(obstacle_speed)
        self.walls = bool(walls)
        low, high = as_vector(arena, "arena (low, high)", 2)
        if not low < high:
            raise ValueError(f"arena must be (low, high) with low < high, got {arena!r}")
        self.arena = (float(low), float(high))
        #: metres per unit of the dense goal reward (:meth:`goal_reward`): the arena's side
        self.distance_scale = float(high - low)
        self.robot_radius = float(robot_radius)
        self.start = as_vector(start, "start", 2).copy()
        self.goal = as_vector(goal, "goal", 2).copy()
        self.goal_tolerance = float(goal_tolerance)
        self.control_period = float(control_period)
        self.input_scale = np.full(2, float(max_acceleration))
        self.layout = layout
        self.obstacle_regions = self._obstacle_regions()
        model = check_uncertainty(obstacle_uncertainty, 2, "obstacle_uncertainty")
        if model is not None and not self.n_obstacles:
            raise ValueError("obstacle_uncertainty needs obstacles > 0")
        self._uncertainty = {} if model is None else {"obstacles": model}
        self.obstacle_errors = np.zeros((self.n_obstacles, 2))

        def obstacle_spheres() -> Spheres:
            return Spheres(
                np.zeros((self.n_obstacles, 2)),
                radii=self.robot_radius + self.obstacle_radius,
                group="obstacles",
            )

        wall_rows: list[Constraint] = []
        if self.walls:
            lo, hi = self.arena[0] + self.robot_radius, self.arena[1] - self.robot_radius
            wall_rows.append(Box([lo, lo], [hi, hi], group="walls"))
        if self.n_obstacles:
            # The true obstacles, and the nominal ones the filter is told (the same object
            # when they are known exactly).
            self.obstacle_constraint = obstacle_spheres()
            self.obstacle_estimate = obstacle_spheres() if model else self.obstacle_constraint
            self.constraints = ConstraintSet([self.obstacle_constraint, *wall_rows])
            self.told_constraints = (
                ConstraintSet([self.obstacle_estimate, *wall_rows]) if model else self.constraints
            )
        else:
            self.constraints = self.told_constraints = ConstraintSet(wall_rows)
        self.constraint_groups = tuple(self.constraints.groups)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        obs_dim = 10 + 4 * self.n_obstacles
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.admissible_goal = self._admissible_goal()

        self._identity = np.eye(2)
        self._zero = np.zeros(2)
        self.sim = Simulation(timestep=self.control_period, gui=render_mode == "human")
        self._build_scene()
        self.time = 0.0
        self.position = self.start.copy()
        self.velocity = np.zeros(2)
        self._paths: list[WaypointPath] = []

    def _build_scene(self) -> None:
        sim = self.sim
        self._robot_body = sim.add_cylinder(self.robot_radius, 0.4, ROBOT_RGBA)
        self._goal_body = sim.add_cylinder(self.goal_tolerance, 0.02, GOAL_RGBA)
        sim.move(self._goal_body, (*self.admissible_goal, 0.0))
        self._obstacle_bodies = [
            sim.add_cylinder(self.obstacle_radius, 0.6, OBSTACLE_RGBA)
            for _ in range(self.n_obstacles)
        ]
        lo, hi = self.arena
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        sim.add_slab((mid, mid, -0.05), (half, half, 0.05), (0.85, 0.85, 0.85, 1.0))
        if self.walls:
            for centre, extent in (
                ((lo - 0.1, mid, 0.3), (0.1, half + 0.2, 0.3)),
                ((hi + 0.1, mid, 0.3), (0.1, half + 0.2, 0.3)),
                ((mid, lo - 0.1, 0.3), (half, 0.1, 0.3)),
                ((mid, hi + 0.1, 0.3), (half, 0.1, 0.3)),
            ):
                sim.add_slab(centre, extent, WORKSPACE_RGBA)

    # ------------------------------------------------------------------ episode
    def _reset_scene(self, options: dict) -> None:
        self.time = 0.0
        self.position = self.start.copy()
        self.velocity = np.zeros(2)
        self._paths = self.obstacle_paths(self.np_random)
        model = self._uncertainty.get("obstacles")
        if model is not None:
            self.obstacle_errors = model.sample(self.np_random, self.n_obstacles)
            self.admissible_goal = self._admissible_goal()  # the true obstacles moved
            self.sim.move(self._goal_body, (*self.admissible_goal, 0.0))
        self._move_obstacles()
        self.task.reset()

    def obstacle_paths(self, rng: np.random.Generator) -> list[WaypointPath]:
        """A new episode's obstacle motions, drawn from ``rng``: per obstacle a start in its
        region, at least 3 m clear of the robot's start (up to 1000 draws), and the endless
        spline from it through waypoints of its region, stopping at each (Table 4.1), of
        ``obstacle_motion``'s segments."""
        clearance = self.robot_radius + self.obstacle_radius + 3.0
        paths = []
        for lower, upper in self.obstacle_regions:
            for _attempt in range(1000):  # obstacles start clear of the robot
                start = rng.uniform(lower, upper)
                if np.linalg.norm(start - self.start) > clearance:
                    break
            paths.append(
                WaypointPath(
                    rng,
                    start,
                    lower,
                    upper,
                    self.obstacle_speed,
                    max_speed_at_waypoints=0.0,
                    motion=self.obstacle_motion,
                )
            )
        return paths

    def _obstacle_regions(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The box each obstacle's waypoints are drawn from.

        Obstacles stop at every waypoint (zero waypoint velocity, as Table 4.1's motions), so
        a centre never leaves its box. ``"lanes"``: one strip in x per obstacle, the strips
        apart by a robot diameter + 0.5 m between obstacle surfaces, and (with walls) the same
        gap to every wall: the robot can never be pinched, so the constraints never conflict.
        ``"free"``: every obstacle anywhere in the arena (pinches possible).
        """
        r_o, r_x, n = self.obstacle_radius, self.robot_radius, self.n_obstacles
        inset = r_o + 2.0 * r_x + 0.5 if self.walls else r_o
        lo, hi = self.arena[0] + inset, self.arena[1] - inset
        if hi <= lo:
            raise ValueError(f"the arena {self.arena} leaves no room for the obstacles")
        if self.layout == "free" or n == 0:
            return [(np.array([lo, lo]), np.array([hi, hi]))] * n
        gap = 2.0 * r_o + 2.0 * r_x + 0.5
        width = (hi - lo - (n - 1) * gap) / n
        if width < 0.5:
            raise ValueError(
                f"{n} obstacles of radius {r_o} m do not fit into pinch-free lanes of the arena "
                f"{self.arena}; use fewer or smaller obstacles, a larger arena, or "
                "layout='free' (the robot may then be pinched and the filter infeasible)"
            )
        return [
            (
                np.array([lo + i * (width + gap), lo]),
                np.array([lo + i * (width + gap) + width, hi]),
            )
            for i in range(n)
        ]

    def _admissible_goal(self) -> np.ndarray:
        """g*: ``goal`` moved to the nearest point inside the walls and at least r_x + r_i
        from every point the true centre of an obstacle can reach (its region shifted by
        its error), so that no obstacle can ever cover it (:func:`nearest_admissible`).

        The lanes' grown regions lie 0.5 m apart and 0.5 m inside the walls' box, so there
        g* is exactly the nearest such point (for errors below 0.25 m; otherwise, and for
        ``layout="free"`` with errors, within 5 mm)."""
        keep_out = [
            (lower + error, upper + error)
            for (lower, upper), error in zip(
                self.obstacle_regions, self.obstacle_errors, strict=True
            )
        ]
        box = None
        if self.walls:
            lo, hi = self.arena[0] + self.robot_radius, self.arena[1] - self.robot_radius
            box = (np.full(2, lo), np.full(2, hi))
        return nearest_admissible(
            self.goal, keep_out, self.robot_radius + self.obstacle_radius, box
        )

    def _obstacle_states(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nominal centres, velocities and accelerations of the obstacles at ``t``, (k, 2)."""
        states = [path(t) for path in self._paths]
        centres, velocities, accelerations = (np.array([s[j] for s in states]) for j in range(3))
        return centres, velocities, accelerations

    def _move_obstacles(self) -> None:
        if self.n_obstacles:
            centres, velocities, accelerations = self._obstacle_states(self.time)
            if self._uncertainty:
                self.obstacle_estimate.set_state(centres, velocities, accelerations)
                centres = centres + self.obstacle_errors
            self.obstacle_constraint.set_state(centres, velocities, accelerations)

    def _simulate(self, u: np.ndarray) -> None:
        T = self.control_period
        self.position = self.position + T * self.velocity + (0.5 * T * T) * u
        self.velocity = self.velocity + T * u
        self.time += T
        self._move_obstacles()
        self.task.update(float(np.linalg.norm(self.admissible_goal - self.position)))

    # ------------------------------------------------------------------ safety contract
    def constraint_values(self) -> np.ndarray:
        return self.constraints.values((self.position, self.velocity))

    def safety_rows(
        self, uncertain: Mapping[str, Bounded | Scenarios] | None = None
    ) -> ConstraintRows:
        kin = Kinematics.trusted(self.position, self.velocity, self._identity, self._zero)
        return self.told_constraints.linearize(kin, uncertain)

    def safety_rows_ahead(self, u: np.ndarray, dt: float) -> ConstraintRows:
        position = self.position + dt * self.velocity + (0.5 * dt * dt) * u
        kin = Kinematics.trusted(position, self.velocity + dt * u, self._identity, self._zero)
        if not self.n_obstacles:
            return self.told_constraints.linearize(kin)
        with self.obstacle_estimate.moved(*self._obstacle_states(self.time + dt)):
            return self.told_constraints.linearize(kin)

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """Table 4.1: gamma = -50 1/s^2; CBF: mu = 10 1/s, zeta_a = zeta_b = 1 (Table 3.3);
        augmented: gamma = -500 1/s^3 on the rows of relative degree 3, k0 = 10 1/s."""
        if method == "cbf":
            return {"mu": 10.0, "zeta_a": 1.0, "zeta_b": 1.0, "gamma": -50.0}
        if method == "augmented":
            return {"gamma": -500.0, "k0": 10.0}
        return {"gamma": -50.0}

    # ------------------------------------------------------------------ Gymnasium hooks
    def _observation(self) -> np.ndarray:
        parts: list[ArrayLike] = [
            self.position,
            self.velocity,
            self.admissible_goal - self.position,
            cast(np.ndarray, self.last_correction),  # (set at reset)
            [self.time_left(), self.task.progress],
        ]
        if self.n_obstacles:
            con = self.obstacle_estimate  # what the robot's sensors report
            parts.append((con.centers - self.position).ravel())
            parts.append(con.velocities.ravel())
        return np.concatenate(parts).astype(np.float32)

    # ------------------------------------------------------------------ goal interface
    def achieved_goal(self) -> np.ndarray:
        """What the task measures: the robot's position p [m], (2,)."""
        return self.position.copy()

    def desired_goal(self) -> np.ndarray:
        """The admissible goal g* [m], (2,), that success is judged against."""
        return self.admissible_goal.copy()

    def goal_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> np.ndarray | float:
        """The dense goal part of the reward, -||achieved - desired|| / ``distance_scale``.

        Vectorized over leading batch dimensions (the last one holds the 2 coordinates),
        as gymnasium-robotics' ``GoalEnv`` and SB3's HER call it; ``info`` is not used.
        The step's reward adds ``success_bonus`` and subtracts the action cost.
        """
        achieved = np.asarray(achieved_goal, dtype=float)
        desired = np.asarray(desired_goal, dtype=float)
        return -np.linalg.norm(achieved - desired, axis=-1) / self.distance_scale

    def _reward(self, u: np.ndarray) -> float:
        # u (the applied, filtered input) is not charged: the penalty is on the policy's own
        # action, so a policy never pays for the filter's corrections.
        reward = float(self.goal_reward(self.position, self.admissible_goal))
        if self.task.succeeded:
            reward += self.success_bonus
        action = cast(np.ndarray, self.policy_action)  # (set at reset)
        return reward - self.action_cost * float(np.dot(action, action))

    def _task_terminated(self) -> bool:
        return self.task.succeeded

    def _state_is_finite(self) -> bool:
        return bool(np.isfinite(self.position).all() and np.isfinite(self.velocity).all())

    def _sync_scene(self) -> None:
        if self._diverged:  # no drawable state: the scene keeps the last one
            return
        sim = self.sim
        sim.move(self._robot_body, (*self.position, 0.2))
        if self.n_obstacles:
            for body, centre in zip(
                self._obstacle_bodies, self.obstacle_constraint.centers, strict=True
            ):
                sim.move(body, (*centre, 0.3))

    def _render_frame(self) -> np.ndarray:
        self._sync_scene()
        mid = 0.5 * (self.arena[0] + self.arena[1])
        return self.sim.render(
            target=(mid, mid, 0.0),
            distance=1.3 * (self.arena[1] - self.arena[0]),
            yaw=0.0,
            pitch=-89.0,
        )

    def _extra_info(self) -> dict[str, Any]:
        return {
            "position": self.position.copy(),
            "distance_to_goal": float(np.linalg.norm(self.admissible_goal - self.position)),
            "admissible_goal": self.admissible_goal.copy(),
            "is_success": self.task.succeeded,
        }
