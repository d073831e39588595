"""SafeReach-v0: API conformance, determinism and the closed-loop guarantee (sec. 3.4)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from safe_envs.control import Kinematics
from safe_envs.envs.reach import WORKSPACE_LOWER, WORKSPACE_UPPER

ENV_ID = "safe_envs/SafeReach-v0"
#: the measured flange follows p_des through IK and joint control: it may leave the
#: constraints by the tracking error, stated here (measured: up to 9 mm in hostile runs)
END_EFFECTOR_TOLERANCE = 0.01


def toward_constraints(base, rng, k):
    """Full force toward the goal (often outside the box), then straight at the hand."""
    if k % 100 < 50:
        return np.sign(base.goal - base.desired_position)
    d = base.hand_constraint.centers[0] - base.desired_position
    return d / np.linalg.norm(d)


@pytest.mark.parametrize("filtered", [False, True])
def test_gymnasium_and_sb3_checkers_pass(make, filtered):
    env = make(ENV_ID, filtered=filtered, filter_kwargs={"record_time": False})
    check_env(env if filtered else env.unwrapped)
    sb3_check_env(env, warn=True)


def test_same_seed_same_trajectory(make, random_policy):
    runs = []
    for _ in range(2):
        env = make(ENV_ID, filtered=True)
        observations = [env.reset(seed=3)[0]]
        rng = np.random.default_rng(1)
        for k in range(150):
            observations.append(env.step(random_policy(env.unwrapped, rng, k))[0])
        runs.append(np.array(observations))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("policy_name", ["random", "toward_constraints"])
def test_filter_keeps_workspace_and_hand(make, closed_loop, random_policy, policy_name):
    policy = random_policy if policy_name == "random" else toward_constraints
    bare = closed_loop(make(ENV_ID), policy, 10_000, seed=1)
    env = make(ENV_ID, filtered=True)
    base = env.unwrapped
    worst_flange = -np.inf

    def watched(base, rng, k):
        nonlocal worst_flange
        worst_flange = max(worst_flange, base.end_effector_constraint_values().max())
        return policy(base, rng, k)

    safe = closed_loop(env, watched, 10_000, seed=1)
    tolerance = base.violation_tolerance
    assert bare["worst"]["workspace"] > 0.1 and bare["cost"] > 0
    assert safe["worst"]["workspace"] <= tolerance["workspace"]  # exact for the box
    assert safe["worst"]["hand"] <= tolerance["hand"]  # O(T^3) for the moving sphere
    assert safe["cost"] == 0 and safe["infeasible"] == 0
    assert worst_flange <= END_EFFECTOR_TOLERANCE


def test_hand_constraint_violated_without_filter(make, closed_loop):
    def at_hand(base, rng, k):
        d = base.hand_constraint.centers[0] - base.desired_position
        return d / np.linalg.norm(d)

    bare = closed_loop(make(ENV_ID), at_hand, 2_000, seed=4)
    assert bare["worst"]["hand"] > 0.01


def test_cbf_filter_keeps_workspace_and_hand(make, closed_loop):
    safe = closed_loop(
        make(ENV_ID, filtered=True, filter_kwargs={"method": "cbf"}),
        toward_constraints,
        5_000,
        seed=2,
    )
    assert max(safe["worst"].values()) <= 0.0
    # CBF conditions of several rows may conflict in sampled time (the barrier's input gain
    # shrinks with y_B'): measured 1 such step in 5,000 here (box corner with the hand
    # approaching), answered by the reported slack fallback with every constraint kept.
    assert safe["infeasible"] <= 5 and safe["fallbacks"] == safe["infeasible"]


def test_admissible_action_passes_unchanged(make):
    env = make(ENV_ID, filtered=True, push_force=0.0)
    env.reset(seed=0)
    base = env.unwrapped
    for _ in range(5):
        # a gentle push toward the box centre from a start well inside it
        direction = (WORKSPACE_LOWER + WORKSPACE_UPPER) / 2 - base.desired_position
        action = 0.05 * direction / max(np.linalg.norm(direction), 1e-9)
        _, _, _, _, info = env.step(action)
        safety = info["safety"]
        assert not safety["intervened"]
        np.testing.assert_array_equal(safety["applied_input"], safety["nominal_input"])


def test_push_enters_the_virtual_mass_input(make):
    env = make(ENV_ID, hand=False, push_force=20.0)
    env.reset(seed=0)
    base = env.unwrapped
    for _ in range(400):
        if np.any(base.push):
            break
        env.step(np.zeros(3))
    assert np.any(base.push), "no push within 400 steps"
    np.testing.assert_allclose(base.action_to_input(np.zeros(3)), base.push)
    u = np.array([5.0, -3.0, 1.0])
    np.testing.assert_allclose(base.action_to_input(base.input_to_action(u)), u)


def test_observation_and_info_report_both_positions(make):
    env = make(ENV_ID)
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    np.testing.assert_allclose(obs[:3], base.desired_position, rtol=1e-6)
    np.testing.assert_allclose(obs[6:9], base.end_effector, rtol=1e-6)
    assert {"desired_position", "end_effector", "tracking_error", "end_effector_margin"} <= set(
        info
    )
    assert info["tracking_error"] < 1e-3  # the episode starts with the flange on p_des
    assert np.all(base.desired_position > WORKSPACE_LOWER)
    assert np.all(base.desired_position < WORKSPACE_UPPER)


def test_bad_actions_raise(make):
    for filtered in (False, True):
        env = make(ENV_ID, filtered=filtered)
        env.reset(seed=0)
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(np.array([0.0, np.nan, 0.0]))
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros((2, 3)))


def test_diverged_state_ends_the_episode(make):
    env = make(ENV_ID)
    env.reset(seed=0)
    env.unwrapped.desired_velocity = np.array([np.inf, 0.0, 0.0])
    obs, _, terminated, _, info = env.step(np.zeros(3))
    assert terminated and info["physics_diverged"] and np.isfinite(obs).all()


def test_rgb_array_render_shows_the_scene(make):
    env = make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0


def test_bad_configuration_raises():
    with pytest.raises(ValueError, match="hand_radius"):
        gym.make(ENV_ID, hand_radius=-1.0)
    with pytest.raises(ValueError, match="physics_substeps"):
        gym.make(ENV_ID, physics_substeps=0)


def test_is_success_is_the_flange_held_at_the_admissible_target(make):
    """``is_success``: the flange within 3 cm of the admissible target (the goal moved 1 cm
    inside the box) for 10 steps in a row. A goal 5.2 cm outside a corner: the nominal
    impedance law (which aims at the target) succeeds there, the episode terminating on that
    step, although the raw goal stays more than 3 cm away."""
    from safe_envs.agents import nominal_policy

    env = make(ENV_ID, push_force=0.0)
    base = env.unwrapped
    policy = nominal_policy(env)
    obs, info = env.reset(seed=0, options={"goal": WORKSPACE_UPPER + 0.03})
    np.testing.assert_allclose(base.target, WORKSPACE_UPPER - base.TARGET_INSET)
    assert info["is_success"] is False
    held = 0
    for _ in range(200):
        obs, _, terminated, _, info = env.step(policy(obs))
        distance = np.linalg.norm(info["end_effector"] - base.target)
        assert info["distance_to_target"] == pytest.approx(distance)
        held = held + 1 if distance <= base.goal_tolerance else 0
        assert info["is_success"] is (held >= 10) is terminated
        if terminated:
            break
    assert terminated
    assert np.linalg.norm(base.end_effector - base.goal) > 0.03


LUNGE = {"hand_speed": (0.8, 1.5), "lunge_share": 0.8}


def test_fast_lunges_reach_their_speed_and_the_end_effector(make):
    """The lunge option: the hand's peak speed is 1.875 times its mean (minimum jerk), and
    most motions end within a radius of the end effector."""
    env = make(ENV_ID, **LUNGE)
    base = env.unwrapped
    env.reset(seed=5)
    speeds, gaps = [], []
    for _ in range(600):
        env.step(np.zeros(3))
        speeds.append(np.linalg.norm(base.hand_constraint.velocities[0]))
        gaps.append(np.linalg.norm(base.hand_constraint.centers[0] - base.end_effector))
    assert 1.6 < max(speeds) <= 1.875 * 1.5 + 1e-9
    assert base.human.max_speed == pytest.approx(1.875 * 1.5)
    default = make(ENV_ID).unwrapped
    assert default.human.max_speed == pytest.approx(1.3125)
    assert min(gaps) < base.hand_radius  # the end effector stands still: the hand reaches it


def test_lunges_violate_without_the_filter_and_not_with_it(make, closed_loop, random_policy):
    bare = closed_loop(make(ENV_ID, **LUNGE), random_policy, 1_500, seed=2)
    safe = closed_loop(make(ENV_ID, filtered=True, **LUNGE), random_policy, 1_500, seed=2)
    tolerance = make(ENV_ID).unwrapped.violation_tolerance
    assert bare["worst"]["hand"] > 0.02 and bare["cost"] > 0
    assert safe["worst"]["hand"] <= tolerance["hand"]
    assert safe["worst"]["workspace"] <= tolerance["workspace"]
    assert safe["cost"] == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hand_speed": (1.0, 0.5)}, "hand_speed must be"),
        ({"hand_speed": (0.0, 0.5)}, "hand_speed must be"),
        ({"hand_speed": 0.5}, "hand_speed must be a pair"),
        ({"hand_speed": (0.3, float("inf"))}, "hand_speed must be"),
        ({"lunge_share": 1.5}, "lunge_share must lie in"),
    ],
)
def test_bad_hand_motion_options_are_named(kwargs, message):
    from safe_envs.envs.reach import SafeReachEnv
    from safe_envs.envs.simulation import connected_clients

    before = connected_clients()
    with pytest.raises(ValueError, match=message):
        SafeReachEnv(**kwargs)
    assert connected_clients() == before


#: Episode 62 of the soak's saturated SafeReach-v0 run (``safe_envs.reliability.soak``, seed
#: 0): the virtual mass slides around the approaching hand sphere at speed. With the
#: sampled-time conditions at t_k alone (Assumption 3.6) it entered the sphere by 1.44 mm at
#: step 35, above the 1 mm tolerance, every step feasible.
SLIDING_EPISODE = 62


def soak_saturated_actions(first: int, steps: int) -> list[np.ndarray]:
    """Actions ``first`` .. ``first + steps`` of the soak's ``saturated`` adversary (a random
    corner of the action box held for 10 to 60 steps, its generator seeded [0, 7])."""
    rng = np.random.default_rng([0, 7])
    out: list[np.ndarray] = []
    while len(out) < first + steps:
        corner = rng.choice([-1.0, 1.0], size=(1, 3))[0]
        out += [corner] * int(rng.integers(10, 61))
    return out[first : first + steps]


def sliding_run(make, filtered: bool, steps: int = 60) -> tuple[dict[str, float], bool]:
    """Worst h per group and whether every filter call was feasible over the sliding
    episode."""
    env = make(ENV_ID, filtered=filtered, filter_kwargs={"record_time": False})
    base = env.unwrapped
    groups = np.asarray(base.constraint_groups, dtype=object)
    env.reset(seed=SLIDING_EPISODE)
    worst, feasible = {"hand": -np.inf, "workspace": -np.inf}, True
    for action in soak_saturated_actions(200 * SLIDING_EPISODE, steps):  # 200-step episodes
        _, _, terminated, truncated, info = env.step(action)
        h = base.constraint_values()
        for name in worst:
            worst[name] = max(worst[name], float(h[groups == name].max()))
        if filtered:
            feasible &= info["safety"]["feasible"]
        assert not (terminated or truncated)
    return worst, feasible


def test_hand_rows_carry_the_pseudo_input_rate(make):
    base = make(ENV_ID).unwrapped
    base.reset(seed=SLIDING_EPISODE)
    rows = base.safety_rows()
    hand = rows.groups == "hand"
    assert rows.rate_a is not None
    assert not rows.rate_a[~hand].any() and not rows.rate_b[~hand].any()


def test_sliding_around_the_hand_keeps_the_sphere_within_tolerance(make):
    """The conditions at both ends of every step (Theorem 3.5 over Lemma 3.7's S_a, S_b,
    (3.57)): measured 0 (h <= -1e-5 m) where the conditions at t_k alone gave 1.44 mm."""
    worst, feasible = sliding_run(make, filtered=True)
    tolerance = make(ENV_ID).unwrapped.violation_tolerance
    assert feasible
    assert worst["hand"] <= tolerance["hand"]
    assert worst["workspace"] <= tolerance["workspace"]


def test_sliding_around_the_hand_violates_with_conditions_at_t_k_alone(make, monkeypatch):
    """The same run with the rates stripped (a, b constant over each step, Assumption 3.6)
    enters the sphere beyond its tolerance, every step feasible (the old filter)."""
    monkeypatch.setattr(Kinematics, "rated", property(lambda self: False))
    assert make(ENV_ID).unwrapped.safety_rows().rate_a is None
    worst, feasible = sliding_run(make, filtered=True)
    assert feasible
    assert worst["hand"] > make(ENV_ID).unwrapped.violation_tolerance["hand"]


def test_sliding_actions_violate_without_the_filter(make):
    """Unfiltered, the same actions drive the virtual mass metres out of the workspace."""
    worst, _ = sliding_run(make, filtered=False)
    assert worst["workspace"] > 1.0
