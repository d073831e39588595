"""Priority shares (5.9) and the priority criteria of sec. 5.3.3."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safe_envs.control.shared import communities
from safe_envs.control.shared.priorities import (
    CRITERION_CAP,
    PriorityWeights,
    external_force_criterion,
    joint_limit_criterion,
    manipulability_criterion,
    nearly_active_count,
    priority_shares,
)


def test_shares_are_the_weighted_sum_of_the_criteria():
    criteria = {
        "task": np.array([2.0, 1.0, 1.0]),
        "external_force": np.array([0.0, 10.0, 3.0]),
        "manipulability": np.array([1.0, 4.0, 2.0]),
    }
    weights = {"task": 1.0, "external_force": 0.1, "manipulability": 0.5}
    np.testing.assert_allclose(priority_shares(criteria, weights), [2.5, 4.0, 2.3])


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(0.1, 10.0), min_size=2, max_size=5),
    st.lists(st.floats(0.0, 5.0), min_size=2, max_size=5),
    st.floats(0.1, 3.0),
    st.floats(0.0, 3.0),
)
def test_shares_are_linear_and_feed_the_sharing_weights(task, force, w_task, w_force):
    n = min(len(task), len(force))
    task, force = np.array(task[:n]), np.array(force[:n])
    c = priority_shares({"task": task, "f": force}, {"task": w_task, "f": w_force})
    np.testing.assert_allclose(c, w_task * task + w_force * force)
    assert (c > 0).all()
    # Higher priority -> smaller share of the evasive action (5.6).
    weights = communities.sharing_weights(c, np.ones((1, n), dtype=bool))[0]
    order = np.argsort(c)
    assert (np.diff(weights[order]) <= 1e-12).all()


def test_priority_weights_dataclass_and_table_5_3():
    default = PriorityWeights()
    assert default.as_dict() == {
        "task": 1.0,
        "nearly_active": 0.0,
        "external_force": 0.0,
        "joint_limits": 0.0,
        "manipulability": 0.0,
    }
    table = PriorityWeights.table_5_3()
    assert (table.nearly_active, table.external_force, table.joint_limits) == (0.5, 0.1, 0.05)
    assert table.manipulability == 0.4 and table.task == 0.0
    with pytest.raises(AttributeError):
        table.task = 1.0  # frozen
    with pytest.raises(ValueError, match="manipulability"):
        PriorityWeights(manipulability=-0.1)
    # Table 5.3's weights without a task criterion: positive through c_J alone.
    J = np.tile(np.eye(3, 7), (2, 1, 1))
    J[1] *= 0.5
    criteria = {
        "nearly_active": np.array([0.0, 2.0]),
        "external_force": np.array([0.0, 5.0]),
        "joint_limits": np.array([1.0, 1.0]),
        "manipulability": manipulability_criterion(J),
    }
    c = priority_shares(criteria, table)
    np.testing.assert_allclose(c, [0.05 + 0.4, 1.0 + 0.5 + 0.05 + 0.4 * 8.0])


def test_names_weights_and_values_are_validated():
    ones = np.ones(2)
    with pytest.raises(ValueError, match=r"no weight for the criteria \['speed'\]"):
        priority_shares({"task": ones, "speed": ones}, {"task": 1.0})
    with pytest.raises(ValueError, match=r"\['external_force'\] are non-zero"):
        priority_shares({"task": ones}, {"task": 1.0, "external_force": 0.1})
    # A zero weight needs no criterion values.
    np.testing.assert_allclose(priority_shares({"task": ones}, PriorityWeights()), ones)
    with pytest.raises(ValueError, match="'task' must be finite and non-negative"):
        priority_shares({"task": ones}, {"task": -1.0})
    with pytest.raises(ValueError, match="'task' must be finite"):
        priority_shares({"task": ones}, {"task": float("nan")})
    with pytest.raises(ValueError, match="'f' contains NaN"):
        priority_shares({"task": ones, "f": np.array([np.nan, 1.0])}, {"task": 1.0, "f": 1.0})
    with pytest.raises(ValueError, match="'f' must be non-negative"):
        priority_shares({"task": ones, "f": np.array([-1.0, 1.0])}, {"task": 1.0, "f": 1.0})
    with pytest.raises(ValueError, match="'f' has 3 values"):
        priority_shares({"task": ones, "f": np.ones(3)}, {"task": 1.0, "f": 1.0})
    with pytest.raises(ValueError, match="at least one criterion"):
        priority_shares({}, {"task": 1.0})


def test_a_share_of_zero_is_refused_with_the_fix_in_the_message():
    criteria = {"task": np.array([1.0, 1.0]), "external_force": np.array([3.0, 0.0])}
    with pytest.raises(ValueError, match=r"agents \[1\].*task priority a positive weight"):
        priority_shares(criteria, {"task": 0.0, "external_force": 1.0})


def test_nearly_active_count_per_agent():
    phi = np.array([-0.5, -0.01, 0.2, -0.02])
    involved = np.array(
        [
            [True, True, False],  # far: not nearly active
            [True, True, False],  # nearly active pair 0-1
            [False, True, True],  # active pair 1-2
            [False, False, True],  # nearly active wall of agent 2
        ]
    )
    np.testing.assert_array_equal(nearly_active_count(phi, involved, -0.025), [1, 2, 2])
    np.testing.assert_array_equal(nearly_active_count(phi, involved, 0.025), [1, 2, 2])
    np.testing.assert_array_equal(nearly_active_count(phi, involved, 0.0), [0, 1, 1])
    with pytest.raises(ValueError, match="involved"):
        nearly_active_count(phi, involved[:2], 0.1)


def test_external_force_criterion_is_the_norm():
    forces = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, -2.0, 2.0]])
    np.testing.assert_allclose(external_force_criterion(forces), [5.0, 0.0, 3.0])
    with pytest.raises(ValueError, match="forces"):
        external_force_criterion(np.ones(3))


def test_joint_limit_criterion_is_the_inverse_smallest_distance_to_a_limit():
    q_min, q_max = np.array([-2.0, -1.0]), np.array([2.0, 1.0])
    q = np.array([[0.0, 0.0], [1.5, 0.0], [0.0, -0.75], [0.0, 1.0], [3.0, 0.0]])
    c = joint_limit_criterion(q, q_min, q_max)
    np.testing.assert_allclose(c[:3], [1.0, 2.0, 4.0])
    # At or past a limit: the cap, still finite and positive.
    assert c[3] == CRITERION_CAP and c[4] == CRITERION_CAP
    # Per-agent limits broadcast as well.
    per_agent = joint_limit_criterion(q[:2], np.array([q_min, q_min * 2]), np.array([q_max, q_max]))
    np.testing.assert_allclose(per_agent, [1.0, 2.0])
    with pytest.raises(ValueError, match="q_min < q_max"):
        joint_limit_criterion(q, q_max, q_min)


def test_manipulability_criterion_is_the_inverse_yoshikawa_measure():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 3, 7))
    J[2, 2] = 0.0  # singular: the third row is gone
    c = manipulability_criterion(J)
    for j in range(2):
        singular_values = np.linalg.svd(J[j], compute_uv=False)
        assert c[j] == pytest.approx(1.0 / np.prod(singular_values))
    assert c[2] == CRITERION_CAP
    # Scaling J by s scales sqrt(det(J J^T)) by s^3 (3 task rows).
    np.testing.assert_allclose(manipulability_criterion(2.0 * J[:2]), c[:2] / 8.0)
    with pytest.raises(ValueError, match="rows <= dof"):
        manipulability_criterion(np.ones((1, 3, 2)))
