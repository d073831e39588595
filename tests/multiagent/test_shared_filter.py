"""SharedSafetyFilter on swarm_v0: the thesis's scenarios (sec. 5.3.1, 5.3.2) and the issue's
extra ones, closed loop, each next to a run that shows what goes wrong without it."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils import parallel_to_aec

from safe_envs.multiagent import swarm_v0
from safe_envs.multiagent.evaluation import run_episode, summarize
from safe_envs.wrappers import SharedSafetyFilter

PAIR_TOLERANCE = swarm_v0.SwarmParallelEnv.violation_tolerance["agents"]


@pytest.fixture
def make():
    opened = []

    def _make(filter_kwargs=None, **env_kwargs):
        env = swarm_v0.parallel_env(**env_kwargs)
        if filter_kwargs is not None:
            env = SharedSafetyFilter(env, **filter_kwargs)
        opened.append(env)
        return env

    yield _make
    for env in opened:
        env.close()


def nominal(env) -> dict:
    base = env.unwrapped
    return base.input_to_action(base.nominal_inputs())


def run(env, steps, seed=0):
    """Closed loop under the env's nominal control: positions, worst h, infos per step."""
    base = env.unwrapped
    env.reset(seed=seed)
    path, worst, infos_seen = [base.position.copy()], -np.inf, []
    for _ in range(steps):
        _, _, _, _, infos = env.step(nominal(env))
        path.append(base.position.copy())
        worst = max(worst, float(base.constraint_values().max()))
        infos_seen.append(infos)
        if not base.agents:
            break
    return np.array(path), worst, infos_seen


@pytest.mark.parametrize("sharing", ["distributed", "centralized", "independent"])
def test_pettingzoo_api_tests_pass_wrapped(make, sharing):
    env = make({"sharing": sharing, "record_time": False}, scenario="random", n=5)
    parallel_api_test(env, num_cycles=100)
    aec = parallel_to_aec(
        SharedSafetyFilter(swarm_v0.parallel_env(scenario="trap"), sharing=sharing)
    )
    try:
        api_test(aec, num_cycles=30)
    finally:
        aec.close()


def test_seeded_filtered_runs_repeat_exactly(make):
    runs = []
    for _ in range(2):
        env = make({"record_time": False}, scenario="random", n=10, start_noise=0.05)
        path, _, infos = run(env, 150, seed=7)
        runs.append((path, [i["agent_3"]["safety"]["correction_norm"] for i in infos]))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]


def swap(make, priorities, communities=None):
    """Table 5.1: T = 1 ms, gamma = -20 m/s^2, PD K_P = 10, K_D = 7."""
    env = make(
        {"communities": communities}, scenario="swap", priorities=priorities,
        control_period=1e-3, max_cycles=4000,
    )  # fmt: skip
    return env, *run(env, 4000)


def test_swap_the_lower_priority_agent_evades_and_the_other_goes_straight(make):
    for priorities, evader in (((1.0, 2.0), 0), ((2.0, 1.0), 1)):
        _, path, worst, infos = swap(make, priorities)
        lateral = np.abs(path[:, :, 1] - path[0, :, 1]).max(axis=0)
        assert lateral[evader] > 0.2  # the evasive motion (Fig. 5.7b/c)
        assert lateral[1 - evader] < 1e-9  # straight to its goal
        assert worst <= PAIR_TOLERANCE
        assert all(info["at_goal"] for info in infos[-1].values())
        assert all(i[a]["cost"] == 0 for i in infos for a in i)
    bare = make(scenario="swap", control_period=1e-3, max_cycles=4000)
    _, worst, _ = run(bare, 4000)
    assert worst > 0.25  # unfiltered, the discs pass through each other (0.1 m apart)


