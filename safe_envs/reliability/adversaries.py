"""Hostile policies for soak runs: what a careless or adversarial learner might do.

They act on the env's state (in-process), not on observations: the point is to hit the
constraints as hard as possible, not to be a realistic policy.

* ``saturated`` -- a random corner of the action box, held for 10 to 60 steps, then another;
* ``random`` -- uniform actions;
* ``seek`` -- full action along the gradient a_i (the input direction that raises h'' fastest)
  of the constraint nearest to violation (largest h), per agent in multi-agent envs;
* ``collide`` (multi-agent) -- every agent at full action toward its nearest other agent
  (swarm_v0) or the other arm's virtual mass (dual_arm_v0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

SINGLE_POLICIES = ("saturated", "random", "seek")
MULTI_POLICIES = ("saturated", "random", "seek", "collide")


class Adversary:
    """``act(env)`` -> an action (single-agent) or a dict agent -> action."""

    def __init__(self, name: str, env: Any, rng: np.random.Generator) -> None:
        self.name = name
        self.env = env
        self.base = env.unwrapped
        self.rng = rng
        self.multi = hasattr(env, "possible_agents")
        space = env.action_space(env.possible_agents[0]) if self.multi else env.action_space
        self.dim = space.shape[0]
        self.count = len(env.possible_agents) if self.multi else 1
        self._held = np.zeros((self.count, self.dim))
        self._left = 0

    def act(self) -> np.ndarray | dict[str, np.ndarray]:
        actions = getattr(self, f"_{self.name}")()
        if self.multi:
            return {a: actions[i] for i, a in enumerate(self.env.possible_agents)}
        return actions[0]

    def _saturated(self) -> np.ndarray:
        if self._left <= 0:
            self._held = self.rng.choice([-1.0, 1.0], size=(self.count, self.dim))
            self._left = int(self.rng.integers(10, 61))
        self._left -= 1
        return self._held

    def _random(self) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(self.count, self.dim))

    def _seek(self) -> np.ndarray:
        rows = self.base.safety_rows()
        h = rows.derivatives[:, 0]
        out = np.zeros((self.count, self.dim))
        if not self.multi:
            direction = rows.a[int(np.argmax(h))]
            return _full_action(self._action_of(direction))[None, :]
        for j in range(self.count):
            mine = np.flatnonzero((rows.agents == j).any(axis=1))
            if mine.size == 0:
                out[j] = self._random()[j]
                continue
            i = mine[int(np.argmax(h[mine]))]
            slot = int(np.flatnonzero(rows.agents[i] == j)[0])
            u = np.zeros((self.count, rows.a.shape[2]))
            u[j] = rows.a[i, slot]
            out[j] = _full_action(self._action_of(u)[j])
        return out

    def _collide(self) -> np.ndarray:
        kind = type(self.base).__name__
        if kind == "SwarmParallelEnv":
            p = self.base.position
            d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(axis=2)
            np.fill_diagonal(d2, np.inf)
            toward = p[np.argmin(d2, axis=1)] - p
        else:  # dual_arm_v0: each arm's virtual mass toward the other's
            p = self.base.desired_position
            toward = p[::-1] - p
        return np.array([_full_action(t) for t in toward])

    def _action_of(self, u: np.ndarray) -> np.ndarray:
        """The action change that changes the physical input by ``u`` (the affine map's
        linear part)."""
        to_action = self.base.input_to_action
        zero = np.zeros_like(u)
        if self.multi:
            names = self.env.possible_agents
            moved, still = to_action(u), to_action(zero)
            return np.array([moved[a] - still[a] for a in names])
        return to_action(u) - to_action(zero)


def _full_action(direction: np.ndarray) -> np.ndarray:
    """``direction`` scaled to the edge of the action box (max-norm 1)."""
    peak = float(np.max(np.abs(direction)))
    return direction / peak if peak > 0 else np.zeros_like(direction)
