"""Fault injection (issue 7): parts made to fail on purpose; the filter stays safe and says so.

Every case has a defined outcome -- a fallback input, a flag in ``info``, an episode end --
and none passes the nominal input through silently (applied == nominal while the nominal
violates a condition) or hands NaN on:

* a QP backend that raises, returns nothing (DAQP exit flags: infeasible, cycling, iteration
  or time limit; qpsolvers' None), NaN / inf / a wrong shape, or "success" with a wrong
  point (rejected by checking the conditions, and the slack QP's KKT conditions): the
  fallback input (slack QP, else least squares; finite, within the bounds), ``fallback`` and
  ``solver_status`` say what happened; if the fallback's solvers fail too, least squares
  falls back to numpy's lstsq, then to a Cimmino step;
* input bounds too tight to hold the constraints: the bounded slack input, ``feasible=False``,
  the episode goes on and the violation counts in ``info["cost"]``;
* a physics step that gives NaN: the episode ends with ``physics_diverged`` and the last
  finite observation (single- and multi-agent envs, bare and filtered);
* a hand tracker that freezes or drops out: the stale reading is widened by max hand speed x
  age (``tracker_stale``, ``tracker_age``, ``tracker_radius``), truncation after
  ``tracker_timeout``; one that jumps: ``tracker_jump``, taken as the truth, the violation in
  ``info["cost"]`` and the filter's recovery drives h back down.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import scipy.optimize

import safe_envs  # noqa: F401  (registers the env ids)
import safe_envs.control.projection as projection
from safe_envs.control import ConstraintRows, CorrectiveControl, Projector
from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.control.shared.agent_rows import AgentRows
from safe_envs.envs.human import TrackerFault
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.wrappers import SharedSafetyFilter

REAL_SOLVE = projection.solve_dense_qp
FALLBACKS = ("slack", "least_squares")


# ---------------------------------------------------------------------- injected backends
def _raises(*args, **kwargs):
    raise RuntimeError("injected backend crash")


def _nan(H, f, A, b, lower=None, upper=None, solver="daqp"):
    return np.full(H.shape[0], np.nan), "optimal"


def _inf(H, f, A, b, lower=None, upper=None, solver="daqp"):
    return np.full(H.shape[0], np.inf), "optimal"


def _nothing(H, f, A, b, lower=None, upper=None, solver="daqp"):
    return None, "iteration limit"


def _wrong_shape(H, f, A, b, lower=None, upper=None, solver="daqp"):
    return np.zeros(H.shape[0] + 1), "optimal"


def _unconstrained(H, f, A, b, lower=None, upper=None, solver="daqp"):
    """'Success' with the minimizer of the cost alone: the nominal input (and zero slacks)."""
    return np.linalg.solve(H, -f), "optimal"


def _far_away(H, f, A, b, lower=None, upper=None, solver="daqp"):
    return np.full(H.shape[0], 1e6), "optimal"


#: fault -> (fake backend, text the solver status must contain)
BACKEND_FAULTS = {
    "raises": (_raises, "backend error: RuntimeError: injected backend crash"),
    "nan": (_nan, "rejected: the returned point is not finite"),
    "inf": (_inf, "rejected: the returned point is not finite"),
    "no_solution": (_nothing, "iteration limit"),
    "wrong_shape": (_wrong_shape, "backend error: ValueError: the backend returned a point"),
    "wrong_point": (_unconstrained, "rejected: the returned point violates the conditions"),
    "far_point": (_far_away, "rejected"),
}


@pytest.fixture
def backend(monkeypatch):
    """``backend(fault)`` makes every QP solve of the projection go through the fake backend
    (``projection`` calls its own name ``solve_dense_qp``); ``backend(None)`` restores it."""

    def install(fault: str | None):
        fake = REAL_SOLVE if fault is None else BACKEND_FAULTS[fault][0]
        monkeypatch.setattr(projection, "solve_dense_qp", fake)

    yield install


def _assert_bounded_finite(u, lower=None, upper=None):
    assert np.isfinite(u).all()
    if lower is not None:
        assert (u >= np.asarray(lower) - 1e-9).all() and (u <= np.asarray(upper) + 1e-9).all()


# ---------------------------------------------------------------------- the projection
@pytest.mark.parametrize("fault", sorted(BACKEND_FAULTS))
@pytest.mark.parametrize("bounds", [None, (-5.0, 5.0)])
def test_every_backend_fault_gets_a_verified_fallback(backend, fault, bounds):
    G = np.array([[1.0, 0.0], [1.0, 1.0]])
    g = np.array([1.0, 1.5])
    u_nominal = np.array([2.0, 2.0])  # violates both conditions
    kwargs = {} if bounds is None else {"lower": [bounds[0]] * 2, "upper": [bounds[1]] * 2}
    exact = Projector(2, analytic=False, **kwargs).project(u_nominal, G, g)
    assert exact.path == "qp" and exact.feasible
    backend(fault)
    proj = Projector(2, analytic=False, **kwargs)
    result = proj.project(u_nominal, G, g)
    _assert_bounded_finite(result.u, *(None, None) if bounds is None else ([-5.0] * 2, [5.0] * 2))
    assert result.path in FALLBACKS and result.fallback == result.path
    assert BACKEND_FAULTS[fault][1] in result.solver_status
    assert not np.allclose(result.u, u_nominal)
    # The report is honest: feasible exactly when the input satisfies every condition.
    assert result.feasible == (proj.violations(G, g, result.u).size == 0)
    # Here no backend is needed for a feasible answer: least squares finds one.
    assert result.feasible
    assert (G @ result.u <= g + 1e-9).all()


@pytest.mark.parametrize(
    ("exitflag", "name"),
    [(-1, "infeasible"), (-2, "cycling"), (-4, "iteration limit"), (-7, "time limit")],
)
@pytest.mark.parametrize("second_opinion", ["quadprog", None])
def test_daqp_exit_flags_are_failed_solves(monkeypatch, exitflag, name, second_opinion):
    import daqp

    def flagged(H, f, A, bupper, blower, sense, **settings):
        return np.zeros(H.shape[0]), 0.0, exitflag, {}

    monkeypatch.setattr(daqp, "solve", flagged)
    u_nominal = np.array([2.0, 2.0])
    projector = Projector(2, analytic=False)
    assert projector.second_opinion == "quadprog"  # installed with the dev extra
    projector.second_opinion = second_opinion
    result = projector.project(u_nominal, np.array([[1.0, 0.0], [1.0, 1.0]]), np.array([1.0, 1.5]))
    assert result.solver_status.startswith(name)
    if second_opinion is None:
        assert result.fallback in FALLBACKS
    else:  # quadprog is asked next and solves it; the report keeps DAQP's answer
        assert result.path == "qp" and result.solver == "quadprog"
        np.testing.assert_allclose(result.u, [0.75, 0.75], atol=1e-9)
    assert result.feasible and not np.allclose(result.u, u_nominal)


def test_a_slack_qp_that_returns_the_nominal_is_caught_by_its_kkt_conditions(backend):
    # Infeasible: u_1 <= -2 against the bound u_1 >= -1. The lying backend answers the
    # slack QP with the nominal input and zero slacks, which the KKT check rejects.
    backend("wrong_point")
    proj = Projector(2, lower=[-1.0, -1.0], upper=[1.0, 1.0], analytic=False)
    u_nominal = np.array([0.5, 0.5])
    result = proj.project(u_nominal, np.array([[1.0, 0.0]]), np.array([-2.0]))
    assert "not the minimizer (KKT)" in result.solver_status
    assert result.fallback == "least_squares" and not result.feasible
    np.testing.assert_allclose(result.u, [-1.0, 0.5], atol=1e-9)  # brakes as hard as allowed


@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_the_slack_qp_is_solved_by_daqp_whatever_the_backend(monkeypatch, solver):
    # quadprog has no iteration limit and cycled in a slack QP for over 20 min (long fuzz):
    # the fallback's QP goes to DAQP, whose limit bounds its time, whichever backend projects.
    asked = []

    def recording(H, f, A, b, lower, upper, backend):
        asked.append((A.shape, backend))
        return REAL_SOLVE(H, f, A, b, lower, upper, backend)

    monkeypatch.setattr(projection, "solve_dense_qp", recording)
    proj = Projector(1, lower=[-10.0], upper=[10.0], solver=solver)
    G = np.array([[1.0], [-1.0]])
    g = np.array([-20.0, 0.0])  # u <= -20 (beyond the bound) and u >= 0: infeasible
    result = proj.project(np.array([5.0]), G, g)
    assert result.fallback == "slack" and result.solver == "daqp" and not result.feasible
    slack = [backend for shape, backend in asked if shape[1] == 1 + G.shape[0]]
    assert slack == ["daqp"]
    assert any(backend == solver for shape, backend in asked if shape[1] == 1)


def test_the_slack_fallback_weighs_violations_in_input_space(backend):
    # A condition with a tiny input gain (a CBF row near its bound) must not be the cheap one
    # to give up: the slack measures distance to the half-space, not the row's raw units.
    backend(None)
    proj = Projector(1, lower=[-10.0], upper=[10.0])
    G = np.array([[1e-6], [-1.0]])
    g = np.array([-1e-6 * 20.0, 0.0])  # u <= -20 (beyond the bound) and u >= 0
    result = proj.project(np.array([5.0]), G, g)
    assert result.fallback == "slack" and not result.feasible
    np.testing.assert_allclose(result.u, [-10.0], atol=1e-6)  # half way in distance terms


def test_when_the_fallback_solvers_fail_too_the_last_resort_is_finite(backend, monkeypatch):
    backend("raises")

    def broken(*args, **kwargs):
        raise RuntimeError("lsq_linear crashed")

    monkeypatch.setattr(scipy.optimize, "lsq_linear", broken)
    G, g = np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([1.0, -1.0])
    u_nominal = np.array([3.0, 3.0])
    result = Projector(2, analytic=False).project(u_nominal, G, g)
    assert "lsq_linear: backend error: RuntimeError: lsq_linear crashed" in result.solver_status
    assert "minimum-norm least-squares correction" in result.solver_status
    np.testing.assert_allclose(result.u, [1.0, -1.0], atol=1e-12)
    assert result.feasible

    def no_lstsq(*args, **kwargs):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(np.linalg, "lstsq", no_lstsq)
    bounded = Projector(2, lower=[-2.0, -2.0], upper=[2.0, 2.0], analytic=False)
    result = bounded.project(u_nominal, G, g)
    assert "Cimmino" in result.solver_status and result.fallback == "least_squares"
    _assert_bounded_finite(result.u, [-2.0, -2.0], [2.0, 2.0])
    assert (G @ result.u - g < G @ np.clip(u_nominal, -2, 2) - g).all()  # moved toward both


@pytest.mark.parametrize("fault", ["raises", "wrong_point", "nan"])
def test_robust_conditions_under_backend_faults(backend, fault):
    # G u + C |u| <= g (4.17): the sign relaxations, enumeration and lifting all fall back.
    G = np.array([[1.0, 0.5], [0.2, 1.0]])
    C = np.array([[0.3, 0.1], [0.1, 0.3]])
    g = np.array([0.5, 0.4])
    u_nominal = np.array([1.0, -1.5])
    backend(fault)
    result = Projector(2, analytic=False).project(u_nominal, G, g, abs_gain=C)
    assert np.isfinite(result.u).all() and not np.allclose(result.u, u_nominal)
    assert result.fallback in FALLBACKS
    excess = G @ result.u + C @ np.abs(result.u) - g
    if result.feasible:  # the report is honest either way
        assert (excess <= 1e-8).all()
    else:
        assert excess.max() > 0


# ---------------------------------------------------------------------- corrective control
def _rows():
    """Two relative-degree-2 rows in 2-D, both about to become active."""
    return ConstraintRows(
        [[-0.001, 1.0], [-0.001, 1.0]], [[1.0, 0.0], [0.5, 0.5]], [0.0, 0.0], [2, 2]
    )


@pytest.mark.parametrize("fault", ["raises", "wrong_point", "nan", "no_solution"])
@pytest.mark.parametrize("method", ["invariance", "cbf"])
@pytest.mark.parametrize("sampling_time", [None, 0.02])
def test_corrective_control_reports_backend_faults(backend, fault, method, sampling_time):
    settings = dict(method=method, gamma=-5.0, sampling_time=sampling_time, analytic=False)
    u_nominal = np.array([50.0, 50.0])
    _, reference = CorrectiveControl(2, **settings).filter(u_nominal, _rows())
    assert reference.path == "qp" and reference.feasible
    backend(fault)
    u, report = CorrectiveControl(2, **settings).filter(u_nominal, _rows())
    assert np.isfinite(u).all() and not np.allclose(u, u_nominal)
    assert report.fallback in FALLBACKS and report.path == report.fallback
    assert BACKEND_FAULTS[fault][1] in report.solver_status
    assert report.feasible == (report.violated.size == 0)
    summary = report.as_dict()
    assert summary["fallback"] == report.fallback and summary["intervened"]


def _agent_rows():
    """Two agents with 3 inputs: a pair row and an environmental row each, all active."""
    a = np.zeros((3, 2, 3))
    a[0, 0], a[0, 1] = [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]
    a[1, 0] = [1.0, 1.0, 0.0]
    a[2, 0] = [0.0, 1.0, 1.0]
    agents = np.array([[0, 1], [0, -1], [1, -1]])
    D = np.tile([-0.001, 1.0], (3, 1))
    return AgentRows(D, a, agents, np.zeros(3), 2, 2, ["agents", "walls", "walls"])


@pytest.mark.parametrize("fault", ["raises", "wrong_point"])
@pytest.mark.parametrize("sharing", ["distributed", "centralized", "independent"])
@pytest.mark.parametrize(("method", "sampling_time"), [("invariance", 0.02), ("cbf", None)])
def test_shared_control_reports_backend_faults(backend, fault, sharing, method, sampling_time):
    settings = dict(
        method=method,
        sharing=sharing,
        gamma=-5.0,
        sampling_time=sampling_time,
        analytic=False,
        input_limit=100.0,
    )
    u_nominal = np.array([[-50.0, 50.0, 50.0], [50.0, 50.0, 50.0]])
    _, reference = SharedCorrectiveControl(2, 3, **settings).filter(u_nominal, _agent_rows())
    backend(fault)
    u, report = SharedCorrectiveControl(2, 3, **settings).filter(u_nominal, _agent_rows())
    assert np.isfinite(u).all() and (np.abs(u) <= 100.0 + 1e-9).all()
    for j in range(2):
        info = report.agent(j)
        assert BACKEND_FAULTS[fault][1] in info["solver_status"]
        assert info["fallback"] in FALLBACKS  # named even when its input is feasible
        if reference.correction[j] > 0:
            assert not np.allclose(u[j], u_nominal[j])


# ---------------------------------------------------------------------- closed loops
def _seek(obs):
    """SafeReach policy that drives the virtual mass at the (observed) hand."""
    to_hand = obs[12:15]
    return np.clip(to_hand / max(float(np.linalg.norm(to_hand)), 1e-9), -1.0, 1.0)


def _filtered_run(env, steps, policy, seed):
    """Steps of ``env`` with ``policy(obs, rng)``; checks every step for NaN and silent
    pass-through, returns the summed cost and the infos' safety entries."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    cost, safety = 0, []
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs, rng))
        s = info["safety"]
        assert np.isfinite(s["applied_input"]).all() and np.isfinite(obs).all()
        if s["path"] != "nominal":  # the nominal violated a condition (checked pre-backend)
            assert not np.array_equal(s["applied_input"], s["nominal_input"])
        cost += info["cost"]
        safety.append(s)
        if terminated or truncated:
            obs, _ = env.reset()
    return cost, safety


