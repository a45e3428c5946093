"""The arm's dynamics fed forward, the runs' integrator, the haptics summaries (docs/simulation.md).

Independent oracles: Pinocchio's CRBA and nonlinear effects for the inverse dynamics, finite
differences of the hand's position for the joint motion, a very slow run for the rendered force,
the energy of a conservative swing at the runs' own step. No timings."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from exoserve.cli import main
from exoserve.errors import InputError
from exoserve.model.config import load_config, parse_config
from exoserve.simulation.band import Band
from exoserve.simulation.run import Simulator, rk4_step
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes
from exoserve.simulation.summary import along_band, stretch, summarize
from exoserve.stiffness.inverse_dynamics import InverseDynamics


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator()


def _q_inside(rng, sim: Simulator) -> np.ndarray:
    dyn = sim.dynamics
    return dyn.qmin + (dyn.qmax - dyn.qmin) * rng.uniform(0.1, 0.9, dyn.h)


def test_the_feedforward_torque_is_crba_times_the_acceleration_plus_the_nonlinear_effects(sim):
    inv = InverseDynamics(sim.arm.chain, 0.3)
    model = sim.arm.chain.model
    data = model.createData()
    rng = np.random.default_rng(7)
    for _ in range(10):
        q, v, a = _q_inside(rng, sim), rng.normal(0, 2, 4), rng.normal(0, 20, 4)
        mass = pin.crba(model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        bias = pin.nonLinearEffects(model, data, q, v)  # C(q, v) v + G(q)
        gravity = pin.computeGeneralizedGravity(model, data, q)
        expected = mass @ a + bias - gravity + 0.3 * v
        assert np.allclose(inv.inertia_coriolis_damping_torque(q, v, a), expected, atol=1e-9)


def test_the_joint_motion_moves_the_hand_as_intended(sim):
    inv = InverseDynamics(sim.arm.chain, 0.0)
    chain = sim.arm.chain
    rng = np.random.default_rng(8)
    for _ in range(5):
        q = _q_inside(rng, sim)
        xd, xdd = rng.normal(0, 0.5, 3), rng.normal(0, 5, 3)
        v, a = inv.joint_motion_for_hand(q, xd, xdd)
        h = 1e-4  # the hand along q(t) = q + v t + a t^2 / 2, by central differences

        def x(t, q=q, v=v, a=a):
            return np.array(chain.position(q + v * t + 0.5 * a * t * t), copy=True)

        assert np.allclose((x(h) - x(-h)) / (2 * h), xd, rtol=1e-4, atol=1e-5)  # damped J^+
        assert np.allclose((x(h) - 2 * x(0.0) + x(-h)) / (h * h), xdd, rtol=1e-3, atol=1e-3)


def test_the_planner_adds_the_feedforward_to_the_torque_command_and_checks_it(sim):
    q = np.radians([40.0, 15.0, 45.0, 10.0])
    target = Band(np.array([0.35, -0.25, -0.75]), 100.0, 0.518).target()
    base = sim.planner.plan(q, target)
    ff = np.array([0.2, -0.1, 0.15, 0.05])
    res = sim.planner.plan(q, target, torque_feedforward=ff)
    assert np.allclose(res.torque_command, base.torque_command + ff, atol=1e-12)
    assert np.allclose(res.joint_torque, res.torque_command, atol=1e-6)  # held by the pressures
    for bad in ([0.1, 0.2], [np.nan, 0, 0, 0], [np.inf, 0, 0, 0]):
        with pytest.raises(InputError, match="torque_feedforward"):
            sim.planner.plan(q, target, torque_feedforward=np.array(bad))


def test_the_runs_integrator_conserves_energy_at_the_runs_step():
    cfg = load_config()
    sim = Simulator(cfg, damping=0.0)
    dyn = sim.dynamics
    q0 = np.radians([40.0, 15.0, 45.0, 10.0])
    plan = sim.planner.plan(q0, Band(np.array([0.35, -0.25, -0.75]), 100.0, 0.15).target())
    p = np.concatenate([plan.pressure_a, plan.pressure_b])
    q, v = q0 + np.radians([4.0, -3.0, 5.0, 6.0]), np.zeros(4)  # released off its equilibrium

    def energy(q, v):
        return dyn.mechanical_energy(q, v) + dyn.muscle_energy(q, p[:4], p[4:])

    e0, dt, kinetic, drift = energy(q, v), cfg.dynamics.step, 0.0, 0.0
    assert dt == 0.001
    for _ in range(int(round(1.0 / dt))):  # 1 s, the step of the runs
        q, v = rk4_step(dyn, q, v, p, dt)
        kinetic = max(kinetic, float(pin.computeKineticEnergy(dyn.model, dyn.data, q, v)))
        drift = max(drift, abs(energy(q, v) - e0))
    assert kinetic > 1e-2  # it swings
    assert drift < 1e-4  # J (the semi-implicit Euler step gains about 0.4 J here)
    assert drift / kinetic < 1e-3


def _near_ideal(cfg):
    data = cfg.model_dump()
    data["valves"]["time_constant"] = 0.001
    data["valves"]["max_rate"] = 1e5
    return parse_config(data, "near-ideal valves")


def test_with_near_ideal_valves_the_feedforward_cancels_the_arms_dynamics():
    sim = Simulator(_near_ideal(load_config()))
    scene = with_changes(load_scene_file(), stretch=0.02, pause=0.1)
    fast, slow = (scenarios(scene, sim.arm, sim.config, sim.user.stiffness, [v])[0] for v in (0.3, 0.01))
    # the feedforward alone (the observer off: it would back off on this run's +0.01 J)
    quasi = sim.run(slow, sim.controller("render", slow, passivity_observer=False))
    f_slow, _ = along_band(quasi)
    s_slow = stretch(quasi)
    out = np.argmax(s_slow)  # the slow run's way out: its force against its stretch
    order = np.argsort(s_slow[:out])
    for name, ff in (("render", True), ("predict", False)):
        run = sim.run(fast, sim.controller(name, fast, feedforward=ff, passivity_observer=False))
        f_fast, _ = along_band(run)
        s_fast = stretch(run)
        moving = s_fast > 0.001  # where the slow run has samples on both sides
        ref = np.interp(s_fast[moving], s_slow[:out][order], f_slow[:out][order])
        rms = float(np.sqrt(np.mean((f_fast[moving] - ref) ** 2)))
        if name == "render":
            assert rms <= 0.5
        else:  # without the feedforward the arm's mass and damping are felt
            assert rms > 0.5


def test_the_summary_in_the_haptics_engineers_terms(sim):
    scene = with_changes(load_scene_file(), stretch=0.05, pause=0.05)
    sc = scenarios(scene, sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    trace = sim.run(sc, "held")
    s = summarize(trace)
    rendered, ideal = along_band(trace)
    rms_n = float(np.sqrt(np.mean((rendered - ideal) ** 2)))
    assert s.rms_error_n == pytest.approx(rms_n)
    assert s.rms_error_swing_percent == pytest.approx(100 * rms_n / (100.0 * sc.path.stretch))
    assert s.saturated_share == 0.0 and s.plan_statuses == {"ok": 1}  # held: one plan, 100 N/m met
    # held's natural stiffness (its plan reaches the band's 100 N/m) is what the user feels
    # going out near the start; coming back the arm's damping and mass add to it
    assert s.slope_out_n_per_m == pytest.approx(100.0, rel=0.1)
    assert np.isfinite(s.slope_back_n_per_m)


def test_the_table_says_worst_and_flags_saturated_runs(capsys):
    assert main(["simulate", "--scene", "band_stretch_preloaded", "--speed", "1", "--stretch", "0.05",
                 "--controller", "held,replan"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "worst %" in out and "max %" not in out
    held = next(line for line in out.splitlines() if line.strip().startswith("held"))
    assert "saturated 100 %" in held  # the preloaded start's plan is saturated_high


def test_random_scenes_are_drawn_reachable_and_reproducible():
    from exoserve.simulation.random_scenes import draw_scenes

    a = draw_scenes(2, 5, [0.3])
    b = draw_scenes(2, 5, [0.3])
    for x, y in zip(a, b, strict=True):
        sx, sy = x.scenarios[0], y.scenarios[0]
        assert np.array_equal(sx.start, sy.start)
        assert np.array_equal(sx.band.anchor, sy.band.anchor)
        assert 0.05 <= sx.path.stretch <= 0.25
        assert 50.0 <= sx.band.stiffness <= 200.0
        assert 0.010 <= x.valve_time_constant <= 0.080
        assert 1000.0 <= x.user_stiffness <= 3000.0


def test_the_passivity_observer_backs_off_on_a_run_that_injects_energy(sim):
    scene = with_changes(load_scene_file(), stretch=0.08, pause=0.1)
    sc = scenarios(scene, sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    free = sim.run(sc, sim.controller("render", sc, passivity_observer=False))
    assert summarize(free).injected_energy_j > 0.0  # without the observer this run injects
    ctl = sim.controller("render", sc)
    observed = sim.run(sc, ctl)
    assert ctl.observer.backed_off > 0  # type: ignore[attr-defined]
    assert summarize(observed).injected_energy_j <= 0.0  # and with it, the run is passive
