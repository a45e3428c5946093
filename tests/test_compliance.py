"""The joint -> Cartesian stiffness chain against the full nonlinear statics."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.errors import InvalidTarget, SingularConfiguration
from exoserve.stiffness.compliance import (
    cartesian_compliance,
    cartesian_stiffness,
    ellipsoid_from_compliance,
    stiffness_along,
    torque_command,
)
from tests.conftest import random_q


def _holding_pressures(arm, q, rng):
    """Pressures that hold gravity at q (antagonists somewhere inside their interval)."""
    kin = arm.kinematics(q)
    pa, pb = [], []
    for j, qi, ti in zip(arm.joints.joints, q, kin.gravity, strict=True):
        iv = j.interval(qi, ti)
        assert iv.feasible
        a, b = iv.pressures(rng.uniform(iv.p_low, iv.p_high))
        pa.append(a)
        pb.append(b)
    return np.array(pa), np.array(pb)


def _equilibrium(arm, q0, pa, pb, tau0, force):
    """Solve Q_muscles(q) = tau0 - J(q)^T F by Newton (FD Jacobian): the loaded pose."""
    q = q0.copy()
    for _ in range(50):

        def resid(qq):
            return arm.joints.torque(qq, pa, pb) - tau0 + arm.chain.kinematics(qq).jacobian.T @ force

        r = resid(q)
        if np.max(np.abs(r)) < 1e-13:
            break
        eps = 1e-7
        jac = np.array([(resid(q + eps * e) - resid(q - eps * e)) / (2 * eps) for e in np.eye(4)]).T
        q = q - np.linalg.solve(jac, r)
    return q


def test_hand_moves_by_compliance_times_force(arm):
    """model.md §5: hold the pressures, push the hand; it moves by Bc F to first order.

    The gravity load is held at its value at q0: Bc is the muscles' stiffness; gravity's own
    configuration-dependent stiffness dG/dq is not part of it (as in the paper)."""
    rng = np.random.default_rng(20)
    for _ in range(10):
        q0 = random_q(arm, rng, margin=0.15)
        pa, pb = _holding_pressures(arm, q0, rng)
        st = arm.stiffness(q0, pa, pb, stiffness_model="joints")
        kin = arm.kinematics(q0)
        np.testing.assert_allclose(st.joint_torque, kin.gravity, atol=1e-9)
        errors = []
        direction = rng.normal(size=3)
        for scale in (1e-2, 1e-3):
            force = scale * direction
            q = _equilibrium(arm, q0, pa, pb, kin.gravity, force)
            dx = arm.chain.position(q) - kin.position
            predicted = st.cartesian_compliance @ force
            errors.append(np.linalg.norm(dx - predicted) / np.linalg.norm(predicted))
        assert errors[1] < 1e-3
        assert errors[1] < 0.3 * errors[0]  # the error is of second order


def test_stiffness_along_is_one_over_compliance_not_cKc(right):
    rng = np.random.default_rng(21)
    q = random_q(right, rng)
    st = right.stiffness(q, np.full(4, 300.0), np.full(4, 300.0), stiffness_model="joints")
    c = rng.normal(size=3)
    c /= np.linalg.norm(c)
    k = stiffness_along(st.cartesian_compliance, 3.0 * c)  # direction need not be unit
    assert k == pytest.approx(1.0 / (c @ st.cartesian_compliance @ c))
    assert k <= c @ st.cartesian_stiffness @ c + 1e-9  # 1/(c'Bc) <= c'Kc (Cauchy-Schwarz)
    # Along a principal axis the two agree, and equal the principal stiffness.
    e = st.ellipsoid
    for ki, axis in zip(e.stiffness, e.axes, strict=True):
        assert np.linalg.norm(axis) == pytest.approx(1.0)
        assert stiffness_along(st.cartesian_compliance, axis) == pytest.approx(ki, rel=1e-9)
        np.testing.assert_allclose(st.cartesian_stiffness @ axis, ki * axis, rtol=1e-8, atol=1e-8)
    assert list(e.stiffness) == sorted(e.stiffness)
    np.testing.assert_allclose(st.cartesian_stiffness @ st.cartesian_compliance, np.eye(3), atol=1e-9)


def test_compliance_is_linear_in_joint_compliances(right):
    rng = np.random.default_rng(22)
    jac = right.kinematics(random_q(right, rng)).jacobian
    s1, s2 = rng.uniform(0.01, 0.1, 4), rng.uniform(0.01, 0.1, 4)
    np.testing.assert_allclose(
        cartesian_compliance(jac, s1 + 2 * s2),
        cartesian_compliance(jac, s1) + 2 * cartesian_compliance(jac, s2),
        rtol=1e-12,
    )
    expected = sum(s1[i] * np.outer(jac[:, i], jac[:, i]) for i in range(4))
    np.testing.assert_allclose(cartesian_compliance(jac, s1), expected, rtol=1e-12)


def test_torque_command_adds_hand_force(right):
    kin = right.kinematics(np.array([0.5, 0.2, 0.7, 0.1]))
    f = np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(torque_command(kin.gravity, kin.jacobian, f), kin.gravity + kin.jacobian.T @ f)
    assert torque_command(kin.gravity, kin.jacobian, None) is kin.gravity


def test_singular_and_bad_direction(right):
    jac = right.kinematics(np.array([0.3, 0.2, 0.0, 0.0])).jacobian  # stretched arm
    bc = cartesian_compliance(jac, np.full(4, 0.02))
    with pytest.raises(SingularConfiguration, match="stretched"):
        cartesian_stiffness(bc)
    with pytest.raises(SingularConfiguration):
        ellipsoid_from_compliance(np.stack([np.eye(3), bc]))
    with pytest.raises(InvalidTarget, match="non-zero"):
        stiffness_along(np.eye(3), np.zeros(3))


def test_closed_form_inverse_equals_numpy():
    rng = np.random.default_rng(23)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        bc = a @ a.T + 1e-3 * np.eye(3)
        np.testing.assert_allclose(cartesian_stiffness(bc), np.linalg.inv(bc), rtol=1e-8, atol=1e-8)
        e = ellipsoid_from_compliance(bc)
        np.testing.assert_allclose((e.axes.T * e.stiffness) @ e.axes, np.linalg.inv(bc), rtol=1e-8, atol=1e-8)


def test_ellipsoid_axes_are_a_proper_rotation(right):
    """The principal axes come back right-handed (det +1), one pose or a batch: a client can
    build a rotation (a Unity Quaternion) from them; each still an eigenvector of Kc."""
    rng = np.random.default_rng(21)
    comps = []
    for _ in range(40):
        q = np.array([rng.uniform(j.qmin + 0.05, j.qmax - 0.05) for j in right.joints.joints])
        st = right.stiffness(q, rng.uniform(50, 550, 4), rng.uniform(50, 550, 4), stiffness_model="joints")
        comps.append(st.cartesian_compliance)
        e = ellipsoid_from_compliance(st.cartesian_compliance)
        assert np.linalg.det(e.axes) == pytest.approx(1.0, abs=1e-9)
        kc = np.linalg.inv(st.cartesian_compliance)
        for k, a in zip(e.stiffness, e.axes, strict=True):
            np.testing.assert_allclose(kc @ a, k * a, rtol=1e-6, atol=1e-9 * k)
    batch = ellipsoid_from_compliance(np.array(comps))
    np.testing.assert_allclose(np.linalg.det(batch.axes), 1.0, atol=1e-9)
