"""SafeReach-v0: the arm experiments of sec. 3.4 with a KUKA iiwa, a box and a human hand."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Literal, cast

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from ..control import Box, ConstraintSet, Kinematics, Spheres
from ..control._validation import boolean, integer
from ..control.constraints import Constraint
from ..control.rows import ConstraintRows
from ..control.satisfaction import Bounded, Scenarios
from ..control.uncertainty import UncertaintyModel
from .base import SafeEnv, StepResult, check_uncertainty, real_array, require_positive
from .human import (
    HandTracker,
    Reading,
    SimulatedHuman,
    TrackedHand,
    TrackerFault,
    check_hand_motion,
    check_tracker_options,
)
from .iiwa import REST_POSE, IiwaArm
from .sampling import DeprecatedAlias, sampling
from .simulation import GOAL_RGBA, HUMAN_RGBA, ROBOT_RGBA, WORKSPACE_RGBA, Simulation
from .task import ReachAndHold
from .trajectories import MinimumJerk

#: Table 3.3's box (0.13 x 0.27 x 0.15 m) doubled, in front of the iiwa (base at the origin)
WORKSPACE_LOWER = np.array([0.32, -0.27, 0.35])
WORKSPACE_UPPER = np.array([0.58, 0.27, 0.65])


class SafeReachEnv(SafeEnv):
    """Reach random goals with the iiwa flange while a person's hand moves around it.

    Control structure of Fig. 3.11: the action is a Cartesian force on a virtual mass
    M_p = 10 kg (3.82) whose position p_des is the desired end-effector position; the arm
    follows p_des through inverse kinematics and PD joint position control in PyBullet. The
    simulated human pushes the flange with f_ext (on the arm in PyBullet and, as the force
    sensor measures it, on the virtual mass): u = f_ext + ``max_force`` * action [N] (3.75),
    the action in [-1, 1]^3.

    Constraints on p_des (relative degree 2 in u through M_p^-1):

    * ``workspace``: the box ``WORKSPACE_LOWER`` <= p_des <= ``WORKSPACE_UPPER`` (3.76)-(3.77),
      Table 3.3's box doubled;
    * ``hand``: h = eta_r - ||p_des - eta_m|| (3.83) around the hand centre eta_m, which moves
      on minimum-jerk motions toward and around the flange with known velocity and
      acceleration (default radius 0.15 m: Table 3.3's 0.4 m would cover the whole box).

    The virtual mass is integrated exactly (zero-order hold), so sampled-time invariance
    control keeps the box at h <= 0 up to round-off ((3.6)-(3.9) are exact), and the hand
    within the 1 mm of ``violation_tolerance``: its rows carry h^(3) under the held input
    (``rate_a``, ``rate_b``) and each condition holds at both ends of the step (Theorem 3.5
    over Lemma 3.7's S_a, S_b, (3.57), as Assumption 3.6 fails for a moving sphere), which
    leaves an O(T^3) error (measured: docs/envs.md, "Why some tolerances are not round-off").
    The flange p follows p_des within the tracking error (``info["end_effector_margin"]``).

    Task: goals are drawn uniformly from the box grown by ``goal_margin``; success is judged
    against the *admissible target* t = clip(goal, lower + inset, upper - inset)
    (:meth:`desired_goal`, ``TARGET_INSET`` = 1 cm), whose ball of radius 1.3 ``hand_radius``
    (+ 2 rho with an uncertain tracker) the hand's centre never enters, so both constraints
    leave t admissible throughout (a ``tracker_fault`` can break this). Success
    (``info["is_success"]``, True only on the step it ends the episode, ``terminated``): p
    within ``goal_tolerance`` (3 cm, the flange disc) of t for ``hold_steps`` (10 = 0.21 s)
    consecutive steps (:class:`~safe_envs.envs.task.ReachAndHold`), so an arm must slow down
    on t, not sweep through; truncation at the registered 200 steps or on a tracker timeout.

    Observation (float32, 26), in this order:

    * 0:3 p_des [m], 3:6 p_des' [m/s] (the virtual mass), 6:9 flange position p [m],
    * 9:12 t - p [m], the admissible target relative to the flange,
    * 12:15 eta_m - p [m], 15:18 eta_m' [m/s] (the tracked hand; zeros without the hand),
    * 18:21 f_ext [N], the measured push,
    * 21 ``time_left()``: 1 at reset, 0 at the registered horizon's last step,
    * 22:25 tanh of ``last_correction``, the filter's change to the policy's action in action
      units (0 without a filter; tanh bounds the CBF's corrections of up to 10 units),
    * 25 hold progress: the fraction of the ``hold_steps`` window held so far, in [0, 1].

    Reward: ``goal_reward(p, t)`` = -||p - t|| [m] + ``hold_reward`` [||p - t|| <=
    ``goal_tolerance``], + ``success_bonus`` on the success step - ``effort_weight`` ||a||^2
    of a = ``policy_action`` (a filter's correction is never charged); the hold term cannot
    be farmed, since ``hold_steps`` steps in the ball end the episode. Goal interface (HER):
    :meth:`achieved_goal` = p, :meth:`desired_goal` = t, :meth:`goal_reward`,
    :attr:`goal_tolerance`; reward = goal_reward + ``info["success_bonus"]`` -
    ``info["effort_penalty"]`` (not ``compute_reward``, see docs/envs.md;
    :class:`~safe_envs.wrappers.GoalObservation` gives that Dict form).

    Args:
        render_mode: ``"rgb_array"`` or ``"human"``.
        hand: simulate the human hand (and its constraint).
        hand_radius: eta_r [m].
        push_force: largest human push [N]; 0 switches pushes off.
        max_force: force per unit action [N].
        virtual_mass: M_p [kg] (Table 3.3: 10).
        goal_margin: how far outside the box goals may lie [m].
        control_period: T_A [s] (:mod:`.sampling`); default ``physics_substeps`` x 1/240 s.
        physics_substeps: PyBullet steps per control period.
        hand_uncertainty: None (exact tracker) or a 3-D model of :mod:`safe_envs.control`: a
            tracker error Delta per episode, the true hand at eta_m + Delta (2.17), the
            filter and the observation told eta_m (docs/uncertainty.md).
        tracker_fault: None or a :class:`~safe_envs.envs.human.TrackerFault` (or a mapping,
            e.g. ``{"kind": "freeze", "at": 40, "duration": 10}``) injected into the
            tracker's readings (docs/envs.md, "Hand tracker faults").
        tracker_handling: ``"bound"`` (a stale reading becomes the sphere the hand can have
            reached since, :class:`~safe_envs.envs.human.HandTracker`) or ``"trust"``.
        max_hand_speed: the hand speed bound [m/s] of the stale sphere and the jump check;
            default the simulated human's peak, 1.875 ``hand_speed[1]``.
        hand_speed: range of the mean speed of a hand motion [m/s].
        lunge_share: the share of hand motions that lunge at the end effector.
        tracker_timeout: seconds of stale readings that truncate the episode, or None.
        goal_tolerance: the success radius around t [m].
        hold_steps: consecutive steps within ``goal_tolerance`` that make a success.
        success_bonus, effort_weight, hold_reward: the reward's terms (above).

    ``reset(options={"goal": g})`` sets the goal [m]. ``info`` has ``goal``, ``target`` (t),
    ``distance_to_target`` (||p - t||) and, with the hand, ``tracker_stale``,
    ``tracker_age`` [s], ``tracker_jump``, ``tracker_radius`` [m] and ``tracker_timeout``.
    """

    # an instance variable of gymnasium.Env (so no ClassVar here)
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 48}  # noqa: RUF012
    # an instance variable of SafeEnv (an env may set its own)
    violation_tolerance: dict[str, float] = {"workspace": 1e-9, "hand": 1e-3}  # noqa: RUF012
    reset_options: ClassVar[tuple[str, ...]] = ("goal",)
    #: the admissible target keeps this far inside every face of the workspace box [m]
    TARGET_INSET: ClassVar[float] = 0.01

    #: the old names of the sampling attributes (:mod:`~safe_envs.envs.sampling`)
    substeps = DeprecatedAlias("physics_substeps")

    def __init__(
        self,
        render_mode: str | None = None,
        hand: bool = True,
        hand_radius: float = 0.15,
        push_force: float = 20.0,
        max_force: float = 30.0,
        virtual_mass: float = 10.0,
        goal_margin: float = 0.03,
        control_period: float | None = None,
        physics_substeps: int = 5,
        hand_uncertainty: UncertaintyModel | None = None,
        tracker_fault: TrackerFault | dict[str, Any] | None = None,
        tracker_handling: Literal["bound", "trust"] = "bound",
        max_hand_speed: float | None = None,
        tracker_timeout: float | None = 0.25,
        hand_speed: tuple[float, float] = (0.3, 0.7),
        lunge_share: float = 0.3,
        goal_tolerance: float = 0.03,
        hold_steps: int = 10,
        success_bonus: float = 10.0,
        effort_weight: float = 0.01,
        hold_reward: float = 0.05,
    ) -> None:
        super().__init__(render_mode)
        require_positive(hand_radius=hand_radius, max_force=max_force, virtual_mass=virtual_mass)
        require_positive(
            allow_zero=True,
            push_force=push_force,
            goal_margin=goal_margin,
            success_bonus=success_bonus,
            effort_weight=effort_weight,
            hold_reward=hold_reward,
        )
        require_positive(goal_tolerance=goal_tolerance)
        self.task = ReachAndHold(goal_tolerance, integer(hold_steps, "hold_steps", minimum=1))
        self.goal_tolerance = self.task.tolerance
        self.hold_reward = float(hold_reward)
        self.success_bonus = float(success_bonus)
        self.effort_weight = float(effort_weight)
        self.hand_enabled = boolean(hand, "hand")
        self.hand_radius = float(hand_radius)
        self.goal_margin = float(goal_margin)
        self.virtual_mass = float(virtual_mass)
        timing = sampling(control_period, physics_substeps, fixed_timestep=1.0 / 240.0)
        self.control_period = timing.control_period
        self.physics_timestep = timing.physics_timestep
        self.physics_substeps = timing.physics_substeps
        self.input_scale = np.full(3, float(max_force))

        model = check_uncertainty(hand_uncertainty, 3, "hand_uncertainty")
        if model is not None and not self.hand_enabled:
            raise ValueError("hand_uncertainty needs hand=True")
        self._uncertainty = {} if model is None else {"hand": model}
        fault = TrackerFault.parse(tracker_fault)
        # Checked before the PyBullet client exists (a bad option must not leak one).
        check_tracker_options(tracker_handling, max_hand_speed or 1.0, tracker_timeout)
        check_hand_motion(hand_speed, lunge_share)
        if max_hand_speed is not None:
            require_positive(max_hand_speed=max_hand_speed)
        if fault is not None and not self.hand_enabled:
            raise ValueError("tracker_fault needs hand=True")
        self.hand_error = np.zeros(3)
        self.workspace = Box(WORKSPACE_LOWER, WORKSPACE_UPPER, group="workspace")
        parts: list[Constraint] = [self.workspace]
        told: list[Constraint] = [self.workspace]
        # The true hand, and the tracked one the filter is told (the same object when the
        # tracker is exact and never fails).
        separate = self.hand_enabled and (model is not None or fault is not None)
        if self.hand_enabled:
            self.hand_constraint = Spheres([[1.0, 1.0, 1.0]], radii=self.hand_radius, group="hand")
            self.hand_estimate = (
                Spheres([[1.0, 1.0, 1.0]], radii=self.hand_radius, group="hand")
                if separate
                else self.hand_constraint
            )
            parts.append(self.hand_constraint)
            told.append(self.hand_estimate)
        self.constraints = ConstraintSet(parts)
        self.told_constraints = ConstraintSet(told) if separate else self.constraints
        self.constraint_groups = tuple(self.constraints.groups)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(26,), dtype=np.float32)

        self.sim = Simulation(timestep=self.physics_timestep, gui=render_mode == "human")
        self.arm = IiwaArm(self.sim)
        # With an uncertain tracker the filter keeps the end effector up to 2 rho further away
        # (the tracked centre may be rho off, and the filter covers rho around it): the hand
        # keeps that much more distance from the box, so the end effector has the same room
        # to give way as with an exact tracker (rho: the bound, or the 99 % radius).
        clearance = 0.3 * self.hand_radius
        if model is not None:
            rho = model.bound if np.isfinite(model.bound) else model.radius(0.99)
            clearance += 2.0 * rho
        self.human = SimulatedHuman(
            self.np_random,
            self.hand_radius,
            WORKSPACE_LOWER,
            WORKSPACE_UPPER,
            push_force,
            hand_speed=hand_speed,
            clearance=clearance,
            lunge_share=lunge_share,
            goal_clearance=clearance,
        )
        # The tracker between the hand and the filter; only built when faults are injected
        # (an exact, always fresh tracker needs none of its bookkeeping).
        speed = self.human.max_speed if max_hand_speed is None else max_hand_speed
        self.tracker = (
            None
            if fault is None
            else HandTracker(
                fault, self.hand_radius, speed, handling=tracker_handling, timeout=tracker_timeout
            )
        )
        self.tracked: TrackedHand | None = None
        self._steps = 0
        self._inverse_mass = np.eye(3) / self.virtual_mass
        self._zero = np.zeros(3)
        self._centre_pose = self.arm.solve_pose((WORKSPACE_LOWER + WORKSPACE_UPPER) / 2, REST_POSE)
        self._build_markers()
        self.time = 0.0
        self.desired_position = np.zeros(3)
        self.desired_velocity = np.zeros(3)
        self.end_effector = np.zeros(3)
        self.goal = np.zeros(3)
        self.target = np.zeros(3)
        self.push = np.zeros(3)
        self._succeeded_now = False

    def _build_markers(self) -> None:
        sim = self.sim
        sim.load_urdf("plane.urdf")
        sim.add_box_edges(WORKSPACE_LOWER, WORKSPACE_UPPER, WORKSPACE_RGBA)
        self._goal_body = sim.add_sphere(0.02, GOAL_RGBA)
        self._desired_body = sim.add_sphere(0.015, ROBOT_RGBA)
        self._hand_body = (
            sim.add_sphere(self.hand_radius, HUMAN_RGBA) if self.hand_enabled else None
        )

    # ------------------------------------------------------------------ episode
    def _reset_scene(self, options: dict) -> None:
        rng = self.np_random
        self.time = 0.0
        start = rng.uniform(WORKSPACE_LOWER + 0.05, WORKSPACE_UPPER - 0.05)
        q = self.arm.solve_pose(start, self._centre_pose)
        self.arm.reset(q)
        self.arm.position_control(q)
        self.end_effector = self.arm.flange_position()
        self.desired_position = self.end_effector.copy()
        self.desired_velocity = np.zeros(3)
        goal = options.get("goal")
        if goal is None:
            margin = self.goal_margin
            self.goal = rng.uniform(WORKSPACE_LOWER - margin, WORKSPACE_UPPER + margin)
        else:
            goal = real_array(goal, "options['goal']")
            if goal.shape != (3,) or not np.isfinite(goal).all():
                raise ValueError(f"options['goal'] must be 3 finite numbers [m], got {goal!r}")
            self.goal = goal.copy()
        self.target = self.admissible_target(self.goal)
        self.task.reset()
        self._succeeded_now = False
        self.human.reset(rng, self.desired_position, self.target if self.hand_enabled else None)
        model = self._uncertainty.get("hand")
        if model is not None:
            self.hand_error = model.sample(rng, 1)[0]
        self._steps = 0
        if self.tracker is not None:
            self.tracker.reset()
        self._update_human()

    def _update_human(self) -> None:
        self.push = self.human.push(self.time)
        if self.hand_enabled:
            centre, velocity, acceleration = self.human.hand(self.time, self.end_effector)
            if self.tracker is not None:
                centre = centre + self.tracker.displacement(self._steps)  # a jump fault
            state = (centre[None, :], velocity[None, :], acceleration[None, :])
            self.hand_constraint.set_state(*state)
            if self.tracker is not None:
                truth = Reading(self.time, centre - self.hand_error, velocity, acceleration)
                told = self.tracker.update(self._steps, truth, self.desired_position)
                self.tracked = told
                self.hand_estimate.radii = np.array([told.radius])
                self.hand_estimate.set_state(
                    told.centre[None, :], told.velocity[None, :], told.acceleration[None, :]
                )
            elif self._uncertainty:
                self.hand_estimate.set_state(centre[None, :] - self.hand_error, *state[1:])

    def input_offset(self) -> np.ndarray:
        """The measured human push f_ext, part of the virtual mass's input (3.75)."""
        return self.push

    def _simulate(self, u: np.ndarray) -> None:
        T = self.control_period
        acceleration = self._inverse_mass @ u
        self.desired_position = (
            self.desired_position + T * self.desired_velocity + (0.5 * T * T) * acceleration
        )
        self.desired_velocity = self.desired_velocity + T * acceleration
        # Joint targets: IK of the new p_des, approached along a ramp over the substeps with
        # its velocity fed forward (a step to the end target would lag by ~v T).
        q_now, _ = self.arm.joint_state()
        q_end = q_now
        if np.isfinite(self.desired_position.astype(np.float32)).all():
            # Only an IK target the observation can hold; and IK of a target 10^30 m away
            # may give non-finite joint targets, which must not reach PyBullet either.
            solution = self.arm.inverse_kinematics(self.desired_position)
            if np.isfinite(solution).all():
                q_end = solution
        rate = (q_end - q_now) / T
        pushing = bool(self.push.any())
        dt = self.sim.timestep
        steps = self.physics_substeps
        for k in range(steps):
            self.arm.position_control(q_now + ((k + 1) / steps) * (q_end - q_now), rate)
            if pushing:
                self.arm.push(self.human.push(self.time + k * dt))
            self.sim.client.stepSimulation()
        self.time += T
        self._steps += 1
        self.end_effector = self.arm.flange_position()
        self._update_human()
        was_met = self.task.succeeded
        self._succeeded_now = self.task.update(self._target_error()) and not was_met

    # ------------------------------------------------------------------ task
    def admissible_target(self, goal: np.ndarray) -> np.ndarray:
        """The nearest point to ``goal`` of the workspace box shrunk by ``TARGET_INSET``
        (class docstring: the hand keeps out of its neighbourhood)."""
        inset = self.TARGET_INSET
        return np.clip(goal, self.workspace.lower + inset, self.workspace.upper - inset)

    def achieved_goal(self) -> np.ndarray:
        """What the task measures: the flange position p [m]."""
        return self.end_effector.copy()

    def desired_goal(self) -> np.ndarray:
        """The admissible target t success is judged against [m]."""
        return self.target.copy()

    def goal_reward(
        self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any = None
    ) -> np.ndarray | float:
        """The goal part of the reward: -||achieved - desired|| [m] + ``hold_reward`` where
        that distance is within ``goal_tolerance``, over the last axis (any leading batch
        dimensions, as HER relabels goals); ``info`` is unused."""
        achieved = np.asarray(achieved_goal, dtype=float)
        desired = np.asarray(desired_goal, dtype=float)
        distance = np.linalg.norm(achieved - desired, axis=-1)
        return -distance + self.hold_reward * (distance <= self.goal_tolerance)

    def _target_error(self) -> float:
        return float(np.linalg.norm(self.end_effector - self.target))

    # ------------------------------------------------------------------ safety contract
    def constraint_values(self) -> np.ndarray:
        return self.constraints.values((self.desired_position, self.desired_velocity))

    def end_effector_constraint_values(self) -> np.ndarray:
        """The same constraints at the measured flange position."""
        return self.constraints.values((self.end_effector, None))

    def safety_rows(
        self, uncertain: Mapping[str, Bounded | Scenarios] | None = None
    ) -> ConstraintRows:
        # The virtual mass has a constant input map and no drift: the hand rows carry the
        # pseudo input's rate under the held input (Kinematics constant_map).
        kin = Kinematics.trusted(
            self.desired_position,
            self.desired_velocity,
            self._inverse_mass,
            self._zero,
            constant_map=True,
        )
        return self.told_constraints.linearize(kin, uncertain)

    def safety_rows_ahead(self, u: np.ndarray, dt: float) -> ConstraintRows:
        acceleration = self._inverse_mass @ u
        position = (
            self.desired_position + dt * self.desired_velocity + (0.5 * dt * dt) * acceleration
        )
        velocity = self.desired_velocity + dt * acceleration
        kin = Kinematics.trusted(position, velocity, self._inverse_mass, self._zero)
        if not self.hand_enabled:
            return self.told_constraints.linearize(kin)
        if self.tracker is not None:  # the told sphere carried forward (faults may hold it)
            told = self.hand_estimate
            c, v, a = told.centers, told.velocities, told.accelerations
            with told.moved(c + dt * v + (0.5 * dt * dt) * a, v + dt * a, a):
                return self.told_constraints.linearize(kin)
        motion = cast(MinimumJerk, self.human.motion)  # (planned at reset)
        centre, velocity, acceleration = motion(self.time + dt)
        centre = centre - self.hand_error
        with self.hand_estimate.moved(centre[None, :], velocity[None, :], acceleration[None, :]):
            return self.told_constraints.linearize(kin)

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """Table 3.3: gamma = -18 m/s^2; CBF mu = 10 1/s, zeta_a = zeta_b = 1.

        Table 3.3 gives the box zeta_a = 100, zeta_b = 10 at 1 kHz; at this env's 48 Hz they
        make the barrier's input gain (proportional to y_B') nearly vanish near the boundary
        and the filtered forces diverge, so every row uses the hand's 1 / 1 (docs/envs.md,
        "Known limits").

        CBF also gets input bounds of 10 x ``max_force``: the gain of (3.72) in u,
        2 zeta_a zeta_b y_B' / (1 + zeta_b y_B'^2)^2, vanishes as the approach speed grows,
        so a fast approach asks for ever larger forces, which make the next approach faster;
        with the bounds such conditions become infeasible instead (slack fallbacks) and
        nothing is violated (the soak's runs with and without them: docs/control-notes.md,
        "Input bounds and infeasibility").
        """
        if method == "cbf":
            bound = np.full(3, 10.0 * float(self.input_scale[0]))
            return {
                "mu": 10.0,
                "zeta_a": 1.0,
                "zeta_b": 1.0,
                "gamma": -18.0,
                "input_lower": -bound,
                "input_upper": bound,
            }
        if method == "augmented":
            return {"gamma": -200.0, "k0": 10.0}
        return {"gamma": -18.0}

    # ------------------------------------------------------------------ Gymnasium hooks
    def _observation(self) -> np.ndarray:
        p = self.end_effector
        if self.tracked is not None:  # the tracker's last reading
            reading = self.tracked.reading
            hand, hand_velocity = reading.centre - p, reading.velocity
        elif self.hand_enabled:
            con = self.hand_estimate  # what the tracker reports
            hand, hand_velocity = con.centers[0] - p, con.velocities[0]
        else:
            hand, hand_velocity = self._zero, self._zero
        return np.concatenate(
            (
                self.desired_position,
                self.desired_velocity,
                p,
                self.target - p,
                hand,
                hand_velocity,
                self.push,
                (self.time_left(),),
                np.tanh(cast(np.ndarray, self.last_correction)),  # (set at reset)
                (self.task.progress,),
            )
        ).astype(np.float32)

    def _reward(self, u: np.ndarray) -> float:
        """goal_reward(p, t) + the success bonus - the effort penalty (class docstring),
        the last two as ``info["success_bonus"]`` and ``info["effort_penalty"]`` report them."""
        dense = float(self.goal_reward(self.achieved_goal(), self.target))
        return dense + self._bonus() - self._effort_penalty()

    def _effort_penalty(self) -> float:
        """effort_weight ||a||^2 of a = ``policy_action`` (never the filter's correction)."""
        a = cast(np.ndarray, self.policy_action)  # (set at reset)
        return self.effort_weight * float(a @ a)

    def _bonus(self) -> float:
        return self.success_bonus if self._succeeded_now else 0.0

    def _task_terminated(self) -> bool:
        return self.task.succeeded

    def _state_is_finite(self) -> bool:
        q, dq = self.arm.joint_state()
        return bool(
            np.isfinite(self.desired_position).all()
            and np.isfinite(self.desired_velocity).all()
            and np.isfinite(q).all()
            and np.abs(dq).max() < 1e3
        )

    def step(self, action: ArrayLike) -> StepResult:
        """:meth:`SafeEnv.step`, truncated when the tracker timed out (``tracker_timeout``)."""
        observation, reward, terminated, truncated, info = super().step(action)
        if info.get("tracker_timeout", False):
            truncated = True
        return observation, reward, terminated, truncated, info

    def _extra_info(self) -> dict[str, Any]:
        info = {
            "desired_position": self.desired_position.copy(),
            "end_effector": self.end_effector.copy(),
            "tracking_error": float(np.linalg.norm(self.end_effector - self.desired_position)),
            "end_effector_margin": float(self.end_effector_constraint_values().max()),
            "push": self.push.copy(),
            "goal": self.goal.copy(),
            "target": self.target.copy(),
            "distance_to_target": self._target_error(),
            "is_success": self.task.succeeded,
            "success_bonus": self._bonus(),
            "effort_penalty": self._effort_penalty(),
        }
        if self.hand_enabled:
            told = self.tracked
            info.update(
                tracker_stale=bool(told is not None and told.stale),
                tracker_age=0.0 if told is None else float(told.age),
                tracker_jump=bool(told is not None and told.jump),
                tracker_radius=self.hand_radius if told is None else float(told.radius),
                tracker_timeout=bool(told is not None and told.timed_out),
            )
        return info

    def _sync_scene(self) -> None:
        if self._diverged:  # no drawable state: the scene keeps the last one
            return
        self.sim.move(self._goal_body, self.target)
        self.sim.move(self._desired_body, self.desired_position)
        if self._hand_body is not None:
            self.sim.move(self._hand_body, self.hand_constraint.centers[0])

    def _render_frame(self) -> np.ndarray:
        self._sync_scene()
        return self.sim.render(target=(0.4, 0.0, 0.35), distance=1.5, yaw=60.0, pitch=-25.0)
