"""The random scenes (``exoserve simulate --random``): drawn reachable, run honestly.

Independent oracles: the service's own planner and the reference-posture IK, walked along each
drawn scene's line afresh (not through the drawing's code path); the ranges of issue 29. No
timings."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.model.config import load_config, parse_config
from exoserve.planning import render
from exoserve.planning.posture import ReferencePosture
from exoserve.planning.render import PassivityObserver
from exoserve.simulation.random_scenes import MIN_STRETCH, draw_scenes, format_random
from exoserve.simulation.run import Simulator
from exoserve.simulation.scenario import joint_motion_per_metre
from exoserve.simulation.summary import INJECTING, NEAR_SINGULAR, summarize
from exoserve.simulation.user import HandCoupling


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
    # off a valve lag late and the run put energy into the user
    scene = draw_scenes(24, 7, [0.3])[23]
    data = load_config().model_dump()
    data["valves"]["time_constant"] = scene.valve_time_constant
    sim = Simulator(parse_config(data, "scene"), user=HandCoupling(scene.user_stiffness, 30.0))
    sc = scene.scenarios[0]
    energy = {}
    for lookahead in (0.0, render.OBSERVER_LOOKAHEAD):
        monkeypatch.setattr(render, "OBSERVER_LOOKAHEAD", lookahead)
        energy[lookahead] = summarize(sim.run(sc, sim.controller("render", sc))).injected_energy_j
    assert energy[0.0] > INJECTING
    assert energy[render.OBSERVER_LOOKAHEAD] <= INJECTING
