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
from exoserve.simulation.summary import SATURATED_FLAG, along_band, flags, summarize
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


@pytest.mark.parametrize("controller", ["held", "replan", "predict", "render"])
def test_the_scalar_rk4_loop_is_the_plain_rk4_step(sim, controller):
    """The loop's scalar RK4 (exoserve.simulation.stepper, the fast one) against the plain
    NumPy rk4_step it replaced, on the default scene at 1 m/s and on a push: whole runs, every
    column, within 1e-9 (rounding only; a discontinuity in a controller, e.g. an energy
    threshold at rest, would show here)."""
    from exoserve.simulation.user import ForceProfile

    sc = _scenario(sim, speeds=[1.0])
    hold = -sc.band.force(sim.arm.kinematics(sc.start).position[None, :])[0]
    push = ForceProfile(np.array([0.0, 0.2, 0.5]), np.stack([hold, hold + [4.0, 0.0, 3.0], hold]))
    for kw in ({}, {"push": push}):
        fast, plain = sim.run(sc, controller, **kw), sim.run(sc, controller, plain=True, **kw)
        assert fast.t.size == plain.t.size > 400
        assert np.ptp(fast.x, axis=0).max() > 1e-3  # the hand moves (mm at least)
        for name in ("q", "x", "x_user", "p", "p_cmd", "force", "power"):
            np.testing.assert_allclose(
                getattr(fast, name), getattr(plain, name), rtol=0, atol=1e-9, err_msg=name
            )
        assert fast.statuses == plain.statuses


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
        assert {"rms_error_percent", "worst_error_percent", "injected_energy_j", "lag_ms"} <= set(s)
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
        (["--speed", "0"], "argument --speed"),  # (argparse's usage error: the range is the flag's)
        (["--acceleration", "0"], "acceleration"),
        (["--valve-rate", "-5"], "valves.max_rate"),
        (["--lookahead", "-1"], "controller.predict_lookahead"),
    ],
)
def test_cli_names_a_bad_scene_value(args, field, capsys):
    try:
        code = main(["simulate", *args])
    except SystemExit as exc:  # a flag's own range: argparse exits 2
        code = exc.code
    assert code == 2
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


def test_point_1_is_near_a_singularity_and_its_table_says_so(sim, capsys):
    """The gymnastics scene's first point (packaged band_stretch_point1, 200 N/m): the band's
    line runs near a singularity of the arm (elbow at 20 deg), so each metre of the stretch
    takes 18 rad of joint motion, 12x the default scene's; the quasi-static plans cannot render
    it (the joints' damping, inertia and the valves' lag all scale with that joint motion); the
    render controller's feedforward and valve lead do far better; and the table says why."""
    from exoserve.simulation.scenario import joint_motion_per_metre
    from exoserve.simulation.summary import NEAR_SINGULAR, flags, summarize

    sc = _scenario(sim, "band_stretch_point1", speeds=[0.1])
    default = _scenario(sim)
    rate = joint_motion_per_metre(sim.arm, sc.start, sc.path.direction)
    assert rate > 10.0 * joint_motion_per_metre(sim.arm, default.start, default.path.direction)
    # the stretch stops before J1 reaches the end of its range (it did at 5.8 cm, with J2, J4 too)
    assert sc.capped and 0.04 <= sc.path.stretch < 0.058
    replan, render = (summarize(sim.run(sc, name)) for name in ("replan", "render"))
    assert replan.joint_motion_per_m > NEAR_SINGULAR and render.joint_motion_per_m > NEAR_SINGULAR
    assert replan.rms_error_swing_percent > 50.0  # what issue 29 found (64-109 %)
    assert render.rms_error_swing_percent < 0.5 * replan.rms_error_swing_percent
    assert any(f.startswith("near-singular") for f in flags(replan))
    assert any(f.startswith("saturated") for f in flags(replan))
    assert not any(f.startswith("near-singular") for f in flags(summarize(sim.run(default, "held"))))
    args = ["simulate", "--scene", "band_stretch_point1", "--speed", "0.1", "--controller", "replan"]
    assert main(args) == 0
    row = [line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("replan")]
    assert len(row) == 1 and "near-singular 18 rad/m" in row[0] and "saturated" in row[0]


