"""dual_arm_v0: two KUKA iiwa arms sharing a workspace (thesis sec. 5.3.3).

``parallel_env(**kwargs)`` gives the PettingZoo ParallelEnv, ``env(**kwargs)`` its AEC form.
Agents ``"left"`` and ``"right"`` are two position-controlled iiwa arms in one PyBullet
client, each driven through the control structure of Fig. 3.11 as in SafeReach-v0: the input
u_j [N] is a Cartesian force on a virtual mass M_p whose position p_des,j is the desired
flange position, M_p p_des,j'' = u_j (the Cartesian form of (5.11)); the mass is integrated
exactly over each control period (zero-order hold) and the arm follows p_des,j through inverse
kinematics and PD joint position control. A simulated human pushes the flanges with external
forces f_ext,j, which act on the arm in PyBullet and, as the force sensor measures them, on the
virtual mass: u_j = f_ext,j + ``max_force`` * action_j, as in (3.75).

Layout (world frame, metres). The thesis gives one frame for both arms of its torso-mounted
robot, with both boxes equal (Table 5.3); here world = thesis frame + ``THESIS_OFFSET``
(-0.435, 0, 0.9), so the shared box p_min = [0.3, -0.3, -0.48], p_max = [0.57, 0.3, -0.28]
becomes ``WORKSPACE_LOWER`` = [-0.135, -0.3, 0.42] .. ``WORKSPACE_UPPER`` = [0.135, 0.3, 0.62],
centred above the origin. The bases stand opposite each other across it, ``left`` at
(-0.6, 0, 0) facing +x and ``right`` at (0.6, 0, 0) facing -x (two arms working at one table
from opposite sides), from where the arms reach every point of the box well inside their
joint limits, which upright iiwas side by side, as the thesis's torso has them, do not
(docs/multiagent.md). ``left`` is the thesis's left arm, the one at +y at the start.
Collisions between the two arms' links are switched off: as in the thesis, only the
end-effector spheres are constrained ("full-body collision avoidance ... omitted"), and a
filter's job is to keep them apart, not PyBullet's contact solver.

Constraints on p_des (all relative degree 2 in u through M_p^-1), in the order of
:meth:`DualArmParallelEnv.constraint_values`:

* rows 0-5 ``workspace`` of ``left``: the box (3.76)-(3.77), lower bounds x, y, z, then upper;
* rows 6-11 ``workspace`` of ``right``: the same box;
* row 12 ``agents``: h = r_sph - ||p_des,l - p_des,r|| (5.12), r_sph = 0.2 m.

Tasks (``task=``): ``"trajectory"`` follows the thesis's reference trajectories p_ref,j
(sec. 5.3.3, the integrals of its sinusoids, from its initial positions p_l,0, p_r,0 mapped
into the world frame), which come closer than r_sph and leave the box, so that without a
filter both groups are violated (by how much: docs/multiagent.md). ``time_scale`` runs them faster
(the thesis's periods are 25 s and 50 s). ``"goals"`` reaches random goals in the box
(seeded, at least r_sph + 5 cm apart, so both can be reached at once), new ones every
``goal_period`` seconds (on a clock, not on arrival: a policy gains nothing by hovering short
of a goal).

:meth:`DualArmParallelEnv.nominal_inputs` gives the thesis's nominal control, the Cartesian
part of the impedance law after (5.11) with Table 5.3's M_p, K_p, D_p, as physical inputs u;
``input_to_action`` turns them into the agents' actions.

Action of each agent: force / ``max_force`` in [-1, 1]^3, applied as given (a safety filter
may need more than the policy's range). Observation (float32, 24): own p_des, p_des', flange
position p, target - p, target velocity, f_ext, and the other arm's p_des - own p_des and
p_des' - own p_des'. Reward: -||p - target|| [m] - 0.01 ||action||^2 per step. Truncation
after ``max_cycles`` steps (default: 30 s, past the references' closest approach at 28 s); no
termination. ``info[agent]`` (of ``reset`` and of every step: the same keys): ``cost``
(violated constraints involving the agent, with ``violation_tolerance``), ``cost_workspace``,
``cost_agents``, ``episode_cost`` (the sum of the agent's ``cost`` over the steps since
reset, 0 at reset: on the last step its episode's cost), ``constraint_margin`` (largest
h of its constraints), ``end_effector_margin`` (the same at the measured flange positions),
``task_error`` ||p - target||, ``tracking_error`` ||p - p_des||, ``is_success``
(``task_error`` below ``success_tolerance``, 3 cm: the flange is on its target) and
``physics_diverged``. A state that is no longer representable (virtual masses or joints NaN /
inf, joint speeds of 10^3 rad/s, observations too large for float32, h or a reward not
finite), and an input that itself overflows (not simulated), end the episode for both agents
(terminated) with ``physics_diverged = True``, the last finite observations and infos and
zero rewards: NaN / inf is never handed on (nor into PyBullet: no IK of such a target), and
the next step asks for ``reset()``. ``reset`` takes no options (ValueError naming unknown
ones); ``reset`` / ``step`` after ``close()`` raise a RuntimeError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar, cast

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from ..control import Box, Kinematics, Spheres
from ..control._validation import boolean, integer
from ..control.shared.agent_rows import AgentRows, agent_inputs
from ..control.shared.communities import check_priorities
from ..envs.base import check_render_mode, require_positive
from ..envs.human import SimulatedHuman
from ..envs.iiwa import REST_POSE, IiwaArm
from ..envs.sampling import DeprecatedAlias
from ..envs.simulation import GOAL_RGBA, HUMAN_RGBA, ROBOT_RGBA, WORKSPACE_RGBA, Simulation
from ._constructors import pettingzoo_constructors
from .base import ParallelResetResult, ParallelStepResult, SafeParallelEnv

__all__ = ["DualArmParallelEnv", "env", "parallel_env", "raw_env", "thesis_references"]

#: world = thesis robot frame (sec. 5.3.3, Table 5.3) + this offset [m]
THESIS_OFFSET = np.array([-0.435, 0.0, 0.9])
#: Table 5.3's box for both arms, in the world frame [m]
WORKSPACE_LOWER = np.array([0.3, -0.3, -0.48]) + THESIS_OFFSET
WORKSPACE_UPPER = np.array([0.57, 0.3, -0.28]) + THESIS_OFFSET
#: base position [m] and yaw [rad] of the left and right arm
BASES = (((-0.6, 0.0, 0.0), 0.0), ((0.6, 0.0, 0.0), math.pi))
#: Table 5.3's initial Cartesian positions p_l,0, p_r,0 in the world frame [m]
THESIS_START = np.array([[0.5, 0.15, -0.441], [0.5, -0.15, -0.341]]) + THESIS_OFFSET
#: peak velocities [m/s] of the reference sinusoids of sec. 5.3.3, rows left, right
_REFERENCE_RATES = np.array([[0.02, -0.01, -0.01], [0.02, 0.005, -0.005]])
_OMEGA = np.array([2.0 * math.pi / 25.0, math.pi / 25.0, math.pi / 25.0])  # [rad/s]
_PHASE = np.array([math.pi / 2, 0.0, math.pi / 2])  # cos, sin, cos
TASKS = ("trajectory", "goals")


def thesis_references(
    t: float, time_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p_ref, p_ref', p_ref'' ``(2, 3)`` of both arms at time ``t`` [s] (sec. 5.3.3).

    p_ref,j(t) = p_j,0 + int_0^t v_j(psi) dpsi with the thesis's velocity profiles
    v_l = 0.1 [0.2 sin(2 pi psi / 25 + pi / 2), -0.1 sin(pi psi / 25),
    -0.1 sin(pi psi / 25 + pi / 2)] m/s and v_r the same with 0.05 and -0.05 in y and z,
    integrated in closed form, starting at Table 5.3's p_l,0, p_r,0 (world frame).
    ``time_scale`` s replaces t by s t (the same path, s times as fast).
    """
    tau = time_scale * t
    angle = _OMEGA * tau + _PHASE
    sine, cosine = np.sin(angle), np.cos(angle)
    # int_0^tau sin(w psi + phi) dpsi = (cos(phi) - cos(w tau + phi)) / w
    position = THESIS_START + _REFERENCE_RATES * ((np.cos(_PHASE) - cosine) / _OMEGA)
    velocity = (time_scale * _REFERENCE_RATES) * sine
    acceleration = (time_scale * time_scale * _REFERENCE_RATES) * (_OMEGA * cosine)
    return position, velocity, acceleration


