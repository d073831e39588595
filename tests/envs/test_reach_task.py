"""The reaching task of SafeReach-v0 and SafeReachTorque-v0 (issue 20, item 1).

Success is "reached and held" against the admissible target, the hand never covers that
target, the reward is the goal interface's dense term plus a success bonus minus a penalty on
the policy's own action, the observation carries the target, the time left, the filter's last
correction and the hold progress, and the nominal controller meets the task behind both
filters with no violation while a variant that aims beyond the box violates without them.
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.agents import nominal_policy
from safe_envs.envs.human import SimulatedHuman
from safe_envs.envs.reach import WORKSPACE_LOWER, WORKSPACE_UPPER
from safe_envs.experiments.task_ceiling import TARGET_SUCCESS, main, measure_ceiling

REACH = "safe_envs/SafeReach-v0"
TORQUE = "safe_envs/SafeReachTorque-v0"
ENVS = [REACH, TORQUE]
#: per env: slices of the observation (flange p, t - p, time left, correction, progress)
LAYOUT = {
    REACH: (slice(6, 9), slice(9, 12), 21, slice(22, 25), 25),
    TORQUE: (slice(14, 17), slice(20, 23), 23, slice(24, 31), 31),
}


def box(base) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(base, "workspace_lower"):
        return base.workspace_lower, base.workspace_upper
    return base.workspace.lower, base.workspace.upper


def penalty(env_id: str, base, action: np.ndarray) -> float:
    """The effort term each env's docstring states, for ``action``."""
    if env_id == REACH:
        return base.effort_weight * float(action @ action)
    return base.effort_weight * float(np.minimum(action * action, 1.0).mean())


def beyond_the_box(env_id: str, policy):
    """The nominal law aimed 10 cm beyond the target's nearest face (a hostile variant that
    drives the flange out of the workspace)."""
    p, rel, *_ = LAYOUT[env_id]

    def act(obs):
        obs = np.array(obs, dtype=float)
        target = obs[p] + obs[rel]
        lower, upper = WORKSPACE_LOWER, WORKSPACE_UPPER
        gaps = np.concatenate((target - lower, upper - target))
        k = int(np.argmin(gaps))
        aim = target.copy()
        aim[k % 3] += -0.1 if k < 3 else 0.1
        obs[rel] = aim - obs[p]
        return policy(obs)

    return act


# ---------------------------------------------------------------------- the target
@pytest.mark.parametrize("env_id", ENVS)
def test_admissible_target_is_the_goal_clipped_into_the_shrunk_box(make, env_id):
    env = make(env_id)
    base = env.unwrapped
    lower, upper = box(base)
    inset = base.TARGET_INSET
    moved = 0
    for seed in range(20):
        _, info = env.reset(seed=seed)
        target = base.desired_goal()
        np.testing.assert_array_equal(target, np.clip(base.goal, lower + inset, upper - inset))
        np.testing.assert_array_equal(info["target"], target)
        assert (target > lower).all() and (target < upper).all()
        moved += not np.array_equal(target, base.goal)
    assert 0 < moved < 20  # some goals lie outside the shrunk box, some inside
    inside = 0.5 * (lower + upper) + 0.05
    env.reset(seed=0, options={"goal": inside})
    np.testing.assert_array_equal(base.desired_goal(), inside)
    env.reset(seed=0, options={"goal": upper + 0.03})  # beyond a corner
    np.testing.assert_allclose(base.desired_goal(), upper - inset)
    with pytest.raises(ValueError, match="goal"):
        env.reset(options={"goal": [0.4, np.nan, 0.5]})


def test_the_hand_keeps_out_of_the_targets_ball():
    """The motion rule alone: with the end effector held on the target and most motions
    lunging at it, the hand centre never comes within hand_radius + clearance of the
    target (every 5 ms over a minute); without a target the same hand reaches the end
    effector."""
    target = np.array([0.5, 0.2, 0.4])  # near three faces: the ball pokes out of the box
    closest = {}
    for with_target in (True, False):
        rng = np.random.default_rng(0)
        human = SimulatedHuman(rng, 0.15, WORKSPACE_LOWER, WORKSPACE_UPPER, 0.0, lunge_share=0.8)
        human.reset(rng, target, target if with_target else None)
        distances = [
            np.linalg.norm(human.hand(t, target)[0] - target) for t in np.arange(0.0, 60.0, 0.005)
        ]
        closest[with_target] = min(distances)
    assert human.target_keep_out == pytest.approx(0.15 + 0.3 * 0.15)
    assert closest[True] >= human.target_keep_out
    assert closest[True] < human.target_keep_out + 0.05  # it still comes close
    assert closest[False] < 0.15  # without the rule it covers the held target