@pytest.mark.parametrize(
    ("env_id", "method", "steps"),
    [
        ("safe_envs/SafeReach-v0", "invariance", 300),
        ("safe_envs/SafeReach-v0", "cbf", 300),
        ("safe_envs/SafeReachTorque-v0", "invariance", 300),
    ],
)
@pytest.mark.parametrize("fault", ["raises", "wrong_point"])
def test_safety_filter_stays_safe_with_a_broken_backend(
    make, backend, env_id, method, steps, fault
):
    if "Torque" in env_id:

        def policy(obs, rng):
            return rng.uniform(-1.0, 1.0, 7)
    else:

        def policy(obs, rng):
            return _seek(obs)

    healthy = make(env_id, filtered=True, filter_kwargs={"method": method, "record_time": False})
    _, reference = _filtered_run(healthy, steps, policy, seed=2)
    assert sum(s["path"] == "qp" for s in reference) >= 5  # the backend is needed here
    backend(fault)
    env = make(env_id, filtered=True, filter_kwargs={"method": method, "record_time": False})
    cost, safety = _filtered_run(env, steps, policy, seed=2)
    solved = [s for s in safety if s["solver_status"] != "not called"]
    assert len(solved) >= 5
    for s in solved:
        assert s["fallback"] in FALLBACKS and BACKEND_FAULTS[fault][1] in s["solver_status"]
        assert s["feasible"] in (True, False)
    assert cost == 0  # measured: the fallback still keeps every constraint in these runs


