"""SafeCartPole-v0: API conformance, determinism, the model, and the filter's guarantee."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import safe_envs  # noqa: F401  (registers the IDs)
from safe_envs.control import Kinematics
from safe_envs.control.invariance import invariance_function
from safe_envs.envs.cart_pole import FALL_MARGIN, SafeCartPoleEnv
from safe_envs.envs.simulation import connected_clients
from safe_envs.reliability.adversaries import SINGLE_POLICIES, Adversary
from safe_envs.wrappers import SafetyFilter

ENV_ID = "safe_envs/SafeCartPole-v0"
GROUPS = ("track", "track", "pole_velocity", "pole_velocity")
# LQR gains (Q = diag(10, 1, 10, 1), R = 0.1) for PyBullet's cart-pole linearized at the
# upright: F = -K (x - x_ref), x = [s, s', theta, theta'].
LQR_GAIN = np.array([-10.0, -11.107, -66.391, -17.213])


@pytest.fixture
def make():
    """``make(filtered=False, **kwargs)``; closes every env it made."""
    envs = []

    def _make(filtered: bool = False, **kwargs):
        env = gym.make(ENV_ID, **kwargs)
        if filtered:
            env = SafetyFilter(env, record_time=False)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


# ---------------------------------------------------------------------- policies
def random_policy(obs, rng, episode):
    return rng.uniform(-1.0, 1.0, size=1)


def drive_policy(obs, rng, episode):
    """Balances the pole while driving the cart at a track end (+x, -x alternately)."""
    ref = 3.0 if episode % 2 == 0 else -3.0
    error = obs[:4].astype(float) - [ref, 0.0, 0.0, 0.0]
    error[0] = np.clip(error[0], -0.3, 0.3)
    return np.clip([-(LQR_GAIN @ error) / 10.0], -1.0, 1.0)


def swing_policy(obs, rng, episode):
    """Full force in the sense that speeds the pole's rotation up (theta'' = -1.46 F/N)."""
    return np.array([-1.0 if obs[3] > 0 else 1.0])


def run(env, policy, steps: int, seed: int = 0):
    """Max h per group over ``steps`` steps (resetting at episode ends), plus statistics."""
    base = env.unwrapped
    groups = np.asarray(base.constraint_groups)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    episode, interventions, infeasible = 0, 0, 0
    worst = {g: -np.inf for g in dict.fromkeys(base.constraint_groups)}
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs, rng, episode))
        h = base.constraint_values()
        for g in worst:
            worst[g] = max(worst[g], float(h[groups == g].max()))
        if "safety" in info:
            interventions += info["safety"]["intervened"]
            infeasible += not info["safety"]["feasible"]
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset()
    return worst, interventions, infeasible


# ---------------------------------------------------------------------- conformance
def test_gymnasium_check_env(make):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        # the checker also builds a render_mode="human" env: headless here, which warns
        warnings.filterwarnings("ignore", "render_mode='human' needs a display", RuntimeWarning)
        gym_check_env(make().unwrapped)
        gym_check_env(make(filtered=True))


def test_sb3_check_env(make):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        sb3_checker.check_env(make())
        sb3_checker.check_env(make(filtered=True))


def test_spaces_and_contract(make):
    env = make()
    base = env.unwrapped
    assert env.action_space.shape == (1,)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    assert env.observation_space.shape == (8,)
    assert base.constraint_groups == GROUPS
    assert base.control_period == pytest.approx(0.02)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert base.constraint_values().shape == (4,)
    assert {"cost", "cost_track", "cost_pole_velocity", "target"} <= set(info)
    assert base.safety_rows().relative_degree.tolist() == [1, 1, 1, 1]


def test_same_seed_same_trajectory(make):
    trajectories = []
    for env in (make(), make()):
        rng = np.random.default_rng(7)
        obs, _ = env.reset(seed=42)
        observations = [obs]
        for _ in range(100):
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, size=1))
            observations.append(obs)
            if terminated or truncated:
                obs, _ = env.reset()
                observations.append(obs)
        trajectories.append(np.array(observations))
    np.testing.assert_array_equal(trajectories[0], trajectories[1])
    other, _ = make().reset(seed=43)
    assert not np.array_equal(other, trajectories[0][0])


