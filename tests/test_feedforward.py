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
    # its RNEA runs on a copy without gravity: the chain's own model keeps it
    assert model.gravity.linear[2] < -9.0 and not inv.inertial.gravity.linear.any()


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


def test_a_redundant_motion_of_its_own_moves_the_joints_but_not_the_hand(sim):
    """With a joint velocity and acceleration of the redundant joint's own (any joint vectors:
    their null-space share is taken), the hand still moves as intended (central differences of
    the hand along q(t) = q + v t + a t^2 / 2), and the joints move by that share as well: v and
    a less the least-norm motion are (I - J^+ J) of what was given (J by finite differences)."""
    inv = InverseDynamics(sim.arm.chain, 0.0)
    chain = sim.arm.chain
    rng = np.random.default_rng(9)
    tried = 0
    while tried < 5:
        q = _q_inside(rng, sim)
        h = 1e-4
        jac = np.stack(
            [(chain.position(q + h * e) - chain.position(q - h * e)) / (2 * h) for e in np.eye(4)], axis=1
        )
        if np.linalg.svd(jac, compute_uv=False)[-1] < 0.03:  # near-singular: the damped J^+ leaks
            continue
        tried += 1
        xd, xdd = rng.normal(0, 0.5, 3), rng.normal(0, 5, 3)
        nv, na = rng.normal(0, 2, 4), rng.normal(0, 30, 4)
        v0, a0 = inv.joint_motion_for_hand(q, xd, xdd)
        v, a = inv.joint_motion_for_hand(q, xd, xdd, nv, na)

        def x(t, q=q, v=v, a=a):
            return np.array(chain.position(q + v * t + 0.5 * a * t * t), copy=True)

        assert np.allclose((x(h) - x(-h)) / (2 * h), xd, rtol=1e-4, atol=1e-5)
        assert np.allclose((x(h) - 2 * x(0.0) + x(-h)) / (h * h), xdd, rtol=1e-3, atol=2e-3)
        null = np.eye(4) - np.linalg.pinv(jac) @ jac
        assert np.allclose(v - v0, null @ nv, atol=1e-5)
        assert np.linalg.norm(null @ nv) > 0.1  # a motion of its own indeed
        # the acceleration's least-norm part also changes: the bias Jdot v is the whole v's
        assert np.allclose(jac @ (a - a0 - null @ na), jac @ (a - a0), atol=1e-6)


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


