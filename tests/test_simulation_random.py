"""The random scenes (``exoserve simulate --random``): drawn reachable, run honestly.

Independent oracles: the service's own planner and the reference-posture IK, walked along each
drawn scene's line afresh (not through the drawing's code path); the ranges of issue 29. No
timings."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning.posture import ReferencePosture
from exoserve.simulation.random_scenes import MIN_STRETCH, draw_scenes, format_random
from exoserve.simulation.run import Simulator
from exoserve.simulation.scenario import joint_motion_per_metre
from exoserve.simulation.summary import NEAR_SINGULAR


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
