"""The rendering session's valve model and lead (exoserve.planning.render) against the
simulation's valves (exoserve.simulation.valves) integrated in fine steps: an independent
integration of the same law, dp/dt = clip((p_cmd - p) / tau_v, +-rate)."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning.render import MEAN_OVER_FRAME, valve_lead, valve_response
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


def drive(plans: list[float], clamp: bool = True) -> tuple[list[float], list[float]]:
    """The valves (fine steps) driven by the lead frame after frame toward ``plans`` (one per
    frame, from a valve state at the first): (each frame's end pressure, each frame's mean)."""
    p = plans[0]
    model, before = p, plans[0]
    ends, means = [], []
    for w in plans:
        if clamp:
            (c,) = valve_lead([w], [model], [before], alpha=1.0, frame=FRAME, valves=VALVES)
        else:  # the lead as before: `before` puts the end's bound on the side it never crosses
            (c,) = valve_lead(
                [w], [model], [w - 1e9 if w >= model else w + 1e9], alpha=1.0, frame=FRAME, valves=VALVES
            )
        p, mean = fine(p, c, FRAME)
        model = valve_response([model], [c], FRAME, TAU, RATE)[0]
        ends.append(p)
        means.append(mean)
        before = w
    return ends, means


@pytest.mark.skipif(not MEAN_OVER_FRAME, reason="the lead aims at the frame's mean")
def test_a_step_in_the_plan_does_not_ring():
    plans = [100.0] * 3 + [140.0] * 20
    ends, _ = drive(plans)
    err = np.array(ends[3:]) - 140.0
    assert abs(err[1]) < 0.5  # back on the plan one frame after the step
    assert np.all(np.abs(err[2:]) < 0.5)
    ends_free, _ = drive(plans, clamp=False)
    err_free = np.array(ends_free[3:]) - 140.0
    flips = int(np.sum(np.sign(err_free[1:]) != np.sign(err_free[:-1])))
    assert flips >= 5 and abs(err_free[5]) > 5.0  # the lead without the bound rang


@pytest.mark.skipif(not MEAN_OVER_FRAME, reason="the lead aims at the frame's mean")
def test_on_a_ramp_the_mean_of_each_frame_is_its_plan():
    plans = [100.0 + 2.0 * k for k in range(40)]  # 180 kPa/s
    _, means = drive(plans)
    assert np.allclose(means[10:], plans[10:], atol=0.05)
