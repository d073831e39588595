"""The simulated human of the arm experiments (sec. 3.4): a moving hand, its tracker, pushes.

The hand is a sphere (3.83) whose centre moves on minimum-jerk motions toward and around the
end effector, as a person reaching into the robot's workspace; its velocity and acceleration
are known exactly, as the motion tracking of sec. 3.4.2 provides them. The pushes are external
forces f_ext on the end effector, smooth bumps of random direction, size and duration.

:class:`HandTracker` is the tracker between the hand and the safety filter: it passes the
hand's state on as time-stamped readings, injects the faults of a :class:`TrackerFault`
(a frozen stream, dropped readings, a jump of the hand) and handles them -- a stale reading
is not trusted as a static hand but widened by the distance the hand can have moved since
(a bounded-uncertainty argument as in thesis sec. 4.1, with a bound that grows with the
reading's age), and a jump that no hand can make in one period is flagged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from ..control._validation import as_array, finite, fraction, integer, positive
from .trajectories import MinimumJerk

#: the peak speed of a minimum-jerk motion per unit of its mean speed (s = 1/2 in 30 s^2 (1-s)^2)
MINIMUM_JERK_PEAK = 1.875
TRACKER_FAULTS = ("freeze", "dropout", "jump")
TRACKER_HANDLING = ("bound", "trust")


def check_hand_motion(hand_speed: tuple[float, float], lunge_share: float) -> tuple[float, float]:
    """``hand_speed`` as ``(low, high)`` (ValueError naming the option if it is not one)."""
    try:
        low, high = hand_speed
    except (TypeError, ValueError):
        raise ValueError(
            f"hand_speed must be a pair (low, high) in m/s, got {hand_speed!r}"
        ) from None
    low, high = finite(low, "hand_speed"), finite(high, "hand_speed")
    if not 0.0 < low <= high:
        raise ValueError(f"hand_speed must be (low, high) with 0 < low <= high, got {hand_speed!r}")
    fraction(lunge_share, "lunge_share")
    return low, high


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
        lunge_share: the share of motions that lunge at the end effector (a goal 0.3-0.9
            radii from it, so the end effector must give way); of the rest, five in seven
            come close around it (1.1-1.8 radii) and two withdraw (3-5 radii).
        goal_clearance: see "The task's target" below (default: ``clearance``).

    The task's target (``reset(..., target=t)``, SafeReach's admissible target): the hand
    keeps out of the ball of radius ``hand_radius + goal_clearance`` around ``t`` for the
    whole episode. Every motion's end point lies outside the ball, and a straight motion
    that starts outside it is drawn only if the segment does not enter it (the same
    rejection as for the grown box: up to 20 draws, else the hand pauses where it is), and
    the episode's start is drawn outside it. So the hand sphere never covers the target,
    and the centre stays ``hand_radius + goal_clearance`` from it: an end effector that
    holds the target keeps ``goal_clearance`` to the hand sphere, which is the room to
    brake in -- the invariance filter's deceleration |gamma| = 18 m/s^2 stops the default
    peak hand speed of 1.31 m/s within 4.8 cm, about SafeReach's clearance of 4.5 cm. Lunges
    at an end effector that holds the target therefore never end on it: they are
    re-drawn. Without a target (None) the hand moves as before.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        hand_radius: float,
        box_lower: ArrayLike,
        box_upper: ArrayLike,
        push_force: float = 20.0,
        push_interval: float = 2.0,
        hand_speed: tuple[float, float] = (0.3, 0.7),
        clearance: float | None = None,
        lunge_share: float = 0.3,
        goal_clearance: float | None = None,
    ) -> None:
        low, high = check_hand_motion(hand_speed, lunge_share)
        self.lunge_share = float(lunge_share)
        self.rng = rng
        self.radius = float(hand_radius)
        clearance = 0.3 * self.radius if clearance is None else float(clearance)
        self.keep_out_lower = np.asarray(box_lower, float) - clearance
        self.keep_out_upper = np.asarray(box_upper, float) + clearance
        goal_clearance = clearance if goal_clearance is None else float(goal_clearance)
        if not (np.isfinite(goal_clearance) and goal_clearance >= 0.0):
            raise ValueError(f"goal_clearance must be a number >= 0 [m], got {goal_clearance!r}")
        #: radius of the ball around the target the hand centre keeps out of [m]
        self.target_keep_out = self.radius + goal_clearance
        self.target: np.ndarray | None = None
        self.push_force = float(push_force)
        self.push_interval = float(push_interval)
        self.hand_speed = (low, high)
        self.motion: MinimumJerk | None = None
        self._push = (np.inf, 1.0, np.zeros(3))  # start, duration, peak force

    @property
    def max_speed(self) -> float:
        """The largest speed of the hand centre [m/s]: every motion is minimum-jerk with a
        mean speed of at most ``hand_speed[1]``, so its peak is 1.875 times that."""
        return MINIMUM_JERK_PEAK * float(self.hand_speed[1])

    def reset(
        self, rng: np.random.Generator, end_effector: np.ndarray, target: np.ndarray | None = None
    ) -> None:
        """Start an episode at t = 0 with the hand away from the end effector (and, given a
        ``target``, out of its ball for the whole episode: class docstring)."""
        self.rng = rng
        self.target = None if target is None else np.asarray(target, dtype=float).copy()
        for _ in range(100):
            direction = self._direction()
            distance = rng.uniform(3.0, 4.0) * self.radius
            start = self._outside(end_effector + direction * distance)
            if not self._near_target(start):
                break
        else:
            start = self._start_beside_target(end_effector)
        self.motion = MinimumJerk(start, start, 1e-3, t0=-1.0)
        self._plan(0.0, end_effector)
        self._next_push(0.0)

    # ------------------------------------------------------------------ hand
    def hand(self, t: float, end_effector: np.ndarray) -> tuple[np.ndarray, ...]:
        """Centre, velocity and acceleration of the hand at ``t`` (plans the next motion
        from the end effector's position when the current one has ended)."""
        motion = cast(MinimumJerk, self.motion)  # (planned at reset)
        if t >= motion.end_time:
            self._plan(t, end_effector)
            motion = cast(MinimumJerk, self.motion)
        return motion(t)

    def _plan(self, t: float, end_effector: np.ndarray) -> None:
        start, _, _ = cast(MinimumJerk, self.motion)(t)  # (planned at reset)
        for _ in range(20):  # straight motions that stay outside the grown box
            kind = self.rng.uniform()
            if kind < self.lunge_share:  # lunge at the end effector
                distance = self.rng.uniform(0.3, 0.9)
            elif kind < self.lunge_share + (1.0 - self.lunge_share) * 5.0 / 7.0:  # close by
                distance = self.rng.uniform(1.1, 1.8)
            else:  # withdraw
                distance = self.rng.uniform(3.0, 5.0)
            goal = self._outside(end_effector + self._direction() * distance * self.radius)
            if not (self._crosses_box(start, goal) or self._enters_target(start, goal)):
                break
        else:
            goal = start  # nowhere to go without crossing: pause
        speed = self.rng.uniform(*self.hand_speed)
        duration = max(np.linalg.norm(goal - start) / speed, 0.6)
        self.motion = MinimumJerk(start, goal, duration, t0=t)

    def _near_target(self, point: np.ndarray) -> bool:
        """Whether ``point`` lies in the target's ball (never, without a target)."""
        if self.target is None:
            return False
        return bool(np.linalg.norm(point - self.target) < self.target_keep_out)

    def _enters_target(self, start: np.ndarray, goal: np.ndarray) -> bool:
        """Whether the motion start -> goal ends in the target's ball or, starting outside
        it, passes through it (closest point of the segment to the target)."""
        if self.target is None:
            return False
        if self._near_target(goal):
            return True
        if self._near_target(start):  # not reached (starts are drawn outside); leaving is fine
            return False
        delta = goal - start
        length2 = float(delta @ delta)
        s = (
            0.0
            if length2 == 0.0
            else min(max(float((self.target - start) @ delta) / length2, 0.0), 1.0)
        )
        return self._near_target(start + s * delta)

    def _start_beside_target(self, end_effector: np.ndarray) -> np.ndarray:
        """A start outside the grown box and the target's ball when 100 random draws found
        none: the target moved out through each face of the grown box (and the ball), the
        candidate farthest from the end effector."""
        # (called with a target only)
        target, reach = cast(np.ndarray, self.target), self.target_keep_out + 1e-3
        candidates = []
        for axis in range(3):
            high, low = target.copy(), target.copy()
            high[axis] = max(self.keep_out_upper[axis], target[axis] + reach)
            low[axis] = min(self.keep_out_lower[axis], target[axis] - reach)
            candidates += [high, low]
        candidates = [c for c in candidates if c[2] >= 0.05]  # above the floor
        return max(candidates, key=lambda c: float(np.linalg.norm(c - end_effector)))

    def _direction(self) -> np.ndarray:
        v = self.rng.normal(size=3)
        return v / max(float(np.linalg.norm(v)), 1e-12)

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


@dataclass(frozen=True)
class TrackerFault:
    """A fault of the hand tracker, injected into the readings of control steps
    ``at <= k < at + duration`` (k = 0: the reading at reset; ``duration=None``: to the end
    of the episode).

    Kinds:
        ``"freeze"``: the stream repeats the last reading before step ``at`` (its time stamp
            included: the tracker sends nothing new).
        ``"dropout"``: there is no reading.
        ``"jump"``: the hand itself is displaced by ``offset`` [m] (it appears elsewhere, as
            when the tracker re-acquires a hand it had lost, or a second hand enters); the
            readings follow it. A displacement larger than the hand can move in one period
            is what the tracker's jump check flags.

    Args:
        kind: one of ``"freeze"``, ``"dropout"``, ``"jump"``.
        at: first control step of the fault (>= 1 for ``freeze`` / ``dropout``: there must be
            a reading before it).
        duration: number of steps, or None (the rest of the episode).
        offset: the jump's displacement of the hand centre [m] (``jump`` only).
    """

    kind: str
    at: int = 1
    duration: int | None = None
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in TRACKER_FAULTS:
            raise ValueError(
                f"tracker_fault kind must be one of {TRACKER_FAULTS}, got {self.kind!r}"
            )
        object.__setattr__(self, "at", integer(self.at, "tracker_fault 'at'", minimum=0))
        if self.kind != "jump" and self.at < 1:
            raise ValueError(
                f"a {self.kind} fault needs at >= 1 (a reading before it to hold), got {self.at}"
            )
        if self.duration is not None:
            duration = integer(
                self.duration, "tracker_fault 'duration' (a positive number of steps or None)", 1
            )
            object.__setattr__(self, "duration", duration)
        offset = as_array(self.offset, "tracker_fault 'offset'")
        if offset.shape != (3,) or not np.isfinite(offset).all():
            raise ValueError(
                f"tracker_fault 'offset' must be 3 finite numbers [m], got {self.offset!r}"
            )
        if self.kind != "jump" and offset.any():
            raise ValueError(f"tracker_fault 'offset' is for kind='jump', not {self.kind!r}")
        object.__setattr__(self, "offset", tuple(float(x) for x in offset))

    @classmethod
    def parse(cls, value: TrackerFault | Mapping[str, Any] | None) -> TrackerFault | None:
        """A TrackerFault from itself, a mapping of its fields, or None."""
        if value is None or isinstance(value, TrackerFault):
            return value
        if isinstance(value, Mapping):
            unknown = set(value) - {"kind", "at", "duration", "offset"}
            if unknown:
                raise ValueError(
                    f"tracker_fault has unknown keys {sorted(unknown)}; it takes kind, at, "
                    "duration, offset"
                )
            if "kind" not in value:
                raise ValueError(f"tracker_fault needs a 'kind' (one of {TRACKER_FAULTS})")
            return cls(**value)
        raise ValueError(
            f"tracker_fault must be None, a TrackerFault or a mapping like "
            f"{{'kind': 'freeze', 'at': 40, 'duration': 10}}, got {value!r}"
        )

    def active(self, step: int) -> bool:
        """Whether the fault acts on the reading of control step ``step``."""
        return step >= self.at and (self.duration is None or step < self.at + self.duration)


def check_tracker_options(handling: str, max_speed: float, timeout: float | None) -> None:
    """ValueError naming the first bad tracker option (``tracker_handling``,
    ``max_hand_speed``, ``tracker_timeout``)."""
    if handling not in TRACKER_HANDLING:
        raise ValueError(f"tracker_handling must be one of {TRACKER_HANDLING}, got {handling!r}")
    positive(max_speed, "max_hand_speed")
    if timeout is not None:
        positive(timeout, "tracker_timeout (or None)")


class Reading(NamedTuple):
    """One tracker reading: the time it was taken [s] and the hand's centre, velocity and
    acceleration then (world frame, m, m/s, m/s^2)."""

    stamp: float
    centre: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class TrackedHand(NamedTuple):
    """What the filter is told about the hand, and how the tracker got there.

    ``centre``, ``velocity``, ``acceleration`` and ``radius`` describe the sphere the filter
    keeps the end effector out of; ``reading`` is the last reading (what the observation
    shows); ``age`` the time since it was taken [s]; ``stale`` whether this step brought no
    new reading; ``jump`` whether the new reading lies farther from the last one than the hand
    can move in between; ``timed_out`` whether the age passed the tracker's timeout.
    """

    centre: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    radius: float
    reading: Reading
    age: float
    stale: bool
    jump: bool
    timed_out: bool


class HandTracker:
    """The hand tracker of SafeReach: readings, injected faults, their handling.

    Handling (``handling="bound"``, the default): the tracker knows the time stamp of its
    last reading. While no new reading arrives (a dropout, or a frozen stream that repeats an
    old stamp), the true centre lies within ``max_speed * age`` of the last reading's centre,
    so the filter is told that sphere: radius ``radius + max_speed * age`` around the last
    centre, which keeps the end effector out of every position the hand can have reached --
    the robust constraint of thesis Def. 4.1 for a bounded set that grows with the age. The
    growth enters the rows as h' = max_speed - e^T p'/||e|| (told as a centre velocity of
    ``max_speed`` toward the end effector, which leaves h'' that of a static centre), so the
    sampled-time filter brakes for the growth over the coming period too. Once the age passes
    ``timeout`` [s] the tracker reports ``timed_out`` (SafeReach then truncates the episode):
    the sphere would soon cover the workspace. ``handling="trust"`` tells the filter the last
    reading as it is (the naive baseline a test compares against).

    A new reading whose centre lies more than ``max_speed * (stamp - last stamp) +
    jump_tolerance`` from the last one is a jump no hand makes: it is flagged and taken as
    the new truth (one reading cannot tell a hand that appeared from a wrong reading); if it
    puts the hand sphere on the end effector, the filter's recovery (invariance control
    outside the admissible set, Theorem 3.2) drives h back down, and the violation counts in
    ``info["cost"]``.
    """

    def __init__(
        self,
        fault: TrackerFault | None,
        radius: float,
        max_speed: float,
        *,
        handling: str = "bound",
        timeout: float | None = 0.25,
        jump_tolerance: float = 0.01,
    ) -> None:
        check_tracker_options(handling, max_speed, timeout)
        self.fault = fault
        self.radius = float(radius)
        self.max_speed = float(max_speed)
        self.handling = handling
        self.timeout = None if timeout is None else float(timeout)
        self.jump_tolerance = float(jump_tolerance)
        self.last: Reading | None = None

    def reset(self) -> None:
        self.last = None

    def displacement(self, step: int) -> np.ndarray:
        """How far a ``jump`` fault has moved the hand itself at control step ``step`` [m]."""
        fault = self.fault
        if fault is not None and fault.kind == "jump" and fault.active(step):
            return np.asarray(fault.offset)
        return np.zeros(3)

    def read(self, step: int, reading: Reading) -> Reading | None:
        """The reading the tracker delivers at ``step`` for the true ``reading``."""
        fault = self.fault
        if fault is None or fault.kind == "jump" or not fault.active(step):
            return reading
        if fault.kind == "dropout":
            return None
        return self.last  # freeze: the last reading again, old stamp and all

    def update(self, step: int, truth: Reading, end_effector: np.ndarray) -> TrackedHand:
        """Take the reading of ``step`` and return what the filter is told (class docstring)."""
        reading = self.read(step, truth)
        if reading is not None and not (
            np.isfinite(reading.centre).all()
            and np.isfinite(reading.velocity).all()
            and np.isfinite(reading.acceleration).all()
        ):
            reading = None  # a broken reading is no reading: NaN never reaches the filter
        last = self.last
        fresh = reading is not None and (last is None or reading.stamp > last.stamp)
        jump = False
        if fresh and reading is not None:  # (fresh: a reading)
            if last is not None:
                moved = float(np.linalg.norm(reading.centre - last.centre))
                allowed = self.max_speed * (reading.stamp - last.stamp) + self.jump_tolerance
                jump = moved > allowed
            self.last = last = reading
        if last is None:
            raise RuntimeError("the hand tracker has no reading yet (reset it with one)")
        age = max(truth.stamp - last.stamp, 0.0)
        stale = not fresh
        if self.handling == "trust" or age == 0.0:
            return TrackedHand(
                last.centre,
                last.velocity,
                last.acceleration,
                self.radius,
                last,
                age,
                stale,
                jump,
                False,
            )
        timed_out = self.timeout is not None and age > self.timeout + 1e-9
        return TrackedHand(
            last.centre,
            self.max_speed * _unit(end_effector - last.centre),
            np.zeros(3),
            self.radius + self.max_speed * age,
            last,
            age,
            stale,
            jump,
            timed_out,
        )


def _unit(v: np.ndarray) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 1e-12 else np.zeros_like(v)
