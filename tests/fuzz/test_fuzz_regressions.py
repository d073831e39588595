"""Failures the fuzz tests found, kept as explicit cases (see tests/fuzz/README.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.control.shared.agent_rows import AgentRows
from safe_envs.control.shared.traps import trap_certificate

# Normalized rows and right-hand sides one agent's CBF conditions gave in the example below:
# rows whose input gain kappa a is ~1e-11 get beta / ||A_i|| up to -1e20. DAQP's answer fails
# its check there, and HiGHS gave up (status 15) on the unscaled objective, which made
# trap_certificate raise RuntimeError out of the filter.
HUGE_ROWS = np.array(
    [
        [0.24612359231138156, -0.35630008402799085, -0.9013730789353472],
        [0.384544482161724, 0.6372075861590281, 0.6679012152858806],
        [-0.7846946676165094, 0.595443866215437, 0.17233943483900768],
        [-0.7236298191918482, 0.3108281502791214, -0.6162351383769291],
        [-0.5832500967148817, -0.3212725010497633, -0.7460585129541186],
        [-0.9958037848263628, 0.08023645680612009, -0.044010602412267376],
    ]
)
HUGE_BETA = np.array(
    [
        -993659107.1688321,
        36129730144.89397,
        -1434970919845.067,
        -1.0936138788287057e20,
        454659429486.26794,
        119493077552.94518,
    ]
)


def test_trap_test_of_conditions_with_huge_right_hand_sides_does_not_raise():
    certificate = trap_certificate(HUGE_ROWS, HUGE_BETA)
    # The set is not empty: this u meets every row (HiGHS on the problem scaled by 1e-20).
    u = 1.0936138788287057e20 * np.array([0.0, -1.1126639052156744, 1.061531054821717])
    slack = 1e-12 * (np.abs(HUGE_BETA) + np.abs(HUGE_ROWS) @ np.abs(u))
    assert (HUGE_ROWS @ u - HUGE_BETA <= slack).all()
    assert not certificate.trapped
    assert np.isfinite(certificate.value)


def test_distributed_cbf_filter_with_fast_agents_returns_finite_inputs():
    """The shared filter call the fuzz test found (4 agents at 300 m/s, zeta_b = 972): it
    raised RuntimeError from the trap test before; now every agent gets a finite input."""
    derivatives = [
        [-1.2933578323504484, -71.42895313920525],
        [-1.7902377977245765, 187.2337030889342],
        [-2.6941799446103345, 52.10218829044128],
        [-2.296104870845905, 73.71769455394305],
        [-2.0785844951534806, -110.13610433001337],
        [-3.6832164917238033, 303.45618386009755],
        [-9.381232908093606, -162.18306563892045],
        [-1.4520817132430612, -55.91307395160246],
        [-1.237274877664011, -140.21169471276764],
        [-5.222171411304391e-07, 369.99120585443313],
        [-1.9142331256805838, -169.14032541885956],
        [-4.448420171682757, -69.98192405406772],
        [-9.503012382742869, -225.808736408528],
    ]
    pair_normals = [
        [-0.8575410616036676, -0.34519166264958917, 0.38140010972844135],
        [0.06948753719716794, 0.7720729840157317, 0.6317236654798645],
        [-0.24612359231138156, 0.35630008402799085, 0.9013730789353471],
        [0.5372170408287797, 0.7964142240868968, 0.2777089028375495],
        [0.384544482161724, 0.6372075861590281, 0.6679012152858806],
    ]
    wall_normals = [
        [-0.7846946676165094, 0.595443866215437, 0.1723394348390077],
        [-0.19493455899923123, -0.9807893619546122, 0.007262587998770039],
        [-0.5678191337875859, -0.7282279798315635, 0.3837517956898122],
        [-0.9262195200717627, 0.3121903049629926, -0.21131638394868335],
        [-0.7236298191918483, 0.3108281502791215, -0.6162351383769292],
        [0.5832500967148818, 0.32127250104976335, 0.7460585129541187],
        [-0.04538567039021891, 0.9022190480973702, 0.42888335264207417],
        [0.9958037848263627, -0.08023645680612009, 0.04401060241226737],
    ]
    a = [[n, [-x for x in n]] for n in pair_normals] + [[n, [0.0] * 3] for n in wall_normals]
    agents = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3]]
    agents += [[3, -1], [0, -1], [1, -1], [0, -1], [3, -1], [3, -1], [2, -1], [3, -1]]
    b = [-32499.09980153831, -31394.056389281217, -64606.59829633035, -19464.101473777388]
    b += [-75257.13441655415] + [0.0] * 8
    rows = AgentRows(
        np.array(derivatives),
        np.array(a),
        np.array(agents),
        np.array(b),
        np.full(13, 2),
        4,
        groups=["agents"] * 5 + ["walls"] * 8,
    )
    control = SharedCorrectiveControl(
        4,
        3,
        method="cbf",
        sharing="distributed",
        gamma=-0.32081154119011407,
        mu=0.29657266592690273,
        zeta_a=0.1594061874268883,
        zeta_b=971.5942145908679,
        trap_handling=False,
        analytic=False,
    )
    u, report = control.filter(np.zeros((4, 3)), rows)
    assert np.isfinite(u).all()
    for j in range(4):
        assert report.feasible[j] or report.fallback[j] is not None


# ---------------------------------------------------------------------------------------------
# Found by the fuzzer in safe_envs/control/projection.py / qp.py. Fixed there: a failed backend
# gets a second opinion (quadprog after DAQP, DAQP after quadprog), and a point within rounding
# of an input bound is clipped onto it before it is checked.

# An arm with a nearly singular mass matrix (M^-1 nearly rank one): the upper velocity limits
# of joints 1 and 3 (h = 0 and h = 6.2e-8, r = 1) get nearly opposite rows a. The conditions
# a u + b <= z_c still admit inputs of moderate size (u = (-2.52, -1.14, -2.68), found by
# quadprog; a ball of radius 0.003 fits within |u| <= 1000, HiGHS).
PARALLEL_W = np.array(
    [
        [-0.11168538393027584, 2.4678454715045812, -0.3316187325559739],
        [-0.22536249490210244, -0.38046375366740287, 2.1652200084737854],
        [0.22833962130902524, 0.8315683766607522, 1.974788322204313],
    ]
)
PARALLEL_A = np.array(
    [
        [-102719.3091770348, 21591.468030404558, 108953.00620638748],
        [-32437.99148374878, 6817.945175813096, 34406.70327779745],
        [361690.7164478924, -76025.91662756063, -383637.32431786193],
    ]
)
PARALLEL_B = np.array([58229.31964328605, 18388.648550196915, -205031.50059440828])
PARALLEL_GAMMA = np.array([-96.66950965866036, -70.27988218939149, -2.399581018859058])


def _parallel_rows():
    from safe_envs.control import ConstraintRows

    chain = np.array([[0.0], [0.0], [6.246532382226511e-08]])
    return ConstraintRows(chain, PARALLEL_A, PARALLEL_B, np.ones(3, dtype=np.int64))


def test_nearly_parallel_rows_are_feasible():
    """The reference point: the conditions hold at a moderate input."""
    u = np.array([-2.5196782557400272, -1.1422581817912711, -2.683607782649289])
    rows = _parallel_rows()
    z_c = np.array([0.0, 0.0, PARALLEL_GAMMA[2]])  # h = 0 (no drift): 0; h > 0: gamma
    z = rows.a @ u + rows.b
    assert (z <= z_c + 1e-9 * (1 + np.abs(rows.a) @ np.abs(u) + np.abs(rows.b))).all()


def test_default_backend_solves_nearly_parallel_feasible_rows():
    """DAQP answers 'infeasible' (exit flag -1 for any of its tolerances) on these nearly
    parallel rows (normalized singular values 1.7, 8.6e-6, 3.0e-6); quadprog, the second
    opinion, solves them. Before the fix the filter reported infeasible and its slack input
    violated two conditions by 0.39 and 4.35."""
    from safe_envs.control import CorrectiveControl

    control = CorrectiveControl(3, gamma=PARALLEL_GAMMA, weights=PARALLEL_W)
    u, report = control.filter(np.zeros(3), _parallel_rows())
    assert report.feasible, report.solver_status
    assert report.path == "qp" and "infeasible" in report.solver_status
    rows = _parallel_rows()
    z_c = np.array([0.0, 0.0, PARALLEL_GAMMA[2]])
    z = rows.a @ u + rows.b
    assert (z <= z_c + 1e-9 * (1 + np.abs(rows.a) @ np.abs(u) + np.abs(rows.b))).all()


# A point mass at a wall (h = 0 exactly, CBF r = 1: the condition a u <= mu / (B s) ~ 3e-12) and
# another wall, with a nominal input of 2e8: quadprog's answer violates the condition by
# rounding (relative ~1e-16 of the 2e8-sized linear term), is rejected, the slack QP misses
# too, and the filter reports infeasible. DAQP and the analytic solution give u = (17.56, 1.21).
HUGE_NOMINAL = np.array([47720828.99648477, 187681360.86992678])


def _wall_rows():
    from safe_envs.control import ConstraintRows

    return ConstraintRows(
        np.array([[0.0], [-1.2954482334285653]]),
        np.array(
            [
                [-0.06890289994465688, 0.9976233710069229],
                [0.9090757466025642, 0.4166308761229665],
            ]
        ),
        np.zeros(2),
        [1, 1],
    )


def _wall_control(solver: str, analytic: bool):
    from safe_envs.control import CorrectiveControl

    return CorrectiveControl(
        2,
        method="cbf",
        gamma=-5.014668026993249,
        mu=3.1681041959480036,
        zeta_a=2.6837719456832922,
        zeta_b=372.3769362896732,
        solver=solver,
        analytic=analytic,
    )


def test_huge_nominal_at_a_wall_is_solved_by_daqp():
    u, report = _wall_control("daqp", analytic=False).filter(HUGE_NOMINAL, _wall_rows())
    assert report.feasible
    np.testing.assert_allclose(u, [17.559124790132046, 1.2127568423748016], rtol=1e-6)


def test_huge_nominal_at_a_wall_is_solved_by_quadprog():
    """quadprog's point violates a condition whose right-hand side is ~3e-12 by rounding of
    the 2e8-sized linear term; DAQP, the second opinion, gives the optimum."""
    u, report = _wall_control("quadprog", analytic=False).filter(HUGE_NOMINAL, _wall_rows())
    assert report.feasible, report.solver_status
    np.testing.assert_allclose(u, [17.559124790132046, 1.2127568423748016], rtol=1e-6)


# A point mass (probabilistic spheres and a half-space) with symmetric input bounds +-957 and a
# nominal input of 2e8: quadprog's optimum lies on the upper bound but 3.4e-9 beyond it
# (rounding of a problem whose linear term is ~1e8), the absolute 1e-9 bound check rejects it
# and the slack QP's point likewise; the least-squares input then violates two conditions and
# the report says infeasible. DAQP returns the optimum (957.07, -946.17) on the same problem.
BOUNDED_G = np.array(
    [
        [0.4656237242959629, 0.47680759798906935],
        [-0.0, -0.0],
        [-0.0, -0.0],
        [-0.02181129892567772, 0.0646158692382753],
        [-0.02181129892567772, 0.0646158692382753],
        [0.11030352251695562, 0.23674594471350235],
        [0.5057487157800199, 0.5178963565951157],
    ]
)
BOUNDED_C = np.zeros((7, 2))
BOUNDED_C[6] = [0.001127341311147331, 0.0011009554535914617]
BOUNDED_RHS = np.array(
    [
        -5.503145027251599,
        19.973579455421092,
        19.973579455421092,
        61.79794110392029,
        61.79794110392029,
        -3.1772039114618376,
        -0.8371424641380434,
    ]
)
BOUNDED_W = np.array(
    [[-0.17579986786365398, 0.5721271542497669], [1.9611807725496428, 0.05128536824657834]]
)
BOUNDED_LIMIT = 957.074535992357
BOUNDED_NOMINAL = np.array([195277984.4702087, 183530557.7508382])


def _bounded_projection(solver: str, second_opinion: str | None = "daqp"):
    from safe_envs.control import Projector

    projector = Projector(
        2,
        weights=BOUNDED_W,
        lower=np.full(2, -BOUNDED_LIMIT),
        upper=np.full(2, BOUNDED_LIMIT),
        solver=solver,
        analytic=False,
    )
    projector.second_opinion = second_opinion
    return projector.project(BOUNDED_NOMINAL, BOUNDED_G, BOUNDED_RHS, BOUNDED_C)


def test_huge_nominal_with_input_bounds_is_solved_by_daqp():
    result = _bounded_projection("daqp")
    assert result.feasible
    np.testing.assert_allclose(result.u, [957.07453599, -946.16729433], rtol=1e-8)


@pytest.mark.parametrize("second_opinion", ["daqp", None])
def test_huge_nominal_with_input_bounds_is_solved_by_quadprog(second_opinion):
    """quadprog's optimum lies 3.4e-9 beyond the bound 957 (rounding); it is clipped onto
    the bound, so quadprog alone (no second opinion) solves it."""
    result = _bounded_projection("quadprog", second_opinion)
    assert result.feasible, result.solver_status
    assert result.solver == "quadprog"
    np.testing.assert_allclose(result.u, [957.07453599, -946.16729433], rtol=1e-8)


# A generic point with a tiny input map (|a| ~ 3e-8), ten velocity rows of mixed methods in
# sampled time, one-sided input bounds and weights: the least-squares fallback meets rows
# that contradict each other with right-hand sides of ~1e8 (-2.4e8 against +8.9e4 on the
# same row, negated). scipy's lsq_linear with TRF (its default) never returned there: its
# line search halved the step to 0 without a decrease and looped forever (scipy issue
# 18908). The long fuzz run of 2026-12-20 hung on it.
HANG_DERIVATIVES = [
    [0.0],
    [0.36153204054159044],
    [-1.3300795890125354],
    [-0.0010086591343295148],
    [-0.9643335963744646],
    [-0.6885314612632609],
    [7.702091354699903e-07],
    [-0.0006864193459941159],
    [-6.6366356854530295e-12],
    [-0.0006392497034802061],
]
HANG_A = [
    [2.948232818914252e-08, -6.356536896978519e-09, 2.1231171973020232e-08],
    [5.8554718539054654e-09, 7.027504970182945e-10, -2.0035215930652615e-08],
    [-3.781908753679896e-09, 1.5885006612069626e-08, 1.9847514598869472e-09],
    [-2.948232818914252e-08, 6.356536896978519e-09, -2.1231171973020232e-08],
    [-5.8554718539054654e-09, -7.027504970182945e-10, 2.0035215930652615e-08],
    [3.781908753679896e-09, -1.5885006612069626e-08, -1.9847514598869472e-09],
    [2.948232818914252e-08, -6.356536896978519e-09, 2.1231171973020232e-08],
    [-2.948232818914252e-08, 6.356536896978519e-09, -2.1231171973020232e-08],
    [-5.8554718539054654e-09, -7.027504970182945e-10, 2.0035215930652615e-08],
    [3.781908753679896e-09, -1.5885006612069626e-08, -1.9847514598869472e-09],
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("slack_qp", ["daqp", "failing"])
def test_least_squares_fallback_ends_on_contradictory_huge_rows(monkeypatch, slack_qp):
    """The slack QP (DAQP since quadprog cycled in one, --hypothesis-seed=4242001) takes
    these rows; with it failing, the least-squares fallback meets them and must end."""
    from safe_envs.control import ConstraintRows, CorrectiveControl, Projector

    if slack_qp == "failing":
        monkeypatch.setattr(Projector, "_slack_qp", lambda *args: (None, "failed (test)"))

    rows = ConstraintRows(
        np.array(HANG_DERIVATIVES), np.array(HANG_A), np.zeros(10), np.ones(10, dtype=np.int64)
    )
    control = CorrectiveControl(
        3,
        method=["cbf"] + ["invariance"] * 5 + ["cbf"] * 3 + ["invariance"],
        gamma=-8.941141960765354,
        mu=34.84503195735438,
        zeta_a=0.29841763661133475,
        zeta_b=0.26473037823065126,
        sampling_time=0.006130466260381837,
        weights=np.array(
            [
                [-0.10342762814694702, 1.8250504955937858, -0.2533023891294341],
                [-1.84298630806929, -1.096168070287963, -0.11895240607921176],
                [-1.1637432069123033, 1.573768241994807, 0.21089370882660072],
            ]
        ),
        input_lower=np.array([-61.8054343703052, 40.94777738063841, -54.092933718300266]),
        solver="quadprog",
        analytic=True,
    )
    u_nominal = np.array([-1.0826817792024666, -0.4896606939271695, 0.8671156745832328])
    u, report = control.filter(u_nominal, rows)
    assert np.isfinite(u).all()
    assert (u >= control.projector.lower).all()
    expected = "slack" if slack_qp == "daqp" else "least_squares"
    assert not report.feasible and report.fallback == expected


@pytest.mark.timeout(60, method="thread")  # DAQP does not return to Python: no signal
def test_slack_fallback_of_many_robust_rows_returns():
    """74 robust CBF rows (box model) on an arm with 4 inputs and a rank-deficient Jacobian,
    infeasible: with the |u| terms enumerated (16 sign vectors) the slack fallback was a dense
    QP of 1,188 variables, and DAQP ran for more than 100 s (the long fuzz run of 2026-12-20 with
    --hypothesis-seed=1). Now the lifted problem is taken and its slack QP is small."""
    from safe_envs.control import Projector

    data = np.load(Path(__file__).parent / "data" / "robust_slack_qp_slow.npz")
    projector = Projector(4, weights=data["weights"], lower=data["lower"], analytic=False)
    result = projector.project(data["u_nominal"], data["G"], data["g"], data["C"])
    assert np.isfinite(result.u).all() and projector.within_bounds(result.u)
    assert not result.feasible and result.fallback == "slack"


# ---------------------------------------------------------------------------------------------
# Found by the long run with --hypothesis-seed=987654 (issue 18, item 8). Each case is the
# shrunk example of a property, rebuilt and passed to the property's own body, so the case
# checks what the fuzz test checks.


def _check_property(test, problem) -> None:
    """Run the body of the hypothesis test ``test`` on ``problem`` (once, no shrinking)."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    once = settings(max_examples=1, database=None, deadline=None, phases=["generate"])
    once(given(st.just(problem))(test.hypothesis.inner_test))()