def test_plans_along_point_1s_line_tell_the_truth(sim):
    """Every plan along point 1's line, out past the end of J1's range (where J2 and J4 reach
    theirs too): an ``ok`` plan meets the band's stiffness and holds its torque; a plan with
    every agonist (or antagonist) at the supply's maximum, or with a joint at a range end, is
    never ``ok``. The statuses are true of the posture they are planned at; what a run adds
    (its dynamics) the run's flags say."""
    sc = _scenario(sim, "band_stretch_point1")
    ik = ReferencePosture(sim.arm, sc.start, iterations=6)
    x0, c = sim.arm.chain.position(sc.start), sc.path.direction
    lo, hi, p_max = sim.arm.joints.qmin, sim.arm.joints.qmax, sim.config.pressure.max_kpa
    q, seen = sc.start, set()
    for s in np.arange(0.0, 0.07, 0.002):
        q, _ = ik.solve(x0 + s * c, q)
        plan = sim.planner.plan(q, sc.band.target())
        seen.add(plan.status)
        at_end = bool(np.any((q <= lo + 1e-9) | (q >= hi - 1e-9)))
        all_max = bool(np.all(plan.pressure_a >= p_max - 1e-6) or np.all(plan.pressure_b >= p_max - 1e-6))
        if plan.status == "ok":
            assert not at_end and not all_max
            np.testing.assert_allclose(plan.achieved_along, plan.target_along, rtol=1e-6)
            np.testing.assert_allclose(plan.joint_torque, plan.torque_command, atol=1e-9)
        if at_end or all_max:
            assert plan.status in ("saturated_high", "infeasible"), (s, plan.status)
    assert {"ok", "saturated_high"} <= seen


