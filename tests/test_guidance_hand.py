"""Guidance along a timed path of hand positions (mode guide's ``hand``; issue 30 item 2).

Oracles: the nonlinear statics (exoserve/stiffness/statics.py) find each guided plan's
equilibrium with the wearer's weight, which must sit at the given hand position; the forward
kinematics checks the inverse kinematics; a real server answers and refuses (422) over HTTP;
the CLI and the light client answer what the service plans.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import httpx
import numpy as np
import pytest

from exoserve.errors import InputError
from exoserve.model.config import load_config
from exoserve.planning.guidance import Guide, GuidedPath, minimum_jerk
from exoserve.planning.hand_path import joints_of_hand_path
from exoserve.planning.posture import ReferencePosture
from exoserve.planning.targets import DirectionTarget
from exoserve.stiffness import statics
from tests import test_guidance
from tests.conftest import ROOT, start_server, stop_server

A, B = np.radians([40.0, 15.0, 45.0, 10.0]), np.radians([65.0, 20.0, 65.0, 20.0])
K = 100.0  # N/m
C = np.array([0.0, 0.14, 0.99]) / np.linalg.norm([0.0, 0.14, 0.99])
WEARER = "male_75kg"
JUMP = np.radians([90.0, 30.0, 80.0, 20.0])  # a posture far from A, within the ranges [rad]


rig = test_guidance.rig  # the fixture: the right arm with the 75 kg man's arm in the model
CFG = load_config()
MAX_STEP = CFG.planning.guide_max_joint_step  # rad


def _hands(arm, leg: float, rate: float = 90.0) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], hand positions [m]) of the minimum-jerk joint path A to B: a hand path in reach."""
    t = np.arange(int(round(leg * rate)) + 1) / rate
    q = minimum_jerk(A, B, leg, t)[0]
    return t, np.array([arm.chain.position(qi) for qi in q])


def _ik(arm, hands, preferred):
    return joints_of_hand_path(ReferencePosture(arm, preferred), hands, preferred, MAX_STEP)


def test_a_hand_path_s_guided_equilibria_sit_at_its_hand_positions(rig):
    """Each point's joint angles reach its hand position (FK, 1 um), follow one branch (no joint
    steps more than a degree at 90 Hz), and each quasi-static guided plan's natural equilibrium,
    found by nonlinear statics with the wearer's weight, is at the given hand position within
    1 mm, with the guidance stiffness within 0.5 %."""
    arm, planner, dyn, valves, _ = rig
    preferred = np.radians([50.0, 10.0, 50.0, 30.0])  # not on the path: the IK's own choice
    t, hands = _hands(arm, 1.0)
    q = _ik(arm, hands, preferred)
    reached = np.array([arm.chain.position(qi) for qi in q])
    assert np.abs(reached - hands).max() <= 1e-6
    assert np.degrees(np.abs(np.diff(q, axis=0))).max() < 1.0
    assert np.all(q >= arm.joints.qmin) and np.all(q <= arm.joints.qmax)
    plan = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(C, K)), feedforward=False).plan()
    assert set(plan.statuses) <= {"ok", "rate_limited"}, plan.statuses
    for point in plan.points:  # a plan cut to the valves' reach still holds the target
        if point.plan.status == "rate_limited":
            assert abs(float(point.plan.achieved_along[0]) / K - 1.0) <= 1e-9
    push = 0.05  # N
    for i in range(0, len(t), 15):
        p = plan.points[i].plan
        rest = statics.equilibrium(arm, q[i], p.pressure_a, p.pressure_b, np.zeros(3))
        plus = statics.equilibrium(arm, rest.q, p.pressure_a, p.pressure_b, push * C)
        minus = statics.equilibrium(arm, rest.q, p.pressure_a, p.pressure_b, -push * C)
        assert rest.converged and plus.converged and minus.converged
        assert np.linalg.norm(rest.position - hands[i]) <= 1e-3, i
        k = 2.0 * push / float(C @ (plus.position - minus.position))
        assert abs(k / K - 1.0) <= 5e-3, (i, k)


def test_a_point_out_of_reach_or_a_jump_is_refused_naming_the_point(rig):
    arm = rig[0]
    t, hands = _hands(arm, 0.2)
    far = hands.copy()
    far[7] = far[7] * 3.0  # three times as far from the shoulder's origin: beyond the arm
    with pytest.raises(InputError, match=r"point 7: hand position .* out of the arm's reach"):
        _ik(arm, far, A)
    coarse = np.stack([hands[0], hands[0], arm.chain.position(JUMP)])  # in reach, but far in one step
    with pytest.raises(InputError, match=r"point 2: the joint angles jump from point 1: J\d moves by"):
        _ik(arm, coarse, A)


@pytest.fixture(scope="module")
def live():
    proc, url = start_server()
    yield url
    stop_server(proc)


def _body(t, hands, **extra):
    target = {"kind": "direction", "direction": C.tolist(), "stiffness": K}
    return {
        "mode": "guide",
        "wearer": WEARER,
        "points": [
            {"hand": list(map(float, x)), "t": float(ti), "target": target}
            for ti, x in zip(t, hands, strict=True)
        ],
        **extra,
    }


