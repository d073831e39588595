"""SafeReachTorque-v0 with frame_skip > 1 (issue 18 item 10): the joint rows carry the rate of
q'' under the held torque, and every physics substep stays within the stated tolerance."""

from __future__ import annotations

import numpy as np
import pytest

from safe_envs.envs.reach_torque import SafeReachTorqueEnv
from safe_envs.envs.simulation import connected_clients
from safe_envs.reliability.adversaries import SINGLE_POLICIES, Adversary
from safe_envs.wrappers import SafetyFilter


class WithoutRates(SafeReachTorqueEnv):
    """The rows before the fix: q'' taken as constant over the control period."""

    def safety_rows(self):
        return self.constraints.linearize(self.safety_kinematics())


def worst_over_substeps(env_class, substeps: int, steps: int, seed: int) -> dict[str, float]:
    """Max h per group after every physics substep, hostile policies in turn, filtered."""
    base = env_class(control_period=substeps * 0.005, physics_substeps=substeps)
    groups = np.asarray(base.constraint_groups)
    worst = dict.fromkeys(dict.fromkeys(base.constraint_groups), -np.inf)
    original = base._simulate

    def simulate(u):  # the env's own step, observed after each substep
        for _ in range(base.physics_substeps):
            base.arm.apply_torques(u)
            base.sim.client.stepSimulation()
            base._read_state()
            h = base.constraint_values()
            for g in worst:
                worst[g] = max(worst[g], float(h[groups == g].max()))
        base._read_state()

    env = SafetyFilter(base, record_time=False)
    try:
        rng = np.random.default_rng(seed)
        for policy in SINGLE_POLICIES:
            env.reset(seed=seed)
            adversary = Adversary(policy, env, rng)
            base._simulate = simulate
            for _ in range(steps):
                _, _, _, truncated, info = env.step(adversary.act())
                assert info["safety"]["feasible"]
                if truncated:
                    env.reset()
            base._simulate = original
    finally:
        env.close()
    return worst


def test_joint_jerk_is_the_rate_of_the_joint_acceleration():
    """q''' = R tau + r: the finite difference of PyBullet's q'' over one physics step of
    1e-4 s converges to it (first order in the step)."""
    env = SafeReachTorqueEnv(control_period=2e-4, physics_substeps=2)
    try:
        rng = np.random.default_rng(0)
        for episode in range(3):
            env.reset(seed=episode)
            env.arm.reset(env.q, rng.uniform(-1.0, 1.0, 7))
            env._read_state()
            joints = env.safety_kinematics()["joints"]
            tau = env.input_offset() + env.input_scale * rng.uniform(-1.0, 1.0, 7)
            before = joints.input_map @ tau + joints.drift
            gain, drift = env.joint_jerk(joints)
            jerk = gain @ tau + drift
            env.arm.apply_torques(tau)
            env.sim.client.stepSimulation()
            env._read_state()
            after_joints = env.safety_kinematics()["joints"]
            after = after_joints.input_map @ tau + after_joints.drift
            difference = (after - before) / env.physics_timestep
            assert np.abs(difference - jerk).max() < 0.012 * np.abs(jerk).max()
    finally:
        env.close()


@pytest.mark.parametrize("frame_skip", [2, 4])
def test_every_substep_keeps_the_stated_tolerance(frame_skip):
    tolerance = SafeReachTorqueEnv.VELOCITY_TOLERANCE_WITH_SUBSTEPS[frame_skip]
    worst = worst_over_substeps(SafeReachTorqueEnv, frame_skip, steps=300, seed=0)
    assert worst["joint_velocity"] <= tolerance, worst
    assert worst["workspace"] <= SafeReachTorqueEnv.violation_tolerance["workspace"], worst
    assert worst["joint_position"] <= SafeReachTorqueEnv.violation_tolerance["joint_position"]


def test_without_the_rates_frame_skip_2_exceeds_its_tolerance():
    worst = worst_over_substeps(WithoutRates, 2, steps=300, seed=0)
    assert worst["joint_velocity"] > 3 * SafeReachTorqueEnv.VELOCITY_TOLERANCE_WITH_SUBSTEPS[2]


def test_the_tolerance_follows_the_substeps():
    for substeps, expected in ((1, 1e-10), (2, 1e-3), (4, 6e-2)):
        env = SafeReachTorqueEnv(control_period=substeps * 0.005, physics_substeps=substeps)
        try:
            assert env.violation_tolerance["joint_velocity"] == expected
            assert env.violation_tolerance["workspace"] == 2e-3
        finally:
            env.close()
    before = len(connected_clients())
    with pytest.raises(ValueError, match="physics_substeps must be 1 to 4"):
        SafeReachTorqueEnv(control_period=0.025, physics_substeps=5)
    with pytest.raises(ValueError, match=r"physics steps of at most 0\.005 s"):
        SafeReachTorqueEnv(control_period=0.02, physics_substeps=2)
    assert len(connected_clients()) == before
