"""Nominal (task) controllers of the thesis as policies: PD, impedance and balance laws.

Each controller is the "nominal control" u_no of sec. 2.3 for one env: it is designed for the
task alone, without the constraints (a safety filter adds those), and it computes the env's
physical input u and returns the normalized action ``(u - input_offset) / input_scale``, the
action that makes the env apply u (``env.unwrapped.input_to_action(u)`` semantics). Actions
are *not* clipped to the action space, as the envs apply them as given.

The controllers work from the observation alone (the layouts in each env's docstring), so one
policy serves a single env, a batch of observations from a vectorized env (subprocesses
included) or every agent of a multi-agent env (parameter sharing). Constants (gains, masses,
force scales, the workspace box, the cart-pole's linearized model) are read from the env once,
when :func:`nominal_policy` builds the controller.

================================  =============================  ==========================
env                               controller                     gains (source)
================================  =============================  ==========================
``safe_envs/SafeReach-v0``        :class:`ReachImpedance`        Table 3.3 (CBF stiffness)
``safe_envs/SafeReachTorque-v0``  :class:`ReachTorqueImpedance`  Table 3.3 (CBF stiffness)
``safe_envs/SafeCartPole-v0``     :class:`CartPoleBalance`       discrete LQR, see class
``safe_envs/SafePointMass-v0``    :class:`PointMassPD`           chosen here, see class
``swarm_v0`` (goal scenarios)     :class:`SwarmPD`               Table 5.1 (env attributes)
``swarm_v0`` (trap, corners)      :class:`SwarmPush`             Table 5.2 (the layout)
``dual_arm_v0``                   :class:`DualArmImpedance`      Table 5.3 (env attributes)
================================  =============================  ==========================

Usage::

    policy = nominal_policy(env)               # env: gym env or ParallelEnv, wrapped or not
    action, _ = policy.predict(obs)            # SB3's signature
    actions = {a: policy(obs[a]) for a in obs}  # multi-agent, parameter-shared
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, overload

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..envs.cart_pole import SafeCartPoleEnv
    from ..envs.iiwa import IiwaArm
    from ..envs.point_mass import SafePointMassEnv
    from ..envs.reach import SafeReachEnv
    from ..envs.reach_torque import SafeReachTorqueEnv
    from ..envs.simulation import Simulation
    from ..multiagent.dual_arm_v0 import DualArmParallelEnv
    from ..multiagent.swarm_v0 import SwarmParallelEnv

#: actions: one array, or one per agent
Actions = np.ndarray | dict[str, np.ndarray]

__all__ = [
    "CartPoleBalance",
    "DualArmImpedance",
    "NominalPolicy",
    "PointMassPD",
    "ReachImpedance",
    "ReachTorqueImpedance",
    "SwarmPD",
    "SwarmPush",
    "nominal_policy",
]

SUPPORTED = (
    "safe_envs/SafeReach-v0, safe_envs/SafeReachTorque-v0, safe_envs/SafeCartPole-v0, "
    "safe_envs/SafePointMass-v0, safe_envs.multiagent.swarm_v0, safe_envs.multiagent.dual_arm_v0"
)


class NominalPolicy:
    """Base: maps observations to normalized actions; subclasses implement :meth:`_actions`.

    Attributes:
        name: short name of the control law (``"impedance"``, ``"pd"``, ``"balance"``, ...).
        observation_dim: length of one observation.
        action_dim: length of one action.
    """

    name: str = "nominal"
    observation_dim: int
    action_dim: int

    def predict(
        self,
        observation: ArrayLike | Mapping[str, ArrayLike],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Actions, None]:
        """The actions for ``observation``, with stable-baselines3's ``predict`` signature.

        Args:
            observation: one observation ``(observation_dim,)``, a batch
                ``(n, observation_dim)`` (a vectorized env's, or several agents' stacked), or
                a mapping agent -> observation (then a mapping agent -> action comes back).
            state, episode_start, deterministic: ignored (the laws are static and
                deterministic); accepted so the policy stands in for an SB3 model.

        Returns:
            ``(action, None)``: ``(action_dim,)`` or ``(n, action_dim)`` float32, not clipped.
        """
        if isinstance(observation, Mapping):
            names = list(observation)
            if not names:
                return {}, None
            batch = np.stack([np.asarray(observation[a], dtype=float) for a in names])
            actions = self._batch(batch)
            return {a: actions[i] for i, a in enumerate(names)}, None
        obs = np.asarray(observation, dtype=float)
        if obs.ndim == 1:
            return self._batch(obs[None, :])[0], None
        if obs.ndim == 2:
            return self._batch(obs), None
        raise ValueError(
            f"{type(self).__name__}: observation must be (obs_dim,) or (n, obs_dim) with "
            f"obs_dim={self.observation_dim}, got shape {obs.shape}"
        )

    @overload
    def __call__(self, observation: Mapping[str, ArrayLike]) -> dict[str, np.ndarray]: ...

    @overload
    def __call__(self, observation: ArrayLike) -> np.ndarray: ...

    def __call__(self, observation: ArrayLike | Mapping[str, ArrayLike]) -> Actions:
        """The action(s) for ``observation``: ``predict(observation)[0]``."""
        return self.predict(observation)[0]

    def close(self) -> None:
        """Release what the controller holds (nothing, unless a subclass says otherwise)."""

    def _batch(self, obs: np.ndarray) -> np.ndarray:
        if obs.shape[1] != self.observation_dim:
            raise ValueError(
                f"{type(self).__name__}: observations must have {self.observation_dim} entries "
                f"(the env's observation layout), got shape {obs.shape}"
            )
        if not np.isfinite(obs).all():
            raise ValueError(f"{type(self).__name__}: observation contains NaN or inf")
        return np.asarray(self._actions(obs), dtype=np.float32)

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        """``(n, action_dim)`` actions for ``(n, observation_dim)`` float64 observations."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def _admissible(goal: np.ndarray, lower: np.ndarray, upper: np.ndarray, inset: float) -> np.ndarray:
    """``goal`` (rows) projected onto the box [lower + inset, upper - inset]."""
    inner_lower, inner_upper = lower + inset, upper - inset
    centre = 0.5 * (lower + upper)
    # a box thinner than 2 inset: its centre plane
    inner_lower, inner_upper = np.minimum(inner_lower, centre), np.maximum(inner_upper, centre)
    return np.clip(goal, inner_lower, inner_upper)