def test_shared_safety_filter_stays_safe_with_a_broken_backend(backend):
    backend("raises")
    env = SharedSafetyFilter(
        dual_arm_v0.parallel_env(task="trajectory", time_scale=5.0, human=True, push_force=20.0),
        record_time=False,
    )
    try:
        env.reset(seed=0)
        base = env.unwrapped
        cost, failed = 0, 0
        for _ in range(700):  # past the references' closest approach (the pair row acts)
            _, _, _, _, infos = env.step(base.input_to_action(base.nominal_inputs()))
            for info in infos.values():
                s = info["safety"]
                assert np.isfinite(s["applied_input"]).all()
                cost += info["cost"]
                if s["solver_status"] != "not called":
                    failed += 1
                    assert "backend error: RuntimeError" in s["solver_status"]
                    assert s["fallback"] in FALLBACKS
                    assert not np.array_equal(s["applied_input"], s["nominal_input"])
        assert failed >= 10 and cost == 0
    finally:
        env.close()


# ---------------------------------------------------------------------- input bounds
@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_infeasible_input_bounds_give_a_bounded_reported_fallback(make, method):
    """Heading into the box wall at 1 m/s with at most 2 N of braking (0.2 m/s^2): no input
    keeps the box. The filter brakes as hard as the bounds allow, says feasible=False, the
    episode goes on, and the env counts the violation it then has in info["cost"]."""
    results = {}
    for bound in (2.0, 300.0):
        env = make(
            "safe_envs/SafeReach-v0",
            filtered=True,
            filter_kwargs={
                "method": method,
                "input_lower": [-bound] * 3,
                "input_upper": [bound] * 3,
                "record_time": False,
            },
            hand=False,
            push_force=0.0,
        )
        env.reset(seed=0)
        base = env.unwrapped
        base.desired_velocity = np.array([1.0, 0.0, 0.0])
        cost, infeasible, worst = 0, 0, -math.inf
        for _ in range(40):
            _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0]))
            s = info["safety"]
            _assert_bounded_finite(s["applied_input"], [-bound] * 3, [bound] * 3)
            if bound < 30.0 or s["path"] != "nominal":  # the 30 N nominal is out of bounds
                assert not np.array_equal(s["applied_input"], s["nominal_input"])
            assert not (terminated or truncated)
            h = base.constraint_values()
            assert info["cost"] == int((h > base.tolerances()).sum())  # honest count
            if not s["feasible"]:
                infeasible += 1
                assert s["fallback"] in FALLBACKS
                np.testing.assert_allclose(s["applied_input"][0], -bound, atol=1e-6)
            cost += info["cost"]
            worst = max(worst, float(h.max()))
        results[bound] = (cost, infeasible, worst)
    tight, loose = results[2.0], results[300.0]
    assert tight[0] > 0 and tight[1] > 0 and tight[2] > 0.1  # violated, and said so
    assert loose == (0, 0, loose[2]) and loose[2] <= 1e-9  # feasible bounds: no violation


