"""What the routes call: the model and planners built once, and JSON <-> library translation.

Nothing here does maths: it converts request bodies into library calls (robot frame) and
library results into response dictionaries (the request's frame).
"""

from __future__ import annotations

import numpy as np

from exoserve import __version__, targets
from exoserve.api import schemas
from exoserve.api.settings import ServiceSettings
from exoserve.config import load_config
from exoserve.errors import InputError, ShapeError
from exoserve.exoskeleton import Exoskeleton
from exoserve.frames import (
    FRAMES,
    matrix_from_robot,
    matrix_to_robot,
    vector_from_robot,
    vector_to_robot,
)
from exoserve.planner import OBJECTIVES, Planner, PlanResult, Previous, TrajectoryPoint


class TooManyPoints(InputError):
    """A trajectory longer than the configured maximum."""


def _vec(v: list[float], frame: str) -> np.ndarray:
    return vector_to_robot(np.array(v), frame)


def _optional_vec(v: list[float] | None, frame: str) -> np.ndarray | None:
    return None if v is None else _vec(v, frame)


def to_target(t: schemas.Target, frame: str) -> targets.Target:
    """A request target as a library target in the robot frame (errors name ``target``)."""
    try:
        return _to_target(t, frame)
    except InputError as exc:
        exc.args = (f"target.{exc}",)
        raise


def _to_target(t: schemas.Target, frame: str) -> targets.Target:
    if isinstance(t, schemas.DirectionTarget):
        return targets.DirectionTarget(_vec(t.direction, frame), t.stiffness)
    if isinstance(t, schemas.BandTarget):
        return targets.BandTarget(_vec(t.anchor, frame), t.stiffness)
    if isinstance(t, schemas.MatrixTarget):
        return targets.MatrixTarget(matrix_to_robot(np.array(t.stiffness), frame))
    if len(t.directions) != len(t.stiffness):
        raise ShapeError(
            f"directions has {len(t.directions)} entries but stiffness has "
            f"{len(t.stiffness)}: give one stiffness per direction"
        )
    dirs = np.array(t.directions)
    if frame != "robot":
        dirs = np.array([vector_to_robot(d, frame) for d in dirs])
    return targets.MinStiffnessTarget(dirs, np.array(t.stiffness))


def to_previous(p: schemas.Previous | None) -> Previous | None:
    if p is None:
        return None
    return Previous(np.array(p.pressure_a), None if p.pressure_b is None else np.array(p.pressure_b))


def plan_response(r: PlanResult, frame: str) -> dict:
    """A :class:`PlanResult` as the v1 plan answer, Cartesian quantities in ``frame`` (NumPy
    arrays are written as JSON arrays by the response encoder)."""
    single = r.directions is not None and r.directions.shape[0] == 1
    if single:
        assert r.directions is not None and r.achieved_along is not None and r.target_along is not None
    return {
        "status": r.status,
        "message": r.message,
        "pressure_a": r.pressure_a,
        "pressure_b": r.pressure_b,
        "joint_torque": r.joint_torque,
        "torque_command": r.torque_command,
        "joint_stiffness": r.joint_stiffness,
        "joint_stiffness_min": r.stiffness_min,
        "joint_stiffness_max": r.stiffness_max,
        "cartesian_stiffness": matrix_from_robot(r.cartesian_stiffness, frame),
        "cartesian_compliance": matrix_from_robot(r.cartesian_compliance, frame),
        "position": vector_from_robot(r.position, frame),
        "achieved_stiffness": float(r.achieved_along[0]) if single else None,
        "target_stiffness": float(r.target_along[0]) if single else None,
        "direction": vector_from_robot(r.directions[0], frame) if single else None,
        "achieved_along": r.achieved_along,
        "target_along": r.target_along,
        "residual": r.residual,
        "infeasible_joints": list(r.infeasible_joints),
    }