# ---------------------------------------------------------------------- single-agent
class ReachImpedance(NominalPolicy):
    """Impedance control of SafeReach's virtual mass toward the goal, (2.24) / (3.75).

    The input of the virtual mass M_p p_des'' = u is (3.75) with the misprint corrected
    (reference first): u = f_ext + M_p p_ref'' + D_p (p_ref' - p_des') + K_p (p_ref - p_des),
    with a goal at rest as the reference (p_ref' = p_ref'' = 0). The env's ``action_to_input``
    already adds the measured push f_ext (its ``input_offset``), so the action is
    (K_p (p_ref - p_des) - D_p p_des') / ``max_force``. From the observation: p_des = obs[0:3],
    p_des' = obs[3:6], p_ref = p + (t - p) = obs[6:9] + obs[9:12], the env's admissible
    target t (the goal moved 1 cm inside the box, which the hand keeps clear of): the law
    aims at what the env's success is judged against.

    Gains: Table 3.3, K_p = 200 N/m (its CBF value; the invariance value 600 N/m gives a
    damping ratio of 0.52 with D_p = 80 N s/m and M_p = 10 kg, this one 0.89) and
    D_p = 80 N s/m. The env's M_p (Table 3.3: 10 kg) sets the dynamics, not the law.

    Args:
        env: the unwrapped :class:`~safe_envs.envs.reach.SafeReachEnv`.
        stiffness: K_p [N/m]. damping: D_p [N s/m].
        project_goal: also project the observed target onto the workspace box shrunk by
            ``inset`` (a no-op for the env's own target, which lies 1 cm inside; it keeps an
            observation of other origin, e.g. a relabelled goal, from driving p_des out of
            the box). False: the observed target as it is.
        inset: the projection keeps this far inside the box [m], so the slightly
            under-damped approach (damping ratio 0.89) does not overshoot a face (measured
            without pushes over 12 seeds: 0.35 mm beyond it with no inset, admissible with
            2 mm).
    """

    name = "impedance"
    observation_dim = 26
    action_dim = 3

    def __init__(
        self,
        env: SafeReachEnv,
        stiffness: float = 200.0,
        damping: float = 80.0,
        project_goal: bool = True,
        inset: float = 0.002,
    ) -> None:
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.input_scale = np.asarray(env.input_scale, dtype=float).copy()
        self.lower = np.asarray(env.workspace.lower, dtype=float).copy()
        self.upper = np.asarray(env.workspace.upper, dtype=float).copy()
        self.project_goal = bool(project_goal)
        self.inset = float(inset)

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        desired, velocity = obs[:, 0:3], obs[:, 3:6]
        goal = obs[:, 6:9] + obs[:, 9:12]
        if self.project_goal:
            goal = _admissible(goal, self.lower, self.upper, self.inset)
        force = self.stiffness * (goal - desired) - self.damping * velocity
        return force / self.input_scale


