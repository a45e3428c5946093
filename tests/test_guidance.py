"""Robot-in-charge guidance planned offline (exoserve/planning/guidance.py, issue 30 items 2-3).

Oracles: the nonlinear statics (exoserve/stiffness/statics.py) find each guided plan's
equilibrium and its stiffness by pushing; the valves' own model (exoserve/simulation/valves.py)
plays the commands; the closed-loop simulator carries the arm along the path; a real server
answers bad input with 422.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import httpx
import numpy as np
import pytest

from exoserve.errors import InputError, InvalidTarget, NonFiniteInput, ShapeError
from exoserve.model.config import load_config
from exoserve.planning.guidance import Guide, GuidedPath, ValveModel, lead_share, minimum_jerk
from exoserve.planning.planner import Planner
from exoserve.planning.targets import BandTarget, DirectionTarget
from exoserve.simulation.guided import GuidedScenes, exercise
from exoserve.simulation.run import Simulator
from exoserve.simulation.valves import Valves
from exoserve.stiffness import statics
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.inverse_dynamics import InverseDynamics
from tests.conftest import start_server, stop_server

A, B = np.radians([40.0, 15.0, 45.0, 10.0]), np.radians([65.0, 20.0, 65.0, 20.0])
K = 100.0  # N/m along the path's chord
WEARER = "male_75kg"  # the parameter file's profile: 75 kg, 1.75 m, support 1


@pytest.fixture(scope="module")
def rig():
    """The right arm with the 75 kg man's relaxed arm in the model (support 1: its whole weight)."""
    cfg = load_config()
    arm = Exoskeleton.with_wearer(cfg, WEARER).arm("right")
    planner = Planner(arm, cfg.limits, cfg.planning, valves=cfg.valves, controller=cfg.controller)
    dyn = InverseDynamics(arm.dynamics, cfg.dynamics.joint_damping)
    valves = ValveModel(
        cfg.valves.time_constant, cfg.valves.max_rate, cfg.pressure.min_kpa, cfg.pressure.max_kpa
    )
    chord = arm.chain.position(B) - arm.chain.position(A)
    return arm, planner, dyn, valves, chord / np.linalg.norm(chord)


def _path(leg: float, c: np.ndarray, rate: float = 90.0, exact: bool = False) -> GuidedPath:
    """The minimum-jerk path A to B at ``rate`` [Hz]; ``exact``: with its own q' and q''
    (else the timing's finite differences)."""
    t = np.arange(int(round(leg * rate)) + 1) / rate
    q, qd, qdd = minimum_jerk(A, B, leg, t)
    return GuidedPath(t, q, DirectionTarget(c, K), *((qd, qdd) if exact else (None, None)))


def _felt(arm, q, pa, pb, c, push=0.05) -> tuple[np.ndarray, float]:
    """(the equilibrium's hand position [m], the stiffness along c [N/m]) by nonlinear statics:
    pushes of +-push N along c at the plan's pressures (the arm's weight in the model)."""
    rest = statics.equilibrium(arm, q, pa, pb, np.zeros(3))
    plus = statics.equilibrium(arm, rest.q, pa, pb, push * c)
    minus = statics.equilibrium(arm, rest.q, pa, pb, -push * c)
    assert rest.converged and plus.converged and minus.converged
    return rest.position, 2.0 * push / float(c @ (plus.position - minus.position))


def _on_target(plan, k=K) -> None:
    """Every point's plan is ``ok`` or ``rate_limited`` (cut to the valves' reach: a bundle
    falls toward the supply's floor no faster than the led lag lets it), and a cut plan still
    holds its torque and gives the guidance stiffness along the target."""
    assert set(plan.statuses) <= {"ok", "rate_limited"}, plan.statuses
    for point in plan.points:
        res = point.plan
        if res.status == "rate_limited":
            assert np.abs(res.torque_command - res.joint_torque).max() <= 1e-9
            assert abs(float(res.achieved_along[0]) / k - 1.0) <= 1e-9


