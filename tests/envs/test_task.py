"""Reached and held (issue 20)."""

import math

import pytest

from safe_envs.envs.task import ReachAndHold


def test_success_needs_hold_steps_in_a_row():
    task = ReachAndHold(tolerance=0.02, hold_steps=3)
    assert [task.update(e) for e in (0.01, 0.01, 0.5, 0.01, 0.02)] == [False] * 5
    assert task.held == 2 and task.progress == pytest.approx(2 / 3)
    assert task.update(0.0) is True
    assert task.update(1.0) is True, "a met task stays met until reset"
    task.reset()
    assert not task.succeeded and task.held == 0


def test_nan_error_is_outside():
    task = ReachAndHold(tolerance=0.1, hold_steps=1)
    assert task.update(math.nan) is False
    assert task.update(math.inf) is False


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(tolerance=float("nan"), hold_steps=1),
        dict(tolerance=-0.1, hold_steps=1),
        dict(tolerance=0.1, hold_steps=0),
        dict(tolerance=0.1, hold_steps=2.5),
        dict(tolerance=0.1, hold_steps=True),
    ],
)
def test_bad_parameters_are_named(kwargs):
    with pytest.raises((TypeError, ValueError), match=r"tolerance|hold_steps"):
        ReachAndHold(**kwargs)
