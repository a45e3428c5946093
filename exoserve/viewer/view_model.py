r"""What the viewer draws, from a plan: the stiffness ellipsoid, the bundles' bars, the texts.

The ellipsoid is the *energy ellipsoid* of the hand's Cartesian stiffness Kc: the hand
displacements x with :math:`\tfrac12 x^T K_c x = E`, whose semi-axes along the principal
directions are :math:`\sqrt{2E/k_i}`: a soft direction is a long axis. Drawn with the longest
semi-axis ``length`` [m] (so the others are ``length`` :math:`\sqrt{k_{min}/k_i}`).
NumPy only: no viser here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exoserve.planning.plans import PlanResult
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget, Target
from exoserve.stiffness.compliance import ellipsoid_from_compliance

# Longest semi-axis of the drawn ellipsoid [m].
ELLIPSOID_LENGTH = 0.12


@dataclass(frozen=True)
class EllipsoidMesh:
    """A triangle mesh (vertices (V, 3) [m], faces (F, 3)) and what it shows: principal
    stiffnesses (3,) [N/m], ascending, their unit axes (3, 3) (rows) and semi-axes (3,) [m]."""

    vertices: np.ndarray
    faces: np.ndarray
    stiffness: np.ndarray
    axes: np.ndarray
    semi_axes: np.ndarray


def _unit_sphere(rings: int = 12, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A latitude-longitude unit sphere: vertices (V, 3), faces (F, 3)."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            faces += [(a, c, b), (b, c, d)]
    return v, np.array(faces, dtype=np.uint32)


_SPHERE = _unit_sphere()


def ellipsoid_mesh(
    center: np.ndarray, compliance: np.ndarray, length: float = ELLIPSOID_LENGTH
) -> EllipsoidMesh:
    """The energy ellipsoid of Kc = Bc^-1 at ``center`` [m] from the compliance Bc [m/N]."""
    e = ellipsoid_from_compliance(compliance)
    semi = length * np.sqrt(e.stiffness[0] / e.stiffness)
    v, f = _SPHERE
    # principal frame: column i of axes.T is unit axis i; scale, rotate, move
    verts = center + (v * semi) @ e.axes
    return EllipsoidMesh(verts, f, e.stiffness, e.axes, semi)


@dataclass(frozen=True)
class Bar:
    """One bundle's bar: a label (joint and bundle), its pressure [kPa], the fraction of the
    supply range [0, 1], its pulling force [N] and the caption drawn above the bar (joint,
    muscle a or b, pressure in kPa)."""

    label: str
    pressure: float
    fraction: float
    force: float
    caption: str = ""


def bars(joint_names: list[str], result: PlanResult, forces: np.ndarray, p_max: float) -> list[Bar]:
    """Two bars per joint (bundles a and b), in joint order; ``forces`` (h, 2) [N], ``p_max``
    the supply pressure [kPa] (a full bar)."""
    return pressure_bars(joint_names, (result.pressure_a, result.pressure_b), forces, p_max)


def pressure_bars(
    joint_names: list[str],
    pressures: tuple[np.ndarray, np.ndarray],
    forces: np.ndarray,
    p_max: float,
    commanded: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Bar]:
    """Two bars per joint for the bundles' ``pressures`` (a, b) [kPa], in joint order;
    ``forces`` (h, 2) [N]; ``p_max`` the supply pressure [kPa] (a full bar); ``commanded``
    (a, b) [kPa], where known (a simulated run's valve commands), named in the captions."""
    out = []
    for i, name in enumerate(joint_names):
        for k, side in enumerate("ab"):
            p = float(pressures[k][i])
            extra = "" if commanded is None else f"commanded {float(commanded[k][i]):.0f}, "
            caption = f"{name}, muscle {side}: **{p:.0f} kPa** ({extra}of {p_max:.0f})"
            out.append(Bar(f"{name} {side}", p, p / p_max, float(forces[i, k]), caption))
    return out


@dataclass(frozen=True)
class Panel:
    """What the viewer's controls show for a plan: the arm, the joint angles [deg], the
    target's kind and stiffness [N/m], a band's anchor [m] and rest length [m] (0: no pull), a
    direction target's direction, and the stiffness model. ``kind`` is ``band``,
    ``direction``, ``matrix`` or ``min_stiffness``; fields a kind lacks are None."""

    arm: str
    q_deg: tuple[float, ...]
    kind: str
    stiffness: float | None
    anchor: tuple[float, float, float] | None
    rest_length: float | None
    direction: tuple[float, float, float] | None
    stiffness_model: str
    summary: str


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    a = np.asarray(v, float).ravel()
    return (float(a[0]), float(a[1]), float(a[2]))


def panel(arm: str, q: np.ndarray, target: Target, result: PlanResult | None) -> Panel:
    """The controls' values for the plan of ``arm`` at angles ``q`` [rad] for ``target``: what
    live mode shows, so that the panel and the header describe the same plan (``result`` None:
    no plan, a replayed run's step, in the ``full`` model)."""
    q_deg = tuple(float(x) for x in np.degrees(np.asarray(q, float)))
    model = "full" if result is None else str(result.stiffness_model)
    if isinstance(target, BandTarget):
        rest = 0.0 if target.rest_length is None else float(target.rest_length)
        k = float(target.stiffness)
        anchor = _vec(target.anchor)
        pull = "no pull" if target.rest_length is None else f"rest length {rest:.2f} m"
        summary = f"band, {k:.1f} N/m, anchor ({anchor[0]:.2f}, {anchor[1]:.2f}, {anchor[2]:.2f}) m, {pull}"
        return Panel(arm, q_deg, "band", k, anchor, rest, None, model, summary)
    if isinstance(target, DirectionTarget):
        k = float(target.stiffness)
        d = _vec(target.direction)
        summary = f"direction ({d[0]:.2f}, {d[1]:.2f}, {d[2]:.2f}), {k:.1f} N/m"
        return Panel(arm, q_deg, "direction", k, None, None, d, model, summary)
    if isinstance(target, MatrixTarget):
        return Panel(arm, q_deg, "matrix", None, None, None, None, model, "a 3x3 stiffness matrix [N/m]")
    if isinstance(target, MinStiffnessTarget):
        ks = ", ".join(f"{float(k):.1f}" for k in np.ravel(target.stiffness))
        summary = f"at least {ks} N/m along {len(np.ravel(target.stiffness))} direction(s)"
        return Panel(arm, q_deg, "min_stiffness", None, None, None, None, model, summary)
    raise TypeError(f"not a target: {target!r}")


def replay_seconds(steps: int, fps: float) -> np.ndarray:
    """The time of each replay step from the start [s], played at ``fps`` steps a second (a
    trajectory body has no times of its own)."""
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    return np.arange(steps, dtype=float) / float(fps)


def status_text(result: PlanResult) -> str:
    """The plan's status, model and message, as Markdown."""
    text = (
        f"**status: `{result.status}`** (stiffness model `{result.stiffness_model}`, along `{result.along}`)"
    )
    if result.achieved_along is not None and result.target_along is not None:
        text += (
            f"\n\nalong the target: **{float(result.achieved_along[0]):.1f} N/m** "
            f"for a target of {float(result.target_along[0]):.1f} N/m"
        )
    if result.message:
        text += f"\n\n{result.message}"
    return text


def legend_text(mesh: EllipsoidMesh | None) -> str:
    """The ellipsoid's legend: principal stiffnesses [N/m] and what the lengths mean."""
    if mesh is None:
        return "no Cartesian stiffness: the equilibrium is unstable (see the status)"
    k = mesh.stiffness
    return (
        "**stiffness ellipsoid at the hand** (energy ellipsoid: semi-axes ∝ 1/√k, soft = long)\n\n"
        f"principal stiffnesses: **{k[0]:.1f}** (longest axis, {mesh.semi_axes[0] * 100:.1f} cm), "
        f"**{k[1]:.1f}**, **{k[2]:.1f}** N/m; anisotropy {k[2] / k[0]:.0f}×"
    )


def bars_text(items: list[Bar]) -> str:
    """The bars' numbers as a Markdown table (the bars draw the fractions)."""
    rows = ["| bundle | pressure | force |", "|---|---|---|"]
    rows += [f"| {b.label} | {b.pressure:.0f} kPa | {b.force:.1f} N |" for b in items]
    return "\n".join(rows)
