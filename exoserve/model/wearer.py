r"""The wearer's arm as part of the model: de Leva's segment table, scaled to a subject.

The person inside the device has an upper arm, a forearm and a hand. Their masses, centres of
mass and radii of gyration come from the adjusted Zatsiorsky–Seluyanov parameters (de Leva
1996, *J. Biomech.* 29(9), 1223–1230, table 4), whose values live in the parameter file's
``[wearer.tables.<sex>]`` (every one marked ASSUMED there). A wearer (:class:`WearerConfig`:
sex, body mass [kg], height [m], ``support``, cuff positions [m]) is turned into three rigid
:class:`Segment` bodies strapped to the exo's links: the upper arm to the ``upper_arm`` link
(after J2), the forearm and the hand to the ``forearm`` link (after J4). The wearer's shoulder
and elbow joint centres are taken to coincide with the exo's (J1/J2 and J3/J4).

Scaling: a segment's mass is its fraction of body mass; its length is the table's length for
the table's mean stature, times ``height / reference_height``; its radii of gyration are
fractions of that length (about the sagittal = x, transverse = y and longitudinal = z axes of
the link frame at q = 0, where the arm hangs along -z).

Where the centres of mass sit (``com_reference``):

- ``wearer`` (the default, CHOSEN): at the table's fraction of the *wearer's* own segment
  lengths, measured from the exo's joint centre (the hand's from the wrist, the forearm's
  length below the elbow). The person's mass is where the person is, whatever the link's length.
- ``link``: the wearer's lengths rescaled so that the upper arm is the exo's upper-arm link
  (``[robot] upper_arm_length``) and forearm + hand (elbow to the third metacarpal) is the exo's
  forearm link (``[robot] forearm_length``, elbow to the hand point).

``support`` in [0, 1] is the share of the arm's *weight* the device carries: the gravity
torques G(q) and gravity's Hessian dG/dq that the planner holds scale with it (1: a relaxed
arm, all its weight on the device; 0: the user holds their own arm, the plans are the empty
exo's exactly). The arm's *inertia* in M(q) is always the whole arm: it moves with the device
whatever share of its weight the user holds. :func:`wearer_segments` gives the full segments;
``build_urdf(cfg, wearer, share=...)`` (:mod:`exoserve.model.urdf_builder`) writes them,
their masses times ``share``, as fixed child links, so Pinocchio's gravity, its derivatives,
CRBA and RNEA include them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exoserve.errors import InputError
from exoserve.model.config import NO_WEARER, ExoConfig, SegmentRow, WearerConfig, WearerSection

SEGMENTS = ("upper_arm", "forearm", "hand")
# The exo link each segment is strapped to (the URDF link name without the arm's prefix).
SEGMENT_LINK = {"upper_arm": "upper_arm", "forearm": "forearm", "hand": "forearm"}
COM_REFERENCES = ("wearer", "link")
SUPPORT_MEANING = (
    "the share of the arm's weight the device carries, in [0, 1]: gravity torques and gravity's "
    "stiffness (its Hessian) scale with it; the arm's inertia in M(q) is always the whole arm "
    "(1: a relaxed arm; 0: the user holds their own arm, plans as for the empty exo)"
)
SEGMENT_SOURCE = (
    "de Leva (1996), adjusted Zatsiorsky-Seluyanov parameters (J. Biomech. 29(9):1223-1230, table 4), "
    "scaled by body mass and by height over the table's mean stature; ASSUMED"
)


@dataclass(frozen=True, eq=False)
class Segment:
    """One rigid segment of the wearer's arm, in its exo link's frame.

    Attributes:
        name: ``upper_arm``, ``forearm`` or ``hand``.
        link: the exo link it is strapped to (``upper_arm`` or ``forearm``, without prefix).
        mass: [kg].
        com: (3,) centre of mass in the link frame [m] (on the link's -z axis).
        inertia: (3, 3) inertia about the centre of mass, link-frame axes [kg m^2] (diagonal).
        length: the segment's length used for its centre of mass and radii [m].
    """

    name: str
    link: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    length: float


def wearer_section(cfg: ExoConfig) -> WearerSection:
    """The parameter file's ``[wearer]``.

    Raises:
        InputError: the parameter file has no ``[wearer]`` table."""
    section = cfg.wearer
    if section is None:
        raise InputError("the parameter file has no [wearer] table: no wearer can be modelled")
    return section


def resolve_wearer(cfg: ExoConfig, wearer: str | WearerConfig | None) -> WearerConfig | None:
    """The wearer a request means: a profile name, a wearer, or None for the parameter file's
    ``[wearer] default`` (``none``: the empty exo, None). The wearer is checked
    (:func:`check_wearer`).

    Raises:
        InputError: an unknown profile name, or a cuff off its link."""
    section = cfg.wearer
    if wearer is None:
        wearer = NO_WEARER if section is None else section.default
    if isinstance(wearer, str):
        if wearer == NO_WEARER:
            return None
        profiles = {} if section is None else section.profiles
        if wearer not in profiles:
            raise InputError(
                f"wearer: no profile {_shown(wearer)}; the parameter file's profiles are "
                f"{[NO_WEARER, *sorted(profiles)]} (see /v1/model wearer)"
            )
        wearer = profiles[wearer]
    check_wearer(cfg, wearer)
    return wearer


def check_wearer(cfg: ExoConfig, wearer: WearerConfig) -> None:
    """The cuffs on their links: 0 < cuff_upper_arm <= upper_arm_length [m] and
    0 < cuff_forearm <= forearm_length [m]; the parameter file has the tables.

    Raises:
        InputError: naming the field and its link's length."""
    wearer_section(cfg)
    r = cfg.robot
    for field, value, length, link in (
        ("cuff_upper_arm", wearer.cuff_upper_arm, r.upper_arm_length, "upper-arm"),
        ("cuff_forearm", wearer.cuff_forearm, r.forearm_length, "forearm"),
    ):
        if not 0.0 < value <= length:
            raise InputError(
                f"wearer.{field}: {value:g} m is off the {link} link: it must lie in "
                f"(0, {length:g}] m from the joint centre ([robot] in the parameter file)"
            )


def segment_lengths(cfg: ExoConfig, wearer: WearerConfig) -> dict[str, float]:
    """Each segment's length [m]: the table's times height / reference height (``wearer``), or
    rescaled onto the exo's links (``link``; see the module docstring)."""
    table = wearer_section(cfg).tables[wearer.sex]
    scale = wearer.height / table.reference_height
    lengths = {name: getattr(table, name).length * scale for name in SEGMENTS}
    if wearer.com_reference == "link":
        r = cfg.robot
        lengths["upper_arm"] = r.upper_arm_length
        lower = lengths["forearm"] + lengths["hand"]
        lengths["forearm"] *= r.forearm_length / lower
        lengths["hand"] *= r.forearm_length / lower
    return lengths


def wearer_segments(cfg: ExoConfig, wearer: WearerConfig) -> list[Segment]:
    """The wearer's three segments with their full masses [kg], centres [m] and inertias
    [kg m^2] in their links' frames (``support`` does not enter: see
    ``build_urdf``'s ``share``).

    Raises:
        InputError: a cuff off its link, or no ``[wearer]`` table."""
    check_wearer(cfg, wearer)
    table = wearer_section(cfg).tables[wearer.sex]
    lengths = segment_lengths(cfg, wearer)
    start = {"upper_arm": 0.0, "forearm": 0.0, "hand": lengths["forearm"]}  # along the link [m]
    out = []
    for name in SEGMENTS:
        row: SegmentRow = getattr(table, name)
        length = lengths[name]
        mass = row.mass_fraction * wearer.body_mass
        com = np.array([0.0, 0.0, -(start[name] + row.com_fraction * length)])
        radii = np.array(row.gyration) * length
        out.append(
            Segment(
                name=name,
                link=SEGMENT_LINK[name],
                mass=mass,
                com=com,
                inertia=np.diag(mass * radii**2),
                length=length,
            )
        )
    return out


def wearer_info(cfg: ExoConfig, wearer: WearerConfig) -> dict:
    """A wearer and its segments as JSON-ready values (what ``/v1/model`` reports)."""
    return {
        **wearer.model_dump(),
        "segments": [
            {
                "name": s.name,
                "link": s.link,
                "mass": s.mass,
                "length": s.length,
                "com": s.com.tolist(),
                "inertia_diagonal": np.diag(s.inertia).tolist(),
            }
            for s in wearer_segments(cfg, wearer)
        ],
    }


def _shown(name: str, most: int = 40) -> str:
    """A requested profile name as a message shows it: cut to ``most`` characters (a request's
    megabyte of name is not echoed back)."""
    return repr(name) if len(name) <= most else f"{name[:most]!r}... ({len(name)} characters)"
