"""The obstacles' paths: C2 minimum-jerk quintics by default (continuous acceleration, as the
sampled-time conditions assume), the C1 cubics of sec. 4.5.3 on request."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.envs.trajectories import MinimumJerk, QuinticSegment, WaypointPath


def test_a_quintic_meets_its_ends_with_zero_acceleration():
    seg = QuinticSegment([0.0, 1.0], [0.3, -0.2], [2.0, -1.0], [-0.1, 0.4], 2.5, t0=1.0)
    p0, v0, a0 = seg(1.0)
    p1, v1, a1 = seg(3.5)
    np.testing.assert_allclose(p0, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(v0, [0.3, -0.2], atol=1e-15)
    np.testing.assert_allclose(p1, [2.0, -1.0], atol=1e-14)
    np.testing.assert_allclose(v1, [-0.1, 0.4], atol=1e-14)
    np.testing.assert_allclose(a0, 0.0, atol=1e-15)
    np.testing.assert_allclose(a1, 0.0, atol=1e-13)
    # velocity and acceleration are the derivatives of the position
    t, dt = 2.1, 1e-4
    (pa, _, _), (pb, vb, ab), (pc, _, _) = seg(t - dt), seg(t), seg(t + dt)
    np.testing.assert_allclose((pc - pa) / (2 * dt), vb, rtol=1e-7)
    np.testing.assert_allclose((pc - 2 * pb + pa) / dt**2, ab, rtol=1e-6)


def test_from_rest_to_rest_the_quintic_is_the_minimum_jerk_motion():
    seg = QuinticSegment([1.0, 2.0], [0.0, 0.0], [4.0, -2.0], [0.0, 0.0], 3.0)
    reference = MinimumJerk([1.0, 2.0], [4.0, -2.0], 3.0)
    for t in np.linspace(0.0, 3.0, 13):
        for ours, theirs in zip(seg(t), reference(t), strict=True):
            np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)


def _acceleration_jumps(motion: str) -> np.ndarray:
    """|a(t_w + 1e-9) - a(t_w - 1e-9)| at the first 20 waypoints of a path (obstacles stop at
    each, as in SafePointMass-v0)."""
    path = WaypointPath(
        np.random.default_rng(4),
        [5.0, 5.0],
        [0.0, 0.0],
        [10.0, 10.0],
        1.0,
        max_speed_at_waypoints=0.0,
        motion=motion,
    )
    jumps = []
    for _ in range(20):
        end = path.segment.end_time
        before = path(end - 1e-9)[2]
        after = path(end + 1e-9)[2]
        jumps.append(np.linalg.norm(after - before))
    return np.array(jumps)


def test_the_minimum_jerk_path_has_no_acceleration_jump_the_cubic_one_has():
    """A jump of eta'' within a sampling interval is what the rows of its start cannot see
    (Lemma 3.7 bounds the rates of a and b): behind CBF, PPO riding an obstacle's surface
    met one at 807,532 training steps and was thrown out of the arena."""
    assert _acceleration_jumps("minimum_jerk").max() < 1e-6
    cubic = _acceleration_jumps("cubic")  # 6 D / t_T^2 on each side of every waypoint
    assert cubic.min() > 0.05 and cubic.max() > 1.0


def test_both_motions_draw_the_same_waypoints():
    paths = {
        m: WaypointPath(np.random.default_rng(9), [1.0, 1.0], [0.0, 0.0], [5.0, 5.0], 1.0, motion=m)
        for m in ("minimum_jerk", "cubic")
    }
    for _ in range(10):
        ends = {m: p.segment.end_time for m, p in paths.items()}
        assert ends["minimum_jerk"] == pytest.approx(ends["cubic"], rel=1e-12)
        for m, p in paths.items():
            p(ends[m] + 1e-9)
    np.testing.assert_allclose(
        paths["minimum_jerk"].segment.q0, paths["cubic"].segment.q0, rtol=1e-12
    )


def test_an_unknown_motion_is_named():
    with pytest.raises(ValueError, match="motion must be one of minimum_jerk, cubic, got 'jerky'"):
        WaypointPath(np.random.default_rng(0), [0.0], [0.0], [1.0], 1.0, motion="jerky")
    with pytest.raises(ValueError, match="obstacle_motion must be one of"):
        gym.make("safe_envs/SafePointMass-v0", obstacle_motion="linear")


def test_the_point_mass_obstacles_follow_the_chosen_motion():
    for motion in ("minimum_jerk", "cubic"):
        env = gym.make("safe_envs/SafePointMass-v0", obstacle_motion=motion)
        env.reset(seed=3)
        for _ in range(5):
            env.step(env.action_space.sample())
        assert env.unwrapped._paths[0].motion == motion
        env.close()


def _ride_the_nearest_obstacle(motion: str, seed: int = 902, steps: int = 1000) -> dict:
    """CBF filter, a policy that pushes into the nearest obstacle (as the PPO policy that
    rode an obstacle's surface did): violated constraint-steps and the largest input."""
    from safe_envs.wrappers import SafetyFilter

    env = SafetyFilter(gym.make("safe_envs/SafePointMass-v0", obstacle_motion=motion), method="cbf")
    env.reset(seed=seed)
    base, rng = env.unwrapped, np.random.default_rng(seed)
    cost, largest = 0, 0.0
    for _ in range(steps):
        d = base.obstacle_estimate.centers - base.position
        nearest = d[np.argmin(np.linalg.norm(d, axis=1))]
        push = 2.0 * nearest / max(float(np.linalg.norm(nearest)), 1e-9)
        action = np.clip(push + 0.3 * rng.normal(size=2), -1.0, 1.0).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        cost += info["cost"]
        largest = max(largest, float(np.abs(info["safety"]["applied_input"]).max()))
        if terminated or truncated:
            env.reset()
    env.close()
    return {"cost": cost, "largest_input": largest}


def test_riding_an_obstacle_behind_cbf_violates_on_the_cubics_only():
    """Closed loop: on the cubics a waypoint's acceleration jump met the robot at the
    obstacle's surface and the slack fallback threw it out (138 violated constraint-steps,
    inputs of thousands of m/s^2); on the minimum-jerk quintics, the same seed and policy
    keep every constraint."""
    cubic = _ride_the_nearest_obstacle("cubic")
    smooth = _ride_the_nearest_obstacle("minimum_jerk")
    assert cubic["cost"] > 100 and cubic["largest_input"] > 1000
    assert smooth["cost"] == 0
