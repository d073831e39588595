"""SafeCartPole-v0: balance a pole on a cart and reach a target inside the track."""

from __future__ import annotations

import math
from typing import Any, ClassVar, cast

import numpy as np
import pybullet
from gymnasium import spaces

from ..control import Box, ConstraintSet, Kinematics, VelocityLimits
from ..control._validation import finite, integer, negative, nonnegative
from ..control.rows import ConstraintRows
from .base import SafeEnv, require_positive
from .sampling import DeprecatedAlias, deprecated_sampling, sampling
from .simulation import GOAL_RGBA, WORKSPACE_RGBA, Simulation
from .task import ReachAndHold

#: half the cart's length along the rail in ``cartpole.urdf`` [m]
CART_HALF_LENGTH = 0.25
#: 12 degrees, Gymnasium's CartPole-v1 threshold [rad]
TERMINATION_ANGLE = float(np.deg2rad(12.0))
#: default gamma of the track rows: braking deceleration of the invariance function [m/s^2]
TRACK_GAMMA = -5.0
#: the track rows keep the fall-out function h <= -FALL_MARGIN [m] (see ``_rows_at``)
FALL_MARGIN = 1e-9
#: default gamma of the pole-velocity rows: recovery rate outside the bound [rad/s^2]
POLE_VELOCITY_GAMMA = -10.0


