"""The rendering session's valve model and lead (exoserve.planning.render) against the
simulation's valves (exoserve.simulation.valves) integrated in fine steps: an independent
integration of the same law, dp/dt = clip((p_cmd - p) / tau_v, +-rate)."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning.render import MEAN_OVER_FRAME, lead_share, mean_reach, valve_lead, valve_response
from exoserve.simulation.valves import Valves

TAU, RATE, FRAME = 0.030, 3000.0, 1.0 / 90.0
VALVES = Valves(TAU, RATE, 0.0, 600.0)
FINE = 1e-6  # [s] the reference's step


def fine(p0: float, command: float, seconds: float, valves: Valves = VALVES) -> tuple[float, float]:
    """(the pressure at the end [kPa], its mean over the interval [kPa]) by Valves.step in
    FINE steps."""
    n = int(round(seconds / FINE))
    p, total = np.array([p0]), 0.0
    for _ in range(n):
        q = valves.step(p, np.array([command]), FINE)
        total += 0.5 * float(p[0] + q[0]) * FINE
        p = q
    return float(p[0]), total / (n * FINE)


@pytest.mark.parametrize(
    "p0, command",
    [
        (100.0, 110.0),  # the lag alone (error below rate * tau = 90 kPa)
        (100.0, 400.0),  # the rate binds for the whole frame
        (100.0, 215.0),  # the rate binds, then the lag (the knee within the frame)
        (500.0, 120.0),  # falling
        (50.0, 50.0),
    ],
)
def test_the_valve_model_follows_the_valves_own_law(p0, command):
    for dt in (FRAME, 0.024, 0.002):
        want, _ = fine(p0, command, dt)
        (got,) = valve_response([p0], [command], dt, TAU, RATE)
        assert got == pytest.approx(want, abs=0.02), (p0, command, dt)


def test_a_lag_alone_runs_ahead_of_rate_limited_valves():
    """The model the session used before (a lag alone) is 60 kPa ahead after one frame of a
    300 kPa step; the valves' own law is not."""
    p_end, _ = fine(100.0, 400.0, FRAME)
    lag_alone = 400.0 + (100.0 - 400.0) * np.exp(-FRAME / TAU)
    assert lag_alone - p_end > 50.0
    assert valve_response([100.0], [400.0], FRAME, TAU, RATE)[0] == pytest.approx(p_end, abs=0.02)


def course_error(p0: float, command: float, plan: float, valves: Valves = VALVES) -> float:
    """The integral over a frame of (p(t) - plan)^2 [kPa^2 s] by Valves.step in FINE steps."""
    n = int(round(FRAME / FINE))
    p, total = np.array([p0]), 0.0
    for _ in range(n):
        q = valves.step(p, np.array([command]), FINE)
        total += 0.5 * float((p[0] - plan) ** 2 + (q[0] - plan) ** 2) * FINE
        p = q
    return total


def test_the_lead_makes_each_frames_course_closest_to_its_plan():
    """From the valves' state, the lead's command makes the pressure's course over the frame
    closest to the plan in least squares (the valves in fine steps): 1 kPa more or less does
    worse, where neither the rate nor the supply binds. Aimed at the frame's mean instead (the
    lead before), the course overshoots: its squared error is larger."""
    assert MEAN_OVER_FRAME == 1
    for p0, plan in ((100.0, 104.0), (300.0, 290.0), (50.0, 45.0)):
        (c,) = valve_lead([plan], [p0], alpha=1.0, frame=FRAME, valves=VALVES)
        best = course_error(p0, c, plan)
        assert best < course_error(p0, c + 1.0, plan) and best < course_error(p0, c - 1.0, plan)
        by_mean = p0 + (plan - p0) / mean_reach(FRAME, TAU)
        assert best < course_error(p0, by_mean, plan)
    assert mean_reach(FRAME, TAU) < lead_share(FRAME, TAU) < 1.0  # a gentler lead than the mean's


