"""Smooth reference motions for the simulated human hand and the moving obstacles.

Both give position, velocity and acceleration at any time, so the sphere constraints around
them know eta, eta' and eta'' exactly (sec. 3.4.2 derives them from motion tracking).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


class _Segment:
    """A motion over [t0, t0 + duration], held at its ends."""

    duration: float
    t0: float

    @property
    def end_time(self) -> float:
        return self.t0 + self.duration

    def _phase(self, t: float) -> float:
        """s = (t - t0) / duration, clamped to [0, 1]."""
        return min(max((t - self.t0) / self.duration, 0.0), 1.0)


class MinimumJerk(_Segment):
    """Minimum-jerk motion from ``start`` to ``goal`` in ``duration`` seconds.

    q(s) = q0 + (qf - q0)(10 s^3 - 15 s^4 + 6 s^5), s = t / duration: zero velocity and
    acceleration at both ends, the usual model of human reaching motion.
    """

    def __init__(self, start: ArrayLike, goal: ArrayLike, duration: float, t0: float = 0.0) -> None:
        if not duration > 0:
            raise ValueError(f"duration must be positive, got {duration}")
        self.start = np.asarray(start, dtype=float)
        self.delta = np.asarray(goal, dtype=float) - self.start
        self.duration = float(duration)
        self.t0 = float(t0)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at time ``t`` (held at the ends)."""
        T = self.duration
        s = self._phase(t)
        s2 = s * s
        shape = s2 * s * (10.0 - 15.0 * s + 6.0 * s2)
        rate = s2 * (30.0 - 60.0 * s + 30.0 * s2) / T
        curvature = s * (60.0 - 180.0 * s + 120.0 * s2) / (T * T)
        return self.start + shape * self.delta, rate * self.delta, curvature * self.delta


class HermiteSegment(_Segment):
    """The cubic of sec. 4.5.3 from (q0, q0') to (qf, qf') in ``duration`` seconds.

    q = (1 - s) q0 + s qf + (s - s^2)(d1 (1 - s) + d2 s) with d1 = t_T q0' - (qf - q0),
    d2 = -t_T qf' + (qf - q0), s = t / t_T; expanded to q0 + c1 s + c2 s^2 + c3 s^3.
    """

    def __init__(
        self,
        start: ArrayLike,
        start_velocity: ArrayLike,
        goal: ArrayLike,
        goal_velocity: ArrayLike,
        duration: float,
        t0: float = 0.0,
    ) -> None:
        if not duration > 0:
            raise ValueError(f"duration must be positive, got {duration}")
        q0, qf = np.asarray(start, float), np.asarray(goal, float)
        T = float(duration)
        d1 = T * np.asarray(start_velocity, float) - (qf - q0)
        d2 = -T * np.asarray(goal_velocity, float) + (qf - q0)
        self.q0 = q0
        self.c1, self.c2, self.c3 = qf - q0 + d1, d2 - 2.0 * d1, d1 - d2
        self.duration, self.t0 = T, float(t0)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at ``t``; outside the segment the position is
        held (velocity and acceleration zero)."""
        T = self.duration
        s = self._phase(t)
        position = self.q0 + s * (self.c1 + s * (self.c2 + s * self.c3))
        if not self.t0 <= t <= self.end_time:
            return position, np.zeros_like(position), np.zeros_like(position)
        velocity = (self.c1 + s * (2.0 * self.c2 + 3.0 * s * self.c3)) / T
        acceleration = (2.0 * self.c2 + 6.0 * s * self.c3) / (T * T)
        return position, velocity, acceleration


class QuinticSegment(_Segment):
    """A quintic from (q0, q0') to (qf, qf') in ``duration`` seconds with zero acceleration
    at both ends, so that segments joined end to end form a C2 path: the acceleration is
    continuous (zero at every waypoint) and the jerk bounded, the smoothness Lemma 3.7's
    bounded rates of a and b assume for a moving sphere. With q0' = qf' = 0 it is the
    minimum-jerk motion (:class:`MinimumJerk`).

    q = q0 + V0 s + c3 s^3 + c4 s^4 + c5 s^5, s = t / t_T, V = t_T q': c3 = 10 D - 6 V0 -
    4 Vf, c4 = -15 D + 8 V0 + 7 Vf, c5 = 6 D - 3 V0 - 3 Vf with D = qf - q0.
    """

    def __init__(
        self,
        start: ArrayLike,
        start_velocity: ArrayLike,
        goal: ArrayLike,
        goal_velocity: ArrayLike,
        duration: float,
        t0: float = 0.0,
    ) -> None:
        if not duration > 0:
            raise ValueError(f"duration must be positive, got {duration}")
        q0, qf = np.asarray(start, float), np.asarray(goal, float)
        T = float(duration)
        D, V0, Vf = (
            qf - q0,
            T * np.asarray(start_velocity, float),
            T * np.asarray(goal_velocity, float),
        )
        self.q0, self.c1 = q0, V0
        self.c3 = 10.0 * D - 6.0 * V0 - 4.0 * Vf
        self.c4 = -15.0 * D + 8.0 * V0 + 7.0 * Vf
        self.c5 = 6.0 * D - 3.0 * V0 - 3.0 * Vf
        self.duration, self.t0 = T, float(t0)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at ``t``; outside the segment the position is
        held (velocity and acceleration zero)."""
        T = self.duration
        s = self._phase(t)
        c1, c3, c4, c5 = self.c1, self.c3, self.c4, self.c5
        position = self.q0 + s * (c1 + s * s * (c3 + s * (c4 + s * c5)))
        if not self.t0 <= t <= self.end_time:
            return position, np.zeros_like(position), np.zeros_like(position)
        velocity = (c1 + s * s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5))) / T
        acceleration = s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5)) / (T * T)
        return position, velocity, acceleration