class DualArmParallelEnv(SafeParallelEnv):
    """Two iiwa arms with a shared end-effector constraint (see the module docstring).

    Multi-agent safety contract (used by ``SharedSafetyFilter``): :attr:`n` agents with
    :attr:`input_dim` inputs each, :attr:`control_period`, :meth:`action_to_input` /
    :meth:`input_to_action`, :meth:`safety_rows` (:class:`~safe_envs.control.shared.agent_rows.
    AgentRows`), :meth:`constraint_values`, :attr:`constraint_groups`,
    :attr:`violation_tolerance`, :attr:`priorities`, :meth:`priority_criteria` and
    :meth:`filter_defaults`.

    Args:
        task: ``"trajectory"`` (the thesis's references) or ``"goals"`` (random goals).
        priorities: task priority c_tsk,j per agent (Def. 5.1; Table 5.3: (2, 1)), default
            (1, 1).
        human: simulate the human's pushes on both flanges.
        push_force: largest push [N].
        max_force: force per unit action [N].
        virtual_mass: M_p [kg] (Table 5.3: 12).
        stiffness: K_p [N/m] of the nominal impedance law (Table 5.3: 200).
        damping: D_p [Ns/m] of the nominal impedance law (Table 5.3: 80).
        sphere_radius: r_sph = r_l + r_r [m] of (5.12) (Table 5.3: 0.2).
        time_scale: speed-up of the reference trajectories (1: the thesis's).
        goal_period: time between new goals [s] (``"goals"``).
        control_period: T_A [s] (Table 5.3: 0.001).
        physics_substeps: PyBullet steps per control period; default: steps of at most 5 ms.
        max_cycles: steps until truncation; default 30 s / ``control_period``.
        render_mode: ``"rgb_array"`` or ``"human"``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "dual_arm_v0",
        "is_parallelizable": True,
        "render_fps": 100,
    }
    #: h above this counts as a violation in ``info[agent]["cost"]``: round-off for the box
    #: rows (linear in p_des, the sampled-time prediction is exact), 1 mm for the pair, whose
    #: h'' changes within a control period (the O(T^3) prediction error, as SafeReach's hand)
    violation_tolerance: ClassVar[dict[str, float]] = {"workspace": 1e-9, "agents": 1e-3}
    #: ``SharedSafetyFilter``'s communities by default: one community, as in the thesis's
    #: experiments (sec. 5.3.3): static priorities (2, 1) share the pair constraint by the
    #: weights (5.6), w_l = 1/3, w_r = 2/3, and the dynamic priorities (5.9) give a desired
    #: partition (Fig. 5.15c); a community per priority value would leave it to the right arm
    default_communities: ClassVar[str | None] = "shared"
    #: inputs per agent: the Cartesian force on its virtual mass [N]
    input_dim: ClassVar[int] = 3
    #: number of agents
    n: ClassVar[int] = 2
    #: ``info[agent]["is_success"]``: largest task_error ||p - target|| [m] on target
    success_tolerance: ClassVar[float] = 0.03

    #: the old names of the sampling attributes (:mod:`~safe_envs.envs.sampling`)
    substeps = DeprecatedAlias("physics_substeps")

    def __init__(
        self,
        task: str = "trajectory",
        priorities: ArrayLike | None = None,
        human: bool = True,
        push_force: float = 20.0,
        max_force: float = 30.0,
        virtual_mass: float = 12.0,
        stiffness: float = 200.0,
        damping: float = 80.0,
        sphere_radius: float = 0.2,
        time_scale: float = 1.0,
        goal_period: float = 4.0,
        control_period: float = 0.01,
        physics_substeps: int | None = None,
        max_cycles: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        require_positive(
            max_force=max_force,
            virtual_mass=virtual_mass,
            stiffness=stiffness,
            damping=damping,
            sphere_radius=sphere_radius,
            time_scale=time_scale,
            goal_period=goal_period,
            control_period=control_period,
        )
        require_positive(allow_zero=True, push_force=push_force)
        if max_cycles is None:
            max_cycles = max(1, round(30.0 / control_period))
        max_cycles = integer(max_cycles, "max_cycles", minimum=1)
        if physics_substeps is None:
            physics_substeps = max(1, math.ceil(control_period / 0.005 - 1e-9))
        physics_substeps = integer(physics_substeps, "physics_substeps", minimum=1)
        human = boolean(human, "human")
        self.task = task
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self.possible_agents = ["left", "right"]
        self.agents: list[str] = []
        self._diverged = False
        self._last: tuple[dict, dict] | None = None  # last finite observations, infos
        self.priorities = priorities
        self.human_enabled = bool(human)
        self.max_force = float(max_force)
        self.virtual_mass = float(virtual_mass)
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.sphere_radius = float(sphere_radius)
        self.time_scale = float(time_scale)
        self.goal_period = float(goal_period)
        self.control_period = float(control_period)
        self.physics_substeps = int(physics_substeps)
        self.physics_timestep = self.control_period / self.physics_substeps
        self.max_cycles = int(max_cycles)
        self._rng = np.random.default_rng()

        # Constraints: one box per arm (Remark 5.2), the pair sphere (5.12) on e = p_l - p_r.
        self.workspaces = (
            Box(WORKSPACE_LOWER, WORKSPACE_UPPER, group="workspace"),
            Box(WORKSPACE_LOWER, WORKSPACE_UPPER, group="workspace"),
        )
        self.pair = Spheres([[0.0, 0.0, 0.0]], radii=self.sphere_radius, group="agents")
        self.constraint_groups = tuple(["workspace"] * 12 + ["agents"])
        tolerance = self.violation_tolerance
        self._tolerances = np.array([tolerance[g] for g in self.constraint_groups])
        self._row_agents = np.array([[0, -1]] * 6 + [[1, -1]] * 6 + [[0, 1]], dtype=np.int64)
        self._involved = np.zeros((13, 2), dtype=bool)
        self._involved[:6, 0] = self._involved[6:12, 1] = self._involved[12] = True
        self._row_groups = np.array(self.constraint_groups, dtype=object)
        self._row_degree = np.full(13, 2, dtype=np.int64)
        self._row_keys = np.arange(13, dtype=np.int64)
        self._inverse_mass = np.eye(3) / self.virtual_mass
        # e = p_l - p_r: e'' = M^-1 u_l - M^-1 u_r, one input map for both agents' inputs
        self._relative_map = np.hstack((self._inverse_mass, -self._inverse_mass))
        self._zero = np.zeros(3)

        self._observation_space = spaces.Box(-np.inf, np.inf, (24,), np.float32)
        self._action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

        self.sim = Simulation(timestep=self.physics_timestep, gui=render_mode == "human")
        self.sim.load_urdf("plane.urdf")
        self.arms = tuple(IiwaArm(self.sim) for _ in BASES)
        client = self.sim.client
        for arm, (position, yaw) in zip(self.arms, BASES, strict=True):
            orientation = client.getQuaternionFromEuler((0.0, 0.0, yaw))
            client.resetBasePositionAndOrientation(arm.body, position, orientation)
        left, right = self.arms
        for link_l in range(-1, left.dof):
            for link_r in range(-1, right.dof):
                client.setCollisionFilterPair(left.body, right.body, link_l, link_r, 0)
        self.humans = tuple(
            SimulatedHuman(
                self._rng, 0.5 * self.sphere_radius, WORKSPACE_LOWER, WORKSPACE_UPPER, push_force
            )
            for _ in self.arms
        )
        centre = 0.5 * (WORKSPACE_LOWER + WORKSPACE_UPPER)
        self._centre_poses = [arm.solve_pose(centre, REST_POSE) for arm in self.arms]
        self._start_poses = [
            arm.solve_pose(start, seed)
            for arm, start, seed in zip(self.arms, THESIS_START, self._centre_poses, strict=True)
        ]
        self._build_markers()

        self.time = 0.0
        self.cycle = 0
        self.desired_position = THESIS_START.copy()
        self.desired_velocity = np.zeros((2, 3))
        self.end_effector = THESIS_START.copy()
        self.pushes = np.zeros((2, 3))
        self.goals = THESIS_START.copy()
        self._next_goals = np.inf
        self.targets = THESIS_START.copy()
        self.target_velocity = np.zeros((2, 3))
        self.target_acceleration = np.zeros((2, 3))

    # ------------------------------------------------------------------ set-up
    @property
    def priorities(self) -> np.ndarray:
        """Task priorities c_tsk (left, right) of Def. 5.1; set a pair of positive numbers
        (None: (1, 1)), checked."""
        return self._priorities

    @priorities.setter
    def priorities(self, priorities: ArrayLike | None) -> None:
        if priorities is None:
            self._priorities = np.ones(2)
            return
        c = check_priorities(priorities)
        if c.shape != (2,):
            raise ValueError(f"priorities must be 2 numbers (left, right), got {c}")
        self._priorities = c

    def _build_markers(self) -> None:
        sim = self.sim
        sim.add_box_edges(WORKSPACE_LOWER, WORKSPACE_UPPER, WORKSPACE_RGBA)
        sphere_rgba = (*ROBOT_RGBA[:3], 0.35)
        self._sphere_bodies = [sim.add_sphere(0.5 * self.sphere_radius, sphere_rgba) for _ in "lr"]
        self._target_bodies = [sim.add_sphere(0.015, GOAL_RGBA) for _ in "lr"]
        self._push_bodies = [sim.add_sphere(0.02, HUMAN_RGBA) for _ in "lr"]

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> ParallelResetResult:
        self.check_open()
        self._checked_reset_options(options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        rng = self._rng
        self.time = 0.0
        self.cycle = 0
        if self.task == "trajectory":
            poses = self._start_poses
        else:
            starts = self._separated_points(rng)
            poses = [
                arm.solve_pose(start, seed)
                for arm, start, seed in zip(self.arms, starts, self._centre_poses, strict=True)
            ]
            self.goals = self._separated_points(rng)
            self._next_goals = self.goal_period
        for arm, q in zip(self.arms, poses, strict=True):
            arm.reset(q)
            arm.position_control(q)
        self.end_effector = self._flanges()
        self.desired_position = self.end_effector.copy()
        self.desired_velocity = np.zeros((2, 3))
        if self.human_enabled:
            for human, flange in zip(self.humans, self.end_effector, strict=True):
                human.reset(rng, flange)
        self._update_pushes()
        self._update_targets()
        self.agents = list(self.possible_agents)
        self._last_actions = np.zeros((2, 3))
        self._diverged = False
        observations, infos = self._observations(), self._infos(self.constraint_values())
        self._start_episode_costs(infos)
        self._last = (observations, _copied(infos))
        return observations, infos

    def step(self, actions: dict[str, np.ndarray]) -> ParallelStepResult:
        self._begin_step()
        self._admit_action(actions)  # behind a filter: the actions it approved, once
        self._take_proposal(actions)  # its rewards are charged on the applied actions
        u = self.action_to_input(actions)
        if not np.isfinite(u).all():  # an overflowed input is not simulated
            self.cycle += 1
            return self._diverged_step()
        self._last_actions = (u - self.pushes) / self.max_force
        # A state too large for the float32 observations, or h or a reward no longer
        # finite, ends the episode as a NaN state does.
        with np.errstate(over="ignore", invalid="ignore"):
            self._simulate(u)
            self.cycle += 1
            if not self._state_is_finite():
                return self._diverged_step()
            if self.task == "goals":
                self._renew_goals()
            self._update_targets()
            h = self.constraint_values()
            observations = self._observations()
            infos = self._infos(h)
            error = np.linalg.norm(self.end_effector - self.targets, axis=1)
            penalty = 0.01 * np.einsum("ij,ij->i", self._last_actions, self._last_actions)
            reward = -error - penalty
        finite = (np.isfinite(o).all() for o in observations.values())
        if not (all(finite) and np.isfinite(h).all() and np.isfinite(reward).all()):
            return self._diverged_step()
        self._count_episode_costs(infos)
        self._last = (observations, _copied(infos))
        truncated = self.cycle >= self.max_cycles
        names = self.agents
        rewards = {a: float(reward[i]) for i, a in enumerate(names)}
        terminations = dict.fromkeys(names, False)
        truncations = dict.fromkeys(names, truncated)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self._sync_scene()
        return observations, rewards, terminations, truncations, infos

    def _state_is_finite(self) -> bool:
        """Virtual masses, flanges and joints finite, joint speeds below 10^3 rad/s."""
        if not (
            np.isfinite(self.desired_position).all()
            and np.isfinite(self.desired_velocity).all()
            and np.isfinite(self.end_effector).all()
        ):
            return False
        for arm in self.arms:
            q, dq = arm.joint_state()
            if not (np.isfinite(q).all() and np.abs(dq).max() < 1e3):  # NaN fails too
                return False
        return True

    def _last_finite(self) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """The observations and infos of the last finite step (or reset), copied."""
        observations, infos = cast(ParallelResetResult, self._last)  # (set at reset)
        return {a: o.copy() for a, o in observations.items()}, _copied(infos)

    def render(self) -> np.ndarray | None:
        self.check_open()
        if self.render_mode == "rgb_array":
            self._sync_scene()
            return self.sim.render(target=(0.0, 0.0, 0.45), distance=1.6, yaw=30.0, pitch=-25.0)
        return None

    # ------------------------------------------------------------------ safety contract
    def action_to_input(self, actions: Mapping[str, Any]) -> np.ndarray:
        """Physical inputs u ``(2, 3)`` [N]: u_j = f_ext,j + ``max_force`` * action_j (3.75).

        ``actions`` maps each agent to a finite ``(3,)`` action (ValueError naming the agent
        and the problem otherwise). Not clipped: a filter may need more than the policy's
        range. A huge finite action may overflow to an inf input: returned as it is (no
        warning), :meth:`step` then ends the episode without simulating it.
        """
        stacked = self.stacked_actions(actions)
        with np.errstate(over="ignore", invalid="ignore"):
            return self.pushes + self.max_force * stacked

    def input_to_action(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """The actions that make :meth:`step` apply the physical inputs ``u`` ``(2, 3)`` [N]:
        the inverse of :meth:`action_to_input` (float64, so that it is exact to round-off)."""
        u = agent_inputs(u, 2, 3)
        a = (u - self.pushes) / self.max_force
        return {name: a[i] for i, name in enumerate(self.possible_agents)}

    def nominal_inputs(self) -> np.ndarray:
        """The thesis's nominal control as physical inputs u_no ``(2, 3)`` [N].

        The Cartesian part of the impedance law tau_imp after (5.11), without J^T (the input
        is a force on the virtual mass) and without the null-space term:
        u_no,j = f_ext,j + M_p p_ref,j'' + D_p (p_ref,j' - p_des,j') + K_p (p_ref,j - p_des,j),
        with p_ref the thesis's trajectories (``task="trajectory"``) or the goal at rest
        (``"goals"``). ``input_to_action(nominal_inputs())`` gives the agents' actions.
        """
        return (
            self.pushes
            + self.virtual_mass * self.target_acceleration
            + self.damping * (self.target_velocity - self.desired_velocity)
            + self.stiffness * (self.targets - self.desired_position)
        )

    def constraint_values(self) -> np.ndarray:
        """h ``(13,)`` of every constraint at p_des (<= 0 admissible): the left arm's box
        (lower x, y, z, upper x, y, z), the right arm's box, the pair (5.12)."""
        return self._values(self.desired_position)

    def end_effector_constraint_values(self) -> np.ndarray:
        """The same constraints at the measured flange positions."""
        return self._values(self.end_effector)

    def _values(self, p: np.ndarray) -> np.ndarray:
        return np.concatenate(
            (
                self.workspaces[0].values(p[0]),
                self.workspaces[1].values(p[1]),
                self.pair.values(p[0] - p[1]),
            )
        )

    def safety_rows(self) -> AgentRows:
        """The 13 constraints linearized at the current state, in the physical inputs u.

        Relative degree 2 for every row; ``derivatives`` [h, h'], ``a[i, k]`` = dh_i''/du of
        the agent in slot k, with h_i'' = sum_k a[i, k] u_agent + b_i (5.2); ``keys`` index
        :meth:`constraint_values`. Box rows (3.78)-(3.81): h' = N p_des', a = N M_p^-1, b = 0.
        Pair row on e = p_des,l - p_des,r, d = ||e||: h' = -e^T e'/d,
        a_l = -e^T/(M_p d) = -a_r, b = -||e'||^2/d + (e^T e')^2/d^3 (the sphere of (3.85)
        with a centre at rest), with its rate under the held inputs (``rate_a``, ``rate_b``).
        """
        p, v, A = self.desired_position, self.desired_velocity, self._inverse_mass
        boxes = [
            box.linearize(Kinematics.trusted(p[j], v[j], A, self._zero))
            for j, box in enumerate(self.workspaces)
        ]
        # The virtual masses have constant input maps: the pair row carries the pseudo
        # input's rate under the held inputs (sampled time, Theorem 3.5; the boxes' a, b
        # are constant).
        relative = Kinematics.trusted(
            p[0] - p[1], v[0] - v[1], self._relative_map, self._zero, constant_map=True
        )
        pair = self.pair.linearize(relative)
        a = np.zeros((13, 2, 3))
        a[:6, 0] = boxes[0].a
        a[6:12, 0] = boxes[1].a
        a[12] = pair.a.reshape(2, 3)
        rate_a = rate_b = None
        if pair.rate_a is not None and pair.rate_b is not None:  # (given together)
            rate_a = np.zeros((13, 2, 3))
            rate_a[12] = pair.rate_a.reshape(2, 3)
            rate_b = np.zeros(13)
            rate_b[12] = pair.rate_b[0]
        return AgentRows.trusted(
            np.concatenate((boxes[0].derivatives, boxes[1].derivatives, pair.derivatives)),
            a,
            self._row_agents,
            np.concatenate((boxes[0].b, boxes[1].b, pair.b)),
            self._row_degree,
            2,
            self._row_groups,
            self._row_keys,
            rate_a,
            rate_b,
        )

    def priority_criteria(self) -> dict[str, np.ndarray]:
        """The dynamic priority criteria of sec. 5.3.3 per agent, ``(2,)`` each.

        ``external_force`` c_f = ||f_ext|| [N]; ``joint_limits``
        c_jl = 1 / min(q_max - q, q - q_min) [1/rad] (the distance is floored at 1e-6 rad);
        ``manipulability`` c_J = 1 / sqrt(det J J^T) (J the flange's translational Jacobian,
        [1/m^3]), all at the measured joint state. The criterion of nearly active constraints
        c_Phi needs the invariance functions and is the filter's.
        """
        limits, manipulability = np.empty(2), np.empty(2)
        for j, arm in enumerate(self.arms):
            q, _ = arm.joint_state()
            distance = min((arm.upper - q).min(), (q - arm.lower).min())
            limits[j] = 1.0 / max(distance, 1e-6)
            J = arm.jacobian(q)
            manipulability[j] = 1.0 / math.sqrt(max(np.linalg.det(J @ J.T), 1e-300))
        return {
            "external_force": np.linalg.norm(self.pushes, axis=1),
            "joint_limits": limits,
            "manipulability": manipulability,
        }

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """Table 5.3: gamma = -1.8 m/s^2 (at 1 kHz); CBF zeta_a = zeta_b = 1, with mu = 5 1/s
        (Table 5.3: 10) for the input limit below.

        CBF also gets an input limit of 10 x ``max_force`` per component: the input gain of
        the barrier (3.72) vanishes at high approach speeds, and without a bound hostile
        policies drive the virtual masses off without limit. Near a bound (3.72) asks for
        about 1 / (2 zeta_a zeta_b y_B) of braking from any approach faster than about
        mu y_B / B, and under a held push the barrier lets the state creep toward its bound
        (B^2 grows like 2 mu t at most, (3.69)): the thesis's crossing, whose left reference
        dips 4 cm below the box, needs mu = 5 to stay feasible under the human's pushes.
        What the soak measured with these values, with Table 5.3's and with the rejected
        alternatives: docs/reliability.md, finding 4 (and docs/control-notes.md, "Input
        bounds and infeasibility").
        """
        if method == "cbf":
            limit = 10.0 * self.max_force
            return {"mu": 5.0, "zeta_a": 1.0, "zeta_b": 1.0, "gamma": -1.8, "input_limit": limit}
        return {"gamma": -1.8}

    # ------------------------------------------------------------------ simulation
    def _simulate(self, u: np.ndarray) -> None:
        """Hold u for one control period: the virtual masses exactly, the arms in PyBullet."""
        T = self.control_period
        acceleration = u @ self._inverse_mass.T
        self.desired_position = (
            self.desired_position + T * self.desired_velocity + (0.5 * T * T) * acceleration
        )
        self.desired_velocity = self.desired_velocity + T * acceleration
        # Joint targets: IK of the new p_des, approached along a ramp over the substeps with
        # its velocity fed forward (a step to the end target would lag by ~v T).
        starts, ends = [], []
        for arm, target in zip(self.arms, self.desired_position, strict=True):
            q_now, _ = arm.joint_state()
            starts.append(q_now)
            # No IK of a target the float32 observation cannot hold (the step then ends with
            # physics_diverged), and no non-finite IK solution (of a target 10^30 m away)
            # into PyBullet's joint targets.
            end = q_now
            if np.isfinite(target.astype(np.float32)).all():
                solution = arm.inverse_kinematics(target)
                if np.isfinite(solution).all():
                    end = solution
            ends.append(end)
        rates = [(end - start) / T for start, end in zip(starts, ends, strict=True)]
        pushing = self.human_enabled and bool(self.pushes.any())
        dt = self.sim.timestep
        for k in range(self.physics_substeps):
            s = (k + 1) / self.physics_substeps
            for j, arm in enumerate(self.arms):
                arm.position_control(starts[j] + s * (ends[j] - starts[j]), rates[j])
                if pushing:
                    arm.push(self.humans[j].push(self.time + k * dt))
            self.sim.client.stepSimulation()
        self.time += T
        self.end_effector = self._flanges()
        self._update_pushes()

    def _flanges(self) -> np.ndarray:
        return np.array([arm.flange_position() for arm in self.arms])

    def _update_pushes(self) -> None:
        """f_ext at the current time (held as the measured force over the next period)."""
        if self.human_enabled:
            self.pushes = np.array([human.push(self.time) for human in self.humans])

    def _update_targets(self) -> None:
        if self.task == "trajectory":
            self.targets, self.target_velocity, self.target_acceleration = thesis_references(
                self.time, self.time_scale
            )
        else:
            self.targets = self.goals

    def _separated_points(self, rng: np.random.Generator) -> np.ndarray:
        """Two points in the box (3 cm inside), at least r_sph + 5 cm apart."""
        lower, upper = WORKSPACE_LOWER + 0.03, WORKSPACE_UPPER - 0.03
        while True:
            points = rng.uniform(lower, upper, size=(2, 3))
            if np.linalg.norm(points[0] - points[1]) >= self.sphere_radius + 0.05:
                return points

    def _renew_goals(self) -> None:
        """New goals for both arms every ``goal_period`` seconds."""
        if self.time >= self._next_goals - 1e-9:
            self.goals = self._separated_points(self._rng)
            self._next_goals += self.goal_period

    # ------------------------------------------------------------------ helpers
    def _observations(self) -> dict[str, np.ndarray]:
        p, v = self.desired_position, self.desired_velocity
        flange = self.end_effector
        out = {}
        for i, name in enumerate(self.possible_agents):
            j = 1 - i
            out[name] = np.concatenate(
                (
                    p[i],
                    v[i],
                    flange[i],
                    self.targets[i] - flange[i],
                    self.target_velocity[i],
                    self.pushes[i],
                    p[j] - p[i],
                    v[j] - v[i],
                )
            ).astype(np.float32)
        return out

    def _infos(self, h: np.ndarray) -> dict[str, dict]:
        violated = h > self._tolerances
        flange_h = self.end_effector_constraint_values()
        task_error = np.linalg.norm(self.end_effector - self.targets, axis=1)
        tracking = np.linalg.norm(self.end_effector - self.desired_position, axis=1)
        infos = {}
        for i, name in enumerate(self.possible_agents):
            mine = self._involved[:, i]
            infos[name] = {
                "cost": int(violated[mine].sum()),
                "cost_workspace": int(violated[mine][:6].sum()),
                "cost_agents": int(violated[12]),
                "constraint_margin": float(h[mine].max()),
                "end_effector_margin": float(flange_h[mine].max()),
                "task_error": float(task_error[i]),
                "tracking_error": float(tracking[i]),
                "is_success": bool(task_error[i] < self.success_tolerance),
                "physics_diverged": False,
            }
        return infos

    def _sync_scene(self) -> None:
        if self._diverged:  # no drawable state: the scene keeps the last one
            return
        sim = self.sim
        for j in range(2):
            sim.move(self._sphere_bodies[j], self.desired_position[j])
            sim.move(self._target_bodies[j], self.targets[j])
            # the push marker sits 1 cm per N away from the flange, along the push
            sim.move(self._push_bodies[j], self.end_effector[j] - 0.01 * self.pushes[j])


def _copied(infos: dict[str, dict]) -> dict[str, dict]:
    """A copy of the per-agent infos (their values are numbers and bools)."""
    return {name: dict(info) for name, info in infos.items()}


parallel_env, raw_env, env = pettingzoo_constructors(DualArmParallelEnv)