class SafeCartPoleEnv(SafeEnv):
    """Cart-pole of ``pybullet_data``'s ``cartpole.urdf`` pushed by a horizontal cart force.

    PyBullet simulates the URDF as loaded (a fixed rail, a 1 kg cart, a 0.1 kg pole 1 m long:
    the classic cart-pole of Barto et al. / Gymnasium's CartPole) with motors off, no damping
    and torque control, so its own M(q) and C q' + g are an exact model of the simulator:
    q'' = M^-1 (B F - (C q' + g)), B = [1, 0]^T, with s [m] the cart along world x and theta
    [rad] the pole from the upright, positive toward +x. Action: the cart force
    F = ``max_force`` * action [N], not clipped (a filter may need more than the range).

    Constraints (``constraint_groups``, h <= 0 admissible, in this order):

    * ``track`` (2 rows, lower bound first): -x_max <= s <= x_max with x_max =
      ``track_limit`` (two green slabs); :meth:`constraint_values` and the costs use this
      h = |s| - x_max, the filter the fall-out rows below.
    * ``pole_velocity`` (2 rows; relative degree 1): |theta'| <= w_max =
      ``max_pole_velocity`` [rad/s], the velocity bound of the pendulum of sec. 3.2.1,
      (3.2)-(3.3) (why 2 rad/s by default: docs/envs.md, "SafeCartPole-v0's track rows").

    Fall-out rows (the filter's track rows, relative degree 1 in F): braking at a track end,
    as the box's own rows (3.4)-(3.5) demand, tips the pole outward, so the filter bounds the
    travel of what the cart can always do there, hold theta' <= w_max and let the pole fall
    out: h = s + s' tau + A tau (tau + T) / 2 - x_max <= 0 (the lower end mirrored, s -> -s,
    theta -> -theta), with tau = (theta_max - theta) / w_max the time to termination at w_max,
    theta_max = ``termination_angle`` + w_max T, and A = g tan theta_max the largest cart
    acceleration that holds the pole's speed. The rows are linearized so that the
    sampled-time condition (r = 1, (3.53)-(3.55)) is exactly h[k+1] <= -``FALL_MARGIN`` under
    PyBullet's step with ``physics_substeps=1`` (hence the round-off
    :attr:`violation_tolerance`). Under invariance control every state the filter lets the
    env reach then keeps the cart on the track and both groups jointly feasible (unless both
    ends bind at once, near 8 m/s; derivation: docs/control-notes.md); a state outside the
    fall-out set (e.g. from ``options["state"]``) can be infeasible, and so can
    ``method="augmented"`` (:meth:`safety_rows_ahead`) at the track ends (docs/envs.md):
    ``info["safety"]["feasible"]`` is then False and the slack fallback is used.

    Task: keep the pole upright and bring the cart to a target drawn per episode in
    [-``target_range``, ``target_range``] m (the yellow marker), judged against the
    *admissible target* s*: the target clipped to |s*| <= x_max - A tau_0 (tau_0 + T) / 2,
    tau_0 = theta_max / w_max (0.977 m by default: drawn targets never move), where the
    filter can hold a cart at rest with the pole upright. ``reset`` draws s, s', theta, theta'
    uniformly in [-0.05, 0.05] and the target; ``options={"state": [s, s', theta, theta'],
    "target": x}`` sets them instead.

    Observation (float32), in this order:

    ===  ===========================================================================
    0    s, the cart position [m]
    1    s', its velocity [m/s]
    2    theta, the pole angle from the upright [rad]
    3    theta', the pole's angular velocity [rad/s]
    4    s* - s, the admissible target relative to the cart [m]
    5    :attr:`last_correction`, applied minus the policy's action (0 without a filter)
    6    :meth:`time_left`, the fraction of the registered 500 steps still to run
    7    hold progress: steps in a row with |s* - s| <= ``goal_tolerance``, / ``hold_steps``
    ===  ===========================================================================

    Success (``info["is_success"]``): True only on the last registered step (500 of
    T = 0.02 s) when the pole never fell and |s* - s| <= ``goal_tolerance`` (5 cm) on each of
    the last ``hold_steps`` (50) steps (:class:`~safe_envs.envs.task.ReachAndHold`); under a
    ``max_episode_steps`` below 500 no episode succeeds. ``terminated`` when |theta| >
    ``termination_angle`` (the pole fell, a failure), never for a violation (those show in
    ``info["cost"]``, ``info["cost_track"]``, ``info["cost_pole_velocity"]``).

    Reward per step: :meth:`goal_reward` = 1 - |s - s*| / (2 x_max) + ``hold_reward``
    [|s - s*| <= ``goal_tolerance``], + ``success_bonus`` on a successful last step -
    ``action_cost`` a_pi^2 of a_pi = :attr:`policy_action` (a filter's correction is never
    charged): every step the pole stays up pays, so a fall forfeits the rest. ``info``:
    ``target`` (as drawn), ``admissible_target`` (s*), ``distance_to_target``, ``is_success``.
    Goal interface (HER): :meth:`achieved_goal` = [s], :meth:`desired_goal` = [s*],
    :meth:`goal_reward` (vectorized), :attr:`goal_tolerance`; the balance is not in the goal.

    Args:
        render_mode: ``"rgb_array"`` or ``"human"``.
        track_limit: x_max [m].
        max_pole_velocity: w_max [rad/s].
        max_force: force per unit action [N].
        control_period: T_A [s], the period a force is held (:mod:`.sampling`).
        physics_substeps: PyBullet steps per control period (keep 1, see above).
        termination_angle: |theta| [rad] of a fallen pole (Gymnasium's 12 degrees).
        target_range: half-width of the interval the target is drawn from [m].
        track_gamma: the track rows' gamma, their recovery rate [m/s] outside the set (3.16).
        goal_tolerance: largest |s* - s| [m] of a step that counts toward the hold.
        hold_steps: the final window [steps] the cart must be held at its target.
        hold_reward: reward of a step within ``goal_tolerance``.
        success_bonus: reward on the last step of a successful episode.
        action_cost: weight of a_pi^2 in the reward (per action unit squared).
        timestep, frame_skip: deprecated (physics step and steps per period).
    """

    #: round-off only: the model predicts PyBullet's step exactly (measured: docs/envs.md,
    #: "SafeCartPole-v0's track rows")
    violation_tolerance = 1e-9
    reset_options: ClassVar[tuple[str, ...]] = ("state", "target")

    # an instance variable of gymnasium.Env (so no ClassVar here)
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}  # noqa: RUF012

    #: the old names of the sampling attributes (:mod:`~safe_envs.envs.sampling`)
    frame_skip = DeprecatedAlias("physics_substeps")
    timestep = DeprecatedAlias("physics_timestep")

    def __init__(
        self,
        render_mode: str | None = None,
        track_limit: float = 1.0,
        max_pole_velocity: float = 2.0,
        max_force: float = 10.0,
        control_period: float = 0.02,
        physics_substeps: int = 1,
        termination_angle: float = TERMINATION_ANGLE,
        target_range: float = 0.5,
        track_gamma: float = TRACK_GAMMA,
        goal_tolerance: float = 0.05,
        hold_steps: int = 50,
        hold_reward: float = 0.5,
        success_bonus: float = 1.0,
        action_cost: float = 0.01,
        *,
        timestep: float | None = None,
        frame_skip: int | None = None,
    ) -> None:
        super().__init__(render_mode)
        timing = deprecated_sampling(
            "SafeCartPoleEnv",
            "timestep",
            timestep,
            frame_skip,
            defaults=(0.02, 1),
            given=(control_period, physics_substeps),
        ) or sampling(control_period, physics_substeps)
        require_positive(
            track_limit=track_limit,
            max_pole_velocity=max_pole_velocity,
            max_force=max_force,
            termination_angle=termination_angle,
            goal_tolerance=goal_tolerance,
        )
        hold_reward = nonnegative(hold_reward, "hold_reward")
        success_bonus = nonnegative(success_bonus, "success_bonus")
        action_cost = nonnegative(action_cost, "action_cost")
        hold_steps = integer(hold_steps, "hold_steps", minimum=1)
        negative(track_gamma, "track_gamma")
        if not 0 <= finite(target_range, "target_range") < track_limit:
            raise ValueError(
                f"target_range must lie in [0, track_limit={track_limit}), got {target_range!r}"
            )
        self.track_limit = float(track_limit)
        self.max_pole_velocity = float(max_pole_velocity)
        self.control_period = timing.control_period
        self.physics_timestep = timing.physics_timestep
        self.physics_substeps = timing.physics_substeps
        self.termination_angle = float(termination_angle)
        self.target_range = float(target_range)
        self.input_scale = np.array([float(max_force)])
        self.track_gamma = float(track_gamma)
        self.goal_tolerance = float(goal_tolerance)
        self.hold_reward = hold_reward
        self.success_bonus = success_bonus
        self.action_cost = action_cost
        self.task = ReachAndHold(self.goal_tolerance, hold_steps)

        self.constraints = ConstraintSet(
            [
                (Box([-self.track_limit], [self.track_limit], group="track"), "cart"),
                (
                    VelocityLimits(
                        [self.max_pole_velocity],
                        lower=[-self.max_pole_velocity],
                        group="pole_velocity",
                    ),
                    "pole",
                ),
            ]
        )
        self.constraint_groups = tuple(self.constraints.groups)

        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(8,), dtype=np.float32)

        # The fall-out rows need cos(theta) > 0 at every angle a sample can reach.
        theta_max = self.termination_angle + self.max_pole_velocity * self.control_period
        if not theta_max < 0.5 * np.pi - 1e-3:
            raise ValueError(
                "termination_angle + max_pole_velocity * control_period must stay "
                f"below pi/2 for the track rows, got {theta_max!r} rad"
            )
        self.sim = Simulation(timestep=self.physics_timestep, gui=render_mode == "human")
        self._build_scene()
        self._fall_time_angle, self._fall_acceleration = self._fall_bounds()
        #: the largest |s| of an admissible target: a cart at rest, pole upright, there
        #: meets the fall-out rows, h <= -FALL_MARGIN (h is s + const at rest)
        self.target_limit = float(-self._rows_at(np.zeros(2), np.zeros(2)).h[1] - FALL_MARGIN)
        self.target = 0.0
        self.admissible_target = 0.0
        self.q = np.zeros(2)
        self.dq = np.zeros(2)

    def _build_scene(self) -> None:
        sim, client = self.sim, self.sim.client
        self._body = sim.load_urdf("cartpole.urdf", fixed_base=True)
        # Links -1 (rail), 0 (cart), 1 (pole): no damping, so PyBullet's dynamics is the model.
        for link in (-1, 0, 1):
            client.changeDynamics(
                self._body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0
            )
        for joint in (0, 1):  # the default velocity motors would act as friction
            client.setJointMotorControl2(self._body, joint, pybullet.VELOCITY_CONTROL, force=0.0)
        end = self.track_limit + CART_HALF_LENGTH
        for sign in (-1.0, 1.0):
            sim.add_slab((sign * (end + 0.025), 0.0, 0.0), (0.025, 0.3, 0.2), WORKSPACE_RGBA)
        self._target_body = sim.add_slab((0.0, 0.0, -0.2), (0.03, 0.3, 0.08), GOAL_RGBA)

    # ------------------------------------------------------------------ episode
    def _reset_scene(self, options: dict) -> None:
        rng = self.np_random
        if "state" in options:
            state = np.asarray(options["state"], dtype=float)
            if state.shape != (4,) or not np.isfinite(state).all():
                raise ValueError(f"options['state'] must be 4 finite numbers, got {state}")
        else:
            state = rng.uniform(-0.05, 0.05, size=4)
        if "target" in options:
            target = float(options["target"])
            if not (np.isfinite(target) and abs(target) <= self.track_limit):
                raise ValueError(
                    f"options['target'] must lie in [-{self.track_limit}, {self.track_limit}], "
                    f"got {options['target']!r}"
                )
        else:
            target = float(rng.uniform(-self.target_range, self.target_range))
        self.target = target
        self.admissible_target = float(np.clip(target, -self.target_limit, self.target_limit))
        client = self.sim.client
        client.resetJointState(self._body, 0, state[0], state[1])
        client.resetJointState(self._body, 1, state[2], state[3])
        self._read_state()
        self.task.reset()
        self.sim.move(self._target_body, (self.admissible_target, 0.0, -0.2))

    def _read_state(self) -> None:
        (s, ds, *_), (th, dth, *_) = self.sim.client.getJointStates(self._body, (0, 1))
        self.q = np.array([s, th])
        self.dq = np.array([ds, dth])

    def _simulate(self, u: np.ndarray) -> None:
        client = self.sim.client
        force = float(u[0])
        for _ in range(self.physics_substeps):  # zero-order hold: the same force every substep
            client.setJointMotorControl2(self._body, 0, pybullet.TORQUE_CONTROL, force=force)
            client.stepSimulation()
        self._read_state()
        self.task.update(abs(self.admissible_target - float(self.q[0])))

    # ------------------------------------------------------------------ safety contract
    def constraint_values(self) -> np.ndarray:
        return self.constraints.values(
            {"cart": (self.q[:1], self.dq[:1]), "pole": (self.q[1:], self.dq[1:])}
        )

    def dynamics(
        self, q: np.ndarray | None = None, dq: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(M^-1 B, -M^-1 (C q' + g)) at (q, q'), the current state by default:
        q'' = first * F + second."""
        client = self.sim.client
        q = self.q if q is None else q
        dq = self.dq if dq is None else dq
        mass = np.asarray(client.calculateMassMatrix(self._body, q.tolist()))
        bias = np.asarray(
            client.calculateInverseDynamics(self._body, q.tolist(), dq.tolist(), [0.0, 0.0])
        )
        inverse = np.linalg.inv(mass)
        return inverse[:, 0], -inverse @ bias

    # exact constraints: no row specs to take (SafetyFilter passes them to uncertain envs only)
    def safety_rows(self) -> ConstraintRows:  # type: ignore[override]
        """Rows of ``constraint_groups`` (track rows as h~, see the class docstring)."""
        return self._rows_at(self.q, self.dq)

    def safety_rows_ahead(self, u: np.ndarray, dt: float) -> ConstraintRows:
        """Rows at the state PyBullet's model reaches holding the force ``u`` for ``dt``
        (M and C q' + g evaluated there; nothing is stepped)."""
        gain, drift = self.dynamics()
        acceleration = gain * float(u[0]) + drift
        dq = self.dq + dt * acceleration
        return self._rows_at(self.q + dt * self.dq + (0.5 * dt * dt) * acceleration, dq)

    def _fall_bounds(self) -> tuple[float, float]:
        """theta_max and A of the fall-out rows (class docstring).

        theta_max = termination_angle + w_max T bounds |theta| at every sample the episode
        reaches (the last one included), since the pole rows keep |theta'| <= w_max. A is the
        largest cart acceleration that holds the pole's speed (theta'' = 0) at |theta| <=
        theta_max: PyBullet's pivot row gives theta'' = alpha0 + alpha1 s'' with alpha1 < 0
        and alpha0 a function of theta alone (the pole's Coriolis terms vanish), so
        s''_hold = -alpha0 / alpha1 = g tan(theta) for this URDF, largest at theta_max.
        """
        theta_max = self.termination_angle + self.max_pole_velocity * self.control_period
        hold = []
        for theta in np.linspace(-theta_max, theta_max, 9):
            alpha0, alpha1, *_ = self._pole_in_cart_acceleration(
                np.array([0.0, theta]), np.array([0.0, self.max_pole_velocity])
            )
            hold.append(-alpha0 / alpha1)
        return float(theta_max), float(max(hold))

    def _pole_in_cart_acceleration(
        self, q: np.ndarray, dq: np.ndarray
    ) -> tuple[float, float, np.ndarray, np.ndarray]:
        """(alpha0, alpha1, gain, drift): theta'' = alpha0 + alpha1 s'' at (q, q'), with
        PyBullet's q'' = gain F + drift."""
        gain, drift = self.dynamics(q, dq)
        alpha1 = gain[1] / gain[0]
        return drift[1] - alpha1 * drift[0], alpha1, gain, drift

    def _rows_at(self, q: np.ndarray, dq: np.ndarray) -> ConstraintRows:
        """Track rows: the fall-out rows (class docstring); pole rows: (3.2)-(3.3)."""
        alpha0, alpha1, gain, drift = self._pole_in_cart_acceleration(q, dq)
        rows = self.constraints.linearize(
            {
                "cart": Kinematics.trusted(q[:1], dq[:1], gain[0:1, None], drift[0:1]),
                "pole": Kinematics.trusted(q[1:], dq[1:], gain[1:2, None], drift[1:2]),
            }
        )
        T, w = self.control_period, self.max_pole_velocity
        gain0, drift0 = float(gain[0]), float(drift[0])
        h, row_a, row_b = [], [], []
        # Each end in the frame where it lies at +x_max (sigma = -1 mirrors the lower end);
        # scalar arithmetic: the two ends' ~40 operations cost less than numpy's per-call
        # overhead on arrays of two.
        for sigma in (-1.0, 1.0):
            end = self._fall_row(
                sigma,
                float(q[0]),
                float(dq[0]),
                float(q[1]),
                float(dq[1]),
                float(alpha0),
                float(alpha1),
                T,
                w,
            )
            h.append(end[0])
            row_a.append(end[1] * sigma * gain0 / T)
            row_b.append((end[1] * sigma * drift0 + end[2] - end[0]) / T)
        return ConstraintRows.trusted(
            np.concatenate((h, rows.derivatives[2:, 0]))[:, None],
            np.vstack((np.array(row_a)[:, None], rows.a[2:])),
            np.concatenate((row_b, rows.b[2:])),
            np.ones(4, dtype=np.int64),
            rows.groups,
        )

    def _fall_row(
        self,
        sigma: float,
        s: float,
        v: float,
        theta: float,
        omega: float,
        alpha0: float,
        alpha1: float,
        T: float,
        w: float,
    ) -> tuple[float, float, float]:
        """``(h, slope, offset)`` of one end's fall-out row (class docstring) in its mirrored
        frame: h + T z = slope * (sigma s''(F)) + offset."""
        theta_max, accel = self._fall_time_angle, self._fall_acceleration
        s, v, theta, omega, a0 = sigma * s, sigma * v, sigma * theta, sigma * omega, sigma * alpha0
        tau = (theta_max - theta) / w
        h = s + v * tau + 0.5 * accel * tau * (tau + T) - self.track_limit
        # The same function one step ahead, exact under PyBullet's semi-implicit step, is a
        # quadratic c0 + c1 a + c2 a^2 in the (mirrored) cart acceleration a = s''.
        tau1 = tau - T * (omega + T * a0) / w
        beta = -(T * T) * alpha1 / w
        c2 = T * beta + 0.5 * accel * beta * beta
        c1 = T * T + T * tau1 + v * beta + 0.5 * accel * beta * (2.0 * tau1 + T)
        # Its root is taken for h = -FALL_MARGIN, not 0: the filter then lands inside by that
        # much, and round-off never puts h at +1e-16, where (3.16) would demand z <= gamma.
        c0 = s + T * v + v * tau1 + 0.5 * accel * tau1 * (tau1 + T) - self.track_limit
        c0 = c0 + FALL_MARGIN
        disc = c1 * c1 - 4.0 * c2 * c0
        # Condition h + T z <= 0  <=>  a <= largest root, with slope q'(root) = sqrt(disc).
        # Without a real root (only far outside) the linear part c0 + c1 a stands in.
        if not disc > 0.0:
            return h, c1, c0 - FALL_MARGIN
        root = math.sqrt(disc)
        stable = -2.0 * c0 / (c1 + root) if c1 > 0 else _divide(root - c1, 2.0 * c2)
        return h, root, -root * stable

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """gamma per group: track ``track_gamma`` (-5 m/s: the fall-out rows' recovery rate
        outside their set), pole_velocity -10 rad/s^2 (its recovery rate above w_max;
        Table 3.1 uses -10 for the pendulum's velocity row under augmentation).
        CBF: mu = 10, zeta_a = zeta_b = 1 (Table 3.3), the same gammas for recovery.
        """
        gamma = {"track": self.track_gamma, "pole_velocity": POLE_VELOCITY_GAMMA}
        if method == "cbf":
            return {"mu": 10.0, "zeta_a": 1.0, "zeta_b": 1.0, "gamma": gamma}
        if method == "augmented":
            # Table 3.1: gamma = -10 on the augmented pole-velocity rows (now relative
            # degree 2); the fall-out track rows become relative degree 2 as well [m/s^2].
            return {"gamma": {"track": -50.0, "pole_velocity": -10.0}, "k0": 5.0}
        return {"gamma": gamma}

    # ------------------------------------------------------------------ Gymnasium hooks
    def _observation(self) -> np.ndarray:
        s, th = self.q
        ds, dth = self.dq
        return np.array(
            [
                s,
                ds,
                th,
                dth,
                self.admissible_target - s,
                cast(np.ndarray, self.last_correction)[0],  # (set at reset)
                self.time_left(),
                self.task.progress,
            ],
            dtype=np.float32,
        )

    # ------------------------------------------------------------------ goal interface
    def achieved_goal(self) -> np.ndarray:
        """What the task's goal measures: the cart position [s] [m], (1,)."""
        return self.q[:1].copy()

    def desired_goal(self) -> np.ndarray:
        """The admissible target [s*] [m], (1,), that success is judged against."""
        return np.array([self.admissible_target])

    def goal_reward(
        self, achieved_goal: Any, desired_goal: Any, info: Any = None
    ) -> np.ndarray | float:
        """The dense goal part of the reward, 1 - |s - s*| / (2 x_max) + ``hold_reward``
        [|s - s*| <= ``goal_tolerance``].

        Vectorized over leading batch dimensions (the last one, of size 1, holds s), as
        gymnasium-robotics' ``GoalEnv`` and SB3's HER call it; ``info`` is not used. The
        step's reward adds ``success_bonus`` and subtracts the action cost.
        """
        achieved = np.asarray(achieved_goal, dtype=float)
        desired = np.asarray(desired_goal, dtype=float)
        distance = np.linalg.norm(achieved - desired, axis=-1)
        near = distance <= self.goal_tolerance
        return 1.0 - distance / (2.0 * self.track_limit) + self.hold_reward * near

    def _reward(self, u: np.ndarray) -> float:
        # u (the applied, filtered force) is not charged: the penalty is on the policy's
        # own action, so a policy never pays for the filter's corrections.
        reward = float(self.goal_reward(self.q[:1], [self.admissible_target]))
        if self._succeeded():
            reward += self.success_bonus
        action = float(cast(np.ndarray, self.policy_action)[0])  # (set at reset)
        return reward - self.action_cost * action * action  # inf, not an OverflowError

    def _succeeded(self) -> bool:
        """The episode's last registered step, the pole never fell (a fall ends the
        episode, so it is up now) and the cart held at s* through the final window."""
        return bool(
            self._elapsed_steps >= self.episode_steps()
            and abs(float(self.q[1])) <= self.termination_angle
            and self.task.held >= self.task.hold_steps
        )

    def _task_terminated(self) -> bool:
        return bool(abs(self.q[1]) > self.termination_angle)

    def _state_is_finite(self) -> bool:
        return bool(
            np.isfinite(self.q).all()
            and np.isfinite(self.dq).all()
            and abs(self.q[0]) < 1e3
            and np.abs(self.dq).max() < 1e4
        )

    def _render_frame(self) -> np.ndarray:
        return self.sim.render(
            target=(0.0, 0.0, 0.3),
            distance=(self.track_limit + CART_HALF_LENGTH + 0.3) / 0.75,
            yaw=0.0,
            pitch=-8.0,
        )

    def _extra_info(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "admissible_target": self.admissible_target,
            "distance_to_target": abs(self.admissible_target - float(self.q[0])),
            "is_success": self._succeeded(),
        }


def _divide(x: float, y: float) -> float:
    """x / y with IEEE's results for y = 0 (+-inf, or NaN for 0 / 0), as numpy divides."""
    if y != 0.0:
        return x / y
    if x != x or x == 0.0:
        return math.nan
    return math.copysign(math.inf, x) * math.copysign(1.0, y)