# ---------------------------------------------------------------------- physics NaN
#: env id -> the state attribute a NaN is injected into after the step
STATE = {
    "safe_envs/SafeReach-v0": "desired_velocity",
    "safe_envs/SafeReachTorque-v0": "dq",
    "safe_envs/SafeCartPole-v0": "dq",
    "safe_envs/SafePointMass-v0": "velocity",
}


@pytest.mark.parametrize("env_id", sorted(STATE))
@pytest.mark.parametrize("method", ["invariance", "cbf"])
def test_nan_physics_ends_the_episode_through_the_filter(make, monkeypatch, env_id, method):
    env = make(env_id, filtered=True, filter_kwargs={"method": method, "record_time": False})
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    simulate = base._simulate

    def diverging(u):
        simulate(u)
        state = getattr(base, STATE[env_id])
        setattr(base, STATE[env_id], np.full_like(state, np.nan))

    zero = np.zeros(base.action_space.shape)
    obs, _, _, _, info = env.step(zero)
    assert not info["physics_diverged"]
    monkeypatch.setattr(base, "_simulate", diverging)
    last = obs
    obs, reward, terminated, truncated, info = env.step(zero)
    assert info["physics_diverged"] and terminated and not truncated and reward == 0.0
    assert base.diverged  # the public flag the filter reads (safe_envs.wrappers.contract)
    np.testing.assert_array_equal(obs, last)  # the last finite observation
    assert (
        np.isfinite(info["constraint_margin"])
        and np.isfinite(info["safety"]["applied_input"]).all()
    )
    with pytest.raises(RuntimeError, match="reset"):  # the env's word, not a NaN-row error
        env.step(zero)
    monkeypatch.undo()
    env.reset(seed=1)
    assert not base.diverged
    _, _, _, _, info = env.step(zero)
    assert not info["physics_diverged"] and info["safety"]["feasible"]


