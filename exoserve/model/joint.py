r"""Antagonistic joints: two muscle bundles a and b on a pulley of radius r (model.md §3).

For a joint angle q in its actuation range [qmin, qmax] the contractions are
:math:`C_a = r (q_{max} - q)`, :math:`C_b = r (q - q_{min})` (eqs. 23-24); the torque is
:math:`Q = r (F_b - F_a)` [N m] (eq. 31) and the joint stiffness
:math:`K_q = -\partial Q / \partial q = r^2 (k_a + k_b)` [N m/rad] (eq. 37).

The joint controller Φ (eqs. 38-39) takes the torque command Q and the antagonist's pressure
and returns the agonist's pressure from :math:`r (F_b - F_a) = Q`. For Q >= 0 bundle b is the
agonist, for Q < 0 bundle a. At fixed q and Q every quantity of the joint is affine in the
antagonist's pressure, which is what :class:`JointInterval` exposes to the planner.

:class:`AntagonisticJoint` computes one joint on Python floats (an arm has four joints, and
per-joint scalar arithmetic is several times faster than NumPy on 4-element arrays);
:class:`AntagonisticJoints` applies it to an arm's joints and returns arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from exoserve.errors import InvalidPressure, NonFiniteInput, OutOfActuationRange, ShapeError
from exoserve.model.config import ExoConfig
from exoserve.model.muscle import bundle_force, bundle_pressure, bundle_stiffness

# A joint quantity: a float for one joint, an (N, h) or (h,) array for a stacked joint (see
# stacked()). Typed Any: the two share every operator used here, and a union would make every
# caller of a one-joint method narrow a float it already has.
Value = Any

# Slack [rad] on the actuation-range check, for angles that went through degrees <-> radians.
RANGE_TOLERANCE = 1e-9


class JointInterval(NamedTuple):
    r"""A joint's reachable natural stiffness at fixed (q, Q), and the affine maps behind it.

    With p the antagonist's pressure [kPa]: :math:`K_q = k_{q0} + \sigma p` [N m/rad] and the
    agonist's pressure :math:`p_{ag} = u + v p` [kPa]. The antagonist's admissible pressures are
    [p_low, p_high]; if p_low > p_high no pressure holds the torque (``feasible`` is False).

    Attributes:
        kq_min, kq_max: the stiffness interval [N m/rad] (meaningful where feasible).
        p_low, p_high: antagonist pressures giving kq_min and kq_max [kPa].
        feasible: whether the joint can hold Q at q.
        antagonist_is_a: True where bundle a is the antagonist (Q >= 0).
        kq0 [N m/rad], sigma [N m/(rad kPa)], u [kPa], v [-]: the affine maps above.
    """

    kq_min: Value
    kq_max: Value
    p_low: Value
    p_high: Value
    feasible: bool | np.ndarray
    antagonist_is_a: bool | np.ndarray
    kq0: Value
    sigma: Value
    u: Value
    v: Value

    def pressures(self, p_antagonist: Value) -> tuple[Value, Value]:
        """(pressure_a, pressure_b) [kPa] for the antagonist at ``p_antagonist`` (Φ, eq. 39)."""
        p_ag = self.u + self.v * p_antagonist
        ant_a = self.antagonist_is_a
        return _pick(ant_a, p_antagonist, p_ag), _pick(ant_a, p_ag, p_antagonist)

    def pressures_for_stiffness(self, kq: Value) -> tuple[Value, Value]:
        """(pressure_a, pressure_b) [kPa] that hold Q with joint stiffness ``kq`` [N m/rad]."""
        return self.pressures((kq - self.kq0) / self.sigma)

    def total_pressure_slope(self) -> Value:
        """d(pa + pb)/dKq [kPa per N m/rad] (> 0): the pressures' sum is affine in Kq."""
        return (1.0 + self.v) / self.sigma

    def bundle_pressure_maps(self) -> tuple[tuple[Value, Value], tuple[Value, Value]]:
        """((alpha_a, gamma_a), (alpha_b, gamma_b)): p_x = alpha_x + gamma_x Kq [kPa]."""
        a_ant, g_ant = -self.kq0 / self.sigma, 1.0 / self.sigma
        a_ag, g_ag = self.u + self.v * a_ant, self.v * g_ant
        ant_a = self.antagonist_is_a
        return (
            (_pick(ant_a, a_ant, a_ag), _pick(ant_a, g_ant, g_ag)),
            (_pick(ant_a, a_ag, a_ant), _pick(ant_a, g_ag, g_ant)),
        )


