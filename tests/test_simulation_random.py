"""The random scenes (``exoserve simulate --random``): drawn reachable, run honestly.

Independent oracles: the service's own planner and the reference-posture IK, walked along each
drawn scene's line afresh (not through the drawing's code path); the ranges of issue 29. No
timings."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from exoserve.model.config import load_config, parse_config
from exoserve.planning import render
from exoserve.planning.posture import ReferencePosture
from exoserve.planning.render import PassivityObserver
from exoserve.simulation.band import Band
from exoserve.simulation.random_scenes import MIN_STRETCH, draw_scenes, format_random
from exoserve.simulation.run import Simulator
from exoserve.simulation.scenario import FollowedPath, joint_motion_per_metre, load_scene_file, scenarios
from exoserve.simulation.summary import INJECTING, NEAR_SINGULAR, summarize
from exoserve.simulation.user import HandCoupling, StretchPath


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator()


def test_every_drawn_scene_is_reachable_along_its_whole_stretch(sim):
    # seed 29's first two draws were a start whose every plan was saturated_low and a line of
    # saturated_high plans at 9.6 rad/m: the drawing kept them (it only asked the planner not
    # to refuse the pull), and their runs measured the arm's limits, not a controller
    refused: dict[str, int] = {}
    scenes = draw_scenes(4, 29, [0.3], refused=refused)
    assert sum(refused.values()) > 0 and all(k.startswith("less than 5 cm") for k in refused)
    for scene in scenes:
        sc = scene.scenarios[0]
        assert MIN_STRETCH <= sc.path.stretch <= min(sc.stretch_asked, 0.25) + 1e-12
        x0 = sim.arm.chain.position(sc.start)
        ik = ReferencePosture(sim.arm, sc.start, iterations=8)
        q = sc.start
        for s in np.linspace(0.0, sc.path.stretch, 9):
            q, miss = ik.solve(x0 + s * sc.path.direction, q)
            assert miss < 1e-4
            assert np.all(q >= sim.arm.joints.qmin) and np.all(q <= sim.arm.joints.qmax)
            assert joint_motion_per_metre(sim.arm, q, sc.path.direction) <= NEAR_SINGULAR * 1.01
            assert sim.planner.plan(q, sc.band.target()).status == "ok"


def test_the_random_table_says_how_many_draws_were_drawn_again():
    refused = {
        "less than 5 cm reachable (plan saturated_high)": 3,
        "less than 5 cm reachable (near-singular line)": 2,
    }
    text = format_random([], 0, 1, refused)
    assert text.splitlines()[-1] == (
        "drawn again (not reachable): 5 (3 less than 5 cm reachable (plan saturated_high); "
        "2 less than 5 cm reachable (near-singular line))"
    )


def test_the_passivity_observer_backs_off_on_energy_rising_toward_its_threshold():
    # 1 uJ below the threshold and rising at 1 mW: without a look-ahead it holds; looking ahead
    # by 2 x 40 ms the energy is 79 uJ above it, so it backs off (one frame's worth of the share)
    blind, ahead = PassivityObserver(), PassivityObserver()
    for obs, horizon in ((blind, 0.0), (ahead, 0.04)):
        obs.update(-2e-6 - 1e-5, 0.01, lag=horizon)
        obs.update(-2e-6, 0.01, lag=horizon)  # rose 10 uJ over the frame: 1 mW
    assert blind.alpha == 1.0 and blind.backed_off == 0
    assert ahead.backed_off == 1 and ahead.alpha == pytest.approx(1.0 - 0.01 / ahead.back_off)
    falling = PassivityObserver()
    falling.update(5e-5, 0.01, lag=0.04)
    falling.update(-2e-6, 0.01, lag=0.04)  # below and falling: no look-ahead rise
    assert falling.backed_off == 1  # the first frame only (above); then it recovers
    assert falling.alpha == pytest.approx(1.0 - 0.01 / falling.back_off + 0.01 / falling.recover)


def test_the_look_ahead_keeps_a_random_scene_passive_that_the_blind_observer_does_not(monkeypatch):
    # seed 7's 24th scene (valves 10-80 ms): the observer that waited for the energy itself backed
    # off a valve lag late and the run put energy into the user (with the intended motion by the
    # clock, as then: by the wearer's progress the blind observer keeps this scene passive too).
    # With the lead aimed at the frame's mean (the harder lead before issue 29's budget): with
    # the lead aimed at the frame's pressure course the blind observer keeps this scene passive,
    # and no scene of seeds 29 and 8080 (50 each) injects with it either
    monkeypatch.setattr(render, "lead_share", render.mean_reach)
    scene = draw_scenes(24, 7, [0.3])[23]
    data = load_config().model_dump()
    data["valves"]["time_constant"] = scene.valve_time_constant
    data["controller"]["intent_index"] = "clock"
    # ... and the observer's horizon then, 0.1 s: with the default 0.15 s (less damping) these
    # harder settings put 0.3 mJ into the user even with the look-ahead (the default settings
    # keep all 50 of seed 7's scenes passive, docs/simulation.md)
    data["controller"]["observer_horizon"] = 0.1
    sim = Simulator(parse_config(data, "scene"), user=HandCoupling(scene.user_stiffness, 30.0))
    sc = scene.scenarios[0]
    energy = {}
    for lookahead in (0.0, render.OBSERVER_LOOKAHEAD):
        monkeypatch.setattr(render, "OBSERVER_LOOKAHEAD", lookahead)
        energy[lookahead] = summarize(sim.run(sc, sim.controller("render", sc))).injected_energy_j
    assert energy[0.0] > INJECTING
    assert energy[render.OBSERVER_LOOKAHEAD] <= INJECTING


def test_the_redundant_joint_follows_the_converged_reference_on_a_fast_turning_line():
    """Seed 11's 5th scene (a stretch cut at the reach, 7.7 rad/m): for 1.5 cm of hand motion
    the posture closest to the start's moves 10 deg along the redundant motion. Two IK steps a
    frame left the session's reference up to 7.6 deg behind it, and the arm, following that
    reference, ended 10.9 deg from the converged one (``posture_drift``, the random table's
    drift, an 8-step IK of its own; 8.5 deg with the reference's own motion fed forward).
    Iterated to a step of 1e-4 rad: 2.3 deg."""
    from exoserve.simulation.random_scenes import posture_drift, scene_simulator

    cfg = load_config()
    scene = draw_scenes(5, 11, [0.3], cfg)[4]
    sc = scene.scenarios[0]
    drift = {}
    for iterations in (2, cfg.controller.posture_iterations):
        data = cfg.model_dump()
        data["controller"]["posture_iterations"] = iterations
        sim = scene_simulator(scene, parse_config(data, "scene"))
        trace = sim.run(sc, sim.controller("render", sc))
        drift[iterations] = posture_drift(sim, trace.q, trace.x, sc.start, every=10)
    assert drift[2] > 6.0, drift
    assert drift[cfg.controller.posture_iterations] < 4.0, drift


def _turn(t: np.ndarray, velocity: np.ndarray) -> float:
    """The first time [s] at which the velocity along the stretch [m/s] is no longer positive
    after it was (the turn back)."""
    moving = np.flatnonzero(velocity > 1e-9)
    after = np.flatnonzero(velocity[moving[0] :] <= 0.0)
    return float(t[moving[0] + after[0]])


@pytest.mark.parametrize("factor", [0.85, 1.15])
def test_the_followed_intent_turns_back_where_the_wearer_does_not_where_the_clock_says(factor):
    # the scene's intended motion 15 % off the wearer's speed: indexed by the clock it turned
    # back stretch / v * (1 - 1 / factor) from the wearer (here 80-120 ms), its ramps fed
    # forward mid-cruise; indexed by the wearer's progress (estimated from the device's hand, or
    # the wearer's hand as a tracker on it sees it), within a frame or two of the turn
    data = load_config().model_dump()
    runs = {}
    for index in ("clock", "progress", "tracked"):
        data["controller"]["intent_index"] = index
        sim = Simulator(parse_config(data, "scene"))
        sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
        sc = replace(sc, intended=replace(sc.path, speed=0.3 * factor))
        ctl = sim.controller("render", sc)
        trace = sim.run(sc, ctl)
        t = np.array([f.intent.t for f in ctl.frames])
        v = np.array([f.intent.velocity @ sc.path.direction for f in ctl.frames])
        runs[index] = (summarize(trace), abs(_turn(t, v) - _turn(*_user_velocity(sc, t))))
    frame = 1.0 / sim.frame_rate
    assert runs["clock"][1] > 6 * frame
    clock = runs["clock"][0]
    for index in ("progress", "tracked"):
        followed, turn = runs[index]
        assert turn < 2 * frame, index
        assert followed.rms_error_swing_percent < 0.7 * clock.rms_error_swing_percent, index
        assert followed.injected_energy_j <= INJECTING, index


def test_the_tracked_intent_follows_the_wearer_where_the_device_trails_far_behind():
    # gymnastics point 1 (near-singular, saturated): the device's hand trails the wearer's by
    # about 10 mm, so the progress estimated from it (the band's pull over the coupling) turns
    # the intent back some 30 ms late; the wearer's hand, tracked, gives the path's own timing
    # (the scene's intended motion is the wearer's: the clock is exact here)
    data = load_config().model_dump()
    rms = {}
    for index in ("clock", "progress", "tracked"):
        data["controller"]["intent_index"] = index
        sim = Simulator(parse_config(data, "scene"))
        sc = scenarios(
            load_scene_file("band_stretch_point1"), sim.arm, sim.config, sim.user.stiffness, [0.1]
        )[0]
        rms[index] = summarize(sim.run(sc, "render")).rms_error_swing_percent
    # 0.1 m/s, RMS % of the swing: clock = tracked 22.7, progress 27.4 (before the plans were kept
    # within the lead's reach of the valves: 33.8 / 37.4 / 50.9)
    assert rms["tracked"] < 1.2 * rms["clock"]
    assert rms["progress"] > 1.15 * rms["clock"]


def _user_velocity(sc, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _, v = sc.path.at(t)
    return t, v @ sc.path.direction


def test_the_followed_path_feeds_the_ramps_of_the_wearers_own_motion():
    # a hand that moves exactly along the wearer's path (a band too soft to stretch the coupling)
    # while the scene's path is 15 % slow: the followed intent's acceleration pulses fall where
    # the wearer's are, each but a frame's share of its samples
    path = StretchPath(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.15, 0.3, 10.0, 0.2)
    band = Band(np.array([-1.0, 0.0, 0.0]), 1e-9, 0.0)
    follow = FollowedPath(replace(path, speed=0.3 * 0.85), band, 2000.0)
    frame = 1.0 / 90.0
    t = np.arange(0.0, path.duration, frame)
    x, _ = path.at(t)
    intended = np.array([follow(tk + 0.5 * frame, xk, tk)[2][0] for tk, xk in zip(t, x, strict=True)])
    actual = np.array([path.motion(tk + 0.5 * frame)[2][0] for tk in t])
    clock = np.array([replace(path, speed=0.3 * 0.85).motion(tk + 0.5 * frame)[2][0] for tk in t])
    assert np.count_nonzero(actual) >= 8  # four ramps of 30 ms
    wrong = np.count_nonzero(np.abs(intended - actual) > 1e-9)
    assert wrong <= 4  # a frame at each ramp's edge
    assert np.count_nonzero(np.abs(clock - actual) > 1e-9) > 3 * wrong + 4
    follow.reset()  # and a reset run is the same
    again = [follow(tk + 0.5 * frame, xk, tk)[2][0] for tk, xk in zip(t, x, strict=True)]
    assert np.array_equal(again, intended)


def test_the_followed_path_feeds_the_wearers_mean_pace_not_a_ringing_hands_speed():
    # a hand that rings about the wearer's path while cruising (1 mm at 15 Hz: +-0.09 m/s):
    # feeding its frame-to-frame speed forward put energy into a stiff wearer; the fed speed is
    # the wearer's mean pace (0.3 m/s, not the scene's 0.255), far steadier than the hand's
    path = StretchPath(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.15, 0.3, 10.0, 0.2)
    band = Band(np.array([-1.0, 0.0, 0.0]), 1e-9, 0.0)
    follow = FollowedPath(replace(path, speed=0.3 * 0.85), band, 2000.0)
    frame = 1.0 / 90.0
    t = np.arange(0.0, path.pause + path.leg.duration, frame)
    x, _ = path.at(t)
    x[:, 0] += 1e-3 * np.sin(2.0 * np.pi * 15.0 * t)
    fed = np.array([follow(tk + 0.5 * frame, xk, tk)[1][0] for tk, xk in zip(t, x, strict=True)])
    cruise = (t > path.pause + 0.1) & (t < path.pause + path.leg.duration - 0.05)
    hand = np.diff(x[:, 0]) / frame
    assert np.abs(hand[cruise[1:]] - 0.3).max() > 0.05
    assert np.abs(fed[cruise] - 0.3).max() < 0.5 * np.abs(hand[cruise[1:]] - 0.3).max()
    assert np.median(np.abs(fed[cruise] - 0.3)) < 0.01
