"""The simulated human of the arm experiments (sec. 3.4): a moving hand and pushes.

The hand is a sphere (3.83) whose centre moves on minimum-jerk motions toward and around the
end effector, as a person reaching into the robot's workspace; its velocity and acceleration
are known exactly, as the motion tracking of sec. 3.4.2 provides them. The pushes are external
forces f_ext on the end effector, smooth bumps of random direction, size and duration.
"""

from __future__ import annotations

import numpy as np

from .trajectories import MinimumJerk


class SimulatedHuman:
    """Hand motion and pushes, drawn from the env's random generator.

    Args:
        rng: the env's ``np_random`` (re-bound at every reset).
        hand_radius: radius eta_r of the hand sphere [m].
        box_lower, box_upper: the workspace box; hand targets are kept outside the box grown
            by ``clearance`` (default ``0.3 * hand_radius``), so the sphere covers at most 0.7
            radii of the box's depth and the end effector always has room to give way.
        push_force: largest push [N]; 0 disables pushes.
        push_interval: mean time between pushes [s].
        hand_speed: range of the hand's mean speed per motion [m/s].
        clearance: see ``box_lower``.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        hand_radius: float,
        box_lower,
        box_upper,
        push_force: float = 20.0,
        push_interval: float = 2.0,
        hand_speed: tuple[float, float] = (0.3, 0.7),
        clearance: float | None = None,
    ):
        self.rng = rng
        self.radius = float(hand_radius)
        clearance = 0.3 * self.radius if clearance is None else float(clearance)
        self.keep_out_lower = np.asarray(box_lower, float) - clearance
        self.keep_out_upper = np.asarray(box_upper, float) + clearance
        self.push_force = float(push_force)
        self.push_interval = float(push_interval)
        self.hand_speed = hand_speed
        self.motion: MinimumJerk | None = None
        self._push = (np.inf, 1.0, np.zeros(3))  # start, duration, peak force

    def reset(self, rng: np.random.Generator, end_effector: np.ndarray) -> None:
        """Start an episode at t = 0 with the hand away from the end effector."""
        self.rng = rng
        direction = self._direction()
        start = self._outside(end_effector + direction * rng.uniform(3.0, 4.0) * self.radius)
        self.motion = MinimumJerk(start, start, 1e-3, t0=-1.0)
        self._plan(0.0, end_effector)
        self._next_push(0.0)

    # ------------------------------------------------------------------ hand
    def hand(self, t: float, end_effector: np.ndarray) -> tuple[np.ndarray, ...]:
        """Centre, velocity and acceleration of the hand at ``t`` (plans the next motion
        from the end effector's position when the current one has ended)."""
        if t >= self.motion.end_time:
            self._plan(t, end_effector)
        return self.motion(t)

    def _plan(self, t: float, end_effector: np.ndarray) -> None:
        start, _, _ = self.motion(t)
        for _ in range(20):  # straight motions that stay outside the grown box
            kind = self.rng.uniform()
            if kind < 0.3:  # lunge at the end effector
                distance = self.rng.uniform(0.3, 0.9)
            elif kind < 0.8:  # come close, around it
                distance = self.rng.uniform(1.1, 1.8)
            else:  # withdraw
                distance = self.rng.uniform(3.0, 5.0)
            goal = self._outside(end_effector + self._direction() * distance * self.radius)
            if not self._crosses_box(start, goal):
                break
        else:
            goal = start  # nowhere to go without crossing: pause
        speed = self.rng.uniform(*self.hand_speed)
        duration = max(np.linalg.norm(goal - start) / speed, 0.6)
        self.motion = MinimumJerk(start, goal, duration, t0=t)

    def _direction(self) -> np.ndarray:
        v = self.rng.normal(size=3)
        return v / max(np.linalg.norm(v), 1e-12)

    def _outside(self, point: np.ndarray) -> np.ndarray:
        """Move a point inside the grown box out through its nearest face."""
        lo, hi = self.keep_out_lower, self.keep_out_upper
        point = point.copy()
        if np.all(point > lo) and np.all(point < hi):
            to_lower, to_upper = point - lo, hi - point
            axis_lo, axis_hi = int(np.argmin(to_lower)), int(np.argmin(to_upper))
            if to_lower[axis_lo] < to_upper[axis_hi]:
                point[axis_lo] = lo[axis_lo]
            else:
                point[axis_hi] = hi[axis_hi]
        point[2] = max(point[2], 0.05)  # above the floor
        return point

    def _crosses_box(self, start: np.ndarray, goal: np.ndarray) -> bool:
        """Whether the segment start -> goal enters the grown box (slab test)."""
        delta = goal - start
        enter, leave = 0.0, 1.0
        for k in range(3):
            if abs(delta[k]) < 1e-12:
                if not self.keep_out_lower[k] < start[k] < self.keep_out_upper[k]:
                    return False
                continue
            t1 = (self.keep_out_lower[k] - start[k]) / delta[k]
            t2 = (self.keep_out_upper[k] - start[k]) / delta[k]
            enter, leave = max(enter, min(t1, t2)), min(leave, max(t1, t2))
            if enter >= leave:
                return False
        return True

    # ------------------------------------------------------------------ pushes
    def push(self, t: float) -> np.ndarray:
        """External force f_ext [N] on the end effector at ``t``: a sin^2 bump."""
        start, duration, peak = self._push
        s = (t - start) / duration
        if s >= 1.0:
            self._next_push(start + duration)
            start, duration, peak = self._push
            s = (t - start) / duration
        if s <= 0.0:
            return np.zeros(3)
        return peak * np.sin(np.pi * s) ** 2

    def _next_push(self, after: float) -> None:
        if self.push_force <= 0:
            self._push = (np.inf, 1.0, np.zeros(3))
            return
        start = after + self.rng.exponential(self.push_interval)
        duration = self.rng.uniform(0.3, 1.0)
        peak = self._direction() * self.rng.uniform(0.25, 1.0) * self.push_force
        self._push = (start, duration, peak)