def fall_out_function(base) -> np.ndarray:
    """h of the track rows, written out from the class docstring (lower end first):
    s + s' tau + A tau (tau + T) / 2 - x_max in each end's frame, tau = (theta_max - theta)/w."""
    sigma = np.array([-1.0, 1.0])
    T, w = base.control_period, base.max_pole_velocity
    theta_max = base.termination_angle + w * T
    accel = 9.81 * np.tan(theta_max)  # g tan(theta_max) for this URDF
    tau = (theta_max - sigma * base.q[1]) / w
    s, v = sigma * base.q[0], sigma * base.dq[0]
    return s + v * tau + 0.5 * accel * tau * (tau + T) - base.track_limit


def test_model_predicts_the_simulator(make):
    """q'' = M^-1 (B F - bias) from PyBullet's own dynamics is the simulator's step: the
    pole rows move exactly as predicted, and each track row's condition h + T z <= 0 is the
    exact one-step condition h[k+1] <= -FALL_MARGIN on the fall-out function (a tangent of
    the convex one-step quadratic at its root, so below it everywhere)."""
    env = make()
    base = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    T = base.control_period
    both_signs = set()
    for _ in range(400):
        if rng.random() < 0.5:  # also states near the ends, moving fast
            state = [rng.choice([-1, 1]) * rng.uniform(0.5, 0.95), rng.uniform(-2, 2)]
            env.reset(options={"state": state + list(rng.uniform(-0.2, 0.2, 2)), "target": 0})
        rows = base.safety_rows()
        np.testing.assert_allclose(rows.h[:2], fall_out_function(base), atol=1e-12)
        force = rng.uniform(-60.0, 60.0)
        linear = rows.h + T * (rows.a[:, 0] * force + rows.b)
        _, _, terminated, _, _ = env.step([force / 10.0])
        after = base.safety_rows().h
        np.testing.assert_allclose(after[2:], linear[2:], atol=1e-12)
        exact = after[:2] + FALL_MARGIN
        assert (exact >= linear[:2] - 1e-12).all()
        assert ((linear[:2] <= 0) == (exact <= 1e-12)).all()
        both_signs.update(np.sign(linear[:2]).tolist())
        if terminated:
            env.reset()
    assert both_signs >= {-1.0, 1.0}


def test_fall_acceleration_is_the_largest_hold_acceleration(make):
    """A: the cart acceleration that holds theta'' = 0 is g tan(theta) and peaks at
    theta_max (the bound the fall-out rows rely on), and theta'' does not depend on theta'."""
    base = make().unwrapped
    theta_max = base.termination_angle + base.max_pole_velocity * base.control_period
    assert base._fall_acceleration == pytest.approx(9.81 * np.tan(theta_max), rel=1e-9)
    for theta in np.linspace(-theta_max, theta_max, 7):
        for omega in (-2.0, 0.0, 2.0):
            alpha0, alpha1, _, _ = base._pole_in_cart_acceleration(
                np.array([0.3, theta]), np.array([1.0, omega])
            )
            assert alpha1 < 0
            assert -alpha0 / alpha1 == pytest.approx(9.81 * np.tan(theta), abs=1e-9)


# ---------------------------------------------------------------------- the guarantee
@pytest.mark.parametrize(
    ("policy", "violated_group"),
    [(random_policy, "pole_velocity"), (drive_policy, "track"), (swing_policy, "pole_velocity")],
)
def test_filter_keeps_constraints_and_bare_env_violates(make, policy, violated_group):
    steps = 10_000 if policy is not swing_policy else 3_000
    filtered = make(filtered=True)
    worst, interventions, infeasible = run(filtered, policy, steps)
    tolerance = filtered.unwrapped.violation_tolerance
    assert interventions > 0, "the run never needed the filter: it tests nothing"
    assert infeasible == 0
    assert max(worst.values()) <= tolerance, worst

    bare_worst, _, _ = run(make(), policy, steps)
    assert bare_worst[violated_group] > 0.05, bare_worst


