"""SharedSafetyFilter on dual_arm_v0 (thesis sec. 5.3.3): PettingZoo conformance, the crossing
kept safe, the static priorities' 1/3 : 2/3 split, dynamic priorities, bad input."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils import parallel_to_aec

from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.control.shared.priorities import PriorityWeights
from safe_envs.multiagent import dual_arm_v0
from safe_envs.wrappers.shared_safety_filter import SharedSafetyFilter

# one xdist worker runs this file (module fixture computed once)
pytestmark = pytest.mark.xdist_group("dual_arm_filtered")

#: the thesis's crossing references, five times as fast, with the human's pushes (20 N)
CROSSING = {"task": "trajectory", "time_scale": 5.0, "human": True, "push_force": 20.0}
#: 7 s: 35 s of the references, past their closest approach at 28.1 s
STEPS = 700
SEED = 0
#: Table 5.3's static task priorities c_tsk (left, right)
STATIC = (2.0, 1.0)
#: the weights (5.6) of one community with c = (2, 1): (1/2) / (1/2 + 1), 1 / (1/2 + 1)
THESIS_WEIGHTS = np.array([1.0 / 3.0, 2.0 / 3.0])
PAIR = 12  # the pair row (5.12) in constraint_values() and safety_rows()
AGENTS = ("left", "right")


@pytest.fixture
def make():
    """``make(filter_kwargs=None, **env_kwargs)``: dual_arm_v0, wrapped in a SharedSafetyFilter
    (``record_time=False``) unless ``filter_kwargs`` is None; closed at teardown."""
    opened = []

    def _make(filter_kwargs: dict | None = None, **env_kwargs):
        base = dual_arm_v0.parallel_env(**env_kwargs)
        opened.append(base)
        if filter_kwargs is None:
            return base
        return SharedSafetyFilter(base, record_time=False, **filter_kwargs)

    yield _make
    for env in opened:
        env.close()


@dataclass
class Run:
    """Per-step records of a closed-loop run (index k: step k, state after it unless noted)."""

    h: np.ndarray  # (steps, 13) constraint_values()
    cost: np.ndarray  # (steps, 2) infos[agent]["cost"]
    flange: np.ndarray  # (steps, 2, 3) measured flange positions p
    pushes: np.ndarray  # (steps, 2, 3) f_ext during the step
    rows: list = field(default_factory=list)  # safety_rows() BEFORE the step
    criteria: list = field(default_factory=list)  # priority_criteria() BEFORE the step
    reports: list = field(default_factory=list)  # the filter's last_report of the step
    infos: list = field(default_factory=list)


def run_crossing(env, steps: int = STEPS, seed: int = SEED) -> Run:
    """Drive ``env`` (bare or filtered) with the thesis's nominal control for ``steps``."""
    base = env.unwrapped
    env.reset(seed=seed)
    h, cost, flange, pushes = [], [], [], []
    rows, criteria, reports, infos_seen = [], [], [], []
    for _ in range(steps):
        rows.append(base.safety_rows())
        criteria.append(base.priority_criteria())
        pushes.append(base.pushes.copy())
        _, _, _, _, infos = env.step(base.input_to_action(base.nominal_inputs()))
        h.append(base.constraint_values())
        cost.append([infos[a]["cost"] for a in AGENTS])
        flange.append(base.end_effector.copy())
        reports.append(getattr(env, "last_report", None))
        infos_seen.append(infos)
    return Run(
        np.array(h), np.array(cost), np.array(flange), np.array(pushes),
        rows, criteria, reports, infos_seen,
    )  # fmt: skip


def tolerances(base) -> np.ndarray:
    return np.array([base.violation_tolerance[g] for g in base.constraint_groups])