def test_a_run_that_injects_energy_is_flagged_in_the_table_and_the_figure(sim, tmp_path):
    """render without its passivity observer puts energy into the user on the default scene at
    0.3 m/s with 5 ms valves (with the assumed 30 ms it did until the lead aimed at the frame's
    pressure course, not its mean; with 10 ms until the feedforward moved the arm with its
    reference posture's own motion: +0.0010 J in all, but none along the band) and 1.1 times
    the arm's inverse dynamics fed forward (the parameter file's share of 0.9 keeps it passive);
    predict takes energy out. The table and the figure say which,
    and the figure's loop area is the energy balance (opposite to the summary's injected
    energy, which counts all of the force at the hand, not only its part along the band)."""
    from exoserve.simulation.output import figure_legend, loop_area, write_figure
    from exoserve.simulation.study import format_table
    from exoserve.simulation.summary import flags, summarize

    fast = Simulator(valve_time_constant=0.005)
    sc = _scenario(fast, speeds=[0.3])
    whole = fast.controller("render", sc, passivity_observer=False)
    # 10 % more than the arm's inverse dynamics: compensating more than the arm's own dynamics
    # injects clearly (34 mJ; the whole, 1.0, injects 3 mJ, and how much moves with the lead's
    # details: a lead over the longest of the last four intervals left 0.86 mJ, none along the
    # band; the parameter file's 0.9 keeps this run passive)
    whole.feedforward_share = 1.1
    traces = [fast.run(sc, fast.controller("predict", sc)), fast.run(sc, whole)]
    predict, render = (summarize(tr) for tr in traces)
    assert render.injected_energy_j > 1e-3 and predict.injected_energy_j < -1e-3
    # the parameter file's share: the margin keeps the same run passive without the observer
    shared = summarize(fast.run(sc, fast.controller("render", sc, passivity_observer=False)))
    assert fast.config.controller.feedforward_share == 0.9 and shared.injected_energy_j <= 1e-4
    assert any(f.startswith("injects energy") for f in flags(render))
    assert not any(f.startswith("injects energy") for f in flags(predict))
    rows = format_table([predict, render]).splitlines()
    assert "worst %" in rows[0] and "max" not in rows[0]
    assert "injects energy" in rows[2] and "injects energy" not in rows[1]
    labels, note = figure_legend(traces)
    assert "INJECTS" in labels[1] and "INJECTS" not in labels[0] and "render INJECTS" in note
    area = loop_area(traces[0])
    assert area > 0.0 and abs(area + predict.injected_energy_j) < 0.1 * abs(predict.injected_energy_j)
    assert loop_area(traces[1]) < 0.0
    png = write_figure(traces, tmp_path / "force.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_the_doc_tables_script_rewrites_each_block_and_names_itself(tmp_path):
    """scripts/simulation_tables.py writes a table between its markers, saying which script,
    command and commit made it, leaves the prose around alone, and refuses a doc without the
    block; the doc itself has a block for every table the script makes."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "simulation_tables", root / "scripts" / "simulation_tables.py"
    )
    assert spec is not None and spec.loader is not None
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    doc = tmp_path / "doc.md"
    doc.write_text("before\n<!-- table gentle: old -->\n| old |\n<!-- /table gentle -->\nafter\n", "utf-8")
    tables.write(doc, {"gentle": "| new |"})
    text = doc.read_text("utf-8")
    assert (
        "| old |" not in text
        and "| new |" in text
        and text.startswith("before\n")
        and text.endswith("after\n")
    )
    assert "Generated by `python scripts/simulation_tables.py --write` with the current defaults" in text
    assert "exoserve simulate --acceleration 3" in text
    with pytest.raises(SystemExit, match="no block for table 'random'"):
        tables.write(doc, {"random": "x"})
    ours = (root / "docs" / "simulation.md").read_text("utf-8")
    for name in tables.TABLES:
        assert f"<!-- table {name}:" in ours and f"<!-- /table {name} -->" in ours


def test_the_valve_lead_never_holds_fast_valves_short_of_the_plan():
    """With 0.5 ms valves, rate * tau_v is 1.5 kPa: the lead's clip to that span of the valves'
    state once held each command within 1.5 kPa of the last (28.8 % RMS at 0.3 m/s, against
    1.55 % without the lead). The lead may overshoot the plan by at most that span, but never
    stops short of the plan itself."""
    from exoserve.simulation.summary import summarize

    fast = Simulator(valve_time_constant=0.0005)
    sc = _scenario(fast, speeds=[0.3])
    led = summarize(fast.run(sc, fast.controller("render", sc)))
    plain = summarize(fast.run(sc, fast.controller("render", sc, valve_lead=False)))
    assert plain.rms_error_swing_percent < 3.0
    assert led.rms_error_swing_percent < plain.rms_error_swing_percent + 0.5


def test_the_loops_float_pieces_are_their_numpy_forms(sim):
    """The fast loop's pieces on floats against the NumPy forms they replace (rounding only):
    the valves' step (exactly), the path's intended motion (exactly), the joint motion per metre
    (against least squares, from the chain's Jacobian and from its rows on floats, a singular one
    included), the damped 3x3 solve of the pseudo-inverses and the band's energy and direction."""
    from exoserve.simulation.scenario import joint_motion_per_metre, joint_motion_per_metre_rows
    from exoserve.simulation.stepper import valve_stepper
    from exoserve.stiffness.inverse_dynamics import damped_gram_solve

    rng = np.random.default_rng(7)
    valves = Valves(time_constant=0.03, max_rate=3000.0)
    step = valve_stepper(valves, 1e-3)
    for _ in range(200):  # far commands (the rate binds), near ones, beyond the supply range
        p = rng.uniform(-50.0, 650.0, 8)
        command = p + rng.choice([1.0, 100.0, 1000.0]) * rng.normal(size=8)
        assert step(p.tolist(), command.tolist()) == valves.step(p, command, 1e-3).tolist()
    sc = _scenario(sim, speeds=[0.3])
    times = np.linspace(-0.1, sc.path.duration + 0.1, 997)
    x, v = sc.path.at(times)
    for k, t in enumerate(times):
        xk, vk, _ = sc.path.motion(float(t))
        assert np.array_equal(xk, x[k]) and np.array_equal(vk, v[k])
    dyn = sim.dynamics
    for _ in range(50):
        q = _q_inside(rng, dyn)
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        jac = sim.arm.chain.kinematics(q).jacobian
        least = float(np.linalg.norm(np.linalg.lstsq(jac, c, rcond=None)[0]))
        assert joint_motion_per_metre(sim.arm, q, c) == pytest.approx(least, rel=1e-9)
        r, lam = rng.normal(size=3), 10.0 ** rng.uniform(-9, -2)
        y = damped_gram_solve(jac.tolist(), r.tolist(), lam)
        np.testing.assert_allclose(y, np.linalg.solve(jac @ jac.T + lam * np.eye(3), r), rtol=1e-9)
        # four joints written out: the bits of sum()'s general path (a zero fifth column adds 0.0)
        padded = [row + [0.0] for row in jac.tolist()]
        assert [a.hex() for a in y] == [a.hex() for a in damped_gram_solve(padded, r.tolist(), lam)]
        # the loop's per-frame figure from the step's Jacobian rows, on floats
        per_metre = joint_motion_per_metre_rows(jac.tolist(), c.tolist())
        assert per_metre == pytest.approx(joint_motion_per_metre(sim.arm, q, c), rel=1e-9)
    # a Jacobian of rank 2: J J^T is singular, and the least-squares norm answers
    flat = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    assert joint_motion_per_metre_rows(flat, [0.6, 0.8, 0.0]) == pytest.approx(1.0, rel=1e-12)
    band = sc.band
    for x in rng.normal(0.0, 0.3, (50, 3)):  # the band's energy and direction on floats
        assert band.potential_at(x.tolist()) == pytest.approx(float(band.potential(x)), rel=1e-12, abs=1e-15)
        assert band.potential_at(x) == band.potential_at(x.tolist())
        np.testing.assert_allclose(band.direction_at(x.tolist()), band.directions(x), rtol=0, atol=1e-15)


def test_the_reference_posture_on_floats_is_the_damped_gauss_newton_step(sim):
    """ReferencePosture.solve (floats, one 3x3 solve a step) against the step in NumPy, with the
    pseudo-inverse and the null-space projector formed (module doc of exoserve.planning.posture),
    near a posture as the controllers use it; and a pickled copy solves on its own Data."""
    import pickle

    from exoserve.planning.posture import DAMPING

    arm, dyn = sim.arm, sim.dynamics
    lower, upper = arm.joints.qmin, arm.joints.qmax

    def numpy_solve(x, start, pref, iterations):
        q, free = np.clip(start, lower, upper), np.ones(4, bool)
        for _ in range(iterations):
            kin = arm.chain.kinematics(q)
            jac = kin.jacobian * free
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + DAMPING * np.eye(3))
            null = (np.eye(4) - pinv @ jac) * free
            q_new = q + pinv @ (x - kin.position) + null @ (pref - q)
            free &= ~((q_new < lower) | (q_new > upper))
            q = np.clip(q_new, lower, upper)
        return q, float(np.linalg.norm(x - arm.chain.position(q)))

    rng = np.random.default_rng(8)
    ik = ReferencePosture(arm, _q_inside(rng, dyn))
    copy = pickle.loads(pickle.dumps(ik))
    for _ in range(60):
        start = _q_inside(rng, dyn)
        x = arm.chain.position(start) + rng.normal(0.0, 0.005, 3)  # a few mm away
        pref, iterations = _q_inside(rng, dyn), int(rng.integers(1, 6))
        q, miss = ik.solve(x, start, pref, iterations=iterations)
        q_np, miss_np = numpy_solve(x, start, pref, iterations)
        np.testing.assert_allclose(q, q_np, rtol=0, atol=1e-9)
        assert miss == pytest.approx(miss_np, abs=1e-12)
        q_copy, miss_copy = copy.solve(x, start, pref, iterations=iterations)
        assert np.array_equal(q_copy, q) and miss_copy == miss
        # the per-frame path's posture alone (no residual) is the same posture
        assert np.array_equal(ik.reference(x, start, pref, iterations=iterations), q)
    assert copy.data is not ik.data