#: the segments a :class:`WaypointPath` joins: ``"minimum_jerk"`` (:class:`QuinticSegment`,
#: C2) or ``"cubic"`` (:class:`HermiteSegment`, C1: the acceleration jumps at waypoints)
SEGMENTS: dict[str, type[HermiteSegment] | type[QuinticSegment]] = {
    "minimum_jerk": QuinticSegment,
    "cubic": HermiteSegment,
}


class WaypointPath:
    """An endless spline through random waypoints, one segment each: C2 quintics
    (``motion="minimum_jerk"``, the default) or the C1 cubics of sec. 4.5.3
    (``motion="cubic"``).

    Args:
        rng: the env's ``np_random``.
        start: initial position.
        lower, upper: the box the waypoints are drawn from.
        speed: mean speed [m/s]; each segment lasts distance / speed.
        max_speed_at_waypoints: waypoint velocities are drawn up to this fraction of ``speed``.
        motion: the segments, a key of :data:`SEGMENTS`.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        start: ArrayLike,
        lower: ArrayLike,
        upper: ArrayLike,
        speed: float,
        max_speed_at_waypoints: float = 0.5,
        motion: str = "minimum_jerk",
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        if motion not in SEGMENTS:
            raise ValueError(f"motion must be one of {', '.join(SEGMENTS)}, got {motion!r}")
        self.motion = motion
        self._segment_type = SEGMENTS[motion]
        self.rng = rng
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.speed = float(speed)
        self.waypoint_speed = float(max_speed_at_waypoints) * self.speed
        start = np.asarray(start, float)
        self.segment = self._next(start, np.zeros_like(start), 0.0)

    def _next(
        self, start: np.ndarray, velocity: np.ndarray, t0: float
    ) -> HermiteSegment | QuinticSegment:
        goal = self.rng.uniform(self.lower, self.upper)
        direction = self.rng.normal(size=start.shape)
        direction /= max(float(np.linalg.norm(direction)), 1e-12)
        goal_velocity = direction * self.rng.uniform(0.0, self.waypoint_speed)
        duration = max(np.linalg.norm(goal - start) / self.speed, 0.5)
        return self._segment_type(start, velocity, goal, goal_velocity, duration, t0)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at ``t``; ``t`` must not decrease between calls."""
        while t > self.segment.end_time:
            end = self.segment.end_time
            position, velocity, _ = self.segment(end)
            self.segment = self._next(position, velocity, end)
        return self.segment(t)