def assert_safe(run: Run, base) -> None:
    """Every constraint within the env's violation_tolerance at every step, cost 0, every
    agent's filter problem solved (no fallback)."""
    excess = run.h - tolerances(base)
    if (excess > 0).any():
        k, i = np.argwhere(excess > 0)[0]
        raise AssertionError(
            f"constraint {i} ({base.constraint_groups[i]}) violated at step {k}: "
            f"h = {run.h[k, i]:.3e}, worst per row {run.h.max(axis=0)}"
        )
    assert (run.cost == 0).all(), np.argwhere(run.cost > 0)[:5]
    for k, infos in enumerate(run.infos):
        for a in AGENTS:
            safety = infos[a]["safety"]
            assert safety["feasible"] and safety["fallback"] is None, (k, a, safety)


def pair_only(report) -> bool:
    """The pair row is the only row in the filter's active set (B_max of Algorithm 1)."""
    return np.flatnonzero(report.active).tolist() == [PAIR]


def pair_blocks(rows) -> np.ndarray:
    """alpha_j^T ``(2, 3)`` of the pair row for agent j = left, right (from its slots)."""
    alpha = np.zeros((2, 3))
    alpha[rows.agents[PAIR]] = rows.a[PAIR]
    return alpha


def inputs(infos, key: str) -> np.ndarray:
    return np.array([infos[a]["safety"][key] for a in AGENTS])


@pytest.fixture(scope="module")
def nominal_run() -> Run:
    """The crossing without a filter (the twin of the filtered runs: same seed, pushes)."""
    env = dual_arm_v0.parallel_env(**CROSSING)
    try:
        return run_crossing(env)
    finally:
        env.close()


# ---------------------------------------------------------------------- conformance
@pytest.mark.parametrize("task", ["trajectory", "goals"])
def test_filtered_env_passes_the_parallel_and_aec_api_tests(make, task):
    parallel_api_test(make({}, task=task), num_cycles=100)
    api_test(parallel_to_aec(make({}, task=task)), num_cycles=30)


