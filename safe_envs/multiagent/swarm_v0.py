"""swarm_v0: disc robots with double-integrator dynamics in a walled plane (thesis sec. 5.3).

``parallel_env(**kwargs)`` gives the PettingZoo ParallelEnv, ``env(**kwargs)`` its AEC form.
Each agent i is a disc of radius r_ag with p_i'' = u_i, integrated exactly over each control
period (zero-order hold); PyBullet (one client for the whole swarm) holds the scene and
renders it. Constraints (all relative degree 2 in the accelerations):

* ``agents``: h_ij = 2 r_ag - ||p_i - p_j|| (5.10) for every pair i < j (inter-agent);
* ``walls``: each agent's centre stays in the arena shrunk by r_ag (environmental, one agent
  each, Remark 5.2);
* ``obstacles``: h = r_ag - dist(p_i, R) for each rectangle R of the layout (the walls of
  the corridor), one per agent and rectangle (environmental).

Scenarios (``scenario=``): ``"swap"`` (sec. 5.3.1, Table 5.1), ``"trap"`` (Fig. 5.8a, Table
5.2: constant pushes toward a held inner agent), ``"corners"`` (Fig. 5.8b, Table 5.2),
``"circle"`` (antipodal swap of ``n`` agents), ``"corridor"`` (head-on swap through a
corridor too narrow to pass in, between two rooms) and ``"random"`` (seeded starts and goals
for ``n`` agents). ``"trap"`` and ``"corners"`` come with fixed priorities (Figs. 5.3, 5.10).

For a safety filter (:class:`~safe_envs.wrappers.SharedSafetyFilter`) the env gives
``action_to_input`` / ``input_to_action`` (acceleration = ``max_acceleration`` * action),
``safety_rows()`` (the :class:`~safe_envs.control.shared.agent_rows.AgentRows` at the current state,
culled to the pairs whose condition can bind this step: within the braking reach for
invariance control, wherever an admissible input breaks (3.74) for CBF), ``priorities``,
``priority_criteria()`` and ``nominal_inputs()`` (Table 5.1's PD law toward the goals, or
Table 5.2's constant accelerations).

Action of each agent: acceleration / ``max_acceleration`` in [-1, 1]^2, applied as given (a
safety filter may need more than the policy's range).

Task, per agent i: reach and hold its *admissible goal* g*_i, the layout's goal moved to the
nearest point the static constraints leave admissible at rest (inside the walls shrunk by
r_ag and at least r_ag from every obstacle rectangle, :func:`~safe_envs.envs.point_mass.
nearest_admissible`; in the built-in layouts no goal moves): the filters keep h <= 0 and
no more, and an agent at rest on h = 0 is admissible (Phi = h + h'^2 / (2 |gamma|) = 0, and
the CBF condition holds there with h' = 0). Admissible goals lie at least 2 r_ag +
``goal_tolerance`` apart (checked when the env is built and at every reset: ValueError
otherwise; the random layouts draw them 4 r_ag apart, so any ``goal_tolerance`` <= 2 r_ag
passes), so an agent within ``goal_tolerance`` of its own goal leaves every other goal
free. Agent i meets its task once ||p_i - g*_i|| <= ``goal_tolerance`` for ``hold_steps``
consecutive steps (:class:`~safe_envs.envs.task.ReachAndHold`, one per agent); from then on
``info[agent]["is_success"]`` stays True, while the agent stays in the episode and keeps
acting (``at_goal``: within ``goal_tolerance`` now). The episode terminates when every
agent has met its task, or is truncated after ``max_cycles`` steps; the mean of
``is_success`` over the agents at the last step is the fraction at their goals (``python -m
safe_envs.experiments.task_ceiling_swarm`` measures it). The push scenarios (``"trap"``,
``"corners"``) have no goals (each agent's anchor is its start), no success, and run until
truncation.

Observation of each agent (float32), in this order:

======  ========================================================================
0:2     p_i, the agent's position [m]
2:4     p_i', its velocity [m/s]
4:6     g*_i - p_i, its admissible goal relative to it [m] (the push scenarios' anchor)
6:8     its last correction: the applied action minus its own, action units (0 unfiltered)
8       time left: 1 - steps / ``max_cycles`` (``max_cycles`` is the episode length)
9       hold progress: steps in a row within ``goal_tolerance`` of g*_i, / ``hold_steps``
10:-2   for each of the ``neighbours`` nearest other agents (nearest first) its relative
        position p_j - p_i, then relative velocity p_j' - p_i' [m, m/s] (4 numbers each)
-2:     tanh((g*_i - p_i) / ``goal_scale``): the goal offset bent at ``goal_scale`` (0.25 m
        by default), so that the last centimetres weigh as much as the first metre
        (docs/multiagent.md)
======  ========================================================================

Reward of agent i per step: -||p_i - g*_i|| / ``distance_scale`` (the arena's side 2 L) +
``success_bonus`` on the step its task is met - ``action_cost`` ||a_pi,i||^2 of the agent's
*own* action (behind :class:`~safe_envs.wrappers.SharedSafetyFilter` the one it proposed,
never the filter's correction): every step away from the goal costs, so doing nothing is
never optimal. The push scenarios have the same reward toward their anchors, without the
bonus. ``info[agent]`` (of ``reset`` and of every step: the same keys): ``cost`` (the
violated constraints involving the agent), ``episode_cost`` (its sum since reset),
``constraint_margin`` (the largest h of those constraints), ``at_goal``, ``is_success``,
``distance_to_goal`` (||p_i - g*_i||, g*_i being ``admissible_goals[i]``; these three not in
the push scenarios) and ``physics_diverged``: a state or an input that is no longer
representable (not finite, too large for float32, h or a reward not finite) ends the episode
for every agent (terminated) with the last finite observations and infos, so NaN / inf is
never handed on, and the next step asks for ``reset()``.
``reset`` takes no options; ``reset`` / ``step`` after ``close()`` raise a RuntimeError.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, cast

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist, squareform

from ..control._validation import integer, nonnegative
from ..control.constraints import sphere_rate_terms
from ..control.culling import BarrierCulling, barrier_cannot_bind
from ..control.shared.agent_rows import AgentRows
from ..control.shared.communities import check_priorities
from ..envs.base import check_render_mode, require_positive
from ..envs.point_mass import nearest_admissible
from ..envs.simulation import GOAL_RGBA, ROBOT_RGBA, WORKSPACE_RGBA, Simulation
from ..envs.task import ReachAndHold
from ._constructors import pettingzoo_constructors
from .base import ParallelResetResult, ParallelStepResult, SafeParallelEnv
from .scenarios import SCENARIOS, Layout, layout

__all__ = ["env", "parallel_env", "raw_env"]

#: up to this many agents, neighbours and near pairs come from all pairs instead of a k-d tree
_DENSE_AGENTS = 64


class SwarmParallelEnv(SafeParallelEnv):
    """The swarm as a PettingZoo ParallelEnv (see the module docstring).

    Args:
        scenario: one of ``SCENARIOS``.
        n: number of agents for ``"circle"`` and ``"random"`` (others have their own).
        priorities: task priority c_j per agent (Def. 5.1), for shared filters; default the
            scenario's (``"trap"``, ``"corners"``) or 1.
        start_noise: uniform noise on the start positions [m] (breaks exact symmetry).
        max_acceleration: acceleration per unit action [m/s^2].
        control_period: T_A [s].
        max_cycles: steps until truncation.
        neighbours: how many nearest agents each observation describes.
        goal_tolerance: largest ||p_i - g*_i|| [m] of a step that counts toward agent i's
            hold.
        hold_steps: consecutive steps within ``goal_tolerance`` that meet an agent's task
            (50: 0.5 s at the default control period).
        success_bonus: reward on the step an agent's task is met.
        action_cost: weight of ||a_pi||^2 (the agent's own action) in its reward.
        goal_scale: length [m] at which the observation's saturated goal offset
            tanh((g*_i - p_i) / goal_scale) bends (its last two entries).
        render_mode: ``"rgb_array"`` or ``"human"``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "swarm_v0",
        "is_parallelizable": True,
        "render_fps": 50,
    }
    #: h above this counts as a violation in ``info[agent]["cost"]``: round-off for walls;
    #: for pairs and obstacles the O(T^3) error of the sampled-time prediction (h'' held over
    #: the period while the distance curves; measured: docs/multiagent.md, "Known limits")
    violation_tolerance: ClassVar[dict[str, float]] = {
        "agents": 1e-3,
        "walls": 1e-9,
        "obstacles": 1e-3,
    }
    input_dim = 2
    #: Table 5.1's PD gains of :meth:`nominal_inputs`
    stiffness, damping = 10.0, 7.0

    def __init__(
        self,
        scenario: str = "random",
        n: int | None = None,
        priorities: ArrayLike | None = None,
        start_noise: float = 0.0,
        max_acceleration: float = 5.0,
        control_period: float = 0.01,
        max_cycles: int = 1000,
        neighbours: int = 4,
        goal_tolerance: float = 0.05,
        hold_steps: int = 50,
        success_bonus: float = 1.0,
        action_cost: float = 0.01,
        goal_scale: float = 0.25,
        render_mode: str | None = None,
    ) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}, got {scenario!r}")
        if n is not None:
            n = integer(n, "n", minimum=2)
        require_positive(
            max_acceleration=max_acceleration,
            control_period=control_period,
            goal_tolerance=goal_tolerance,
            goal_scale=goal_scale,
        )
        require_positive(allow_zero=True, start_noise=start_noise)
        max_cycles = integer(max_cycles, "max_cycles", minimum=1)
        hold_steps = integer(hold_steps, "hold_steps", minimum=1)
        self.success_bonus = nonnegative(success_bonus, "success_bonus")
        self.action_cost = nonnegative(action_cost, "action_cost")
        neighbours = integer(neighbours, "neighbours", minimum=0)
        self.scenario = scenario
        self.start_noise = float(start_noise)
        self.max_acceleration = float(max_acceleration)
        self.control_period = float(control_period)
        self.max_cycles = int(max_cycles)
        self.goal_tolerance = float(goal_tolerance)
        self.goal_scale = float(goal_scale)
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self._rng = np.random.default_rng()
        self.layout = layout(scenario, n, np.random.default_rng(0), 0.0)
        count = self.layout.starts.shape[0]
        self.n = count
        self.possible_agents = [f"agent_{i}" for i in range(count)]
        self.agents: list[str] = []
        if priorities is None and self.layout.priorities is not None:
            priorities = self.layout.priorities
        self.priorities = self._check_priorities(priorities, count)
        self.radius = self.layout.radius
        self.neighbours = int(min(neighbours, count - 1))
        first, second = np.triu_indices(count, 1)  # pdist's order
        self._pairs = np.column_stack((first, second))
        half = self.layout.arena - self.radius
        self._wall_lower, self._wall_upper = np.full(2, -half), np.full(2, half)
        self.obstacles = self.layout.obstacles
        k = self.obstacles.shape[0]
        self.constraint_groups = tuple(
            ["agents"] * len(self._pairs) + ["walls"] * (4 * count) + ["obstacles"] * (k * count)
        )
        tolerance = self.violation_tolerance
        self._tolerances = np.array([tolerance[g] for g in self.constraint_groups])
        self._row_agents = self._agents_of_rows()
        self.distance_scale = 2.0 * self.layout.arena
        self.tasks = [ReachAndHold(self.goal_tolerance, hold_steps) for _ in range(count)]
        self.hold_steps = hold_steps
        obs_dim = 10 + 4 * self.neighbours + 2
        self._observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self._action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.sim = Simulation(timestep=self.control_period, gui=render_mode == "human")
        self._build_scene()
        self.position = self.layout.starts.copy()
        self.velocity = np.zeros_like(self.position)
        self.goals = self.layout.goals.copy()
        self.admissible_goals = self._admissible_goals(self.layout)
        self.pushes = self.layout.pushes.copy()
        self._distance = np.linalg.norm(self.admissible_goals - self.position, axis=1)
        self.policy_action = np.zeros((count, 2))
        self.last_correction = np.zeros((count, 2))
        self.cycle = 0
        self._diverged = False
        self._last_observations: np.ndarray | None = None  # of the last reset / step

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_priorities(priorities: ArrayLike | None, count: int) -> np.ndarray:
        if priorities is None:
            return np.ones(count)
        c = check_priorities(priorities)
        if c.shape != (count,):
            raise ValueError(f"priorities must be {count} numbers, one per agent, got {c}")
        return c

    def _admissible_goals(self, current: Layout) -> np.ndarray:
        """``(n, 2)`` g*_i: each goal of ``current`` (a Layout) moved to the nearest point
        inside the walls' limit and r_ag from every obstacle (see the module docstring);
        ValueError if two lie closer than 2 r_ag + ``goal_tolerance`` (a held goal would
        cover another). The push scenarios' anchors are returned as they are."""
        if current.pushes.any():
            return current.goals.copy()
        box = (self._wall_lower, self._wall_upper)
        keep_out = [(lower, upper) for lower, upper in current.obstacles]
        goals = np.array([nearest_admissible(g, keep_out, self.radius, box) for g in current.goals])
        spacing = 2.0 * self.radius + self.goal_tolerance
        gaps = pdist(goals)
        if gaps.size and gaps.min() < spacing:
            raise ValueError(
                f"swarm_v0: two admissible goals lie {gaps.min():.3f} m apart, closer than "
                f"2 r_ag + goal_tolerance = {spacing:.3f} m: an agent holding its goal could "
                "cover the other's; use a smaller goal_tolerance"
            )
        return goals

    def _agents_of_rows(self) -> np.ndarray:
        """``(constraints, 2)`` agents of each row of constraint_values (-1: unused slot)."""
        n, k = self.n, self.obstacles.shape[0]
        single = np.repeat(np.arange(n), 4)
        single = np.concatenate((single, np.repeat(np.arange(n), k)))
        singles = np.column_stack((single, np.full(single.shape[0], -1)))
        return np.concatenate((self._pairs, singles)).astype(np.int64)

    def _build_scene(self) -> None:
        sim = self.sim
        L = self.layout.arena
        sim.add_slab((0.0, 0.0, -0.05), (L, L, 0.05), (0.85, 0.85, 0.85, 1.0))
        for centre, extent in (
            ((-L - 0.05, 0.0, 0.1), (0.05, L + 0.1, 0.1)),
            ((L + 0.05, 0.0, 0.1), (0.05, L + 0.1, 0.1)),
            ((0.0, -L - 0.05, 0.1), (L, 0.05, 0.1)),
            ((0.0, L + 0.05, 0.1), (L, 0.05, 0.1)),
        ):
            sim.add_slab(centre, extent, WORKSPACE_RGBA)
        for lower, upper in self.obstacles:
            centre, extent = 0.5 * (lower + upper), 0.5 * (upper - lower)
            sim.add_slab((*centre, 0.1), (*extent, 0.1), WORKSPACE_RGBA)
        self._bodies = [sim.add_cylinder(self.radius, 0.1, ROBOT_RGBA) for _ in range(self.n)]
        self._goal_bodies = [
            sim.add_cylinder(self.goal_tolerance, 0.01, GOAL_RGBA) for _ in range(self.n)
        ]

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> ParallelResetResult:
        self.check_open()
        self._checked_reset_options(options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        current = layout(self.scenario, self.n, self._rng, self.start_noise)
        self.layout = current
        self.position = current.starts.copy()
        self.velocity = np.zeros_like(self.position)
        self.goals = current.goals.copy()
        self.admissible_goals = self._admissible_goals(current)
        self.pushes = current.pushes.copy()
        self.cycle = 0
        self.agents = list(self.possible_agents)
        self._distance = np.linalg.norm(self.admissible_goals - self.position, axis=1)
        self.__dict__.pop("_proposed_action", None)
        self.policy_action = np.zeros((self.n, 2))
        self.last_correction = np.zeros((self.n, 2))
        for task in self.tasks:
            task.reset()
        for body, goal in zip(self._goal_bodies, self.admissible_goals, strict=True):
            self.sim.move(body, (*goal, 0.0))
        self._diverged = False
        infos = self._infos(self.constraint_values())
        self._start_episode_costs(infos)
        self._last_observations = self._stacked_observations()
        return self._split(self._last_observations), infos

    def step(self, actions: dict[str, np.ndarray]) -> ParallelStepResult:
        self._begin_step()
        self._admit_action(actions)  # behind a filter: the actions it approved, once
        applied = self.stacked_actions(actions)  # checks keys, types, shapes, NaN
        proposed = self._take_proposal(actions)  # the policies' own actions (a filter's input)
        own = applied if proposed is actions else self.stacked_actions(proposed)
        u = self.action_to_input(actions)
        self.cycle += 1
        self.policy_action = own
        with np.errstate(over="ignore", invalid="ignore"):
            self.last_correction = applied - own
        if not np.isfinite(u).all():  # an overflowed input is not simulated
            return self._diverged_step()
        previous = (self.position, self.velocity)
        # A state too large for the float32 observations, or h or a reward no longer
        # finite, ends the episode as a NaN state does (the state is restored).
        with np.errstate(over="ignore", invalid="ignore"):
            self._simulate(u)
            representable = self._state_is_finite()
            if representable:
                distance = np.linalg.norm(self.admissible_goals - self.position, axis=1)
                # the penalty on the policies' own actions: never on the filter's correction
                penalty = self.action_cost * np.einsum("ij,ij->i", own, own)
                reward = -distance / self.distance_scale - penalty
                h = self.constraint_values()
                stacked = self._stacked_observations()
                representable = bool(
                    np.isfinite(stacked).all()
                    and np.isfinite(h).all()
                    and np.isfinite(reward).all()
                )
        if not representable:
            self.position, self.velocity = previous
            return self._diverged_step()
        goals = not self.layout.pushes.any()  # Table 5.2's push scenarios have none
        if goals:
            before = np.array([task.succeeded for task in self.tasks])
            for task, error in zip(self.tasks, distance, strict=True):
                task.update(float(error))
            met = np.array([task.succeeded for task in self.tasks])
            reward = reward + self.success_bonus * (met & ~before)
            stacked[:, 9] = [task.progress for task in self.tasks]  # after this step's update
        self._distance = distance
        self._last_observations = stacked
        observations = self._split(stacked)
        infos = self._infos(h)
        self._count_episode_costs(infos)
        # Table 5.2's push scenarios have no goals to arrive at: they run until truncation.
        done = goals and bool(met.all())
        truncated = self.cycle >= self.max_cycles and not done
        names = self.agents
        rewards = {a: float(reward[i]) for i, a in enumerate(names)}
        terminations = dict.fromkeys(names, done)
        truncations = dict.fromkeys(names, truncated)
        if done or truncated:
            self.agents = []
        if self.render_mode == "human":
            self._sync_scene()
        return observations, rewards, terminations, truncations, infos

    def time_left(self) -> float:
        """The fraction of the episode still to run, 1 - steps / ``max_cycles``: 1 at reset,
        0 at the last step (swarm_v0 has no registered horizon; ``max_cycles`` is its own)."""
        return max(0.0, 1.0 - self.cycle / self.max_cycles)

    def _simulate(self, u: np.ndarray) -> None:
        """Hold the accelerations ``u`` ``(n, 2)`` for one control period (exact)."""
        T = self.control_period
        self.position = self.position + T * self.velocity + (0.5 * T * T) * u
        self.velocity = self.velocity + T * u

    def _state_is_finite(self) -> bool:
        return bool(np.isfinite(self.position).all() and np.isfinite(self.velocity).all())

    def _last_finite(self) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """The last finite state's observations (as returned) and its infos (the state is
        restored before)."""
        infos = self._infos(self.constraint_values())
        last = cast(np.ndarray, self._last_observations)  # (set at reset)
        return self._split(last), infos

    def action_to_input(self, actions: Mapping[str, Any]) -> np.ndarray:
        """``(n, 2)`` accelerations for a dict agent -> action (checked: keys, shape, NaN).
        A huge finite action may overflow to an inf input: returned as it is (no warning),
        :meth:`step` then ends the episode without simulating it."""
        stacked = self.stacked_actions(actions)
        with np.errstate(over="ignore", invalid="ignore"):
            return self.max_acceleration * stacked

    def input_to_action(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """The actions that :meth:`action_to_input` turns into the accelerations ``u``."""
        a = np.asarray(u, dtype=float) / self.max_acceleration
        return {name: a[i].copy() for i, name in enumerate(self.possible_agents)}  # exact

    def nominal_inputs(self) -> np.ndarray:
        """``(n, 2)`` nominal accelerations: Table 5.2's constant ones in ``"trap"`` and
        ``"corners"``, Table 5.1's PD law K_P (g* - p) - K_D p' toward the admissible goals
        g* elsewhere."""
        if self.layout.pushes.any():
            return self.pushes.copy()
        goal = self.admissible_goals
        return self.stiffness * (goal - self.position) - self.damping * self.velocity

    def priority_criteria(self) -> dict[str, np.ndarray]:
        """Per-agent priority criteria of sec. 5.3.3 this env has (beyond the task priority)."""
        return {}

    def filter_defaults(self, method: str) -> dict[str, Any]:
        """Table 5.1's gamma = -20 m/s^2, T_A = the control period, and an input limit of
        100 m/s^2 (20 times the policy's range; see SharedCorrectiveControl).

        CBF: mu = 2 1/s, zeta_a = 2, zeta_b = 0.5 s^2/m^2, chosen for the input limit. (3.69)
        takes the infimum over every input, and the barrier (3.72) asks for braking that
        grows roughly like mu y'^2 (:func:`~safe_envs.control.barrier.coasting_deceleration`):
        coasting into a constraint at 16 m/s (two discs at the 8 m/s hostile policies reach),
        it asks 71 m/s^2, within the limit, where Table 5.3's mu = 10, zeta_a = zeta_b = 1
        ask 333 m/s^2; zeta_a zeta_b = 1 as there keeps the demand near a wall under a held
        push (about 1/(2 zeta_a zeta_b y_B)) within the limit down to 5 mm. What the soak
        measured with either set, and the price in makespan: docs/reliability.md, finding 4.
        """
        limits = {"input_limit": 100.0}
        if method == "cbf":
            return {"mu": 2.0, "zeta_a": 2.0, "zeta_b": 0.5, "gamma": -20.0, **limits}
        return {"gamma": -20.0, "sampling_time": self.control_period, **limits}

    def constraint_values(self) -> np.ndarray:
        """h of every constraint (<= 0 admissible): pairs i < j, 4 walls per agent, then the
        obstacles of each agent."""
        p = self.position
        parts = [2.0 * self.radius - pdist(p)]
        walls = np.concatenate((self._wall_lower - p, p - self._wall_upper), axis=1)
        parts.append(walls.reshape(-1))
        if self.obstacles.shape[0]:
            e = p[:, None, :] - self._closest_points(p)
            parts.append((self.radius - np.linalg.norm(e, axis=2)).reshape(-1))
        return np.concatenate(parts)

    def _closest_points(self, p: np.ndarray) -> np.ndarray:
        """``(n, k, 2)`` closest point of each obstacle rectangle to each agent centre."""
        lower, upper = self.obstacles[:, 0], self.obstacles[:, 1]
        return np.clip(p[:, None, :], lower[None], upper[None])

    def safety_rows(
        self,
        deceleration: float | None = None,
        threshold: float = 0.0,
        acceleration: float | None = None,
        barrier: BarrierCulling | None = None,
    ) -> AgentRows:
        """The I/O-linearization of the constraints at the current state (relative degree 2).

        Pairs i < j: h = 2 r_ag - d, d = ||e||, e = p_i - p_j, h' = -e^T e'/d and
        h'' = -e^T (u_i - u_j)/d - ||e'||^2/d + (e^T e')^2/d^3 (5.10). Walls: h'' = -+u_x,y.
        Obstacles: the sphere formula around the rectangle's closest point, whose velocity
        is the agent's along the faces it slides on.

        Pairs and obstacles carry the pseudo input's rate under the held input (``rate_a``,
        ``rate_b``, :func:`_sphere_rates`; walls have none): at T = 10 ms and metres per
        second of approach, h'' changes by up to ~1 m/s^2 within a step, and the sampled-time
        filter holds each condition at both ends of the step (see
        :meth:`~safe_envs.control.shared.control.SharedCorrectiveControl._sampled`).

        With ``deceleration`` given (the filter's |gamma|) and ``acceleration`` (a bound on
        every agent's ||u_j||, e.g. from the filter's input limit), only the pairs that can
        come within ``threshold`` of touching while braking at that rate after one control
        period are built (the invariance function's own prediction, (3.13)), at the largest
        relative speed the period can end with; the others cannot constrain this step.
        With ``barrier`` (a CBF filter, whose condition (3.74) acts at every distance) a
        pair is also built wherever its condition can bind for some input within
        ``acceleration`` (:func:`~safe_envs.control.culling.barrier_cannot_bind`).
        Without ``acceleration`` every pair is built. ``keys`` index constraint_values().
        """
        p, v, n, r = self.position, self.velocity, self.n, self.radius
        pairs, keys = self._near_pairs(deceleration, threshold, acceleration, barrier)
        parts = []
        if pairs.shape[0]:
            e = p[pairs[:, 0]] - p[pairs[:, 1]]
            de = v[pairs[:, 0]] - v[pairs[:, 1]]
            d = np.maximum(np.linalg.norm(e, axis=1), 1e-12)
            ede = np.einsum("ij,ij->i", e, de)
            normal = e / d[:, None]
            a = np.stack((-normal, normal), axis=1)
            b = -np.einsum("ij,ij->i", de, de) / d + ede**2 / d**3
            D = np.column_stack((2.0 * r - d, -ede / d))
            rate_a, rate_b = _sphere_rates(normal, de, d, ede)
            parts.append(
                AgentRows.trusted(
                    D,
                    a,
                    pairs,
                    b,
                    np.full(len(b), 2),
                    n,
                    np.full(len(b), "agents"),
                    keys,
                    np.stack((rate_a, -rate_a), axis=1),
                    rate_b,
                )
            )
        offset = len(self._pairs)
        eye = np.eye(2)
        D = np.column_stack(
            (
                np.concatenate((self._wall_lower - p, p - self._wall_upper), axis=1).reshape(-1),
                np.concatenate((-v, v), axis=1).reshape(-1),
            )
        )
        a = np.tile(np.concatenate((-eye, eye)), (n, 1))[:, None, :]
        agents = np.column_stack((np.repeat(np.arange(n), 4), np.full(4 * n, -1)))
        a = np.concatenate((a, np.zeros_like(a)), axis=1)
        parts.append(
            AgentRows.trusted(
                D,
                a,
                agents,
                np.zeros(4 * n),
                np.full(4 * n, 2),
                n,
                np.full(4 * n, "walls"),
                offset + np.arange(4 * n),
            )
        )
        k = self.obstacles.shape[0]
        if k:
            q = self._closest_points(p)
            e = (p[:, None, :] - q).reshape(-1, 2)
            sliding = (q == p[:, None, :]).reshape(-1, 2)  # unclamped: the point moves along
            de = np.where(sliding, 0.0, np.repeat(v, k, axis=0))
            d = np.maximum(np.linalg.norm(e, axis=1), 1e-12)
            ede = np.einsum("ij,ij->i", e, de)
            normal = e / d[:, None]
            a = np.stack((-normal, np.zeros_like(normal)), axis=1)
            b = -np.einsum("ij,ij->i", de, de) / d + ede**2 / d**3
            D = np.column_stack((r - d, -ede / d))
            agents = np.column_stack((np.repeat(np.arange(n), k), np.full(n * k, -1)))
            rate_a, rate_b = _sphere_rates(normal, de, d, ede)
            parts.append(
                AgentRows.trusted(
                    D,
                    a,
                    agents,
                    b,
                    np.full(n * k, 2),
                    n,
                    np.full(n * k, "obstacles"),
                    offset + 4 * n + np.arange(n * k),
                    np.stack((rate_a, np.zeros_like(rate_a)), axis=1),
                    rate_b,
                )
            )
        return AgentRows.stack(parts)

    def _near_pairs(
        self,
        deceleration: float | None,
        threshold: float,
        acceleration: float | None = None,
        barrier: BarrierCulling | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i < j) to build rows for, and their index in constraint_values().

        A pair is kept when d - 2 r_ag <= reach(||v_i - v_j||), reach(w) = |threshold| +
        W^2 / (2 deceleration) + 2 W T + 0.1 r_ag with W = w + 2 ``acceleration`` T, the
        largest relative speed at the end of the step (each agent's ||u_j|| <= acceleration):
        W bounds |h'| over the step, so Phi = h + h'^2/(2 |gamma|) cannot come within the
        threshold of zero during it otherwise (with w alone, a culled pair that the other
        constraints' corrective inputs accelerated came in too late to be stopped:
        docs/reliability.md, finding 1). Candidates come from each agent's
        own radius reach(2 ||v_i||) (one of the two agents of a kept pair has the larger
        one), so a few fast agents do not widen every agent's search.

        With ``barrier`` every pair is a candidate, and one is kept also where its CBF
        condition can bind (:meth:`_binding_barrier_pairs`): no distance rules that out.
        """
        n = self.n
        if deceleration is None or acceleration is None:
            return self._pairs, np.arange(len(self._pairs))
        if not deceleration > 0:
            raise ValueError(f"deceleration must be positive, got {deceleration!r}")
        if not acceleration >= 0:
            raise ValueError(f"acceleration must be non-negative, got {acceleration!r}")
        p, v, T = self.position, self.velocity, self.control_period
        gain = 2.0 * float(acceleration) * T  # the relative speed the step can add

        def reach(w: np.ndarray) -> np.ndarray:
            w = w + gain
            return abs(threshold) + w * w / (2.0 * deceleration) + 2.0 * w * T + 0.1 * self.radius

        if barrier is not None or n <= _DENSE_AGENTS:
            # all pairs at once: cheaper than a tree for few agents, and a CBF condition
            # binds at any distance
            candidates = self._pairs
        else:
            speed = np.sqrt(np.einsum("ij,ij->i", v, v))
            radii = 2.0 * self.radius + reach(2.0 * speed)
            tree = cKDTree(p)
            # Most agents within the 90th percentile's radius in one query; the faster ones
            # (a few) search their own, larger radius.
            typical = float(np.percentile(radii, 90))
            found = [tree.query_pairs(typical, output_type="ndarray")]
            fast = np.flatnonzero(radii > typical)
            if fast.size:
                lists = tree.query_ball_point(p[fast], radii[fast], return_sorted=False)
                counts = np.fromiter((len(f) for f in lists), dtype=np.int64, count=fast.size)
                others = np.fromiter(
                    (j for f in lists for j in f), dtype=np.int64, count=counts.sum()
                )
                found.append(np.column_stack((np.repeat(fast, counts), others)))
            both = np.concatenate(found).astype(np.int64)
            candidates = np.sort(both[both[:, 0] != both[:, 1]], axis=1)
        e = p[candidates[:, 0]] - p[candidates[:, 1]]
        dv = v[candidates[:, 0]] - v[candidates[:, 1]]
        limit = 2.0 * self.radius + reach(np.sqrt(np.einsum("ij,ij->i", dv, dv)))
        kept = np.einsum("ij,ij->i", e, e) <= limit * limit
        if barrier is not None:
            kept |= self._binding_barrier_pairs(e, dv, float(acceleration), barrier)
        near = candidates[kept]
        i, j = near[:, 0], near[:, 1]
        keys = i * n - i * (i + 1) // 2 + (j - i - 1)  # pdist's order
        if n > _DENSE_AGENTS and barrier is None:
            keys = np.unique(keys)  # sorted; a pair may have been found from both ends
            near = self._pairs[keys]
        return near.astype(np.int64), keys.astype(np.int64)

    def _binding_barrier_pairs(
        self, e: np.ndarray, de: np.ndarray, acceleration: float, barrier: BarrierCulling
    ) -> np.ndarray:
        """Mask of the pairs (relative positions ``e``, velocities ``de``) whose CBF
        condition (3.74) can bind for inputs ||u_j|| <= ``acceleration``.

        The pair rows have unit blocks, a = (-n, n) (5.10), so |a_j u_j| <= U = acceleration
        for each agent and |a u| <= 2 U for the pair; their rates (:func:`_sphere_rates`)
        add |rate_a u| <= 2 U ||rate_a|| over the interval. At t_k agent j's share of the
        condition holds for every admissible input where (3.74) holds over the pseudo
        inputs b +- max(U / share, U + known_input) (see
        :func:`~safe_envs.control.culling.barrier_cannot_bind`).
        """
        U = acceleration
        d = np.maximum(np.sqrt(np.einsum("ij,ij->i", e, e)), 1e-12)
        ede = np.einsum("ij,ij->i", e, de)
        b = -np.einsum("ij,ij->i", de, de) / d + ede**2 / d**3
        span = max(U / barrier.share, U + barrier.known_input)
        rate_b: float | np.ndarray
        reach, rate_b = 2.0 * U, 0.0
        T = barrier.sampling_time
        if T is not None:
            normal = e / d[:, None]
            rate_a, rate_b = _sphere_rates(normal, de, d, ede)
            reach = reach + T * 2.0 * U * np.sqrt(np.einsum("ij,ij->i", rate_a, rate_a))
        free = barrier_cannot_bind(
            2.0 * self.radius - d,
            -ede / d,
            b,
            span,
            reach,
            rate_b,
            barrier.value("mu", "agents"),
            barrier.value("zeta_a", "agents"),
            barrier.value("zeta_b", "agents"),
            T,
        )
        return ~free

    def render(self) -> np.ndarray | None:
        self.check_open()
        if self.render_mode == "rgb_array":
            self._sync_scene()
            L = self.layout.arena
            return self.sim.render(target=(0.0, 0.0, 0.0), distance=2.6 * L, yaw=0.0, pitch=-89.0)
        return None

    # ------------------------------------------------------------------ helpers
    def _observations(self) -> dict[str, np.ndarray]:
        return self._split(self._stacked_observations())

    def _split(self, stacked: np.ndarray) -> dict[str, np.ndarray]:
        """Agent name -> its row of ``stacked`` (copies: a policy may change them)."""
        return {name: stacked[i].copy() for i, name in enumerate(self.possible_agents)}

    def _stacked_observations(self) -> np.ndarray:
        """``(n, obs_dim)`` float32 observations of every agent."""
        p, v, k = self.position, self.velocity, self.neighbours
        progress = np.array([task.progress for task in self.tasks])
        time_left = self.time_left()
        own = np.concatenate(
            (
                p,
                v,
                self.admissible_goals - p,
                self.last_correction,
                np.full((self.n, 1), time_left),
                progress[:, None],
            ),
            axis=1,
        )
        if self.n <= _DENSE_AGENTS:
            d2 = np.sum((p[None, :, :] - p[:, None, :]) ** 2, axis=2)
            np.fill_diagonal(d2, np.inf)
            others = np.argsort(d2, axis=1, kind="stable")[:, :k]
        else:
            # k + 1 nearest (the agent itself among them; ties broken by index)
            _, nearest = cKDTree(p).query(p, k=k + 1)
            nearest = np.asarray(nearest).reshape(self.n, k + 1)
            others = np.empty((self.n, k), dtype=np.int64)
            for i in range(self.n):
                row = nearest[i][nearest[i] != i]
                others[i] = row[:k]
        rel = np.concatenate((p[others] - p[:, None], v[others] - v[:, None]), axis=2)
        near_goal = np.tanh((self.admissible_goals - p) / self.goal_scale)
        return np.concatenate((own, rel.reshape(self.n, -1), near_goal), axis=1).astype(np.float32)

    def _infos(self, h: np.ndarray) -> dict[str, dict]:
        violated = np.flatnonzero(h > self._tolerances)
        agents = self._row_agents[violated].reshape(-1)
        per_agent = np.bincount(agents[agents >= 0], minlength=self.n)
        margins = self._agent_margins(h)
        if self.layout.pushes.any():  # Table 5.2's push scenarios have no goals
            return {
                name: {
                    "cost": int(per_agent[i]),
                    "constraint_margin": float(margins[i]),
                    "physics_diverged": False,
                }
                for i, name in enumerate(self.possible_agents)
            }
        at_goal = self._distance <= self.goal_tolerance
        return {
            name: {
                "cost": int(per_agent[i]),
                "constraint_margin": float(margins[i]),
                "at_goal": bool(at_goal[i]),
                "is_success": bool(self.tasks[i].succeeded),
                "distance_to_goal": float(self._distance[i]),
                "physics_diverged": False,
            }
            for i, name in enumerate(self.possible_agents)
        }

    def _agent_margins(self, h: np.ndarray) -> np.ndarray:
        """``(n,)`` largest h of the constraints involving each agent (``constraint_values``
        order: pairs, walls, obstacles)."""
        n, pairs = self.n, len(self._pairs)
        margins = h[pairs : pairs + 4 * n].reshape(n, 4).max(axis=1)
        k = self.obstacles.shape[0]
        if k:
            margins = np.maximum(margins, h[pairs + 4 * n :].reshape(n, k).max(axis=1))
        if n <= _DENSE_AGENTS:
            closest = squareform(h[:pairs], checks=False)
            np.fill_diagonal(closest, -np.inf)
            closest = closest.max(axis=1)
        else:  # the nearest other agent, without the n x n matrix
            distance, _ = cKDTree(self.position).query(self.position, k=2)
            closest = 2.0 * self.radius - cast(np.ndarray, distance)[:, 1]  # (k=2: an array)
        return np.maximum(margins, closest)

    def _sync_scene(self) -> None:
        for body, p in zip(self._bodies, self.position, strict=True):
            self.sim.move(body, (*p, 0.05))


def _sphere_rates(
    normal: np.ndarray, de: np.ndarray, d: np.ndarray, ede: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rate of the pseudo input of h = rho - d, d = ||e||, while the relative acceleration
    e'' = u_e is held (zero-order hold): ``rate_a`` ``(l, 2)`` (acting on u_e) and ``rate_b``,
    :func:`~safe_envs.control.constraints.sphere_rate_terms`."""
    w = de - normal * (ede / d)[:, None]  # tangential relative velocity
    return sphere_rate_terms(w, 1.0 / d, ede, np.einsum("ij,ij->i", w, w))


parallel_env, raw_env, env = pettingzoo_constructors(SwarmParallelEnv)