class ReachTorqueImpedance(NominalPolicy):
    """Cartesian impedance control (2.24) of SafeReachTorque's flange toward the goal.

    tau_no = J(q)^T (K_p (p_ref - p) - D_p p') + C(q, q') q' + g(q) (2.24) with a goal at rest
    (p_ref' = p_ref'' = 0) and no external force. The env's ``input_offset`` is
    g(q) - K_d q' (gravity compensation and its joint damping), so the action is
    (J^T (K_p (p_ref - p) - D_p p') + C q') / ``torque_scale``: the env adds g, and its joint
    damping K_d q' stays on top of (2.24) -- it damps the 4-dimensional null space of the
    7-DoF arm, which the Cartesian law leaves free.

    p_ref = p + (t - p) = obs[14:17] + obs[20:23] is the env's admissible target t (the goal
    moved 1 cm inside the box). J(q) and C(q, q') q' are not in the observation (q =
    obs[0:7], q' = obs[7:14], p = obs[14:17], p' = obs[17:20]): the controller computes them
    from q, q' with its *own* PyBullet model of the same URDF (a DIRECT client, about 28 MB,
    opened on first use, released by :meth:`close`; pickling drops it and the copy opens its
    own; an unclosed one is released with the controller, as PyBullet's client disconnects
    when collected), so it needs no access to the env and runs in vectorized or subprocess
    envs.
    C q' = (inverse dynamics at (q, q', 0)) - g(q).

    Gains: Table 3.3's K_p = 200 N/m (CBF value) and D_p = 80 N s/m, as
    :class:`ReachImpedance`. With the env's joint damping the flange ends within 1 cm of the
    goal projected onto the box after the 3 s episode, without overshooting a face (measured
    before the env ended episodes on success: 7 random goals and 3 outside box corners or
    faces, at most 8.3 mm; K_p = 100, D_p = 20 left up to 1.5 cm).
    It is the law alone, blind to the constraints: the light wrist joints turn at up to
    ~3.4 rad/s, above the env's 1 rad/s bound, which is a safety filter's to enforce (a
    variant that limits the commanded flange speed to 0.2 m/s kept them near 1 rad/s but
    was too slow for the episode: up to 5.5 cm off at its end).

    Args:
        env: the unwrapped :class:`~safe_envs.envs.reach_torque.SafeReachTorqueEnv`.
        stiffness: K_p [N/m]. damping: D_p [N s/m].
        project_goal, inset: as :class:`ReachImpedance` (the env's own box; no inset is
            needed, the joint damping leaves no overshoot).
        coriolis: include C(q, q') q' (2.24); False leaves it out (cheaper, slightly less
            exact in fast motions).
    """

    name = "impedance"
    observation_dim = 32
    action_dim = 7

    def __init__(
        self,
        env: SafeReachTorqueEnv,
        stiffness: float = 200.0,
        damping: float = 80.0,
        project_goal: bool = True,
        inset: float = 0.0,
        coriolis: bool = True,
    ) -> None:
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.input_scale = np.asarray(env.input_scale, dtype=float).copy()
        self.lower = np.asarray(env.workspace_lower, dtype=float).copy()
        self.upper = np.asarray(env.workspace_upper, dtype=float).copy()
        self.project_goal = bool(project_goal)
        self.inset = float(inset)
        self.coriolis = bool(coriolis)
        self._timestep = float(env.physics_timestep)
        self._model: tuple[Simulation, IiwaArm] | None = None

    def _arm(self) -> IiwaArm:
        """The controller's own model of the iiwa (opened on first use)."""
        if self._model is None:
            from ..envs.iiwa import IiwaArm
            from ..envs.simulation import Simulation

            sim = Simulation(timestep=self._timestep)
            self._model = (sim, IiwaArm(sim, torque_control=True))
        return self._model[1]

    def close(self) -> None:
        """Disconnect the controller's own PyBullet client (it reopens on the next call)."""
        if self._model is not None:
            self._model[0].close()
            self._model = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_model"] = None  # a PyBullet client does not travel; the copy opens its own
        return state

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        arm = self._arm()
        goal = obs[:, 14:17] + obs[:, 20:23]
        if self.project_goal:
            goal = _admissible(goal, self.lower, self.upper, self.inset)
        force = self.stiffness * (goal - obs[:, 14:17]) - self.damping * obs[:, 17:20]
        out = np.empty((obs.shape[0], self.action_dim))
        for k in range(obs.shape[0]):
            q, dq = obs[k, 0:7], obs[k, 7:14]
            tau = arm.jacobian(q).T @ force[k]
            if self.coriolis:
                tau += arm.bias(q, dq) - arm.gravity(q)
            out[k] = tau / self.input_scale
        return out