def _shared_problem(summary, derivatives, a, agents, groups, u_nominal, options, **extra):
    from fuzz_strategies import SharedProblem

    n = len(derivatives)
    rows = AgentRows(
        np.array(derivatives),
        np.array(a),
        np.array(agents),
        np.array(extra.get("b", [0.0] * n)),
        np.full(n, summary["degree"]),
        options["n_agents"],
        groups=groups,
    )
    priorities = extra.get("priorities")
    communities = extra.get("communities")
    return SharedProblem(
        rows,
        np.array(u_nominal),
        options,
        None if priorities is None else np.array(priorities),
        None if communities is None else np.array(communities),
        summary,
    )


def test_joint_fallback_agents_are_held_to_the_stacked_rows():
    """Distributed sampled-time CBF with an input limit: Algorithm 2 leaves agent 0 trapped
    after its 5 rounds, and the joint fallback gives all four agents the inputs of one
    projection (5.1) over them. Those satisfy every stacked row, but not the shares (5.4):
    agent 3 misses its share of the pair row (1, 3) by 0.57. The property held joint agents
    to their shares; it now holds them to the stacked rows (the fallback's documented
    promise, docs/control-notes.md), and every other feasible agent to its shares.

    Since the CBF culling fix (Algorithm 2's agent graph leaves out shared conditions that
    no input within the limit breaks, :mod:`safe_envs.control.shared.control`), the joint inputs of
    this example keep agent 3's share too; that joint inputs can break a share is shown by
    ``test_second_pass_after_the_joint_fallback_is_not_required_to_return_it``."""
    import test_filter_fuzz as fuzz

    prop = fuzz.test_shared_filter_output_satisfies_the_conditions_of_feasible_agents

    problem = _shared_problem(
        {"degree": 1, "sampled": True, "method": "cbf"},
        [
            [-2.5163416793842672, 0.0],
            [-1.268455356566454, 0.0],
            [-1.6114556564107398, 0.0],
            [0.021228827519551352, 0.0],
            [0.007828735665414754, 0.0],
            [0.0, 0.0],
            [0.14664120568914651, 0.0],
            [-2.1326549475112375, 0.0],
        ],
        [
            [[0.9214619503181547, 0.3884686269389881], [-0.9214619503181547, -0.3884686269389881]],
            [[0.9490322628420482, -0.3151789397864356], [-0.9490322628420482, 0.3151789397864356]],
            [[0.7390804225884837, 0.6736171976326232], [-0.7390804225884837, -0.6736171976326232]],
            [
                [0.9844080736005557, 0.17589981418421952],
                [-0.9844080736005557, -0.17589981418421952],
            ],
            [[-0.4105223078162208, -0.9118505550720709], [0.4105223078162208, 0.9118505550720709]],
            [[-0.9898259241587134, -0.1422836598606777], [0.9898259241587134, 0.1422836598606777]],
            [[-0.9997933131601503, 0.020330542546857153], [0.0, 0.0]],
            [[0.03494267802192542, -0.9993893181601732], [0.0, 0.0]],
        ],
        [[0, 1], [2, 3], [0, 2], [0, 3], [1, 3], [1, 2], [0, -1], [3, -1]],
        ["agents"] * 6 + ["walls"] * 2,
        [
            [-0.2400796312408571, 0.8199322025303787],
            [-0.9210233248437808, -0.3586866956974859],
            [0.505767309501882, -0.23369467756864473],
            [2.777022891290243, 1.3413720694598725],
        ],
        {
            "n_agents": 4,
            "input_dim": 2,
            "method": "cbf",
            "sharing": "distributed",
            "gamma": -0.3228072479317071,
            "mu": 16.95849109057904,
            "zeta_a": 0.5337630074914751,
            "zeta_b": 1.5469237122184596,
            "trap_handling": True,
            "solver": "daqp",
            "analytic": False,
            "sampling_time": 0.0021334171154403494,
            "input_limit": 0.8029004854387909,
        },
    )
    _, report = problem.run()
    assert report.feasible.all() and report.joint.all()
    assert report.trapped_before[0] and not report.trapped.any()
    _check_property(prop, problem)


