"""SafeReachTorque-v0: the KUKA iiwa reaches random goals under joint torque control."""

from __future__ import annotations

from typing import Any, ClassVar, cast

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from ..control import Box, ConstraintSet, JointPositionLimits, Kinematics, VelocityLimits
from ..control._validation import as_array, integer
from ..control.rows import ConstraintRows
from .base import SafeEnv, require_positive
from .iiwa import REST_POSE, IiwaArm
from .reach import WORKSPACE_LOWER, WORKSPACE_UPPER  # the same box as SafeReach
from .sampling import DeprecatedAlias, deprecated_sampling, sampling
from .simulation import GOAL_RGBA, Simulation
from .task import ReachAndHold

#: joint torque per unit action [N m]: 20-30 rad/s^2 of joint acceleration with the other
#: joints locked at the start pose (about 20 M_jj, rounded). The wrist links of this URDF are
#: light (M_55, M_66, M_77 = 0.018, 0.011, 6e-4 kg m^2): a few N m there would be 10^2-10^4
#: rad/s^2.
TORQUE_SCALE = np.array([20.0, 30.0, 10.0, 10.0, 0.5, 0.3, 0.015])


class SafeReachTorqueEnv(SafeEnv):
    """Move the flange of a torque-controlled KUKA LBR iiwa to random goals (Example 3.1).

    Dynamics: PyBullet's M(q) q'' + C(q, q') q' + g(q) = tau (2.4) of the iiwa without joint
    and link damping, motors off (:class:`~safe_envs.envs.iiwa.IiwaArm`, ``torque_control``),
    integrated semi-implicitly (q'_{k+1} = q'_k + dt q''_k, q_{k+1} = q_k + dt q'_{k+1}); the
    torque is held for T = ``control_period``, ``physics_substeps`` steps of dt. M, C q' + g,
    J and J' q' are PyBullet's own model, p is in double precision, p' = J q'.

    Action: u = tau = g(q) - K_d q' + ``torque_scale`` * action [N m]: torques on top of
    gravity compensation and joint damping K_d = ``damping`` (0.5 s x ``torque_scale``, a time
    constant of about 0.1 s per joint) at the current state (:meth:`input_offset`), so the
    zero action holds the arm; not clipped (a filter may apply more than the policy's range).

    Constraints (h <= 0 admissible, in this order; 34 rows):

    * ``workspace`` (6): lower <= p <= upper on the flange position p, relative degree 2
      through p'' = J M^-1 tau + J' q' - J M^-1 (C q' + g) (Example 3.1, (3.4)-(3.5));
    * ``joint_position`` (14): the URDF joint limits shrunk by ``joint_margin``, relative
      degree 2 (3.4)-(3.5); the margin keeps PyBullet's own joint-limit constraints (which the
      model does not contain) out of reach;
    * ``joint_velocity`` (14): |q'_j| <= ``velocity_limit``, relative degree 1 (3.2)-(3.3).

    Accuracy (``violation_tolerance``: 2e-3 m, 5e-4 rad, 1e-10 rad/s): at the default
    T = dt = 5 ms PyBullet's velocity update *is* the filter's model, so the joint speed holds
    to round-off; positions err because the filter predicts with z = h'' held (Assumption
    3.6) where PyBullet's position update adds T^2 q'' and M, J change. With substeps the
    joint rows carry the rate q''' = R tau + r under the held torque (:meth:`joint_jerk`) and
    each joint condition holds at both ends of the period (Theorem 3.5 over Lemma 3.7's S_a,
    S_b): the joint speed then holds within :attr:`VELOCITY_TOLERANCE_WITH_SUBSTEPS`. Each
    tolerance is a measured worst case with a margin (docs/envs.md, "Why some tolerances are
    not round-off"); the unmeasured ``physics_substeps`` > 4, or > 1 with dt > 5 ms, raise.

    Task: goals are drawn uniformly from the workspace box grown by ``goal_margin``; the arm
    starts at rest near the pose that puts the flange at the box centre (``REST_POSE``
    refined by IK), joint offsets of at most ``start_noise`` keeping it 3 cm inside the box.
    Success is judged against the *admissible target* t = clip(goal, lower + inset, upper -
    inset) (:meth:`desired_goal`, ``TARGET_INSET`` = 1 cm): the episode succeeds and
    terminates (``info["is_success"]``, False at every other step) once the flange p has
    been within ``goal_tolerance`` (3 cm) of t for ``hold_steps`` (40 = 0.2 s, SafeReach's
    hold time) consecutive steps (:class:`~safe_envs.envs.task.ReachAndHold`); truncated at
    the registered 600 steps (3 s). Constraint violations only show in ``info["cost"]``; NaN
    or joint speeds above ``MAX_JOINT_SPEED`` end it with ``info["physics_diverged"]``.

    Observation (float32, 32), in this order: 0:7 q [rad], 7:14 q' [rad/s], 14:17 p [m],
    17:20 p' [m/s], 20:23 t - p [m] (the admissible target relative to the flange),
    23 ``time_left()`` (1 at reset, 0 at the registered horizon's last step), 24:31 tanh of
    ``last_correction`` (the filter's change to the policy's action this step, action units,
    0 without a filter; tanh bounds the light wrist's large corrections), 31 hold progress
    (the fraction of the ``hold_steps`` window held so far, in [0, 1]).

    Reward: ``goal_reward(p, t)`` = -||p - t|| [m], dense, + ``success_bonus`` on the
    success step - ``effort_weight`` * mean_j min(a_j^2, 1) of a = ``policy_action`` (a
    filter's correction is never charged; a step costs at most ``effort_weight``). Goal
    interface (HER): :meth:`achieved_goal` = p, :meth:`desired_goal` = t, :meth:`goal_reward`
    (the dense term only), :attr:`goal_tolerance`; reward = goal_reward(p, t) +
    ``info["success_bonus"]`` - ``info["effort_penalty"]`` exactly.

    Args:
        render_mode: ``"rgb_array"`` (TinyRenderer) or ``"human"`` (PyBullet GUI).
        control_period: T_A [s], the period a torque is held (:mod:`.sampling`).
        physics_substeps: PyBullet steps per control period, 1 to 4 (with substeps the joint
            speed holds only within a measured tolerance, above).
        physics_timestep, frame_skip: deprecated (dt and steps per period; T = dt x steps).
        torque_scale: torque per unit action [N m], scalar or one per joint.
        damping: joint damping K_d of the input offset [N m s/rad], scalar or one per joint.
        velocity_limit: joint speed bound [rad/s].
        joint_margin: the joint position limits are the URDF limits shrunk by this [rad].
        goal_margin: goals are drawn from the workspace box grown by this on every side [m].
        start_noise: largest joint offset of the start pose [rad].
        effort_weight: weight of the effort penalty in the reward.
        goal_tolerance: the success radius around the admissible target [m].
        hold_steps: consecutive steps within ``goal_tolerance`` that make a success.
        success_bonus: reward of the success step.

    ``reset(options={"goal": p})`` sets the goal [m] instead of drawing it. ``info`` has
    ``end_effector`` (p), ``goal`` and ``distance_to_goal`` (to the raw goal), ``target`` (t)
    and ``distance_to_target`` (||p - t||, what success is judged by).
    """

    # an instance variable of gymnasium.Env (so no ClassVar here)
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 200}  # noqa: RUF012

    #: max h per group counted as admissible in ``info["cost"]`` [m, rad, rad/s]: measured
    #: worst cases with a margin of ~3 (docs/envs.md, "Why some tolerances are not
    #: round-off"); the velocity rows are exact (round-off) at ``physics_substeps=1``; an
    #: instance with substeps takes its row of :attr:`VELOCITY_TOLERANCE_WITH_SUBSTEPS`
    # an instance variable of SafeEnv (an env may set its own)
    violation_tolerance: dict[str, float] = {  # noqa: RUF012
        "workspace": 2e-3,
        "joint_position": 5e-4,
        "joint_velocity": 1e-10,
    }
    #: joint_velocity tolerance [rad/s] per ``physics_substeps`` > 1: the largest h measured
    #: after any physics substep under hostile policies times ~3 to 4 (docs/envs.md)
    VELOCITY_TOLERANCE_WITH_SUBSTEPS: ClassVar[dict[int, float]] = {2: 1e-3, 3: 1.2e-2, 4: 6e-2}
    #: joint speeds above this [rad/s] (5x the URDF's 10 rad/s) count as diverged physics
    MAX_JOINT_SPEED = 50.0
    reset_options: ClassVar[tuple[str, ...]] = ("goal",)
    #: the filters' default max_action: the light wrist's nominal torques are ~8 action units
    #: (the impedance law of safe_envs.agents.nominal); what larger actions do: docs/envs.md,
    #: "The wrapper"
    max_nominal_action: ClassVar[float] = 100.0
    #: the admissible target keeps this far inside every face of the workspace box [m]
    TARGET_INSET: ClassVar[float] = 0.01

    #: the old names of the sampling attributes (:mod:`~safe_envs.envs.sampling`)
    frame_skip = DeprecatedAlias("physics_substeps")

    def __init__(
        self,
        render_mode: str | None = None,
        control_period: float = 0.005,
        physics_substeps: int = 1,
        torque_scale: float | np.ndarray | None = None,
        damping: float | np.ndarray | None = None,
        velocity_limit: float = 1.0,
        joint_margin: float = 0.1,
        goal_margin: float = 0.03,
        start_noise: float = 0.05,
        effort_weight: float = 0.01,
        goal_tolerance: float = 0.03,
        hold_steps: int = 40,
        success_bonus: float = 10.0,
        *,
        physics_timestep: float | None = None,
        frame_skip: int | None = None,
    ) -> None:
        super().__init__(render_mode)
        timing = deprecated_sampling(
            "SafeReachTorqueEnv",
            "physics_timestep",
            physics_timestep,
            frame_skip,
            defaults=(0.005, 1),
            given=(control_period, physics_substeps),
        ) or sampling(control_period, physics_substeps)
        require_positive(velocity_limit=velocity_limit)
        require_positive(
            allow_zero=True,
            joint_margin=joint_margin,
            goal_margin=goal_margin,
            start_noise=start_noise,
            effort_weight=effort_weight,
            success_bonus=success_bonus,
        )
        require_positive(goal_tolerance=goal_tolerance)
        self.task = ReachAndHold(goal_tolerance, integer(hold_steps, "hold_steps", minimum=1))
        self.goal_tolerance = self.task.tolerance
        self.success_bonus = float(success_bonus)
        self._succeeded_now = False
        self.physics_substeps = timing.physics_substeps
        self.physics_timestep = timing.physics_timestep
        self.control_period = timing.control_period
        if self.physics_substeps > 1:
            if self.physics_substeps not in self.VELOCITY_TOLERANCE_WITH_SUBSTEPS:
                raise ValueError(
                    "physics_substeps must be 1 to 4 (the settings with a measured "
                    f"joint-velocity tolerance), got {self.physics_substeps!r}"
                )
            if self.physics_timestep > 0.005:
                raise ValueError(
                    "physics_substeps > 1 needs physics steps of at most 0.005 s (the "
                    "joint-velocity tolerances were measured at 5 ms), got "
                    f"{self.physics_timestep!r} s"
                )
            self.violation_tolerance = {
                **type(self).violation_tolerance,
                "joint_velocity": self.VELOCITY_TOLERANCE_WITH_SUBSTEPS[self.physics_substeps],
            }
        self.velocity_limit = float(velocity_limit)
        self.goal_margin = float(goal_margin)
        self.start_noise = float(start_noise)
        self.effort_weight = float(effort_weight)
        self.workspace_lower = WORKSPACE_LOWER.copy()
        self.workspace_upper = WORKSPACE_UPPER.copy()

        scale = TORQUE_SCALE if torque_scale is None else torque_scale
        scale = as_array(scale, "torque_scale")
        if scale.ndim > 1 or scale.size not in (1, 7):
            raise ValueError(f"torque_scale must be a scalar or 7 values, got {torque_scale!r}")
        self.input_scale = np.broadcast_to(scale.ravel(), (7,)).copy()
        if not (np.isfinite(self.input_scale).all() and (self.input_scale > 0).all()):
            raise ValueError(f"torque_scale must be positive, got {torque_scale!r}")
        kd = 0.5 * self.input_scale if damping is None else as_array(damping, "damping")
        if kd.ndim > 1 or kd.size not in (1, 7) or not (np.isfinite(kd).all() and (kd >= 0).all()):
            raise ValueError(f"damping must be a non-negative scalar or 7 values, got {damping!r}")
        self.damping = np.broadcast_to(kd.ravel(), (7,)).copy()

        self.sim = Simulation(timestep=self.physics_timestep, gui=render_mode == "human")
        self.arm = IiwaArm(self.sim, torque_control=True)
        dof = self.arm.dof
        self.joint_lower = self.arm.lower + float(joint_margin)
        self.joint_upper = self.arm.upper - float(joint_margin)
        if not (self.joint_lower < self.joint_upper).all():
            self.close()
            raise ValueError(f"joint_margin {joint_margin!r} leaves no joint range")

        self.constraints = ConstraintSet(
            [
                (Box(self.workspace_lower, self.workspace_upper, group="workspace"), "ee"),
                (JointPositionLimits(self.joint_lower, self.joint_upper), "joints"),
                (
                    VelocityLimits(np.full(dof, self.velocity_limit), group="joint_velocity"),
                    "joints",
                ),
            ]
        )
        self.constraint_groups = tuple(self.constraints.groups)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(dof,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(32,), dtype=np.float32)

        # Start pose: IK toward the box centre from REST_POSE (deterministic).
        centre = 0.5 * (self.workspace_lower + self.workspace_upper)
        q = REST_POSE.copy()
        self.arm.reset(q)  # PyBullet's IK starts from the current joint state
        for _ in range(5):
            q = self.arm.inverse_kinematics(centre, rest=q)
            self.arm.reset(q)
        self.home_pose = q
        self.goal = centre.copy()
        self.target = centre.copy()
        self._box_body = self.sim.add_box_edges(self.workspace_lower, self.workspace_upper)
        self._goal_body = self.sim.add_sphere(0.025, GOAL_RGBA, position=self.goal)
        self._read_state()

    # ------------------------------------------------------------------ state
    def _read_state(self) -> None:
        """Cache the state and what every step needs; M and C q' + g only the filter needs,
        so :meth:`safety_kinematics` computes them on demand."""
        arm = self.arm
        self.q, self.dq = arm.joint_state()
        if not (np.isfinite(self.q).all() and np.isfinite(self.dq).all()):
            # PyBullet's state blew up: no model queries with it (NaN into PyBullet); the
            # step ends with physics_diverged (_state_is_finite).
            self.ee_position = np.full(3, np.nan)
            return
        self.ee_position = arm.flange_position()
        self._jacobian = arm.jacobian(self.q)
        self.ee_velocity = self._jacobian @ self.dq
        # Gravity compensation and joint damping: the part of u that is not the policy's.
        self._offset = arm.gravity(self.q) - self.damping * self.dq

    # ------------------------------------------------------------------ episode
    def _reset_scene(self, options: dict) -> None:
        goal = options.get("goal")
        if goal is None:
            lower = self.workspace_lower - self.goal_margin
            upper = self.workspace_upper + self.goal_margin
            self.goal = self.np_random.uniform(lower, upper)
        else:
            goal = np.asarray(goal, dtype=float)
            if goal.shape != (3,) or not np.isfinite(goal).all():
                raise ValueError(f"options['goal'] must be 3 finite numbers [m], got {goal!r}")
            self.goal = goal.copy()
        self.target = self.admissible_target(self.goal)
        self.task.reset()
        self._succeeded_now = False
        inner_lower, inner_upper = self.workspace_lower + 0.03, self.workspace_upper - 0.03
        for _attempt in range(100):  # offsets that keep the flange well inside the box
            offset = self.np_random.uniform(-1.0, 1.0, self.arm.dof) * self.start_noise
            q = np.clip(self.home_pose + offset, self.joint_lower + 0.05, self.joint_upper - 0.05)
            self.arm.reset(q)
            p = self.arm.flange_position()
            if (p > inner_lower).all() and (p < inner_upper).all():
                break
        else:
            self.arm.reset(self.home_pose)
        self.sim.move(self._goal_body, self.target)
        self._read_state()

    def _simulate(self, u: np.ndarray) -> None:
        arm, client = self.arm, self.sim.client
        for _ in range(self.physics_substeps):
            arm.apply_torques(u)  # PyBullet clears joint torques after every step
            client.stepSimulation()
        self._read_state()
        was_met = self.task.succeeded
        self._succeeded_now = self.task.update(self._target_error()) and not was_met

    # ------------------------------------------------------------------ task
    def admissible_target(self, goal: np.ndarray) -> np.ndarray:
        """The nearest point to ``goal`` of the workspace box shrunk by ``TARGET_INSET``."""
        inset = self.TARGET_INSET
        return np.clip(goal, self.workspace_lower + inset, self.workspace_upper - inset)

    def achieved_goal(self) -> np.ndarray:
        """What the task measures: the flange position p [m]."""
        return self.ee_position.copy()

    def desired_goal(self) -> np.ndarray:
        """The admissible target t success is judged against [m]."""
        return self.target.copy()

    def goal_reward(
        self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any = None
    ) -> np.ndarray | float:
        """The goal part of the reward, dense: -||achieved - desired|| [m] over the last
        axis (any leading batch dimensions, as HER relabels goals); ``info`` is unused."""
        achieved = np.asarray(achieved_goal, dtype=float)
        desired = np.asarray(desired_goal, dtype=float)
        return -np.linalg.norm(achieved - desired, axis=-1)

    def _target_error(self) -> float:
        return float(np.linalg.norm(self.ee_position - self.target))

    # ------------------------------------------------------------------ safety contract
    def input_offset(self) -> np.ndarray:
        """Gravity compensation and joint damping, g(q) - K_d q' at the current state [N m]."""
        return self._offset.copy()

    def constraint_values(self) -> np.ndarray:
        return self.constraints.values(
            {"ee": (self.ee_position, self.ee_velocity), "joints": (self.q, self.dq)}
        )

    def safety_kinematics(self) -> dict[str, Kinematics]:
        """Kinematics of the flange (``"ee"``) and the joints (``"joints"``) in the torque.

        The same as :meth:`Kinematics.task_space` with J, J' q' and
        :meth:`Kinematics.from_joint_dynamics` with PyBullet's M(q) and C q' + g, but M is
        inverted once and the library's own arrays skip re-validation.
        """
        arm, q, dq = self.arm, self.q, self.dq
        inverse = np.linalg.inv(arm.mass_matrix(q))
        joint_drift = -(inverse @ arm.bias(q, dq))
        j_minv = self._jacobian @ inverse
        ee_drift = arm.jacobian_rate_times_velocity(q, dq) + self._jacobian @ joint_drift
        return {
            "ee": Kinematics.trusted(self.ee_position, self.ee_velocity, j_minv, ee_drift),
            "joints": Kinematics.trusted(q, dq, inverse, joint_drift),
        }

    # exact constraints: no row specs to take (SafetyFilter passes them to uncertain envs only)
    def safety_rows(self) -> ConstraintRows:  # type: ignore[override]
        """Rows of ``constraint_groups``; with ``physics_substeps`` > 1 the joint rows carry the
        rate of q'' under the held torque (:meth:`joint_jerk`), so that the sampled-time
        filter holds their conditions at both ends of the control period (Theorem 3.5 over
        Lemma 3.7's S_a, S_b; the class docstring says what that guarantees)."""
        kinematics = self.safety_kinematics()
        rows = self.constraints.linearize(kinematics)
        if self.physics_substeps == 1:  # q'' is constant over the one physics step: exact as it is
            return rows
        jerk_gain, jerk_drift = self.joint_jerk(kinematics["joints"])
        dof = self.arm.dof
        # joint rows: lower bounds (sign -1) of the 7 joints, then upper bounds, per group
        rate_a = np.zeros_like(rows.a)
        rate_b = np.zeros_like(rows.b)
        joints = slice(6, 6 + 4 * dof)
        rate_a[joints] = np.tile(np.vstack((-jerk_gain, jerk_gain)), (2, 1))
        rate_b[joints] = np.tile(np.concatenate((-jerk_drift, jerk_drift)), 2)
        rows.rate_a, rows.rate_b = rate_a, rate_b
        return rows

    def joint_jerk(self, joints: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """(R, r) with q''' = R tau + r under a held torque tau at the current state.

        Differentiating q'' = M^-1 (tau - b(q, q')) along the motion gives
        q''' = -M^-1 (M' q'' + b_q q' + b_q' q''), M' = dM/dq [q'], b_q = db/dq,
        b_q' = db/dq', affine in tau through q'' = M^-1 tau - M^-1 b. M' and b_q q' are
        central differences along q' (step 1e-4 s); b is quadratic in q', so its central
        difference in q' is exact.
        """
        arm, q, dq = self.arm, self.q, self.dq
        inverse, joint_drift = joints.input_map, joints.drift
        step = 1e-4
        mass_rate = (arm.mass_matrix(q + step * dq) - arm.mass_matrix(q - step * dq)) / (2.0 * step)
        bias_rate = (arm.bias(q + step * dq, dq) - arm.bias(q - step * dq, dq)) / (2.0 * step)
        eye = np.eye(arm.dof)
        bias_velocity = np.column_stack(
            [0.5 * (arm.bias(q, dq + e) - arm.bias(q, dq - e)) for e in eye]
        )
        coupling = mass_rate + bias_velocity
        gain = -inverse @ coupling @ inverse
        drift = -inverse @ (coupling @ joint_drift + bias_rate)
        return gain, drift

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """gamma per group in units of h^(r): -5 m/s^2 (workspace: braking from 0.5 m/s takes
        2.5 cm), -10 rad/s^2 (joint position), -5 rad/s^2 (joint velocity, its recovery
        rate). The projection is weighted by W = diag(torque_scale) (3.33), so corrections are
        measured in action units. CBF (3.71)/(3.72): mu = 10 1/s; zeta_a = 100, zeta_b = 10
        (Table 3.3's box values) for the workspace and joint position rows, which keep the
        joint position and velocity rows of one joint from conflicting, at the price of slow
        approaches to every face and joint limit (what either choice measured, and the task
        ceiling behind CBF: docs/envs.md, "Task ceilings")."""
        gamma = {"workspace": -5.0, "joint_position": -10.0, "joint_velocity": -5.0}
        defaults: dict[str, Any] = {"gamma": gamma, "weights": np.diag(self.input_scale)}
        if method == "cbf":
            defaults.update(
                mu=10.0,
                zeta_a={"workspace": 100.0, "joint_position": 100.0, "joint_velocity": 1.0},
                zeta_b={"workspace": 10.0, "joint_position": 10.0, "joint_velocity": 1.0},
            )
        return defaults

    # ------------------------------------------------------------------ Gymnasium hooks
    def _observation(self) -> np.ndarray:
        return np.concatenate(
            (
                self.q,
                self.dq,
                self.ee_position,
                self.ee_velocity,
                self.target - self.ee_position,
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
        """effort_weight mean_j min(a_j^2, 1) of a = ``policy_action`` (never the filter's
        correction)."""
        a = cast(np.ndarray, self.policy_action)  # (set at reset)
        return self.effort_weight * float(np.minimum(a * a, 1.0).mean())

    def _bonus(self) -> float:
        return self.success_bonus if self._succeeded_now else 0.0

    def _task_terminated(self) -> bool:
        return self.task.succeeded

    def _state_is_finite(self) -> bool:
        dq = self.dq
        return bool(
            np.isfinite(self.q).all()
            and np.isfinite(dq).all()
            and np.isfinite(self.ee_position).all()
            and np.abs(dq).max() <= self.MAX_JOINT_SPEED
        )

    def _sync_scene(self) -> None:
        self.sim.move(self._goal_body, self.target)

    def _render_frame(self) -> np.ndarray:
        self._sync_scene()
        return self.sim.render(target=(0.3, 0.0, 0.45), distance=1.2, yaw=30.0, pitch=-25.0)

    def _extra_info(self) -> dict[str, Any]:
        return {
            "end_effector": self.ee_position.copy(),
            "goal": self.goal.copy(),
            "distance_to_goal": float(np.linalg.norm(self.goal - self.ee_position)),
            "target": self.target.copy(),
            "distance_to_target": self._target_error(),
            "is_success": self.task.succeeded,
            "success_bonus": self._bonus(),
            "effort_penalty": self._effort_penalty(),
        }