class CartPoleBalance(NominalPolicy):
    """Balance the pole and bring the cart to the target: discrete LQR state feedback.

    F = -K_lqr [s - target, s', theta, theta']^T: a PD law on the pole angle together with a
    slower PD law on the cart position toward the target (the cascade's gains come out of one
    Riccati equation). The model is the env's own: PyBullet's q'' = M^-1 (B F - (C q' + g))
    (``env.dynamics``) linearized at the upright at rest by central differences, discretized
    with the zero-order hold over the control period T; K_lqr solves the discrete algebraic
    Riccati equation with Q = diag(``weights``), R = ``force_weight``. From the observation:
    s = obs[0], s' = obs[1], theta = obs[2], theta' = obs[3], target - s = obs[4] (the
    env's admissible target s*).

    Default weights (chosen here, the thesis has no cart-pole): Q = diag(1, 1, 10, 1)
    [1/m^2, s^2/m^2, 1/rad^2, s^2/rad^2], R = 0.1 1/N^2: for the default env the gains are
    about [-2.8 N/m, -5.2 N s/m, -45 N/rad, -11.7 N s/rad] (F = -K_lqr x: the cart is pushed
    toward where the pole leans); over 20 seeds the cart is within 1 cm of the target after
    5 s, |theta'| stays below 0.26 rad/s (the bound is 2 rad/s) and |F| below 3.6 N. The
    Table 3.1 pendulum PD (k_P = 10 N, k_D = 1 N s) is for a 0.2 m pole and leaves the cart
    free, so it does not fit.
    No swing-up term: the env starts within 0.05 rad of the upright and ends the episode
    beyond ``termination_angle`` (12 degrees), so the pole is never far from upright.

    Args:
        env: the unwrapped :class:`~safe_envs.envs.cart_pole.SafeCartPoleEnv`.
        weights: the diagonal of Q for [s - target, s', theta, theta'].
        force_weight: R.
    """

    name = "balance"
    action_dim = 1

    def __init__(
        self,
        env: SafeCartPoleEnv,
        weights: tuple[float, float, float, float] = (1.0, 1.0, 10.0, 1.0),
        force_weight: float = 0.1,
    ) -> None:
        from scipy.linalg import expm, solve_discrete_are

        self.input_scale = np.asarray(env.input_scale, dtype=float).copy()
        self.observation_dim = int(env.observation_space.shape[0])
        a, b = _linearized_cart_pole(env)
        period = float(env.control_period)
        # ZOH: expm of [[A, B], [0, 0]] T gives [[A_d, B_d], [0, I]].
        block = np.zeros((5, 5))
        block[:4, :4], block[:4, 4:] = a, b
        discrete = expm(block * period)
        a_d, b_d = discrete[:4, :4], discrete[:4, 4:]
        q = np.diag(np.asarray(weights, dtype=float))
        r = np.array([[float(force_weight)]])
        p = solve_discrete_are(a_d, b_d, q, r)
        self.gain = np.linalg.solve(r + b_d.T @ p @ b_d, b_d.T @ p @ a_d)[0]

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        state = np.column_stack((-obs[:, 4], obs[:, 1], obs[:, 2], obs[:, 3]))
        force = -(state @ self.gain)
        return force[:, None] / self.input_scale


