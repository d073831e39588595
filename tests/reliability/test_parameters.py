"""Every numeric and boolean parameter is checked where it enters (issue 18, item 1).

The probe: for each public constructor (control objects, wrappers, envs) and each of its
numeric / boolean parameters, the values a hostile or careless user passes -- NaN, inf, a
wrong sign, zero, a string, ``True`` where a number belongs, a number where a flag belongs --
must give a one-line ``ValueError`` / ``TypeError`` that names the parameter, before anything
runs. (Before this test, ``SafetyFilter(..., tolerance=nan)`` was accepted and let every
nominal input through: 539 violations in 300 steps, all reported feasible.)
All checks live in :mod:`safe_envs.control._validation`.
"""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from safe_envs.control import (
    BallUncertainty,
    BoxUncertainty,
    Probabilistic,
    RadialUncertainty,
    Scenario,
)
from safe_envs.control import _validation as check
from safe_envs.control.augmented import AugmentedInvarianceControl
from safe_envs.control.corrective import CorrectiveControl
from safe_envs.control.projection import Projector
from safe_envs.control.shared import SharedCorrectiveControl
from safe_envs.control.shared.priorities import PriorityWeights
from safe_envs.envs.cart_pole import SafeCartPoleEnv
from safe_envs.envs.human import TrackerFault
from safe_envs.envs.point_mass import SafePointMassEnv
from safe_envs.envs.reach import SafeReachEnv
from safe_envs.envs.reach_torque import SafeReachTorqueEnv
from safe_envs.multiagent.dual_arm_v0 import DualArmParallelEnv
from safe_envs.multiagent.swarm_v0 import SwarmParallelEnv
from safe_envs.wrappers import SafetyFilter, SharedSafetyFilter

NAN, INF = float("nan"), float("inf")
#: the bad values of each kind of parameter
BAD = {
    "positive": [NAN, INF, -INF, -1.0, 0.0, "x", True, None, 1j],
    "optional_positive": [NAN, INF, -1.0, 0.0, "x", True],
    "nonnegative": [NAN, INF, -1.0, -1e-12, "x", True, None],
    "negative": [NAN, -INF, 1.0, 0.0, "x", True, None],
    "probability": [NAN, INF, -1.0, 0.0, 1.0, 1.5, "x", True],
    "fraction": [NAN, -0.1, 1.5, "x", True],
    "boolean": ["no", "x", "False", 1.5, 1, 0, NAN, None],
    "integer": [NAN, INF, 1.5, "x", True, None, 0, -1],
    "integer0": [NAN, INF, 1.5, "x", True, -1],
    "optional_integer": [NAN, INF, 1.5, "x", True, 0],
    "integer2": [NAN, INF, 1.5, "x", True, 1],
    "tolerance": [NAN, INF, -1.0, 0.0, 1.0, "x", True],
    "threshold": [NAN, INF, -0.025, -1.0, "x", True],
    "vector": [NAN, "x", True, [1.0, NAN], [1.0, INF], [-1.0], [True, False], [1j, 1.0]],
    "priorities": [NAN, "x", True, [1.0], [1.0, NAN], [1.0, -1.0], [True, False], [1j, 1.0]],
    "row_parameter_positive": [NAN, INF, -1.0, 0.0, "x", True, [1.0, NAN]],
    "row_parameter_negative": [NAN, -INF, 1.0, 0.0, "x", True, [-1.0, NAN]],
}

