"""Chattering study of sec. 3.2.2 / Table 3.2 (Fig. 3.9), shortened to 10 s per run.

The simulation lives in :mod:`safe_envs.experiments.chattering` (``safe-envs reproduce
chattering``). Over 10 s the circular reference (period 4 s) drives the mass into the upper
right corner three times (t ~ 0.5, 4.5, 8.5 s), which the test checks, and along all four
bounds. Expected per Fig. 3.9 / Theorem 3.5: the sampled-time method shows no violation and
(almost) no chattering; continuous invariance control run in sampled time chatters and
slightly violates the constraints.

Measured at 10 s (plane 1 / 2 / 3): max h 8e-22 / 2e-21 / 2e-21 m (sampled) vs
3.3e-4 / 2.3e-4 / 2.4e-4 m (continuous); switches 65 / 15 / 19 vs 2104 / 2330 / 2273.
"""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.experiments import chattering

# one xdist worker runs this file (module fixture computed once)
pytestmark = pytest.mark.xdist_group("chattering_study")

DURATION = 10.0


@pytest.fixture(scope="module", params=[1, 2, 3], ids=["plane1", "plane2", "plane3"])
def runs(request):
    plane = request.param
    return (
        plane,
        chattering.run_chattering(plane, sampled=True, duration=DURATION),
        chattering.run_chattering(plane, sampled=False, duration=DURATION),
    )


def test_reference_leaves_the_admissible_set_through_every_bound():
    times = np.linspace(0.0, chattering.PERIOD, 2001)
    ref = np.array([chattering.reference(t)[0] for t in times])
    for plane in chattering.PLANES:
        h = np.array([chattering.constraints(plane).values(p) for p in ref])
        assert (h.max(axis=0) > 0.04).all(), (plane, h.max(axis=0))
        # ... while the start (the circle's centre) lies strictly inside.
        assert (chattering.constraints(plane).values(chattering.CENTRE) < -0.04).all()


def test_runs_reach_the_upper_right_corner_repeatedly(runs):
    plane, sampled, _ = runs
    (n1, n2, _), offset = chattering.PLANES[plane]
    corner = np.array([chattering.P1_MAX, (offset - n1 * chattering.P1_MAX) / n2])
    near = np.linalg.norm(sampled.positions[:, :2] - corner, axis=1) < 1e-3
    visits = np.count_nonzero(np.diff(near.astype(int)) == 1)
    assert visits >= 3


def test_sampled_time_method_does_not_violate(runs):
    _, sampled, _ = runs
    # Continuous-time maximum of max_i h_i (inter-sample parabolas included): Theorem 3.5
    # holds exactly here, since a and b of half-spaces on a point mass are constant
    # (Assumption 3.6). Measured: <= 2e-21 m.
    assert sampled.max_violation <= 1e-9
    assert sampled.infeasible_steps == 0
    assert sampled.corrective_steps > 0


def test_continuous_invariance_in_sampled_time_violates(runs):
    _, _, continuous = runs
    # Measured 2.3e-4 .. 3.3e-4 m: switching only at sampling instants lets the state pass
    # the bound (sec. 3.2.2, "Causes for Chattering and Constraint Violations").
    assert continuous.max_violation > 5e-5
    assert continuous.infeasible_steps == 0


def test_sampled_time_method_removes_the_chattering(runs):
    _, sampled, continuous = runs
    # Measured ratio <= 0.031 (15-65 switches against 2104-2330).
    assert continuous.switches > 1000
    assert sampled.switches * 10 < continuous.switches
    # Chattering: continuous control acts in only about half as many steps (measured
    # ratio 0.38-0.55): it switches off every other step while the state slides along a bound.
    assert continuous.corrective_steps < 0.7 * sampled.corrective_steps


@pytest.mark.slow
@pytest.mark.parametrize("plane", [1, 2, 3])
def test_full_sixty_second_study(plane):
    """The full T_end = 60 s of Table 3.2 (run with ``pytest -m slow``)."""
    sampled = chattering.run_chattering(plane, sampled=True, duration=60.0)
    continuous = chattering.run_chattering(plane, sampled=False, duration=60.0)
    assert sampled.max_violation <= 1e-9
    assert sampled.infeasible_steps == 0
    assert continuous.max_violation > 5e-5
    assert sampled.switches * 10 < continuous.switches