@dataclass(frozen=True, slots=True)
class AntagonisticJoint:
    """One joint: pulley radius r [m], actuation range [qmin, qmax] [rad], bundle coefficients
    k0 = m kappa0 [N/m^2] and k1 = m kappa1 [N/(kPa m^2)] of bundles a and b, maximum
    contraction cmax [m] and supply range [p_min, p_max] [kPa]."""

    name: str
    r: Value
    qmin: Value
    qmax: Value
    k0a: Value
    k1a: Value
    k0b: Value
    k1b: Value
    cmax: Value
    p_min: Value
    p_max: Value

    def __post_init__(self) -> None:
        if not np.all(self.r * (self.qmax - self.qmin) < self.cmax):
            raise ValueError(f"{self.name}: r*(qmax - qmin) must be below Cmax (eq. 25)")

    def contractions(self, q: Value) -> tuple[Value, Value]:
        """(Ca, Cb) = (r (qmax - q), r (q - qmin)) [m] at angle q [rad] (eqs. 23-24)."""
        return self.r * (self.qmax - q), self.r * (q - self.qmin)

    def forces(self, q: Value, pa: Value, pb: Value) -> tuple[Value, Value]:
        """(Fa, Fb) [N] at angle q [rad] and pressures pa, pb [kPa] (eqs. 26-27)."""
        ca, cb = self.contractions(q)
        return (
            bundle_force(pa, ca, self.k0a, self.k1a, self.cmax),
            bundle_force(pb, cb, self.k0b, self.k1b, self.cmax),
        )

    def bundle_stiffnesses(self, q: Value, pa: Value, pb: Value) -> tuple[Value, Value]:
        """(ka, kb) [N/m] (eqs. 28-29)."""
        ca, cb = self.contractions(q)
        return (
            bundle_stiffness(pa, ca, self.k0a, self.k1a, self.cmax),
            bundle_stiffness(pb, cb, self.k0b, self.k1b, self.cmax),
        )

    def torque(self, q: Value, pa: Value, pb: Value) -> Value:
        """Q = r (Fb - Fa) [N m] (eq. 31)."""
        fa, fb = self.forces(q, pa, pb)
        return self.r * (fb - fa)

    def stiffness(self, q: Value, pa: Value, pb: Value) -> Value:
        """Kq = r^2 (ka + kb) [N m/rad] (eq. 37)."""
        ka, kb = self.bundle_stiffnesses(q, pa, pb)
        return self.r * self.r * (ka + kb)

    def torque_and_stiffness(self, q: Value, pa: Value, pb: Value) -> tuple[Value, Value]:
        """(Q [N m], Kq [N m/rad]) in one pass: eqs. 26-31 and 37 inlined."""
        r = self.r
        d_a = self.cmax - r * (self.qmax - q)
        d_b = self.cmax - r * (q - self.qmin)
        ea = self.k0a + self.k1a * pa
        eb = self.k0b + self.k1b * pb
        return r * (eb * d_b * d_b - ea * d_a * d_a), 2.0 * r * r * (ea * d_a + eb * d_b)

    def interval(self, q: Value, torque: Value) -> JointInterval:
        """Reachable stiffness at angle q [rad] holding ``torque`` [N m].

        The antagonist's pressure p ranges over [max(p_min, p where the agonist needs p_min),
        min(p_max, p where the agonist reaches p_max)]; Kq is affine increasing in p.
        Works on floats, and element-wise on arrays (a stacked joint, see
        :meth:`AntagonisticJoints.stacked`).
        """
        r = self.r
        d_a = self.cmax - r * (self.qmax - q)
        d_b = self.cmax - r * (q - self.qmin)
        ant_a = torque >= 0.0  # Q >= 0: b is the agonist, a the antagonist
        # Antagonist's (n) and agonist's (g) distances to full contraction and coefficients.
        a_side = (d_a, self.k0a, self.k1a)
        b_side = (d_b, self.k0b, self.k1b)
        if isinstance(ant_a, bool):  # one joint: a plain choice (the hot path)
            (d_ant, k0n, k1n), (d_ag, k0g, k1g) = (a_side, b_side) if ant_a else (b_side, a_side)
        else:
            (d_ant, k0n, k1n) = (np.where(ant_a, x, y) for x, y in zip(a_side, b_side, strict=True))
            (d_ag, k0g, k1g) = (np.where(ant_a, y, x) for x, y in zip(a_side, b_side, strict=True))
        load = abs(torque) / r  # [N] the agonist pulls this much more than the antagonist
        # Agonist force F_ag = (k0n + k1n p) d_ant^2 + load, so p_ag = u + v p.
        dd_ag = d_ag * d_ag
        ratio = d_ant * d_ant / dd_ag
        u = (k0n * ratio + load / dd_ag - k0g) / k1g
        v = k1n * ratio / k1g
        # Kq = r^2 (k_ant + k_ag) with k = 2 F / d for each bundle.
        r2 = 2.0 * r * r
        kq0 = r2 * (k0n * d_ant + (k0n * d_ant * d_ant + load) / d_ag)
        sigma = r2 * k1n * (d_ant + d_ant * d_ant / d_ag)
        p_min, p_max = self.p_min, self.p_max
        low, high = (p_min - u) / v, (p_max - u) / v
        if isinstance(ant_a, bool):  # floats: _pick's plain conditional, written out
            p_low = low if low > p_min else p_min
            p_high = high if high < p_max else p_max
        else:
            p_low = _pick(low > p_min, low, p_min)
            p_high = _pick(high < p_max, high, p_max)
        return JointInterval(
            # by position, in the field order above: four of these per plan, and a keyword
            # NamedTuple costs 1.4 us more each (tests/test_layers.py names this exception)
            kq0 + sigma * p_low,
            kq0 + sigma * p_high,
            p_low,
            p_high,
            p_low <= p_high,
            ant_a,
            kq0,
            sigma,
            u,
            v,
        )

    def controller(self, q: Value, torque: Value, p_antagonist: Value) -> tuple[Value, Value]:
        """Joint controller Φ (eq. 39): (pressure_a, pressure_b) [kPa] holding ``torque`` [N m]
        at q [rad] with the antagonist at ``p_antagonist`` [kPa] (the agonist's pressure is
        not clipped to the supply range: use :meth:`interval` for that)."""
        ca, cb = self.contractions(q)
        if torque >= 0.0:
            fa = bundle_force(p_antagonist, ca, self.k0a, self.k1a, self.cmax)
            return p_antagonist, bundle_pressure(fa + torque / self.r, cb, self.k0b, self.k1b, self.cmax)
        fb = bundle_force(p_antagonist, cb, self.k0b, self.k1b, self.cmax)
        return bundle_pressure(fb - torque / self.r, ca, self.k0a, self.k1a, self.cmax), p_antagonist

    def closest_pressures(self, iv: JointInterval) -> tuple[Value, Value]:
        """Where no pressure holds the torque: (pa, pb) [kPa] closest to holding it, the
        agonist and the antagonist each at the supply limit that helps."""
        short = iv.u + iv.v * self.p_min > self.p_max  # the agonist would need more than p_max
        p_ant, p_ag = _pick(short, self.p_min, self.p_max), _pick(short, self.p_max, self.p_min)
        return _pick(iv.antagonist_is_a, p_ant, p_ag), _pick(iv.antagonist_is_a, p_ag, p_ant)