def test_cbf_row_needing_huge_inputs_is_solved_scaled():
    """A generic point 2.5e-11 inside a plane and approaching it at 1244 (continuous-time CBF,
    r = 2): the input gain of (3.72), kappa a, is ~5e-10 and the condition needs
    |a u| ~ 1e23. Both backends reported "infeasible" (DAQP's absolute tolerance 1e-11 at
    right-hand sides of 1e23; quadprog's point missed the one-sided bounds by rounding), the
    least-squares input broke the condition, though every input within 2e22 of
    (3.7e23, 2e22, 2e22) satisfies it (HiGHS; found with FUZZ_MAX_EXAMPLES=12000 at
    --hypothesis-seed=987654). After both backends fail, the QP is now solved once more for
    v = u / s, s a power of two near the distance the condition keeps u from the origin."""
    import test_filter_fuzz as fuzz
    from fuzz_strategies import FilterProblem

    from safe_envs.control import BoundednessCondition, ConstraintRows, LyapunovRate

    rows = ConstraintRows(
        np.array(
            [
                [-2.5424107263916085e-11, 1244.0044705144132],
                [-1.0673814996636577, 57.13838798975591],
            ]
        ),
        np.array(
            [
                [-0.9078297866693905, 1.2218922646709587, -4.515326686136845],
                [-0.14374461726088847, 0.5467532810784225, -0.5715243572751632],
            ]
        ),
        np.array([0.0, -12235.354170909182]),
        np.array([2, 2]),
    )
    options = {
        "input_dim": 3,
        "method": "cbf",
        "gamma": [-0.23596621672706306, -10.277162986056998],
        "mu": 8.741149231878376,
        "zeta_a": 1.7012581665586313,
        "zeta_b": 3.425391510598943,
        "weights": np.array(
            [
                [-1.0685255518015215, -0.5498956383146939, -0.1022292978745931],
                [0.3164550818502229, -1.3233381898321184, 1.346735794023089],
                [-0.22883142347129334, 0.7376628726245954, 2.339783560875767],
            ]
        ),
        "input_lower": np.array([0.7242869285499118, 1.379727680877699, -1.1632056638448327]),
        "solver": "daqp",
        "analytic": False,
        "boundedness": BoundednessCondition(v_max=1.543832077532855, alpha=0.4740481444962123),
    }
    lyapunov = LyapunovRate(
        1.9580950026408062,
        np.array([-0.3139228145364278, 1.4580206835369587, 1.9602583164499647]),
        1.801634869866125,
    )
    problem = FilterProblem(rows, np.zeros(3), options, lyapunov, {"sampled": False})
    u, report = problem.run()
    assert report.feasible and report.path == "qp", report.solver_status
    fuzz.check_conditions(problem, u, report)


