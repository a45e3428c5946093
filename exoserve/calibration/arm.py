r"""Fit the four pulley radii of one arm to hand compliance measurements.

A row holds a pose q [deg], the eight pressures [kPa] holding it, a small force increment F
[N] pushed on the hand and the hand's displacement d [m] it caused. At fixed pressures the
full stiffness model predicts :math:`d = B_c(q, p_a, p_b; r)\,F` (docs/model.md §5b:
:math:`B_c = J K^{-1} J^T`, K = diag(Kq) + gravity's Hessian), and each pulley radius r_i [m]
sets its joint's contractions and stiffness :math:`K_{q,i} = r_i^2 (k_a + k_b)`. The fit finds
the radii by least squares on the displacements (three residuals a row), with 95 % intervals.
Use a small force (the model is the tangent stiffness) and displacements in metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from exoserve.calibration import data as cal_data
from exoserve.calibration.data import CalibrationDataError, Table
from exoserve.calibration.fit import Fit, least_squares, outlier_note, outliers
from exoserve.errors import InputError
from exoserve.stiffness.exoskeleton import Arm, Exoskeleton
from exoserve.stiffness.joint_space import joint_space_state

H = 4
ARM_COLUMNS = (
    *(f"q{i}_deg" for i in range(1, H + 1)),
    *(f"pa{i}_kpa" for i in range(1, H + 1)),
    *(f"pb{i}_kpa" for i in range(1, H + 1)),
    "fx_n",
    "fy_n",
    "fz_n",
    "dx_m",
    "dy_m",
    "dz_m",
)


@dataclass(frozen=True)
class ArmCalibration:
    """The arm fit (a pulley radius [m] per joint) and its data."""

    arm: str
    joint_names: tuple[str, ...]
    fit: Fit
    table: Table
    dropped: Table | None
    before: tuple[float, ...]

    def summary(self) -> str:
        f = self.fit
        disp = np.stack([self.table.columns[k] for k in ("dx_m", "dy_m", "dz_m")], axis=1)
        scale = float(np.mean(np.linalg.norm(disp, axis=1)))
        lines = [f"arm fit of {self.arm}: {len(self.table)} rows from {self.table.source}"]
        for name, r0 in zip(self.joint_names, self.before, strict=True):
            key = f"pulley_radius.{name}"
            lines.append(
                f"  {name:<20} pulley_radius = {f.value(key):.6g} +- {f.interval(key):.3g} m (was {r0:g})"
            )
        lines.append(
            f"  residuals: RMS {f.rms * 1e3:.4g} mm ({100 * f.rms / max(scale, 1e-300):.3g} % of the mean "
            f"displacement), worst {f.worst * 1e3:.4g} mm; condition number {f.condition:.3g}"
        )
        per_row = np.linalg.norm(f.residuals.reshape(-1, 3), axis=1)
        for extra in (f.loss_line("m"), outlier_note(f, self.table.lines, per_row, self.dropped is not None)):
            if extra:
                lines.append(extra)
        if self.dropped is not None and len(self.dropped):
            rows = ", ".join(str(x) for x in self.dropped.lines.tolist())
            lines.append(
                f"  --drop-outliers dropped {len(self.dropped)} row(s) (3 residuals each), lines {rows}"
            )
        return "\n".join(lines)


def read(path: str | Path, exo: Exoskeleton, units_ok: bool = False) -> Table:
    table = cal_data.read_csv(path, ARM_COLUMNS, ())
    return check(table, exo, units_ok)


def check(table: Table, exo: Exoskeleton, units_ok: bool = False) -> Table:
    """Pressures, displacements in metres (not mm), a force in every row."""
    names = tuple(f"p{s}{i}_kpa" for s in "ab" for i in range(1, H + 1))
    cal_data.check_pressures(table, names, exo.config.pressure.max_kpa, units_ok)
    disp = np.stack([table.columns[k] for k in ("dx_m", "dy_m", "dz_m")], axis=1)
    force = np.stack([table.columns[k] for k in ("fx_n", "fy_n", "fz_n")], axis=1)
    top = float(np.abs(disp).max(initial=0.0))
    if top >= 0.1:
        raise CalibrationDataError(
            f"{table.source}: a displacement reaches {top:g} m: mm given as m? (divide by 1000); the "
            "model is the tangent stiffness, so push so that the hand moves millimetres"
        )
    none = np.flatnonzero(np.linalg.norm(force, axis=1) == 0.0)
    if none.size:
        raise CalibrationDataError(f"{table.source} line {table.lines[none[0]]}: the force is zero")
    cal_data.check_enough(table, H, "a pulley radius per joint")
    return table


class _Rows(NamedTuple):
    """Per-row quantities that do not depend on the radii: angles [rad], pressures [kPa],
    forces [N], and the chain's Jacobian [m/rad] and gravity Hessian dG/dq [N m/rad]."""

    q: np.ndarray
    pa: np.ndarray
    pb: np.ndarray
    force: np.ndarray
    jacobian: list[np.ndarray]
    gravity_stiffness: list[np.ndarray]