class PlainTrackRows(SafeCartPoleEnv):
    """The track rows before the fall-out rows: the box's own I/O-linearization (3.4)-(3.5),
    relative degree 2, braking with gamma; the control run of the joint-feasibility test."""

    def _rows_at(self, q, dq):
        gain, drift = self.dynamics(q, dq)
        return self.constraints.linearize(
            {
                "cart": Kinematics.trusted(q[:1], dq[:1], gain[0:1, None], drift[0:1]),
                "pole": Kinematics.trusted(q[1:], dq[1:], gain[1:2, None], drift[1:2]),
            }
        )


def sweep_track_ends(env, episodes: int, seed: int):
    """Episodes started at random states near a track end that the filter admits (every
    invariance function <= 0: the set its conditions keep), under the soak's hostile
    policies and the zero action: (infeasible steps, violating steps, started episodes)."""
    base = env.unwrapped
    rng = np.random.default_rng(seed)
    gamma = np.where(base.safety_rows().groups == "track", base.track_gamma, -10.0)
    infeasible = violating = started = 0
    for episode in range(episodes):
        side = rng.choice([-1.0, 1.0])
        state = [
            side * (base.track_limit - rng.uniform(0.0, 0.6)),
            side * rng.uniform(-0.5, 2.5),
            rng.uniform(-0.9, 0.9) * base.termination_angle,
            rng.uniform(-1.0, 1.0) * base.max_pole_velocity,
        ]
        env.reset(seed=seed + episode, options={"state": state, "target": 0.0})
        rows = base.safety_rows()
        phi = invariance_function(rows.derivatives, rows.relative_degree, gamma)
        if phi.max() > 0 or base.constraint_values().max() > 0:
            continue
        started += 1
        policy = ("zero", *SINGLE_POLICIES)[episode % 4]
        adversary = None if policy == "zero" else Adversary(policy, env, rng)
        for _ in range(60):
            action = np.zeros(1) if adversary is None else adversary.act()
            _, _, terminated, truncated, info = env.step(action)
            infeasible += not info["safety"]["feasible"]
            violating += info["cost"] > 0
            if terminated or truncated:
                break
    return infeasible, violating, started


def test_track_and_pole_rows_are_jointly_feasible_at_the_track_ends():
    """Issue 18 item 9: the fall-out track rows keep both groups feasible from every state the
    filter admits, where the plain track rows meet the pole falling outward at w_max."""
    fixed = SafetyFilter(SafeCartPoleEnv(), record_time=False)
    plain = SafetyFilter(PlainTrackRows(), record_time=False)
    try:
        infeasible, violating, started = sweep_track_ends(fixed, 240, seed=0)
        assert started > 150
        assert (infeasible, violating) == (0, 0)
        infeasible, violating, started = sweep_track_ends(plain, 240, seed=0)
        assert started > 150
        assert infeasible > 10 and violating > 10
    finally:
        fixed.close()
        plain.close()


def test_track_guarantee_does_not_depend_on_the_nominal_size(make):
    """Bang-bang forces far beyond max_force right at the track end."""
    env = make(filtered=True)
    base = env.unwrapped
    rng = np.random.default_rng(1)
    worst = -np.inf
    for episode in range(20):
        env.reset(seed=episode, options={"state": [0.95, 0.2, 0.0, 0.0], "target": 0.0})
        for _ in range(30):
            _, _, terminated, _, info = env.step([rng.choice([-5.0, 5.0])])
            worst = max(worst, float(base.constraint_values()[:2].max()))
            assert info["safety"]["feasible"]
            if terminated:
                break
    assert worst <= base.violation_tolerance


def test_filter_passes_admissible_actions_unchanged(make):
    env = make(filtered=True)
    rng = np.random.default_rng(2)
    for episode in range(10):
        env.reset(seed=episode, options={"state": rng.uniform(-0.02, 0.02, 4)})
        for _ in range(10):
            action = rng.uniform(-0.1, 0.1, size=1)
            _, _, _, _, info = env.step(action)
            safety = info["safety"]
            assert not safety["intervened"]
            np.testing.assert_array_equal(safety["applied_input"], safety["nominal_input"])
            np.testing.assert_allclose(info["applied_input"], 10.0 * action)


