"""Robot model on Pinocchio: hand position, Jacobian and gravity torques of a kinematic chain.

This is the only module that imports Pinocchio. It works for any fixed-base URDF: a
:class:`RobotModel` loads the file once; :meth:`RobotModel.chain` builds, once, a reduced model
that keeps only the chain's joints (the others locked at a reference configuration) with its
own ``pinocchio.Data``, so that a per-point query is three Pinocchio calls on an ``nq``-vector.

Conventions (docs/model.md §1): positions in metres in the base frame; the Jacobian is the
3 x nq block of translational rows of the frame Jacobian in ``LOCAL_WORLD_ALIGNED`` [m/rad];
gravity torques G(q) [N m] are those that hold the chain still (``computeGeneralizedGravity``).

For the stiffness the hand feels (docs/model.md §5b), :meth:`Chain.statics` also gives the
Hessians of the two potentials at q: gravity's, :math:`\\partial G/\\partial q`
(``computeGeneralizedGravityDerivatives``), and that of a constant force F applied at the hand,
:math:`\\partial (J(q)^T F)/\\partial q`. Pinocchio's ``computeStaticTorqueDerivatives`` holds
external forces fixed in the *joint* frames (a follower load, whose derivative is not
symmetric), so the dead-load term is computed here from the frame Jacobian: for joints a <= b in
chain order, :math:`\\partial j_b/\\partial q_a = \\partial j_a/\\partial q_b = \\omega_a \times j_b`
(:math:`\\omega` the joint axes, zero for prismatic joints, j the translational columns), so
:math:`H_F[a, b] = F \\cdot (\\omega_{\\min(a,b)} \times j_{\\max(a,b)})`.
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


class Statics(NamedTuple):
    """Kinematics plus the Hessians of the gravity and hand-load potentials at q.

    Attributes:
        kinematics: position [m], Jacobian [m/rad], gravity torques [N m].
        gravity_stiffness: (nq, nq) dG/dq [N m/rad], symmetric.
        axes: (3, nq) unit joint axes in the base frame (zero columns for prismatic joints);
            with the Jacobian they give :func:`load_stiffness` for any hand force.
    """

    kinematics: Kinematics
    gravity_stiffness: np.ndarray
    axes: np.ndarray


class StaticsBatch(NamedTuple):
    """:class:`Statics` of N configurations, stacked: positions (N, 3) [m], Jacobians
    (N, 3, nq) [m/rad], gravity torques (N, nq) [N m], dG/dq (N, nq, nq) [N m/rad] (symmetric)
    and joint axes (N, 3, nq)."""

    position: np.ndarray
    jacobian: np.ndarray
    gravity: np.ndarray
    gravity_stiffness: np.ndarray
    axes: np.ndarray


def load_stiffness(jacobian: np.ndarray, axes: np.ndarray, force: np.ndarray | None) -> np.ndarray:
    """d(J(q)^T F)/dq [N m/rad] for a constant hand force F [N] (base frame), symmetric (nq, nq).

    ``jacobian`` (3, nq) [m/rad] and ``axes`` (3, nq) are in chain order (parents first).
    Zero when F is None.
    """
    n = jacobian.shape[1]
    if force is None:
        return np.zeros((n, n))
    # cross[a, b] = F . (axes_a x j_b) = j_b . (F x axes_a) = ([F]x axes)_a . j_b
    fx, fy, fz = force.tolist()
    skew = np.array([[0.0, -fz, fy], [fz, 0.0, -fx], [-fy, fx, 0.0]])
    cross = (skew @ axes).T @ jacobian
    upper = cross * _UPPER[n] if n in _UPPER else np.triu(cross)
    strict = cross * _STRICT[n] if n in _STRICT else np.triu(cross, 1)
    return upper + strict.T


def load_stiffnesses(jacobian: np.ndarray, axes: np.ndarray, force: np.ndarray) -> np.ndarray:
    """:func:`load_stiffness` of N points at once: J and axes (N, 3, nq), forces (N, 3) [N]
    (zero rows for no force) -> (N, nq, nq) [N m/rad]."""
    n = jacobian.shape[2]
    # (F x axes_a) . j_b for every a, b
    cross = np.einsum("nka,nkb->nab", np.cross(force[:, :, None], axes, axis=1), jacobian)
    upper, strict = np.triu(np.ones((n, n))), np.triu(np.ones((n, n)), 1)
    return cross * upper + np.swapaxes(cross * strict, 1, 2)


_UPPER = {n: np.triu(np.ones((n, n))) for n in range(1, 9)}
_STRICT = {n: np.triu(np.ones((n, n)), 1) for n in range(1, 9)}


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
        self._chain_order = bool(np.all(np.diff(self.order) > 0))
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

    def statics(self, q: np.ndarray) -> Statics:
        """Kinematics at q [rad], dG/dq [N m/rad] and the joint axes (see :class:`Statics`).

        Requires the chain's joints in chain order (parents first), as every arm lists them.
        """
        if not self._chain_order:
            raise InputError("statics needs the chain's joints listed parents first")
        model, data = self.model, self.data
        mq = self._model_q(q)
        pin.computeJointJacobians(model, data, mq)
        pin.updateFramePlacement(model, data, self.frame_id)
        jac6 = pin.getFrameJacobian(model, data, self.frame_id, _LWA)
        position = data.oMf[self.frame_id].translation.copy()
        dg = pin.computeGeneralizedGravityDerivatives(model, data, mq)
        gravity = data.g.copy()  # G(q), which the derivatives' pass computes too
        jac, axes = jac6[:3], jac6[3:]
        if not self._identity:
            jac, axes, gravity = jac[:, self.order], axes[:, self.order], gravity[self.order]
            dg = dg[np.ix_(self.order, self.order)]
        dg = 0.5 * (dg + dg.T)  # symmetric up to rounding (a Hessian)
        return Statics(
            Kinematics(position, np.ascontiguousarray(jac), gravity), dg, np.ascontiguousarray(axes)
        )

    def statics_batch(self, q: np.ndarray) -> StaticsBatch:
        """:meth:`statics` at N configurations q (N, nq) [rad] (checked by the caller), stacked:
        the Pinocchio calls per point, everything else on the whole batch.

        The chain's joints in chain order are the reduced model's own order (it keeps only
        them), so no reordering is needed.
        """
        if not self._chain_order:
            raise InputError("statics needs the chain's joints listed parents first")
        model, data, fid = self.model, self.data, self.frame_id
        mq = np.ascontiguousarray(q, dtype=float)
        n, nq = mq.shape
        jac6, pos = np.empty((n, 6, nq)), np.empty((n, 3))
        dg, grav = np.empty((n, nq, nq)), np.empty((n, nq))
        frame = data.oMf[fid]  # a reference: updateFramePlacement writes into it
        for i in range(n):
            qi = mq[i]
            pin.computeJointJacobians(model, data, qi)
            pin.updateFramePlacement(model, data, fid)
            jac6[i] = pin.getFrameJacobian(model, data, fid, _LWA)
            pos[i] = frame.translation
            dg[i] = pin.computeGeneralizedGravityDerivatives(model, data, qi)
            grav[i] = data.g
        dg = 0.5 * (dg + np.swapaxes(dg, 1, 2))
        return StaticsBatch(pos, jac6[:, :3].copy(), grav, dg, jac6[:, 3:].copy())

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
