"""The wearer's arm in the model (issue 30 items 1 and 4), against oracles written here by hand:
de Leva's table from the parameter file, scaled by the subject, placed on the exo's links by the
empty exo's forward kinematics.

- gravity with the wearer minus without = the segments' weights at their centres (1e-9);
- the inertia CRBA sees = the segments' masses and radii of gyration (1e-9), the whole arm at
  any support;
- gravity and its Hessian scale with support; support 0 plans equal the empty exo's exactly.
"""

from __future__ import annotations

import json

import httpx
import numpy as np
import pinocchio as pin
import pytest
from websockets.sync.client import connect

from exoserve.errors import ConfigError, InputError
from exoserve.model.config import WearerConfig, load_config, parse_config
from exoserve.model.urdf_builder import RIGHT_AXES, build_urdf, mirror_axis
from exoserve.model.wearer import resolve_wearer
from exoserve.planning.planner import Planner, TrajectoryPoint
from exoserve.planning.targets import BandTarget, DirectionTarget
from exoserve.stiffness.exoskeleton import Exoskeleton

CFG = load_config()
EMPTY = Exoskeleton(CFG)
MAN = resolve_wearer(CFG, "male_75kg")
Q_POINTS = [np.radians(d) for d in ((40, 15, 45, 10), (65, 20, 65, 20), (5, 90, 10, -15), (100, 3, 85, 60))]
BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 60.0}


def wearer(**over) -> WearerConfig:
    return MAN.model_copy(update=over)


def by_hand(cfg, w: WearerConfig) -> list[tuple[str, float, float, tuple[float, float, float]]]:
    """(exo link, mass [kg], distance of the centre below the link's joint [m], radii of
    gyration [m]) of each segment, from the table and the subject, written out here."""
    t = cfg.wearer.tables[w.sex]
    s = w.height / t.reference_height
    lu, lf, lh = t.upper_arm.length * s, t.forearm.length * s, t.hand.length * s
    if w.com_reference == "link":
        lu = cfg.robot.upper_arm_length
        f = cfg.robot.forearm_length / (lf + lh)
        lf, lh = lf * f, lh * f
    rows = []
    for link, row, length, start in (
        ("upper_arm", t.upper_arm, lu, 0.0),
        ("forearm", t.forearm, lf, 0.0),
        ("forearm", t.hand, lh, lf),
    ):
        radii = tuple(g * length for g in row.gyration)
        rows.append((link, row.mass_fraction * w.body_mass, start + row.com_fraction * length, radii))
    return rows


def frames(arm_name: str, q: np.ndarray):
    """The empty exo's joint origins o_i, world axes w_i and the two links' rotations at q."""
    arm = EMPTY.arm(arm_name)
    model, data = arm.chain.model, arm.chain.model.createData()
    pin.forwardKinematics(model, data, q)
    ids = [model.getJointId(n) for n in arm.joint_names]
    local = [a if arm_name == "right" else mirror_axis(a) for a in RIGHT_AXES]
    origins = [data.oMi[j].translation.copy() for j in ids]
    axes = [data.oMi[j].rotation @ np.array(a) for j, a in zip(ids, local, strict=True)]
    links = {"upper_arm": (1, data.oMi[ids[1]]), "forearm": (3, data.oMi[ids[3]])}
    return origins, axes, links


def segment_jacobians(cfg, w, arm_name, q):
    """Per segment: mass, centre [m], (3, 4) linear and angular Jacobians, inertia in world."""
    origins, axes, links = frames(arm_name, q)
    out = []
    for link, mass, depth, radii in by_hand(cfg, w):
        last, placement = links[link]
        centre = placement.translation + placement.rotation @ np.array([0.0, 0.0, -depth])
        jv, jw = np.zeros((3, 4)), np.zeros((3, 4))
        for i in range(last + 1):  # the joints before the segment's link move it
            jv[:, i] = np.cross(axes[i], centre - origins[i])
            jw[:, i] = axes[i]
        rot = placement.rotation
        inertia = rot @ np.diag([mass * r**2 for r in radii]) @ rot.T
        out.append((mass, centre, jv, jw, inertia))
    return out


def gravity_by_hand(cfg, w, arm_name, q, share):
    g = cfg.robot.gravity
    return sum(share * m * g * jv[2] for m, _, jv, _, _ in segment_jacobians(cfg, w, arm_name, q))


