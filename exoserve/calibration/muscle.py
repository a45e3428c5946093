r"""Fit the muscle law to test-rig data: kappa0, kappa1 and the maximum contraction.

A bundle of m muscles at pressure p [kPa] and contraction C [m] pulls with
:math:`F = m (\kappa_0 + \kappa_1 p)(C_{max} - C)^2` [N] (docs/model.md §2). The fit finds
kappa0 [N/m^2 per muscle], kappa1 [N/(kPa m^2) per muscle] and Cmax [m] (reported also as the
minimum length ratio Lmin/Ln = 1 - Cmax/Ln of the parameter file) by least squares on the
force, with 95 % intervals. With a ``branch`` column it also fits the rising and the falling
branches apart: their gap is the hysteresis band the single law cannot render.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exoserve.calibration import data as cal_data
from exoserve.calibration.data import Table
from exoserve.calibration.fit import Fit, least_squares, outlier_note, outliers
from exoserve.errors import require_matplotlib
from exoserve.model.config import ExoConfig

PARAMETERS = ("kappa0", "kappa1", "max_contraction")


@dataclass(frozen=True)
class MuscleCalibration:
    """The muscle fit and what it is based on.

    Attributes:
        fit: the fit of every kept row (kappa0 [N/m^2], kappa1 [N/(kPa m^2)], Cmax [m]).
        table: the rows kept.
        dropped: the rows --drop-outliers removed (empty without it).
        branches: branch name -> its own fit, where the data have both branches.
        hysteresis_gap: (mean, max) |F_rising - F_falling| [N] over the kept rows, or None.
        nominal_length: Ln [m], for the minimum length ratio.
    """

    fit: Fit
    table: Table
    dropped: Table | None
    branches: dict[str, Fit]
    hysteresis_gap: tuple[float, float] | None
    nominal_length: float

    @property
    def min_length_ratio(self) -> float:
        """Lmin / Ln = 1 - Cmax / Ln [-]."""
        return 1.0 - self.fit.value("max_contraction") / self.nominal_length

    def predicted(self, fit: Fit | None = None) -> np.ndarray:
        """The fitted law's force [N] at every kept row."""
        f = fit or self.fit
        return model_force(self.table, *f.values)

    def summary(self) -> str:
        """A plain-text report: values, intervals, residuals, hysteresis, dropped rows."""
        f, force = self.fit, self.table.columns["force_n"]
        scale = float(np.mean(np.abs(force)))
        worst_i = int(np.argmax(np.abs(f.residuals)))
        worst_pct = 100.0 * abs(f.residuals[worst_i]) / max(abs(force[worst_i]), 1e-12)
        lines = [
            f"muscle fit of {len(self.table)} rows from {self.table.source}",
            f"  kappa0          = {f.value('kappa0'):.6g} +- {f.interval('kappa0'):.3g} "
            "N/m^2 per muscle (95 %)",
            f"  kappa1          = {f.value('kappa1'):.6g} +- {f.interval('kappa1'):.3g} "
            "N/(kPa m^2) per muscle",
            f"  max_contraction = {f.value('max_contraction'):.6g} +- {f.interval('max_contraction'):.3g} m"
            f"  (min_length_ratio {self.min_length_ratio:.6g})",
            f"  residuals: RMS {f.rms:.4g} N ({100 * f.rms / scale:.3g} % of the mean force), worst "
            f"{f.worst:.4g} N ({worst_pct:.3g} % of its row's force, line {self.table.lines[worst_i]})",
            f"  condition number {f.condition:.3g}, {f.dof} degrees of freedom",
        ]
        for extra in (
            f.loss_line("N"),
            outlier_note(f, self.table.lines, f.residuals, self.dropped is not None),
        ):
            if extra:
                lines.append(extra)
        for name, bf in self.branches.items():
            lines.append(
                f"  {name:<8} branch: kappa0 {bf.value('kappa0'):.6g}, kappa1 {bf.value('kappa1'):.6g}, "
                f"max_contraction {bf.value('max_contraction'):.6g} m, RMS {bf.rms:.4g} N"
            )
        if self.hysteresis_gap is not None:
            mean, top = self.hysteresis_gap
            lines.append(
                f"  hysteresis band: rising - falling force {mean:.4g} N mean, {top:.4g} N largest "
                f"({100 * mean / scale:.3g} % of the mean force); one law renders neither branch exactly"
            )
        if self.dropped is not None and len(self.dropped):
            rows = ", ".join(str(x) for x in self.dropped.lines.tolist())
            lines.append(f"  --drop-outliers dropped {len(self.dropped)} row(s), lines {rows}")
        return "\n".join(lines)


def model_force(table: Table, kappa0: float, kappa1: float, cmax: float) -> np.ndarray:
    """F = m (kappa0 + kappa1 p)(Cmax - C)^2 [N] at each row (m = ``muscles``, default 1)."""
    c = table.columns
    m = c.get("muscles", np.ones(len(table)))
    d = cmax - c["contraction_m"]
    return m * (kappa0 + kappa1 * c["pressure_kpa"]) * d * d


