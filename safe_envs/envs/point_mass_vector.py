"""SafePointMass-v0 natively vectorized: N exact double integrators stepped together in numpy,
filtered in one :meth:`~safe_envs.control.CorrectiveControl.filter_batch` per step.

``gym.make_vec("safe_envs/SafePointMass-v0", num_envs=N, vectorization_mode=
"vector_entry_point", filter="cbf")`` (the id's default vectorization mode). No PyBullet in
the loop: the disc's motion is the closed form of :class:`~.point_mass.SafePointMassEnv`,
the obstacles' splines are evaluated for all envs at once (each env's
:class:`~.trajectories.WaypointPath` draws its next waypoint from the env's own generator
when a segment ends), the rows come from :meth:`~safe_envs.control.ConstraintSet.
linearize_batch` with every env's obstacle centres.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, cast

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..control import CorrectiveControl
from ..control._validation import integer, positive_bound
from .point_mass import SafePointMassEnv
from .trajectories import WaypointPath

FILTERS = ("none", "invariance", "cbf")


class SafePointMassVectorEnv(VectorEnv):
    """``num_envs`` SafePointMass-v0 episodes, each behind its own SafetyFilter (``filter``)
    or bare (``"none"``), as one Gymnasium vector env.

    Every env is the single env's: the same dynamics, obstacles, task, reward, observation
    and info keys, each env with its own generator (``reset(seed=s)`` seeds env i with
    s + i, as Gymnasium's ``SyncVectorEnv`` does), auto-reset on the next step
    (``AutoresetMode.NEXT_STEP``), truncation after ``max_episode_steps``. With the same
    seeds and actions the trajectories are those of ``SyncVectorEnv`` over
    ``SafetyFilter(gym.make("safe_envs/SafePointMass-v0"))`` up to rounding (the rows of
    all envs come from one batched linearization; ``tests/envs/test_point_mass_vector.py``).

    Args:
        num_envs: N.
        max_episode_steps: the horizon (Gymnasium passes the registered 1000).
        filter: ``"none"``, ``"invariance"`` (sampled-time) or ``"cbf"``.
        filter_kwargs: the :class:`~safe_envs.wrappers.SafetyFilter` parameters (gamma, mu,
            zeta_a, zeta_b, weights, input bounds, ``record_time``, ...), validated by it.
        max_action: the largest action component |a_i| taken (10 by default, as the
            filter's; also for ``"none"``): a larger one is a ValueError naming the env.
        **env_kwargs: :class:`~.point_mass.SafePointMassEnv`'s, but for ``render_mode`` and
            ``obstacle_uncertainty`` (use ``vectorization_mode="sync"`` for those).
    """

    metadata: dict[str, Any] = {  # noqa: RUF012
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        num_envs: int,
        max_episode_steps: int = 1000,
        filter: str = "none",
        filter_kwargs: Mapping[str, Any] | None = None,
        max_action: float = 10.0,
        **env_kwargs: Any,
    ) -> None:
        self.num_envs = integer(num_envs, "num_envs", minimum=1)
        self.max_episode_steps = integer(max_episode_steps, "max_episode_steps", minimum=1)
        if filter not in FILTERS:
            raise ValueError(f"filter must be one of {FILTERS}, got {filter!r}")
        for key in ("render_mode", "obstacle_uncertainty"):
            if env_kwargs.get(key) is not None:
                raise ValueError(
                    f"the vectorized SafePointMass-v0 has no {key}; use "
                    "gym.make_vec(..., vectorization_mode='sync') for it"
                )
        self.max_action = positive_bound(max_action, "max_action")
        # One single env holds the validated parameters, spaces, constraints and admissible
        # goal; its PyBullet scene is not needed.
        self.single = SafePointMassEnv(**env_kwargs)
        self.single.close()
        self.filter_name = filter
        self.control: CorrectiveControl | None = None
        self.record_time = False
        if filter != "none":
            from ..wrappers import SafetyFilter

            options = dict(filter_kwargs or {})
            for key, where in (("method", "filter"), ("max_action", "max_action")):
                if key in options:
                    raise ValueError(
                        f"filter_kwargs may not give {key!r}: it is the vector env's own "
                        f"argument {where!r}"
                    )
            flt = SafetyFilter(self.single, method=filter, max_action=self.max_action, **options)
            self.control = flt.batch_control()
            self.record_time = flt.record_time
        elif filter_kwargs:
            raise ValueError(f"filter options {sorted(filter_kwargs)} need a filter")
        self.single_observation_space = self.single.observation_space
        self.single_action_space = self.single.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.spec = None

        N, k = self.num_envs, self.single.n_obstacles
        self._scale = self.single.input_scale
        self._input_maps = np.broadcast_to(np.eye(2), (N, 2, 2))
        self._tolerances = self.single.tolerances()
        self._masks = self.single._group_masks()
        self._horizon = self.single.episode_steps()
        self._rngs: list[np.random.Generator | None] = [None] * N
        self._paths: list[list[WaypointPath]] = [[] for _ in range(N)]
        self.position = np.zeros((N, 2))
        self.velocity = np.zeros((N, 2))
        self.time = np.zeros(N)
        self.elapsed = np.zeros(N, dtype=np.int64)
        self.held = np.zeros(N, dtype=np.int64)
        self.succeeded = np.zeros(N, dtype=bool)
        self.episode_cost = np.zeros(N, dtype=np.int64)
        self.policy_action = np.zeros((N, 2))
        self.last_correction = np.zeros((N, 2))
        # the current spline segment of each (env, obstacle): q0 + c1 s + c2 s^2 + c3 s^3
        # (cubic), q0 + c1 s + c3 s^3 + c4 s^4 + c5 s^5 (minimum jerk)
        self._cubic = self.single.obstacle_motion == "cubic"
        self._terms = ("q0", "c1", "c2", "c3") if self._cubic else ("q0", "c1", "c3", "c4", "c5")
        self._segment = {name: np.zeros((N, k, 2)) for name in self._terms}
        self._t0 = np.zeros((N, k))
        self._duration = np.ones((N, k))
        self.centers = np.zeros((N, k, 2))
        self.center_velocities = np.zeros((N, k, 2))
        self.center_accelerations = np.zeros((N, k, 2))
        self._autoreset = np.zeros(N, dtype=bool)
        self._started = False

    # ------------------------------------------------------------------ episodes
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if options:
            raise ValueError(f"the vectorized SafePointMass-v0 takes no reset options: {options}")
        N = self.num_envs
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(N)]
        else:
            seeds = list(seed)
            if len(seeds) != N:
                raise ValueError(f"seed must be an int or a list of {N} seeds, got {len(seeds)}")
        everyone = np.ones(N, dtype=bool)
        self._reset_envs(everyone, seeds)
        self._started = True
        self._autoreset[:] = False
        return self._observations(), self._reset_info(everyone)

    def _reset_envs(self, mask: np.ndarray, seeds: list[int | None] | None = None) -> None:
        single = self.single
        for e in np.flatnonzero(mask):
            seed = None if seeds is None else seeds[e]
            if seed is not None or self._rngs[e] is None:
                self._rngs[e] = seeding.np_random(seed)[0]
            self._paths[e] = single.obstacle_paths(cast(np.random.Generator, self._rngs[e]))
            for o, path in enumerate(self._paths[e]):
                self._load_segment(int(e), o, path)
        self.position[mask] = single.start
        self.velocity[mask] = 0.0
        self.time[mask] = 0.0
        self.elapsed[mask] = 0
        self.held[mask] = 0
        self.succeeded[mask] = False
        self.episode_cost[mask] = 0
        self.policy_action[mask] = 0.0
        self.last_correction[mask] = 0.0
        self._move_obstacles(mask)

    def _load_segment(self, e: int, o: int, path: WaypointPath) -> None:
        segment = path.segment
        for name in self._terms:
            self._segment[name][e, o] = getattr(segment, name)
        self._t0[e, o], self._duration[e, o] = segment.t0, segment.duration

    def _move_obstacles(self, mask: np.ndarray) -> None:
        """Every obstacle of the envs in ``mask`` at the env's time: the segment of its
        :class:`~.trajectories.WaypointPath` (:meth:`~.trajectories.QuinticSegment.__call__`
        or :meth:`~.trajectories.HermiteSegment.__call__`, for all at once)."""
        if not self.single.n_obstacles:
            return
        t = self.time[mask][:, None]
        ended = np.argwhere(t > self._t0[mask] + self._duration[mask])
        if len(ended):
            envs = np.flatnonzero(mask)
            for row, o in ended:
                e = int(envs[row])
                path = self._paths[e][o]
                path(float(self.time[e]))  # draws the next waypoints from env e's generator
                self._load_segment(e, int(o), path)
        T = self._duration[mask]
        s = np.minimum(np.maximum((t - self._t0[mask]) / T, 0.0), 1.0)[..., None]
        seg = {name: value[mask] for name, value in self._segment.items()}
        T = T[..., None]
        if self._cubic:
            c1, c2, c3 = seg["c1"], seg["c2"], seg["c3"]
            self.centers[mask] = seg["q0"] + s * (c1 + s * (c2 + s * c3))
            self.center_velocities[mask] = (c1 + s * (2.0 * c2 + 3.0 * s * c3)) / T
            self.center_accelerations[mask] = (2.0 * c2 + 6.0 * s * c3) / (T * T)
            return
        c1, c3, c4, c5 = seg["c1"], seg["c3"], seg["c4"], seg["c5"]
        self.centers[mask] = seg["q0"] + s * (c1 + s * s * (c3 + s * (c4 + s * c5)))
        self.center_velocities[mask] = (c1 + s * s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5))) / T
        self.center_accelerations[mask] = s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5)) / (T * T)

    # ------------------------------------------------------------------ steps
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        policy = self._checked(actions)
        resetting = self._autoreset.copy()
        stepping = ~resetting
        u_nominal = self._scale * policy
        start = time.perf_counter()
        u_safe, report = self._filter(u_nominal, stepping)
        solve_time = (time.perf_counter() - start) / max(int(stepping.sum()), 1)
        # the action that applies u_safe, and the input it applies (the single env's
        # input_to_action, then action_to_input)
        applied = policy if self.control is None else u_safe / self._scale
        u = self._scale * applied
        s = stepping
        self.policy_action[s] = policy[s]
        self.last_correction[s] = applied[s] - policy[s]
        self.elapsed[s] += 1
        T = self.single.control_period
        self.position[s] = self.position[s] + T * self.velocity[s] + (0.5 * T * T) * u[s]
        self.velocity[s] = self.velocity[s] + T * u[s]
        self.time[s] += T
        self._move_obstacles(s)
        distance = np.linalg.norm(self.single.admissible_goal - self.position, axis=1)
        within = np.isfinite(distance) & (distance <= self.single.task.tolerance)
        self.held[s] = np.where(within[s], self.held[s] + 1, 0)
        self.succeeded[s] |= self.held[s] >= self.single.task.hold_steps
        if resetting.any():
            self._reset_envs(resetting)
        observations = self._observations()
        h = self._values()
        info = self._info(h)
        violated = info["cost"]
        self.episode_cost[s] += violated[s]
        info["episode_cost"] = self.episode_cost.copy()
        info["applied_input"] = np.where(s[:, None], u, 0.0)
        reward = self._reward(policy)
        reward[resetting] = 0.0
        terminated = self.succeeded & s
        truncated = (self.elapsed >= self.max_episode_steps) & s
        if self.control is not None:
            info["safety"] = self._safety_info(u_nominal, u_safe, report, h, solve_time, s)
            info["_safety"] = np.ones(self.num_envs, dtype=bool)
        self._autoreset = terminated | truncated
        return observations, reward, terminated, truncated, info

    def _checked(self, actions: Any) -> np.ndarray:
        policy = np.asarray(actions, dtype=float)
        shape = (self.num_envs, 2)
        if policy.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {policy.shape}")
        bad = ~np.isfinite(policy).all(axis=1)
        if bad.any():
            e = int(np.flatnonzero(bad)[0])
            raise ValueError(f"actions[{e}] contains NaN or inf: {policy[e]}")
        big = np.abs(policy).max(axis=1) > self.max_action
        if big.any():
            e = int(np.flatnonzero(big)[0])
            raise ValueError(f"actions[{e}] = {policy[e]} exceeds max_action = {self.max_action}")
        return policy

    def _filter(self, u_nominal: np.ndarray, stepping: np.ndarray) -> tuple[np.ndarray, Any]:
        if self.control is None:
            return u_nominal, None
        constraints = self.single.told_constraints
        spheres = getattr(self.single, "obstacle_constraint", None)
        if spheres is not None:  # every env's centres: the rows' batch axis (N, k, 2)
            with spheres.moved(self.centers, self.center_velocities, self.center_accelerations):
                rows = constraints.linearize_batch(self.position, self.velocity, self._input_maps)
        else:
            rows = constraints.linearize_batch(self.position, self.velocity, self._input_maps)
        self._rows_h = rows.h
        return self.control.filter_batch(u_nominal, rows)

    # ------------------------------------------------------------------ what the envs report
    def _values(self) -> np.ndarray:
        """h of every env's constraints at its state, ``(N, l)``, in the rows' order."""
        parts = []
        for con, _ in self.single.constraints.items:
            if con is getattr(self.single, "obstacle_constraint", None):
                d = np.linalg.norm(self.position[:, None, :] - self.centers, axis=2)
                parts.append(con.sign * (con.radii - d))
            else:
                normals = cast(Any, con).normals
                parts.append(self.position @ normals.T - cast(Any, con).offsets)
        return np.concatenate(parts, axis=1)

    def _observations(self) -> np.ndarray:
        N = self.num_envs
        single = self.single
        parts = [
            self.position,
            self.velocity,
            single.admissible_goal - self.position,
            self.last_correction,
            np.maximum(0.0, 1.0 - self.elapsed / self._horizon)[:, None],
            np.minimum(1.0, self.held / single.task.hold_steps)[:, None],
        ]
        if single.n_obstacles:
            parts.append((self.centers - self.position[:, None, :]).reshape(N, -1))
            parts.append(self.center_velocities.reshape(N, -1))
        return np.concatenate(parts, axis=1).astype(np.float32)

    def _reward(self, policy: np.ndarray) -> np.ndarray:
        single = self.single
        reward = -np.linalg.norm(self.position - single.admissible_goal, axis=1)
        reward = reward / single.distance_scale
        reward = reward + np.where(self.succeeded, single.success_bonus, 0.0)
        return reward - single.action_cost * np.einsum("ij,ij->i", policy, policy)

    def _info(self, h: np.ndarray) -> dict[str, Any]:
        N = self.num_envs
        violated = h > self._tolerances
        everyone = np.ones(N, dtype=bool)
        info: dict[str, Any] = {
            "cost": violated.sum(axis=1).astype(np.int64),
            "constraint_margin": h.max(axis=1),
            "physics_diverged": np.zeros(N, dtype=bool),
        }
        for key, mask in self._masks.items():
            info[key] = violated[:, mask].sum(axis=1).astype(np.int64)
        distance = np.linalg.norm(self.single.admissible_goal - self.position, axis=1)
        info.update(
            position=self.position.copy(),
            distance_to_goal=distance,
            admissible_goal=np.broadcast_to(self.single.admissible_goal, (N, 2)).copy(),
            is_success=self.succeeded.copy(),
        )
        for key in list(info):
            info[f"_{key}"] = everyone
        info["episode_cost"] = self.episode_cost.copy()
        info["_episode_cost"] = everyone
        info["applied_input"] = np.zeros((N, 2))
        info["_applied_input"] = everyone
        return info

    def _reset_info(self, mask: np.ndarray) -> dict[str, Any]:
        h = self._values()
        info = self._info(h)
        if self.control is not None:
            info["safety"] = self._safety_info(
                np.zeros((self.num_envs, 2)), np.zeros((self.num_envs, 2)), None, h, 0.0, ~mask
            )
            info["_safety"] = np.ones(self.num_envs, dtype=bool)
        return info

    def _safety_info(
        self,
        u_nominal: np.ndarray,
        u_safe: np.ndarray,
        report: Any,
        h: np.ndarray,
        solve_time: float,
        stepped: np.ndarray,
    ) -> dict[str, Any]:
        """``info["safety"]`` of every env as Gymnasium's vector envs stack a SafetyFilter's:
        the filter call's report where the env stepped, the reset values where it reset."""
        N = self.num_envs
        resetting = ~stepped
        nothing = np.zeros((N, 2))
        intervened = np.zeros(N, dtype=bool)
        correction = np.zeros(N)
        active = np.zeros(N, dtype=np.int64)
        margin = h.max(axis=1) if h.shape[1] else np.full(N, -np.inf)
        feasible = np.ones(N, dtype=bool)
        path = np.full(N, "reset", dtype=object)
        status = np.full(N, "not called", dtype=object)
        fallback = np.full(N, None, dtype=object)
        solver = np.full(N, None, dtype=object)
        if report is not None:
            rows_h = self._rows_h
            intervened[stepped] = report.intervened[stepped]
            correction[stepped] = report.correction[stepped]
            active[stepped] = report.active.sum(axis=1)[stepped]
            margin[stepped] = rows_h.max(axis=1)[stepped] if rows_h.shape[1] else -np.inf
            feasible[stepped] = report.feasible[stepped]
            path[stepped] = np.array(report.path, dtype=object)[stepped]
            for e, general in report.general.items():
                if stepped[e]:
                    status[e] = general.solver_status
                    fallback[e] = general.fallback
                    solver[e] = general.solver
        everyone = np.ones(N, dtype=bool)
        times: np.ndarray = np.full(N, None, dtype=object)
        if self.record_time:
            times = np.where(resetting, 0.0, solve_time)
        safety = {
            "intervened": intervened,
            "correction_norm": correction,
            "active_count": active,
            "margin": margin,
            "feasible": feasible,
            "solver_status": status,
            "path": path,
            "fallback": fallback,
            "solver": solver,
            "nominal_input": np.where(resetting[:, None], nothing, u_nominal),
            "applied_input": np.where(resetting[:, None], nothing, u_safe),
            "solve_time": times,
            "method": np.full(N, self.filter_name, dtype=object),
        }
        for key in list(safety):
            safety[f"_{key}"] = everyone
        return safety

    def close_extras(self, **kwargs: Any) -> None:
        self.single.close()


__all__ = ["SafePointMassVectorEnv"]
