r"""Joint and Cartesian compliance and stiffness (model.md §4-5, eqs. 9 and 40-45, 54-55).

* torque command :math:`Q = G(q) + J^T F_{hand}` [N m];
* joint compliance :math:`B_e = K_e^{-1}`, :math:`K_e = \mathrm{diag}(K_q)`;
* Cartesian compliance :math:`B_c = J B_e J^T` [m/N] and stiffness :math:`K_c = B_c^{-1}` [N/m];
* stiffness along a unit direction c: :math:`k_c = 1 / (c^T B_c c)` [N/m] (not :math:`c^T K_c c`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from exoserve.errors import InvalidTarget, SingularConfiguration

# Below this ratio of smallest to largest compliance eigenvalue, Kc = Bc^-1 is not reported.
SINGULAR_RATIO = 1e-12
# The refusal's message where Bc is singular (also raised before planning, where every plan's
# Bc would be: exoserve.planning.matrix).
SINGULAR_COMPLIANCE = (
    "the Cartesian compliance is singular at this configuration (e.g. the stretched arm, "
    "q3 = 0): the hand cannot be moved along one axis, so its stiffness there is unbounded; "
    "move the elbow away from 0 rad"
)


class Ellipsoid(NamedTuple):
    """Stiffness ellipsoid: ``stiffness[i]`` [N/m] is the principal stiffness along the unit
    axis ``axes[i]`` (rows of a (3, 3) array), in ascending order."""

    stiffness: np.ndarray
    axes: np.ndarray


def torque_command(gravity: np.ndarray, jacobian: np.ndarray, hand_force: np.ndarray | None) -> np.ndarray:
    """Q = G + J^T F_hand [N m]: gravity torques [N m] plus the hand force [N] mapped to joints."""
    if hand_force is None:
        return gravity
    return gravity + jacobian.T @ hand_force


def cartesian_compliance(jacobian: np.ndarray, joint_compliance: np.ndarray) -> np.ndarray:
    """Bc = J diag(s) J^T [m/N] from J [m/rad] (..., 3, h) and joint compliances
    s = 1/Kq [rad/(N m)] (..., h)."""
    if jacobian.ndim == 2:
        return (jacobian * joint_compliance) @ jacobian.T
    return (jacobian * joint_compliance[..., None, :]) @ np.swapaxes(jacobian, -1, -2)


def ellipsoid_from_compliance(compliance: np.ndarray) -> Ellipsoid:
    """Principal stiffnesses [N/m] and axes of Kc = Bc^-1, from Bc [m/N] of shape (..., 3, 3).

    Raises:
        SingularConfiguration: Bc is (numerically) singular, so Kc is unbounded along an axis.
    """
    lam, vec = np.linalg.eigh(compliance)
    if compliance.ndim == 2:  # one matrix: plain floats are quicker than array reductions
        lo, hi = float(lam[0]), float(lam[2])
        bad = not hi > 0.0 or lo <= SINGULAR_RATIO * hi
        where = ""
    else:
        flags = ~(lam[..., -1] > 0) | (lam[..., 0] <= SINGULAR_RATIO * lam[..., -1])
        bad = bool(np.any(flags))
        where = f" (point {int(np.flatnonzero(flags)[0])})" if bad else ""
    if bad:
        raise SingularConfiguration(SINGULAR_COMPLIANCE + where)
    stiffness = 1.0 / lam[..., ::-1]  # ascending stiffness
    axes = np.swapaxes(vec[..., ::-1], -1, -2).copy()
    # A right-handed basis (det +1), so that the rows make a proper rotation (a client builds
    # a quaternion from them): the eigenvectors' signs are free, so flip the third axis if needed.
    mirrored = np.linalg.det(axes) < 0.0
    if axes.ndim == 2:
        if mirrored:
            axes[2] = -axes[2]
    else:
        axes[mirrored, 2] *= -1.0
    return Ellipsoid(stiffness, axes)


def stiffness_from_ellipsoid(e: Ellipsoid) -> np.ndarray:
    """Kc = sum_i k_i a_i a_i^T [N/m], shape (..., 3, 3)."""
    if e.axes.ndim == 2:
        return (e.axes.T * e.stiffness) @ e.axes
    return np.einsum("...ik,...i,...il->...kl", e.axes, e.stiffness, e.axes)


def det_and_trace(upper: tuple[float, float, float, float, float, float]) -> tuple[float, float]:
    """(det, trace) of the symmetric 3x3 ((a, b, c), (b, d, e), (c, e, f)) given by its upper
    triangle ``upper`` = (a, b, c, d, e, f), in plain floats (a compliance [m/N]: det
    [m^3/N^3], trace [m/N])."""
    a, b, c, d, e, f = upper
    return a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d), a + d + f


def is_singular(det: float, trace: float) -> bool:
    """:func:`cartesian_stiffness`'s test of one Bc [m/N] by its det and trace
    (:func:`det_and_trace`): det(Bc) <= SINGULAR_RATIO trace(Bc)^3, or a trace not above 0
    (NaN included)."""
    return not trace > 0.0 or det <= SINGULAR_RATIO * trace * trace * trace


def cartesian_stiffness(compliance: np.ndarray) -> np.ndarray:
    """Kc = Bc^-1 [N/m] from a 3x3 Bc [m/N] (or a stack of them), symmetric by construction.

    Raises:
        SingularConfiguration: if det(Bc) <= SINGULAR_RATIO * trace(Bc)^3, which bounds
            lambda_min / lambda_max from below by the same ratio (so Kc is well defined).
    """
    if compliance.ndim == 3:  # a batch: the same test, NumPy's inverse
        det = np.linalg.det(compliance)
        trace = np.trace(compliance, axis1=1, axis2=2)
        bad = ~(trace > 0.0) | (det <= SINGULAR_RATIO * trace**3)
        if np.any(bad):
            raise SingularConfiguration(SINGULAR_COMPLIANCE + f" (point {int(np.flatnonzero(bad)[0])})")
        inv = np.linalg.inv(compliance)
        return 0.5 * (inv + np.swapaxes(inv, 1, 2))
    (a, b, c), (_, d, e), (_, _, f) = compliance.tolist()
    det, trace = det_and_trace((a, b, c, d, e, f))
    if is_singular(det, trace):
        raise SingularConfiguration(SINGULAR_COMPLIANCE)
    # Adjugate over determinant, using the symmetry of Bc.
    return (
        np.array(
            [
                [d * f - e * e, c * e - b * f, b * e - c * d],
                [c * e - b * f, a * f - c * c, b * c - a * e],
                [b * e - c * d, b * c - a * e, a * d - b * b],
            ]
        )
        / det
    )


def unit_direction(direction: np.ndarray, name: str = "direction") -> np.ndarray:
    """``direction`` normalised to unit length; raise :class:`InvalidTarget` if it is ~zero."""
    d = np.asarray(direction, dtype=float)
    values = d.tolist() if d.ndim == 1 else []
    scale = max(map(abs, values)) if values else 0.0
    if scale == 0.0 or not all(map(math.isfinite, values)):
        raise InvalidTarget(f"{name} must be a non-zero, finite 3-vector, got {d.tolist()}")
    # scaled first: no overflow for huge entries, no underflow for tiny ones
    u = [v / scale for v in values]
    norm = math.sqrt(math.fsum(v * v for v in u))
    return np.array([v / norm for v in u])


def stiffness_along(compliance: np.ndarray, direction: np.ndarray) -> float:
    """Stiffness k_c = 1 / (c^T Bc c) [N/m] felt when the hand is pushed along unit c (eq. 55)."""
    c = unit_direction(direction)
    return float(1.0 / (c @ compliance @ c))