def _linearized_cart_pole(env: SafeCartPoleEnv) -> tuple[np.ndarray, np.ndarray]:
    """A (4, 4), B (4, 1) of x' = A x + B F at the upright at rest, x = [s, s', th, th'],
    from the env's PyBullet model by central differences (step 1e-6)."""
    eps = 1e-6
    gain, _ = env.dynamics(np.zeros(2), np.zeros(2))
    a = np.zeros((4, 4))
    a[0, 1] = a[2, 3] = 1.0
    for k in range(4):
        x = np.zeros(4)
        x[k] = eps
        _, plus = env.dynamics(x[[0, 2]], x[[1, 3]])
        _, minus = env.dynamics(-x[[0, 2]], -x[[1, 3]])
        column = (plus - minus) / (2.0 * eps)  # d(s'', th'') / dx_k
        a[1, k], a[3, k] = column
    b = np.array([[0.0], [gain[0]], [0.0], [gain[1]]])
    return a, b


class PointMassPD(NominalPolicy):
    """PD control of SafePointMass's double integrator toward the admissible goal (sec. 4.5.1).

    The law of sec. 4.5.1 with a goal at rest: u = K_P (goal - p) - K_D p', written as
    u = K_D (v_des - p') with v_des = (K_P / K_D) (goal - p), where ``max_speed`` bounds
    ||v_des||. Near the goal (||goal - p|| < K_D max_speed / K_P) it is the PD law itself;
    far away it cruises at ``max_speed``. The action saturates at ``max_action`` (the
    vector scaled down, its direction kept), so it stays in the policy's range even after a
    filter has shoved the robot. From the observation: p' = obs[2:4], goal - p = obs[4:6]
    (the env's admissible goal g*).

    Gains (chosen here): K_P = 1 1/s^2, K_D = 2 1/s (critically damped, natural frequency
    1 rad/s), max_speed = 3 m/s, |action| <= 1 (2 m/s^2). The law is blind to the obstacles:
    behind a filter, an obstacle that crosses the robot's path pushes it aside or back,
    and the filter only keeps it clear. At max_speed = 1 m/s the start [0, 0] -> goal
    [10, 10] m took 16 s of the 20 s episode without obstacles and the reach-and-hold task
    failed in 2 and 3 of 20 filtered episodes (invariance / CBF; the robot dragged back by
    an obstacle ran out of time); at 3 m/s it takes about 9 s, the hold included, and none
    of 50 failed (seeds 0-49; the ceiling, measured on other seeds, is in docs/envs.md).
    Table 4.1's K_P = 100, K_D = 20 track a smooth minimum-jerk reference; applied to the
    14 m step to the goal they would ask for 1400 m/s^2 (700 action units).

    Args:
        env: the unwrapped :class:`~safe_envs.envs.point_mass.SafePointMassEnv`.
        stiffness: K_P [1/s^2]. damping: K_D [1/s]. max_speed: bound on ||v_des|| [m/s]
            (None: the plain PD law). max_action: bound on the largest |component| of the
            action (None: unbounded; the filters refuse nominal actions above their
            ``max_action``, 10 by default).
    """

    name = "pd"
    action_dim = 2

    def __init__(
        self,
        env: SafePointMassEnv,
        stiffness: float = 1.0,
        damping: float = 2.0,
        max_speed: float | None = 3.0,
        max_action: float | None = 1.0,
    ) -> None:
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.max_speed = None if max_speed is None else float(max_speed)
        self.max_action = None if max_action is None else float(max_action)
        self.input_scale = np.asarray(env.input_scale, dtype=float).copy()
        self.observation_dim = int(env.observation_space.shape[0])

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        velocity, error = obs[:, 2:4], obs[:, 4:6]
        wanted = (self.stiffness / self.damping) * error
        if self.max_speed is not None:
            speed = np.linalg.norm(wanted, axis=1, keepdims=True)
            wanted = wanted * np.minimum(1.0, self.max_speed / np.maximum(speed, 1e-300))
        action = self.damping * (wanted - velocity) / self.input_scale
        if self.max_action is not None:
            peak = np.abs(action).max(axis=1, keepdims=True)
            action = action * np.minimum(1.0, self.max_action / np.maximum(peak, 1e-300))
        return action


