"""Round trips through HTTP: plan -> stiffness at the returned pressures; unity vs robot frames."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.model.frames import P_ROBOT_TO_UNITY as P

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]


def test_plan_then_stiffness_reproduces_torque_and_stiffness(http):
    rng = np.random.default_rng(50)
    for _ in range(25):
        q = [
            float(rng.uniform(0.1, 1.8)),
            float(rng.uniform(0.1, 1.8)),
            float(rng.uniform(0.2, 1.5)),
            float(rng.uniform(-0.3, 1.2)),
        ]
        force = rng.normal(size=3).tolist()
        body = {
            "q": q,
            "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 40.0},
            "hand_force": force,
        }
        plan = http.post("/v1/plan", json=body).json()
        assert plan["status"] in ("ok", "saturated_low", "saturated_high", "infeasible", "unstable")
        st = http.post(
            "/v1/stiffness",
            json={
                "q": q,
                "pressure_a": plan["pressure_a"],
                "pressure_b": plan["pressure_b"],
                "hand_force": force,
            },
        ).json()
        assert st["stiffness_model"] == plan["stiffness_model"] == "full"
        if plan["status"] == "unstable":
            assert st["cartesian_compliance"] is None and plan["cartesian_compliance"] is None
            continue
        kin = http.post("/v1/kinematics", json={"q": q}).json()
        command = np.array(kin["gravity_torque"]) + np.array(kin["jacobian"]).T @ np.array(force)
        np.testing.assert_allclose(plan["torque_command"], command, atol=1e-9)
        if plan["status"] != "infeasible":
            np.testing.assert_allclose(st["joint_torque"], command, atol=1e-8)
        c = np.array(plan["direction"])
        np.testing.assert_allclose(
            c,
            (np.array(ANCHOR) - kin["position"]) / np.linalg.norm(np.array(ANCHOR) - kin["position"]),
            atol=1e-12,
        )
        along = 1.0 / (c @ np.array(st["cartesian_compliance"]) @ c)
        assert along == pytest.approx(plan["achieved_stiffness"], rel=1e-9)
        if plan["status"] == "ok":
            assert plan["achieved_stiffness"] == pytest.approx(40.0, rel=1e-6)


def _both(http, path, body):
    robot = http.post(path, json={**body, "frame": "robot"}).json()
    unity = http.post(path, json={**body, "frame": "unity"}).json()
    return robot, unity


def test_unity_frame_is_the_robot_frame_conjugated(http):
    robot, unity = _both(http, "/v1/kinematics", {"q": Q})
    np.testing.assert_allclose(unity["position"], P @ robot["position"], atol=1e-15)
    np.testing.assert_allclose(unity["jacobian"], P @ np.array(robot["jacobian"]), atol=1e-15)
    assert unity["gravity_torque"] == robot["gravity_torque"]
    # Robot (x, y, z) -> Unity (-y, z, x).
    x, y, z = robot["position"]
    assert unity["position"] == pytest.approx([-y, z, x])

    body = {"q": Q, "pressure_a": [300, 200, 250, 100], "pressure_b": [200, 100, 300, 150]}
    robot, unity = _both(http, "/v1/stiffness", body)
    for key in ("cartesian_compliance", "cartesian_stiffness"):
        np.testing.assert_allclose(unity[key], P @ np.array(robot[key]) @ P.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(unity["ellipsoid"]["stiffness"], robot["ellipsoid"]["stiffness"], rtol=1e-12)
    for a_u, a_r in zip(unity["ellipsoid"]["axes"], robot["ellipsoid"]["axes"], strict=True):
        np.testing.assert_allclose(np.abs(a_u), np.abs(P @ a_r), atol=1e-9)  # up to sign
    # A proper rotation in each frame's own components (P itself is a reflection).
    for answer in (robot, unity):
        assert np.linalg.det(answer["ellipsoid"]["axes"]) == pytest.approx(1.0, abs=1e-9)
    # Inputs convert too: the same physical band given in Unity coordinates plans the same.
    anchor_u = (P @ np.array(ANCHOR)).tolist()
    r = http.post(
        "/v1/plan", json={"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 70}}
    ).json()
    u = http.post(
        "/v1/plan",
        json={
            "q": Q,
            "frame": "unity",
            "hand_force": [0.0, 1.0, 0.0],
            "target": {"kind": "band", "anchor": anchor_u, "stiffness": 70},
        },
    ).json()
    r2 = http.post(
        "/v1/plan",
        json={
            "q": Q,
            "hand_force": (P.T @ [0.0, 1.0, 0.0]).tolist(),
            "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 70},
        },
    ).json()
    np.testing.assert_allclose(u["pressure_a"], r2["pressure_a"], rtol=1e-12)
    np.testing.assert_allclose(u["direction"], P @ np.array(r2["direction"]), atol=1e-12)
    np.testing.assert_allclose(
        u["cartesian_stiffness"],
        P @ np.array(r2["cartesian_stiffness"]) @ P.T,
        rtol=1e-10,
        atol=1e-9,
    )
    assert r["status"] == "ok"
    k_r = np.diag([100.0, 200.0, 300.0])
    k_u = (P @ k_r @ P.T).tolist()
    mr = http.post("/v1/plan", json={"q": Q, "target": {"kind": "matrix", "stiffness": k_r.tolist()}}).json()
    mu = http.post(
        "/v1/plan", json={"q": Q, "frame": "unity", "target": {"kind": "matrix", "stiffness": k_u}}
    ).json()
    np.testing.assert_allclose(mu["pressure_a"], mr["pressure_a"], rtol=1e-9, atol=1e-9)
    assert mu["residual"] == pytest.approx(mr["residual"], rel=1e-9)


def test_trajectory_equals_single_plans(http):
    pts = [
        {
            "q": [0.3 + 0.02 * i, 0.2, 0.4 + 0.02 * i, 0.1],
            "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 50.0},
        }
        for i in range(20)
    ]
    traj = http.post("/v1/plan/trajectory", json={"points": pts}).json()["points"]
    assert len(traj) == 20
    for p, t in zip(pts, traj, strict=True):
        single = http.post("/v1/plan", json=p).json()
        assert single.keys() == t.keys() and single["status"] == t["status"]
        for key in ("pressure_a", "pressure_b", "joint_stiffness", "cartesian_stiffness"):
            np.testing.assert_allclose(t[key], single[key], rtol=1e-10, atol=1e-10)
    smooth = http.post("/v1/plan/trajectory", json={"points": pts, "objective": "smooth"}).json()["points"]
    assert all(
        s["achieved_stiffness"] == pytest.approx(50.0, rel=1e-6) for s in smooth if s["status"] == "ok"
    )


def test_model_describes_the_arms(http):
    m = http.get("/v1/model").json()
    assert m["name"] and {a["name"] for a in m["arms"]} == {"right", "left"}
    right = next(a for a in m["arms"] if a["name"] == "right")
    assert right["end_effector"] == "r_hand"
    assert [j["name"] for j in right["joints"]] == [
        "r_shoulder_flexion",
        "r_shoulder_abduction",
        "r_elbow_flexion",
        "r_humeral_rotation",
    ]
    j3 = right["joints"][2]
    assert j3["actuation_range"] == pytest.approx([0.0, np.pi / 2]) and j3["muscles_a"] == 7
    assert m["actuator"]["pressure_max"] == 600.0
