"""The committed URDF is the one the parameters generate, and it says what model.md says."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

from exoserve.model.config import load_config
from exoserve.model.urdf_builder import build_urdf
from tests.conftest import ROOT

URDF = ROOT / "urdf" / "exo.urdf"


def test_committed_urdf_is_generated_from_default_parameters():
    assert URDF.read_text() == build_urdf(load_config()), (
        "urdf/exo.urdf is stale: run `python -m exoserve.model.urdf_builder > urdf/exo.urdf`"
    )


def _xyz(el) -> list[float]:
    return [float(v) for v in el.get("xyz").split()]


@pytest.mark.parametrize(("prefix", "side"), [("r_", -1.0), ("l_", 1.0)])
def test_urdf_agrees_with_parameters(prefix, side):
    cfg = load_config()
    root = ET.parse(URDF).getroot()
    links = {l.get("name"): l for l in root.findall("link")}
    joints = {j.get("name"): j for j in root.findall("joint")}
    masses = {
        "shoulder": cfg.robot.shoulder_mass,
        "upper_arm": cfg.robot.upper_arm_mass,
        "elbow": cfg.robot.elbow_mass,
        "forearm": cfg.robot.forearm_mass,
    }
    for body, mass in masses.items():
        assert float(links[prefix + body].find("inertial/mass").get("value")) == pytest.approx(mass)
    assert _xyz(links[prefix + "upper_arm"].find("inertial/origin")) == pytest.approx(
        [0, 0, -cfg.robot.upper_arm_length / 2]
    )
    assert _xyz(links[prefix + "forearm"].find("inertial/origin")) == pytest.approx(
        [0, 0, -cfg.robot.forearm_length / 2]
    )
    names = [prefix + j.name for j in cfg.joints]
    assert _xyz(joints[names[0]].find("origin")) == pytest.approx(
        [0, side * cfg.robot.shoulder_half_width, 0]
    )
    assert _xyz(joints[names[2]].find("origin")) == pytest.approx([0, 0, -cfg.robot.upper_arm_length])
    assert _xyz(joints[prefix + "hand_fixed"].find("origin")) == pytest.approx(
        [0, 0, -cfg.robot.forearm_length]
    )
    # Axes of model.md §1 (left arm mirrored).
    axes = [[0, -1, 0], [-1, 0, 0], [0, -1, 0], [1, 0, 0]]
    if side > 0:
        axes = [[-a[0], a[1], -a[2]] for a in axes]
    for name, axis, jc in zip(names, axes, cfg.joints, strict=True):
        j = joints[name]
        assert j.get("type") == "revolute"
        assert _xyz(j.find("axis")) == pytest.approx(axis)
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(math.radians(jc.limits_deg[0]))
        assert float(lim.get("upper")) == pytest.approx(math.radians(jc.limits_deg[1]))
