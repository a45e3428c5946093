r"""Fit a wearer's ``support`` to measured holding torques: how much of their arm's weight the
device carries.

A row holds a pose q [deg] and the four joint torques [N m] the device exerted to hold it still
with the wearer inside (from torque sensors, or the muscle law at the measured pressures). The
model is

.. math::

    \tau(q) = G_{exo}(q) + s\,G_{w}(q) \quad [N\,m]

with :math:`G_{exo}` the empty exo's gravity torques and :math:`G_w` those of the wearer's whole
arm (the profile's segments, :mod:`exoserve.model.wearer`); ``s`` is the profile's ``support``.
The fit finds s by least squares on the torques (four residuals a row) with a 95 % interval,
within [0, 1.5] (a fitted s above 1 says the profile's arm is lighter than the wearer's, or the
device pushes it up: it is refused, naming what to check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exoserve.calibration import data as cal_data
from exoserve.calibration.data import CalibrationDataError, Table
from exoserve.calibration.fit import Fit, least_squares, outlier_note, outliers
from exoserve.errors import InputError
from exoserve.model.config import ExoConfig, WearerConfig
from exoserve.model.wearer import resolve_wearer
from exoserve.stiffness.exoskeleton import Exoskeleton

H = 4
WEARER_COLUMNS = (*(f"q{i}_deg" for i in range(1, H + 1)), *(f"tau{i}_nm" for i in range(1, H + 1)))
SUPPORT_BOUNDS = (0.0, 1.5)  # the search range of s (a fit beyond 1 is refused, see module)


@dataclass(frozen=True)
class WearerCalibration:
    """The support fit of one profile and its data."""

    profile: str
    arm: str
    fit: Fit
    table: Table
    dropped: Table | None
    before: float  # the profile's support in the parameter file

    def summary(self) -> str:
        f = self.fit
        tau = np.stack([self.table.columns[f"tau{i}_nm"] for i in range(1, H + 1)], axis=1)
        scale = float(np.mean(np.abs(tau)))
        lines = [
            f"wearer fit of {self.profile} on the {self.arm} arm: {len(self.table)} rows from "
            f"{self.table.source}",
            f"  support = {f.value('support'):.4f} +- {f.interval('support'):.3g} "
            f"(95 %; was {self.before:g})",
            f"  residuals: RMS {f.rms:.4g} N m ({100 * f.rms / max(scale, 1e-12):.3g} % of the mean "
            f"|torque|), worst {f.worst:.4g} N m",
        ]
        for extra in (
            f.loss_line("N m"),
            outlier_note(f, np.repeat(self.table.lines, H), f.residuals, self.dropped is not None),
        ):
            if extra:
                lines.append(extra)
        if self.dropped is not None and len(self.dropped):
            rows = ", ".join(str(x) for x in self.dropped.lines.tolist())
            lines.append(f"  --drop-outliers dropped {len(self.dropped)} row(s), lines {rows}")
        return "\n".join(lines)


def read(path: str | Path, config: ExoConfig, units_ok: bool = False) -> Table:
    """A wearer CSV (q1_deg..q4_deg, tau1_nm..tau4_nm), checked: angles within the joints'
    limits [deg]."""
    return check(cal_data.read_csv(path, WEARER_COLUMNS, ()), config, units_ok)


def check(table: Table, config: ExoConfig, units_ok: bool = False) -> Table:
    spans = []
    for i, jc in enumerate(config.joints, start=1):
        q = table.columns[f"q{i}_deg"]
        lo, hi = jc.limits_deg
        cal_data.reject_first(
            table,
            (q < lo) | (q > hi),
            q,
            f"q{i}_deg = {{:g}} is outside {jc.name}'s limits [{lo:g}, {hi:g}] deg",
        )
        spans.append(float(np.ptp(q)) if q.size else 0.0)
    if not units_ok and table.columns["q1_deg"].size and max(spans) < 3.0:
        raise CalibrationDataError(
            f"{table.source}: the angles span at most {max(spans):.3g} deg: radians given as degrees? "
            "(multiply by 57.3), or pass --units-ok"
        )
    return table


def gravity_parts(
    table: Table, config: ExoConfig, wearer: WearerConfig, arm: str
) -> tuple[np.ndarray, np.ndarray]:
    """(G_exo, G_w) [N m], each (rows, 4): the empty exo's gravity torques and the wearer's whole
    arm's at each row's pose."""
    empty = Exoskeleton(config).arm(arm).chain
    full = Exoskeleton(config, wearer.model_copy(update={"support": 1.0})).arm(arm).chain
    q = np.radians(np.stack([table.columns[f"q{i}_deg"] for i in range(1, H + 1)], axis=1))
    g0 = np.array([empty.kinematics(qi).gravity for qi in q])
    g1 = np.array([full.kinematics(qi).gravity for qi in q])
    return g0, g1 - g0


def _fit(
    table: Table, config: ExoConfig, wearer: WearerConfig, arm: str, loss: str, f_scale: float | None
) -> Fit:
    cal_data.check_enough(table, 1, "support")
    g0, gw = gravity_parts(table, config, wearer, arm)
    tau = np.stack([table.columns[f"tau{i}_nm"] for i in range(1, H + 1)], axis=1)
    if not float(np.abs(gw).max()) > 0.0:
        raise CalibrationDataError(f"{table.source}: the wearer's arm has no gravity torque at these poses")

    def residual(x: np.ndarray) -> np.ndarray:
        return (tau - g0 - x[0] * gw).ravel()

    start = min(max(wearer.support, 0.05), 1.0)
    return least_squares(
        residual, [start], ["support"], [SUPPORT_BOUNDS[0]], [SUPPORT_BOUNDS[1]],
        f"wearer fit of {table.source}", [1.0], loss, f_scale,
    )  # fmt: skip


def calibrate(
    table: Table,
    config: ExoConfig,
    profile: str,
    arm: str = "right",
    drop_outliers: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
) -> WearerCalibration:
    """Fit the ``profile``'s support to checked rows measured on ``arm``.

    Raises:
        CalibrationDataError: an unknown profile, too few rows, no convergence, or a fitted
            support above 1 (beyond what a device carrying the whole arm holds)."""
    try:
        wearer = resolve_wearer(config, profile)
    except InputError as exc:
        raise CalibrationDataError(str(exc)) from None
    if wearer is None:
        raise CalibrationDataError("name a wearer profile of the parameter file (not 'none')")
    fit = _fit(table, config, wearer, arm, loss, f_scale)
    dropped = None
    if drop_outliers:
        mask = np.asarray(np.asarray(outliers(fit.residuals)).reshape(-1, H).any(axis=1), dtype=bool)
        dropped = table.subset(mask)
        if mask.any():
            table = table.subset(~mask)
            fit = _fit(table, config, wearer, arm, loss, f_scale)
    s, half = fit.value("support"), fit.interval("support")
    if s - half > 1.0:
        raise CalibrationDataError(
            f"wearer fit of {table.source}: support {s:.4f} +- {half:.3g} is above 1: the device held "
            f"more than the profile {profile!r}'s whole arm weighs; check the profile's body_mass and "
            "height, or the torques' sign and zero"
        )
    if not math.isfinite(half):
        raise CalibrationDataError(f"wearer fit of {table.source}: the interval is undefined")
    return WearerCalibration(profile, arm, fit, table, dropped, wearer.support)