class Service:
    """The exoskeleton and one planner per arm, built once per process."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.exo = Exoskeleton(load_config(settings.config))
        self.planners = {name: Planner(arm, self.exo.config.limits) for name, arm in self.exo.arms.items()}
        self.model_info = self._model_info()

    # -- endpoints ------------------------------------------------------------------------------
    def kinematics(self, req: schemas.KinematicsRequest) -> dict:
        kin = self.exo.arm(req.arm).kinematics(np.array(req.q))
        return {
            "position": vector_from_robot(kin.position, req.frame).tolist(),
            "jacobian": vector_from_robot(kin.jacobian, req.frame).tolist(),
            "gravity_torque": kin.gravity.tolist(),
        }

    def stiffness(self, req: schemas.StiffnessRequest) -> dict:
        arm = self.exo.arm(req.arm)
        st = arm.stiffness(req.q, req.pressure_a, req.pressure_b)
        forces = arm.joints.forces(req.q, req.pressure_a, req.pressure_b)
        bundle_k = arm.joints.bundle_stiffnesses(req.q, req.pressure_a, req.pressure_b)
        ell = st.ellipsoid
        frame = req.frame
        axes = ell.axes if frame == "robot" else np.array([vector_from_robot(a, frame) for a in ell.axes])
        return {
            "joint_torque": st.joint_torque.tolist(),
            "joint_stiffness": st.joint_stiffness.tolist(),
            "cartesian_compliance": matrix_from_robot(st.cartesian_compliance, frame).tolist(),
            "cartesian_stiffness": matrix_from_robot(st.cartesian_stiffness, frame).tolist(),
            "ellipsoid": {"stiffness": ell.stiffness.tolist(), "axes": axes.tolist()},
            "bundle_force_a": forces[:, 0].tolist(),
            "bundle_force_b": forces[:, 1].tolist(),
            "bundle_stiffness_a": bundle_k[:, 0].tolist(),
            "bundle_stiffness_b": bundle_k[:, 1].tolist(),
        }

    def plan(self, req: schemas.PlanRequest, previous: Previous | None = None) -> tuple[dict, PlanResult]:
        """The plan answer, and the raw result (the stream keeps it for ``smooth``)."""
        planner = self._planner(req.arm)
        res = planner.plan(
            np.array(req.q),
            to_target(req.target, req.frame),
            _optional_vec(req.hand_force, req.frame),
            req.objective,
            to_previous(req.previous) or previous,
        )
        return plan_response(res, req.frame), res

    def trajectory(self, req: schemas.TrajectoryRequest) -> dict:
        limit = self.settings.max_trajectory_points
        if len(req.points) > limit:
            raise TooManyPoints(
                f"points: {len(req.points)} points, at most {limit} per request "
                "(EXOSERVE_MAX_TRAJECTORY_POINTS); split the trajectory"
            )
        pts = []
        for i, p in enumerate(req.points):
            try:
                pts.append(
                    TrajectoryPoint(
                        np.array(p.q), to_target(p.target, req.frame), _optional_vec(p.hand_force, req.frame)
                    )
                )
            except InputError as exc:
                exc.args = (f"point {i}: {exc}",)
                raise
        results = self._planner(req.arm).plan_trajectory(pts, req.objective, to_previous(req.previous))
        return {"points": [plan_response(r, req.frame) for r in results]}

    def _planner(self, arm: str) -> Planner:
        self.exo.arm(arm)  # raises UnknownArm
        return self.planners[arm]

    def _model_info(self) -> dict:
        cfg = self.exo.config
        arms = []
        for name, arm in self.exo.arms.items():
            joints = [
                {
                    "name": jn,
                    "lower": float(arm.chain.lower[i]),
                    "upper": float(arm.chain.upper[i]),
                    "actuation_range": [j.qmin, j.qmax],
                    "pulley_radius": j.r,
                    "muscles_a": cfg.joints[i].muscles_a,
                    "muscles_b": cfg.joints[i].muscles_b,
                }
                for i, (jn, j) in enumerate(zip(arm.joint_names, arm.joints.joints, strict=True))
            ]
            arms.append({"name": name, "end_effector": arm.hand_frame, "joints": joints})
        m = cfg.muscle
        return {
            "name": self.exo.name,
            "version": __version__,
            "base_frame": cfg.robot.base_link,
            "arms": arms,
            "actuator": {
                "pressure_min": cfg.pressure.min_kpa,
                "pressure_max": cfg.pressure.max_kpa,
                "muscle": {
                    "diameter": m.diameter,
                    "nominal_length": m.nominal_length,
                    "max_contraction": m.max_contraction,
                    "kappa0": m.kappa0,
                    "kappa1": m.kappa1,
                },
            },
            "frames": list(FRAMES),
            "objectives": list(OBJECTIVES),
            "target_kinds": ["direction", "band", "matrix", "min_stiffness"],
            "limits": {
                "max_body_bytes": self.settings.max_body_bytes,
                "max_trajectory_points": self.settings.max_trajectory_points,
                "max_hand_force": cfg.limits.max_hand_force,
                "min_target_stiffness": cfg.limits.min_target_stiffness,
                "max_target_stiffness": cfg.limits.max_target_stiffness,
            },
        }