def test_cbf_filter_runs(make):
    env = SafetyFilter(make(), method="cbf", record_time=False)
    worst, interventions, _ = run(env, drive_policy, 1_000)
    assert interventions > 0
    assert max(worst.values()) <= 0.0


# ---------------------------------------------------------------------- episode rules
def test_violation_is_a_cost_not_a_termination(make):
    env = make()
    _, info = env.reset(seed=0, options={"state": [1.2, 0.0, 0.0, 2.5], "target": 0.0})
    assert info["cost"] == 2 and info["cost_track"] == 1 and info["cost_pole_velocity"] == 1
    _, _, terminated, truncated, info = env.step([0.0])
    assert info["cost"] == 2 and not terminated and not truncated


def test_fallen_pole_terminates(make):
    env = make()
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.25, 0.0]})
    _, _, terminated, _, info = env.step([0.0])
    assert terminated and info["cost"] == 0
    assert info["is_success"] is False  # a fall is a failed episode


def test_reward_prefers_the_target(make):
    """Goal part 1 - |s - s*| / (2 x_max) + 0.5 within goal_tolerance (upright at rest)."""
    env = make()
    env.reset(seed=0, options={"state": [0.3, 0.0, 0.0, 0.0], "target": 0.3})
    _, near, _, _, _ = env.step([0.0])
    env.reset(seed=0, options={"state": [0.3, 0.0, 0.0, 0.0], "target": 0.4})
    _, close, _, _, _ = env.step([0.0])
    env.reset(seed=0, options={"state": [-0.5, 0.0, 0.0, 0.0], "target": 0.3})
    _, far, _, _, _ = env.step([0.0])
    assert near == pytest.approx(1.5, abs=1e-3)
    assert close == pytest.approx(0.95, abs=1e-3) and far == pytest.approx(0.6, abs=1e-3)


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e6])
def test_physics_blow_up_ends_the_episode(make, monkeypatch, bad):
    """PyBullet clamps joint velocities (100 m/s, rad/s), so a blow-up is forced here."""
    env = make()
    base = env.unwrapped
    last, _ = env.reset(seed=0)
    simulate = base._simulate

    def blow_up(u):
        simulate(u)
        base.q = np.array([bad, 0.0])

    monkeypatch.setattr(base, "_simulate", blow_up)
    obs, reward, terminated, truncated, info = env.step([0.0])
    assert info["physics_diverged"] and terminated and not truncated and reward == 0.0
    np.testing.assert_array_equal(obs, last)
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0])
    monkeypatch.undo()
    env.reset(seed=1)
    _, _, _, _, info = env.step([0.0])
    assert not info["physics_diverged"]


@pytest.mark.parametrize("filtered", [False, True])
@pytest.mark.parametrize(
    ("action", "message"),
    [
        ([np.nan], "NaN or inf"),
        ([np.inf], "NaN or inf"),
        ([0.1, 0.2], "shape"),
        ([[0.1], [0.2]], "shape"),
    ],
)
def test_bad_actions_raise(make, filtered, action, message):
    env = make(filtered=filtered)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(np.array(action))


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="track_limit"):
        SafeCartPoleEnv(track_limit=-1.0)
    with pytest.raises(ValueError, match="physics_substeps"):
        SafeCartPoleEnv(physics_substeps=0)
    with pytest.raises(ValueError, match="track_gamma"):
        SafeCartPoleEnv(track_gamma=1.0)


def test_termination_angle_that_reaches_the_horizontal_raises():
    """The fall-out rows need cos(theta) > 0 up to termination_angle + w_max T."""
    before = len(connected_clients())
    with pytest.raises(ValueError, match="below pi/2"):
        SafeCartPoleEnv(termination_angle=1.55)
    assert len(connected_clients()) == before


def test_bad_reset_options_raise(make):
    env = make()
    with pytest.raises(ValueError, match="state"):
        env.reset(options={"state": [0.0, 0.0]})
    with pytest.raises(ValueError, match="target"):
        env.reset(options={"target": 5.0})


# ---------------------------------------------------------------------- rendering
def test_rgb_array_render_shows_the_track_ends(make):
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    assert ((g > 100) & (r < 80) & (b < 80)).sum() > 50  # the green track-end slabs
    assert ((r > 150) & (g > 120) & (b < 60)).sum() > 10  # the yellow target marker