@pytest.mark.parametrize("arm", ["right", "left"])
@pytest.mark.parametrize("support", [1.0, 0.5, 0.0])
def test_gravity_with_the_wearer_is_the_segments_weight_at_their_centres(arm, support):
    for w in (wearer(support=support), wearer(support=support, sex="female", body_mass=58.0, height=1.62)):
        exo = Exoskeleton(CFG, w)
        for q in Q_POINTS:
            diff = exo.arm(arm).chain.kinematics(q).gravity - EMPTY.arm(arm).chain.kinematics(q).gravity
            np.testing.assert_allclose(diff, gravity_by_hand(CFG, w, arm, q, support), rtol=0, atol=1e-9)


def test_the_centre_of_mass_choice_link_moves_the_centres_onto_the_exo_links():
    w = wearer(com_reference="link")
    exo = Exoskeleton(CFG, w)
    for q in Q_POINTS:
        diff = exo.arm("right").chain.kinematics(q).gravity - EMPTY.arm("right").chain.kinematics(q).gravity
        np.testing.assert_allclose(diff, gravity_by_hand(CFG, w, "right", q, 1.0), rtol=0, atol=1e-9)
    q = Q_POINTS[0]
    by_wearer = Exoskeleton(CFG, MAN).arm("right").chain.kinematics(q).gravity
    by_link = exo.arm("right").chain.kinematics(q).gravity
    assert not np.allclose(by_wearer, by_link, rtol=1e-3)  # the choice is visible


@pytest.mark.parametrize("support", [1.0, 0.3])
def test_crba_holds_the_whole_arm_as_the_radii_of_gyration_say(support):
    w = wearer(support=support)
    exo = Exoskeleton(CFG, w)
    for arm in ("right", "left"):
        dyn, empty = exo.arm(arm).dynamics, EMPTY.arm(arm).chain
        for q in Q_POINTS:
            m_with = pin.crba(dyn.model, dyn.model.createData(), q)
            m_without = pin.crba(empty.model, empty.model.createData(), q)
            m_with, m_without = (
                np.triu(m_with) + np.triu(m_with, 1).T,
                np.triu(m_without) + np.triu(m_without, 1).T,
            )
            expected = sum(
                m * jv.T @ jv + jw.T @ inertia @ jw
                for m, _, jv, jw, inertia in segment_jacobians(CFG, w, arm, q)
            )
            np.testing.assert_allclose(m_with - m_without, expected, rtol=0, atol=1e-9)


def test_gravity_and_its_hessian_scale_with_support():
    q = Q_POINTS[1]
    h = {s: Exoskeleton(CFG, wearer(support=s)).arm("right").chain.statics(q) for s in (0.0, 0.25, 1.0)}
    for part in ("gravity_stiffness",):
        lo, mid, hi = (getattr(h[s], part) for s in (0.0, 0.25, 1.0))
        np.testing.assert_allclose(mid, lo + 0.25 * (hi - lo), rtol=0, atol=1e-9)
    lo, mid, hi = (h[s].kinematics.gravity for s in (0.0, 0.25, 1.0))
    np.testing.assert_allclose(mid, lo + 0.25 * (hi - lo), rtol=0, atol=1e-9)
    empty = EMPTY.arm("right").chain.statics(q)
    assert np.array_equal(h[0.0].gravity_stiffness, empty.gravity_stiffness)
    assert np.linalg.norm(hi - lo) > 1.0  # the relaxed arm's weight is there (N m)


def test_support_zero_plans_equal_the_empty_exos_exactly():
    zero = Exoskeleton(CFG, wearer(support=0.0))
    assert zero.urdf == EMPTY.urdf  # byte for byte
    assert zero.arm("right").dynamics is not zero.arm("right").chain  # the inertia is still the arm's
    empty_planner = Planner(
        EMPTY.arm("right"), CFG.limits, CFG.planning, valves=CFG.valves, controller=CFG.controller
    )
    zero_planner = Planner(
        zero.arm("right"), CFG.limits, CFG.planning, valves=CFG.valves, controller=CFG.controller
    )
    band = BandTarget(np.array(BAND["anchor"]), 60.0)
    for q in Q_POINTS[:2]:
        for target in (band, DirectionTarget(np.array([1.0, 0.0, 0.0]), 300.0)):
            a, b = empty_planner.plan(q, target), zero_planner.plan(q, target)
            assert a.status == b.status
            for field in ("pressure_a", "pressure_b", "torque_command", "joint_stiffness"):
                assert np.array_equal(getattr(a, field), getattr(b, field)), field
    points = [TrajectoryPoint(q, band, None) for q in Q_POINTS[:2]]
    for a, b in zip(empty_planner.plan_trajectory(points), zero_planner.plan_trajectory(points), strict=True):
        assert np.array_equal(a.pressure_a, b.pressure_a) and np.array_equal(a.pressure_b, b.pressure_b)


