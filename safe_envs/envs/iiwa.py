"""The KUKA LBR iiwa 7-DoF arm of ``pybullet_data`` (``kuka_iiwa/model.urdf``).

One class owns the body and answers in world-frame SI units: joint state, end-effector
position and velocity, the dynamics M(q), C(q, q') q' + g(q) and the Jacobian from PyBullet's
own model (so a filter's model matches the simulator), inverse kinematics, and the two ways
of driving the joints (position control, torques).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet

from .simulation import Simulation

#: joint angles [rad] of a comfortable elbow-up pose in front of the base
REST_POSE = np.array([0.0, 0.55, 0.0, -1.5, 0.0, 1.1, 0.0])


class IiwaArm:
    """The arm in ``sim`` with its base at the world origin.

    Args:
        sim: the env's simulation.
        torque_control: switch the joint motors off so :meth:`apply_torques` drives the arm;
            link and joint damping are removed so PyBullet's dynamics are M q'' + C q' + g = tau.
    """

    URDF = "kuka_iiwa/model.urdf"
    EE_LINK = 6  # lbr_iiwa_link_7: the flange

    def __init__(self, sim: Simulation, torque_control: bool = False) -> None:
        self.sim = sim
        self.client = sim.client
        self.body = sim.load_urdf(self.URDF, fixed_base=True)
        self.joints = list(range(self.client.getNumJoints(self.body)))
        self.dof = len(self.joints)
        info = [self.client.getJointInfo(self.body, j) for j in self.joints]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.max_force = np.array([i[10] for i in info])
        self.torque_control = torque_control
        if torque_control:
            for j in self.joints:
                self.client.changeDynamics(
                    self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0
                )
            self.client.changeDynamics(self.body, -1, linearDamping=0.0, angularDamping=0.0)
            self.client.setJointMotorControlArray(
                self.body, self.joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * self.dof
            )
        self._zeros = [0.0] * self.dof
        self._ranges = (self.upper - self.lower).tolist()

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray, dq: np.ndarray | None = None) -> None:
        dq = np.zeros(self.dof) if dq is None else dq
        for j, (angle, rate) in enumerate(zip(q, dq, strict=True)):
            self.client.resetJointState(self.body, j, float(angle), float(rate))

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """q [rad], q' [rad/s]."""
        states = self.client.getJointStates(self.body, self.joints)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def end_effector(self) -> tuple[np.ndarray, np.ndarray]:
        """Flange position [m] (:meth:`flange_position`) and velocity J(q) q' [m/s]."""
        q, dq = self.joint_state()
        return self.flange_position(), self.jacobian(q) @ dq

    # ------------------------------------------------------------------ model
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) (2.4)."""
        return np.array(self.client.calculateMassMatrix(self.body, q.tolist()))

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, q') q' + g(q): the inverse dynamics at zero joint acceleration."""
        return np.array(
            self.client.calculateInverseDynamics(self.body, q.tolist(), dq.tolist(), self._zeros)
        )

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q)."""
        return np.array(
            self.client.calculateInverseDynamics(self.body, q.tolist(), self._zeros, self._zeros)
        )

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Translational Jacobian J(q) of the flange, (3, 7) (2.22)."""
        linear, _ = self.client.calculateJacobian(
            self.body, self.EE_LINK, [0.0, 0.0, 0.0], q.tolist(), self._zeros, self._zeros
        )
        return np.array(linear)

    def jacobian_rate_times_velocity(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """J'(q, q') q', the flange acceleration at zero joint acceleration.

        J' = dJ/dq [q'], taken as a central difference of :meth:`jacobian` along q' (step
        1e-4 rad per rad/s; the error is O(1e-8) relative).
        """
        eps = 1e-4
        jp = self.jacobian(q + eps * dq)
        jm = self.jacobian(q - eps * dq)
        return ((jp - jm) / (2.0 * eps)) @ dq

    # ------------------------------------------------------------------ actuation
    def inverse_kinematics(self, target: np.ndarray, rest: np.ndarray = REST_POSE) -> np.ndarray:
        """Joint angles that put the flange at ``target`` (null space pulled to ``rest``)."""
        q = self.client.calculateInverseKinematics(
            self.body,
            self.EE_LINK,
            target.tolist(),
            lowerLimits=self.lower.tolist(),
            upperLimits=self.upper.tolist(),
            jointRanges=self._ranges,
            restPoses=rest.tolist(),
            maxNumIterations=20,
            residualThreshold=1e-5,
        )
        return np.array(q)

    def solve_pose(self, target: np.ndarray, seed: np.ndarray, passes: int = 30) -> np.ndarray:
        """Joint angles that put the flange at ``target``, starting from ``seed`` (the arm is
        left there). PyBullet's IK is one damped least-squares pass per call."""
        q = seed
        for _ in range(passes):
            self.reset(q)
            q = self.inverse_kinematics(target)
        self.reset(q)
        return q

    def position_control(
        self, q_target: np.ndarray, dq_target: np.ndarray | None = None, gain: float = 1.0
    ) -> None:
        """PD joint position control toward ``q_target`` (with velocity feedforward
        ``dq_target``), the position-controlled arm of Fig. 3.11."""
        kwargs = {} if dq_target is None else {"targetVelocities": dq_target.tolist()}
        self.client.setJointMotorControlArray(
            self.body,
            self.joints,
            pybullet.POSITION_CONTROL,
            targetPositions=q_target.tolist(),
            forces=self.max_force.tolist(),
            positionGains=[gain] * self.dof,
            velocityGains=[1.0] * self.dof,
            **kwargs,
        )

    def apply_torques(self, tau: np.ndarray) -> None:
        self.client.setJointMotorControlArray(
            self.body, self.joints, pybullet.TORQUE_CONTROL, forces=tau.tolist()
        )

    def push(self, force: np.ndarray) -> None:
        """An external force [N] on the flange, world frame, for the next physics step."""
        self.client.applyExternalForce(
            self.body,
            self.EE_LINK,
            force.tolist(),
            self.flange_position().tolist(),
            pybullet.WORLD_FRAME,
        )

    # ------------------------------------------------------------------ exact flange point
    def flange_position(self) -> np.ndarray:
        """Flange origin [m] in the world frame at the current state, in double precision.

        The point whose Jacobian :meth:`jacobian` returns (the link frame origin of
        ``EE_LINK``). ``getLinkState``'s link-frame entry holds it in single precision only
        (steps of ~3e-8 m) and its velocity entry is that of the link's centre of mass, 2 cm
        further out. The centre of mass and its orientation come back in double precision, so
        the flange is recovered from them and the link's inertial offset; its velocity is
        ``jacobian(q) @ dq``. (Link states read without ``computeForwardKinematics`` lag one
        physics step behind after ``stepSimulation``.)
        """
        offset = getattr(self, "_flange_offset", None)
        if offset is None:
            info = self.client.getDynamicsInfo(self.body, self.EE_LINK)
            # Link frame -> inertial frame: position info[3], orientation info[4].
            offset = _rotation(info[4]).T @ np.asarray(info[3], dtype=float)
            self._flange_offset = offset
        # computeForwardKinematics: without it the link state lags one physics step behind.
        state = self.client.getLinkState(self.body, self.EE_LINK, computeForwardKinematics=1)
        com, orientation = np.asarray(state[0], dtype=float), state[1]
        return com - _rotation(orientation) @ offset


def _rotation(quaternion: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w), in double precision."""
    x, y, z, w = (float(c) for c in quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
