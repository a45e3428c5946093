r"""Fit one antagonistic joint to torque measurements: pulley radius, actuation range, friction.

With the muscle law of the parameter file (fit it first: :mod:`exoserve.calibration.muscle`),
a joint at angle q [rad] with pressures pa, pb [kPa] exerts

.. math::

    Q = r\,[F_b - F_a],\quad F_a = m_a(\kappa_0 + \kappa_1 p_a)(C_{max} - r(q_{max} - q))^2,\quad
    F_b = m_b(\kappa_0 + \kappa_1 p_b)(C_{max} - r(q - q_{min}))^2 \quad [N\,m]

(docs/model.md §3). The fit finds r [m] and the actuation range's ends qmin, qmax [rad] (the
angles where each bundle is at its nominal length: their zero offsets) by least squares on the
torque. With ``--friction`` and a ``direction`` column (+1 or -1: the way the joint moved to
the pose) it also fits a friction torque band tau_f [N m]: measured = Q + tau_f direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exoserve.calibration import data as cal_data
from exoserve.calibration.data import CalibrationDataError, Table
from exoserve.calibration.fit import Fit, least_squares, outlier_note, outliers
from exoserve.model.config import ExoConfig, JointConfig

# deg: a fitted actuation range that leaves the joint's limits is refused with new limits to
# set, rounded outward to this step (ASSUMED: a tenth of a degree, finer than a lab's stops).
LIMIT_ROUNDING_DEG = 0.1


@dataclass(frozen=True)
class JointCalibration:
    """A joint's fit (r [m], qmin and qmax [rad], optionally friction [N m]) and its data."""

    joint: str
    fit: Fit
    table: Table
    dropped: Table | None
    before: tuple[float, float, float]  # the parameter file's r [m], qmin, qmax [rad]

    @property
    def actuation_range_deg(self) -> tuple[float, float]:
        return math.degrees(self.fit.value("qmin")), math.degrees(self.fit.value("qmax"))

    def summary(self) -> str:
        f, torque = self.fit, self.table.columns["torque_nm"]
        scale = float(np.mean(np.abs(torque)))
        r0, lo0, hi0 = self.before
        lo, hi = self.actuation_range_deg
        lines = [
            f"joint fit of {self.joint}: {len(self.table)} rows from {self.table.source}",
            f"  pulley_radius = {f.value('pulley_radius'):.6g} +- {f.interval('pulley_radius'):.3g} m "
            f"(was {r0:g})",
            f"  actuation_range_deg = [{lo:.4f}, {hi:.4f}] +- [{math.degrees(f.interval('qmin')):.3g}, "
            f"{math.degrees(f.interval('qmax')):.3g}] (was [{math.degrees(lo0):g}, {math.degrees(hi0):g}]; "
            f"zero offsets {lo - math.degrees(lo0):+.4f}, {hi - math.degrees(hi0):+.4f} deg)",
        ]
        if "friction" in f.names:
            lines.append(
                f"  friction band = +-{abs(f.value('friction')):.4g} +- {f.interval('friction'):.3g} N m"
            )
        lines.append(
            f"  residuals: RMS {f.rms:.4g} N m ({100 * f.rms / max(scale, 1e-12):.3g} % of the mean "
            "|torque|), "
            f"worst {f.worst:.4g} N m; condition number {f.condition:.3g}"
        )
        for extra in (
            f.loss_line("N m"),
            outlier_note(f, self.table.lines, f.residuals, self.dropped is not None),
        ):
            if extra:
                lines.append(extra)
        if self.dropped is not None and len(self.dropped):
            rows = ", ".join(str(x) for x in self.dropped.lines.tolist())
            lines.append(f"  --drop-outliers dropped {len(self.dropped)} row(s), lines {rows}")
        return "\n".join(lines)


def joint_config(config: ExoConfig, joint: str) -> tuple[int, JointConfig]:
    """(index, configuration) of the joint named ``joint``; raises naming the choices."""
    names = [j.name for j in config.joints]
    if joint not in names:
        raise CalibrationDataError(f"unknown joint {joint!r}; the parameter file has {names}")
    i = names.index(joint)
    return i, config.joints[i]