def test_a_plan_capped_at_the_valves_reach_whose_torque_is_out_of_the_supplys_counts_as_infeasible():
    """Random scene 44 of seed 29 asks, at some frames, torques that no pressure holds. The
    render session caps those plans at the valves' reach, so their status is ``rate_limited``
    (none says ``infeasible``); the summary counts them by their status before the cap, and the
    run's flags say so. Replan, uncapped, has plain ``infeasible`` plans there, counted alike."""
    from exoserve.simulation.random_scenes import draw_scenes, scene_simulator

    scene = draw_scenes(45, 29, (0.3,))[44]
    sim = scene_simulator(scene, load_config())
    sc = scene.scenarios[0]
    trace = sim.run(sc, sim.controller("render", sc))
    assert "infeasible" not in trace.statuses
    hidden = trace.capped_statuses.get("infeasible", 0)
    assert hidden > 0
    summary = summarize(trace)
    assert summary.infeasible_share == pytest.approx(hidden / sum(trace.statuses.values()))
    assert any(f.startswith("infeasible ") for f in flags(summary))
    assert summary.as_dict()["infeasible_share"] == summary.infeasible_share
    plain = sim.run(sc, sim.controller("replan", sc))
    assert plain.statuses.get("infeasible", 0) > 0 and not plain.capped_statuses
    assert summarize(plain).infeasible_share == pytest.approx(
        plain.statuses["infeasible"] / sum(plain.statuses.values())
    )
    # the packaged default scene has none: no flag there
    default = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    assert summarize(Simulator().run(default, "render")).infeasible_share == 0.0


def test_a_plan_capped_at_the_valves_reach_whose_target_is_out_of_the_supplys_counts_as_saturated():
    """At gymnastics point 1 the render session's plans are kept within the lead's reach of the
    valves (``rate_limited`` where that binds); where the plan before the cap was
    ``saturated_*`` (the target out of the supply's reach), the run's saturated share counts it:
    the share is not hidden by the cap (without the count it fell from 37 % to under 10 % at
    0.1 m/s)."""
    sim = Simulator()
    sc = scenarios(load_scene_file("band_stretch_point1"), sim.arm, sim.config, sim.user.stiffness, [0.1])[0]
    trace = sim.run(sc, "render")
    plain = sum(n for s, n in trace.statuses.items() if s.startswith("saturated"))
    assert trace.capped_saturated > 0
    summary = summarize(trace)
    total = sum(trace.statuses.values())
    assert summary.saturated_share == pytest.approx((plain + trace.capped_saturated) / total)
    assert summary.saturated_share > SATURATED_FLAG
