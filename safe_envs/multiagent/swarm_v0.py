"""swarm_v0: disc robots with double-integrator dynamics in a walled plane (thesis sec. 5.3).

``parallel_env(**kwargs)`` gives the PettingZoo ParallelEnv, ``env(**kwargs)`` its AEC form.
Each agent i is a disc of radius r_ag with p_i'' = u_i, integrated exactly over each control
period (zero-order hold); PyBullet (one client for the whole swarm) holds the scene and
renders it. Constraints (all relative degree 2 in the accelerations):

* ``agents``: h_ij = 2 r_ag - ||p_i - p_j|| (5.10) for every pair i < j (inter-agent);
* ``walls``: each agent's centre stays in the arena (or corridor) shrunk by r_ag
  (environmental, one agent each, Remark 5.2).

Scenarios (``scenario=``): ``"swap"`` (sec. 5.3.1, Table 5.1), ``"trap"`` (Fig. 5.8a, Table
5.2: constant pushes toward a held inner agent), ``"corners"`` (Fig. 5.8b, Table 5.2),
``"circle"`` (antipodal swap of ``n`` agents), ``"corridor"`` (head-on swap in a strip a
little wider than two discs) and ``"random"`` (seeded starts and goals for ``n`` agents).

Action of each agent: acceleration / ``max_acceleration`` in [-1, 1]^2, applied as given (a
safety filter may need more than the policy's range). Observation (float32): own p, p',
goal - p, and for the ``neighbours`` nearest other agents their relative position and
velocity (zero-padded). Reward: progress toward the goal [m] minus 0.01 ||action||^2, plus 1
on arrival. An episode ends when every agent is within ``goal_tolerance`` of its goal
(terminated) or after ``max_cycles`` steps (truncated). ``info[agent]`` has ``cost`` (the
violated constraints involving the agent), ``at_goal`` and ``distance_to_goal``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec, wrappers

from ..control.sharing import check_priorities
from ..envs.base import check_render_mode, require_positive
from ..envs.simulation import GOAL_RGBA, ROBOT_RGBA, WORKSPACE_RGBA, Simulation
from .scenarios import SCENARIOS, layout

__all__ = ["env", "parallel_env", "raw_env"]


class SwarmParallelEnv(ParallelEnv):
    """The swarm as a PettingZoo ParallelEnv (see the module docstring).

    Args:
        scenario: one of ``SCENARIOS``.
        n: number of agents for ``"circle"`` and ``"random"`` (others have their own).
        priorities: task priority c_j per agent (Def. 5.1), for shared filters; default 1.
        start_noise: uniform noise on the start positions [m] (breaks exact symmetry).
        max_acceleration: acceleration per unit action [m/s^2].
        control_period: T_A [s].
        max_cycles: steps until truncation.
        neighbours: how many nearest agents each observation describes.
        goal_tolerance: distance at which an agent counts as arrived [m].
        render_mode: ``"rgb_array"`` or ``"human"``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "swarm_v0",
        "is_parallelizable": True,
        "render_fps": 50,
    }
    #: h above this counts as a violation in ``info[agent]["cost"]`` (the sphere's O(T^3)
    #: sampled-time prediction error for pairs, round-off for walls)
    violation_tolerance: ClassVar[dict[str, float]] = {"agents": 1e-3, "walls": 1e-9}

    def __init__(
        self,
        scenario: str = "random",
        n: int | None = None,
        priorities=None,
        start_noise: float = 0.0,
        max_acceleration: float = 5.0,
        control_period: float = 0.01,
        max_cycles: int = 1000,
        neighbours: int = 4,
        goal_tolerance: float = 0.05,
        render_mode: str | None = None,
    ):
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}, got {scenario!r}")
        if n is not None and (int(n) != n or n < 2):
            raise ValueError(f"n must be an integer >= 2, got {n!r}")
        require_positive(
            max_acceleration=max_acceleration,
            control_period=control_period,
            goal_tolerance=goal_tolerance,
        )
        require_positive(allow_zero=True, start_noise=start_noise)
        if int(max_cycles) != max_cycles or max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        self.scenario = scenario
        self.start_noise = float(start_noise)
        self.max_acceleration = float(max_acceleration)
        self.control_period = float(control_period)
        self.max_cycles = int(max_cycles)
        self.goal_tolerance = float(goal_tolerance)
        self.render_mode = check_render_mode(render_mode, self.metadata["render_modes"])
        self._rng = np.random.default_rng()
        self.layout = layout(scenario, n, np.random.default_rng(0), 0.0)
        count = self.layout.starts.shape[0]
        self.n = count
        self.possible_agents = [f"agent_{i}" for i in range(count)]
        self.agents: list[str] = []
        self.priorities = self._check_priorities(priorities, count)
        self.radius = self.layout.radius
        self.neighbours = int(min(neighbours, count - 1))
        self._pairs = np.array([(i, j) for i in range(count) for j in range(i + 1, count)])
        self._wall_lower, self._wall_upper = self._walls()
        self.constraint_groups = tuple(["agents"] * len(self._pairs) + ["walls"] * (4 * count))
        tolerance = self.violation_tolerance
        self._tolerances = np.array([tolerance[g] for g in self.constraint_groups])
        self._involved = self._involvement()
        obs_dim = 6 + 4 * self.neighbours
        self._observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self._action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.sim = Simulation(timestep=self.control_period, gui=render_mode == "human")
        self._build_scene()
        self.position = self.layout.starts.copy()
        self.velocity = np.zeros_like(self.position)
        self.goals = self.layout.goals.copy()
        self.pushes = self.layout.pushes.copy()
        self._distance = np.linalg.norm(self.goals - self.position, axis=1)
        self.cycle = 0

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_priorities(priorities, count: int) -> np.ndarray:
        if priorities is None:
            return np.ones(count)
        c = check_priorities(priorities)
        if c.shape != (count,):
            raise ValueError(f"priorities must be {count} numbers, one per agent, got {c}")
        return c

    def _walls(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the agents' centres: the arena (and corridor) shrunk by r_ag."""
        L, r = self.layout.arena, self.radius
        upper = np.array([L - r, L - r])
        if self.layout.corridor is not None:
            upper[1] = self.layout.corridor - r
        return -upper, upper

    def _involvement(self) -> np.ndarray:
        """``(constraints, agents)`` mask: which agents each constraint involves."""
        rows = np.zeros((len(self.constraint_groups), self.n), dtype=bool)
        k = len(self._pairs)
        if k:
            rows[np.arange(k), self._pairs[:, 0]] = True
            rows[np.arange(k), self._pairs[:, 1]] = True
        for i in range(self.n):
            rows[k + 4 * i : k + 4 * i + 4, i] = True
        return rows

    def _build_scene(self) -> None:
        sim = self.sim
        L = self.layout.arena
        half_y = self.layout.corridor if self.layout.corridor is not None else L
        sim.add_slab((0.0, 0.0, -0.05), (L, half_y, 0.05), (0.85, 0.85, 0.85, 1.0))
        for centre, extent in (
            ((-L - 0.05, 0.0, 0.1), (0.05, half_y + 0.1, 0.1)),
            ((L + 0.05, 0.0, 0.1), (0.05, half_y + 0.1, 0.1)),
            ((0.0, -half_y - 0.05, 0.1), (L, 0.05, 0.1)),
            ((0.0, half_y + 0.05, 0.1), (L, 0.05, 0.1)),
        ):
            sim.add_slab(centre, extent, WORKSPACE_RGBA)
        self._bodies = [sim.add_cylinder(self.radius, 0.1, ROBOT_RGBA) for _ in range(self.n)]
        self._goal_bodies = [
            sim.add_cylinder(self.goal_tolerance, 0.01, GOAL_RGBA) for _ in range(self.n)
        ]

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """The same space object for every agent and call (PettingZoo's convention)."""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_space

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        current = layout(self.scenario, self.n, self._rng, self.start_noise)
        self.layout = current
        self.position = current.starts.copy()
        self.velocity = np.zeros_like(self.position)
        self.goals = current.goals.copy()
        self.pushes = current.pushes.copy()
        self.cycle = 0
        self.agents = list(self.possible_agents)
        self._distance = np.linalg.norm(self.goals - self.position, axis=1)
        for body, goal in zip(self._goal_bodies, self.goals, strict=True):
            self.sim.move(body, (*goal, 0.0))
        return self._observations(), self._infos(self.constraint_values())

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("swarm_v0: call reset() before step() (the episode has ended)")
        u = self.accelerations(actions)
        T = self.control_period
        self.position = self.position + T * self.velocity + (0.5 * T * T) * u
        self.velocity = self.velocity + T * u
        self.cycle += 1
        distance = np.linalg.norm(self.goals - self.position, axis=1)
        arrived = distance < self.goal_tolerance
        scale = self.max_acceleration**2
        penalty = 0.01 * np.einsum("ij,ij->i", u, u) / scale
        reward = self._distance - distance - penalty + arrived.astype(float)
        self._distance = distance
        h = self.constraint_values()
        observations = self._observations()
        infos = self._infos(h)
        done = bool(arrived.all())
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

    def accelerations(self, actions: dict) -> np.ndarray:
        """``(n, 2)`` accelerations for a dict agent -> action (checked: keys, shape, NaN)."""
        missing = set(self.agents) - set(actions)
        if missing:
            raise ValueError(f"swarm_v0: actions missing for {sorted(missing)}")
        out = np.empty((self.n, 2))
        for i, name in enumerate(self.possible_agents):
            a = np.asarray(actions[name], dtype=float)
            if a.shape != (2,):
                raise ValueError(f"swarm_v0: action of {name} must have shape (2,), got {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"swarm_v0: action of {name} contains NaN or inf: {a}")
            out[i] = a
        return self.max_acceleration * out

    def constraint_values(self) -> np.ndarray:
        """h of every constraint (<= 0 admissible): pairs i < j, then 4 walls per agent."""
        p = self.position
        parts = []
        if len(self._pairs):
            d = np.linalg.norm(p[self._pairs[:, 0]] - p[self._pairs[:, 1]], axis=1)
            parts.append(2.0 * self.radius - d)
        walls = np.concatenate((self._wall_lower - p, p - self._wall_upper), axis=1)
        parts.append(walls.reshape(-1))
        return np.concatenate(parts)

    def render(self):
        if self.render_mode == "rgb_array":
            self._sync_scene()
            L = self.layout.arena
            return self.sim.render(target=(0.0, 0.0, 0.0), distance=2.6 * L, yaw=0.0, pitch=-89.0)
        return None

    def close(self) -> None:
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()

    # ------------------------------------------------------------------ helpers
    def _observations(self) -> dict[str, np.ndarray]:
        p, v = self.position, self.velocity
        rel = p[None, :, :] - p[:, None, :]  # rel[i, j] = p_j - p_i
        dist = np.linalg.norm(rel, axis=2)
        np.fill_diagonal(dist, np.inf)
        nearest = np.argsort(dist, axis=1)[:, : self.neighbours]
        out = {}
        for i, name in enumerate(self.possible_agents):
            parts = [p[i], v[i], self.goals[i] - p[i]]
            for j in nearest[i]:
                parts += [rel[i, j], v[j] - v[i]]
            out[name] = np.concatenate(parts).astype(np.float32)
        return out

    def _infos(self, h: np.ndarray) -> dict[str, dict]:
        violated = h > self._tolerances
        per_agent = (self._involved & violated[:, None]).sum(axis=0)
        return {
            name: {
                "cost": int(per_agent[i]),
                "at_goal": bool(self._distance[i] < self.goal_tolerance),
                "distance_to_goal": float(self._distance[i]),
            }
            for i, name in enumerate(self.possible_agents)
        }

    def _sync_scene(self) -> None:
        for body, p in zip(self._bodies, self.position, strict=True):
            self.sim.move(body, (*p, 0.05))


def parallel_env(**kwargs) -> SwarmParallelEnv:
    """The swarm as a ParallelEnv."""
    return SwarmParallelEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC form without PettingZoo's checking wrappers."""
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs):
    """The AEC form with PettingZoo's usual wrappers (order enforcing)."""
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))