def read(path: str | Path, config: ExoConfig, units_ok: bool = False) -> Table:
    """A muscle CSV, checked against the parameter file's supply range and muscle length."""
    table = cal_data.read_csv(path, cal_data.MUSCLE_COLUMNS, ("muscles", "branch"))
    return check(table, config, units_ok)


def check(table: Table, config: ExoConfig, units_ok: bool = False) -> Table:
    """Units and ranges of muscle rows (see :mod:`exoserve.calibration.data`)."""
    cal_data.check_pressures(table, ("pressure_kpa",), config.pressure.max_kpa, units_ok)
    cal_data.check_contractions(table, "contraction_m", config.muscle.nominal_length)
    force = table.columns["force_n"]
    # A muscle only pulls: a force below zero by more than a load cell's noise near zero
    # (10 % of the largest force) is a sign or column error.
    cal_data.reject_first(
        table,
        force < -0.1 * float(np.abs(force).max(initial=0.0)),
        force,
        "force_n = {:g} N is negative: a muscle only pulls (give the pulling force as positive)",
    )
    if "muscles" in table.columns:
        m = table.columns["muscles"]
        cal_data.reject_first(table, (m < 1) | (m != np.round(m)), m, "muscles must be a whole number >= 1")
    cal_data.check_enough(table, len(PARAMETERS), "kappa0, kappa1, max_contraction")
    return table


def _fit(table: Table, config: ExoConfig, loss: str = "linear", f_scale: float | None = None) -> Fit:
    c = table.columns["contraction_m"]
    ln = config.muscle.nominal_length
    c_top = float(c.max())
    x0 = [config.muscle.kappa0, config.muscle.kappa1, max(config.muscle.max_contraction, 1.05 * c_top)]
    return least_squares(
        lambda x: table.columns["force_n"] - model_force(table, *x),
        x0,
        PARAMETERS,
        lower=[0.0, 1e-9, c_top * (1.0 + 1e-9) + 1e-12],
        upper=[np.inf, np.inf, 0.5 * ln],
        what=f"muscle fit of {table.source}",
        loss=loss,
        f_scale=f_scale,
    )


def calibrate(
    table: Table,
    config: ExoConfig,
    drop_outliers: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
) -> MuscleCalibration:
    """Fit kappa0, kappa1 and Cmax to checked muscle rows (:func:`read`).

    ``loss``: ``linear`` (least squares) or a robust loss of :data:`~exoserve.calibration.fit.LOSSES`;
    ``f_scale``: its margin [N] (default: 1.345 robust standard deviations of the residuals).

    Raises:
        CalibrationDataError: too few rows, no convergence, badly conditioned.
    """
    dropped = None
    fit = _fit(table, config, loss, f_scale)
    if drop_outliers:
        mask = outliers(fit.residuals)
        if mask.any():
            dropped = table.subset(mask)
            table = table.subset(~mask)
            cal_data.check_enough(table, len(PARAMETERS), "kappa0, kappa1, max_contraction")
            fit = _fit(table, config, loss, f_scale)
        else:
            dropped = table.subset(mask)
    branches: dict[str, Fit] = {}
    gap = None
    if "branch" in table.columns:
        b = table.columns["branch"]
        parts = {"rising": b > 0, "falling": b < 0}
        if all(int(mask.sum()) >= 3 * len(PARAMETERS) for mask in parts.values()):
            branches = {name: _fit(table.subset(mask), config, loss, f_scale) for name, mask in parts.items()}
            diff = model_force(table, *branches["rising"].values) - model_force(
                table, *branches["falling"].values
            )
            gap = (float(np.mean(np.abs(diff))), float(np.max(np.abs(diff))))
    return MuscleCalibration(fit, table, dropped, branches, gap, config.muscle.nominal_length)


def plot(cal: MuscleCalibration, path: str | Path) -> None:
    """Measured against fitted force, and the residuals against pressure (PNG)."""
    plt = require_matplotlib()

    force = cal.table.columns["force_n"]
    pred = cal.predicted()
    pressure = cal.table.columns["pressure_kpa"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2))
    a.scatter(pred, force, s=12, label="measured")
    top = float(max(force.max(), pred.max()))
    a.plot([0, top], [0, top], "k--", lw=1, label="fit = data")
    a.set_xlabel("fitted force [N]")
    a.set_ylabel("measured force [N]")
    a.set_title("muscle law: F = m (kappa0 + kappa1 p)(Cmax - C)^2")
    a.legend()
    b.scatter(pressure, force - pred, s=12, c=cal.table.columns["contraction_m"], cmap="viridis")
    b.axhline(0.0, color="k", lw=1)
    b.set_xlabel("pressure [kPa]")
    b.set_ylabel("measured - fitted [N]")
    b.set_title(f"residuals (RMS {cal.fit.rms:.3g} N; colour: contraction)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