def test_a_guided_plan_rests_at_each_point_with_the_guidance_stiffness(rig):
    """Quasi-static guidance (no feedforward): at each point the plan's natural equilibrium,
    found by nonlinear statics with the wearer's weight, is the point within 1 mm, and the
    stiffness felt there is the guidance stiffness within 0.5 %."""
    arm, planner, dyn, valves, c = rig
    path = _path(1.0, c)
    plan = Guide(planner, dyn, valves, path, feedforward=False).plan()
    _on_target(plan)
    for i in range(0, len(path), 15):
        p = plan.points[i].plan
        x, k = _felt(arm, path.q[i], p.pressure_a, p.pressure_b, c)
        assert np.linalg.norm(x - arm.chain.position(path.q[i])) <= 1e-3
        assert abs(k / K - 1.0) <= 5e-3, (i, k)


def test_the_fed_forward_plan_holds_the_path_s_dynamics_and_rests_at_its_ends(rig):
    """With the path's dynamics fed forward: where the path is still (its ends) the plan rests
    at the point with the guidance stiffness; in motion its muscles give G + M q'' + C q' + D q'
    at the point (the RNEA of the timing's own q' and q'')."""
    arm, planner, dyn, valves, c = rig
    path = _path(1.0, c, exact=True)
    plan = Guide(planner, dyn, valves, path).plan()
    _on_target(plan)
    for i in (0, len(path) - 1):
        p = plan.points[i].plan
        assert np.abs(plan.points[i].feedforward).max() < 1e-3  # still at the ends (minimum jerk)
        x, k = _felt(arm, path.q[i], p.pressure_a, p.pressure_b, c)
        assert np.linalg.norm(x - arm.chain.position(path.q[i])) <= 1e-3
        assert abs(k / K - 1.0) <= 5e-3
    for i in (len(path) // 2, len(path) // 4):
        p = plan.points[i].plan
        want = arm.chain.kinematics(path.q[i]).gravity + dyn.inertia_coriolis_damping_torque(
            path.q[i], path.qd[i], path.qdd[i]
        )
        got = arm.joints.stacked().torque_and_stiffness(path.q[i], p.pressure_a, p.pressure_b)[0]
        assert np.allclose(got, want, rtol=0, atol=1e-9)
    # the timing's own q' and q'' (finite differences) match the exact ones (O(h^2))
    qd, qdd = _path(1.0, c).motion()
    assert np.abs(qd - path.qd).max() < 3e-3 * np.abs(path.qd).max()
    assert np.abs(qdd[5:-5] - path.qdd[5:-5]).max() < 1e-2 * np.abs(path.qdd).max()


def test_the_valves_under_the_leading_commands_keep_each_interval_s_mean_on_the_plans(rig):
    """The valves' own model (exoserve.simulation.valves, 200 steps an interval), commanded each
    point's command from its t to the next's: it is at the guide's modelled state at every t,
    that state is short of the plan by the lead's share a of the plan's change (no more), its
    mean over each interval is the mean of the interval's two plans (to (a/2) of their second
    difference), no command leaves the supply range or asks for more than the valves' rate.
    Aimed at the plans themselves (the dead-beat lead), the mean would run ahead by a share a of
    each change: the test can tell the two apart."""
    arm, planner, dyn, valves, c = rig
    path = _path(1.0, c)
    plan = Guide(planner, dyn, valves, path).plan()
    assert plan.clipped == 0
    real = Valves(valves.time_constant, valves.max_rate, valves.p_min, valves.p_max)
    plans = np.array([np.concatenate([p.plan.pressure_a, p.plan.pressure_b]) for p in plan.points])
    cmd = np.concatenate([plan.command_a, plan.command_b], axis=1)
    assert np.all(cmd >= valves.p_min) and np.all(cmd <= valves.p_max)
    p = plans[0].copy()
    worst_state = worst_mean = 0.0
    ahead = []
    for i in range(len(path) - 1):
        dt = float(path.t[i + 1] - path.t[i])
        assert np.abs(cmd[i] - p).max() <= valves.max_rate * valves.time_constant + 1e-6
        a = lead_share(dt / valves.time_constant)
        samples = [p]
        for _ in range(200):
            p = real.step(p, cmd[i], dt / 200)
            samples.append(p)
        mean = np.trapezoid(np.array(samples), dx=1.0 / 200, axis=0)
        worst_state = max(worst_state, float(np.abs(p - plan.points[i + 1].valves).max()))
        change = plans[i + 1] - plans[i]
        assert np.all(np.abs(plans[i + 1] - p) <= a * np.abs(change) + 1e-6)
        if i > 0:
            second = np.abs(change - (plans[i] - plans[i - 1]))
            miss = np.abs(mean - 0.5 * (plans[i] + plans[i + 1])) - (0.5 * a * second + 1e-4)
            worst_mean = max(worst_mean, float(miss.max()))
            big = np.abs(change) > 1.0  # kPa: where a share a of the change is well above 1e-4
            ahead.extend(((mean - 0.5 * (plans[i] + plans[i + 1]))[big] / change[big]).tolist())
    assert worst_state < 1e-6
    assert worst_mean <= 0.0
    assert abs(float(np.median(ahead))) < 0.1 * a  # the dead-beat lead's would be a, ahead


def test_a_guided_path_refuses_bad_input_before_any_plan(rig):
    arm, planner, dyn, valves, c = rig
    t, q = np.array([0.0, 0.1, 0.2]), np.stack([A, A, A])
    target = DirectionTarget(c, K)
    with pytest.raises(InputError, match=r"t\[2\] = 0.1 s is not after t\[1\] = 0.2 s"):
        GuidedPath(np.array([0.0, 0.2, 0.1]), q, target)
    with pytest.raises(InputError, match="at least 3 points"):
        GuidedPath(t[:2], q[:2], target)
    with pytest.raises(NonFiniteInput, match="q contains NaN"):
        GuidedPath(t, np.where(np.eye(3, 4, dtype=bool), math.nan, q), target)
    with pytest.raises(InvalidTarget, match="not a band"):
        GuidedPath(t, q, BandTarget(np.array([0.3, -0.2, -0.7]), K))
    with pytest.raises(InputError, match="too long a span"):
        GuidedPath(np.array([-1e308, 0.0, 1e308]), q, target)
    with pytest.raises(InputError, match="not finite .points too close in t"):
        Guide(planner, dyn, valves, GuidedPath(np.array([0.0, 1e-300, 2e-300]), np.stack([A, B, A]), target))
    with pytest.raises(ShapeError, match="qd must have one row per time"):
        GuidedPath(t, q, target, np.zeros((3, 3)), np.zeros((3, 3)))
    bad = np.stack([A, A, np.radians([40.0, 15.0, 45.0, 170.0])])
    with pytest.raises(InputError, match="point 2"):
        Guide(planner, dyn, valves, GuidedPath(t, bad, target)).plan()


@pytest.fixture(scope="module")
def scenes():
    return GuidedScenes(Simulator(wearer=WEARER))


@pytest.mark.parametrize("leg", [2.0, 1.0])
def test_the_simulated_relaxed_wearer_is_carried_along_the_path(scenes, leg):
    """Issue 30's aims in the closed-loop simulator: at 2 s and 1 s per leg (with the valve
    lead) the hand is within 1 cm RMS and 2 cm worst of the path, every joint stays in its
    actuation range, and no command leaves the supply range. Energy (docs/simulation.md): once
    the arm is brought to rest under the end's pressures the muscles have done no work beyond the
    path's need (10 uJ: the figure moves by 1 uJ from a 1 ms to a 0.1 ms step); at the run's end
    at most 50 uJ beyond it (the arm's last small swing: the end figure moves by 36 uJ with the
    step); at no step of the run more than 0.3 % of the path's work (the tracking error's
    own energy); what there is at the end is left in the arm, not dissipated, within 0.1 %.
    Before the plans kept the commands within the supply range and the lead aimed at each
    interval's mean, the end figure was +1.1 / +3.8 mJ and the peak +2.9 / +3.3 %."""
    _, s = scenes.run("relaxed", leg)
    assert s.hand_rms_error_m <= 0.01 and s.hand_worst_error_m <= 0.02, s
    assert s.range_margin_deg > 0.0
    assert s.peak_rate_kpa_s <= s.valve_max_rate_kpa_s
    assert s.clipped_commands == 0, s
    assert s.rest_excess_work_j <= 1e-5, s
    assert s.excess_work_j <= 5e-5, s
    assert 0.0 <= s.peak_excess_work_j <= 3e-3 * s.path_work_j, s
    assert s.excess_work_j - s.end_energy_j <= 1e-3 * s.path_work_j, s


def test_a_resisting_wearer_moves_the_hand_as_the_guidance_stiffness_predicts(scenes):
    """Against a 500 N/m wearer holding back at the start, the hand's error is what the plans'
    Cartesian stiffness and the wearer's spring predict, within 10 % (RMS over the run)."""
    _, s = scenes.run("resisting", 2.0)
    assert s.error_to_prediction is not None and abs(s.error_to_prediction - 1.0) <= 0.1, s
    assert s.hand_rms_error_m > 0.05  # the wearer does hold the hand back


@pytest.fixture(scope="module")
def live():
    proc, url = start_server()  # a free loopback port
    yield url
    stop_server(proc)


def _body(t, q, **extra):
    target = {"kind": "direction", "direction": [0.0, 0.14, 0.99], "stiffness": K}
    return {
        "mode": "guide",
        "wearer": WEARER,
        "deadline_ms": 10000,
        "points": [
            {"q": list(map(float, qi)), "t": float(ti), "target": target} for ti, qi in zip(t, q, strict=True)
        ],
        **extra,
    }


def test_a_real_server_answers_a_guided_trajectory_and_refuses_bad_ones_with_422(live, rig):
    arm, planner, dyn, valves, _ = rig
    t = np.arange(46) / 90.0
    q = minimum_jerk(A, B, 0.5, t)[0]
    r = httpx.post(live + "/v1/plan/trajectory", json=_body(t, q), timeout=120)
    assert r.status_code == 200, r.text
    got = r.json()
    c = np.array([0.0, 0.14, 0.99])
    local = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(c, K))).plan()
    assert got["guide"]["valve_lead"] is True and len(got["guide"]["command_a"]) == len(t)
    assert np.allclose(got["guide"]["command_a"], local.command_a, atol=1e-9)
    assert [p["status"] for p in got["points"]] == [p.plan.status for p in local.points]
    for bad, says in (
        (_body(t[::-1], q), "t must increase"),
        (_body(t[:2], q[:2]), "at least 3 points"),
        (
            {
                **_body(t, q),
                "points": [{k: v for k, v in p.items() if k != "t"} for p in _body(t, q)["points"]],
            },
            "needs t",
        ),
        # points 1e-9 s apart: q's rounding over t^2 fed forward 10^3 N m (1e-20 s: 10^23, and a
        # rate limit's internal message), answered 200 before guide_min_interval
        (_body(np.arange(3) * 1e-9, np.repeat(q[:1], 3, axis=0)), "guide_min_interval"),
        (_body(np.arange(3) * 1e-20, np.repeat(q[:1], 3, axis=0)), "guide_min_interval"),
        # 1.1 ms apart with J1 1.5 rad off at the middle point: 3e5 N m fed forward, answered 200
        # a steady 10 rad/s at J1 (no acceleration): beyond the speed alone
        (_body(t[:5], q[:1] + np.outer(t[:5] * 10.0, [1, 0, 0, 0])), "guide_max_joint_speed"),
        # (beyond both limits: the message names the one it is furthest beyond)
        (_body(np.arange(3) * 1.1e-3, q[:3] + np.outer([0, 1, 0], [1.5, 0, 0, 0])), "guide_max_joint_"),
        # one 90 Hz sample of J2 0.1 rad off: a speed below the limit (~4.5 rad/s), ~400 rad/s^2 at it
        # (0.19 rad off: commands 1 -> 105 -> 2 kPa, answered 200)
        (_body(t, q + np.outer(np.arange(len(t)) == 20, [0, 0.1, 0, 0])), "guide_max_joint_acceleration"),
    ):
        r = httpx.post(live + "/v1/plan/trajectory", json=bad, timeout=60)
        assert r.status_code == 422 and says in r.json()["detail"], r.text
        if says == "guide_max_joint_acceleration":  # the glitch's own point (its differences peak there)
            assert r.json()["detail"].startswith("points[20]: "), r.text
    held = _body(np.arange(3) * 1e-3, np.repeat(q[:1], 3, axis=0))  # 1 ms apart: a 1 kHz path
    r = httpx.post(live + "/v1/plan/trajectory", json=held, timeout=120)
    assert r.status_code == 200, r.text
    assert max(abs(x) for p in r.json()["guide"]["torque_feedforward"] for x in p) < 1.0, r.json()["guide"]
    text = json.dumps(_body(t, q)).replace('"t": 0.0', '"t": NaN', 1)  # JSON has no NaN
    assert "NaN" in text
    r = httpx.post(
        live + "/v1/plan/trajectory", content=text, headers={"content-type": "application/json"}, timeout=60
    )
    assert r.status_code == 422 and "t" in r.json()["detail"], r.text