@pytest.mark.parametrize("rule", [True, False], ids=["rule", "no_rule"])
def test_a_held_target_stays_reachable(make, rule):
    """The nominal law holds the target (success switched off by an unreachable hold
    window): with the rule, the true hand sphere never covers the target (K = 0 covered
    steps in a row) and the flange stays within the tolerance once there; without it (the
    human told no target), the lunges at the held end effector cover it and push it off."""
    env = make(REACH, filtered=True, hold_steps=10**6, lunge_share=0.8, push_force=0.0)
    base = env.unwrapped
    policy = nominal_policy(env)
    covered_run = longest_covered = 0
    closest, off_after_reaching = np.inf, 0
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        if not rule:
            base.human.target = None
        reached = False
        for _ in range(env.spec.max_episode_steps):
            obs, _, terminated, _, info = env.step(policy(obs))
            gap = float(np.linalg.norm(base.hand_constraint.centers[0] - base.target))
            closest = min(closest, gap)
            covered_run = covered_run + 1 if gap < base.hand_radius else 0
            longest_covered = max(longest_covered, covered_run)
            reached |= info["distance_to_target"] < 0.5 * base.goal_tolerance
            off_after_reaching += reached and info["distance_to_target"] > base.goal_tolerance
            assert info["cost"] == 0 and not terminated
    if rule:
        assert longest_covered == 0
        assert closest >= base.human.target_keep_out
        assert off_after_reaching == 0
    else:
        assert longest_covered > 0 and off_after_reaching > 0


# ---------------------------------------------------------------------- success
@pytest.mark.parametrize("env_id", ENVS)
def test_success_is_reached_and_held_and_ends_the_episode(make, env_id):
    """is_success at step k iff the flange was within goal_tolerance of the target for
    hold_steps steps in a row up to k (recounted here from the distances); the episode
    terminates there, with the bonus, and the observation's hold progress counts along."""
    env = make(env_id, filtered=True)
    base = env.unwrapped
    policy = nominal_policy(env)
    *_, progress_at = LAYOUT[env_id]
    for seed in range(2):
        obs, info = env.reset(seed=seed)
        assert info["is_success"] is False and obs[progress_at] == 0.0
        run = 0
        for _ in range(env.spec.max_episode_steps):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            run = run + 1 if info["distance_to_target"] <= base.goal_tolerance else 0
            expected = run >= base.task.hold_steps
            assert info["is_success"] is expected
            assert terminated is expected
            assert info["success_bonus"] == (base.success_bonus if expected else 0.0)
            assert obs[progress_at] == pytest.approx(min(1.0, run / base.task.hold_steps))
            if terminated or truncated:
                break
        assert terminated and not truncated, seed
        dense = float(base.goal_reward(info["end_effector"], base.desired_goal(), info))
        bonus = reward - dense + penalty(env_id, base, base.policy_action)
        assert bonus == pytest.approx(base.success_bonus)


# ---------------------------------------------------------------------- reward, goals
@pytest.mark.parametrize("env_id", ENVS)
def test_reward_charges_the_policy_action_not_the_correction(make, env_id):
    """Behind the filter, a saturated policy pushed back at a face: every reward equals
    goal_reward(p, t) - penalty(policy_action), and the corrected steps tell it apart
    from a penalty on the applied action."""
    env = make(env_id, filtered=True)
    base = env.unwrapped
    env.reset(seed=3)
    action = np.ones(env.action_space.shape)
    corrected = 0
    for _ in range(150):
        _, reward, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(base.policy_action, action)
        dense = base.goal_reward(base.achieved_goal(), base.desired_goal(), info)
        assert reward == pytest.approx(dense - penalty(env_id, base, action), abs=1e-12)
        assert info["effort_penalty"] == penalty(env_id, base, action)
        assert reward == dense + info["success_bonus"] - info["effort_penalty"]
        applied = base.input_to_action(info["applied_input"])
        if abs(penalty(env_id, base, applied) - penalty(env_id, base, action)) > 1e-6:
            corrected += 1
        assert not (terminated or truncated)
    assert corrected > 0, "the filter never corrected the policy: the test tells nothing"


@pytest.mark.parametrize("env_id", ENVS)
def test_goal_reward_is_vectorized_like_a_goal_env(make, env_id):
    base = make(env_id).unwrapped
    base.reset(seed=0)
    rng = np.random.default_rng(0)
    achieved, desired = rng.normal(size=(4, 5, 3)), rng.normal(size=(4, 5, 3))
    desired[0, :3] = achieved[0, :3] + [[0.0, 0.0, 0.01], [0.0, 0.029, 0.0], [0.031, 0.0, 0.0]]
    batch = base.goal_reward(achieved, desired, np.full((4, 5), {}))
    assert batch.shape == (4, 5)
    distance = np.linalg.norm(achieved - desired, axis=-1)
    hold = getattr(base, "hold_reward", 0.0)
    np.testing.assert_allclose(batch, -distance + hold * (distance <= base.goal_tolerance))
    if env_id == REACH:  # within the tolerance, and just outside it
        np.testing.assert_allclose(batch[0, :3], [-0.01 + 0.05, -0.029 + 0.05, -0.031])
    single = base.goal_reward(achieved[1, 2], desired[1, 2], {})
    assert np.ndim(single) == 0 and float(single) == batch[1, 2]
    np.testing.assert_array_equal(base.achieved_goal(), base._last_info["end_effector"])
    np.testing.assert_array_equal(base.desired_goal(), base.target)
    assert base.goal_tolerance == 0.03


