"""Property test: any valid input plans without a crash, every output finite and in range."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exoserve.errors import InputError
from exoserve.planning.planner import STATUSES, Previous
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget

finite = st.floats(-1e3, 1e3, allow_nan=False)
vec3 = st.lists(finite, min_size=3, max_size=3)
stiffness = st.floats(1e-3, 1e7)


@st.composite
def targets(draw):
    """A function building a target (built inside the test: a zero direction is refused there)."""
    kind = draw(st.sampled_from(["direction", "band", "matrix", "min_stiffness"]))
    if kind == "direction":
        d, k = draw(vec3), draw(stiffness)
        return lambda: DirectionTarget(d, k)
    if kind == "band":
        a, k = draw(vec3), draw(stiffness)
        return lambda: BandTarget(a, k)
    if kind == "matrix":
        a = np.array(draw(st.lists(st.floats(-30, 30), min_size=9, max_size=9))).reshape(3, 3)
        m = a @ a.T + np.eye(3) * draw(st.floats(1.0, 1e3))
        return lambda: MatrixTarget(m)
    n = draw(st.integers(1, 4))
    dirs, ks = [draw(vec3) for _ in range(n)], [draw(stiffness) for _ in range(n)]
    return lambda: MinStiffnessTarget(dirs, ks)


@given(
    u=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
    target=targets(),
    force=st.none() | st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
    smooth=st.booleans(),
    prev=st.lists(st.floats(0.0, 600.0), min_size=8, max_size=8),
)
@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_any_valid_input_plans_or_is_refused_clearly(planner, right, u, target, force, smooth, prev):
    q = right.joints.qmin + np.array(u) * (right.joints.qmax - right.joints.qmin)
    previous = Previous(np.array(prev[:4]), np.array(prev[4:])) if smooth else None
    try:
        r = planner.plan(q, target(), force, "smooth" if smooth else "min_pressure", previous)
    except InputError as exc:  # singular poses, zero directions: refused with a message
        assert str(exc)
        return
    assert r.status in STATUSES
    for arr in (
        r.pressure_a,
        r.pressure_b,
        r.joint_torque,
        r.joint_stiffness,
        r.cartesian_stiffness,
        r.cartesian_compliance,
    ):
        assert np.all(np.isfinite(arr))
    assert np.all((r.pressure_a >= 0) & (r.pressure_a <= 600) & (r.pressure_b >= 0) & (r.pressure_b <= 600))
    if r.status != "infeasible":
        np.testing.assert_allclose(r.joint_torque, r.torque_command, atol=1e-7)
    if r.achieved_along is not None:
        assert np.all(np.isfinite(r.achieved_along)) and np.all(r.achieved_along > 0)