def test_exoserve_guide_writes_the_service_s_answer_as_csv_and_json(tmp_path, rig):
    """`exoserve guide PATH.csv` plans what the service plans (the same commands as the
    in-process guide) and writes PREFIX.csv and PREFIX.json; a CSV without the stiffness is a
    clear error (exit code 2)."""
    import csv as csvlib
    import subprocess
    import sys

    arm, planner, dyn, valves, c = rig
    path = _path(0.5, c)
    src = tmp_path / "path.csv"
    src.write_text(
        "t,q1,q2,q3,q4\n"
        + "".join(
            ",".join(repr(float(v)) for v in [t, *q]) + "\n" for t, q in zip(path.t, path.q, strict=True)
        )
    )
    cmd = [
        sys.executable,
        "-m",
        "exoserve.cli",
        "guide",
        str(src),
        "--stiffness",
        "100",
        "--direction=" + ",".join(repr(float(v)) for v in c),
    ]
    r = subprocess.run(
        [*cmd, "--wearer", WEARER, "--out", str(tmp_path / "g")], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stdout + r.stderr
    answer = json.loads((tmp_path / "g.json").read_text())
    rows = list(csvlib.DictReader((tmp_path / "g.csv").open()))
    local = Guide(planner, dyn, valves, path).plan()
    assert len(rows) == len(path) == len(answer["points"])
    assert np.allclose(answer["guide"]["command_b"], local.command_b, atol=1e-9)
    assert np.allclose([float(row["command_a_1"]) for row in rows], local.command_a[:, 0], atol=1e-5)
    assert [row["status"] for row in rows] == [p.plan.status for p in local.points]
    body = tmp_path / "path.json"  # the same path as a /v1/plan/trajectory body
    target = {"kind": "direction", "direction": [float(v) for v in c], "stiffness": K}
    points = [
        {"t": float(t), "q": [float(v) for v in q], "target": target}
        for t, q in zip(path.t, path.q, strict=True)
    ]
    body.write_text(json.dumps({"wearer": WEARER, "points": points}))
    r = subprocess.run([*cmd[:4], str(body)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    again = json.loads((tmp_path / "path.guided.json").read_text())
    assert again["guide"]["command_a"] == answer["guide"]["command_a"]
    bad = subprocess.run(cmd[:5], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--stiffness K (N/m) and --direction" in bad.stderr


def test_the_light_client_s_guide_call_answers_what_the_service_plans(live, rig):
    """exoserve_client's Client.guide sends mode guide and reads the answer's guide; a wrong
    argument is its own ArgumentError before anything is sent."""
    import sys

    from tests.conftest import ROOT

    src = str(ROOT / "clients" / "python" / "src")
    sys.path.insert(0, src)
    try:
        from exoserve_client import ArgumentError, Client, direction
    finally:
        sys.path.remove(src)
    arm, planner, dyn, valves, c = rig
    path = _path(0.5, c)
    local = Guide(planner, dyn, valves, path).plan()
    with Client(live, timeout=120) as client:
        answer = client.guide(path.t, path.q, direction(c, K), wearer=WEARER)
        assert answer.guide is not None and answer.guide.valve_lead is True
        assert np.allclose(answer.guide.command_a, local.command_a, atol=1e-9)
        assert [p.status for p in answer.points] == [p.plan.status for p in local.points]
        with pytest.raises(ArgumentError, match="t has 2 times but q has 3 points"):
            client.guide([0.0, 0.1], path.q[:3], direction(c, K))


def test_the_unity_package_plays_the_service_s_guided_plan(live, rig, tmp_path):
    """Runtime/GuidedExercise.cs under Mono against the live server: it plans the gymnastics
    exercise in mode guide and plays at each 90 Hz frame the in-process plan's command (to
    1e-6 kPa: the C# minimum-jerk path is its own); a two-point request is the service's 422."""
    import shutil
    import subprocess

    from tests.conftest import ROOT, mono_tools

    mcs, json_dll = mono_tools()
    unity = ROOT / "clients" / "unity"
    shutil.copy(json_dll, tmp_path / "Newtonsoft.Json.dll")
    exe = tmp_path / "guide.exe"
    sources = [str(p) for p in sorted((unity / "Runtime").glob("*.cs"))]
    sources.append(str(unity / "Tests~" / "Guide" / "GuideRun.cs"))
    build = [mcs, "-nologo", "-warnaserror+", f"-out:{exe}", f"-r:{tmp_path / 'Newtonsoft.Json.dll'}"]
    r = subprocess.run(
        [*build, "-r:System.Net.Http.dll", *sources], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stdout + r.stderr
    arm, planner, dyn, valves, c = rig
    args = ["mono", str(exe), live, "1.0", WEARER, *(repr(float(v)) for v in c)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    got = json.loads(r.stdout)
    t, q, qd, qdd = exercise(1.0, 90.0)
    assert got["count"] == len(t) and np.allclose(got["times"], t)
    local = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(c, K))).plan()
    want = np.concatenate([local.command_a, local.command_b], axis=1)
    assert np.abs(np.array(got["played"]) - want).max() < 1e-6
    assert set(got["statuses"]) <= {"Ok", "RateLimited"} and sum(got["statuses"].values()) == len(t)
    assert got["statuses"] == {"Ok" if k == "ok" else "RateLimited": v for k, v in local.statuses.items()}
    assert "at least 3 points" in got["refused"]


def _sample_build(out) -> Path:
    """guidesample.exe: UnityEngine's stand-in, Runtime/ and the sample (UNITY_5_3_OR_NEWER, as
    Unity builds them, warnings as errors) and Tests~/Guide/GuideSample.cs, in ``out``."""
    import shutil
    import subprocess

    from tests.conftest import ROOT, mono_tools

    mcs, json_dll = mono_tools()
    unity = ROOT / "clients" / "unity"
    shutil.copy(json_dll, out / "Newtonsoft.Json.dll")
    refs = [f"-r:{out / 'Newtonsoft.Json.dll'}", "-r:System.Net.Http.dll"]
    stub = [mcs, "-nologo", "-target:library", f"-out:{out / 'UnityEngine.dll'}", "-r:System.Net.Http.dll"]
    runs = [[*stub, str(unity / "Tests~" / "UnityStub" / "UnityEngine.cs")]]
    sources = [str(p) for d in ("Runtime", "Samples~/RubberBand") for p in sorted((unity / d).glob("*.cs"))]
    lib = [mcs, "-nologo", "-warnaserror+", "-target:library", "-define:UNITY_5_3_OR_NEWER"]
    runs.append([*lib, f"-out:{out / 'Exoserve.dll'}", f"-r:{out / 'UnityEngine.dll'}", *refs, *sources])
    exe = [
        mcs,
        "-nologo",
        "-warnaserror+",
        f"-out:{out / 'guidesample.exe'}",
        f"-r:{out / 'UnityEngine.dll'}",
    ]
    runs.append(
        [*exe, f"-r:{out / 'Exoserve.dll'}", *refs, str(unity / "Tests~" / "Guide" / "GuideSample.cs")]
    )
    for cmd in runs:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
    return out / "guidesample.exe"


def test_the_unity_sample_s_robot_in_charge_mode_plays_the_offline_plan(live, rig, tmp_path):
    """The sample's GuidedExerciseHand, driven frame by frame as Unity would against the live
    server: it ramps to the exercise's start, then every frame's command is one of the service's
    commands, in the plan's order; a wearer the service does not know turns it safe, saying why."""
    import subprocess

    exe = _sample_build(tmp_path)
    arm, planner, dyn, valves, c = rig
    direction = [repr(float(v)) for v in c]
    r = subprocess.run(
        ["mono", str(exe), live, WEARER, "1.0", "60", *direction],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    got = json.loads(r.stdout)
    assert got["phases"][-2:] == ["ramping to the exercise's start", "guiding"], got["phases"]
    t, q, _, _ = exercise(1.0, 90.0)
    local = Guide(planner, dyn, valves, GuidedPath(t, q, DirectionTarget(c, K))).plan()
    want = np.concatenate([local.command_a, local.command_b], axis=1)
    at = 0  # the plan's points it plays, in order (the still start's points share one command)
    for p in np.array(got["played"]):
        same = np.flatnonzero(np.abs(want - p).max(axis=1) < 1e-6)
        assert same.size and same.max() >= at, (p, same, at)
        at = int(same[same >= at].min())
    assert len(got["played"]) == 60 and at > 0
    r = subprocess.run(
        ["mono", str(exe), live, "nobody", "1.0", "5", *direction],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    got = json.loads(r.stdout)
    assert got["phases"][-1] == "safe" and "422" in got["last_status"] and got["pressure_a"] == [0.0] * 4


def test_exoserve_guide_exits_1_where_a_point_cannot_hold_the_path(tmp_path):
    """A guide whose points are `infeasible` (here: a supply of 40 kPa, too little to hold the arm
    against gravity) is still written, but `exoserve guide` exits 1 and names the first such
    point, so a script that drives the arm from the files stops; the same path on the packaged
    supply exits 0."""
    import csv as csvlib
    import subprocess
    import sys

    from exoserve.calibration.params_file import base_text

    weak = tmp_path / "weak.toml"
    text = base_text(None)  # the packaged parameter file
    assert "max_kpa = 600.0" in text
    weak.write_text(text.replace("max_kpa = 600.0", "max_kpa = 40.0", 1))
    src = tmp_path / "still.csv"
    src.write_text("t,q1,q2,q3,q4\n" + "".join(f"{0.1 * i!r},0.6,1.2,0.9,0.3\n" for i in range(6)))
    cmd = [sys.executable, "-m", "exoserve.cli", "guide", str(src), "--stiffness", "100", "--direction=1,0,0"]
    r = subprocess.run(
        [*cmd, "--config", str(weak), "--out", str(tmp_path / "weak")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    rows = list(csvlib.DictReader((tmp_path / "weak.csv").open()))
    assert [row["status"] for row in rows] == ["infeasible"] * 6  # written all the same
    assert "6 of 6 points cannot hold the path" in r.stderr and "point 0, t = 0 s, infeasible" in r.stderr
    ok = subprocess.run([*cmd, "--out", str(tmp_path / "ok")], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    statuses = {row["status"] for row in csvlib.DictReader((tmp_path / "ok.csv").open())}
    assert not statuses & {"infeasible", "unstable", "timed_out"}, statuses
