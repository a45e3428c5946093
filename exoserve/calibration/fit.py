"""Least squares with confidence intervals, conditioning checks and explicit outlier removal.

A wrapper over :func:`scipy.optimize.least_squares`: the parameters' covariance is
s^2 (J^T J)^-1 at the optimum (J the Jacobian of the residuals, s^2 = RSS / (n - p)); the
intervals are +-t(0.975, n - p) sqrt(diag(cov)) (95 %, Student's t).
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
    """

    names: tuple[str, ...]
    values: np.ndarray
    half_widths: np.ndarray
    residuals: np.ndarray
    rms: float
    worst: float
    condition: float
    dof: int

    def value(self, name: str) -> float:
        return float(self.values[self.names.index(name)])

    def interval(self, name: str) -> float:
        return float(self.half_widths[self.names.index(name)])


def least_squares(
    residual: Callable[[np.ndarray], np.ndarray],
    x0: Sequence[float],
    names: Sequence[str],
    lower: Sequence[float] | np.ndarray,
    upper: Sequence[float] | np.ndarray,
    what: str,
    typical: Sequence[float] | None = None,
) -> Fit:
    """Fit ``residual(x)`` (data - model) from ``x0`` within [lower, upper]; ``typical``: each
    parameter's typical magnitude (its scale where x0 is near zero, e.g. 1 for an angle [rad]).

    Raises:
        CalibrationDataError: the solver did not converge, or the fit is badly conditioned
            (the message names the parameters the data do not determine).
    """
    start = np.asarray(x0, float)
    scale = np.maximum(np.abs(start), 1e-12 if typical is None else np.asarray(typical, float))
    sol = optimize.least_squares(
        lambda z: residual(z * scale),
        x0 / scale,
        bounds=(np.asarray(lower) / scale, np.asarray(upper) / scale),
        method="trf",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=2000,
    )
    if not sol.success or sol.status <= 0:
        raise CalibrationDataError(f"{what}: the fit did not converge ({sol.message}); check the data")
    x = sol.x * scale
    r = residual(x)
    n, p = r.size, x.size
    jac = sol.jac  # d residual / d (x / scale)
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
    s2 = float(r @ r) / dof
    cov_scaled = np.linalg.inv(jac.T @ jac) * s2
    half = stats.t.ppf(0.975, dof) * np.sqrt(np.diag(cov_scaled)) * scale
    return Fit(
        tuple(names), x, half, r, float(np.sqrt(np.mean(r * r))), float(np.abs(r).max()), condition, dof
    )


def outliers(residuals: np.ndarray) -> np.ndarray:
    """Mask of rows whose |residual| exceeds OUTLIER_SIGMAS robust standard deviations
    (1.4826 x the median absolute deviation)."""
    r = residuals - np.median(residuals)
    sigma = 1.4826 * float(np.median(np.abs(r)))
    if sigma == 0.0:
        return np.zeros(r.size, dtype=bool)
    return np.abs(r) > OUTLIER_SIGMAS * sigma