#: constructor name -> {parameter: kind}
PARAMETERS = {
    "CorrectiveControl": {
        "input_dim": "integer",
        "gamma": "row_parameter_negative",
        "mu": "row_parameter_positive",
        "zeta_a": "row_parameter_positive",
        "zeta_b": "row_parameter_positive",
        "sampling_time": "optional_positive",
        "analytic": "boolean",
        "tolerance": "tolerance",
        "input_lower": "bound",
        "input_upper": "bound",
        "weights": "matrix",
    },
    "Projector": {
        "input_dim": "integer",
        "analytic": "boolean",
        "tolerance": "tolerance",
        "slack_weight": "positive",
        "lower": "bound",
        "upper": "bound",
        "weights": "matrix",
    },
    "AugmentedInvarianceControl": {
        "k0": "positive",
        "sampling_time": "positive",
        "sampled": "boolean",
        "gamma": "row_parameter_negative",
        "tolerance": "tolerance",
        "analytic": "boolean",
    },
    "SharedCorrectiveControl": {
        "n_agents": "integer",
        "input_dim": "integer",
        "gamma": "negative",
        "mu": "positive",
        "zeta_a": "positive",
        "zeta_b": "positive",
        "sampling_time": "optional_positive",
        "trap_handling": "boolean",
        "hold_communities": "boolean",
        "joint_fallback": "boolean",
        "threshold": "threshold",
        "input_limit": "optional_positive",
        "analytic": "boolean",
        "tolerance": "tolerance",
    },
    "PriorityWeights": {
        "task": "nonnegative",
        "nearly_active": "nonnegative",
        "external_force": "nonnegative",
        "joint_limits": "nonnegative",
        "manipulability": "nonnegative",
    },
    "SafetyFilter": {
        "sampled": "boolean",
        "record_time": "boolean",
        "p": "probability",
        "beta": "probability",
        "gamma": "negative",
        "mu": "positive",
        "zeta_a": "positive",
        "zeta_b": "positive",
        "tolerance": "tolerance",
        "analytic": "boolean",
        "input_lower": "bound",
        "input_upper": "bound",
    },
    "SafetyFilter(augmented)": {"k0": "positive", "gamma": "negative", "sampled": "boolean"},
    "SharedSafetyFilter": {
        "sampled": "boolean",
        "trap_handling": "boolean",
        "hold_communities": "boolean",
        "joint_fallback": "boolean",
        "cull": "boolean",
        "record_time": "boolean",
        "threshold": "threshold",
        "gamma": "negative",
        "mu": "positive",
        "zeta_a": "positive",
        "zeta_b": "positive",
        "input_limit": "optional_positive",
        "analytic": "boolean",
        "tolerance": "tolerance",
    },
    "SafeReach": {
        "hand": "boolean",
        "hand_radius": "positive",
        "push_force": "nonnegative",
        "max_force": "positive",
        "virtual_mass": "positive",
        "goal_margin": "nonnegative",
        "control_period": "optional_positive",
        "physics_substeps": "integer",
        "max_hand_speed": "optional_positive",
        "tracker_timeout": "optional_positive",
        "lunge_share": "fraction",
        "hand_speed": "pair",
        "goal_tolerance": "positive",
        "hold_steps": "integer",
        "success_bonus": "nonnegative",
        "effort_weight": "nonnegative",
        "hold_reward": "nonnegative",
    },
    "SafeReachTorque": {
        "control_period": "positive",
        "physics_substeps": "integer",
        "physics_timestep": "optional_positive",  # deprecated
        "frame_skip": "optional_integer",  # deprecated
        "torque_scale": "vector",
        "damping": "vector",
        "velocity_limit": "positive",
        "joint_margin": "nonnegative",
        "goal_margin": "nonnegative",
        "start_noise": "nonnegative",
        "effort_weight": "nonnegative",
        "goal_tolerance": "positive",
        "hold_steps": "integer",
        "success_bonus": "nonnegative",
    },
    "SafeCartPole": {
        "track_limit": "positive",
        "max_pole_velocity": "positive",
        "max_force": "positive",
        "control_period": "positive",
        "physics_substeps": "integer",
        "timestep": "optional_positive",  # deprecated
        "frame_skip": "optional_integer",  # deprecated
        "termination_angle": "positive",
        "target_range": "nonnegative",
        "track_gamma": "negative",
        "goal_tolerance": "positive",
        "hold_steps": "integer",
        "hold_reward": "nonnegative",
        "success_bonus": "nonnegative",
        "action_cost": "nonnegative",
    },
    "SafePointMass": {
        "obstacles": "integer0",
        "obstacle_radius": "positive",
        "obstacle_speed": "positive",
        "walls": "boolean",
        "arena": "pair",
        "robot_radius": "positive",
        "start": "pair",
        "goal": "pair",
        "goal_tolerance": "positive",
        "max_acceleration": "positive",
        "control_period": "positive",
        "hold_steps": "integer",
        "success_bonus": "nonnegative",
        "action_cost": "nonnegative",
    },
    "swarm_v0": {
        "n": "integer2",
        "priorities": "priorities",
        "start_noise": "nonnegative",
        "max_acceleration": "positive",
        "control_period": "positive",
        "max_cycles": "integer",
        "neighbours": "integer0",
        "goal_tolerance": "positive",
        "hold_steps": "integer",
        "success_bonus": "nonnegative",
        "action_cost": "nonnegative",
        "goal_scale": "positive",
    },
    "dual_arm_v0": {
        "priorities": "priorities",
        "human": "boolean",
        "push_force": "nonnegative",
        "max_force": "positive",
        "virtual_mass": "positive",
        "stiffness": "positive",
        "damping": "positive",
        "sphere_radius": "positive",
        "time_scale": "positive",
        "goal_period": "positive",
        "control_period": "positive",
        "physics_substeps": "optional_integer",
        "max_cycles": "optional_integer",
    },
    "TrackerFault": {"at": "integer0", "duration": "optional_integer"},
    "BallUncertainty": {"radius": "nonnegative", "dim": "integer"},
    "RadialUncertainty": {"r_max": "nonnegative", "alpha": "positive", "dim": "integer"},
    "BoxUncertainty": {"half_widths": "vector"},
    "Probabilistic": {"p": "probability"},
    "Scenario": {"p": "probability", "beta": "probability", "count": "optional_integer"},
}
BAD["bound"] = [NAN, "x", True, [1.0], [NAN, 1.0], [[1.0, 1.0]], [True, False]]
BAD["matrix"] = [NAN, "x", np.eye(3), [[1.0, NAN], [0.0, 1.0]], [[True, False], [False, True]]]
BAD["pair"] = [NAN, "x", True, (1.0,), (NAN, 1.0), (1.0, INF), ("x", 1.0)]


