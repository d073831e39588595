"""ConstraintSet.linearize_batch: N calls' rows at once, the rows of linearize per call (bit
for bit: both run the compiled kernels of safe_envs.control.primitive_rows)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.control import (
    Box,
    Constraint,
    ConstraintSet,
    CorrectiveControl,
    HalfSpaces,
    JointPositionLimits,
    Kinematics,
    RowBatch,
    Spheres,
    VelocityLimits,
)


def _sets() -> dict[str, ConstraintSet]:
    box = Box([0.57, 0.13, -0.50], [0.70, 0.40, -0.35], group="workspace")
    hand = Spheres([[0.62, 0.30, -0.42]], radii=0.03, velocities=[[0.1, 0.0, -0.2]], group="hand")
    inside = Spheres([[0.6, 0.3, -0.4]], radii=0.5, keep="in", group="reach")
    planes = HalfSpaces([[1.0, 2.0, 0.5], [-0.3, 0.1, 1.0]], [0.8, 0.2], group="planes")
    return {
        "box+sphere": ConstraintSet([box, hand]),
        "all": ConstraintSet([planes, box, hand, inside]),
    }


@pytest.mark.parametrize("name", ["box+sphere", "all"])
@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("rated", [False, True])
def test_the_batch_rows_are_the_rows_of_each_call(name, order, rated):
    cons = _sets()[name]
    rng = np.random.default_rng(3)
    N = 17
    position = np.array([0.63, 0.27, -0.42]) + 0.05 * rng.normal(size=(N, 3))
    position[0] = [0.62, 0.30, -0.42]  # at the hand's centre: the direction is undefined
    velocity = rng.normal(size=(N, 3))
    input_map = rng.normal(size=(N, 3, 4))
    drift = rng.normal(size=(N, 3))
    batch = cons.linearize_batch(
        position, velocity if order == 2 else None, input_map, drift, order, constant_map=rated
    )
    calls = [
        cons.linearize(
            Kinematics(
                position[e],
                velocity[e] if order == 2 else None,
                input_map[e],
                drift[e],
                order=order,
                constant_map=rated,
            )
        )
        for e in range(N)
    ]
    expected = RowBatch.stack(calls)
    for field in ("derivatives", "a", "b", "rate_a", "rate_b"):
        got, want = getattr(batch, field), getattr(expected, field)
        if want is None:
            assert got is None, field
            continue
        assert got.shape == want.shape, field
        np.testing.assert_array_equal(got, want, err_msg=field)
    np.testing.assert_array_equal(batch.relative_degree, expected.relative_degree)
    np.testing.assert_array_equal(batch.groups, expected.groups)


def test_joint_and_velocity_limits_batch_as_their_calls():
    limits = ConstraintSet(
        [JointPositionLimits([-1.0, -2.0], [1.0, 0.5]), VelocityLimits([1.0, 3.0])]
    )
    rng = np.random.default_rng(5)
    q, dq, maps, drift = (rng.normal(size=s) for s in ((9, 2), (9, 2), (9, 2, 2), (9, 2)))
    batch = limits.linearize_batch(q, dq, maps, drift)
    for e in range(9):
        rows = limits.linearize(Kinematics(q[e], dq[e], maps[e], drift[e]))
        np.testing.assert_array_equal(batch.derivatives[e], rows.derivatives)
        np.testing.assert_array_equal(batch.a[e], rows.a)
        np.testing.assert_array_equal(batch.b[e], rows.b)
    np.testing.assert_array_equal(batch.relative_degree, [2, 2, 2, 2, 1, 1, 1, 1])
    # h of the velocity rows is p' against the limits, their h' slot unused (zero)
    np.testing.assert_array_equal(
        batch.derivatives[:, 4:, 0], dq @ np.array([[-1, 0, 1, 0], [0, -1, 0, 1]]) - [1, 3, 1, 3]
    )
    assert (batch.derivatives[:, 4:, 1] == 0).all()


def test_a_batch_filters_as_its_calls_do():
    cons = _sets()["box+sphere"]
    rng = np.random.default_rng(0)
    N = 64
    position = np.array([0.69, 0.14, -0.40]) + 0.004 * rng.normal(size=(N, 3))
    velocity = 0.5 * rng.normal(size=(N, 3))
    input_map = np.broadcast_to(np.eye(3) / 10.0, (N, 3, 3)).copy()
    u_nominal = 30.0 * rng.normal(size=(N, 3))
    control = CorrectiveControl(3, gamma=-18.0, sampling_time=1e-3)
    u_batch, report = control.filter_batch(
        u_nominal, cons.linearize_batch(position, velocity, input_map)
    )
    assert report.intervened.any() and not report.intervened.all()
    for e in range(N):
        kin = Kinematics(position[e], velocity[e], input_map[e])
        u, single = control.filter(u_nominal[e], cons.linearize(kin))
        np.testing.assert_allclose(u_batch[e], u, rtol=1e-12, atol=1e-12)
        assert report.report(e).path == single.path


class _Own(HalfSpaces):
    """A user's primitive with its own rows and no batched form."""

    def _batch_parts(self, kin):
        return Constraint._batch_parts(self, kin)


def test_primitives_without_a_batched_form_say_so():
    own = ConstraintSet([_Own([[1.0, 0.0]], [1.0])])
    with pytest.raises(ValueError, match="_Own constraints have no batched linearization"):
        own.linearize_batch(np.zeros((2, 2)), np.zeros((2, 2)), np.ones((2, 2, 2)))
    cons = _sets()["box+sphere"]
    with pytest.raises(ValueError, match=r"input_map must be a finite \(N, d, m\)"):
        cons.linearize_batch(np.zeros((2, 3)), np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(TypeError, match="constant_map must be True or False"):
        cons.linearize_batch(np.zeros((2, 3)), np.zeros((2, 3)), np.ones((2, 3, 3)), None, 2, "no")
    with pytest.raises(ValueError, match="need a velocity"):
        cons.linearize_batch(np.zeros((2, 3)), None, np.ones((2, 3, 3)))


def test_a_set_reads_its_primitives_geometry_at_every_call():
    """The single-kernel path (one linear primitive and one sphere group) packs no copy of
    the geometry: a bound changed in place and a moved sphere show in the next rows."""
    box = Box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    ball = Spheres([[0.5, 0.5, 0.5]], radii=0.1)
    cons = ConstraintSet([box, ball])
    kin = Kinematics([0.2, 0.3, 0.4], [0.0, 0.0, 0.0], np.eye(3))
    before = cons.linearize(kin).h.copy()
    box.offsets[-1] = 2.0  # the upper z bound moves from 1 to 2
    ball.move([[0.2, 0.3, 0.8]])
    after = cons.linearize(kin).h
    assert after[5] == pytest.approx(before[5] - 1.0)
    assert after[6] == pytest.approx(0.1 - 0.4)
    np.testing.assert_array_equal(after[:5], before[:5])
