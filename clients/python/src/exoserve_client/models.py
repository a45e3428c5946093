"""The answers' types: pydantic models generated from the service's contract
(clients/openapi.json, by clients/python/generate_models.py into :mod:`exoserve_client._generated`),
every field typed and described with its unit. They are read-only and open to a newer service:
a field the contract does not name is kept as an attribute too, and an enum value the client
does not know (a new ``status``) is kept as the plain string, never a validation error.
Units: SI, pressures in kPa, angles in radians; Cartesian quantities in the frame asked for.

The ``Literal`` types below are the values a request may use (and the statuses this client
knows); tests/test_light_client.py checks them against the contract.
"""

from __future__ import annotations

from typing import Literal

from exoserve_client._generated import (
    ActuatorInfo,
    ArmInfo,
    EllipsoidOut,
    Error,
    Health,
    JointInfo,
    Limits,
    ModelInfo,
    MuscleInfo,
    StreamError,
)
from exoserve_client._generated import KinematicsResponse as Kinematics
from exoserve_client._generated import PlanResponse as Plan
from exoserve_client._generated import StiffnessResponse as Stiffness
from exoserve_client._generated import StreamAnswer as StreamPlan
from exoserve_client._generated import TrajectoryResponse as Trajectory

# The statuses of a plan this client knows (docs/api.md; GET /v1/model's ``statuses`` says what
# each means). A newer service may answer another: Plan.status is then that string.
Status = Literal[
    "ok",
    "saturated_low",
    "saturated_high",
    "infeasible",
    "approximate",
    "unstable",
    "timed_out",
    "rate_limited",
]
StiffnessModel = Literal["full", "joints"]
Arm = Literal["right", "left"]
Frame = Literal["robot", "unity"]
Objective = Literal["min_pressure", "smooth"]

__all__ = [
    "ActuatorInfo",
    "Arm",
    "ArmInfo",
    "EllipsoidOut",
    "Error",
    "Frame",
    "Health",
    "JointInfo",
    "Kinematics",
    "Limits",
    "ModelInfo",
    "MuscleInfo",
    "Objective",
    "Plan",
    "Status",
    "Stiffness",
    "StiffnessModel",
    "StreamError",
    "StreamPlan",
    "Trajectory",
]
