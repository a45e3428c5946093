"""The two-armed exoskeleton: per arm, the Pinocchio chain and the antagonistic joints.

This module ties :mod:`exoserve.robot` (kinematics, gravity) to :mod:`exoserve.joint`
(muscles) and :mod:`exoserve.compliance` (stiffness chain). Build one :class:`Exoskeleton` per
process (or per thread: the Pinocchio ``Data`` inside is reused by every call).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from exoserve.compliance import (
    Ellipsoid,
    cartesian_compliance,
    ellipsoid_from_compliance,
    stiffness_from_ellipsoid,
)
from exoserve.config import ExoConfig, load_config
from exoserve.errors import OutOfJointLimits, UnknownArm
from exoserve.joint import RANGE_TOLERANCE, AntagonisticJoints, floats
from exoserve.robot import Chain, Kinematics, RobotModel
from exoserve.urdf_builder import ARMS, build_urdf, hand_frame, joint_names


class StiffnessState(NamedTuple):
    """The forward model at given pressures (model.md §3-5).

    Attributes:
        joint_torque: (4,) Q = r (Fb - Fa) [N m].
        joint_stiffness: (4,) Kq [N m/rad].
        cartesian_compliance: (3, 3) Bc [m/N].
        cartesian_stiffness: (3, 3) Kc [N/m].
        ellipsoid: principal stiffnesses [N/m] and unit axes of Kc.
    """

    joint_torque: np.ndarray
    joint_stiffness: np.ndarray
    cartesian_compliance: np.ndarray
    cartesian_stiffness: np.ndarray
    ellipsoid: Ellipsoid


class Arm:
    """One arm: its chain (X, J, G) and its antagonistic joints."""

    def __init__(self, name: str, chain: Chain, joints: AntagonisticJoints) -> None:
        self.name = name
        self.chain = chain
        self.joints = joints
        self.joint_names = chain.joint_names
        self.hand_frame = chain.frame
        self._lower = chain.lower.tolist()
        self._upper = chain.upper.tolist()

    def check_limits(self, q) -> np.ndarray:
        """q [rad] as an array, checked against shape, finiteness and the URDF joint limits."""
        values = floats(q, self.joints.h, "q", "joint angles")
        for i, (v, lo, hi) in enumerate(zip(values, self._lower, self._upper, strict=True)):
            if v < lo - RANGE_TOLERANCE or v > hi + RANGE_TOLERANCE:
                raise OutOfJointLimits(self.joint_names[i], i, v, lo, hi)
        return np.array(values)

    def kinematics(self, q: np.ndarray) -> Kinematics:
        """Hand position [m], Jacobian [m/rad], gravity torques [N m] at q [rad] (joint limits)."""
        return self.chain.kinematics(self.check_limits(q))

    def stiffness(self, q: np.ndarray, pressure_a: np.ndarray, pressure_b: np.ndarray) -> StiffnessState:
        """Forward model at angles q [rad] (within the actuation range) and pressures [kPa]."""
        q = self.joints.check_angles(q)
        pa = self.joints.check_pressures(pressure_a, "pressure_a")
        pb = self.joints.check_pressures(pressure_b, "pressure_b")
        jacobian = self.chain.kinematics(np.array(q)).jacobian
        fused = [
            j.torque_and_stiffness(qi, a, b)
            for j, qi, a, b in zip(self.joints.joints, q, pa, pb, strict=True)
        ]
        torque = np.array([t for t, _ in fused])
        kq = np.array([k for _, k in fused])
        bc = cartesian_compliance(jacobian, 1.0 / kq)
        ell = ellipsoid_from_compliance(bc)
        kc = stiffness_from_ellipsoid(ell)
        return StiffnessState(torque, kq, bc, kc, ell)


class Exoskeleton:
    """The exoskeleton built from a parameter set: ``arms["right"]``, ``arms["left"]``."""

    def __init__(self, config: ExoConfig) -> None:
        self.config = config
        self.urdf = build_urdf(config)
        self.robot = RobotModel.from_urdf_string(self.urdf, gravity=config.robot.gravity)
        self.arms: dict[str, Arm] = {}
        for arm in ARMS:
            names = joint_names(config, arm)
            chain = self.robot.chain(names, hand_frame(arm))
            self.arms[arm] = Arm(arm, chain, AntagonisticJoints.from_config(config, names))

    @classmethod
    def default(cls) -> Exoskeleton:
        """The exoskeleton of the packaged default parameters."""
        return cls(load_config())

    @property
    def name(self) -> str:
        return self.config.robot.name

    def arm(self, name: str) -> Arm:
        try:
            return self.arms[name]
        except KeyError:
            raise UnknownArm(name, list(self.arms)) from None