def test_centralized_sharing_adds_conditions_until_none_is_violated():
    """Centralized sharing solves a relaxation and adds the conditions its solution violates.
    It stopped after n + 1 rounds and reported the agents infeasible, without a fallback,
    when a chain of conditions became violated one per round (the review's seed-987654 run:
    centralized CBF with an input limit reported infeasible where HiGHS finds a ball of
    radius 0.96). Here one agent: u_x >= 1, then u_y >= u_x - 0.5, then u_z >= u_y - 0.25
    (invariance rows on the bound, z_c = 0), three rounds; the projection is (1, 0.5, 0.25)."""
    a = np.zeros((3, 2, 3))
    a[0, 0], a[1, 0], a[2, 0] = [-1.0, 0.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, -1.0]
    rows = AgentRows(
        np.zeros((3, 1)),
        a,
        np.array([[0, -1]] * 3),
        np.array([1.0, -0.5, -0.25]),
        np.ones(3, dtype=np.int64),
        1,
        groups=["walls"] * 3,
    )
    control = SharedCorrectiveControl(1, 3, sharing="centralized")
    u, report = control.filter(np.zeros((1, 3)), rows)
    assert report.feasible.all() and report.fallback == [None], report.solver_status
    np.testing.assert_allclose(u, [[1.0, 0.5, 0.25]], atol=1e-12)