def read(path: str | Path, config: ExoConfig, joint: str, units_ok: bool = False) -> Table:
    """A joint CSV, checked (pressures, angles within the joint's limits, direction)."""
    table = cal_data.read_csv(path, cal_data.JOINT_COLUMNS, ("direction",))
    return check(table, config, joint, units_ok)


def check(table: Table, config: ExoConfig, joint: str, units_ok: bool = False) -> Table:
    _, jc = joint_config(config, joint)
    cal_data.check_pressures(table, ("pa_kpa", "pb_kpa"), config.pressure.max_kpa, units_ok)
    q = table.columns["q_deg"]
    lo, hi = jc.limits_deg
    cal_data.reject_first(
        table,
        (q < lo - 5.0) | (q > hi + 5.0),
        q,
        f"q_deg = {{:g}} is outside the joint's limits [{lo:g}, {hi:g}] deg",
    )
    if not units_ok and q.size and float(np.ptp(q)) < 0.05 * (hi - lo) and float(np.abs(q).max()) < math.pi:
        raise CalibrationDataError(
            f"{table.source}: q_deg spans only {float(np.ptp(q)):.3g} deg: radians given as degrees? "
            "(multiply by 57.3), or pass --units-ok"
        )
    if "direction" in table.columns:
        d = table.columns["direction"]
        cal_data.reject_first(table, np.abs(d) != 1.0, d, "direction must be +1 or -1, got {:g}")
    return table


def model_torque(
    table: Table, config: ExoConfig, jc: JointConfig, r: float, qmin: float, qmax: float
) -> np.ndarray:
    """Q = r (Fb - Fa) [N m] at each row with pulley radius r [m] and range [qmin, qmax] [rad]."""
    m = config.muscle
    c = table.columns
    q = np.radians(c["q_deg"])
    cmax = m.max_contraction
    da = cmax - r * (qmax - q)
    db = cmax - r * (q - qmin)
    fa = jc.muscles_a * (m.kappa0 + m.kappa1 * c["pa_kpa"]) * da * da
    fb = jc.muscles_b * (m.kappa0 + m.kappa1 * c["pb_kpa"]) * db * db
    return r * (fb - fa)


def _fit(
    table: Table,
    config: ExoConfig,
    jc: JointConfig,
    friction: bool,
    loss: str = "linear",
    f_scale: float | None = None,
) -> Fit:
    q0 = [math.radians(x) for x in jc.actuation_range_deg]
    names = ["pulley_radius", "qmin", "qmax"]
    x0 = [jc.pulley_radius, q0[0], q0[1]]
    lower = [1e-4, q0[0] - math.radians(30.0), q0[1] - math.radians(30.0)]
    upper = [0.2, q0[0] + math.radians(30.0), q0[1] + math.radians(30.0)]
    direction = table.columns.get("direction")
    if friction:
        if direction is None:
            raise CalibrationDataError("--friction needs a direction column (+1 or -1 per row)")
        names.append("friction")
        x0.append(0.01)
        lower.append(-np.inf)
        upper.append(np.inf)

    def residual(x: np.ndarray) -> np.ndarray:
        r = table.columns["torque_nm"] - model_torque(table, config, jc, x[0], x[1], x[2])
        return r - x[3] * direction if friction else r

    cal_data.check_enough(table, len(names), ", ".join(names))
    typical = [0.01, 1.0, 1.0, 0.1][: len(names)]  # m, rad, rad, N m
    return least_squares(
        residual, x0, names, lower, upper, f"joint fit of {table.source}", typical, loss, f_scale
    )