@pytest.mark.parametrize("env_id", ENVS)
def test_observation_carries_target_time_correction_and_progress(make, env_id):
    env = make(env_id, filtered=True)
    base = env.unwrapped
    p, rel, time_at, correction, progress_at = LAYOUT[env_id]
    obs, _ = env.reset(seed=3)
    assert env.observation_space.shape == obs.shape == (progress_at + 1,)
    assert obs[time_at] == 1.0 and not obs[correction].any()
    corrected = False
    for _ in range(80):
        obs, *_ = env.step(np.ones(env.action_space.shape))
        assert env.observation_space.contains(obs)
        flange = base.achieved_goal()
        np.testing.assert_allclose(obs[p], flange, atol=1e-6)
        np.testing.assert_allclose(obs[rel], base.desired_goal() - flange, atol=1e-6)
        assert obs[time_at] == pytest.approx(base.time_left())
        np.testing.assert_allclose(obs[correction], np.tanh(base.last_correction), atol=1e-6)
        assert obs[progress_at] == pytest.approx(base.task.progress)
        corrected |= bool(np.abs(obs[correction]).max() > 1e-3)
    assert corrected


# ---------------------------------------------------------------------- the ceiling
@pytest.mark.parametrize(
    ("env_id", "method"), [(REACH, "invariance"), (REACH, "cbf"), (TORQUE, "invariance")]
)
def test_nominal_controller_meets_the_task_behind_the_filter(env_id, method):
    """Few episodes of the ceiling (docs/envs.md has the 50-seed numbers): every one a
    success, no violation, and doing nothing returns less."""
    result = measure_ceiling(env_id, method, episodes=3, zero_episodes=2)
    assert result.successes == 3 and result.violations == 0, result
    assert result.zero_return < result.nominal_return, result


def test_nominal_torque_controller_behind_the_cbf_filter_is_safe_and_beats_doing_nothing():
    """Behind the CBF filter with Table 3.3's box parameters the flange crawls toward the
    faces and joint limits and rarely reaches the target within 3 s (docs/envs.md, "Task
    ceilings"); it still violates nothing and returns more than the zero action."""
    result = measure_ceiling(TORQUE, "cbf", episodes=1, zero_episodes=1)
    assert result.violations == 0, result
    assert result.zero_return < result.nominal_return, result


@pytest.mark.parametrize("env_id", ENVS)
def test_aiming_beyond_the_box_violates_without_the_filter_only(make, env_id):
    """The constraints are active in these episodes: the same law aimed 10 cm beyond the
    target's face drives the flange out of the box unfiltered; behind the filter it is
    corrected and nothing is violated."""
    costs = {}
    for filtered in (False, True):
        env = make(env_id, filtered=filtered)
        policy = beyond_the_box(env_id, nominal_policy(env, project_goal=False))
        cost = 0
        for seed in range(2):
            obs, _ = env.reset(seed=seed)
            for _ in range(env.spec.max_episode_steps):
                obs, _, terminated, truncated, info = env.step(policy(obs))
                cost += info["cost"]
                if terminated or truncated:
                    break
        costs[filtered] = cost
    assert costs[False] > 0 and costs[True] == 0, costs


def test_ceiling_script_prints_the_table_with_its_target(capsys):
    assert main(["--env", "SafeReach-v0", "--filter", "invariance", "--episodes", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| env | filter | episodes | success")
    assert "target" in lines[0]
    row = lines[2].split("|")
    assert row[1].strip() == "SafeReach-v0" and row[2].strip() == "invariance"
    assert f">= {TARGET_SUCCESS:.2f}" in lines[2]


def published_ceiling_rows() -> dict[tuple[str, str], str]:
    """The rows of docs/envs.md's "Task ceilings" table, by (env, filter)."""
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "envs.md").read_text()
    section = text.split("## Task ceilings (measured)", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| SafeReach"):
            rows[cells[0], cells[1]] = line
    return rows


@pytest.mark.parametrize(
    ("env_id", "method", "zero_episodes"),
    [
        (REACH, "invariance", 50),
        pytest.param(REACH, "cbf", 50, marks=pytest.mark.slow),
        pytest.param(TORQUE, "invariance", 50, marks=pytest.mark.slow),
        pytest.param(TORQUE, "cbf", 10, marks=pytest.mark.slow),
    ],
)
def test_the_published_ceiling_is_what_the_code_prints(env_id, method, zero_episodes):
    """docs/envs.md's ceiling rows are the script's output at their settings (50 episodes,
    seeds 0-49; the zero action on as many, 10 for the last row): a change of the task, the
    reward or the filter that moves a figure fails here until the table is regenerated."""
    from safe_envs.agents.tables import markdown_table
    from safe_envs.experiments.task_ceiling import COLUMNS

    result = measure_ceiling(env_id, method, episodes=50, zero_episodes=zero_episodes)
    printed = markdown_table([result.row()], COLUMNS).splitlines()[-1]
    assert published_ceiling_rows()[result.env, method] == printed
