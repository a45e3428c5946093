"""The planner's secondary objectives, as objects the tasks take (docs/model.md §6).

* :class:`LeastPressure` (``min_pressure``): least total pressure sum(pa + pb) [kPa];
* :class:`LeastChange` (``smooth`` with a previous point): least squared pressure change from
  ``previous`` [kPa^2] plus ``rho`` [kPa] times the total pressure.

Each bundle's pressure is affine in its joint's stiffness, p_x = alpha_x + gamma_x Kq
(:meth:`~exoserve.model.joint.JointInterval.bundle_pressure_maps`), so both are simple in the
joint stiffnesses: beta.D + const, and sum c_i (D_i - t_i)^2 + rho beta.D + const.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exoserve.planning.plans import Previous
from exoserve.planning.problem import Point
from exoserve.planning.qp import InverseSum, Objective, SquaredResiduals


@dataclass(frozen=True)
class LeastPressure:
    """Least total pressure [kPa]."""

    previous: None = None


@dataclass(frozen=True)
class LeastChange:
    """Least squared pressure change from ``previous`` [kPa^2] plus ``rho`` [kPa] times the
    total pressure; ``start`` [N m/rad]: where the convex case's solve starts first (a
    trajectory's guess; the answer does not depend on it)."""

    previous: Previous
    rho: float = 0.0
    start: np.ndarray | None = None


PlanObjective = LeastPressure | LeastChange


@dataclass(frozen=True)
class SmoothTerms:
    """Smooth's objective in D: sum cc_i (D_i - t_i)^2 + beta_rho . D (+ const) [kPa^2]:
    cc [kPa^2 per (N m/rad)^2], t [N m/rad], beta_rho [kPa^2 per N m/rad]."""

    cc: np.ndarray
    t: np.ndarray
    beta_rho: np.ndarray


def smooth_terms(p: Point, objective: LeastChange) -> SmoothTerms:
    """:class:`SmoothTerms` of ``objective`` at the prepared point (Python floats: 4 joints);
    joints pinned at their closest pressures take no part."""
    previous, rho = objective.previous, objective.rho
    pa_prev = np.asarray(previous.pressure_a, float).tolist()
    has_b = previous.pressure_b is not None
    pb_prev = np.asarray(previous.pressure_b, float).tolist() if has_b else None
    cc, t, beta_rho = [], [], []
    for i, iv in enumerate(p.intervals):
        if i in p.clamp:  # pinned joints take no part
            cc.append(0.0)
            t.append(0.0)
            beta_rho.append(0.0)
            continue
        a_ant, g_ant = -iv.kq0 / iv.sigma, 1.0 / iv.sigma  # the antagonist's map
        a_ag, g_ag = iv.u + iv.v * a_ant, iv.v * g_ant  # the agonist's (the controller)
        (aa, ga), (ab, gb) = (
            ((a_ant, g_ant), (a_ag, g_ag)) if iv.antagonist_is_a else ((a_ag, g_ag), (a_ant, g_ant))
        )
        num = ga * (pa_prev[i] - aa)
        if pb_prev is not None:
            num += gb * (pb_prev[i] - ab)
        else:
            gb = 0.0
        ci = ga * ga + gb * gb
        cc.append(ci)
        t.append(num / ci if ci > 0.0 else num)
        beta_rho.append(rho * (1.0 + iv.v) / iv.sigma)
    return SmoothTerms(cc=np.array(cc), t=np.array(t), beta_rho=np.array(beta_rho))


def in_scaled_compliances(p: Point, objective: PlanObjective) -> Objective:
    """The objective in scaled compliances x = s / s_hi, for the SQP of :mod:`exoserve.planning.qp`."""
    s_hi = np.array(p.s_hi)
    h = len(p.intervals)
    if objective.previous is None:
        return InverseSum(np.array([iv.total_pressure_slope() for iv in p.intervals]) / s_hi)
    previous = objective.previous
    maps = [iv.bundle_pressure_maps() for iv in p.intervals]  # p = alpha + gamma Kq
    alpha = np.array([[m[0][0] for m in maps], [m[1][0] for m in maps]])
    gam = np.array([[m[0][1] for m in maps], [m[1][1] for m in maps]]) / s_hi
    has_b = previous.pressure_b is not None
    pb_prev = np.asarray(previous.pressure_b, float) if has_b else np.zeros(h)
    ref = np.array([np.asarray(previous.pressure_a, float), pb_prev])
    mask = np.array([np.ones(h), np.full(h, 1.0 if has_b else 0.0)])
    for i in p.clamp:  # pinned joints take no part
        mask[:, i] = 0.0
    return SquaredResiduals(alpha, gam, ref, mask, 1.0)  # residuals in kPa