def test_a_band_plan_with_a_relaxed_wearer_carries_the_arms_weight():
    exo = Exoskeleton(CFG, MAN)
    planner = Planner(
        exo.arm("right"), CFG.limits, CFG.planning, valves=CFG.valves, controller=CFG.controller
    )
    empty = Planner(
        EMPTY.arm("right"), CFG.limits, CFG.planning, valves=CFG.valves, controller=CFG.controller
    )
    band = BandTarget(np.array(BAND["anchor"]), 60.0)
    q = Q_POINTS[0]
    res, res0 = planner.plan(q, band), empty.plan(q, band)
    np.testing.assert_allclose(
        res.torque_command - res0.torque_command, gravity_by_hand(CFG, MAN, "right", q, 1.0), atol=1e-9
    )
    # the muscles hold the command: the forward model's torque at the planned pressures
    st = exo.arm("right").stiffness(q, res.pressure_a, res.pressure_b, res.band_force)
    np.testing.assert_allclose(st.joint_torque, res.torque_command, atol=1e-6)


def test_bad_wearers_are_refused_with_the_field_named():
    with pytest.raises(InputError, match="cuff_forearm.*off the forearm link"):
        Exoskeleton(CFG, wearer(cuff_forearm=0.5))
    with pytest.raises(InputError, match="cuff_upper_arm.*off the upper-arm link"):
        Exoskeleton(CFG, wearer(cuff_upper_arm=0.3))
    with pytest.raises(InputError, match="no profile 'giant'"):
        resolve_wearer(CFG, "giant")
    assert resolve_wearer(CFG, "none") is None and resolve_wearer(CFG, None) is None  # default: empty
    with pytest.raises(InputError, match="share"):
        build_urdf(CFG, MAN, 1.5)
    data = CFG.model_dump()
    bad = json.loads(json.dumps(data))
    bad["wearer"]["profiles"]["male_75kg"]["body_mass"] = -75.0
    with pytest.raises(ConfigError, match="wearer.profiles.male_75kg.body_mass"):
        parse_config(bad)
    bad = json.loads(json.dumps(data))
    bad["wearer"]["default"] = "nobody"
    with pytest.raises(ConfigError, match="nobody"):
        parse_config(bad)


def test_a_service_builds_each_wearers_models_once_and_bounds_the_cache():
    from exoserve.api import schemas
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    service = Service(ServiceSettings(max_wearer_models=2))
    body = {"q": list(Q_POINTS[0]), "target": BAND, "wearer": {"profile": "male_75kg", "support": 0.5}}
    first = service.with_wearer(WearerConfig.model_validate({**MAN.model_dump(), "support": 0.5}))
    for _ in range(3):
        service.plan(schemas.PlanRequest.model_validate(body))
    assert service.with_wearer(wearer(support=0.5))[0] is first[0]  # built once
    for mass in (60.0, 70.0, 80.0):
        service.with_wearer(wearer(body_mass=mass))
    assert len(service._by_wearer) == 2
    assert service.with_wearer("none")[0] is service.exo


