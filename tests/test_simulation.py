"""exoserve.simulation: the arm's dynamics, valves, the loop and its files (docs/simulation.md).

Independent oracles: Pinocchio's RNEA and CRBA for ABA, the energy of a conservative run, our
nonlinear statics for a very slow stretch, the valve's closed-form step response. No timings."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from exoserve.cli import main
from exoserve.errors import ConfigError
from exoserve.model.config import load_config, parse_config
from exoserve.planning.posture import ReferencePosture
from exoserve.simulation.dynamics import ArmDynamics
from exoserve.simulation.output import COLUMNS, read_csv
from exoserve.simulation.run import Simulator, rk4_step
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes
from exoserve.simulation.summary import along_band
from exoserve.simulation.valves import Valves
from exoserve.stiffness.statics import equilibrium

ROOT_DATA = Path(__file__).resolve().parents[1] / "exoserve" / "data"


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator()


def _scenario(sim: Simulator, scene_name: str | None = None, **changes):
    scene = with_changes(load_scene_file(scene_name), **changes)
    return scenarios(scene, sim.arm, sim.config, sim.user.stiffness)[0]


def _q_inside(rng, dyn: ArmDynamics) -> np.ndarray:
    return dyn.qmin + (dyn.qmax - dyn.qmin) * rng.uniform(0.1, 0.9, dyn.h)


def test_aba_against_rnea_and_crba(sim):
    dyn = sim.dynamics
    rng = np.random.default_rng(3)
    for _ in range(10):
        q, v, tau = _q_inside(rng, dyn), rng.normal(0, 2, 4), rng.normal(0, 5, 4)
        a = dyn.acceleration(q, v, tau)
        data = dyn.model.createData()
        assert np.allclose(pin.rnea(dyn.model, data, q, v, a), tau, atol=1e-9)
        mass = pin.crba(dyn.model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        bias = pin.nonLinearEffects(dyn.model, data, q, v)  # C(q, v) v + G(q)
        assert np.allclose(mass @ a + bias, tau, atol=1e-9)


def test_muscle_torque_is_the_joint_model_and_the_gradient_of_its_energy(sim):
    dyn, joints = sim.dynamics, sim.arm.joints
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, pa, pb = _q_inside(rng, dyn), rng.uniform(0, 600, 4), rng.uniform(0, 600, 4)
        tau = dyn.muscle_torque(q, pa, pb)
        assert np.allclose(tau, joints.torque(q, pa, pb), rtol=1e-12, atol=1e-12)
        assert np.allclose(
            dyn.muscle_torque_stacked(q, np.concatenate([pa, pb])), tau, rtol=1e-12, atol=1e-12
        )
        eps = 1e-6
        fd = [
            -(dyn.muscle_energy(q + eps * e, pa, pb) - dyn.muscle_energy(q - eps * e, pa, pb)) / (2 * eps)
            for e in np.eye(4)
        ]
        assert np.allclose(fd, tau, rtol=1e-6, atol=1e-8)


def test_energy_is_conserved_with_fixed_pressures_and_no_damping():
    cfg = load_config()
    sim = Simulator(cfg, damping=0.0)
    dyn = sim.dynamics
    q0 = np.radians([40.0, 15.0, 45.0, 10.0])
    plan = sim.planner.plan(q0, load_scene_file() and _band_target())
    p = np.concatenate([plan.pressure_a, plan.pressure_b])
    q, v = q0 + np.radians([4.0, -3.0, 5.0, 6.0]), np.zeros(4)  # released off its equilibrium
    h = dyn.h

    def energy(q, v):
        return dyn.mechanical_energy(q, v) + dyn.muscle_energy(q, p[:h], p[h:])

    e0 = energy(q, v)
    dt, kinetic, drift = 1e-4, 0.0, 0.0
    for _ in range(10000):  # 1 s
        q, v = rk4_step(dyn, q, v, p, dt)
        kinetic = max(kinetic, float(pin.computeKineticEnergy(dyn.model, dyn.data, q, v)))
        drift = max(drift, abs(energy(q, v) - e0))
    assert kinetic > 1e-3  # the arm swings: energy moves between its forms
    assert drift / kinetic < 1e-6


def _band_target():
    from exoserve.simulation.band import Band

    scene = load_scene_file()
    return Band(np.array(scene.anchor), scene.band_stiffness, scene.rest_length).target()


def test_a_very_slow_stretch_with_held_pressures_is_the_nonlinear_statics(sim):
    sc = _scenario(sim, stretch=0.05, speeds=[0.01], pause=0.5, acceleration=0.005)
    trace = sim.run(sc, "held")
    h = sim.dynamics.h
    pa, pb = trace.p[0, :h], trace.p[0, h:]
    assert np.all(trace.p == trace.p[0])  # held
    rendered, _ = along_band(trace)
    worst = 0.0
    for k in np.linspace(0, trace.t.size - 1, 15).astype(int):
        x, q, f_dev = trace.x[k], trace.q[k], trace.force[k]
        c = sc.band.directions(x)

        def miss(alpha, q=q, f_dev=f_dev, c=c, x=x):
            eq = equilibrium(sim.arm, q, pa, pb, -(f_dev + alpha * c))
            assert eq.converged
            return float(c @ (eq.position - x))

        # the extra force along c [N] at which the static equilibrium's hand is where the
        # simulated hand is, along the band (secant iterations)
        a0, g0 = 0.0, miss(0.0)
        a1 = g0 * 100.0 if g0 != 0.0 else 1e-9  # about a 100 N/m band: more pull, less stretch
        g1 = miss(a1)
        for _ in range(6):
            if g1 == g0:
                break
            a0, g0, a1 = a1, g1, a1 - g1 * (a1 - a0) / (g1 - g0)
            g1 = miss(a1)
        worst = max(worst, abs(a1) / abs(rendered[k]))
        assert abs(g1) < 1e-9
    assert worst < 0.005


def test_valve_step_response_lag_and_rate():
    valves = Valves(time_constant=0.03, max_rate=1e9)
    dt, p = 1e-3, np.zeros(8)
    command = np.full(8, 300.0)
    for _ in range(30):
        p = valves.step(p, command, dt)
    assert np.allclose(p, 300.0 * (1.0 - math.exp(-1.0)), rtol=1e-12)  # 63 % after one tau
    slow = Valves(time_constant=0.03, max_rate=1000.0)
    p, trace = np.zeros(8), []
    for _ in range(100):
        p = slow.step(p, command, dt)
        trace.append(p[0])
    rates = np.diff(np.concatenate([[0.0], trace])) / dt
    assert rates.max() <= 1000.0 + 1e-9
    assert np.allclose(rates[:50], 1000.0)  # far from the command the rate binds
    assert trace[-1] < 300.0
    high = slow.step(np.full(8, 599.9), np.full(8, 900.0), dt)
    assert np.all(high == 600.0)  # the supply range


def test_runs_are_deterministic(sim):
    sc = _scenario(sim, stretch=0.05, speeds=[1.0], pause=0.05)
    a, b = sim.run(sc, "predict"), sim.run(sc, "predict")
    ctl = sim.controller("predict", sc)
    c, d = sim.run(sc, ctl), sim.run(sc, ctl)  # one controller, two runs
    for name in ("q", "x", "p", "p_cmd", "force"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
        assert np.array_equal(getattr(a, name), getattr(c, name))
        assert np.array_equal(getattr(a, name), getattr(d, name))
    assert a.statuses == d.statuses


def test_replan_plans_once_a_frame_with_the_services_planner(sim):
    sc = _scenario(sim, stretch=0.05, speeds=[1.0], pause=0.05)
    trace = sim.run(sc, "replan")
    frames = math.floor(trace.t[-1] * sim.frame_rate + 1e-9) + 1
    assert sum(trace.statuses.values()) == frames + 1  # and the start posture's plan
    last = sim.planner.plan(trace.q[0], sc.band.target())
    assert np.allclose(trace.p_cmd[0], np.concatenate([last.pressure_a, last.pressure_b]))


def test_sensor_delay_and_frame_rate_come_from_the_parameter_file():
    data = load_config().model_dump()
    data["controller"] = {"frame_rate": 30.0, "sensor_delay": 0.02}
    cfg = parse_config(data)
    sim = Simulator(cfg)
    sc = _scenario(sim, stretch=0.05, speeds=[1.0], pause=0.05)
    trace = sim.run(sc, "replan")
    changes = np.flatnonzero(np.any(np.diff(trace.p_cmd, axis=0) != 0.0, axis=1))
    assert np.all(np.diff(changes) >= 33)  # at most one new command per 1/30 s


@pytest.mark.parametrize(
    ("table", "key", "value"),
    [
        ("valves", "time_constant", -0.01),
        ("valves", "max_rate", 0.0),
        ("dynamics", "joint_damping", -1.0),
        ("user", "stiffness", float("nan")),
        ("controller", "frame_rate", 0.0),
        ("controller", "sensor_delay", 5.0),
    ],
)
def test_bad_simulation_parameters_name_the_field(table, key, value):
    data = load_config().model_dump()
    data[table][key] = value
    with pytest.raises(ConfigError, match=f"{table}.{key}"):
        parse_config(data)


def test_cli_writes_the_time_series_the_figure_and_the_summary(tmp_path, capsys):
    out = tmp_path / "sim"
    args = [
        "simulate",
        "--speed",
        "1",
        "--stretch",
        "0.05",
        "--controller",
        "held,predict",
        "--out",
        str(out),
    ]
    assert main([*args, "--json"]) == 0
    summaries = json.loads(capsys.readouterr().out)
    assert [s["controller"] for s in summaries] == ["held", "predict"]
    for s in summaries:
        assert {"rms_error_percent", "max_error_percent", "injected_energy_j", "lag_ms"} <= set(s)
        assert s["valve_time_constant_s"] == 0.03 and s["valve_max_rate_kpa_s"] == 3000.0
    assert (out / "force_1mps.png").stat().st_size > 1000
    sim_file = read_csv(out / "predict_1mps.csv")
    assert sim_file.meta["controller"] == "predict" and list(sim_file.columns) == COLUMNS
    assert json.loads((out / "summary.json").read_text())[1]["controller"] == "predict"


def test_cli_refuses_an_unknown_controller(capsys):
    assert main(["simulate", "--controller", "held,telepathy", "--speed", "1"]) == 2
    err = capsys.readouterr().err
    assert "telepathy unknown" in err and "held, replan, predict" in err


def test_cli_valve_overrides_reach_the_summary(capsys):
    args = ["simulate", "--speed", "1", "--stretch", "0.03", "--controller", "replan", "--json"]
    assert main([*args, "--valve-ms", "10", "--valve-rate", "5000"]) == 0
    (summary,) = json.loads(capsys.readouterr().out)
    assert summary["valve_time_constant_s"] == 0.01 and summary["valve_max_rate_kpa_s"] == 5000.0


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--stretch", "-0.1"], "stretch"),
        (["--speed", "0"], "speeds.0"),
        (["--acceleration", "0"], "acceleration"),
        (["--valve-rate", "-5"], "valves.max_rate"),
        (["--lookahead", "-1"], "controller.predict_lookahead"),
    ],
)
def test_cli_names_a_bad_scene_value(args, field, capsys):
    assert main(["simulate", *args]) == 2
    assert field in capsys.readouterr().err


def test_a_scene_file_of_ones_own(tmp_path):
    path = tmp_path / "scene.toml"
    text = (ROOT_DATA / "band_stretch.toml").read_text("utf-8").replace("stretch = 0.20", "stretch = 0.04")
    path.write_text(text, "utf-8")
    assert load_scene_file(path).stretch == 0.04
    path.write_text(text.replace("pause = 0.2", "pause = -1.0"), "utf-8")
    with pytest.raises(ConfigError, match="pause"):
        load_scene_file(path)


def test_the_stretch_stops_at_the_reach_and_says_so(sim):
    sc = _scenario(sim, stretch=0.6)  # beyond the arm's reach along the band's line
    assert sc.capped and 0.1 < sc.path.stretch < 0.6
    q, miss = ReferencePosture(sim.arm, sc.start, iterations=6).solve(
        sc.path.start
        + sc.path.stretch * sc.path.direction
        + sc.band.force(sim.arm.chain.position(sc.start)) / sim.user.stiffness,
        sc.start,
    )
    assert miss < 1e-3


def test_rate_limited_plans_in_the_loop_keep_the_command_within_the_valves_rate(sim):
    # the preloaded start: its plans need more change per frame than the valves make
    sc = _scenario(sim, "band_stretch_preloaded", stretch=0.10, speeds=[1.0], pause=0.05)
    trace = sim.run(sc, sim.controller("predict", sc, rate_limited=True))
    assert trace.statuses.get("rate_limited", 0) > 0
    frames = np.flatnonzero(np.any(np.diff(trace.p_cmd, axis=0) != 0.0, axis=1)) + 1
    commands = trace.p_cmd[np.concatenate([[0], frames])]
    per_frame = sim.valves.max_rate / sim.frame_rate
    assert np.abs(np.diff(commands, axis=0)).max() <= per_frame + 1e-9


def test_the_sensor_delay_plans_from_the_pose_that_old():
    data = load_config().model_dump()
    data["controller"] = {"frame_rate": 90.0, "sensor_delay": 0.02}
    sim = Simulator(parse_config(data))
    sc = _scenario(sim, stretch=0.05, speeds=[1.0], pause=0.05)
    trace = sim.run(sc, "replan")
    # replay the controller by hand: at each frame, the pose of 20 steps before (or the first)
    ctl = sim.controller("replan", sc)
    v = np.gradient(trace.q, trace.dt, axis=0)  # unused by replan; any velocity will do
    frame, k_frames = 1.0 / sim.frame_rate, []
    t_next = 0.0
    for k, t in enumerate(trace.t):
        if t >= t_next - 1e-12:
            k_frames.append(k)
            t_next += frame
    for k in k_frames[:20]:
        pa, pb = ctl.command(trace.q[max(k - 20, 0)], v[max(k - 20, 0)])
        np.testing.assert_array_equal(trace.p_cmd[k], np.concatenate([pa, pb]))


def test_a_push_with_held_pressures_settles_at_the_nonlinear_statics(sim):
    """The user pushes (a force profile, no coupling): from holding the band's pull at the
    start, 6 N more along a diagonal, ramped in over 0.5 s and held. With the pressures held,
    the damped arm settles where the nonlinear statics put it under that force."""
    from exoserve.simulation.user import ForceProfile

    sc = _scenario(sim)
    x0 = sim.arm.kinematics(sc.start).position
    hold = -sc.band.force(x0[None, :])[0]  # the user's force that holds the band's pull
    extra = 6.0 * np.array([0.6, -0.48, 0.64])
    profile = ForceProfile(np.array([0.0, 0.5, 6.0]), np.stack([hold, hold + extra, hold + extra]))
    trace = sim.run(sc, "held", push=profile)
    h = sim.dynamics.h
    pa, pb = trace.p[0, :h], trace.p[0, h:]
    assert np.all(trace.p == trace.p[0])  # held
    assert np.allclose(trace.force[-1], -(hold + extra))  # the force on the user is -F_u
    start = equilibrium(sim.arm, sc.start, pa, pb, hold)
    end = equilibrium(sim.arm, trace.q[-1], pa, pb, hold + extra)
    assert start.converged and end.converged
    np.testing.assert_allclose(trace.x[0], start.position, atol=1e-6)  # it held still at first
    moved = np.linalg.norm(end.position - start.position)
    assert moved > 0.005  # the push moves the hand (millimetres at least)
    np.testing.assert_allclose(trace.x[-1], end.position, atol=0.005 * moved)
    np.testing.assert_allclose(trace.x_user, trace.x)  # no user's hand: the hand itself
    with pytest.raises(ValueError, match="start at 0 s and increase"):
        ForceProfile(np.array([0.0, 0.0]), np.zeros((2, 3)))


def test_cli_plays_a_force_profile_and_names_a_bad_one(tmp_path, capsys):
    push = tmp_path / "push.csv"
    push.write_text("t,fx,fy,fz\n0,0,0,0\n0.3,3,0,-2\n0.6,3,0,-2\n")
    out = tmp_path / "sim"
    args = ["simulate", "--push", str(push), "--controller", "held,replan", "--out", str(out), "--json"]
    assert main(args) == 0
    summaries = json.loads(capsys.readouterr().out)
    assert [s["controller"] for s in summaries] == ["held", "replan"]
    held = read_csv(out / "held_push.csv")
    assert held.meta["controller"] == "held" and (out / "force_push.png").stat().st_size > 1000
    bad = tmp_path / "bad.csv"
    bad.write_text("t,fx,fy,fz\n0.5,0,0,0\n")
    assert main(["simulate", "--push", str(bad)]) == 2
    assert "start at 0 s" in capsys.readouterr().err
    bad.write_text("time,fx,fy,fz\n0,0,0,0\n")
    assert main(["simulate", "--push", str(bad)]) == 2
    assert "t,fx,fy,fz" in capsys.readouterr().err