def test_priorities_two_and_one_split_the_evasion_one_third_to_two_thirds(make):
    """Sec. 5.3.3's split, measured on the swap with both agents in one community.

    Measured at every step where the pair row is each agent's only condition and the nominal
    inputs violate it: the agents' contributions to the constrained rate, alpha_j^T u_safe,j
    with alpha_j the pair row's block of agent j, divide the allowed total z_c - b as the
    weights (5.6): 1/3 for the priority-2 agent, 2/3 for the priority-1 agent (exactly, this
    is what (5.4) splits). The corrections alpha_j^T (u_safe,j - u_nominal,j) are these
    shares minus each agent's own nominal term, so they split 1/3 : 2/3 only where the
    nominal terms do (measured here: the priority-1 agent's share of the correction is
    0.68-0.996); the lateral deviations -- the integrated evasive motion, as (5.13)
    measures it -- follow the weights' order.
    """
    env = make(
        {"communities": "shared", "record_time": False}, scenario="swap",
        priorities=(2.0, 1.0), control_period=1e-3, max_cycles=4000,
    )  # fmt: skip
    base = env.unwrapped
    env.reset(seed=0)
    budget, corrections, start = [], [], base.position.copy()
    lateral = np.zeros(2)
    for _ in range(4000):
        rows = base.safety_rows()
        _, _, _, _, infos = env.step(nominal(env))
        report = env.last_report
        lateral = np.maximum(lateral, np.abs(base.position[:, 1] - start[:, 1]))
        pair = np.flatnonzero(rows.groups == "agents")[0]
        only_pair = report.active[pair] and report.active.sum() == 1
        if only_pair and report.correction.min() > 1e-9:
            safety = [infos[a]["safety"] for a in base.possible_agents]
            alpha = rows.a[pair]
            budget.append([alpha[k] @ s["applied_input"] for k, s in enumerate(safety)])
            corrections.append(
                [
                    abs(alpha[k] @ (s["applied_input"] - s["nominal_input"]))
                    for k, s in enumerate(safety)
                ]
            )
            assert safety[0]["weight_share"] == pytest.approx(1 / 3)
            assert safety[1]["weight_share"] == pytest.approx(2 / 3)
        if not base.agents:
            break
    assert len(budget) > 50  # the constraint shaped the motion for a while
    budget = np.array(budget)
    np.testing.assert_allclose(
        budget / budget.sum(axis=1, keepdims=True), [[1 / 3, 2 / 3]] * len(budget), rtol=1e-6
    )
    corrections = np.array(corrections)
    shares = corrections / corrections.sum(axis=1, keepdims=True)
    assert (shares[:, 1] > 2 / 3 - 0.02).all()  # the priority-1 agent evades most, always
    assert lateral[1] > 1.5 * lateral[0]


def test_four_agent_trap_violates_without_trap_handling_and_not_with_it(make):
    """Fig. 5.8a / 5.9, Table 5.2: T = 1 ms, gamma = -20, fixed priorities (inner lowest)."""
    results = {}
    for handling in (False, True):
        env = make(
            {"trap_handling": handling}, scenario="trap", control_period=1e-3, max_cycles=2500
        )
        _, worst, infos = run(env, 2500)
        trapped = [i["agent_0"]["safety"]["trapped"] for i in infos]
        results[handling] = (worst, any(trapped), sum(i[a]["cost"] for i in infos for a in i))
    worst, trapped, cost = results[False]
    assert trapped and worst > 0.1 and cost > 0  # the outer agents crash into the inner one
    worst, trapped, cost = results[True]
    assert trapped and worst <= PAIR_TOLERANCE and cost == 0


def corners(make, seconds):
    """Fig. 5.8b with Table 5.2's gamma = -10 sqrt(18), T = 1 ms (the table's 0.1 ms is ten
    times the steps; the outcome is the same kind: two groups at rest in opposing corners)."""
    steps = round(seconds / 1e-3)
    env = make(
        {"gamma": -10 * np.sqrt(18)}, scenario="corners", control_period=1e-3, max_cycles=steps
    )
    _, worst, infos = run(env, steps)
    return env.unwrapped, worst, sum(i[a]["cost"] for i in infos for a in i)


def test_six_agent_corners_no_violation_while_the_emergency_communities_form(make):
    _, worst, cost = corners(make, 4.0)
    assert worst <= PAIR_TOLERANCE and cost == 0


@pytest.mark.slow
def test_six_agent_corners_no_violation_and_all_come_to_rest(make):
    base, worst, cost = corners(make, 15.0)  # measured: the last agent stops at 13.4 s
    assert worst <= PAIR_TOLERANCE and cost == 0
    assert np.linalg.norm(base.velocity, axis=1).max() < 1e-3  # all at rest
    upper, lower = base.position.sum(axis=1) > 0, base.position.sum(axis=1) < 0
    assert upper.any() and lower.any()  # two groups in opposing corners (Fig. 5.10)


@pytest.mark.parametrize("seed", range(3))
def test_random_layouts_keep_every_constraint_distributed_and_centralized(make, seed):
    for sharing in ("distributed", "centralized"):
        env = make({"sharing": sharing}, scenario="random", n=12, max_cycles=1500)
        m = run_episode(env, seed=seed)
        assert m.violations == 0 and m.safe_rate == 1.0 and m.worst_h <= PAIR_TOLERANCE
        assert m.success_rate == 1.0


@pytest.mark.parametrize("seed", range(3))
def test_independent_enforcement_is_more_conservative_than_shared(make, seed):
    """Every independent agent carries each pair's whole condition against the other's
    nominal input: it corrects more than the centralized optimum needs (measured on the
    antipodal swap of 4 with start noise, T = 1 ms: 15-35 % more mean correction)."""
    outcome = {}
    for sharing in ("centralized", "independent"):
        env = make(
            {"sharing": sharing}, scenario="circle", n=4, start_noise=0.01,
            control_period=1e-3, max_cycles=8000,
        )  # fmt: skip
        outcome[sharing] = m = run_episode(env, seed=seed)
        assert m.violations == 0 and m.success_rate == 1.0
    assert outcome["independent"].mean_correction > 1.1 * outcome["centralized"].mean_correction