def _assert_same(a, b, where="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def _random_run(env, seed: int, steps: int = 150) -> list:
    rng = np.random.default_rng(seed)
    out = [env.reset(seed=seed)]
    for _ in range(steps):
        out.append(env.step({a: rng.uniform(-1.0, 1.0, 3) for a in AGENTS}))
    return out


@pytest.mark.parametrize("task", ["trajectory", "goals"])
def test_seeded_filtered_runs_repeat_exactly(make, task):
    kwargs = {"task": task, "push_force": 30.0, "goal_period": 0.5, "priorities": STATIC}
    first, second = (_random_run(make({}, **kwargs), seed=3) for _ in range(2))
    for k, (x, y) in enumerate(zip(first, second, strict=True)):
        for part, (p, q) in enumerate(zip(x, y, strict=True)):
            _assert_same(p, q, f"step {k}, part {part}")
    # the filter had something to do, and another seed is another run
    assert sum(step[4]["left"]["safety"]["intervened"] for step in first[1:]) > 0
    other = _random_run(make({}, **kwargs), seed=4)
    assert not np.array_equal(other[-1][0]["left"], first[-1][0]["left"])


# ---------------------------------------------------------------------- the crossing
@pytest.mark.parametrize("sharing", ["distributed", "centralized"])
@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_filter_keeps_the_crossing_safe_that_nominal_control_violates(
    make, nominal_run, method, sharing
):
    """The thesis's crossing with the human's pushes: without a filter the pair constraint is
    violated by up to 0.09 m and the left arm leaves the box; with shared corrective control
    every constraint stays within the env's violation_tolerance at every step."""
    env = make({"method": method, "sharing": sharing}, priorities=STATIC, **CROSSING)
    run = run_crossing(env)
    assert_safe(run, env.unwrapped)
    # the filter really worked on the pair, while the human pushed
    assert sum(bool(report.active[PAIR]) for report in run.reports) >= 20
    assert (np.abs(run.pushes).sum(axis=2) > 0).any(axis=1).sum() >= 100
    corrected = [any(info[a]["safety"]["intervened"] for a in AGENTS) for info in run.infos]
    assert sum(corrected) >= 100
    # the same run without the filter (the env's own nominal-only numbers)
    assert 0.08 < nominal_run.h[:, PAIR].max() < 0.1  # measured 0.0898
    assert nominal_run.h[:, :6].max() > 0.03  # the left reference dips 4 cm below the box
    assert ((nominal_run.cost > 0).sum(axis=0) > 100).all()


# ---------------------------------------------------------------------- the 1/3 : 2/3 split
def test_static_priorities_split_the_pair_condition_one_third_two_thirds(
    make, nominal_run, monkeypatch
):
    """Table 5.3's static priorities (2, 1) in one community (``communities="shared"``):
    the weights (5.6) are w_l = 1/3, w_r = 2/3.

    Measured at every step where the pair row is the filter's only active row and each
    agent's only condition: with alpha_j the pair row's block of agent j from
    ``base.safety_rows()`` taken before the step and g the row's allowance
    (sum_j alpha_j^T u_j <= g, (5.2); here z_c - b of sampled-time invariance control), each
    agent's condition (5.4) is alpha_j^T u_j <= w_j g. So

    * every agent the filter corrected applies alpha_j^T u_safe,j = w_j g, to 1e-9 relative,
      with g from an independent centralized solve of the same step (whose solution lies on
      sum_j alpha_j^T u_j = g); an uncorrected agent kept u_nominal,j and
      alpha_j^T u_nominal,j <= w_j g;
    * where both were corrected, alpha_l^T u_safe,l : alpha_r^T u_safe,r = 1/3 : 2/3.

    (5.4) shares the allowance g, not the correction: the correction along the gradient,
    alpha_j^T (u_safe,j - u_nominal,j) = w_j g - alpha_j^T u_nominal,j, divides as 1/3 : 2/3
    only where the nominal inputs' contributions alpha_j^T u_nominal,j do (measured, seed 0,
    203 steps with both corrected: the left's share of it 0.007 .. 0.359, mean 0.286), so it
    is printed, not asserted.
    The thesis's relative position deviation (5.13) against the nominal-only twin run is
    printed too, with only its trend asserted: the higher-priority left arm deviates less.
    The pair row's rate is switched off here (its condition at t_k + T would be a second
    condition per agent, split the same way): one condition per agent, as in Table 5.3.
    """
    from safe_envs.control import Kinematics

    monkeypatch.setattr(Kinematics, "rated", property(lambda self: False))
    env = make({"communities": "shared"}, priorities=STATIC, **CROSSING)
    base = env.unwrapped
    run = run_crossing(env)
    assert_safe(run, base)
    central = SharedCorrectiveControl(2, 3, sharing="centralized", **env.settings)

    steps, both, skipped, correction_share = [], 0, 0, []
    for k, (report, rows, infos) in enumerate(zip(run.reports, run.rows, run.infos, strict=True)):
        if not (pair_only(report) and report.conditions.tolist() == [1, 1]):
            continue
        steps.append(k)
        shares = [infos[a]["safety"]["weight_share"] for a in AGENTS]
        np.testing.assert_allclose(shares, THESIS_WEIGHTS, rtol=1e-12)
        np.testing.assert_allclose(report.weight, THESIS_WEIGHTS, rtol=1e-12)
        assert [infos[a]["safety"]["community"] for a in AGENTS] == [0, 0]
        alpha = pair_blocks(rows)
        u_no, u_safe = inputs(infos, "nominal_input"), inputs(infos, "applied_input")
        contribution = np.einsum("jm,jm->j", alpha, u_safe)
        corrected = report.correction > 0
        u_c, central_report = central.filter(u_no, rows)
        if pair_only(central_report) and central_report.correction.sum() > 0:
            g = float(np.einsum("jm,jm->", alpha, u_c))
            scale = abs(g) + np.abs(contribution).sum()
            np.testing.assert_allclose(
                contribution[corrected], THESIS_WEIGHTS[corrected] * g, rtol=0, atol=1e-9 * scale
            )
            assert (contribution[~corrected] <= THESIS_WEIGHTS[~corrected] * g + 1e-9 * scale).all()
        else:
            skipped += 1
        np.testing.assert_array_equal(u_safe[~corrected], u_no[~corrected])
        if corrected.all():
            both += 1
            assert contribution[0] / contribution.sum() == pytest.approx(1.0 / 3.0, rel=1e-9)
            along = np.einsum("jm,jm->j", alpha, u_safe - u_no)
            correction_share.append(along[0] / along.sum())
    steps = np.array(steps)
    # the pair constraint was really active, over most of the crossing (measured 219 steps)
    assert len(steps) >= 150 and both >= 150 and skipped <= 0.05 * len(steps)

    # (5.13): e_rel,l = ||e_p,l|| / (||e_p,l|| + ||e_p,r||), e_p = flange minus the twin's
    deviation = np.linalg.norm(run.flange[steps] - nominal_run.flange[steps], axis=2)
    relative = deviation[:, 0] / deviation.sum(axis=1)
    share = np.array(correction_share)
    print(
        f"\n1/3 : 2/3 split, {len(steps)} pair-only steps ({both} with both corrected, "
        f"{skipped} without a centralized reference): left share of the correction along "
        f"alpha mean {share.mean():.4f} (min {share.min():.4f}, max {share.max():.4f}); "
        f"(5.13) e_rel,l mean {relative.mean():.4f}, median {np.median(relative):.4f}, "
        f"e_rel,r mean {1 - relative.mean():.4f}"
    )
    assert relative.mean() < 0.5  # the loose trend: left (priority 2) deviates less


def test_separate_communities_leave_the_pair_to_the_lower_priority(make, monkeypatch):
    """``communities=None``: priorities (2, 1) are two communities, the right arm (the lowest)
    is the pair row's only active agent (Def. 5.4). At every step where the pair row is the
    only active row the left arm has no condition and keeps its nominal input exactly (its
    correction along alpha is 0), and the right arm carries the whole condition:
    alpha_r^T u_safe,r = g - alpha_l^T u_nominal,l (g from an independent centralized solve),
    with weight share 1. The pair row's rate is switched off (one condition per agent, see
    the test above)."""
    from safe_envs.control import Kinematics

    monkeypatch.setattr(Kinematics, "rated", property(lambda self: False))
    env = make({"communities": None}, priorities=STATIC, **CROSSING)
    run = run_crossing(env)
    assert_safe(run, env.unwrapped)
    central = SharedCorrectiveControl(2, 3, sharing="centralized", **env.settings)
    steps = checked = 0
    for report, rows, infos in zip(run.reports, run.rows, run.infos, strict=True):
        if not pair_only(report):
            continue
        steps += 1
        left, right = (infos[a]["safety"] for a in AGENTS)
        assert report.conditions.tolist() == [0, 1]
        assert (left["community"], right["community"]) == (1, 0)
        assert not left["intervened"] and left["correction_norm"] == 0.0
        assert left["weight_share"] is None and right["weight_share"] == 1.0
        np.testing.assert_array_equal(left["applied_input"], left["nominal_input"])
        alpha = pair_blocks(rows)
        u_no, u_safe = inputs(infos, "nominal_input"), inputs(infos, "applied_input")
        assert alpha[0] @ (u_safe[0] - u_no[0]) == 0.0
        u_c, central_report = central.filter(u_no, rows)
        if right["intervened"] and pair_only(central_report):
            checked += 1
            g = float(np.einsum("jm,jm->", alpha, u_c))
            scale = abs(g) + abs(alpha[0] @ u_no[0]) + abs(alpha[1] @ u_safe[1])
            assert abs(alpha[1] @ u_safe[1] - (g - alpha[0] @ u_no[0])) <= 1e-9 * scale
    assert steps >= 100 and checked >= 0.9 * steps  # measured 153 steps


# ---------------------------------------------------------------------- dynamic priorities
@pytest.mark.parametrize(
    "weights",
    [PriorityWeights.table_5_3(), PriorityWeights.table_5_3().as_dict()],
    ids=["PriorityWeights", "mapping"],
)
def test_dynamic_priorities_follow_the_criteria_and_keep_the_constraints(make, weights):
    """Table 5.3's dynamic weights (omega_Phi 0.5, omega_f 0.1, omega_jl 0.05, omega_J 0.4,
    Phi_th = 0.025 m) in one community: every step's reported priority is (5.9) of the env's
    criteria before the step plus 0.5 times a count of nearly active constraints, the pushes
    change it (and which arm has the higher priority), the weight shares at pair-only steps
    are (5.6) of those priorities, and every constraint holds."""
    env = make(
        {"communities": "shared", "priority_weights": weights, "threshold": 0.025},
        priorities=STATIC,
        **CROSSING,
    )
    run = run_crossing(env)
    assert_safe(run, env.unwrapped)
    priority = np.array([[info[a]["safety"]["priority"] for a in AGENTS] for info in run.infos])
    force = np.array([c["external_force"] for c in run.criteria])
    known = np.array(
        [
            0.1 * c["external_force"] + 0.05 * c["joint_limits"] + 0.4 * c["manipulability"]
            for c in run.criteria
        ]
    )
    np.testing.assert_allclose(force, np.linalg.norm(run.pushes, axis=2), rtol=1e-15)
    nearly_active = (priority - known) / 0.5  # c_Phi: each agent has 7 constraints
    np.testing.assert_allclose(nearly_active, np.round(nearly_active), rtol=0, atol=1e-9)
    assert (np.round(nearly_active) >= 0).all() and (np.round(nearly_active) <= 7).all()
    assert (np.round(nearly_active) > 0).any()  # the criterion took part
    # The priorities change over time with the pushes: both arms are pushed, the force term
    # moves the right arm's priority by more than 1, and on some steps it alone decides
    # which arm has the higher priority (so which evades more).
    assert ((force > 0).sum(axis=0) >= 20).all()  # measured 30 (left), 181 (right) steps
    assert 0.1 * force[:, 1].max() > 1.0 and np.ptp(priority[:, 1]) > 1.0
    without_force = priority - 0.1 * force
    flipped = np.sign(priority[:, 0] - priority[:, 1]) != np.sign(
        without_force[:, 0] - without_force[:, 1]
    )
    assert flipped.sum() >= 10
    assert (priority[:, 0] > priority[:, 1]).sum() >= 10
    assert (priority[:, 0] < priority[:, 1]).sum() >= 10
    shared = 0
    for report, infos, c in zip(run.reports, run.infos, priority, strict=True):
        # one condition per agent, or two: the pair row at t_k and at t_k + T (its rate)
        if pair_only(report) and report.conditions.tolist() in ([1, 1], [2, 2]):
            shared += 1
            expected = (1.0 / c) / (1.0 / c).sum()
            shares = [infos[a]["safety"]["weight_share"] for a in AGENTS]
            np.testing.assert_allclose(shares, expected, rtol=1e-12)
    assert shared >= 50


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "actions, match",
    [
        ({"left": [0.0, 0.0, 0.0]}, "missing"),
        ({"left": [0.0] * 3, "right": [0.0] * 3, "middle": [0.0] * 3}, "unknown"),
        ({"left": [0.0, 0.0], "right": [0.0] * 3}, r"left must have shape \(3,\)"),
        ({"left": [0.0] * 3, "right": [[0.0] * 3]}, r"right must have shape \(3,\)"),
        ({"left": 0.0, "right": [0.0] * 3}, "shape"),
        ({"left": [0.0] * 3, "right": [np.nan, 0.0, 0.0]}, "right contains NaN"),
        ({"left": [np.inf, 0.0, 0.0], "right": [0.0] * 3}, "left contains NaN or inf"),
        ([[0.0] * 3, [0.0] * 3], "dict"),
    ],
)
def test_bad_actions_through_the_filter_are_named(make, actions, match):
    env = make({}, **CROSSING)
    base = env.unwrapped
    env.reset(seed=SEED)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    # nothing was stepped or filtered, and the next good step works
    assert base.cycle == 0 and env.last_report is None
    env.step(base.input_to_action(base.nominal_inputs()))
    assert base.cycle == 1 and env.last_report is not None
