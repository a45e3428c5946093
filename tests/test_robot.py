"""Pinocchio against independent oracles: finite differences, yourdfpy, hand-derived gravity."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yourdfpy

from exoserve.errors import FrameNotFound, InputError, OutOfActuationRange, OutOfJointLimits, ShapeError
from exoserve.model.robot import RobotModel
from tests.conftest import ROOT, erd_robots_dir, random_q

G = 9.81


def fd_jacobian(f, q, eps=1e-6):
    cols = []
    for i in range(q.size):
        dq = np.zeros_like(q)
        dq[i] = eps
        cols.append((f(q + dq) - f(q - dq)) / (2 * eps))
    return np.array(cols).T


def test_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(arm.chain.lower, arm.chain.upper)
        kin = arm.kinematics(q)
        num = fd_jacobian(arm.chain.position, q)
        np.testing.assert_allclose(kin.jacobian, num, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(kin.position, arm.chain.position(q), atol=1e-15)


def test_positions_agree_with_yourdfpy_for_both_arms(exo):
    urdf = yourdfpy.URDF.load(
        str(ROOT / "urdf" / "exo.urdf"),
        build_scene_graph=True,
        load_meshes=False,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
    )
    rng = np.random.default_rng(2)
    for arm in exo.arms.values():
        for _ in range(60):
            q = rng.uniform(arm.chain.lower, arm.chain.upper)
            urdf.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
            x_ref = urdf.get_transform(arm.hand_frame, "torso")[:3, 3]
            np.testing.assert_allclose(arm.kinematics(q).position, x_ref, atol=1e-12)


def test_zero_pose_hangs_straight_down(exo):
    cfg = exo.config.robot
    length = cfg.upper_arm_length + cfg.forearm_length
    for name, y in (("right", -cfg.shoulder_half_width), ("left", cfg.shoulder_half_width)):
        kin = exo.arm(name).kinematics(np.zeros(4))
        np.testing.assert_allclose(kin.position, [0.0, y, -length], atol=1e-15)
        np.testing.assert_allclose(kin.gravity, 0.0, atol=1e-12)


def test_joint_directions_follow_model_md(right):
    d = math.radians(10)
    x0 = right.kinematics(np.array([0, 0, 0.5, 0])).position
    assert right.kinematics(np.array([d, 0, 0.5, 0])).position[0] > x0[0]  # J1 raises forward
    assert right.kinematics(np.array([0, d, 0.5, 0])).position[1] < x0[1]  # J2 away (right: -y)


def test_mirror_symmetry(exo):
    rng = np.random.default_rng(3)
    m = np.diag([1.0, -1.0, 1.0])
    r, l = exo.arm("right"), exo.arm("left")
    for _ in range(30):
        q = rng.uniform(r.chain.lower, r.chain.upper)
        kr, kl = r.kinematics(q), l.kinematics(q)
        np.testing.assert_allclose(kl.position, m @ kr.position, atol=1e-14)
        np.testing.assert_allclose(kl.jacobian, m @ kr.jacobian, atol=1e-14)
        np.testing.assert_allclose(kl.gravity, kr.gravity, atol=1e-12)


def test_exo_gravity_by_hand_two_poses(exo):
    """Static moments of the four bodies, written out for two poses."""
    c = exo.config.robot
    m1, m2, m3, m4 = c.shoulder_mass, c.upper_arm_mass, c.elbow_mass, c.forearm_mass
    l2, l4 = c.upper_arm_length, c.forearm_length
    g = c.gravity
    arm = exo.arm("right")
    # Pose 1: arm raised forward horizontally (q1 = 90 deg). Body 1 sits on the J1 axis.
    tau = arm.kinematics(np.array([math.pi / 2, 0, 0, 0])).gravity
    expected = [
        g * (m2 * l2 / 2 + m3 * l2 + m4 * (l2 + l4 / 2)) + 0 * m1,
        0.0,
        g * m4 * l4 / 2,
        0.0,
    ]
    np.testing.assert_allclose(tau, expected, atol=1e-12)
    # Pose 2: q1 = 30 deg, q3 = 60 deg: upper arm at 30 deg from vertical, forearm at 90 deg.
    q1, q3 = math.radians(30), math.radians(60)
    tau = arm.kinematics(np.array([q1, 0, q3, 0])).gravity
    lever_upper = math.sin(q1)  # horizontal lever per metre along the upper arm
    lever_fore = math.sin(q1 + q3)
    g1 = g * (
        m2 * l2 / 2 * lever_upper + m3 * l2 * lever_upper + m4 * (l2 * lever_upper + l4 / 2 * lever_fore)
    )
    g3 = g * m4 * l4 / 2 * lever_fore
    np.testing.assert_allclose(tau, [g1, 0.0, g3, 0.0], atol=1e-12)


def test_double_pendulum_gravity_closed_form():
    path = erd_robots_dir() / "double_pendulum_description" / "urdf" / "double_pendulum_simple.urdf"
    root = ET.parse(path).getroot()
    link = {l.get("name"): l for l in root.findall("link")}
    joint = {j.get("name"): j for j in root.findall("joint")}
    mass = lambda n: float(link[n].find("inertial/mass").get("value"))  # noqa: E731
    com_z = lambda n: float(link[n].find("inertial/origin").get("xyz").split()[2])  # noqa: E731
    m1, m2, c1, c2 = mass("link1"), mass("link2"), com_z("link1"), com_z("link2")
    l1 = float(joint["joint2"].find("origin").get("xyz").split()[2])
    assert joint["joint1"].find("axis").get("xyz") == "1 0 0" == joint["joint2"].find("axis").get("xyz")
    robot = RobotModel.from_urdf_file(path)
    chain = robot.chain(["joint1", "joint2"], "link3")
    rng = np.random.default_rng(4)
    for _ in range(25):
        t1, t2 = rng.uniform(-math.pi, math.pi, 2)
        # V = g (m1 c1 cos t1 + m2 (l1 cos t1 + c2 cos(t1 + t2))); G = dV/dq.
        g1 = -G * (m1 * c1 * math.sin(t1) + m2 * (l1 * math.sin(t1) + c2 * math.sin(t1 + t2)))
        g2 = -G * m2 * c2 * math.sin(t1 + t2)
        np.testing.assert_allclose(chain.kinematics(np.array([t1, t2])).gravity, [g1, g2], atol=1e-12)


GENERIC = [
    ("double_pendulum_description/urdf/double_pendulum.urdf", None, "link2"),
    ("ur_description/urdf/ur5_robot.urdf", None, "tool0"),
    ("panda_description/urdf/panda.urdf", [f"panda_joint{i}" for i in range(1, 8)], "panda_hand"),
]


@pytest.mark.parametrize(("rel", "joints", "frame"), GENERIC, ids=["pendulum", "ur5", "panda"])
def test_generic_urdf_kinematics(rel, joints, frame):
    path = erd_robots_dir() / rel
    robot = RobotModel.from_urdf_file(path)
    chain = robot.chain(joints, frame)
    urdf = yourdfpy.URDF.load(
        str(path),
        build_scene_graph=True,
        load_meshes=False,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
    )
    base = urdf.base_link
    rng = np.random.default_rng(5)
    lo = np.maximum(chain.lower, -3.0)
    hi = np.minimum(chain.upper, 3.0)
    for _ in range(10):
        q = rng.uniform(lo, hi)
        kin = chain.kinematics(q)
        assert kin.jacobian.shape == (3, chain.nq) and kin.gravity.shape == (chain.nq,)
        np.testing.assert_allclose(kin.jacobian, fd_jacobian(chain.position, q), rtol=1e-6, atol=1e-8)
        cfg = dict(zip(chain.joint_names, q, strict=True))
        urdf.update_cfg(cfg)
        np.testing.assert_allclose(kin.position, urdf.get_transform(frame, base)[:3, 3], atol=1e-9)
        # Gravity torques are the gradient of the potential energy: check by finite differences.
        np.testing.assert_allclose(kin.gravity, _potential_gradient(robot, chain, q), rtol=1e-5, atol=1e-7)


def _potential_gradient(robot, chain, q, eps=1e-6):
    import pinocchio as pin

    model, data = chain.model, chain.model.createData()

    def potential(qq):
        full = np.zeros(model.nq)
        full[chain.order] = qq
        return pin.computePotentialEnergy(model, data, full)

    grad = []
    for i in range(q.size):
        dq = np.zeros_like(q)
        dq[i] = eps
        grad.append((potential(q + dq) - potential(q - dq)) / (2 * eps))
    return np.array(grad)


def test_robot_errors_are_named():
    robot = RobotModel.from_urdf_file(ROOT / "urdf" / "exo.urdf")
    with pytest.raises(FrameNotFound, match="no_such_frame"):
        robot.chain(None, "no_such_frame")
    with pytest.raises(InputError, match="not in the model"):
        robot.chain(["r_elbow_flexion", "nope"], "r_hand")
    with pytest.raises(InputError, match="cannot parse URDF"):
        RobotModel.from_urdf_string("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")


def test_arm_input_checks(right):
    with pytest.raises(ShapeError):
        right.kinematics(np.zeros(3))
    with pytest.raises(OutOfJointLimits, match=r"q\[2\].*elbow_flexion.*joint limits"):
        right.kinematics(np.array([0.1, 0.1, 3.0, 0.0]))
    with pytest.raises(OutOfActuationRange):
        right.stiffness(np.array([0.1, 0.1, math.radians(120), 0.0]), np.zeros(4), np.zeros(4))
    q = random_q(right, np.random.default_rng(0))
    with pytest.raises(InputError, match="pressure_b"):
        right.stiffness(q, np.zeros(4), np.array([0, 0, 700.0, 0]))
