"""The answers' types: pydantic models of the fields a client reads, open to new fields (a
newer service may add some; they are kept as attributes too). Units: SI, pressures in kPa,
angles in radians; Cartesian quantities in the frame asked for."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

Status = Literal[
    "ok", "saturated_low", "saturated_high", "infeasible", "approximate", "unstable", "timed_out"
]
StiffnessModel = Literal["full", "joints"]
Arm = Literal["right", "left"]
Frame = Literal["robot", "unity"]
Objective = Literal["min_pressure", "smooth"]


class _Answer(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True)


class Health(_Answer):
    status: Literal["ok"]
    version: str | None = None
    parameters_sha256: str | None = None


class ModelInfo(_Answer):
    name: str
    version: str
    base_frame: str
    arms: list[dict]


class Kinematics(_Answer):
    position: list[float]
    jacobian: list[list[float]]
    gravity_torque: list[float]


class Stiffness(_Answer):
    stiffness_model: StiffnessModel
    stable: bool
    joint_stiffness: list[float]
    cartesian_stiffness: list[list[float]] | None = None
    cartesian_compliance: list[list[float]] | None = None


class Plan(_Answer):
    """One plan: ``status`` says whether the target is met (never a quiet ``ok``)."""

    status: Status
    stiffness_model: StiffnessModel
    pressure_a: list[float]
    pressure_b: list[float]
    message: str = ""
    achieved_stiffness: float | None = None
    target_stiffness: float | None = None


class StreamPlan(Plan):
    id: int | str | None = None


class Trajectory(_Answer):
    """One answer per point, in order (with ``fields``, only those fields)."""

    points: list[dict]