WRAPPERS = ("SafetyFilter", "SafetyFilter(augmented)", "SharedSafetyFilter")


@pytest.fixture(scope="module")
def envs():
    """One env of each kind to wrap (a wrapper's constructor changes nothing in its env)."""
    opened = {
        "reach": gym.make("safe_envs/SafeReach-v0"),
        "cart_pole": gym.make("safe_envs/SafeCartPole-v0"),
        "swarm": SwarmParallelEnv(scenario="random", n=3),
    }
    yield opened
    for env in opened.values():
        env.close()


def build(name: str, envs, **kwargs):
    """Construct ``name`` with ``kwargs`` (and whatever else it needs)."""
    if name == "CorrectiveControl":
        return CorrectiveControl(kwargs.pop("input_dim", 2), **kwargs)
    if name == "Projector":
        return Projector(kwargs.pop("input_dim", 2), **kwargs)
    if name == "AugmentedInvarianceControl":
        kwargs = {"k0": 10.0, "sampling_time": 0.01, **kwargs}
        return AugmentedInvarianceControl(2, **kwargs)
    if name == "SharedCorrectiveControl":
        return SharedCorrectiveControl(
            kwargs.pop("n_agents", 3), kwargs.pop("input_dim", 2), **kwargs
        )
    if name == "PriorityWeights":
        return PriorityWeights(**kwargs)
    if name == "SafetyFilter":
        return SafetyFilter(envs["reach"], **kwargs)
    if name == "SafetyFilter(augmented)":
        return SafetyFilter(envs["cart_pole"], method="augmented", **{"k0": 10.0, **kwargs})
    if name == "SharedSafetyFilter":
        return SharedSafetyFilter(envs["swarm"], **kwargs)
    if name == "TrackerFault":
        return TrackerFault(kind="freeze", **kwargs)
    if name == "BallUncertainty":
        return BallUncertainty(**{"radius": 0.1, "dim": 2, **kwargs})
    if name == "RadialUncertainty":
        return RadialUncertainty(**{"r_max": 0.1, "alpha": 2.0, **kwargs})
    if name in ("BoxUncertainty", "Probabilistic", "Scenario"):
        return {"BoxUncertainty": BoxUncertainty, "Probabilistic": Probabilistic}.get(
            name, Scenario
        )(**kwargs)
    constructor = {
        "SafeReach": SafeReachEnv,
        "SafeReachTorque": SafeReachTorqueEnv,
        "SafeCartPole": SafeCartPoleEnv,
        "SafePointMass": SafePointMassEnv,
        "swarm_v0": SwarmParallelEnv,
        "dual_arm_v0": DualArmParallelEnv,
    }[name]
    return constructor(**kwargs)