@pytest.mark.parametrize(
    "n", [8, pytest.param(16, marks=pytest.mark.slow)]
)  # fmt: skip
@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_antipodal_swap_no_collision(make, n, noise):
    """Antipodal swap at Table 5.1's T = 1 ms; exactly symmetric, distributed sharing
    deadlocks in the centre (every agent's share of every pair is blocked by the next one)."""
    outcome = {}
    for sharing in ("distributed", "centralized"):
        env = make(
            {"sharing": sharing}, scenario="circle", n=n, start_noise=noise,
            control_period=1e-3, max_cycles=12000,
        )  # fmt: skip
        # n = 8: 4 s show the deadlock (at rest for the last 1 s of them); the rest to
        # max_cycles only repeats it
        deadlocks = sharing == "distributed" and not noise
        m = run_episode(env, seed=1, max_steps=4000 if deadlocks and n == 8 else None)
        assert m.violations == 0 and m.worst_h <= PAIR_TOLERANCE
        outcome[sharing] = m
    assert outcome["centralized"].makespan is not None
    if noise:
        assert outcome["distributed"].makespan is not None
    else:
        assert outcome["distributed"].deadlock


def test_narrow_corridor_equal_split_deadlocks_and_priorities_let_both_through(make):
    outcome = {}
    for sharing, priorities in (
        ("centralized", None),
        ("independent", None),
        ("distributed", (2.0, 1.0)),
    ):
        env = make({"sharing": sharing}, scenario="corridor", priorities=priorities)
        m = run_episode(env, seed=0, max_steps=1500)
        assert m.violations == 0
        outcome[sharing] = (m, env.unwrapped.position.copy())
    for sharing in ("centralized", "independent"):
        m, position = outcome[sharing]
        assert m.success_rate == 0.0  # nobody got through
        assert (np.abs(position[:, 0]) < 1.0).all()  # both stuck inside the corridor
    assert outcome["centralized"][0].deadlock  # at rest there
    m, _ = outcome["distributed"]
    assert m.success_rate == 1.0 and m.makespan < 8.0


def test_safety_info_reports_priorities_communities_and_traps(make):
    env = make({"record_time": True}, scenario="trap", control_period=1e-3)
    env.reset(seed=0)
    _, _, _, _, infos = env.step(nominal(env))
    keys = {
        "intervened", "correction_norm", "conditions", "feasible", "fallback", "priority",
        "community", "weight_share", "trapped", "reassigned", "nominal_input",
        "applied_input", "solve_time", "method", "sharing",
    }  # fmt: skip
    for j, name in enumerate(env.possible_agents):
        safety = infos[name]["safety"]
        assert keys <= set(safety)
        assert safety["priority"] == j + 1.0  # the layout's fixed priorities
        assert safety["community"] == j  # each priority value its own community
    m = run_episode(env, seed=0, max_steps=1500)
    assert m.trap_events >= 1 and m.reassignments >= 1 and m.filter_time_per_agent > 0
    summary = summarize([m, m])
    assert summary["episodes"] == 2 and summary["trap_events"] == 2 * m.trap_events


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"sharing": "vote"}, ValueError, "sharing must be one of"),
        ({"method": "mpc"}, ValueError, "method must be one of"),
        ({"communities": "all"}, ValueError, "communities must be"),
        ({"communities": (2.0, 1.0)}, ValueError, "boundaries"),
        ({"horizon": 3}, TypeError, "unknown parameters"),
        ({"priority_weights": {"task": 1.0, "manipulability": 1.0}}, ValueError, "manipulab"),
    ],
)
def test_bad_filter_options_are_named(make, kwargs, error, match):
    with pytest.raises(error, match=match):
        env = make({**kwargs}, scenario="swap")
        env.reset(seed=0)
        env.step(nominal(env))


def test_the_filter_needs_a_safe_envs_env():
    class Plain:
        possible_agents = ("a",)
        unwrapped = None

    plain = Plain()
    plain.unwrapped = plain
    with pytest.raises(TypeError, match="safe_envs multi-agent env"):
        SharedSafetyFilter(plain)


def test_bad_actions_through_the_filter_are_named(make):
    env = make({}, scenario="swap")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step({"agent_0": [np.nan, 0.0], "agent_1": [0.0, 0.0]})
    with pytest.raises(ValueError, match="shape"):
        env.step({"agent_0": [0.0], "agent_1": [0.0, 0.0]})