class AntagonisticJoints:
    """The h antagonistic joints of one arm; methods take and return (h,) arrays."""

    def __init__(self, joints: list[AntagonisticJoint]) -> None:
        self.joints = tuple(joints)
        self.names = [j.name for j in joints]
        self.h = len(joints)
        self.qmin = np.array([j.qmin for j in joints])
        self.qmax = np.array([j.qmax for j in joints])
        self.r = np.array([j.r for j in joints])
        self.cmax = joints[0].cmax
        self.p_min, self.p_max = joints[0].p_min, joints[0].p_max

    def stacked(self) -> AntagonisticJoint:
        """One joint whose parameters are (h,) arrays: its methods then evaluate every joint
        of the arm at once, element-wise on (..., h) arrays (N trajectory points)."""
        fields = ("r", "qmin", "qmax", "k0a", "k1a", "k0b", "k1b")
        params = {f: np.array([getattr(j, f) for j in self.joints]) for f in fields}
        return AntagonisticJoint(name="*", cmax=self.cmax, p_min=self.p_min, p_max=self.p_max, **params)

    @classmethod
    def from_config(cls, cfg: ExoConfig, names: list[str]) -> AntagonisticJoints:
        m = cfg.muscle
        return cls(
            [
                AntagonisticJoint(
                    name=name,
                    r=j.pulley_radius,
                    qmin=j.actuation_range_rad[0],
                    qmax=j.actuation_range_rad[1],
                    k0a=m.kappa0 * j.muscles_a,
                    k1a=m.kappa1 * j.muscles_a,
                    k0b=m.kappa0 * j.muscles_b,
                    k1b=m.kappa1 * j.muscles_b,
                    cmax=m.max_contraction,
                    p_min=cfg.pressure.min_kpa,
                    p_max=cfg.pressure.max_kpa,
                )
                for name, j in zip(names, cfg.joints, strict=True)
            ]
        )

    # -- checks ---------------------------------------------------------------------------------
    def check_angles(self, q) -> list[float]:
        """q [rad] as floats, each clipped onto its actuation range.

        Raises:
            ShapeError, NonFiniteInput, OutOfActuationRange.
        """
        values = floats(q, self.h, "q", "joint angles")
        out = []
        for i, (v, j) in enumerate(zip(values, self.joints, strict=True)):
            if v < j.qmin - RANGE_TOLERANCE or v > j.qmax + RANGE_TOLERANCE:
                raise OutOfActuationRange(j.name, i, v, j.qmin, j.qmax)
            out.append(min(max(v, j.qmin), j.qmax))
        return out

    def check_pressures(self, p, name: str) -> list[float]:
        """Pressures [kPa] as floats, each within the supply range; raise InvalidPressure."""
        values = floats(p, self.h, name, "pressures")
        for i, v in enumerate(values):
            if v < self.p_min or v > self.p_max:
                raise InvalidPressure(
                    f"{name}[{i}] = {v:.6g} kPa is outside the supply range "
                    f"[{self.p_min:g}, {self.p_max:g}] kPa"
                )
        return values

    # -- forward model, per arm ---------------------------------------------------------
    def _each(self, method: str, q, pa, pb) -> np.ndarray:
        return np.array(
            [
                getattr(j, method)(qi, ai, bi)
                for j, qi, ai, bi in zip(self.joints, _list(q), _list(pa), _list(pb), strict=True)
            ]
        )

    def contractions(self, q) -> np.ndarray:
        """(h, 2) contractions (Ca, Cb) [m]."""
        return np.array([j.contractions(qi) for j, qi in zip(self.joints, _list(q), strict=True)])

    def forces(self, q, pa, pb) -> np.ndarray:
        """(h, 2) bundle forces (Fa, Fb) [N]."""
        return self._each("forces", q, pa, pb)

    def bundle_stiffnesses(self, q, pa, pb) -> np.ndarray:
        """(h, 2) bundle stiffnesses (ka, kb) [N/m]."""
        return self._each("bundle_stiffnesses", q, pa, pb)

    def torque(self, q, pa, pb) -> np.ndarray:
        """(h,) joint torques Q [N m]."""
        return self._each("torque", q, pa, pb)

    def stiffness(self, q, pa, pb) -> np.ndarray:
        """(h,) joint stiffnesses Kq [N m/rad]."""
        return self._each("stiffness", q, pa, pb)

    def intervals(self, q, torque) -> list[JointInterval]:
        """Each joint's :class:`JointInterval` at angles q [rad] and torques [N m]."""
        return [j.interval(qi, ti) for j, qi, ti in zip(self.joints, _list(q), _list(torque), strict=True)]


def _pick(cond, a, b):
    """``a`` where ``cond`` else ``b``: a plain conditional on floats, np.where on arrays."""
    if isinstance(cond, bool | np.bool_):
        return a if cond else b
    return np.where(cond, a, b)


def _list(x) -> list[float]:
    return x.tolist() if isinstance(x, np.ndarray) else list(x)


def floats(x, h: int, name: str, what: str) -> list[float]:
    """``x`` as h finite floats; raise ShapeError or NonFiniteInput naming ``name``."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be a list of {h} numbers ({what})") from None
    if arr.shape != (h,):
        raise ShapeError(f"{name} must have {h} {what}, got shape {arr.shape}")
    values = arr.tolist()
    if not all(map(math.isfinite, values)):
        raise NonFiniteInput(f"{name} contains NaN or Infinity")
    return values