WALL_AGENTS = [[0, -1], [0, -1], [1, -1], [2, -1], [1, -1], [1, -1]]


def test_second_pass_after_the_joint_fallback_is_not_required_to_return_it():
    """Distributed sampled-time invariance control with an input limit: agent 1 is trapped,
    Algorithm 2 leaves it so, and the joint fallback gives all four agents one projection
    (5.1). Filtered again (its output as the nominal, same communities), the distributed
    pass finds agent 3's input breaking its share (5.4) and moves it from (-31.1, 31.1) to
    (-28.5, 31.1), both passes feasible: property 5 held for outputs of the distributed rule
    only. It is now checked where no agent took the joint fallback (found by a search of
    the seed-987654 kind of failure, the review's item 8 (d))."""
    import test_filter_fuzz as fuzz

    problem = _shared_problem(
        {"degree": 1, "sampled": True, "method": "invariance"},
        [
            [-0.5666389128761923, 0.0],
            [-0.8253417670949933, 0.0],
            [0.0, 0.0],
            [4.982037760115077e-07, 0.0],
            [-2.4071202808784165e-09, 0.0],
            [-1.0673814996636586, 0.0],
            [-4.124631094484246, 0.0],
            [-9.568312233233693, 0.0],
            [-2.448620177875806, 0.0],
            [-3.352388347848832, 0.0],
            [-8.590995982786515, 0.0],
            [-3.7579857469887187e-10, 0.0],
        ],
        [
            [[0.908325244973683, 0.4182645685968376], [-0.908325244973683, -0.4182645685968376]],
            [[-0.8013645021049565, 0.598176340861184], [0.8013645021049565, -0.598176340861184]],
            [[0.7374330451376365, 0.6754202424705914], [-0.7374330451376365, -0.6754202424705914]],
            [
                [-0.9769996613468376, 0.21324085379721433],
                [0.9769996613468376, -0.21324085379721433],
            ],
            [[0.6188958029305959, 0.7854730963660648], [-0.6188958029305959, -0.7854730963660648]],
            [
                [0.9529053422031512, 0.30326788290337525],
                [-0.9529053422031512, -0.30326788290337525],
            ],
            [[-0.884145910262821, 0.46721088318395143], [0.0, 0.0]],
            [[0.12544684194507735, -0.9921003426297195], [0.0, 0.0]],
            [[0.2130883639800423, -0.9770329314492472], [0.0, 0.0]],
            [[-0.2824157221219969, 0.9592921139560728], [0.0, 0.0]],
            [[-0.9809116576105658, -0.19445390189886205], [0.0, 0.0]],
            [[0.7645480314343287, -0.6445667596377372], [0.0, 0.0]],
        ],
        [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3], *WALL_AGENTS],
        ["agents"] * 6 + ["walls"] * 6,
        [
            [-4.454133120083229, 656.4749350763358],
            [-1288.3614637495543, 395.1220601820082],
            [429.86369482223, 696.0427239628685],
            [-1184.1179667571892, -661.702572039035],
        ],
        {
            "n_agents": 4,
            "input_dim": 2,
            "method": "invariance",
            "sharing": "distributed",
            "gamma": -6.065967660121742,
            "mu": 1.0321282770791997,
            "zeta_a": 0.6070689229520895,
            "zeta_b": 363.9966678769466,
            "trap_handling": True,
            "solver": "daqp",
            "analytic": False,
            "sampling_time": 0.002846526210270598,
            "input_limit": 31.099154272476138,
        },
        priorities=[0.9317519014656098, 8.343177061768637, 7.892273244137965, 2.4697574856302267],
    )
    control = problem.control()
    u, report = problem.run(control)
    assert report.feasible.all() and report.joint.all() and report.trapped_before[1]
    again, second = problem.run(control, u_nominal=u, communities=report.communities)
    assert second.feasible.all() and not second.joint.any()
    assert not np.allclose(again[3], u[3])  # the distributed rule corrects agent 3's share
    _check_property(
        fuzz.test_shared_filter_output_satisfies_the_conditions_of_feasible_agents, problem
    )
    _check_property(
        fuzz.test_shared_filter_admissible_nominal_passes_and_output_is_idempotent, problem
    )


