"""The sec. 4.5 example in closed loop: robust, probabilistic and scenario invariance control.

Each controller is evaluated against 1000 random constraint trajectories (draws of the
constant centre error of (4.30)-(4.33)); see safe_envs/experiments/uncertain_spheres.py. The
default runs use T_A = 10 ms instead of Table 4.1's 1 ms (same physics, ten times fewer
steps, the sampled-time filter of sec. 3.2.2 handles the coarser sampling); the slow test
runs Table 4.1 exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom

from safe_envs.experiments.uncertain_spheres import Case, Parameters, run_case

COARSE = Parameters(step=1e-2)
#: h above this counts as a violation of the robust guarantee: the sphere's h'' changes
#: within a sampling interval (an O(T^3) prediction error, see SafePointMass-v0).
TOLERANCE = 1e-3
TRAJECTORIES = 1000


def _margin(p_violation: float, n: int, confidence: float = 0.999) -> float:
    """One-sided binomial margin: the rate an exact probability p_violation exceeds only with
    probability 1 - confidence over n independent trials."""
    return binom.ppf(confidence, n, p_violation) / n - p_violation


@pytest.mark.parametrize("alpha", [1.0, 5.0])
def test_robust_keeps_every_constraint_trajectory_while_nominal_violates(alpha):
    robust = run_case(Case("robust", alpha, params=COARSE, trajectories=TRAJECTORIES))
    nominal = run_case(Case("nominal", alpha, params=COARSE, trajectories=TRAJECTORIES))
    assert robust.worst_h.max() <= TOLERANCE
    assert robust.infeasible_steps == 0
    assert robust.final_distance < 1e-2  # the task is still done
    # The same runs told only the nominal centres violate for most constraint trajectories.
    assert (nominal.h_violation_rate > 0.5).all()
    assert nominal.worst_h.max() > 0.3


def test_robust_cbf_keeps_every_constraint_trajectory():
    """Theorem 4.3 (CBF (3.72) with the conditions (4.18)). The r = 2 conditions bound y, y'
    and h'' independently (see uncertain_barrier_conditions): near the robust bound a few
    steps find no input and fall back (measured: 1 of 5000); the constraints still hold."""
    robust = run_case(Case("robust", 5.0, method="cbf", params=COARSE))
    nominal = run_case(Case("nominal", 5.0, method="cbf", params=COARSE))
    assert robust.worst_h.max() <= 0.0
    assert robust.infeasible_steps <= 10
    assert robust.final_distance < 1e-2
    assert (nominal.h_violation_rate > 0.3).all()


@pytest.mark.parametrize("alpha", [1.0, 5.0])
def test_probabilistic_violation_rate_is_at_most_one_minus_p(alpha):
    result = run_case(Case("probabilistic", alpha, params=COARSE, trajectories=TRAJECTORIES))
    bound = 1.0 - COARSE.p
    margin = _margin(bound, TRAJECTORIES)  # 0.03 for 1000 trajectories
    assert (result.h_violation_rate <= bound + margin).all(), result.h_violation_rate
    assert (result.phi_violation_rate <= bound + margin).all()
    # Less conservative than robust: some trajectories do come within the uncertainty.
    assert (result.h_violation_rate > 0).any()


def test_scenario_sets_satisfy_p_beta():
    """(p, beta)-satisfaction (Def. 4.6): the share of scenario sets whose violation rate
    exceeds 1 - p is at most beta -- here within a binomial margin over 12 sets."""
    sets = 12
    rates = np.array(
        [
            run_case(
                Case("scenario", 5.0, scenario_seed=s, params=COARSE, trajectories=TRAJECTORIES)
            ).h_violation_rate
            for s in range(sets)
        ]
    )
    exceeding = (rates > 1.0 - COARSE.p).any(axis=1).mean()
    # Under the theorem each set exceeds with probability <= beta = 0.1, per constraint; for
    # either of the 2 constraints with probability <= 0.2. P(Binomial(12, 0.2) > 6) < 0.4 %.
    assert exceeding <= binom.ppf(0.996, sets, 2 * COARSE.beta) / sets, rates
    assert rates.mean() <= 1.0 - COARSE.p


def test_case_runs_repeat_exactly():
    a = run_case(Case("scenario", 1.0, scenario_seed=3, params=Parameters(step=2e-2)))
    b = run_case(Case("scenario", 1.0, scenario_seed=3, params=Parameters(step=2e-2)))
    np.testing.assert_array_equal(a.h_violation_rate, b.h_violation_rate)
    np.testing.assert_array_equal(a.worst_h, b.worst_h)


@pytest.mark.slow
def test_table_4_3_at_table_4_1_parameters():
    """Table 4.1 exactly (T_A = 1 ms, 50 s): robust 0 %, probabilistic <= 10 % + margin."""
    params = Parameters()
    for alpha in (1.0, 5.0):
        robust = run_case(Case("robust", alpha, params=params))
        assert robust.worst_h.max() <= TOLERANCE and robust.infeasible_steps == 0
        probabilistic = run_case(Case("probabilistic", alpha, params=params))
        assert (probabilistic.h_violation_rate <= 0.1 + _margin(0.1, 1000)).all()
    assert math.isclose(Parameters().r_max * 0.9**5, 0.295245)


@pytest.mark.slow
def test_scenario_p_beta_over_many_sets():
    """60 scenario sets per alpha (T_A = 10 ms): the share of sets exceeding 1 - p on a
    constraint is at most beta within the one-sided 99.9 % binomial margin."""
    sets = 60
    for alpha in (1.0, 5.0):
        rates = np.array(
            [
                run_case(Case("scenario", alpha, scenario_seed=s, params=COARSE)).h_violation_rate
                for s in range(sets)
            ]
        )
        exceeding = (rates > 1.0 - COARSE.p).mean(axis=0)  # per constraint
        assert (exceeding <= binom.ppf(0.999, sets, COARSE.beta) / sets).all(), exceeding


def test_skipping_far_times_changes_no_result(monkeypatch):
    """evaluate() skips times where no trajectory can come within 5 cm of h = 0 or Phi = 0:
    the shares and every maximum above -5 cm equal those of the full evaluation."""
    from safe_envs.experiments import uncertain_spheres as module

    case = Case("probabilistic", 5.0, params=Parameters(step=2e-2), trajectories=300)
    sim = module.simulate(case)
    fast = module.evaluate(case, sim["path"], sim["velocity"])
    monkeypatch.setattr(module, "SKIP_BELOW", -1e12)
    full = module.evaluate(case, sim["path"], sim["velocity"])
    for a, b in zip(fast, full, strict=True):
        assert np.array_equal(a > module.POSITIVE, b > module.POSITIVE)
        near = b > -0.05
        np.testing.assert_array_equal(a[near], b[near])
        assert (a >= b).all()  # below -5 cm: an upper bound
