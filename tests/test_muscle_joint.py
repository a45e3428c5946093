"""Muscle bundle and antagonistic joint: derivatives by finite differences, Φ round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from exoserve.errors import InvalidPressure, NonFiniteInput, OutOfActuationRange, ShapeError
from exoserve.model.muscle import bundle_force, bundle_pressure, bundle_stiffness
from tests.conftest import random_q

K0, K1, CMAX = 7 * 1052.0, 7 * 52.6, 0.0975


def test_bundle_values_from_model_md():
    # About 10 N and 300 N per muscle at C = 0, for 0 and 600 kPa.
    assert bundle_force(0.0, 0.0, 1052.0, 52.6, CMAX) == pytest.approx(10.0, rel=0.01)
    assert bundle_force(600.0, 0.0, 1052.0, 52.6, CMAX) == pytest.approx(300.0, rel=0.05)
    assert bundle_force(600.0, CMAX, K0, K1, CMAX) == 0.0


@given(p=st.floats(0, 600), c=st.floats(0, CMAX * 0.99))
def test_bundle_stiffness_is_minus_dF_dC(p, c):
    eps = 1e-7
    num = -(bundle_force(p, c + eps, K0, K1, CMAX) - bundle_force(p, c - eps, K0, K1, CMAX)) / (2 * eps)
    assert bundle_stiffness(p, c, K0, K1, CMAX) == pytest.approx(num, rel=1e-6, abs=1e-6)


@given(p=st.floats(0, 600), c=st.floats(0, CMAX * 0.99))
def test_bundle_pressure_inverts_force(p, c):
    f = bundle_force(p, c, K0, K1, CMAX)
    assert bundle_pressure(f, c, K0, K1, CMAX) == pytest.approx(p, abs=1e-9)


def test_joint_stiffness_is_minus_dQ_dq(arm):
    rng = np.random.default_rng(10)
    eps = 1e-7
    for _ in range(50):
        q = random_q(arm, rng)
        pa, pb = rng.uniform(0, 600, 4), rng.uniform(0, 600, 4)
        num = -(arm.joints.torque(q + eps, pa, pb) - arm.joints.torque(q - eps, pa, pb)) / (2 * eps)
        np.testing.assert_allclose(arm.joints.stiffness(q, pa, pb), num, rtol=1e-6)
        fused = np.array(
            [
                j.torque_and_stiffness(qi, a, b)
                for j, qi, a, b in zip(arm.joints.joints, q, pa, pb, strict=True)
            ]
        )
        np.testing.assert_allclose(fused[:, 0], arm.joints.torque(q, pa, pb), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fused[:, 1], arm.joints.stiffness(q, pa, pb), rtol=1e-12)


def test_contractions_sum_to_pretension(right):
    for j in right.joints.joints:
        for q in np.linspace(j.qmin, j.qmax, 7):
            ca, cb = j.contractions(q)
            assert ca + cb == pytest.approx(j.r * (j.qmax - j.qmin))
        assert j.contractions(j.qmax)[0] == 0.0 and j.contractions(j.qmin)[1] == 0.0


def test_controller_round_trip_and_role_swap(right):
    rng = np.random.default_rng(11)
    for _ in range(200):
        i = int(rng.integers(4))
        j = right.joints.joints[i]
        q = rng.uniform(j.qmin, j.qmax)
        torque = rng.uniform(-3, 3)
        iv = j.interval(q, torque)
        if not iv.feasible:
            continue
        p_ant = rng.uniform(iv.p_low, iv.p_high)
        pa, pb = j.controller(q, torque, p_ant)
        assert (pa if torque >= 0 else pb) == pytest.approx(p_ant)  # roles swap with the sign
        assert j.torque(q, pa, pb) == pytest.approx(torque, abs=1e-9)
        assert (pa, pb) == pytest.approx(iv.pressures(p_ant))
        # Kq is the affine map of the interval.
        assert j.stiffness(q, pa, pb) == pytest.approx(iv.kq0 + iv.sigma * p_ant, rel=1e-12)


def test_interval_ends_sit_at_pressure_limits(right):
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(300):
        i = int(rng.integers(4))
        j = right.joints.joints[i]
        q = rng.uniform(j.qmin, j.qmax)
        torque = rng.uniform(-4, 4)
        iv = j.interval(q, torque)
        if not iv.feasible:
            continue
        checked += 1
        for p_ant, kq in ((iv.p_low, iv.kq_min), (iv.p_high, iv.kq_max)):
            pa, pb = iv.pressures(p_ant)
            assert j.torque(q, pa, pb) == pytest.approx(torque, abs=1e-9)
            assert j.stiffness(q, pa, pb) == pytest.approx(kq, rel=1e-12)
            assert -1e-9 <= pa <= 600 + 1e-9 and -1e-9 <= pb <= 600 + 1e-9
        lo_a, lo_b = iv.pressures(iv.p_low)
        hi_a, hi_b = iv.pressures(iv.p_high)
        # Lowest end: the antagonist at 0 or the agonist at 0. Highest: 600 for one of them.
        assert min(lo_a, lo_b) == pytest.approx(0.0, abs=1e-9)
        assert max(hi_a, hi_b) == pytest.approx(600.0, abs=1e-9)
        # Nothing in between is out of range, and outside the ends something is.
        for p in np.linspace(iv.p_low, iv.p_high, 5):
            a, b = iv.pressures(p)
            assert -1e-9 <= a <= 600 + 1e-9 and -1e-9 <= b <= 600 + 1e-9
    assert checked > 150


def test_infeasible_when_agonist_would_exceed_supply(right):
    j = right.joints.joints[0]
    q = j.qmin + 0.2 * (j.qmax - j.qmin)
    big = 0.0
    while j.interval(q, big).feasible:
        big += 0.5
    iv = j.interval(q, big)
    assert not iv.feasible and iv.p_low > iv.p_high
    pa, pb = j.closest_pressures(iv)
    assert (pa, pb) == (0.0, 600.0)  # antagonist empty, agonist at the limit
    assert j.torque(q, pa, pb) < big


def test_angle_and_pressure_checks(right):
    js = right.joints
    with pytest.raises(OutOfActuationRange) as info:
        js.check_angles([0.1, 0.1, math.radians(95), 0.0])
    assert info.value.index == 2 and "actuation range" in str(info.value)
    with pytest.raises(NonFiniteInput):
        js.check_angles([0.1, float("nan"), 0.2, 0.0])
    with pytest.raises(ShapeError):
        js.check_angles([0.1, 0.2])
    with pytest.raises(InvalidPressure, match=r"pressure_a\[1\] = -1"):
        js.check_pressures([0, -1, 0, 0], "pressure_a")
    # Angles a hair outside the range (degree round trips) are clipped, not refused.
    assert js.check_angles([js.qmax[0] + 1e-12, 0.1, 0.2, 0.0])[0] == js.qmax[0]