def test_pair_row_with_a_tiny_input_gain_is_shared_by_its_agents():
    """Distributed continuous-time CBF, fast agents, zeta_b = 708: the input gain kappa a of
    (3.72) is ~1e-11 on every row, and row 2 (agents 1, 2) has blocks of at most 7.6e-13.
    Both agents counted as not affected (an absolute threshold of 1e-12, Def. 5.3), so no
    agent carried the row; row 3 then moved agent 2 to |u| ~ 1e17, and row 2 was broken by
    7.5e4 while both agents reported feasible. Affected is now relative to the row's largest
    block: a condition scaled by a positive factor is the same condition."""
    import test_filter_fuzz as fuzz

    prop = fuzz.test_shared_filter_output_satisfies_the_conditions_of_feasible_agents

    problem = _shared_problem(
        {"degree": 2, "sampled": False, "method": "cbf"},
        [
            [-3.1467888218782023, -205.34734365175717],
            [-0.9871153331475857, 321.7659716070028],
            [-3.163925067287555, -879.3050666963893],
            [-4.66292348288988e-05, 292.53849393107924],
            [-8.691746541025013, 176.65324859220058],
            [-3.102596402688945, 630.9436969339838],
            [-2.8834738205645087, -157.40046763712633],
        ],
        [
            [
                [0.5081681809685101, -0.5685391648850314, -0.6469376460239322],
                [-0.5081681809685101, 0.5685391648850314, 0.6469376460239322],
            ],
            [
                [0.9052265722985608, 0.41545116086441874, -0.08924788928039304],
                [-0.9052265722985608, -0.41545116086441874, 0.08924788928039304],
            ],
            [
                [-0.47089783254345496, 0.6571909705645079, -0.5885195489653308],
                [0.47089783254345496, -0.6571909705645079, 0.5885195489653308],
            ],
            [
                [0.008615464725582314, 0.09834291786752479, -0.9951152919500651],
                [-0.008615464725582314, -0.09834291786752479, 0.9951152919500651],
            ],
            [[-0.9823877377754339, -0.15941054944415284, 0.09748132843975023], [0.0, 0.0, 0.0]],
            [[0.6938226010178266, 0.12585612568979088, 0.7090630676767851], [0.0, 0.0, 0.0]],
            [[-0.7172328903642329, -0.18279960131765743, 0.6724293916374225], [0.0, 0.0, 0.0]],
        ],
        [[0, 1], [0, 3], [1, 2], [0, 2], [3, -1], [1, -1], [1, -1]],
        ["agents"] * 4 + ["walls"] * 3,
        [[0.0, 0.0, 0.0]] * 4,
        {
            "n_agents": 4,
            "input_dim": 3,
            "method": "cbf",
            "sharing": "distributed",
            "gamma": -1.2174333084964284,
            "mu": 0.3252291456890569,
            "zeta_a": 0.27714262089887004,
            "zeta_b": 707.9941110064191,
            "trap_handling": False,
            "solver": "daqp",
            "analytic": False,
        },
        b=[-277352.4747603493, -80093.37855414844, -37027.96651935383, -28780.206588662622]
        + [0.0] * 3,
    )
    _, report = problem.run()
    assert report.feasible.all()
    assert report.conditions[2] == 2  # agent 2 carries rows 2 and 3
    _check_property(prop, problem)


