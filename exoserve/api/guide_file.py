"""``exoserve guide``'s work: a trajectory file planned in guide mode, its answer as CSV and JSON.

The file is a ``/v1/plan/trajectory`` body (JSON; ``mode`` guide implied) or a CSV of the
path with the header ``t,q1,q2,q3,q4`` (times [s], joint angles [rad]) or ``t,x,y,z`` (times
[s], hand positions [m], robot frame: the service's inverse kinematics gives their joint
angles, toward the request's ``posture``) and the guidance
stiffness given apart (a stiffness [N/m] along a direction, robot frame). Either is checked as
the service checks a request (the same schema and the same messages), planned as the service
plans it (:meth:`~exoserve.api.service.Service.trajectory_job`, with no time limit: the answer
is the one the service gives with a long enough limit) and written as ``PREFIX.json`` (the
answer) and ``PREFIX.csv`` (one row per point: t [s], status, the joint angles [rad], the
plan's pressures [kPa], the commands [kPa], the feedforward [N m]). Plain Python: no web framework.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from exoserve.api import schemas
from exoserve.api.encoding import dumps
from exoserve.api.service import Service
from exoserve.api.validation import validation_errors
from exoserve.errors import InputError

# The CSV path's columns: times [s], joint angles [rad]; or times [s], hand positions [m].
PATH_COLUMNS = ["t", "q1", "q2", "q3", "q4"]
HAND_COLUMNS = ["t", "x", "y", "z"]
# No time limit for offline work [s] (the request's, in the service).
OFFLINE_SECONDS = 1e9


def read_guide_request(
    path: str | Path,
    stiffness: float | None = None,
    direction: list[float] | None = None,
    options: dict | None = None,
) -> schemas.TrajectoryRequest:
    """The guide-mode request of a trajectory file (module doc): a JSON body, or a CSV path
    with ``stiffness`` [N/m] along ``direction``; ``options``: request fields to set (arm,
    wearer, valve_lead, ...).

    Raises:
        InputError: an unreadable file, a missing column or stiffness, or a request the
            service would refuse (its message)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    if p.suffix.lower() == ".json":
        try:
            body = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(body, dict):
            raise InputError(f"{path}: a /v1/plan/trajectory body is a JSON object")
        if body.get("mode", "guide") != "guide":
            raise InputError(f"{path}: mode is {body['mode']!r}; exoserve guide plans mode guide only")
        if stiffness is not None or direction is not None:
            raise InputError("--stiffness and --direction are for a CSV path; a JSON body has its targets")
    else:
        body = {"points": _csv_points(text, str(path), stiffness, direction)}
    body = {**body, **(options or {}), "mode": "guide"}
    try:
        return schemas.TrajectoryRequest.model_validate(body)
    except ValidationError as exc:
        detail, _ = validation_errors(exc.errors(include_url=False, include_input=False))
        raise InputError(f"{path}: {detail}") from None


def _csv_points(text: str, name: str, stiffness: float | None, direction: list[float] | None) -> list[dict]:
    """The points of a CSV path with the guidance target (one per point)."""
    if stiffness is None or direction is None:
        raise InputError("a CSV path needs the guidance stiffness: --stiffness K (N/m) and --direction x,y,z")
    rows = list(csv.reader(io.StringIO(text)))
    header = [c.strip() for c in rows[0]] if rows else []
    if header not in (PATH_COLUMNS, HAND_COLUMNS):
        raise InputError(
            f"{name}: the first line must be {','.join(PATH_COLUMNS)} (t [s], q [rad]) or "
            f"{','.join(HAND_COLUMNS)} (t [s], hand position [m])"
        )
    key = "q" if header == PATH_COLUMNS else "hand"
    target = {"kind": "direction", "direction": [float(v) for v in direction], "stiffness": float(stiffness)}
    points = []
    for i, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            values = [float(v) for v in row]
        except ValueError:
            raise InputError(f"{name}: line {i}: numbers expected, got {','.join(row)}") from None
        if len(values) != len(header):
            raise InputError(f"{name}: line {i}: {len(header)} numbers expected, got {len(values)}")
        points.append({"t": values[0], key: values[1:], "target": target})
    return points


def plan_guide(service: Service, req: schemas.TrajectoryRequest) -> dict:
    """The service's answer to a guide-mode request, planned here with no time limit."""
    job = service.trajectory_job(req, OFFLINE_SECONDS)
    points: list[dict] = []
    while not job.finished:
        points.extend(job.plan_next())
    return job.answer(points)


def write_guide(answer: dict, prefix: str | Path) -> tuple[Path, Path]:
    """``PREFIX.json`` (the answer) and ``PREFIX.csv`` (module doc); their paths."""
    base = Path(prefix)
    json_path, csv_path = base.with_name(base.name + ".json"), base.with_name(base.name + ".csv")
    json_path.write_bytes(dumps(answer) + b"\n")
    guide = answer["guide"]
    needed = {"status", "pressure_a", "pressure_b"}
    if any(not needed <= set(point) for point in answer["points"]):
        raise InputError("fields: the CSV needs status, pressure_a and pressure_b in every point's answer")
    header = ["t", "status"]
    for name in ("q", "pressure_a", "pressure_b", "command_a", "command_b", "torque_feedforward"):
        header += [f"{name}_{j}" for j in range(1, 5)]
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for i, point in enumerate(answer["points"]):
        row = [guide["t"][i], point["status"]]
        for values in (
            guide["q"][i],
            point["pressure_a"],
            point["pressure_b"],
            guide["command_a"][i],
            guide["command_b"][i],
            guide["torque_feedforward"][i],
        ):
            row += [f"{float(v):.9g}" for v in np.asarray(values, float)]
        w.writerow(row)
    csv_path.write_text(out.getvalue(), encoding="utf-8")
    return csv_path, json_path