def test_on_a_ramp_the_lead_keeps_each_frames_mean_near_its_plan():
    """Driven frame after frame toward a ramp of plans (180 kPa/s), the valves (in fine steps,
    the session's model of them updated by valve_response) keep each frame's mean pressure within
    a fraction of a kPa of its plan (the least-squares course weighs the frame's end more than
    its mean does)."""
    plans = [100.0 + 2.0 * k for k in range(40)]
    p = model = plans[0]
    means = []
    for w in plans:
        (c,) = valve_lead([w], [model], alpha=1.0, frame=FRAME, valves=VALVES)
        p, mean = fine(p, c, FRAME)
        model = valve_response([model], [c], FRAME, TAU, RATE)[0]
        means.append(mean)
    assert np.allclose(means[10:], plans[10:], atol=0.5)


def test_the_session_plans_what_the_lead_can_make_near_the_supply_floor():
    """A bundle planned toward 0 kPa cannot be exhausted faster than its lag: the lead's command
    stops at the supply's floor. Planned as if the lead reached any plan, such bundles averaged
    up to 5 kPa above their plans over a frame on the default scene with 71 ms valves (the
    torque error deflected the redundant joint); planned within the lead's reach of the
    valves' model (``Renderer(within_reach=True)``, the default), the simulation's own valves
    average their plans there (every frame's mean of the 1 ms samples, each bundle planned
    below 30 kPa)."""
    from exoserve.simulation.run import Simulator
    from exoserve.simulation.scenario import load_scene_file, scenarios

    worst = {}
    for within in (True, False):
        sim = Simulator(valve_time_constant=0.071)
        sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
        ctl = sim.controller("render", sc)
        ctl.within_reach = within
        plans, times = [], []
        real = ctl.command

        def command(
            q, v, t=0.0, injected=None, wearer_hand=None, real=real, ctl=ctl, plans=plans, times=times
        ):
            out = real(q, v, t, injected, wearer_hand)  # the session's own step, recorded
            plans.append(np.concatenate([ctl.last.pressure_a, ctl.last.pressure_b]))
            times.append(t)
            return out

        ctl.command = command
        trace = sim.run(sc, ctl)
        k = np.rint(np.array(times) / trace.dt).astype(int)
        planned = np.array(plans[:-1])
        means = np.array([trace.p[a:b].mean(axis=0) for a, b in zip(k[:-1], k[1:], strict=True)])
        low = planned < 30.0
        assert low.sum() > 100  # the scene has bundles near the floor
        worst[within] = float(np.abs(means - planned)[low].max())
        if within:
            assert trace.statuses.get("rate_limited", 0) > 0  # where the reach binds, it says so
    assert worst[True] < 2.0, worst
    assert worst[False] > 4.0, worst


def test_the_lead_clips_as_min_and_max_did():
    """valve_lead's clips (conditionals) against min/max written as the formula says: the same
    bits, ties at the lead's reach and the supply's ends included."""
    rng = np.random.default_rng(7)
    span = VALVES.max_rate * VALVES.time_constant
    for _ in range(2000):
        want = rng.choice([0.0, 600.0, *rng.uniform(-50.0, 650.0, 6)], 8).tolist()
        p_model = rng.uniform(0.0, 600.0, 8).tolist()
        if rng.random() < 0.3:  # the plan exactly a reach away
            p_model = [w - span if w > 300.0 else w + span for w in want]
        alpha = float(rng.choice([0.0, 1.0, rng.uniform()]))
        got = valve_lead(want, p_model, alpha=alpha, frame=FRAME, valves=VALVES)
        reach = lead_share(FRAME, TAU)
        ref = []
        for w, pm in zip(want, p_model, strict=True):
            c = w + alpha * (pm + (w - pm) / reach - w)
            c = min(max(c, min(w, pm - span)), max(w, pm + span))
            ref.append(min(max(c, 0.0), 600.0))
        assert [x.hex() for x in got] == [x.hex() for x in ref]
