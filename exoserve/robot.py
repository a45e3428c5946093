"""Robot model on Pinocchio: hand position, Jacobian and gravity torques of a kinematic chain.

This is the only module that imports Pinocchio. It works for any fixed-base URDF: a
:class:`RobotModel` loads the file once; :meth:`RobotModel.chain` builds, once, a reduced model
that keeps only the chain's joints (the others locked at a reference configuration) with its
own ``pinocchio.Data``, so that a per-point query is three Pinocchio calls on an ``nq``-vector.

Conventions (model.md §1): positions in metres in the base frame; the Jacobian is the 3 x nq
block of translational rows of the frame Jacobian in ``LOCAL_WORLD_ALIGNED`` [m/rad];
gravity torques G(q) [N m] are those that hold the chain still (``computeGeneralizedGravity``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from exoserve.errors import FrameNotFound, InputError, ShapeError

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Kinematics(NamedTuple):
    """Kinematic quantities of a chain at one configuration.

    Attributes:
        position: (3,) hand position X in the base frame [m].
        jacobian: (3, nq) translational Jacobian dX/dq, LOCAL_WORLD_ALIGNED [m/rad].
        gravity: (nq,) joint torques holding the chain against gravity [N m].
    """

    position: np.ndarray
    jacobian: np.ndarray
    gravity: np.ndarray


class RobotModel:
    """A fixed-base robot loaded from URDF text or a file, built once."""

    def __init__(self, model: pin.Model, source: str = "<urdf>") -> None:
        self.model = model
        self.source = source

    @classmethod
    def from_urdf_string(cls, xml: str, gravity: float | None = None) -> RobotModel:
        """Load a URDF document; ``gravity`` [m/s^2] overrides Pinocchio's 9.81 along -z."""
        try:
            model = pin.buildModelFromXML(xml)
        except (RuntimeError, ValueError) as exc:
            raise InputError(f"cannot parse URDF: {exc}") from None
        if gravity is not None:
            model.gravity.linear = np.array([0.0, 0.0, -float(gravity)])
        return cls(model)

    @classmethod
    def from_urdf_file(cls, path: str | Path, gravity: float | None = None) -> RobotModel:
        """Load a URDF file (meshes are not needed: only kinematics and inertias are read)."""
        robot = cls.from_urdf_string(Path(path).read_text("utf-8"), gravity)
        robot.source = str(path)
        return robot

    @property
    def name(self) -> str:
        return str(self.model.name)

    @property
    def joint_names(self) -> list[str]:
        """Names of the actuated joints, in configuration order (the 'universe' excluded)."""
        return [str(n) for n in self.model.names[1:]]

    @property
    def frame_names(self) -> list[str]:
        return [str(f.name) for f in self.model.frames]

    def neutral(self) -> np.ndarray:
        return np.asarray(pin.neutral(self.model))

    def chain(
        self,
        joints: Sequence[str] | None,
        frame: str,
        reference: np.ndarray | None = None,
    ) -> Chain:
        """A serial chain ending at ``frame`` driven by ``joints`` (default: all joints).

        Joints not listed are locked at ``reference`` (default: the neutral configuration).
        Only 1-DoF joints (revolute, prismatic) are supported in the chain.
        """
        model = self.model
        if not model.existFrame(frame):
            raise FrameNotFound(frame, self.frame_names)
        names = self.joint_names if joints is None else list(joints)
        unknown = [n for n in names if not model.existJointName(n)]
        if unknown:
            raise InputError(f"joints {unknown} not in the model; joints: {self.joint_names}")
        keep = {model.getJointId(n) for n in names}
        for jid in keep:
            if model.joints[jid].nq != 1 or model.joints[jid].nv != 1:
                raise InputError(f"joint {model.names[jid]!r} is not a 1-DoF joint")
        lock = [jid for jid in range(1, model.njoints) if jid not in keep]
        q_ref = self.neutral() if reference is None else np.asarray(reference, dtype=float)
        if q_ref.shape != (model.nq,):
            raise ShapeError(f"reference configuration must have {model.nq} entries")
        reduced = pin.buildReducedModel(model, lock, q_ref) if lock else model.copy()
        reduced.gravity = model.gravity
        # Reorder to the order the caller listed the joints in.
        order = [reduced.getJointId(n) - 1 for n in names]
        return Chain(reduced, frame, names, np.array(order, dtype=np.intp))


@dataclass(eq=False)
class Chain:
    """A chain's reduced Pinocchio model and its one ``Data``: X, J and G at a configuration.

    ``q`` is given in the order of :attr:`joint_names` [rad for revolute joints]. Not
    thread-safe: the ``Data`` is reused by every call (give each thread its own chain).
    """

    model: pin.Model
    frame: str
    joint_names: list[str]
    order: np.ndarray  # caller's joint i -> index in the reduced model's q

    def __post_init__(self) -> None:
        self.data = self.model.createData()
        self.frame_id = self.model.getFrameId(self.frame)
        self.nq = len(self.joint_names)
        self._identity = bool(np.all(self.order == np.arange(self.nq)))
        self._q = np.zeros(self.model.nq)
        lower = np.asarray(self.model.lowerPositionLimit)[self.order]
        upper = np.asarray(self.model.upperPositionLimit)[self.order]
        self.lower, self.upper = lower, upper

    def _model_q(self, q: np.ndarray) -> np.ndarray:
        if self._identity:
            return q
        self._q[self.order] = q
        return self._q

    def kinematics(self, q: np.ndarray) -> Kinematics:
        """Hand position [m], translational Jacobian [m/rad] and gravity torques [N m] at q."""
        model, data = self.model, self.data
        mq = self._model_q(q)
        pin.computeJointJacobians(model, data, mq)  # includes the forward kinematics
        pin.updateFramePlacement(model, data, self.frame_id)
        jac = pin.getFrameJacobian(model, data, self.frame_id, _LWA)[:3]
        position = data.oMf[self.frame_id].translation.copy()
        gravity = pin.computeGeneralizedGravity(model, data, mq)
        if not self._identity:
            jac = jac[:, self.order]
            gravity = gravity[self.order]
        return Kinematics(position, np.ascontiguousarray(jac), np.array(gravity))

    def position(self, q: np.ndarray) -> np.ndarray:
        """Hand position X(q) in the base frame [m]."""
        pin.framesForwardKinematics(self.model, self.data, self._model_q(q))
        return self.data.oMf[self.frame_id].translation.copy()

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """(nq + 1, 3) positions [m] of each chain joint's origin, then of the end frame."""
        pin.framesForwardKinematics(self.model, self.data, self._model_q(q))
        ids = [self.model.getJointId(n) for n in self.joint_names]
        pts = [self.data.oMi[i].translation.copy() for i in ids]
        pts.append(self.data.oMf[self.frame_id].translation.copy())
        return np.array(pts)