# The projection the long run at --hypothesis-seed=20261224 stopped in (issue 18): a
# condition u_1 <= -1.26e17 beside six of moderate size (rows of unit norm, two repeated).
# DAQP says "infeasible" (its absolute tolerance), and quadprog, the second opinion, never
# returned (the filter call ran for over 7 minutes, stopped by hand). DAQP on the problem
# scaled by 2^57 solves it; that attempt now comes before the second opinion.
FAR_NOMINAL = [-2.0581161154522545, -0.5735725016669088, 1.0722833767961488]
FAR_G = [
    [1.0, -0.0, -0.0],
    [0.5694104320594842, -0.5422914921163348, -0.617812024356981],
    [-0.6042108607959441, -0.7908138338488451, 0.09768682556780935],
    [0.5694104320594842, -0.5422914921163348, -0.617812024356981],
    [-0.6042108607959441, -0.7908138338488451, 0.09768682556780935],
    [0.0, 0.0, 1.0],
    [0.855928587530317, -0.5170809569443551, -0.0036792681156144736],
]
FAR_G_RHS = [-1.2649357941257603e17, -0.03779377486146873, -0.2215582181673799]
FAR_G_RHS += [-2.636764752803978, -0.013098118661059062, -0.08538818920744927]
FAR_G_RHS += [-1.468962219672688]


@pytest.mark.timeout(60, method="thread")  # quadprog does not return to Python: no signal
def test_condition_far_from_the_origin_is_solved_before_the_second_opinion():
    from safe_envs.control import Projector

    G, g = np.array(FAR_G), np.array(FAR_G_RHS)
    result = Projector(3, analytic=False).project(np.array(FAR_NOMINAL), G, g)
    assert result.feasible and result.path == "qp" and result.solver == "daqp"
    assert "scaled" in result.solver_status
    assert (G @ result.u - g <= 1e-9 * (1 + np.abs(g) + np.abs(G) @ np.abs(result.u))).all()


def test_planar_projection_keeps_the_input_limit_exactly():
    """Distributed sampled-time CBF, two agents in the plane, input limit 19.6 (long profile,
    ``--hypothesis-seed=5550123``): agent 0's projection by the planar closed form
    (:func:`~safe_envs.control.shared.planar.project_polygons`) was the vertex of a wall row and
    the bound line u_2 = 19.6, computed 1.9e-9 beyond the bound, and accepted within the
    conditions' relative tolerance; the input bounds hold to 1e-9 absolute. Candidates are
    now clipped onto the bounds before they are checked."""
    import test_filter_fuzz as fuzz

    prop = fuzz.test_shared_filter_output_satisfies_the_conditions_of_feasible_agents
    problem = _shared_problem(
        {"degree": 1, "sampled": True, "method": "cbf"},
        [[-1.2648859737396378e-07, 0.0], [-2.421343954015181, 0.0], [0.0, 0.0]],
        [
            [[0.7914322107253411, 0.6112569474667748], [-0.7914322107253411, -0.6112569474667748]],
            [[-0.18643885448904424, -0.9824665661165335], [0.0, 0.0]],
            [[0.9958759337584082, 0.09072554524949758], [0.0, 0.0]],
        ],
        [[0, 1], [1, -1], [0, -1]],
        ["agents", "walls", "walls"],
        [[-657.0205097313982, 581.3578449483598], [-1320.164800016678, 49.773522719123015]],
        {
            "n_agents": 2,
            "input_dim": 2,
            "method": "cbf",
            "sharing": "distributed",
            "gamma": -0.2354696908359765,
            "mu": 0.14909520225058676,
            "zeta_a": 3.057853241922963,
            "zeta_b": 0.8665487124200919,
            "trap_handling": False,
            "solver": "daqp",
            "analytic": False,
            "sampling_time": 0.012966632644772689,
            "input_limit": 19.611164218526227,
        },
        communities=[0, 2],
    )
    u, _ = problem.run()
    assert (np.abs(u) <= problem.options["input_limit"]).all()
    _check_property(prop, problem)


