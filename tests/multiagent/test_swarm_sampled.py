"""swarm_v0 behind sampled-time invariance control under hostile actions (T = 10 ms).

Sampled-time invariance control (sec. 3.2.2) keeps Phi <= 0 only if the conditions hold for
every alpha, b the sampling interval passes through ((3.57), Lemma 3.7). For a pair of discs
closing at metres per second they are far from constant over 10 ms (Assumption 3.6 fails):
the pseudo input rose by up to 0.7 m/s^2 within one step, each step added
h' z' T^2 / (2 |gamma|) (about 1e-4 m) to Phi while z_c = gamma held it, and over the
braking the gains added up to overlaps of up to 2.2 cm, every step reported feasible. The
rows carry the pseudo input's rate (``rate_a``, ``rate_b``) and the filter holds each
condition at both ends of the interval.
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.multiagent import swarm_v0
from safe_envs.wrappers import SharedSafetyFilter

PAIR_TOLERANCE = swarm_v0.SwarmParallelEnv.violation_tolerance["agents"]
AGENTS = 12


def saturated_actions(rng: np.random.Generator, steps: int) -> list[np.ndarray]:
    """A random corner of the action box for every agent, held for 10 to 60 steps."""
    out: list[np.ndarray] = []
    while len(out) < steps:
        corner = rng.choice([-1.0, 1.0], size=(AGENTS, 2))
        out += [corner] * int(rng.integers(10, 61))
    return out[:steps]


def hostile_run(seed: int, filtered: bool, steps: int = 400):
    """Worst pair h and whether every filter call was feasible, 12 discs, random layout."""
    env = swarm_v0.parallel_env(scenario="random", n=AGENTS)
    if filtered:
        env = SharedSafetyFilter(env, record_time=False)
    base = env.unwrapped
    pairs = len(base._pairs)
    worst, feasible = -np.inf, True
    try:
        env.reset(seed=seed)
        for action in saturated_actions(np.random.default_rng(seed), steps):
            _, _, _, _, infos = env.step({f"agent_{i}": action[i] for i in range(AGENTS)})
            worst = max(worst, float(base.constraint_values()[:pairs].max()))
            if filtered:
                feasible &= all(info["safety"]["feasible"] for info in infos.values())
            if not base.agents:
                break
    finally:
        env.close()
    return worst, feasible


# Seeds whose runs overlapped by 2.0, 2.7 and 4.3 mm with the conditions at t_k alone.
@pytest.mark.parametrize("seed", [2, 3, 4])
def test_saturated_actions_keep_the_pairs_apart_at_10_ms(seed):
    worst, feasible = hostile_run(seed, filtered=True)
    assert feasible
    assert worst <= PAIR_TOLERANCE


def test_saturated_actions_overlap_without_the_filter():
    worst, _ = hostile_run(2, filtered=False)
    assert worst > 0.1


def test_pseudo_input_rates_match_the_motion_under_a_held_input():
    """rate_a u + rate_b is d/dt (a u + b) along the zero-order hold (pairs and corners)."""
    env = swarm_v0.parallel_env(scenario="corridor")
    base = env.unwrapped
    rng = np.random.default_rng(3)
    try:
        env.reset(seed=1)
        for _ in range(5):
            base.position = base.position + rng.uniform(-0.3, 0.3, base.position.shape)
            base.velocity = rng.uniform(-3.0, 3.0, base.velocity.shape)
            u = rng.uniform(-50.0, 50.0, base.velocity.shape)
            rows = base.safety_rows()
            assert rows.rate_a is not None
            z, rate = rows.residual(u) + rows.b, rows.rate(u)
            p, v, dt = base.position.copy(), base.velocity.copy(), 1e-6
            base.position, base.velocity = p + dt * v + 0.5 * dt * dt * u, v + dt * u
            ahead = base.safety_rows()
            base.position, base.velocity = p, v
            slope = (ahead.residual(u) + ahead.b - z) / dt
            np.testing.assert_allclose(rate, slope, rtol=1e-4, atol=1e-2)
            walls = rows.groups == "walls"
            assert not rows.rate_a[walls].any() and not rows.rate_b[walls].any()
    finally:
        env.close()


def test_culling_keeps_a_pair_the_step_can_accelerate_into_reach():
    """As in the soak's traced case: a pair 0.9 m apart closing at 3 m/s is out of reach at
    its current speed (braking at |gamma| = 20 m/s^2 takes 0.23 m), but inputs of up to the
    input limit (other constraints' corrections) can add 2 * 141 m/s^2 * T = 2.8 m/s within
    the step, after which braking takes 0.85 m: the pair must get its row. Without an input
    bound nothing is culled."""
    env = swarm_v0.parallel_env(scenario="random", n=AGENTS)
    base = env.unwrapped
    try:
        env.reset(seed=0)
        base.position = np.array([[3.0 * i, 0.0] for i in range(AGENTS)])
        base.velocity = np.zeros((AGENTS, 2))
        base.position[1] = base.position[0] + [2 * base.radius + 0.9, 0.0]
        base.velocity[0] = [3.0, 0.0]
        key = 0  # pair (0, 1) in constraint_values() order
        limit = 100.0 * np.sqrt(2.0)  # the default input limit per component, in norm
        bounded = base.safety_rows(deceleration=20.0, threshold=0.05, acceleration=limit)
        assert key in bounded.keys.tolist()
        at_rest = base.safety_rows(deceleration=20.0, threshold=0.05, acceleration=0.0)
        assert key not in at_rest.keys.tolist()  # the speed at t_k alone would cull it
        everything = base.safety_rows(deceleration=20.0, threshold=0.05)
        assert everything.count >= len(base._pairs)
    finally:
        env.close()
