"""SafePointMass-v0: a disc robot among moving spherical obstacles (thesis sec. 4.5 setup)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from ..control import Box, ConstraintSet, Kinematics, Spheres
from ..control._validation import as_vector, boolean, integer
from .base import SafeEnv, check_uncertainty, require_positive
from .simulation import GOAL_RGBA, OBSTACLE_RGBA, ROBOT_RGBA, WORKSPACE_RGBA, Simulation
from .trajectories import WaypointPath


class SafePointMassEnv(SafeEnv):
    """A disc of radius r_x = 1 m with double-integrator dynamics p'' = u in the plane.

    The robot starts at [0, 0] m and must reach the goal [10, 10] m (Table 4.1) among
    ``obstacles`` discs whose centres follow endless C1 splines (the cubic of sec. 4.5.3)
    through random waypoints; with ``walls=True`` the plane is closed by four walls.

    Constraints (all relative degree 2 in the acceleration u):

    * ``obstacles``: h_i = (r_x + r_i) - ||p - c_i|| (4.29), one per obstacle, with the
      centre's velocity and acceleration known exactly;
    * ``walls`` (optional): the robot's centre stays in the arena shrunk by r_x.

    The double integrator is integrated exactly over each control period (zero-order hold);
    PyBullet holds the scene (robot, obstacles, walls, goal) and renders it. Sampled-time
    invariance control keeps the walls at h <= 0 up to round-off (linear constraints: the
    prediction (3.6)-(3.9) is exact). For the obstacles h'' changes within a control period
    (the centre's jerk, the curvature of ||p - c_i||), an O(T^3) prediction error:
    ``violation_tolerance`` allows 1 mm there (measured over 4 x 10^4 filtered steps with
    random and obstacle-seeking policies, 12 x 10^4 steps: at most 1.9e-4 m at T = 0.02 s).

    Obstacles move in lanes (``layout="lanes"``, see :meth:`_obstacle_regions`): strips in x
    far enough apart, and from the walls, that the robot always fits between, so no two
    constraints can pin it and the filter stays feasible. ``layout="free"`` lets every obstacle
    roam the whole arena; then two obstacles (or one and a wall) can pinch the robot, the
    filter reports ``info["safety"]["feasible"] = False`` and its fallback, and the constraints
    may be violated (measured with 4 obstacles at 2 m/s and walls: 34 infeasible steps in 10^4,
    obstacles entered by 0.82 m).

    Action: the acceleration u = ``max_acceleration`` * action [m/s^2].
    Observation (float32): p, p', goal - p, then c_i - p and c_i' per obstacle (the nominal
    centres when ``obstacle_uncertainty`` is set).
    Reward: progress toward the goal, d_{k-1} - d_k [m], plus 10 on arrival, minus
    0.01 ||action||^2. The episode ends (``terminated``) when ||p - goal|| < ``goal_tolerance``,
    and ``info["is_success"]`` is that condition (``info["distance_to_goal"]``: ||p - goal||
    after the step).

    Args:
        render_mode: ``"rgb_array"`` or ``"human"``.
        obstacles: number of moving obstacles.
        obstacle_radius: r_i [m]. obstacle_speed: mean speed of the obstacles [m/s].
        walls: close the arena with four walls (default; without them the filter's avoidance
            can shove an idle robot out of the arena, without bound).
        arena: (lower, upper) corner coordinate of the square arena [m].
        max_acceleration: acceleration per unit action [m/s^2].
        control_period: T_A [s].
        layout: ``"lanes"`` (pinch-free, the default) or ``"free"`` (see above).
        obstacle_uncertainty: None (default: the filter knows the obstacles exactly) or an
            uncertainty model from :mod:`safe_envs.control` in 2-D, e.g.
            ``RadialUncertainty(0.5, alpha=5)`` (4.30)-(4.33) or ``GaussianUncertainty``.
            Each reset draws a constant error Delta_i per obstacle from it: the true centre
            (what collides, is drawn and counts in :meth:`constraint_values`) is the
            filter's nominal centre c_bar_i(t) + Delta_i (4.30); observations and
            :meth:`safety_rows` carry c_bar_i, and :attr:`uncertainty` gives the model to
            ``SafetyFilter(..., satisfaction=...)``. Lanes leave 0.5 m between the robot and
            the obstacles' nominal surfaces: robust margins up to 0.25 m keep them pinch-free.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    violation_tolerance: ClassVar[dict[str, float]] = {"obstacles": 1e-3, "walls": 1e-9}

    def __init__(
        self,
        render_mode: str | None = None,
        obstacles: int = 2,
        obstacle_radius: float = 1.0,
        obstacle_speed: float = 1.0,
        walls: bool = True,
        arena: tuple[float, float] = (-2.0, 12.0),
        robot_radius: float = 1.0,
        start: tuple[float, float] = (0.0, 0.0),
        goal: tuple[float, float] = (10.0, 10.0),
        goal_tolerance: float = 0.5,
        max_acceleration: float = 2.0,
        control_period: float = 0.02,
        layout: str = "lanes",
        obstacle_uncertainty=None,
    ):
        super().__init__(render_mode)
        if layout not in ("lanes", "free"):
            raise ValueError(f"layout must be 'lanes' or 'free', got {layout!r}")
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
        self.n_obstacles = int(obstacles)
        self.obstacle_radius = float(obstacle_radius)
        self.obstacle_speed = float(obstacle_speed)
        self.walls = bool(walls)
        low, high = as_vector(arena, "arena (low, high)", 2)
        if not low < high:
            raise ValueError(f"arena must be (low, high) with low < high, got {arena!r}")
        self.arena = (float(low), float(high))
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

        walls = []
        if self.walls:
            lo, hi = self.arena[0] + self.robot_radius, self.arena[1] - self.robot_radius
            walls.append(Box([lo, lo], [hi, hi], group="walls"))
        if self.n_obstacles:
            # The true obstacles, and the nominal ones the filter is told (the same object
            # when they are known exactly).
            self.obstacle_constraint = obstacle_spheres()
            self.obstacle_estimate = obstacle_spheres() if model else self.obstacle_constraint
            self.constraints = ConstraintSet([self.obstacle_constraint, *walls])
            self.told_constraints = (
                ConstraintSet([self.obstacle_estimate, *walls]) if model else self.constraints
            )
        else:
            self.constraints = self.told_constraints = ConstraintSet(walls)
        self.constraint_groups = tuple(self.constraints.groups)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        obs_dim = 6 + 4 * self.n_obstacles
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)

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
        sim.move(self._goal_body, (*self.goal, 0.0))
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
        clearance = self.robot_radius + self.obstacle_radius + 3.0
        self._paths = []
        for lower, upper in self.obstacle_regions:
            for _attempt in range(1000):  # obstacles start clear of the robot
                start = self.np_random.uniform(lower, upper)
                if np.linalg.norm(start - self.start) > clearance:
                    break
            self._paths.append(
                WaypointPath(
                    self.np_random,
                    start,
                    lower,
                    upper,
                    self.obstacle_speed,
                    max_speed_at_waypoints=0.0,
                )
            )
        model = self._uncertainty.get("obstacles")
        if model is not None:
            self.obstacle_errors = model.sample(self.np_random, self.n_obstacles)
        self._move_obstacles()
        self._distance = float(np.linalg.norm(self.goal - self.position))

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

    def _obstacle_states(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nominal centres, velocities and accelerations of the obstacles at ``t``, (k, 2)."""
        states = [path(t) for path in self._paths]
        return tuple(np.array([s[j] for s in states]) for j in range(3))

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
        self._action_penalty = 0.01 * float(np.dot(u, u)) / float(self.input_scale[0]) ** 2

    # ------------------------------------------------------------------ safety contract
    def constraint_values(self) -> np.ndarray:
        return self.constraints.values((self.position, self.velocity))

    def safety_rows(self, uncertain=None):
        kin = Kinematics.trusted(self.position, self.velocity, self._identity, self._zero)
        return self.told_constraints.linearize(kin, uncertain)

    def safety_rows_ahead(self, u: np.ndarray, dt: float):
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
        parts = [self.position, self.velocity, self.goal - self.position]
        if self.n_obstacles:
            con = self.obstacle_estimate  # what the robot's sensors report
            parts.append((con.centers - self.position).ravel())
            parts.append(con.velocities.ravel())
        return np.concatenate(parts).astype(np.float32)

    def _reward(self, u: np.ndarray) -> float:
        distance = float(np.linalg.norm(self.goal - self.position))
        reward = self._distance - distance - self._action_penalty
        self._distance = distance
        if distance < self.goal_tolerance:
            reward += 10.0
        return reward

    def _task_terminated(self) -> bool:
        return self._distance < self.goal_tolerance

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
        # The current distance: step() builds the info before _reward() updates _distance.
        distance = float(np.linalg.norm(self.goal - self.position))
        return {
            "position": self.position.copy(),
            "distance_to_goal": distance,
            "is_success": bool(distance < self.goal_tolerance),
        }