# -- over HTTP, one real server ----------------------------------------------------------------
def test_http_plans_with_a_wearer_and_refuses_bad_ones(server):
    q = [float(v) for v in Q_POINTS[0]]
    with httpx.Client(base_url=server, timeout=30) as http:
        info = http.get("/v1/model").json()["wearer"]
        assert info["default"] == "none" and "male_75kg" in info["profiles"]
        segs = info["profiles"]["male_75kg"]["segments"]
        assert [s["name"] for s in segs] == ["upper_arm", "forearm", "hand"]
        assert sum(s["mass"] for s in segs) == pytest.approx(75.0 * (0.0271 + 0.0162 + 0.0061))

        none = http.post("/v1/plan", json={"q": q, "target": BAND})
        man = http.post("/v1/plan", json={"q": q, "target": BAND, "wearer": "male_75kg"})
        own = http.post("/v1/plan", json={"q": q, "target": BAND, "wearer": MAN.model_dump()})
        assert none.status_code == man.status_code == own.status_code == 200
        diff = np.array(man.json()["torque_command"]) - np.array(none.json()["torque_command"])
        np.testing.assert_allclose(diff, gravity_by_hand(CFG, MAN, "right", Q_POINTS[0], 1.0), atol=1e-9)
        assert own.json()["pressure_a"] == man.json()["pressure_a"]

        traj = {"points": [{"q": q, "target": BAND}] * 2, "wearer": "male_75kg_half"}
        traj_answer = http.post("/v1/plan/trajectory", json=traj)
        assert traj_answer.status_code == 200, traj_answer.text
        half = np.array(traj_answer.json()["points"][0]["torque_command"]) - np.array(
            none.json()["torque_command"]
        )
        np.testing.assert_allclose(half, 0.5 * diff, atol=1e-9)

        def refused(wearer_value, *words, raw=None):
            body = raw or json.dumps({"q": q, "target": BAND, "wearer": wearer_value})
            r = http.post("/v1/plan", content=body, headers={"content-type": "application/json"})
            assert r.status_code == 422, (wearer_value, r.text)
            for word in words:
                assert word in r.json()["detail"], (word, r.json()["detail"])

        refused({"profile": "male_75kg", "body_mass": -75.0}, "wearer", "body_mass")
        refused({"profile": "male_75kg", "cuff_forearm": 0.9}, "cuff_forearm", "off the forearm link")
        refused({"profile": "male_75kg", "support": 1.5}, "support")
        refused("giant", "no profile 'giant'", "male_75kg")
        refused({"body_mass": 70.0}, "sex", "name a profile")
        nan = '{"q": %s, "target": %s, "wearer": {"profile": "male_75kg", "support": NaN}}'
        refused(None, "support", raw=nan % (json.dumps(q), json.dumps(BAND)))
        bad_traj = {**traj, "wearer": {"profile": "male_75kg", "cuff_upper_arm": -0.1}}
        r = http.post("/v1/plan/trajectory", json=bad_traj)
        assert r.status_code == 422 and "cuff_upper_arm" in r.text

    from exoserve.client import Client

    with Client(server) as client:
        plan = client.plan(q, BAND, wearer="male_75kg")
        assert plan.pressure_a == man.json()["pressure_a"]
        # the forward model with the same wearer: the muscles hold the command, the band is felt
        st = client.stiffness(q, plan.pressure_a, plan.pressure_b, wearer="male_75kg")
        np.testing.assert_allclose(st.joint_torque, plan.torque_command, atol=1e-6)
        c = np.array(plan.direction)
        assert 1.0 / (c @ np.array(st.cartesian_compliance) @ c) == pytest.approx(60.0, rel=1e-6)
        kin, kin0 = client.kinematics(q, wearer="male_75kg"), client.kinematics(q)
        np.testing.assert_allclose(np.subtract(kin.gravity_torque, kin0.gravity_torque), diff, atol=1e-9)
        planned = client.plan_trajectory([{"q": q, "target": BAND}], wearer="male_75kg_half")
        assert planned.points[0].pressure_a == traj_answer.json()["points"][0]["pressure_a"]

    url = server.replace("http://", "ws://") + "/v1/plan/stream"
    with connect(url, open_timeout=30) as ws:
        ws.send(json.dumps({"id": 1, "q": q, "target": BAND, "wearer": "male_75kg"}))
        answer = json.loads(ws.recv(timeout=30))
        assert answer["id"] == 1 and answer["pressure_a"] == man.json()["pressure_a"]
        ws.send(
            json.dumps({"id": 2, "q": q, "target": BAND, "wearer": {"profile": "male_75kg", "support": -1}})
        )
        error = json.loads(ws.recv(timeout=30))
        assert error["status_code"] == 422 and "support" in error["error"]["detail"]


# -- calibration: support from holding torques --------------------------------------------------
def _torque_csv(path, support, noise, seed=3):
    """Holding torques of the right arm with ``support`` of the 75 kg man's arm, from the hand
    oracle (plus the empty exo's gravity), with Gaussian noise [N m]."""
    rng = np.random.default_rng(seed)
    rows = ["q1_deg,q2_deg,q3_deg,q4_deg,tau1_nm,tau2_nm,tau3_nm,tau4_nm"]
    for _ in range(40):
        deg = rng.uniform([0, 0, 0, -20], [100, 100, 90, 70])
        q = np.radians(deg)
        tau = EMPTY.arm("right").chain.kinematics(q).gravity + gravity_by_hand(CFG, MAN, "right", q, support)
        tau = tau + rng.normal(0.0, noise, 4)
        rows.append(",".join(f"{v:.9g}" for v in (*deg, *tau)))
    path.write_text("\n".join(rows) + "\n")
    return path