CASES = [
    pytest.param(name, parameter, value, id=f"{name}-{parameter}-{value!r}")
    for name, parameters in PARAMETERS.items()
    for parameter, kind in parameters.items()
    for value in BAD[kind]
]


@pytest.mark.parametrize("name, parameter, value", CASES)
def test_bad_parameter_is_refused_with_a_one_line_error_naming_it(envs, name, parameter, value):
    made = None
    try:
        with pytest.raises((ValueError, TypeError)) as caught:
            made = build(name, envs, **{parameter: value})
    finally:
        if made is not None and name not in WRAPPERS and hasattr(made, "close"):
            made.close()
    message = str(caught.value)
    assert parameter in message, message
    assert "\n" not in message, message


GOOD = [
    ("SafeCartPole", {"frame_skip": 2.0}),  # an integral float is an integer
    ("SafeCartPole", {"frame_skip": np.int64(2), "max_force": np.float32(5.0)}),
    ("SafePointMass", {"walls": np.bool_(True), "obstacles": 1}),
    ("SharedCorrectiveControl", {"threshold": 0.0, "trap_handling": False}),
    ("SafetyFilter", {"p": 0.99, "beta": 1e-3, "sampled": False}),
    ("SafetyFilter", {"gamma": {"workspace": -2.0, "hand": -3.0}}),
    ("Projector", {"lower": [-1.0, -INF], "upper": [INF, 2.0], "tolerance": 1e-6}),
]


@pytest.mark.parametrize("name, kwargs", GOOD, ids=[f"{n}-{sorted(k)}" for n, k in GOOD])
def test_good_parameters_still_pass(envs, name, kwargs):
    made = build(name, envs, **kwargs)
    if name in ("SafeCartPole", "SafePointMass"):
        made.close()


def test_the_issue_cases(envs):
    """The review's reproductions, each refused at construction."""
    reach, swarm = envs["reach"], envs["swarm"]
    for kwargs, words in (
        ({"tolerance": NAN}, "tolerance must be finite"),
        ({"tolerance": -1.0}, "tolerance must be a finite positive number"),
        ({"sampled": "no"}, "sampled must be True or False"),
        ({"record_time": "x"}, "record_time must be True or False"),
        ({"p": 1.5}, "p must be a probability in (0, 1)"),  # an env with exact constraints
    ):
        with pytest.raises((ValueError, TypeError), match=f"^{re.escape(words)}"):
            SafetyFilter(reach, **kwargs)
    with pytest.raises(ValueError, match=r"priority_weights names \['agent_0'\]"):
        SharedSafetyFilter(swarm, priority_weights={"agent_0": 2.0, "task": 1.0})
    with pytest.raises(ValueError, match="has no such criterion"):
        SharedSafetyFilter(swarm, priority_weights={"task": 1.0, "manipulability": 0.4})
    with pytest.raises(ValueError, match=r"threshold is the margin \|Phi_th\| >= 0"):
        SharedSafetyFilter(swarm, threshold=-0.05)
    with pytest.raises(ValueError, match="names groups \\['hnad'\\]"):
        SafetyFilter(reach, gamma={"workspace": -1.0, "hand": -1.0, "hnad": -1.0})


@pytest.mark.parametrize(
    "function, value, error",
    [
        (check.positive, math.nan, ValueError),
        (check.positive, True, TypeError),
        (check.boolean, "no", TypeError),
        (check.boolean, 1, TypeError),
        (check.integer, 2.5, ValueError),
        (check.integer, False, TypeError),
        (check.probability, 1.0, ValueError),
        (check.fraction, 1.01, ValueError),
        (check.negative, 0.0, ValueError),
        (check.nearly_active_threshold, -0.025, ValueError),
    ],
)
def test_validation_helpers(function, value, error):
    with pytest.raises(error, match=r"^param"):
        function(value, "param")