def _rows(table: Table, base: Arm) -> _Rows:
    c = table.columns
    q = np.radians(np.stack([c[f"q{i}_deg"] for i in range(1, H + 1)], axis=1))
    pa = np.stack([c[f"pa{i}_kpa"] for i in range(1, H + 1)], axis=1)
    pb = np.stack([c[f"pb{i}_kpa"] for i in range(1, H + 1)], axis=1)
    force = np.stack([c[k] for k in ("fx_n", "fy_n", "fz_n")], axis=1)
    jac, dg = [], []
    for i, qi in enumerate(q):
        try:
            base.joints.check_angles(qi)
        except InputError as exc:
            raise CalibrationDataError(f"{table.source} line {table.lines[i]}: {exc}") from None
        st = base.chain.statics(qi)
        jac.append(st.kinematics.jacobian)
        dg.append(st.gravity_stiffness)
    return _Rows(q, pa, pb, force, jac, dg)


def model_displacement(rows: _Rows, base: Arm, radii: np.ndarray) -> np.ndarray:
    """(n, 3) d = Bc F [m] of the full model (no hand load but the push) at each row, with the
    given radii [m]; NaN rows where K = diag(Kq) + dG/dq is not positive definite."""
    joints = [dataclasses.replace(j, r=float(r)) for j, r in zip(base.joints.joints, radii, strict=True)]
    out = np.full((rows.q.shape[0], 3), np.nan)
    for i in range(rows.q.shape[0]):
        kq = np.array(
            [
                j.torque_and_stiffness(qi, a, b)[1]
                for j, qi, a, b in zip(joints, rows.q[i], rows.pa[i], rows.pb[i], strict=True)
            ]
        )
        state = joint_space_state(rows.jacobian[i], kq, rows.gravity_stiffness[i])
        if state.compliance is not None:
            out[i] = state.compliance @ rows.force[i]
    return out


def calibrate(
    table: Table,
    exo: Exoskeleton,
    arm: str = "right",
    drop_outliers: bool = False,
    loss: str = "linear",
    f_scale: float | None = None,
) -> ArmCalibration:
    """Fit the arm's pulley radii to checked rows.

    ``loss``: ``linear`` (least squares) or a robust loss of :data:`~exoserve.calibration.fit.LOSSES`
    on each displacement component; ``f_scale``: its margin [m] (default: 1.345 robust standard
    deviations of the residuals).

    Raises:
        CalibrationDataError: a pose outside the actuation range, too few rows, no
            convergence, badly conditioned.
    """
    base = exo.arm(arm)
    names = tuple(j.name for j in exo.config.joints)  # the parameter file's names (both arms)
    r0 = np.array([j.r for j in base.joints.joints])
    # the largest radius at which the actuation range still fits the muscle's contraction
    top = np.array([0.999 * j.cmax / (j.qmax - j.qmin) for j in base.joints.joints])
    disp = np.stack([table.columns[k] for k in ("dx_m", "dy_m", "dz_m")], axis=1)

    def run(t: Table, d: np.ndarray) -> Fit:
        rows = _rows(t, base)

        def residual(x: np.ndarray) -> np.ndarray:
            pred = model_displacement(rows, base, x)
            return np.nan_to_num(d - pred, nan=1.0).ravel()  # an unstable row: a large residual

        return least_squares(
            residual,
            np.minimum(r0, 0.9 * top),
            [f"pulley_radius.{n}" for n in names],
            lower=np.full(H, 1e-3),
            upper=top,
            what=f"arm fit of {t.source}",
            loss=loss,
            f_scale=f_scale,
        )

    fit = run(table, disp)
    dropped = None
    if drop_outliers:
        mask = outliers(np.linalg.norm(fit.residuals.reshape(-1, 3), axis=1))
        dropped = table.subset(mask)
        if mask.any():
            table = table.subset(~mask)
            disp = disp[~mask]
            fit = run(table, disp)
    return ArmCalibration(arm, names, fit, table, dropped, tuple(r0.tolist()))
