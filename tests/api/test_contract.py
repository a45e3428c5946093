"""Property-based contract tests (schemathesis) over the ASGI app, and the committed OpenAPI."""

from __future__ import annotations

import json

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis import checks

from exoserve.api import create_app
from exoserve.api.settings import ServiceSettings
from tests.conftest import CONTRACT_PATHS, ROOT

APP = create_app(ServiceSettings(access_log=False))
with TestClient(APP):  # run the lifespan once: the model is built before the first case
    pass
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


# positive_data_acceptance is left out on purpose: the schema cannot say that q lies within the
# actuation ranges, that a direction is non-zero or that a matrix is positive definite; those
# schema-valid inputs get a documented 422 from the model, which the other checks verify.
CHECKS = [
    checks.not_a_server_error,
    checks.status_code_conformance,
    checks.content_type_conformance,
    checks.response_schema_conformance,
    checks.response_headers_conformance,
    checks.negative_data_rejection,
]


@schema.parametrize()
@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_api_contract(case):
    """No 5xx, every status documented, every body matching its schema, and schema-violating
    requests rejected."""
    response = case.call_and_validate(checks=CHECKS)
    assert response.status_code < 500


def test_committed_openapi_matches_the_app():
    committed = json.loads((ROOT / "clients" / "openapi.json").read_text())
    assert committed == json.loads(json.dumps(APP.openapi())), (
        "clients/openapi.json drifted: run `exoserve openapi --out clients/openapi.json`"
    )


def test_contract_names_of_api_md_are_in_the_schema():
    doc = json.loads((ROOT / "clients" / "openapi.json").read_text())
    comp = doc["components"]["schemas"]
    for path in CONTRACT_PATHS:
        assert path in doc["paths"]
    assert {"position", "jacobian", "gravity_torque"} <= set(comp["KinematicsResponse"]["properties"])
    assert {
        "joint_torque",
        "joint_stiffness",
        "cartesian_compliance",
        "cartesian_stiffness",
        "ellipsoid",
    } <= set(comp["StiffnessResponse"]["properties"])
    assert {
        "status",
        "pressure_a",
        "pressure_b",
        "joint_torque",
        "joint_stiffness",
        "cartesian_stiffness",
        "achieved_stiffness",
        "target_stiffness",
    } <= set(comp["PlanResponse"]["properties"])
    assert {"arm", "frame", "q", "target", "hand_force", "objective", "previous"} <= set(
        comp["PlanRequest"]["properties"]
    )
    assert set(comp["PlanResponse"]["properties"]["status"]["enum"]) >= {
        "ok",
        "saturated_low",
        "saturated_high",
        "infeasible",
    }  # the contract lets statuses grow (approximate, unstable: see /v1/model statuses)


def test_health_and_model_name_the_version_and_the_parameter_file(http):
    """Which build and which parameter file answer (a lab with a calibrated file can check)."""
    import hashlib
    from importlib import resources

    from exoserve import __version__

    packaged = hashlib.sha256(
        resources.files("exoserve.data").joinpath("default.toml").read_bytes()
    ).hexdigest()
    health = http.get("/v1/health").json()
    model = http.get("/v1/model").json()
    assert health == {"status": "ok", "version": __version__, "parameters_sha256": packaged}
    assert model["version"] == __version__ and model["parameters_sha256"] == packaged