def test_calibration_learns_support_with_an_interval(tmp_path):
    from exoserve.calibration import report
    from exoserve.calibration import wearer as cal_wearer

    csv = _torque_csv(tmp_path / "held.csv", 0.62, noise=0.05)
    cal = cal_wearer.calibrate(cal_wearer.read(csv, CFG), CFG, "male_75kg")
    s, half = cal.fit.value("support"), cal.fit.interval("support")
    assert 0.0 < half < 0.02 and abs(s - 0.62) < half
    text = report.wearer_command(csv, "male_75kg", "right", tmp_path / "out")
    assert "support = 0.6" in text
    written = load_config(tmp_path / "out" / "calibrated.toml")
    assert written.wearer.profiles["male_75kg"].support == pytest.approx(s, abs=1e-4)
    assert written.wearer.profiles["female_62kg"] == CFG.wearer.profiles["female_62kg"]
    heavy = _torque_csv(tmp_path / "heavy.csv", 1.4, noise=0.05)
    with pytest.raises(InputError, match="above 1"):
        cal_wearer.calibrate(cal_wearer.read(heavy, CFG), CFG, "male_75kg")
    with pytest.raises(InputError, match="no profile"):
        cal_wearer.calibrate(cal_wearer.read(csv, CFG), CFG, "giant")


# -- item 4: band plans with a wearer -----------------------------------------------------------
def test_band_plans_with_a_wearer_feel_the_band_and_support_zero_changes_nothing():
    from exoserve.experiments.gymnastics import load_scene
    from exoserve.experiments.wearer_stiffness import format_table, wearer_stiffness

    scene = load_scene(None, CFG)
    rows = wearer_stiffness(scene, CFG, MAN)
    for r in rows:
        if r["status_planned"] == "ok":  # the hand feels the band, not the arm
            assert r["planned_along"] == pytest.approx(scene.band_stiffness, rel=1e-6)
        else:  # out of reach: the softest plan is stiffer than the band, said so
            assert r["status_planned"] == "saturated_low" and r["planned_along"] > scene.band_stiffness
        assert r["same_pressures_along"] != pytest.approx(r["empty_along"], rel=1e-3)
    assert "planned" in format_table(rows, "male_75kg")
    for r in wearer_stiffness(scene, CFG, wearer(support=0.0)):
        assert r["same_pressures_along"] == r["empty_along"] and r["planned_along"] == r["empty_along"]
        assert r["planned_total_kpa"] == r["empty_total_kpa"]


def test_the_cli_tables_the_wearers_stiffness_and_fits_support(tmp_path):
    import subprocess
    import sys

    run = [sys.executable, "-m", "exoserve.cli"]
    done = subprocess.run(
        [*run, "gymnastics", "--wearer", "male_75kg"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "wearer: male_75kg (75 kg, support 1)" in done.stdout
    assert "Felt stiffness with the wearer male_75kg" in done.stdout
    done = subprocess.run(
        [*run, "gymnastics", "--wearer", "giant"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode != 0 and "no profile 'giant'" in done.stderr
    csv = _torque_csv(tmp_path / "held.csv", 0.8, noise=0.05)
    out = tmp_path / "cal"
    done = subprocess.run(
        [*run, "calibrate", "wearer", str(csv), "--profile", "male_75kg", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert load_config(out / "calibrated.toml").wearer.profiles["male_75kg"].support == pytest.approx(
        0.8, abs=0.01
    )


def test_a_rendering_session_plans_with_the_messages_wearer():
    """A stream message with ``render`` and ``wearer`` plans in a session whose planner is the
    wearer's and whose feedforward is the wearer's whole arm; without the wearer, the empty exo's."""
    from exoserve.api import schemas
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    service = Service(ServiceSettings())
    msg = {"q": list(Q_POINTS[0]), "target": BAND, "t": 0.0, "render": {"hand_acceleration": [0.5, 0.0, 0.0]}}
    worn = service.renderer("right", "male_75kg")
    assert worn.planner is service.with_wearer("male_75kg")[1]["right"]
    assert worn.dynamics.model is service.with_wearer("male_75kg")[0].arm("right").dynamics.model
    assert (
        service.renderer("right") is not worn
        and service.renderer("right").planner is service.planners["right"]
    )
    with_man, _, _ = service.render(
        schemas.StreamRequest.model_validate({**msg, "wearer": "male_75kg"}), None
    )
    empty, _, _ = service.render(schemas.StreamRequest.model_validate(msg), None)
    ff_man = np.array(with_man["render"]["feedforward_torque"])
    ff_empty = np.array(empty["render"]["feedforward_torque"])
    assert np.all(np.isfinite(ff_man)) and not np.allclose(ff_man, ff_empty)  # the man's arm is heavier
    assert with_man["pressure_a"] != empty["pressure_a"]
