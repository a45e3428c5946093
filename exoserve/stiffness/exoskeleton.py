"""The two-armed exoskeleton: per arm, the Pinocchio chain and the antagonistic joints.

This module ties :mod:`exoserve.model.robot` (kinematics, gravity) to :mod:`exoserve.model.joint`
(muscles) and :mod:`exoserve.stiffness.compliance` (stiffness chain). Build one :class:`Exoskeleton` per
process (or per thread: the Pinocchio ``Data`` inside is reused by every call).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from exoserve.errors import InputError, OutOfJointLimits, UnknownArm
from exoserve.model.config import ExoConfig, WearerConfig, load_config
from exoserve.model.joint import RANGE_TOLERANCE, AntagonisticJoints, floats
from exoserve.model.robot import Chain, Kinematics, RobotModel, load_stiffness
from exoserve.model.urdf_builder import ARMS, build_urdf, hand_frame, joint_names
from exoserve.model.wearer import resolve_wearer
from exoserve.stiffness.compliance import (
    Ellipsoid,
    cartesian_compliance,
    ellipsoid_from_compliance,
    stiffness_from_ellipsoid,
)
from exoserve.stiffness.joint_space import STIFFNESS_MODELS, joint_space_state


class StiffnessState(NamedTuple):
    """The forward model at given pressures (docs/model.md §3-5b).

    Attributes:
        joint_torque: (4,) Q = r (Fb - Fa) [N m].
        joint_stiffness: (4,) Kq [N m/rad].
        cartesian_compliance: (3, 3) Bc = J K^-1 J^T [m/N]; None when unstable.
        cartesian_stiffness: (3, 3) Kc [N/m]; None when unstable.
        ellipsoid: principal stiffnesses [N/m] and unit axes of Kc; None when unstable.
        stiffness_model: ``full`` (K = diag(Kq) + H) or ``joints`` (H = 0).
        joint_space_stiffness: (4, 4) K [N m/rad].
        gravity_stiffness: (4, 4) dG/dq [N m/rad] (zero in ``joints``).
        load_stiffness: (4, 4) d(J^T F_hand)/dq [N m/rad] (zero in ``joints``).
        min_eigenvalue: smallest eigenvalue of K [N m/rad].
        stable: K is positive definite.
    """

    joint_torque: np.ndarray
    joint_stiffness: np.ndarray
    cartesian_compliance: np.ndarray | None
    cartesian_stiffness: np.ndarray | None
    ellipsoid: Ellipsoid | None
    stiffness_model: str = "joints"
    joint_space_stiffness: np.ndarray | None = None
    gravity_stiffness: np.ndarray | None = None
    load_stiffness: np.ndarray | None = None
    min_eigenvalue: float | None = None
    stable: bool = True


class Arm:
    """One arm: its chain (X, J, G) and its antagonistic joints."""

    def __init__(
        self, name: str, chain: Chain, joints: AntagonisticJoints, dynamics: Chain | None = None
    ) -> None:
        self.name = name
        self.chain = chain
        # the whole arm's inertia (M(q), RNEA, ABA): the chain itself unless a wearer's weight is
        # only partly carried (support < 1), when the chain's gravity holds that share only
        self.dynamics = chain if dynamics is None else dynamics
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

    def stiffness(
        self,
        q: np.ndarray | list[float],
        pressure_a: np.ndarray | list[float],
        pressure_b: np.ndarray | list[float],
        hand_force: np.ndarray | None = None,
        stiffness_model: str = "full",
    ) -> StiffnessState:
        """Forward model at angles q [rad] (within the actuation range), pressures [kPa] and the
        force the device applies to the hand [N] (the load term; default none).

        ``full``: K = diag(Kq) + dG/dq + d(J^T F)/dq, what the hand feels; ``joints``: the
        paper's K = diag(Kq). Where K is not positive definite the state is unstable and has
        no Cartesian compliance, stiffness or ellipsoid.
        """
        if stiffness_model not in STIFFNESS_MODELS:
            raise InputError(
                f"stiffness_model must be one of {list(STIFFNESS_MODELS)}, got {stiffness_model!r}"
            )
        ql = self.joints.check_angles(q)
        pa = self.joints.check_pressures(pressure_a, "pressure_a")
        pb = self.joints.check_pressures(pressure_b, "pressure_b")
        fused = [
            j.torque_and_stiffness(qi, a, b)
            for j, qi, a, b in zip(self.joints.joints, ql, pa, pb, strict=True)
        ]
        torque = np.array([t for t, _ in fused])
        kq = np.array([k for _, k in fused])
        if stiffness_model == "joints":
            jacobian = self.chain.kinematics(np.array(ql)).jacobian
            bc = cartesian_compliance(jacobian, 1.0 / kq)
            ell = ellipsoid_from_compliance(bc)
            zero = np.zeros((self.joints.h, self.joints.h))
            return StiffnessState(
                joint_torque=torque,
                joint_stiffness=kq,
                cartesian_compliance=bc,
                cartesian_stiffness=stiffness_from_ellipsoid(ell),
                ellipsoid=ell,
                stiffness_model="joints",
                joint_space_stiffness=np.diag(kq),
                gravity_stiffness=zero,
                load_stiffness=zero,
                min_eigenvalue=float(kq.min()),
                stable=True,
            )
        statics = self.chain.statics(np.array(ql))
        jacobian = statics.kinematics.jacobian
        load = load_stiffness(jacobian, statics.axes, hand_force)
        h = statics.gravity_stiffness + load
        state = joint_space_state(jacobian, kq, h)
        if state.compliance is None:
            return StiffnessState(
                joint_torque=torque,
                joint_stiffness=kq,
                cartesian_compliance=None,
                cartesian_stiffness=None,
                ellipsoid=None,
                stiffness_model="full",
                joint_space_stiffness=state.stiffness,
                gravity_stiffness=statics.gravity_stiffness,
                load_stiffness=load,
                min_eigenvalue=state.min_eigenvalue,
                stable=False,
            )
        ell = ellipsoid_from_compliance(state.compliance)
        return StiffnessState(
            joint_torque=torque,
            joint_stiffness=kq,
            cartesian_compliance=state.compliance,
            cartesian_stiffness=stiffness_from_ellipsoid(ell),
            ellipsoid=ell,
            stiffness_model="full",
            joint_space_stiffness=state.stiffness,
            gravity_stiffness=statics.gravity_stiffness,
            load_stiffness=load,
            min_eigenvalue=state.min_eigenvalue,
            stable=True,
        )


class Exoskeleton:
    """The exoskeleton built from a parameter set: ``arms["right"]``, ``arms["left"]``.

    With a ``wearer`` (:class:`~exoserve.model.config.WearerConfig`, see
    :mod:`exoserve.model.wearer`) both arms carry the wearer's segments. Each arm's ``chain``
    (what the planner and the forward model use: X, J, G(q), dG/dq) holds ``support`` of the
    segments' weight; each arm's ``dynamics`` chain (M(q), RNEA, ABA) the whole arm. With
    ``support`` 1 they are one chain; with ``support`` 0 the chain is the empty exo's exactly.
    Building one costs a few milliseconds (two URDF parses when 0 < support < 1): build it once
    per wearer and keep it (:class:`exoserve.api.service.Service` caches them).

    Raises:
        InputError: a wearer whose cuff is off its link, or a parameter file without
            ``[wearer]`` tables.
    """

    def __init__(self, config: ExoConfig, wearer: WearerConfig | None = None) -> None:
        self.config = config
        self.wearer = wearer
        support = 0.0 if wearer is None else wearer.support
        self.urdf = build_urdf(config, wearer, support)
        self.robot = RobotModel.from_urdf_string(self.urdf, gravity=config.robot.gravity)
        if wearer is None or support == 1.0:
            self.dynamics_robot = self.robot
        else:
            full = build_urdf(config, wearer, 1.0)
            self.dynamics_robot = RobotModel.from_urdf_string(full, gravity=config.robot.gravity)
        self.arms: dict[str, Arm] = {}
        for arm in ARMS:
            names = joint_names(config, arm)
            chain = self.robot.chain(names, hand_frame(arm))
            dynamics = None
            if self.dynamics_robot is not self.robot:
                dynamics = self.dynamics_robot.chain(names, hand_frame(arm))
            self.arms[arm] = Arm(arm, chain, AntagonisticJoints.from_config(config, names), dynamics)

    @classmethod
    def default(cls) -> Exoskeleton:
        """The exoskeleton of the packaged default parameters."""
        return cls(load_config())

    @classmethod
    def with_wearer(cls, config: ExoConfig, wearer: str | WearerConfig | None) -> Exoskeleton:
        """The exoskeleton with a wearer named by profile (``none``: the empty exo), given, or
        None for the parameter file's ``[wearer] default``
        (:func:`~exoserve.model.wearer.resolve_wearer`).

        Raises:
            InputError: an unknown profile or a cuff off its link."""
        return cls(config, resolve_wearer(config, wearer))

    @property
    def name(self) -> str:
        return self.config.robot.name

    def arm(self, name: str) -> Arm:
        try:
            return self.arms[name]
        except KeyError:
            raise UnknownArm(name, list(self.arms)) from None
