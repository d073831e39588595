"""The multi-agent envs' CBF parameters against their input limits: the barrier (3.72) brakes
within them at the speeds the envs reach and close to the bounds, and the soak's swarm
episodes that Table 5.3's parameters let collide in continuous time (after infeasible steps,
while the pair culling dropped binding CBF rows) stay safe in sampled time
(safe_envs.control.sampled_barrier) and, with the culling fixed, in continuous time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safe_envs.agents.envs import make_env
from safe_envs.control.barrier import coasting_deceleration
from safe_envs.multiagent import dual_arm_v0, swarm_v0
from safe_envs.reliability.adversaries import Adversary
from safe_envs.reliability.soak import _step
from safe_envs.wrappers import SharedSafetyFilter

TABLE_5_3 = {"mu": 10.0, "zeta_a": 1.0, "zeta_b": 1.0}


def _fixed_step_reference(speed, mu, zeta_a, zeta_b, dt=1e-4, start=10.0):
    """The same coasting run with fixed explicit Euler steps, written out from (3.72)."""
    y, dy, peak = start, -speed, 0.0
    while dy < -0.01 * speed:
        barrier = -math.log(y / (1 + y)) + zeta_a * zeta_b * dy**2 / (1 + zeta_b * dy**2)
        rate = -dy / (y * (1 + y))  # dB/dt of the log term
        kappa = 2 * zeta_a * zeta_b * dy / (1 + zeta_b * dy**2) ** 2
        # B' = rate + kappa y'' <= mu / B with y'' = 0 unless that breaks it
        ddy = 0.0 if rate <= mu / barrier else (mu / barrier - rate) / kappa
        peak = max(peak, ddy)
        y, dy = y + dy * dt, dy + ddy * dt
        assert y > 0
    return peak


@pytest.mark.parametrize(("speed", "params"), [(8.0, TABLE_5_3), (4.0, (2.0, 2.0, 0.5))])
def test_coasting_deceleration_matches_a_fixed_step_integration(speed, params):
    values = tuple(params.values()) if isinstance(params, dict) else params
    assert coasting_deceleration(speed, *values) == pytest.approx(
        _fixed_step_reference(speed, *values), rel=0.02
    )


@pytest.mark.parametrize("bad", [{"speed": 0.0}, {"mu": -1.0}, {"zeta_b": float("nan")}])
def test_coasting_deceleration_names_a_bad_parameter(bad):
    args = {"speed": 1.0, "mu": 1.0, "zeta_a": 1.0, "zeta_b": 1.0, **bad}
    with pytest.raises(ValueError, match=next(iter(bad))):
        coasting_deceleration(**args)


def test_the_swarm_cbf_brakes_within_its_input_limit_where_table_5_3_does_not():
    env = swarm_v0.parallel_env(scenario="random", n=2)
    try:
        defaults = env.unwrapped.filter_defaults("cbf")
    finally:
        env.close()
    limit = defaults["input_limit"]
    design = (defaults["mu"], defaults["zeta_a"], defaults["zeta_b"])
    speed = 16.0  # two discs head-on at the 8 m/s the hostile soak policies reach
    assert coasting_deceleration(speed, *design) <= limit
    assert coasting_deceleration(speed, *TABLE_5_3.values()) > 3 * limit
    # near a wall under a held push the demand is about 1/(2 zeta_a zeta_b y_B)
    assert defaults["zeta_a"] * defaults["zeta_b"] >= 1.0


def test_the_dual_arm_cbf_brakes_within_its_input_limit():
    env = dual_arm_v0.parallel_env()
    try:
        base = env.unwrapped
        defaults = base.filter_defaults("cbf")
        a_max = defaults["input_limit"] / base.virtual_mass  # per axis [m/s^2]
    finally:
        env.close()
    design = (defaults["mu"], defaults["zeta_a"], defaults["zeta_b"])
    assert coasting_deceleration(3.0, *design) <= 0.5 * a_max
    # Table 5.3's mu = 10 asks twice as much from speed (and creeps twice as fast)
    assert coasting_deceleration(3.0, *TABLE_5_3.values()) > coasting_deceleration(3.0, *design)


def _replay(policy: str, seed: int, steps: int, params: dict):
    """The soak's episode ``seed`` with a deterministic adversary: (violations, infeasible
    steps up to the first one)."""
    env = make_env("safe_envs/swarm_v0", "cbf", {"scenario": "random", "n": 12}, params)
    try:
        adversary = Adversary(policy, env, np.random.default_rng(0))
        env.reset(seed=seed)
        violations, infeasible_before = 0, 0
        for _ in range(steps):
            _, terminated, truncated, infos = _step(env, adversary.act())
            cost = sum(int(i["cost"]) for i in infos)
            if not violations:
                infeasible_before += not all(i["safety"]["feasible"] for i in infos)
            violations += cost
            assert all(np.isfinite(i["safety"]["applied_input"]).all() for i in infos)
            if terminated or truncated:
                break
        return violations, infeasible_before
    finally:
        env.close()


# Hostile soak episodes that Table 5.3's parameters let collide in continuous time, measured
# while the pair culling dropped binding CBF rows (issue 18, item 7): seek-7 overlapped 52
# times after 3 infeasible steps with the rows culled by the braking reach, and not at all
# with every row built. They are chaotic: BLAS kernels round differently on other CPUs
# (collide-2 collided on the Intel machine the soak ran on, not on an AMD EPYC).
SOAK_EPISODES = [("collide", 2, 300), ("seek", 7, 150)]


def test_soak_episodes_that_collided_in_continuous_time_were_the_pair_culling():
    """With Table 5.3's parameters in continuous time the culled filter runs these episodes
    exactly as the one that builds every pair row: no collision (36 further episodes of
    seek / collide / saturated, seeds 0-11, 300 steps: none either)."""
    for params in ({**TABLE_5_3, "sampled": False}, {"sampled": False}):
        for episode in SOAK_EPISODES:
            culled = _replay(*episode, params)
            assert culled == _replay(*episode, {**params, "cull": False})
            assert culled[0] == 0


@pytest.mark.parametrize(("policy", "seed", "steps"), SOAK_EPISODES)
@pytest.mark.parametrize("params", [TABLE_5_3, {}], ids=["table-5.3", "defaults"])
def test_soak_episodes_stay_safe_in_sampled_time(policy, seed, steps, params):
    assert _replay(policy, seed, steps, params) == (0, 0)


def _first_step_into_the_wall(method: str, sampled: bool = True) -> float:
    """swarm_v0's random layout of seed 91 starts disc 11 at rest 26 um below the upper wall;
    every disc is pushed up at full action for one step. h of that wall after it."""
    env = SharedSafetyFilter(
        swarm_v0.parallel_env(scenario="random", n=12), method=method, sampled=sampled
    )
    try:
        env.reset(seed=91)
        wall = env.unwrapped.constraint_values()[113]
        assert -3e-5 < wall < 0  # the start the soak found
        _, _, _, _, infos = env.step({a: np.array([0.0, 1.0]) for a in env.possible_agents})
        assert all(i["safety"]["feasible"] for i in infos.values())
        return env.unwrapped.constraint_values()[113]
    finally:
        env.close()


def test_invariance_keeps_a_disc_at_rest_next_to_a_wall_inside():
    assert _first_step_into_the_wall("invariance") <= 1e-9  # the walls' tolerance


def test_cbf_keeps_a_disc_at_rest_next_to_a_wall_inside_in_sampled_time():
    # (3.72)'s input gain vanishes at y_B' = 0: the condition at t_k alone leaves the input
    # free, and the held push crosses the wall (2.2e-4 m)
    assert _first_step_into_the_wall("cbf", sampled=False) > 1e-4
    assert _first_step_into_the_wall("cbf") <= 1e-9