def test_a_held_input_limit_depends_on_the_row_not_on_the_input_it_failed_with():
    """Distributed sampled-time CBF, four agents, nominal inputs ~1e8 (the long profile at
    ``--hypothesis-seed=777001``). The first pass gives the pair row of agents 1 and 2 a
    held-input limit z* (3.74) and leaves its pseudo input 0.03 above it (a sum of terms of
    4e7: within the tolerance of a condition at that scale). Filtered again, the row fails
    at that output; with probes from z_0 up to the failing z its limit came out 4.7e-7
    lower and agent 2 moved by 8.7e-8 (|u| = 0.8). The probes now span the power of two
    above z - z_0: the same limit, and the second pass returns the output bit for bit."""
    import test_filter_fuzz as fuzz

    problem = _shared_problem(
        {"degree": 1, "sampled": True, "method": "cbf"},
        [
            [-2.0002011260780326, 0.0],
            [-2.2252440446010135, 0.0],
            [-2.482775686653423, 0.0],
            [-4.04987714752809, 0.0],
        ],
        [
            [[-0.6457920175305617, 0.763513372570387], [0.6457920175305617, -0.763513372570387]],
            [[-0.934520476124394, -0.3559093700708592], [0.934520476124394, 0.3559093700708592]],
            [[-0.3007311320531481, -0.9537089630563572], [0.3007311320531481, 0.9537089630563572]],
            [[0.7765600788172822, 0.6300432080320338], [-0.7765600788172822, -0.6300432080320338]],
        ],
        [[0, 1], [0, 2], [1, 2], [0, 3]],
        ["agents"] * 4,
        [
            [-47248797.54815416, 117270568.16359732],
            [-152178088.40903175, -3135688.807790162],
            [35734717.954887785, 91213738.79229827],
            [31833575.48242391, 154233926.06013334],
        ],
        {
            "n_agents": 4,
            "input_dim": 2,
            "method": "cbf",
            "sharing": "distributed",
            "gamma": {"agents": -4.255380778598418, "walls": -0.8512493249113592},
            "mu": 0.1401278711841443,
            "zeta_a": 2.3028523360178914,
            "zeta_b": 931.3661161113789,
            "trap_handling": False,
            "solver": "daqp",
            "analytic": False,
            "sampling_time": 0.002803277558413405,
        },
        priorities=[3.3668799659510444, 1.8855788918564902, 8.286392839488961, 2.1026906848355997],
    )
    control = problem.control()
    u, report = problem.run(control)
    assert report.feasible.all() and np.isfinite(report.limits[2])
    again, second = problem.run(control, u_nominal=u, communities=report.communities)
    assert second.feasible.all()
    assert second.limits[2] == report.limits[2]
    np.testing.assert_array_equal(again, u)
    _check_property(
        fuzz.test_shared_filter_admissible_nominal_passes_and_output_is_idempotent, problem
    )


def test_daqp_is_asked_again_without_repeated_rows():
    """A robust CBF projection (the sign enumeration of a boundedness row without |u| term
    repeats it 16 times: 112 rows, 52 distinct) with a 1e8 nominal input: DAQP returned an
    undocumented exit flag 4, quadprog missed the input bounds, and the slack fallback
    reported a feasible problem infeasible (--hypothesis-seed=31415926). With the repeated
    rows merged DAQP solves it."""
    from safe_envs.control.qp import solve_dense_qp

    data = np.load(Path(__file__).parent / "data" / "daqp_repeated_rows.npz")
    H, G, g, lower = data["hessian"], data["G"], data["g"], data["lower"]
    norms = np.linalg.norm(G, axis=1)
    Gs, gs = G / norms[:, None], g / norms
    upper = np.full(lower.shape, np.inf)
    x, status = solve_dense_qp(H, -H @ data["u_nominal"], Gs, gs, lower, upper, "daqp")
    assert x is not None and status.endswith("optimal"), status
    assert (Gs @ x - gs <= 1e-9 * (1 + np.abs(gs))).all() and (x >= lower).all()


@pytest.mark.xfail(
    strict=True,
    reason="open: a feasible sliver (an LP finds a ball of radius 1.9e-4) next to three input "
    "bounds with a 1e8 nominal input and row gains ~1e5; DAQP's point misses a condition, "
    "quadprog's a bound, and the slack fallback reports infeasible (docs/reliability.md)",
)
def test_a_thin_feasible_set_beside_the_bounds_is_found_with_a_huge_nominal():
    """Sampled-time CBF on an order-1 plant with a huge input map (--hypothesis-seed=27182818,
    the same on the code before the compiled kernel)."""
    from safe_envs.control import ConstraintRows, CorrectiveControl

    rows = ConstraintRows(
        np.array(
            [
                [-2.299291118737802],
                [0.0],
                [-1.7354473379358333],
                [-0.10740773488543809],
                [-1.3693082163299088],
                [-9.480001973328477],
            ]
        ),
        np.array(
            [
                [-4194.772009239009, 244.12764996202304, -183.57236882332427, 6328.453326115547],
                [20178.24261606542, -8856.06356767006, -8854.78982274676, -23614.90089909995],
                [7845.113397177927, -2088.877481604027, -2379.684279724093, -12303.4749888315],
                [-134763.79688240233, 49652.92165368897, 55470.0505941245, 190706.79784776692],
                [59913.9620420206, -5300.252134499727, -6408.189963820991, -108531.80098589289],
                [-23776.331838338712, -27542.615235433, 11453.34586268365, 205851.5644723779],
            ]
        ),
        np.zeros(6),
        np.ones(6, dtype=np.int64),
    )
    control = CorrectiveControl(
        4,
        method="cbf",
        gamma=-15.411227525121383,
        mu=0.7824951914509621,
        zeta_a=2.603603110358558,
        zeta_b=0.8530673459937476,
        sampling_time=0.02939107310789753,
        input_lower=np.array(
            [0.1601212147180775, 0.5668812642725279, -0.4761874608466266, 0.13019880804718945]
        ),
        analytic=False,
    )
    _, report = control.filter(
        np.array(
            [-6098220.761142249, -116571465.81123489, -139083814.23008332, -91650451.18624458]
        ),
        rows,
    )
    assert report.feasible, report.solver_status