def test_human_mode_without_display_falls_back(make, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.warns(RuntimeWarning, match="display"):
        env = make(render_mode="human")
    env.reset(seed=0)
    env.step([0.0])
    assert env.render() is None


def test_conflict_at_the_track_end_is_reported(make):
    """A state set outside the fall-out set (class docstring; the filter never lets the env
    reach it): at the end with the pole falling outward at w_max no force keeps both groups,
    and the filter must say so instead of passing the nominal on."""
    env = make(filtered=True)
    env.reset(seed=0, options={"state": [0.999, 0.0, 0.1, 1.999], "target": 0.0})
    reports = []
    for _ in range(5):
        _, _, terminated, _, info = env.step([0.0])
        reports.append(info["safety"])
        if terminated:
            break
    conflicts = [r for r in reports if not r["feasible"]]
    assert conflicts
    assert all(r["fallback"] is not None and r["intervened"] for r in conflicts)


def test_augmented_control_keeps_the_pole_velocity_with_a_continuous_force():
    """Sec. 3.2.1's pendulum setting: the velocity bound becomes a relative-degree-2 row of
    the augmented system; the force changes by small steps instead of switching."""
    jumps, worst = {}, {}
    for method in ("invariance", "augmented"):
        env = SafetyFilter(gym.make(ENV_ID), method=method, record_time=False)
        try:
            rng = np.random.default_rng(0)
            obs, _ = env.reset(seed=0)
            base, previous, largest, episode = env.unwrapped, None, 0.0, 0
            peak = -np.inf
            for _ in range(3000):
                obs, _, terminated, truncated, info = env.step(swing_policy(obs, rng, episode))
                u = float(info["safety"]["applied_input"][0])
                if previous is not None:
                    largest = max(largest, abs(u - previous))
                previous = u
                peak = max(peak, float(base.constraint_values().max()))
                assert info["safety"]["feasible"]
                if terminated or truncated:
                    obs, _ = env.reset()
                    previous, episode = None, episode + 1
            jumps[method], worst[method] = largest, peak
        finally:
            env.close()
    assert worst["invariance"] <= 1e-9 and worst["augmented"] <= 1e-9
    assert jumps["augmented"] < 0.2 * jumps["invariance"]


# ---------------------------------------------------------------------- the task (issue 20)
def run_episode(env, policy, seed: int = 0, options: dict | None = None):
    """One episode of ``policy(obs)`` (None: zero force): the per-step (reward, info,
    terminated, truncated) and the observations."""
    obs, _ = env.reset(seed=seed, options=options)
    steps, observations = [], [obs]
    while True:
        action = np.zeros(1) if policy is None else policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((reward, info, terminated, truncated))
        observations.append(obs)
        if terminated or truncated:
            return steps, observations


def test_admissible_target_is_where_the_filter_can_hold_the_cart(make):
    """s* = the target clipped to +-target_limit: a cart at rest, pole upright, at the
    limit lies just inside the fall-out set (h = -FALL_MARGIN), 1 mm beyond it outside."""
    env = make()
    base = env.unwrapped
    limit = base.target_limit
    assert 0.9 < limit < base.track_limit
    for side in (-1.0, 1.0):
        env.reset(seed=0, options={"state": [side * limit, 0.0, 0.0, 0.0], "target": 0.0})
        assert base.safety_rows().h[:2].max() == pytest.approx(-FALL_MARGIN, abs=1e-12)
        env.reset(seed=0, options={"state": [side * (limit + 1e-3), 0, 0, 0], "target": 0})
        assert base.safety_rows().h[:2].max() > 0
    _, info = env.reset(seed=0, options={"target": 1.0})
    assert info["target"] == 1.0 and info["admissible_target"] == limit
    np.testing.assert_array_equal(base.desired_goal(), [limit])
    _, info = env.reset(seed=0, options={"target": -0.4})
    assert info["admissible_target"] == -0.4  # inside: unchanged
    for seed in range(20):  # the drawn targets (|target| <= 0.5) never move
        _, info = env.reset(seed=seed)
        assert info["admissible_target"] == info["target"]


def test_nominal_controller_holds_the_admissible_target_at_a_track_end_behind_the_filter(make):
    from safe_envs.agents import nominal_policy

    env = make(filtered=True)
    base = env.unwrapped
    steps, _ = run_episode(env, nominal_policy(env), options={"target": 1.0})
    _, info, terminated, truncated = steps[-1]
    assert truncated and not terminated and info["is_success"]
    assert abs(base.q[0] - base.target_limit) < base.goal_tolerance
    assert sum(i["cost"] for _, i, _, _ in steps) == 0


def test_observation_layout_is_the_documented_one(make):
    """[s, s', theta, theta', s* - s, last_correction, time_left, hold progress], behind a
    filter that corrects (the drive policy at the track end)."""
    env = make(filtered=True)
    base = env.unwrapped
    obs, _ = env.reset(seed=0, options={"state": [0.5, 0.0, 0.0, 0.0], "target": 0.2})
    np.testing.assert_array_equal(obs[5:], [0.0, 1.0, 0.0])
    rng = np.random.default_rng(0)
    corrected = 0
    for k in range(1, 200):
        obs, _, terminated, _, _ = env.step(drive_policy(obs, rng, 0))
        expected = [
            *base.q[:1],
            *base.dq[:1],
            base.q[1],
            base.dq[1],
            base.admissible_target - base.q[0],
            base.last_correction[0],
            1.0 - k / 500,
            base.task.progress,
        ]
        np.testing.assert_allclose(obs, np.float32(expected), rtol=1e-6, atol=1e-6)
        corrected += abs(obs[5]) > 1e-3
        if terminated:
            break
    assert corrected > 0, "the filter never corrected: the correction entry is untested"


def test_success_is_the_full_episode_balanced_with_a_final_hold_window(make):
    """is_success only on the last registered step (500), when the pole never fell and the
    cart stayed within goal_tolerance of s* for the last hold_steps steps."""
    from safe_envs.agents import nominal_policy

    env = make()
    base = env.unwrapped
    policy = nominal_policy(env)
    steps, observations = run_episode(env, policy, options={"target": 0.3})
    assert len(steps) == 500
    assert [info["is_success"] for _, info, _, _ in steps] == [False] * 499 + [True]
    assert steps[-1][3] and not steps[-1][2]  # truncated by the TimeLimit, not terminated
    assert observations[-1][6] == 0.0 and observations[-1][7] == 1.0  # time up, held
    # The same start needs more than 1.6 s to reach the target: a 460-step window fails.
    late = make(hold_steps=460)
    steps, _ = run_episode(late, nominal_policy(late), options={"target": 0.3})
    assert len(steps) == 500 and not steps[-1][1]["is_success"]
    assert abs(late.unwrapped.q[0] - 0.3) < base.goal_tolerance  # it arrived, too late


def test_reward_is_the_goal_reward_plus_bonus_minus_the_policys_action_cost(make):
    """r = goal_reward(achieved, desired) + success_bonus [success] - 0.01 a_pi^2, with
    the filter correcting (the drive policy pushes to the track end)."""
    env = make(filtered=True)
    base = env.unwrapped
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=0)
    corrected = 0
    for k in range(500):
        action = drive_policy(obs, rng, 0) if k < 300 else np.zeros(1)
        obs, reward, terminated, truncated, info = env.step(action)
        goal_part = base.goal_reward(base.achieved_goal(), base.desired_goal(), info)
        a = float(base.policy_action[0])
        assert a == action[0]
        expected = goal_part + 1.0 * info["is_success"] - 0.01 * a * a
        assert reward == pytest.approx(expected, abs=1e-12)
        distance = info["distance_to_target"]
        assert goal_part == pytest.approx(1 - distance / 2 + 0.5 * (distance <= 0.05))
        corrected += abs(base.last_correction[0]) > 1e-3
        if terminated or truncated:
            break
    assert corrected > 0


