"""The rendering session's answers to inputs a lab's client sends now and then: one pose that
is off (a tracker's glitch), frame intervals that are not steady (a browser, a stalled frame).
Each oracle is the session's own answers without the fault, or the monotone approach to a new
plan that a steady client gets; measured first against the session before the mends (the
reference posture went to a corner of the actuation ranges, the plans zig-zagged with the
interval)."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.api.schemas import StreamRequest
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings
from exoserve.planning.render import LEAD_INTERVALS
from exoserve.planning.targets import BandTarget

Q = np.array([0.7, 0.26, 0.78, 0.17])


def _band(k: float) -> dict:
    return {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": k}


@pytest.fixture(scope="module")
def service():
    return Service(ServiceSettings(plan_deadline_ms=60_000))


def _run(service, frames):
    """Each (t [s], q [rad], k [N/m]) through the session: the answers."""
    state, answers = None, []
    for t, q, k in frames:
        req = StreamRequest.model_validate({"q": list(q), "target": _band(k), "t": t, "render": {}})
        answer, _, state = service.render(req, state)
        answers.append(answer)
    return answers


def test_one_glitched_pose_is_taken_at_the_joint_speed_limit_and_said(service):
    """One frame's q 0.3 rad off at J1 (27 rad/s by differences, 90 Hz): the velocity is scaled
    to [controller] max_joint_speed and the answer says so; the reference posture stays near the
    clean run's instead of going to the ranges' corner ([0.08, 0.38, 1.57, 0.13] rad before)."""
    n, glitch = 14, 5
    clean = _run(service, [((i + 1) / 90, Q, 100.0) for i in range(n)])
    off = Q + np.array([0.3, 0.0, 0.0, 0.0])
    hit = _run(service, [((i + 1) / 90, off if i == glitch else Q, 100.0) for i in range(n)])
    limit = service.exo.config.controller.max_joint_speed
    for i in (glitch, glitch + 1):  # the difference into the glitch and out of it
        assert "max_joint_speed" in hit[i]["message"] and f"({limit:g} rad/s" in hit[i]["message"]
    assert "max_joint_speed" not in hit[glitch - 1]["message"]
    assert "max_joint_speed" not in hit[glitch + 2]["message"]
    joints = service.exo.arm("right").joints
    for i in range(n):
        q_ref = np.array(hit[i]["render"]["q_ref"])
        q_clean = np.array(clean[i]["render"]["q_ref"])
        # at most the glitch's own size from the clean reference, and inside the ranges' ends
        assert np.max(np.abs(q_ref - q_clean)) <= 0.35, (i, q_ref, q_clean)
        assert np.all(q_ref > joints.qmin + 1e-3) and np.all(q_ref < joints.qmax - 1e-3), (i, q_ref)
    # after the glitch the answers come back to the clean run's
    assert np.allclose(hit[-1]["pressure_a"], clean[-1]["pressure_a"], atol=2.0)


def test_alternating_frame_intervals_approach_a_new_plan_without_zig_zag(service):
    """A client whose frames alternate 11 and 33 ms apart, the band softened 100 -> 30 N/m at
    frame 5: the plan approaches its new pressures monotonically (501, 537, 411, 446, ... kPa
    before: the lead's frame, and with it the reach, followed each interval)."""
    t, frames = 0.0, []
    for i in range(24):
        t += (0.011, 0.033)[i % 2]
        frames.append((t, Q, 100.0 if i < 5 else 30.0))
    answers = _run(service, frames)
    plan = np.array([a["render"]["plan_pressure_a"][0] for a in answers[5:14]])
    assert np.all(np.diff(plan) <= 1e-6), plan.round(1)
    assert answers[-1]["status"] == "ok"


def test_the_lead_takes_the_typical_interval_of_the_last_few(service):
    """lead_frame (the plan's reach and the valve lead): the renderer's frame at a steady 90 Hz;
    one 0.25 s gap counts as three frames, for LEAD_INTERVALS frames from its own (the old rule,
    the last interval alone, planned the gap's frame as if the next came 0.25 s later); 11/33 ms
    alternating reads 22 ms every frame; a steady 60 Hz client its own 16.7 ms."""
    renderer = service.renderer("right")
    frame = renderer.frame

    def frames(intervals):
        state = renderer.open(BandTarget(np.array([0.35, -0.25, -0.75]), 100.0), Q)
        t, seen = 0.0, []
        for dt in intervals:
            t += dt
            seen.append(renderer.lead_frame(state, t))
            renderer.commanded(state, state.c_last, t, Q)
        return seen

    gap = frames([frame] * 4 + [0.25] + [frame] * (2 * LEAD_INTERVALS))
    assert gap[:4] == [pytest.approx(frame)] * 4
    assert (
        gap[4 : 4 + LEAD_INTERVALS] == [pytest.approx((LEAD_INTERVALS - 1 + 3) * frame / LEAD_INTERVALS)] * 4
    )
    assert gap[4 + LEAD_INTERVALS :] == [pytest.approx(frame)] * (LEAD_INTERVALS + 1)
    alternating = frames([0.011, 0.033] * 6)
    assert alternating[LEAD_INTERVALS:] == [pytest.approx(0.022)] * (12 - LEAD_INTERVALS)
    assert frames([1 / 60] * 6)[1:] == [pytest.approx(1 / 60)] * 5  # (the first: no interval yet)
