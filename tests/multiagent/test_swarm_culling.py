"""Pair culling in swarm_v0 is valid for every method it is used with (issue 18, item 7).

The culling builds inter-agent rows only for the pairs whose condition can bind this step.
For invariance control that is the braking reach of the invariance function; a CBF condition
(3.74) acts at every distance (the barrier (3.72) keeps its y_B'^2 term however far apart the
agents are), and the braking reach dropped binding rows: on the swap with priorities (5, 2)
the higher-priority agent evaded more than the lower one. Whatever is culled, the filter must
apply the same inputs as with every row built.
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.control.barrier import barrier_conditions
from safe_envs.control.culling import BarrierCulling, barrier_cannot_bind
from safe_envs.control.sampled_barrier import admissible_held
from safe_envs.control.shared.priorities import PriorityWeights
from safe_envs.experiments.multiagent_runs import _lateral
from safe_envs.multiagent import swarm_v0
from safe_envs.wrappers import SharedSafetyFilter

AGENTS = 8


def swap_filter(cull: bool, **kw) -> SharedSafetyFilter:
    base = swarm_v0.parallel_env(
        scenario="swap", priorities=(5, 2), control_period=2e-3, max_cycles=5000
    )
    return SharedSafetyFilter(base, method="cbf", cull=cull, record_time=False, **kw)


def test_cbf_culling_keeps_the_binding_pair_row_of_the_swap():
    """The issue's reproduction: one step from rest, 2.6 m apart. The pair row binds through
    the end-of-interval check (3.74) at t_k + T; with the braking reach it was culled and
    agent_1 got its nominal input [-20, 0]."""
    applied = {}
    for cull in (True, False):
        env = swap_filter(cull)
        try:
            env.reset(seed=0)
            base = env.unwrapped
            _, _, _, _, infos = env.step(base.input_to_action(base.nominal_inputs()))
            applied[cull] = infos["agent_1"]["safety"]["applied_input"]
            if cull:
                assert env.last_report.h.shape[0] == 9  # the pair row and 8 walls
        finally:
            env.close()
    np.testing.assert_allclose(applied[False], [-12.0414, 0.3979], atol=1e-4)
    np.testing.assert_allclose(applied[True], applied[False], rtol=0, atol=1e-12)


def test_cbf_swap_keeps_the_priorities_with_culling():
    """Closed loop over the swap (T_A = 2 ms): the higher-priority agent_0 (c = 5) goes
    straight, agent_1 (c = 2) evades, as with every row built; no trap, no re-assignment
    (with the braking reach: 0.244 m / 0.115 m and 468 re-assigned agent-steps)."""
    result = {}
    for cull in (True, False):
        env = swap_filter(cull)
        try:
            env.reset(seed=0)
            base = env.unwrapped
            starts = base.position.copy()
            lateral, reassigned, worst = np.zeros(2), 0, -np.inf
            while env.agents:
                env.step(base.input_to_action(base.nominal_inputs()))
                lateral = np.maximum(lateral, _lateral(base.position, starts, base.goals))
                reassigned += int(env.last_report.reassigned.sum())
                worst = max(worst, float(base.constraint_values()[0]))
            result[cull] = lateral, reassigned, worst
        finally:
            env.close()
    lateral, reassigned, worst = result[True]
    assert lateral[0] < 1e-6 and lateral[1] > 0.3  # agent_1 (lower priority) evades
    assert reassigned == 0
    assert worst < 0
    np.testing.assert_allclose(lateral, result[False][0], rtol=0, atol=1e-9)


def random_state(rng: np.random.Generator, base, fast: bool) -> None:
    """Discs at least 2 r_ag apart (some nearly touching), speeds up to 3 m/s (fast: up to
    20 m/s, where a CBF row's gain kappa fades and far pairs can be culled)."""
    half = base.layout.arena - base.radius
    points: list[np.ndarray] = []
    while len(points) < base.n:
        p = rng.uniform(-half, half, 2)
        if all(np.linalg.norm(p - q) > 2.0 * base.radius + 1e-3 for q in points):
            points.append(p)
    base.position = np.array(points)
    speed = 20.0 if fast else 3.0
    base.velocity = rng.uniform(-1.0, 1.0, (base.n, 2)) * rng.uniform(0.0, speed, (base.n, 1))


CASES = [
    (method, sharing, sampled, limit, None)
    for method in ("invariance", "cbf")
    for sharing in ("distributed", "centralized", "independent")
    for sampled in (True, False)
    for limit in ((None, 8.0) if method == "cbf" else (None,))
] + [  # priorities (5.9) that count nearly active constraints (set before the CBF culling)
    ("cbf", "distributed", False, 8.0, "nearly_active"),
    ("invariance", "distributed", True, None, "nearly_active"),
]


@pytest.mark.parametrize(("method", "sharing", "sampled", "limit", "weights"), CASES)
def test_culled_and_unculled_filters_apply_the_same_inputs(
    method, sharing, sampled, limit, weights
):
    """Random swarm states, priorities and nominal inputs: the culled filter applies the
    same inputs as the one that builds every pair row (to the projection's rounding).

    With CBF at the default input limit (100 m/s^2) hardly a pair can be culled: inputs of
    that size break (3.74) for almost any pair that moves. A limit of 8 m/s^2 leaves rows to
    cull; there, and with invariance control, the culling must drop rows in some of the
    states (the test is not vacuous)."""
    rng = np.random.default_rng(CASES.index((method, sharing, sampled, limit, weights)))
    params = {} if limit is None else {"input_limit": limit}
    if weights is not None:
        params["priority_weights"] = PriorityWeights(task=1.0, nearly_active=0.5)
    envs = {
        cull: SharedSafetyFilter(
            swarm_v0.parallel_env(scenario="random", n=AGENTS),
            method=method,
            sharing=sharing,
            sampled=sampled,
            cull=cull,
            record_time=False,
            **params,
        )
        for cull in (True, False)
    }
    culled = 0
    try:
        for trial in range(40):
            priorities = rng.choice([1.0, 2.0, 5.0], size=AGENTS)
            actions = rng.uniform(-1.0, 1.0, (AGENTS, 2)) * (1.0 if trial % 2 else 3.0)
            state = None
            applied = {}
            for cull, env in envs.items():
                env.reset(seed=trial)
                base = env.unwrapped
                base.priorities = priorities
                if state is None:
                    random_state(rng, base, fast=trial % 4 == 3)
                    state = base.position.copy(), base.velocity.copy()
                base.position, base.velocity = state[0].copy(), state[1].copy()
                act = {a: actions[i] for i, a in enumerate(base.possible_agents)}
                _, _, _, _, infos = env.step(act)
                applied[cull] = np.array([infos[a]["safety"]["applied_input"] for a in act])
                if cull:
                    singles = (4 + base.obstacles.shape[0]) * AGENTS
                    culled += len(base._pairs) - (env.last_report.h.shape[0] - singles)
            np.testing.assert_allclose(
                applied[True], applied[False], rtol=0, atol=1e-7, err_msg=f"trial {trial}"
            )
    finally:
        for env in envs.values():
            env.close()
    if method == "invariance" or limit is not None:
        assert culled > 0


def test_barrier_cannot_bind_against_sampled_inputs():
    """Rows that :func:`barrier_cannot_bind` clears meet (3.74) at t_k for every pseudo
    input within the span, and their held input is admissible at t_k + T for every value
    within the reach (checked on a grid, with barrier_conditions and admissible_held); rows
    it keeps have an input at the edge of the span that breaks (3.74) at t_k (the bound is
    exact for one state)."""
    rng = np.random.default_rng(3)
    k = 4000
    h = -rng.uniform(1e-3, 6.0, k)
    dh = rng.uniform(-15.0, 15.0, k)
    b = -rng.uniform(0.0, 5.0, k)
    span = rng.uniform(0.0, 60.0, k)
    reach = rng.uniform(0.0, 60.0, k)
    mu, za, zb, T = 2.0, 2.0, 0.5, 0.01
    ones = np.ones(k)
    D = np.column_stack((h, dh))
    r = np.full(k, 2)
    G, g, _, _ = barrier_conditions(D, r, ones[:, None], b, mu * ones, za * ones, zb * ones, ones)
    now = barrier_cannot_bind(h, dh, b, span, reach, 0.0, mu, za, zb)
    held = barrier_cannot_bind(h, dh, b, span, reach, 0.0, mu, za, zb, T)
    assert now.any() and (~now).any() and held.any()
    assert not (held & ~now).any()
    for fraction in np.linspace(-1.0, 1.0, 21):
        du = fraction * span  # a u with |a u| <= span: z = b + du
        assert (G[now, 0] * du[now] <= g[now] + 1e-9 * (1.0 + np.abs(g[now]))).all()
        z = b + fraction * reach
        ok = admissible_held(D, r, z, mu * ones, za * ones, zb * ones, T)
        assert ok[held].all()
    edge = np.maximum(G[:, 0] * span, -G[:, 0] * span)  # the worst input at the span's edge
    tol = 1e-6 * (1.0 + np.abs(g) + edge)
    assert (edge[~now] > g[~now] - tol[~now]).all()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"share": 0.0}, "share"),
        ({"share": float("nan")}, "share"),
        ({"known_input": -1.0}, "known_input"),
        ({"sampling_time": 0.0}, "sampling_time"),
    ],
)
def test_barrier_culling_rejects_bad_parameters(kw, match):
    values = {"mu": 2.0, "zeta_a": 2.0, "zeta_b": 0.5, "share": 0.5, "known_input": 1.0}
    values.update(kw)
    with pytest.raises(ValueError, match=match):
        BarrierCulling(**values)


def test_barrier_culling_needs_the_pair_group_in_a_mapping():
    culling = BarrierCulling(mu={"walls": 1.0}, zeta_a=2.0, zeta_b=0.5, share=0.5, known_input=1)
    with pytest.raises(ValueError, match="agents"):
        culling.value("mu", "agents")
    assert culling.value("zeta_a", "agents") == 2.0