def test_the_passivity_observer_acts_on_a_run_that_injects_energy(sim):
    scene = with_changes(load_scene_file(), stretch=0.08, pause=0.1)
    sc = scenarios(scene, sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    free = sim.run(sc, sim.controller("render", sc, passivity_observer=False))
    assert summarize(free).injected_energy_j > 0.0  # without the observer this run injects
    ctl = sim.controller("render", sc)
    observed = sim.run(sc, ctl)
    assert ctl.observer.damped > 0  # type: ignore[attr-defined]
    assert summarize(observed).injected_energy_j <= 0.0  # and with it, the run is passive


def test_the_kinetic_energy_is_half_v_crba_v(sim):
    rng = np.random.default_rng(5)
    inv = sim.inverse_dynamics
    model = sim.arm.dynamics.model
    data = model.createData()
    for _ in range(5):
        q, v = _q_inside(rng, sim), rng.normal(0.0, 1.0, sim.dynamics.h)
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T
        assert inv.kinetic_energy(q, v) == pytest.approx(0.5 * v @ m @ v, rel=1e-10, abs=1e-14)


def test_the_observer_damps_first_and_backs_off_only_what_damping_cannot_dissipate():
    from exoserve.planning.render import PassivityObserver

    obs = PassivityObserver()
    frame = 1.0 / 90.0
    # no excess: nothing changes
    assert obs.update(-1e-3, frame, kinetic=1e-4, dissipation=0.5) == (1.0, 0.0)
    # an excess the damping can take away within the horizon: the damping for it, the share whole
    alpha, damping = obs.update(2e-3, frame, kinetic=1e-3, dissipation=0.5)
    excess = 2e-3 + obs.reserve * 1e-3 - obs.threshold
    assert alpha == 1.0 and damping == pytest.approx(excess / (0.5 * obs.horizon))
    assert damping < obs.damping_max
    # the kinetic energy alone (nothing injected yet): damping, never the share
    alpha, damping = obs.update(0.0, frame, kinetic=1e-3, dissipation=1e-3)
    assert alpha == 1.0 and damping == obs.damping_max
    # injected and more than the most damping dissipates (a still arm): the share backs off too
    alpha, damping = obs.update(1e-2, frame, kinetic=0.0, dissipation=0.0)
    assert damping == obs.damping_max and alpha == pytest.approx(1.0 - frame / obs.back_off)
    # not measured: both held
    assert obs.update(None, frame) == (alpha, damping)
    # passive again: the damping goes, the share recovers
    alpha2, damping2 = obs.update(-1e-3, frame, kinetic=0.0, dissipation=0.5)
    assert damping2 == 0.0 and alpha2 == pytest.approx(alpha + frame / obs.recover)
    assert (obs.damped, obs.backed_off) == (3, 1)


def test_the_observer_s_damping_torque_is_minus_damping_times_the_measured_velocity(sim):
    """The same frame with and without measured injected energy: the torque commands differ by
    -damping q' at the frame's own q' (not the intended motion's), and the answer says how
    much damping."""
    from exoserve.planning.render import Frame, Intent, Renderer

    sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    target = sc.band.target()
    renderer = Renderer(sim.planner, 1.0 / 90.0, sim.valves, dynamics=sim.inverse_dynamics)
    qd = np.array([0.2, -0.1, 0.3, 0.05])
    intent = Intent(0.0, np.array([0.0, 0.0, 0.0]), np.zeros(3))  # intends no motion at all
    steps = []
    for injected in (None, 5e-3):
        state = renderer.open(target, sc.start)
        steps.append(renderer.step(state, target, Frame(0.0, sc.start, qd, intent, injected)))
    held, damped = steps
    assert held.damping == 0.0 and damped.damping > 0.0
    np.testing.assert_allclose(damped.feedforward - held.feedforward, -damped.damping * qd, atol=1e-12)
    np.testing.assert_allclose(
        damped.plan.torque_command - held.plan.torque_command, -damped.damping * qd, atol=1e-9
    )
    # without the arm's dynamics no damping torque can be made: none is reported, the share backs off
    quasi = Renderer(sim.planner, 1.0 / 90.0, sim.valves)
    state = quasi.open(target, sc.start)
    step = quasi.step(state, target, Frame(0.0, sc.start, qd, intent, 5e-3))
    assert step.damping == 0.0 and step.alpha < 1.0 and not np.any(step.feedforward)
    bad = Frame(0.0, sc.start, np.array([np.nan, 0.0, 0.0, 0.0]), intent, 5e-3)
    with pytest.raises(InputError, match="qd"):
        renderer.step(renderer.open(target, sc.start), target, bad)


def test_the_feedforward_share_scales_the_arm_s_inverse_dynamics(sim):
    """The same frame (an intended acceleration, the observer off so its share alpha stays 1)
    with the whole inverse dynamics and with the parameter file's share: the torques fed
    forward are in that ratio, and the whole one is the inverse dynamics at the frame's
    reference posture."""
    from exoserve.planning.render import Frame, Intent, Renderer

    sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    target = sc.band.target()
    intent = Intent(0.0, 0.2 * sc.path.direction, 3.0 * sc.path.direction)
    share = sim.config.controller.feedforward_share
    assert 0.0 < share < 1.0
    steps = []
    for s in (1.0, share):
        renderer = Renderer(
            sim.planner,
            1.0 / 90.0,
            sim.valves,
            dynamics=sim.inverse_dynamics,
            observe=False,
            feedforward_share=s,
        )
        state = renderer.open(target, sc.start)
        steps.append(renderer.step(state, target, Frame(0.0, sc.start, None, intent, None)))
    whole, part = steps
    assert whole.alpha == part.alpha == 1.0 and np.max(np.abs(whole.feedforward)) > 1e-3
    np.testing.assert_allclose(part.feedforward, share * whole.feedforward, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(whole.q_ref, part.q_ref, atol=1e-12)


def test_the_parameter_file_s_share_reserve_and_horizon_reach_the_simulated_and_served_sessions(tmp_path):
    from importlib import resources

    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    text = resources.files("exoserve.data").joinpath("default.toml").read_text("utf-8")
    for old, new in (
        ("feedforward_share = 0.9 ", "feedforward_share = 0.7 "),
        ("observer_reserve = 1.0 ", "observer_reserve = 0.25"),
        ("observer_horizon = 0.15 ", "observer_horizon = 0.4  "),
    ):
        assert text.count(old) == 1
        text = text.replace(old, new)
    path = tmp_path / "changed.toml"
    path.write_text(text, "utf-8")
    sim = Simulator(load_config(path))
    sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    ctl = sim.controller("render", sc)
    ctl.reset()
    assert ctl.session.feedforward_share == 0.7 and ctl.state.observer.reserve == 0.25
    assert ctl.state.observer.horizon == 0.4
    renderer = Service(ServiceSettings(config=path)).renderer("right")
    state = renderer.open(sc.band.target(), sc.start)
    assert renderer.feedforward_share == 0.7 and state.observer.reserve == 0.25
    assert state.observer.horizon == 0.4


def test_the_session_plans_at_the_converged_reference_posture(sim):
    """The reference posture a frame plans at is the posture closest to the preferred one for
    the frame's hand position (an IK of 200 steps from the start, to a 1e-12 rad step): within
    1e-4 rad, where two steps from the last frame's (the count before) miss it by over 0.25 deg."""
    from exoserve.planning.posture import ReferencePosture
    from exoserve.planning.render import Frame, Renderer

    sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    target = sc.band.target()
    q = sc.start + np.radians([0.0, 15.0, 15.0, 0.0])  # the hand 15 deg of two joints away
    converged, residual = ReferencePosture(sim.arm, sc.start, iterations=200).solve(
        sim.arm.chain.position(q), sc.start, step_tolerance=1e-12
    )
    assert residual < 1e-6
    miss = {}
    for iterations in (2, sim.config.controller.posture_iterations):
        renderer = Renderer(
            sim.planner,
            1.0 / 90.0,
            sim.valves,
            posture_iterations=iterations,
            posture_tolerance=sim.config.controller.posture_tolerance,
        )
        step = renderer.step(renderer.open(target, sc.start), target, Frame(0.0, q))
        miss[iterations] = float(np.abs(step.q_ref - converged).max())
    assert miss[sim.config.controller.posture_iterations] < 1e-4, miss
    assert miss[2] > np.radians(0.25), miss


def test_the_feedforward_moves_the_arm_with_a_reference_swinging_along_the_redundant_motion(monkeypatch):
    """Seed 11's 5th random scene: near the reach the reference posture swings about 10 deg along
    the redundant motion for 1.5 cm of hand motion. Fed forward with the reference's own
    null-space velocity and acceleration (differences of the frames' references), the arm moves
    with it: RMS error and drift both lower than with the least-norm joint motion alone (the
    feedforward before), which left the posture stiffness to drag the arm after it."""
    from exoserve.simulation.random_scenes import draw_scenes, posture_drift, scene_simulator

    cfg = load_config()
    scene = draw_scenes(5, 11, [0.3], cfg)[4]
    sc = scene.scenarios[0]
    sim = scene_simulator(scene, cfg)
    runs = {}
    for own in (True, False):
        if not own:
            least_norm = InverseDynamics.feedforward_for_hand

            def feedforward(self, q, v, a, null_velocity=None, null_acceleration=None):
                return least_norm(self, q, v, a)

            monkeypatch.setattr(InverseDynamics, "feedforward_for_hand", feedforward)
        trace = sim.run(sc, sim.controller("render", sc))
        runs[own] = (summarize(trace), posture_drift(sim, trace.q, trace.x, sc.start, every=10))
    (with_own, drift_own), (least, drift_least) = runs[True], runs[False]
    assert with_own.rms_error_swing_percent < 0.8 * least.rms_error_swing_percent, runs
    assert drift_own < drift_least, runs
    assert with_own.injected_energy_j <= 1e-4, runs


def test_render_meets_the_aims_on_the_near_rest_scene_with_its_observer(sim):
    """docs/simulation.md's aims (assumed valves, % of the swing): 0.3 m/s at most 4 % RMS and
    10 % worst, 1 m/s at most 8 % RMS, and no energy put into the user at either speed."""
    slow, fast = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3, 1.0])
    s03, s1 = (summarize(sim.run(sc, sim.controller("render", sc))) for sc in (slow, fast))
    assert s03.rms_error_swing_percent <= 4.0 and s03.worst_error_swing_percent <= 10.0
    assert s1.rms_error_swing_percent <= 8.0
    assert s03.injected_energy_j <= 1e-4 and s1.injected_energy_j <= 1e-4