def test_goal_reward_is_vectorized_over_leading_dimensions(make):
    base = make().unwrapped
    rng = np.random.default_rng(0)
    achieved, desired = rng.uniform(-1, 1, (4, 3, 1)), rng.uniform(-1, 1, (4, 3, 1))
    desired[0, 0] = achieved[0, 0] + 0.01  # one within goal_tolerance
    batch = base.goal_reward(achieved, desired, [{}] * 12)
    assert batch.shape == (4, 3)
    for i in range(4):
        for j in range(3):
            single = base.goal_reward(achieved[i, j], desired[i, j], {})
            assert np.ndim(single) == 0 and batch[i, j] == single
    assert batch[0, 0] == pytest.approx(1.5 - 0.005)
    assert base.goal_tolerance == 0.05


@pytest.mark.parametrize("filtered", [False, True])
def test_doing_nothing_returns_less_than_the_nominal_controller(make, filtered):
    from safe_envs.agents import nominal_policy

    env = make(filtered=filtered)
    policy = nominal_policy(env)
    for seed in range(2):
        zero, _ = run_episode(env, None, seed)
        nominal, _ = run_episode(env, policy, seed)
        assert zero[-1][2] and len(zero) < 150  # the unbalanced pole falls
        for steps in (zero, nominal):
            assert all(0.0 <= r <= 1.5 + 1.0 for r, *_ in steps)  # per-step rewards O(1)
        assert sum(r for r, *_ in zero) < sum(r for r, *_ in nominal) - 300.0