def test_a_real_server_guides_along_hand_positions_and_refuses_bad_ones_with_422(live, rig):
    """The answer's guide.q is the IK of the hand path toward the posture (unity frame in,
    converted), its commands are the in-process guide's; a point out of reach, a jump, hand
    outside mode guide, q and hand together, a point with neither, a posture out of range:
    each a 422 naming what to fix."""
    arm, planner, dyn, valves, _ = rig
    t, hands = _hands(arm, 0.5)
    q = _ik(arm, hands, A)
    local = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(C, K))).plan()
    unity = hands @ np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]).T  # (x,y,z) -> (-y,z,x)
    c_unity = [-C[1], C[2], C[0]]
    body = _body(t, unity, posture=A.tolist(), frame="unity")
    for point in body["points"]:
        point["target"] = {**point["target"], "direction": c_unity}
    r = httpx.post(live + "/v1/plan/trajectory", json=body, timeout=120)
    assert r.status_code == 200, r.text
    got = r.json()["guide"]
    assert np.allclose(got["q"], q, rtol=0, atol=1e-9)
    assert np.allclose(got["command_a"], local.command_a, rtol=0, atol=1e-9)
    assert np.allclose(got["command_b"], local.command_b, rtol=0, atol=1e-9)
    far = hands.copy()
    far[4] *= 3.0
    with_q = _body(t, hands)
    with_q["points"][1]["q"] = A.tolist()
    neither = _body(t, hands)
    del neither["points"][2]["hand"]
    coarse = _body([0.0, 0.1, 0.2], [hands[0], hands[0], arm.chain.position(JUMP)])
    for bad, says in (
        (_body(t, far), "point 4: hand position"),
        (coarse, "point 2: the joint angles jump"),
        ({**_body(t, hands), "mode": "plan"}, "points[0].hand: hand positions are for mode guide"),
        (with_q, "points[1]: give q [rad] or hand [m], not both"),
        (neither, "points[2].q: give the joint angles q [rad] or the hand position"),
        (_body(t, hands, posture=[0.0, 0.0, 0.0, 3.0]), "posture:"),
    ):
        r = httpx.post(live + "/v1/plan/trajectory", json=bad, timeout=60)
        assert r.status_code == 422 and says in r.json()["detail"], (says, r.text)


def test_exoserve_guide_plans_a_csv_of_hand_positions(tmp_path, rig):
    """`exoserve guide PATH.csv` with t,x,y,z columns and --posture plans what the service plans
    (the IK's q and the in-process guide's commands), and writes q_1..q_4 in its CSV."""
    arm, planner, dyn, valves, _ = rig
    t, hands = _hands(arm, 0.5)
    src = tmp_path / "hands.csv"
    src.write_text(
        "t,x,y,z\n"
        + "".join(",".join(repr(float(v)) for v in [ti, *x]) + "\n" for ti, x in zip(t, hands, strict=True))
    )
    cmd = [sys.executable, "-m", "exoserve.cli", "guide", str(src), "--stiffness", str(K)]
    cmd += ["--direction=" + ",".join(repr(float(v)) for v in C), "--wearer", WEARER]
    cmd += ["--posture=" + ",".join(repr(float(v)) for v in A), "--out", str(tmp_path / "g")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    q = _ik(arm, hands, A)
    local = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(C, K))).plan()
    answer = json.loads((tmp_path / "g.json").read_text())
    assert np.allclose(answer["guide"]["q"], q, rtol=0, atol=1e-9)
    assert np.allclose(answer["guide"]["command_a"], local.command_a, rtol=0, atol=1e-9)
    rows = list(csv.DictReader((tmp_path / "g.csv").open()))
    assert np.allclose([float(row["q_4"]) for row in rows], q[:, 3], rtol=0, atol=1e-8)
    folder = tmp_path / "out"
    folder.mkdir()
    into = subprocess.run([*cmd[:-1], str(folder) + "/"], capture_output=True, text=True, timeout=300)
    assert into.returncode == 0, into.stdout + into.stderr
    # --out a folder: the default names inside it, not "out.json" beside it
    assert sorted(p.name for p in folder.iterdir()) == ["hands.guided.csv", "hands.guided.json"]
    assert json.loads((folder / "hands.guided.json").read_text())["guide"] == answer["guide"]
    src.write_text("t,x,y\n0,0,0\n")
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "t,x,y,z (t [s], hand position [m])" in bad.stderr


def test_the_light_client_s_guide_hand_call_answers_what_the_service_plans(live, rig):
    src = str(ROOT / "clients" / "python" / "src")
    sys.path.insert(0, src)
    try:
        from exoserve_client import ArgumentError, Client, InvalidRequest, direction
    finally:
        sys.path.remove(src)
    arm, planner, dyn, valves, _ = rig
    t, hands = _hands(arm, 0.5)
    q = _ik(arm, hands, A)
    local = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(C, K))).plan()
    with Client(live, timeout=120) as client:
        answer = client.guide_hand(t, hands, direction(C, K), posture=A, wearer=WEARER)
        assert answer.guide is not None
        assert np.allclose(answer.guide.q, q, rtol=0, atol=1e-9)
        assert np.allclose(answer.guide.command_b, local.command_b, rtol=0, atol=1e-9)
        with pytest.raises(ArgumentError, match=r"points\[0\].hand must have 3 numbers"):
            client.guide_hand(t[:3], [A, A, A], direction(C, K))
        with pytest.raises(InvalidRequest, match="point 1: hand position"):
            client.guide_hand(t[:3], [hands[0], hands[1] * 3.0, hands[2]], direction(C, K))
