"""Build the two-armed exoskeleton's URDF from the parameters (model.md §1).

Right arm (the left is its mirror image in the x-z plane), at q = 0 the arm hangs straight down:

====  ==========================  ==================  ============================
joint parent -> child             origin [m]          axis (right arm / left arm)
====  ==========================  ==================  ============================
J1    torso -> shoulder           (0, -/+w, 0)        -y / -y   flexion, q1 > 0 raises forward
J2    shoulder -> upper_arm       (0, 0, 0)           -x / +x   abduction, away from the body
J3    upper_arm -> elbow          (0, 0, -L2)         -y / -y   elbow flexion
J4    elbow -> forearm            (0, 0, 0)           +x / -x   humeral rotation at q3 = 90 deg
E     forearm -> hand (fixed)     (0, 0, -L4)
====  ==========================  ==================  ============================

Mirroring maps a rotation axis a to -M a with M = diag(1, -1, 1), so equal joint angles give
mirror-image poses. ``python -m exoserve.model.urdf_builder > urdf/exo.urdf`` regenerates the file.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET

import numpy as np

from exoserve.errors import InputError
from exoserve.model.config import ExoConfig, WearerConfig, load_config
from exoserve.model.wearer import wearer_segments

ARMS = ("right", "left")
PREFIX = {"right": "r_", "left": "l_"}
LINKS = ("shoulder", "upper_arm", "elbow", "forearm")
# Axis of each joint for the right arm; the left arm's is -M a (see module docstring).
RIGHT_AXES = ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0))


def mirror_axis(axis: tuple[float, float, float]) -> tuple[float, float, float]:
    """Rotation axis after mirroring in the x-z plane: a -> -diag(1, -1, 1) a."""
    return (-axis[0], axis[1], -axis[2])


def hand_frame(arm: str) -> str:
    return f"{PREFIX[arm]}hand"


def joint_names(cfg: ExoConfig, arm: str) -> list[str]:
    return [PREFIX[arm] + j.name for j in cfg.joints]


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.12g}" if v != 0 else "0" for v in values)


def _inertial(link: ET.Element, mass: float, com_z: float, ixx: float, izz: float) -> None:
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_fmt(0.0, 0.0, com_z), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_fmt(mass))
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_fmt(ixx),
        ixy="0",
        ixz="0",
        iyy=_fmt(ixx),
        iyz="0",
        izz=_fmt(izz),
    )


def _body(link: ET.Element, mass: float, length: float, radius: float) -> None:
    """Thin rod of ``length`` along -z (length > 0) or solid sphere of ``radius`` (length == 0)."""
    if length > 0:
        i_perp = mass * length**2 / 12.0
        _inertial(link, mass, -length / 2.0, i_perp, 1e-6 * max(i_perp, 1e-9))
        visual = ET.SubElement(link, "visual")
        ET.SubElement(visual, "origin", xyz=_fmt(0.0, 0.0, -length / 2.0), rpy="0 0 0")
        geom = ET.SubElement(visual, "geometry")
        ET.SubElement(geom, "cylinder", radius="0.015", length=_fmt(length))
    else:
        i_sphere = 0.4 * mass * radius**2
        _inertial(link, mass, 0.0, i_sphere, i_sphere)
        visual = ET.SubElement(link, "visual")
        ET.SubElement(visual, "origin", xyz="0 0 0", rpy="0 0 0")
        geom = ET.SubElement(visual, "geometry")
        ET.SubElement(geom, "sphere", radius=_fmt(radius))


def _full_inertial(link: ET.Element, mass: float, com: tuple[float, ...], diag: tuple[float, ...]) -> None:
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_fmt(*com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_fmt(mass))
    ixx, iyy, izz = diag
    ET.SubElement(inertial, "inertia", ixx=_fmt(ixx), ixy="0", ixz="0", iyy=_fmt(iyy), iyz="0", izz=_fmt(izz))


def wearer_link(arm: str, segment: str) -> str:
    """The URDF link of a wearer's segment on ``arm``, e.g. ``r_wearer_upper_arm``."""
    return f"{PREFIX[arm]}wearer_{segment}"