def test_nominal_controllers_meet_the_task_behind_both_filters_and_an_aggressive_one_violates():
    """The task ceiling in small (python -m safe_envs.experiments.task_ceiling_pm_cp runs
    it over 50 seeds): the nominal LQR succeeds behind either filter with no violation
    (and, far from every bound, without one too); an aggressive LQR exceeds the
    pole-velocity bound without a filter, and behind either filter keeps it and still
    succeeds."""
    from safe_envs.experiments.task_ceiling_pm_cp import Case, measure

    seeds = range(4)
    bare = measure(Case(ENV_ID, "nominal", None), seeds)
    assert bare.summary["success_rate"] == 1.0
    assert bare.worst["pole_velocity"] < -1.5  # never near the bound: nothing to filter
    for controller in ("nominal", "aggressive"):
        for method in ("invariance", "cbf"):
            result = measure(Case(ENV_ID, controller, method), seeds)
            assert result.summary["success_rate"] == 1.0, (controller, method)
            assert result.summary["violations"] == 0 and result.summary["infeasible"] == 0
            assert max(result.worst.values()) <= 1e-9
    aggressive = measure(Case(ENV_ID, "aggressive", None), seeds)
    assert aggressive.summary["violations"] > 0 and aggressive.worst["pole_velocity"] > 0.05
    filtered = measure(Case(ENV_ID, "aggressive", "invariance"), seeds)
    assert filtered.summary["interventions"] > 0


# ---------------------------------------------------------------------- learning behind the filter
def ppo_behind_the_filter(timesteps: int) -> tuple[int, int, int]:
    """PPO (SB3 defaults, 2 envs, seed 0) through the default filter: (summed info["cost"],
    infeasible steps, steps) over all of training."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    class Counter(BaseCallback):
        def __init__(self):
            super().__init__()
            self.cost = self.infeasible = self.steps = 0

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                self.cost += info["cost"]
                self.infeasible += not info["safety"]["feasible"]
                self.steps += 1
            return True

    vec = make_vec_env(
        ENV_ID, n_envs=2, seed=0, wrapper_class=SafetyFilter, wrapper_kwargs={"record_time": False}
    )
    try:
        model = PPO("MlpPolicy", vec, n_steps=256, batch_size=128, n_epochs=2, seed=0, device="cpu")
        counter = Counter()
        model.learn(total_timesteps=timesteps, callback=counter)
    finally:
        vec.close()
    return counter.cost, counter.infeasible, counter.steps


def test_ppo_learns_behind_the_filter_without_violations():
    cost, infeasible, steps = ppo_behind_the_filter(1024)
    assert steps >= 1024
    assert (cost, infeasible) == (0, 0)


@pytest.mark.slow
def test_ppo_long_run_behind_the_filter_without_violations():
    """The run of issue 18 item 9 (there: 4 violations, 3 infeasible steps in 140k)."""
    cost, infeasible, steps = ppo_behind_the_filter(140_000)
    assert steps >= 140_000
    assert (cost, infeasible) == (0, 0)