def calibrate(
    table: Table,
    config: ExoConfig,
    joint: str,
    friction: bool = False,
    drop_outliers: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
) -> JointCalibration:
    """Fit the joint's pulley radius and actuation range (and friction) to checked rows.

    ``loss``: ``linear`` (least squares) or a robust loss of :data:`~exoserve.calibration.fit.LOSSES`;
    ``f_scale``: its margin [N m] (default: 1.345 robust standard deviations of the residuals).

    Raises:
        CalibrationDataError: too few rows, no convergence, badly conditioned, contractions
            beyond the muscle's maximum at the fitted parameters, or a fitted actuation range
            outside the joint's limits (said at once, naming the limits to set: nothing is
            written).
    """
    _, jc = joint_config(config, joint)
    fit = _fit(table, config, jc, friction, loss, f_scale)
    dropped = None
    if drop_outliers:
        mask = outliers(fit.residuals)
        dropped = table.subset(mask)
        if mask.any():
            table = table.subset(~mask)
            fit = _fit(table, config, jc, friction, loss, f_scale)
    r, qmin, qmax = fit.values[:3]
    q = np.radians(table.columns["q_deg"])
    worst = float(max(np.max(r * (qmax - q)), np.max(r * (q - qmin))))
    if worst >= config.muscle.max_contraction:
        raise CalibrationDataError(
            f"joint fit of {table.source}: at the fitted parameters a bundle would contract "
            f"{worst:.4g} m, beyond its maximum {config.muscle.max_contraction:.4g} m: calibrate the "
            "muscles first, or check the angles"
        )
    check_range_within_limits(fit, jc, table.source)
    before = (jc.pulley_radius, *(math.radians(x) for x in jc.actuation_range_deg))
    return JointCalibration(joint, fit, table, dropped, before)  # type: ignore[arg-type]


def check_range_within_limits(fit: Fit, jc: JointConfig, source: str) -> None:
    """Refuse, right after the fit, a fitted actuation range [deg] that leaves the joint's
    ``limits_deg`` [deg]: a parameter file must hold its range within its limits.

    The message gives the fit, which end crosses and by how much [deg], and the change to make
    (the limits, rounded outward to LIMIT_ROUNDING_DEG, in the base file; or the angles' zero).
    The range is not clipped to the limits: its ends are the bundles' zero offsets, and moving
    one changes that bundle's contraction r (q - qmin) or r (qmax - q) [m] at every angle.

    Raises:
        CalibrationDataError: an end of the fitted range lies outside the limits.
    """
    lo, hi = (math.degrees(fit.value(k)) for k in ("qmin", "qmax"))
    lim_lo, lim_hi = jc.limits_deg
    if lim_lo <= lo and hi <= lim_hi:
        return
    step = LIMIT_ROUNDING_DEG
    crossing = []
    if lo < lim_lo:
        crossing.append(f"qmin {lo:.4f} deg lies {lim_lo - lo:.4f} deg below the lower limit {lim_lo:g}")
    if hi > lim_hi:
        crossing.append(f"qmax {hi:.4f} deg lies {hi - lim_hi:.4f} deg above the upper limit {lim_hi:g}")
    new_lo = min(lim_lo, math.floor(lo / step) * step)
    new_hi = max(lim_hi, math.ceil(hi / step) * step)
    raise CalibrationDataError(
        f"joint fit of {source}: the fit converged (pulley_radius {fit.value('pulley_radius'):.6g} m, "
        f"actuation range [{lo:.4f}, {hi:.4f}] +- [{math.degrees(fit.interval('qmin')):.3g}, "
        f"{math.degrees(fit.interval('qmax')):.3g}] deg, RMS {fit.rms:.4g} N m), but its "
        f"{' and '.join(crossing)} of {jc.name}'s limits_deg [{lim_lo:g}, {lim_hi:g}], and a "
        "parameter file's actuation range must lie within its limits; nothing was written. If the "
        f"joint does reach there (or its limits are ASSUMED), set limits_deg = [{new_lo:g}, "
        f"{new_hi:g}] for {jc.name} in the base file (--config; a whole parameter file: "
        "'exoserve config show > base.toml' writes the packaged one) and run again; if it does not, "
        "check the zero of q_deg (an offset of the angle sensor shifts the whole range)"
    )
