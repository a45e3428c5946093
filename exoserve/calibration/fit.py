"""Least squares with confidence intervals, conditioning checks, robust losses and explicit
outlier removal.

A wrapper over :func:`scipy.optimize.least_squares`: the parameters' covariance is
s^2 (J^T J)^-1 at the optimum (J the Jacobian of the residuals, s^2 = RSS / (n - p)); the
intervals are +-t(0.975, n - p) sqrt(diag(cov)) (95 %, Student's t).

A robust loss (``soft_l1``, ``huber``, ``cauchy``, ``arctan``: SciPy's) weighs residuals beyond
``f_scale`` (the data's units) less than their square, so that a few gross errors do not pull
the fit. Its default f_scale is ROBUST_SCALE_SIGMAS robust standard deviations (1.4826 x the
median absolute deviation) of the residuals: of the least-squares fit first, then once more of
the robust fit's own. Its covariance is Huber's for M-estimators,
K^2 [sum psi^2 / (n - p)] / mean(psi')^2 (J^T J)^-1 with psi(r) = rho'(z) r, z = (r / f_scale)^2
and K = 1 + (p / n) var(psi') / mean(psi')^2 (statsmodels' RLM ``H1``); for the linear loss it is
the one above.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from exoserve.calibration.data import CalibrationDataError

# Above this condition number of the column-scaled Jacobian the data do not pin every parameter
# (well-posed fits of the formats here measure 3-30).
MAX_CONDITION = 1e4
# --drop-outliers: rows whose residual exceeds this many robust standard deviations (MAD).
OUTLIER_SIGMAS = 4.0
# --loss: SciPy's losses; "linear" is least squares.
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
# ASSUMED: a robust loss's default f_scale in robust standard deviations of the residuals
# (the data's units: N, N m, m): Huber's 1.345, with which his loss keeps 95 % of least
# squares' efficiency on normal noise.
ROBUST_SCALE_SIGMAS = 1.345


@dataclass(frozen=True)
class Fit:
    """A fitted parameter vector and what the data say about it.

    Attributes:
        names: parameter names.
        values: (p,) fitted values (units per parameter, see the caller).
        half_widths: (p,) 95 % confidence half-widths, same units.
        residuals: (n,) data minus model at the optimum (units of the data).
        rms, worst: RMS and largest |residual| (units of the data).
        condition: condition number of the column-scaled Jacobian.
        dof: degrees of freedom n - p.
        loss: the loss minimised (one of LOSSES).
        f_scale: a robust loss's soft margin between inlier and outlier residuals (units of
            the data); None for the linear loss.
        f_scale_given: whether f_scale was given (else it is ROBUST_SCALE_SIGMAS robust
            standard deviations of the residuals).
    """

    names: tuple[str, ...]
    values: np.ndarray
    half_widths: np.ndarray
    residuals: np.ndarray
    rms: float
    worst: float
    condition: float
    dof: int
    loss: str = "linear"
    f_scale: float | None = None
    f_scale_given: bool = False

    def value(self, name: str) -> float:
        return float(self.values[self.names.index(name)])

    def interval(self, name: str) -> float:
        return float(self.half_widths[self.names.index(name)])

    def loss_line(self, unit: str) -> str | None:
        """The report's line on a robust loss (``unit``: the data's), or None for least squares."""
        if self.loss == "linear":
            return None
        how = "given" if self.f_scale_given else f"{ROBUST_SCALE_SIGMAS:g} robust SD of the residuals"
        return (
            f"  loss {self.loss}, f_scale {self.f_scale:.4g} {unit} ({how}); intervals of an "
            "M-estimator (Huber's covariance)"
        )

    def loss_note(self, unit: str) -> str:
        """``""`` for least squares, else ``", loss soft_l1 (f_scale 2.1 N)"`` (``unit``: the
        data's), for the parameter file's notes."""
        if self.loss == "linear":
            return ""
        return f", loss {self.loss} (f_scale {self.f_scale:.3g} {unit})"


def check_loss(loss: str, f_scale: float | None) -> None:
    """A loss of LOSSES, and an f_scale (units of the data) > 0 only with a robust loss.

    Raises:
        CalibrationDataError: naming the choices.
    """
    if loss not in LOSSES:
        raise CalibrationDataError(f"unknown loss {loss!r}; choose one of {list(LOSSES)}")
    if f_scale is None:
        return
    if loss == "linear":
        raise CalibrationDataError(
            f"--f-scale is the margin of a robust loss; choose one with --loss ({', '.join(LOSSES[1:])})"
        )
    if not (np.isfinite(f_scale) and f_scale > 0.0):
        raise CalibrationDataError(
            f"--f-scale must be a positive number in the data's units, got {f_scale:g}"
        )


def least_squares(
    residual: Callable[[np.ndarray], np.ndarray],
    x0: Sequence[float],
    names: Sequence[str],
    lower: Sequence[float] | np.ndarray,
    upper: Sequence[float] | np.ndarray,
    what: str,
    typical: Sequence[float] | None = None,
    loss: str = "linear",
    f_scale: float | None = None,
) -> Fit:
    """Fit ``residual(x)`` (data - model) from ``x0`` within [lower, upper]; ``typical``: each
    parameter's typical magnitude (its scale where x0 is near zero, e.g. 1 for an angle [rad]).

    ``loss``: one of LOSSES (``linear``: least squares); ``f_scale``: a robust loss's margin in
    the residuals' units (default ROBUST_SCALE_SIGMAS robust standard deviations of them).

    Raises:
        CalibrationDataError: the solver did not converge, or the fit is badly conditioned
            (the message names the parameters the data do not determine), or a robust loss
            that gives almost no row full weight (its intervals are then undefined).
    """
    check_loss(loss, f_scale)
    start = np.asarray(x0, float)
    scale = np.maximum(np.abs(start), 1e-12 if typical is None else np.asarray(typical, float))
    lo, hi = np.asarray(lower) / scale, np.asarray(upper) / scale

    def scaled(z: np.ndarray) -> np.ndarray:
        return residual(z * scale)

    def solve(z0: np.ndarray, kind: str, margin: float) -> optimize.OptimizeResult:
        sol = optimize.least_squares(
            scaled,
            z0,
            bounds=(lo, hi),
            method="trf",
            x_scale="jac",
            loss=kind,
            f_scale=margin,
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
            max_nfev=2000,
        )
        if not sol.success or sol.status <= 0:
            raise CalibrationDataError(f"{what}: the fit did not converge ({sol.message}); check the data")
        return sol

    margin = None
    if loss == "linear" or f_scale is None:
        sol = solve(start / scale, "linear", 1.0)
    if loss != "linear":
        if f_scale is not None:
            margin = float(f_scale)
            sol = solve(start / scale, loss, margin)
        else:  # the margin from the least-squares residuals, then from the robust fit's own
            margin = ROBUST_SCALE_SIGMAS * robust_sigma(sol.fun)
            if margin > 0.0:  # else least squares already fits every row exactly
                sol = solve(start / scale, loss, margin)  # from x0: the linear fit may be far off
                margin = ROBUST_SCALE_SIGMAS * robust_sigma(sol.fun) or margin
                sol = solve(sol.x, loss, margin)
    x = sol.x * scale
    r = residual(x)
    n, p = r.size, x.size
    # d residual / d (x / scale); a robust loss's sol.jac is weighted, so take the plain one
    jac = sol.jac if loss == "linear" else _jacobian(scaled, sol.x, lo, hi)
    norms = np.linalg.norm(jac, axis=0)
    if np.any(norms == 0.0):
        dead = [names[int(i)] for i in np.flatnonzero(norms == 0.0)]
        raise CalibrationDataError(
            f"{what}: the data do not depend on {dead}; vary the conditions that set them"
        )
    sv = np.linalg.svd(jac / norms, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else np.inf
    if not condition < MAX_CONDITION:
        # the parameter with the largest share in the weakest direction
        _, _, vt = np.linalg.svd(jac / norms)
        weak = names[int(np.argmax(np.abs(vt[-1])))]
        raise CalibrationDataError(
            f"{what}: badly conditioned (condition number {condition:.3g}): the data hardly "
            f"determine {weak}; measure over a wider range of pressures and contractions"
        )
    dof = n - p
    if margin is None or margin == 0.0:
        s2 = float(r @ r) / dof
    else:
        s2 = _m_estimator_variance(loss, r, margin, p)
        if not np.isfinite(s2):
            raise CalibrationDataError(
                f"{what}: the {loss} loss gives almost no row full weight at f_scale {margin:.3g} "
                "(the data's units): its intervals are undefined; pass a larger --f-scale"
            )
    cov_scaled = np.linalg.inv(jac.T @ jac) * s2
    half = stats.t.ppf(0.975, dof) * np.sqrt(np.diag(cov_scaled)) * scale
    return Fit(
        tuple(names),
        x,
        half,
        r,
        float(np.sqrt(np.mean(r * r))),
        float(np.abs(r).max()),
        condition,
        dof,
        loss,
        margin,
        f_scale is not None,
    )


def _jacobian(
    fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """d fun / d z at ``z`` by central differences (one-sided next to a bound)."""
    f0 = fun(z)
    out = np.empty((f0.size, z.size))
    for j in range(z.size):
        h = 1e-6 * max(1.0, abs(float(z[j])))
        up, down = z.copy(), z.copy()
        up[j] = min(z[j] + h, hi[j])
        down[j] = max(z[j] - h, lo[j])
        out[:, j] = (fun(up) - fun(down)) / (up[j] - down[j])
    return out


def _m_estimator_variance(loss: str, r: np.ndarray, f_scale: float, p: int) -> float:
    """Huber's K^2 [sum psi^2 / (n - p)] / mean(psi')^2 for SciPy's ``loss`` at residuals ``r``
    and margin ``f_scale`` (units of r); its square root is in r's units. NaN where
    mean(psi') <= 0 (a redescending loss that gives almost no row full weight)."""
    z = (r / f_scale) ** 2
    if loss == "soft_l1":
        d1, d2 = (1.0 + z) ** -0.5, -0.5 * (1.0 + z) ** -1.5
    elif loss == "huber":
        big = z > 1.0
        zs = np.where(big, z, 1.0)
        d1, d2 = np.where(big, zs**-0.5, 1.0), np.where(big, -0.5 * zs**-1.5, 0.0)
    elif loss == "cauchy":
        d1, d2 = 1.0 / (1.0 + z), -1.0 / (1.0 + z) ** 2
    elif loss == "arctan":
        d1, d2 = 1.0 / (1.0 + z * z), -2.0 * z / (1.0 + z * z) ** 2
    else:
        raise ValueError(loss)
    psi, dpsi = d1 * r, d1 + 2.0 * z * d2
    n, m = r.size, float(np.mean(dpsi))
    if not m > 1e-3:
        return float("nan")
    k = 1.0 + p / n * float(np.var(dpsi)) / m**2
    return k * k * float(psi @ psi) / (n - p) / m**2


def robust_sigma(residuals: np.ndarray) -> float:
    """1.4826 x the median absolute deviation of ``residuals`` (their units): their standard
    deviation for normal noise, hardly moved by a few gross errors."""
    r = residuals - np.median(residuals)
    return 1.4826 * float(np.median(np.abs(r)))


def outliers(residuals: np.ndarray) -> np.ndarray:
    """Mask of rows whose |residual| exceeds OUTLIER_SIGMAS robust standard deviations
    (1.4826 x the median absolute deviation)."""
    sigma = robust_sigma(residuals)
    if sigma == 0.0:
        return np.zeros(residuals.size, dtype=bool)
    return np.abs(residuals - np.median(residuals)) > OUTLIER_SIGMAS * sigma


def outlier_note(fit: Fit, lines: np.ndarray, row_residuals: np.ndarray, dropping: bool) -> str | None:
    """A report line on the rows beyond OUTLIER_SIGMAS robust standard deviations
    (``row_residuals``: one per row, units of the data; ``lines``: their CSV lines), or None.

    A robust fit says they were kept and weighed less; a least-squares fit names the options
    (not after --drop-outliers, whose own line lists what it dropped).
    """
    mask = outliers(row_residuals)
    if dropping or not mask.any():
        return None
    where = ", ".join(str(x) for x in lines[mask].tolist())
    if fit.loss != "linear":
        return (
            f"  {int(mask.sum())} row(s) beyond {OUTLIER_SIGMAS:g} robust SD kept, weighed less by the "
            f"{fit.loss} loss: lines {where}"
        )
    return (
        f"  {int(mask.sum())} row(s) beyond {OUTLIER_SIGMAS:g} robust SD, lines {where}: they pull a "
        "least-squares fit; --loss soft_l1 weighs them less, --drop-outliers drops them"
    )