# ---------------------------------------------------------------------- multi-agent
class SwarmPD(NominalPolicy):
    """Table 5.1's PD law of one swarm agent toward its admissible goal g*: u = K_P (g* - p)
    - K_D p'.

    The same law as ``nominal_inputs()`` (the env's ``stiffness``, ``damping``, Table 5.1:
    10 1/s^2, 7 1/s), from the agent's observation: p' = obs[2:4], g* - p = obs[4:6];
    action = u / ``max_acceleration``. It equals ``input_to_action(nominal_inputs())`` up to
    the float32 rounding of the observation.
    """

    name = "pd"
    action_dim = 2

    def __init__(self, env: SwarmParallelEnv) -> None:
        self.stiffness = float(env.stiffness)
        self.damping = float(env.damping)
        self.max_acceleration = float(env.max_acceleration)
        self.observation_dim = int(env.observation_space(env.possible_agents[0]).shape[0])

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        u = self.stiffness * obs[:, 4:6] - self.damping * obs[:, 2:4]
        return u / self.max_acceleration


class SwarmPush(NominalPolicy):
    """Table 5.2's constant nominal accelerations of the ``"trap"`` / ``"corners"`` agents.

    These scenarios have no goals: each agent's nominal input is its constant push
    (``nominal_inputs()``). The observation does not name the agent, but its goal entry does:
    the layout's goal of each agent is its (noise-free) start, a point no other agent shares,
    and the observation carries it as p + (goal - p) = obs[0:2] + obs[4:6]. The controller
    looks the push up by that anchor (read from the env's layout at construction) and returns
    push / ``max_acceleration``; an observation whose anchor matches no agent (within 1 mm)
    raises ValueError.
    """

    name = "push"
    action_dim = 2
    #: largest distance [m] between an observation's anchor and the agent's
    match_tolerance = 1e-3

    def __init__(self, env: SwarmParallelEnv) -> None:
        self.anchors = np.asarray(env.layout.goals, dtype=float).copy()
        self.pushes = np.asarray(env.layout.pushes, dtype=float).copy()
        self.max_acceleration = float(env.max_acceleration)
        self.observation_dim = int(env.observation_space(env.possible_agents[0]).shape[0])

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        anchor = obs[:, 0:2] + obs[:, 4:6]
        distance = np.linalg.norm(anchor[:, None, :] - self.anchors[None, :, :], axis=2)
        agent = np.argmin(distance, axis=1)
        off = distance[np.arange(len(agent)), agent] > self.match_tolerance
        if off.any():
            raise ValueError(
                f"SwarmPush: observation {int(np.flatnonzero(off)[0])} matches no agent of the "
                f"scenario (its goal entry p + (goal - p) is {anchor[off][0]}); this controller "
                "takes observations of the swarm_v0 env it was built for"
            )
        return self.pushes[agent] / self.max_acceleration


