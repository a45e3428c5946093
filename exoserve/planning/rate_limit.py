r"""Plans that keep up with the valves: no bundle asked for more change than it can make by the
next frame.

With the valves' rate limit :math:`\dot p_{max}` [kPa/s], the previous commanded pressures
:math:`p_{prev}` [kPa] and the time to the next frame dt [s], each bundle can reach
:math:`[p_{prev} - \dot p_{max} dt,\ p_{prev} + \dot p_{max} dt]` within the supply range.
A plan that leads the valves' lag (offline guidance, :mod:`exoserve.planning.guidance`) also
gives the lag's ``decay`` :math:`e^{-dt/\tau_v}`: a command inside the supply range
:math:`[p_{min}, p_{max}]` then takes a bundle no further than
:math:`[p_{min} + (p_{prev} - p_{min})\,e^{-dt/\tau_v},\ p_{max} - (p_{max} - p_{prev})\,e^{-dt/\tau_v}]`
by dt (a bundle falls toward the supply's floor no faster than the lag lets it), and the box
is cut to that too.
:func:`plan_rate_limited` plans as usual; where that plan leaves the box, it plans again with
each joint's stiffness box cut to the stiffnesses the reachable pressures give while holding
the joint's torque (the antagonist's pressure p gives the agonist's u + v p, docs/model.md §3).
A joint that cannot hold its torque with reachable pressures is pinned at the reachable
pressures closest to holding it (the agonist as far as it can go toward what it needs, the
antagonist the other way). That plan is the reachable one closest to the target by the
target's own task; its status is ``rate_limited``, it reports the stiffness it achieves
(``achieved_along``, ``cartesian_stiffness``) and the torque left unbalanced is
:func:`unbalanced_torque` (``torque_command - joint_torque``, N m; also in its message).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from exoserve.errors import InputError
from exoserve.planning.context import PlanContext
from exoserve.planning.plans import STATUS_MEANINGS, PlanResult, Previous
from exoserve.planning.problem import Point

RATE_LIMITED = "rate_limited"
RATE_LIMITED_MEANING = STATUS_MEANINGS[RATE_LIMITED]
# Pressures [kPa] within this of the reachable box count as inside it (rounding).
BOX_TOLERANCE = 1e-9


@dataclass(frozen=True)
class RateLimit:
    """The valves' reach by the next frame.

    Attributes:
        previous: the previous commanded pressures (both bundles) [kPa]; for a led plan, the
            valves' modelled state.
        dt: time to the next frame [s] (> 0).
        max_rate: the valves' rate limit [kPa/s] (> 0).
        decay: the valves' lag over dt, :math:`e^{-dt/\tau_v}` in [0, 1], for a plan whose
            command leads the lag (module doc); 0 (default): the supply range alone bounds it;
            1 (dt so short against tau_v that the lag rounds to none): the valves stay where
            they are.
        slack: how far [kPa] a plan may lie outside the reach and still be answered as it is
            (>= 0; default 0: the valves' rate is a hard limit). The rendering session's reach
            of the lead uses a small one: a plan that misses it by less is kept, not planned again.
    """

    previous: Previous
    dt: float
    max_rate: float
    decay: float = 0.0
    slack: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dt", "max_rate"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise InputError(f"rate limit: {name} must be a positive number, got {value!r}")
        # (1.0 where dt / tau_v rounds to 0: points 1e-20 s apart on a guided path answered this
        # check's message, which names nothing a client sent)
        if not (isinstance(self.decay, int | float) and 0.0 <= self.decay <= 1.0):
            raise InputError(f"rate limit: decay must be in [0, 1], got {self.decay!r}")
        if not (isinstance(self.slack, int | float) and 0.0 <= self.slack < math.inf):
            raise InputError(f"rate limit: slack must be a non-negative number [kPa], got {self.slack!r}")
        if self.previous.pressure_b is None:
            raise InputError("rate limit: previous needs both bundles' pressures (pressure_b)")

    def bounds(self, p_min: float, p_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lo_a, hi_a, lo_b, hi_b) [kPa]: each bundle's reachable pressures by the next frame."""
        return tuple(np.array(side) for side in self.box(p_min, p_max))  # type: ignore[return-value]

    def box(self, p_min: float, p_max: float) -> tuple[list[float], list[float], list[float], list[float]]:
        """:meth:`bounds` as lists of floats [kPa] (the per-frame path: four 4-vectors, where
        NumPy's per-call cost outweighs the arithmetic; the same numbers, operation by operation)."""
        step = self.max_rate * self.dt
        decay = self.decay
        out: list[list[float]] = []
        for prev in (self.previous.pressure_a, self.previous.pressure_b):
            lo_l, hi_l = [], []
            for p in _floats(prev):
                lo, hi = max(p - step, p_min), min(p + step, p_max)
                if decay > 0.0:
                    lo = max(lo, p_min + (p - p_min) * decay)
                    hi = min(hi, p_max - (p_max - p) * decay)
                lo_l.append(lo)
                hi_l.append(hi)
            out += (lo_l, hi_l)
        return out[0], out[1], out[2], out[3]


def reachable(
    p: np.ndarray, step: float, decay: float, p_min: float, p_max: float
) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) pressures [kPa] bundles at p [kPa] reach by the next frame: at most
    ``step`` [kPa] away, inside the supply range [p_min, p_max] [kPa], and no further than a
    command inside it takes them through a lag that keeps ``decay`` of the way (module doc)."""
    lo, hi = np.maximum(p - step, p_min), np.minimum(p + step, p_max)
    if decay > 0.0:
        lo = np.maximum(lo, p_min + (p - p_min) * decay)
        hi = np.minimum(hi, p_max - (p_max - p) * decay)
    return lo, hi


_UNCAPPED = "; the plan without the cap: "


def saturated_before_cap(uncapped_status: str | None) -> bool:
    """Whether a ``rate_limited`` answer capped a plan that was ``saturated_*`` before the cap
    (its ``uncapped_status``, :class:`~exoserve.planning.plans.PlanResult`'s or the JSON
    answer's): saturated too, where a share of saturated plans is counted."""
    return (uncapped_status or "").startswith("saturated")


def unbalanced_torque(res: PlanResult) -> np.ndarray:
    """The torque command the pressures do not hold [N m] (zero where it is held)."""
    return res.torque_command - res.joint_torque


def _floats(x) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


def _inside(res: PlanResult, box: Sequence[Sequence[float]], slack: float = 0.0) -> bool:
    """Whether the plan's pressures [kPa] lie in ``box`` = (lo_a, hi_a, lo_b, hi_b) [kPa] up to
    :data:`BOX_TOLERANCE` + ``slack`` [kPa] (on floats)."""
    lo_a, hi_a, lo_b, hi_b = box
    tol = BOX_TOLERANCE + slack
    for pressures, lo, hi in ((res.pressure_a.tolist(), lo_a, hi_a), (res.pressure_b.tolist(), lo_b, hi_b)):
        for x, low, high in zip(pressures, lo, hi, strict=True):
            if not (x >= low - tol and x <= high + tol):
                return False
    return True


def limited_point(ctx: PlanContext, p: Point, box: Sequence[np.ndarray | Sequence[float]]) -> Point:
    """``p`` with each joint's compliance box [rad/(N m)] cut to what the reachable pressures
    ``box`` = (lo_a, hi_a, lo_b, hi_b) [kPa] (arrays or lists) give while holding its torque,
    or pinned at the reachable pressures closest to holding it."""
    lo_a, hi_a, lo_b, hi_b = (_floats(b) for b in box)
    s_lo, s_hi, clamp = list(p.s_lo), list(p.s_hi), {}
    for i, (joint, iv) in enumerate(zip(ctx.joints.joints, p.intervals, strict=True)):
        if iv.antagonist_is_a:
            (ant_lo, ant_hi), (ag_lo, ag_hi) = (lo_a[i], hi_a[i]), (lo_b[i], hi_b[i])
        else:
            (ant_lo, ant_hi), (ag_lo, ag_hi) = (lo_b[i], hi_b[i]), (lo_a[i], hi_a[i])
        # the antagonist's pressures at which the agonist's, u + v p (v > 0), is reachable too
        low = max(ant_lo, (ag_lo - iv.u) / iv.v)
        high = min(ant_hi, (ag_hi - iv.u) / iv.v)
        if low <= high:
            s_lo[i] = 1.0 / (iv.kq0 + iv.sigma * high)
            s_hi[i] = 1.0 / (iv.kq0 + iv.sigma * low)
            continue
        if iv.u + iv.v * ant_lo > ag_hi:  # the agonist cannot rise far enough
            ant, ag = ant_lo, ag_hi
        else:  # it cannot fall far enough
            ant, ag = ant_hi, ag_lo
        a, b = (ant, ag) if iv.antagonist_is_a else (ag, ant)
        clamp[i] = (a, b)
        s_lo[i] = s_hi[i] = 1.0 / joint.stiffness(p.q[i], a, b)
    return replace(p, s_lo=s_lo, s_hi=s_hi, clamp=clamp, _d_lo=None, _d_hi=None)


def plan_rate_limited(
    ctx: PlanContext, p: Point, limit: RateLimit, solve: Callable[[Point], PlanResult]
) -> PlanResult:
    """``solve(p)`` where its pressures are reachable under ``limit``; else the reachable plan
    closest to the target (``solve`` of :func:`limited_point`), status ``rate_limited``;
    a capped plan stopped at its deadline stays ``timed_out``."""
    res = solve(p)
    box = limit.box(ctx.joints.p_min, ctx.joints.p_max)
    if _inside(res, box, limit.slack):
        return res
    capped = solve(limited_point(ctx, p, box))
    if capped.status == "timed_out":  # cut short: it stays timed_out (already within reach)
        return capped._replace(
            message="the plan needed more change than the valves make by the next frame "
            f"({limit.max_rate:g} kPa/s over {limit.dt:g} s), and the capped plan was cut short: "
            + capped.message
        )
    short = unbalanced_torque(capped)
    achieved = (
        ""
        if capped.achieved_along is None
        else f"; stiffness along the target {capped.achieved_along.round(4).tolist()} N/m"
    )
    inner = (capped.message or "target met").replace(
        "even at the pressure limits", "within the valves' reach"
    )
    message = (
        f"the plan was capped at the valves' reach ({limit.max_rate:g} kPa/s over {limit.dt:g} s)"
        f"{achieved}{_UNCAPPED}{res.status}; torque left unbalanced {np.round(short, 6).tolist()} N m"
        f" (the capped plan: {capped.status}: {inner})"
    )
    if capped.cartesian_compliance is None:  # said first-hand: the answer's stable is false
        message += "; the reachable pressures do not give a stable equilibrium (stable: false)"
    return capped._replace(status=RATE_LIMITED, message=message, uncapped_status=res.status)