def _parallel_checks(env, diverging_step):
    """Step a ParallelEnv (maybe filtered) into divergence and check the outcome."""
    observations, infos = env.reset(seed=0)
    assert not any(info["physics_diverged"] for info in infos.values())
    base = env.unwrapped
    actions = {a: np.zeros(base.action_space(a).shape) for a in base.possible_agents}
    observations, _, _, _, infos = env.step(actions)
    last = {a: o.copy() for a, o in observations.items()}
    observations, rewards, terminations, truncations, infos = diverging_step(actions)
    assert all(terminations.values()) and not any(truncations.values())
    assert all(info["physics_diverged"] for info in infos.values())
    assert set(rewards.values()) == {0.0} and base.agents == [] and base.diverged
    for agent, observation in observations.items():
        assert np.isfinite(observation).all()
        np.testing.assert_array_equal(observation, last[agent])
    for info in infos.values():
        assert np.isfinite(info["constraint_margin"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(actions)
    _, infos = env.reset(seed=1)
    assert not base.diverged
    _, _, _, _, infos = env.step(actions)
    assert not any(info["physics_diverged"] for info in infos.values())


@pytest.mark.parametrize("module", [swarm_v0, dual_arm_v0])
@pytest.mark.parametrize("filtered", [False, True])
def test_nan_physics_ends_a_multiagent_episode(monkeypatch, module, filtered):
    kwargs = {"scenario": "random", "n": 4} if module is swarm_v0 else {}
    base_env = module.parallel_env(**kwargs)
    env = SharedSafetyFilter(base_env, record_time=False) if filtered else base_env
    try:
        base = env.unwrapped
        simulate = base._simulate
        attribute = "velocity" if module is swarm_v0 else "desired_velocity"

        def diverging_step(actions):
            def diverging(u):
                simulate(u)
                setattr(base, attribute, np.full_like(getattr(base, attribute), np.nan))

            monkeypatch.setattr(base, "_simulate", diverging)
            try:
                return env.step(actions)
            finally:
                monkeypatch.undo()

        _parallel_checks(env, diverging_step)
    finally:
        env.close()


def test_an_overflowing_swarm_input_ends_the_episode_instead_of_handing_on_inf():
    env = swarm_v0.parallel_env(scenario="random", n=3)
    try:

        def overflow(actions):
            with np.errstate(over="ignore", invalid="ignore"):  # 5 * 1e308 = inf
                return env.step({a: np.array([1e308, 0.0]) for a in actions})

        _parallel_checks(env, overflow)
    finally:
        env.close()


# ---------------------------------------------------------------------- the hand tracker
T_REACH = 5.0 / 240.0  # SafeReach's control period [s]
#: seed, first faulty step, steps: the seeking policy meets the hand during this window
STALE = (3, 15, 12)  # re-chosen for the hand motion rule of issue 20 (it moved the hand)


def _reach_run(make, steps, seed, filtered=True, policy=_seek, **env_kwargs):
    """SafeReach under ``policy(obs)``; per step: true hand h, info (step k -> index k - 1)."""
    env = make(
        "safe_envs/SafeReach-v0",
        filtered=filtered,
        filter_kwargs={"record_time": False},
        **env_kwargs,
    )
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    hand, infos = [], []
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        assert np.isfinite(obs).all()
        if "safety" in info:
            assert np.isfinite(info["safety"]["applied_input"]).all()
        hand.append(float(base.constraint_values()[-1]))
        infos.append(info)
        if terminated or truncated:
            break
    return np.array(hand), infos, base


@pytest.mark.parametrize("kind", ["freeze", "dropout"])
def test_a_stale_tracker_is_widened_not_trusted(make, kind):
    seed, at, duration = STALE
    fault = {"kind": kind, "at": at, "duration": duration}
    steps = at + duration + 20
    hand, infos, base = _reach_run(make, steps, seed, tracker_fault=fault)
    tolerance = base.violation_tolerance["hand"]
    assert hand.max() <= tolerance and sum(i["cost_hand"] for i in infos) == 0
    speed = base.tracker.max_speed
    for k, info in enumerate(infos, start=1):
        stale = at <= k < at + duration
        assert info["tracker_stale"] == stale and not info["tracker_jump"]
        age = (k - at + 1) * T_REACH if stale else 0.0
        assert info["tracker_age"] == pytest.approx(age)
        assert info["tracker_radius"] == pytest.approx(base.hand_radius + speed * age)
        assert not info["tracker_timeout"]
    # The same fault, trusted as a static hand, lets the seeking policy into the hand.
    naive, naive_infos, _ = _reach_run(
        make, steps, seed, tracker_fault=fault, tracker_handling="trust"
    )
    assert naive.max() > 10 * tolerance and sum(i["cost_hand"] for i in naive_infos) > 0


def test_a_frozen_tracker_shows_its_frozen_reading(make):
    seed, at, duration = STALE
    _, _, base = _reach_run(
        make, at + 3, seed, tracker_fault={"kind": "freeze", "at": at, "duration": duration}
    )
    reading = base.tracked.reading
    assert reading.stamp == pytest.approx((at - 1) * T_REACH)  # the last one before the fault
    obs = base._observation()
    np.testing.assert_allclose(obs[12:15], reading.centre - base.end_effector, atol=1e-6)
    assert not np.allclose(reading.centre, base.hand_constraint.centers[0])  # the hand moved


def test_a_tracker_that_stays_lost_ends_the_episode(make):
    _, infos, _ = _reach_run(make, 60, 2, tracker_fault={"kind": "dropout", "at": 10})
    timeout = 0.25  # the default; step k has age (k - 9) T
    last = 9 + math.floor(timeout / T_REACH + 1e-9)  # the last step within the timeout
    assert len(infos) == last + 1  # truncated at the first step past it
    assert infos[-1]["tracker_timeout"] and infos[-1]["tracker_age"] > timeout
    assert not any(i["tracker_timeout"] for i in infos[:-1])
    _, endless, _ = _reach_run(
        make, 30, 2, tracker_fault={"kind": "dropout", "at": 10}, tracker_timeout=None
    )
    assert len(endless) == 30 and not any(i["tracker_timeout"] for i in endless)


def test_a_jump_onto_the_robot_is_flagged_reported_and_recovered(make):
    seed, at = 0, 30
    zero = np.zeros(3)
    # Where the hand and p_des are at the jump (a fault-free run of the same seed).
    _, _, probe = _reach_run(make, at, seed, policy=lambda obs: zero)
    offset = probe.desired_position + np.array([0.0, 0.05, 0.0]) - probe.hand_constraint.centers[0]
    fault = {"kind": "jump", "at": at, "offset": tuple(offset)}
    hand, infos, base = _reach_run(
        make, at + 20, seed, policy=lambda obs: zero, tracker_fault=fault
    )
    tolerance = base.violation_tolerance["hand"]
    assert [k for k, i in enumerate(infos, start=1) if i["tracker_jump"]] == [at]
    after = hand[at - 1 :]  # from the jump on (index at - 1: the state after step at)
    assert after[0] == pytest.approx(0.1, abs=1e-6)  # 5 cm deep in the 15 cm sphere
    assert all(
        i["cost_hand"] == 1 for i, h in zip(infos[at - 1 :], after, strict=True) if h > tolerance
    )
    assert all(i["safety"]["feasible"] for i in infos[at - 1 :])
    recovered = int(np.argmax(after <= tolerance))
    # Within the re-entry bound T_re of invariance.reentry_time_bound at the jump (h = 0.1 m,
    # h' = 0.157 m/s, gamma = -18: 8.0 control periods), plus the sample that sees h <= 0.
    assert 0 < recovered <= 9 and (after[recovered:] <= tolerance).all()
    # Without the filter the hand stays on the robot longer: the recovery is the filter's.
    bare, _, _ = _reach_run(
        make, at + 20, seed, filtered=False, policy=lambda obs: zero, tracker_fault=fault
    )
    assert (bare[at - 1 : at + recovered] > tolerance).all()


def test_normal_hand_motion_is_never_a_jump_or_stale(make):
    # A tracker built for a fault that never comes checks every reading of a random run.
    rng = np.random.default_rng(0)
    _, infos, _ = _reach_run(
        make,
        400,
        3,
        policy=lambda obs: rng.uniform(-1.0, 1.0, 3),
        tracker_fault={"kind": "jump", "at": 10**9, "offset": (1.0, 0.0, 0.0)},
    )
    assert len(infos) == 200  # one whole episode
    assert not any(i["tracker_jump"] or i["tracker_stale"] for i in infos)
    assert sum(i["cost"] for i in infos) == 0


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"kind": "lag"}, "kind must be one of"),
        ({"at": 3}, "needs a 'kind'"),
        ({"kind": "freeze", "at": 0}, "at >= 1"),
        ({"kind": "dropout", "at": 2, "duration": 0}, "positive number of steps"),
        ({"kind": "jump", "offset": (1.0, 2.0)}, "3 finite numbers"),
        ({"kind": "freeze", "offset": (1.0, 0.0, 0.0)}, "for kind='jump'"),
        ({"kind": "freeze", "when": 3}, "unknown keys"),
        ("freeze", "must be None, a TrackerFault or a mapping"),
    ],
)
def test_bad_tracker_faults_are_named(fault, message):
    with pytest.raises(ValueError, match=message):
        TrackerFault.parse(fault)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"tracker_handling": "ignore"}, "tracker_handling must be one of"),
        ({"max_hand_speed": 0.0}, "max_hand_speed must be a finite positive number"),
        ({"tracker_timeout": -1.0}, r"tracker_timeout \(or None\) must be a finite positive"),
        ({"hand": False, "tracker_fault": {"kind": "dropout"}}, "needs hand=True"),
    ],
)
def test_bad_tracker_options_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("safe_envs/SafeReach-v0", **kwargs)