def build_urdf(cfg: ExoConfig, wearer: WearerConfig | None = None, share: float = 1.0) -> str:
    """URDF text of the exoskeleton described by ``cfg``, with ``wearer``'s arm on both arms.

    Each wearer segment (:func:`exoserve.model.wearer.wearer_segments`) is a link
    ``<p>wearer_<segment>`` fixed to its exo link, its mass [kg] and inertia [kg m^2] times
    ``share`` in [0, 1] (1: the whole arm, for M(q) and the dynamics; ``support``: the weight the
    device carries, for G(q) and dG/dq). With no wearer or ``share`` 0 the text is the empty
    exo's, byte for byte.

    Raises:
        InputError: a cuff off its link, or ``share`` outside [0, 1].
    """
    if not 0.0 <= share <= 1.0:
        raise InputError(f"share must lie in [0, 1], got {share!r}")
    segments = [] if wearer is None or share == 0.0 else wearer_segments(cfg, wearer)
    r = cfg.robot
    robot = ET.Element("robot", name=r.name)
    ET.SubElement(robot, "link", name=r.base_link)
    masses = (r.shoulder_mass, r.upper_arm_mass, r.elbow_mass, r.forearm_mass)
    lengths = (0.0, r.upper_arm_length, 0.0, r.forearm_length)
    for arm in ARMS:
        p = PREFIX[arm]
        side = -1.0 if arm == "right" else 1.0
        origins = (
            (0.0, side * r.shoulder_half_width, 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, -r.upper_arm_length),
            (0.0, 0.0, 0.0),
        )
        parent = r.base_link
        for i, (jc, link_name) in enumerate(zip(cfg.joints, LINKS, strict=True)):
            child = p + link_name
            link = ET.SubElement(robot, "link", name=child)
            _body(link, masses[i], lengths[i], r.joint_piece_radius)
            axis = RIGHT_AXES[i] if arm == "right" else mirror_axis(RIGHT_AXES[i])
            lo, hi = jc.limits_rad
            joint = ET.SubElement(robot, "joint", name=p + jc.name, type="revolute")
            ET.SubElement(joint, "origin", xyz=_fmt(*origins[i]), rpy="0 0 0")
            ET.SubElement(joint, "parent", link=parent)
            ET.SubElement(joint, "child", link=child)
            ET.SubElement(joint, "axis", xyz=_fmt(*axis))
            ET.SubElement(
                joint,
                "limit",
                lower=_fmt(lo),
                upper=_fmt(hi),
                effort=_fmt(r.effort_limit),
                velocity=_fmt(r.velocity_limit),
            )
            for s in segments:
                if s.link == link_name:
                    seg = ET.SubElement(robot, "link", name=wearer_link(arm, s.name))
                    _full_inertial(seg, share * s.mass, tuple(s.com), tuple(share * np.diag(s.inertia)))
                    fixed = ET.SubElement(
                        robot, "joint", name=f"{wearer_link(arm, s.name)}_fixed", type="fixed"
                    )
                    ET.SubElement(fixed, "origin", xyz="0 0 0", rpy="0 0 0")
                    ET.SubElement(fixed, "parent", link=child)
                    ET.SubElement(fixed, "child", link=wearer_link(arm, s.name))
            parent = child
        ET.SubElement(robot, "link", name=hand_frame(arm))
        hand = ET.SubElement(robot, "joint", name=f"{p}hand_fixed", type="fixed")
        ET.SubElement(hand, "origin", xyz=_fmt(0.0, 0.0, -r.forearm_length), rpy="0 0 0")
        ET.SubElement(hand, "parent", link=parent)
        ET.SubElement(hand, "child", link=hand_frame(arm))
    ET.indent(robot, space="  ")
    header = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by `python -m exoserve.model.urdf_builder` from exoserve/data/default.toml;"
        " do not edit by hand. -->\n"
    )
    return header + ET.tostring(robot, encoding="unicode") + "\n"


def main() -> None:
    sys.stdout.write(build_urdf(load_config(sys.argv[1] if len(sys.argv) > 1 else None)))


if __name__ == "__main__":
    main()