class DualArmImpedance(NominalPolicy):
    """The impedance law of ``dual_arm_v0.nominal_inputs()`` for one arm, from its observation.

    u_no = f_ext + M_p p_ref'' + D_p (p_ref' - p_des') + K_p (p_ref - p_des) (the Cartesian
    part of the law after (5.11), (3.75) with the reference first), with the env's
    M_p, K_p, D_p (Table 5.3: 12 kg, 200 N/m, 80 N s/m). The env adds f_ext
    (``action_to_input``), so the action is the rest over ``max_force``. From the
    observation: p_des = obs[0:3], p_des' = obs[3:6], p_ref - p_des = (p_ref - p) + p - p_des
    = obs[9:12] + obs[6:9] - obs[0:3], p_ref' = obs[12:15].

    Approximation: p_ref'' is not observed, so M_p p_ref'' is left out. With ``task="goals"``
    the reference is at rest and the law is exact; with ``"trajectory"`` the omitted force is
    at most M_p s^2 max_k |v_k omega_k| = 12 s^2 x 0.02 x 2 pi / 25 = 0.060 s^2 N (s: the
    env's ``time_scale``), 0.002 s^2 action units at the default ``max_force`` of 30 N.
    """

    name = "impedance"
    observation_dim = 24
    action_dim = 3

    def __init__(self, env: DualArmParallelEnv) -> None:
        self.stiffness = float(env.stiffness)
        self.damping = float(env.damping)
        self.max_force = float(env.max_force)

    def _actions(self, obs: np.ndarray) -> np.ndarray:
        error = obs[:, 9:12] + obs[:, 6:9] - obs[:, 0:3]
        u = self.stiffness * error + self.damping * (obs[:, 12:15] - obs[:, 3:6])
        return u / self.max_force


# ---------------------------------------------------------------------- factory
def _base_env(env: object) -> Any:
    """The unwrapped env behind Gymnasium / PettingZoo wrappers (a SafetyFilter or
    SharedSafetyFilter included) or a vectorized env holding its sub-envs in ``envs``."""
    base = getattr(env, "unwrapped", env)
    envs = getattr(base, "envs", None)  # gymnasium's SyncVectorEnv, SB3's DummyVecEnv
    if isinstance(envs, list | tuple) and envs:
        base = getattr(envs[0], "unwrapped", envs[0])
    return base


def nominal_policy(env: object, **kwargs: Any) -> NominalPolicy:
    """The nominal controller of ``env`` as a policy (see the module docstring).

    Args:
        env: a single-agent safe_envs Gymnasium env or a ``swarm_v0`` / ``dual_arm_v0``
            ParallelEnv, wrapped or not (filters included), or a vectorized env that holds its
            sub-envs (``SyncVectorEnv``, SB3's ``DummyVecEnv``). For a subprocess vector env
            pass one env made with the same arguments: the policy itself runs on the
            observations of any number of copies.
        **kwargs: the controller's own parameters (gains; see each class).

    Returns:
        The controller. For a multi-agent env it maps one agent's observation (or stacked
        observations of several agents) to its action: ``{a: policy(obs[a]) for a in obs}``.

    Raises:
        TypeError: for any other env (the message names the supported ones).
    """
    from ..envs.cart_pole import SafeCartPoleEnv
    from ..envs.point_mass import SafePointMassEnv
    from ..envs.reach import SafeReachEnv
    from ..envs.reach_torque import SafeReachTorqueEnv
    from ..multiagent.dual_arm_v0 import DualArmParallelEnv
    from ..multiagent.swarm_v0 import SwarmParallelEnv

    base = _base_env(env)
    if isinstance(base, SafeReachEnv):
        return ReachImpedance(base, **kwargs)
    if isinstance(base, SafeReachTorqueEnv):
        return ReachTorqueImpedance(base, **kwargs)
    if isinstance(base, SafeCartPoleEnv):
        return CartPoleBalance(base, **kwargs)
    if isinstance(base, SafePointMassEnv):
        return PointMassPD(base, **kwargs)
    if isinstance(base, SwarmParallelEnv):
        if np.asarray(base.layout.pushes).any():
            return SwarmPush(base, **kwargs)
        return SwarmPD(base, **kwargs)
    if isinstance(base, DualArmParallelEnv):
        return DualArmImpedance(base, **kwargs)
    raise TypeError(
        f"nominal_policy: no nominal controller for {type(base).__name__}; supported envs: "
        f"{SUPPORTED}"
    )
