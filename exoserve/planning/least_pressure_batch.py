r"""The active set of :func:`~exoserve.planning.least_pressure_coupled.least_pressure` at N points.

Each point solves

.. math::

    \min_D \beta^T D \quad \text{s.t.} \quad w^T (D + H)^{-1} w = b,\ \ell \le D \le u,\ D + H > 0

(D the joint stiffnesses [N m/rad], :math:`\beta` [kPa per N m/rad], w = J^T c [m/rad], b the
target compliance along c [m/N], H the gravity/load coupling [N m/rad]; docs/model.md §6). The
loop is the single-point one, step for step: start with every joint that acts along c free; the
KKT candidate of the free set (one batched solve of the held joints' block); clamp the worst
free joint outside its box, else free the held joint with the worst multiplier, else accept if
D + H - margin I is positive definite. Every point takes the same steps as it would alone, so
the answers agree with the single-point solver to rounding. Points that leave the common path
(every joint held at a bound, an active set seen before, an unstable optimum, no KKT point
within the step limit; all of them where one block is singular), and the last few still
iterating (:data:`FEW`), are handed back to the caller, which solves them one by one with
:func:`~exoserve.planning.least_pressure_coupled.least_pressure`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from exoserve.planning.least_pressure_coupled import KKT_TOLERANCE, MAX_ACTIVE_SET
from exoserve.stiffness.joint_space import are_stable

# Below this many points still iterating, the rest are handed to the single-point solver.
FEW = 12


class BatchSolution(NamedTuple):
    """D (N, h) [N m/rad] where ``solved``; ``solved`` (N,) False for the points the caller
    must solve one by one."""

    d: np.ndarray
    solved: np.ndarray


def least_pressures(
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float = 0.0,
) -> BatchSolution:
    """Least beta.D for N points: beta, w, lo, hi (N, h), H (N, h, h), b (N,) (units as in the
    module docstring; the same preconditions as the single-point solver, per point)."""
    n, nj = w.shape
    free0 = w != 0.0
    status = np.where(free0, 0, -1).astype(np.int8)  # 0 free, -1 at lo, +1 at hi
    sigma = np.where(w >= 0.0, 1.0, -1.0)
    sqrt_beta = np.sqrt(beta)
    powers = 3 ** np.arange(nj)
    visited = np.zeros((n, 3**nj), bool)
    d_out = np.array(hi, dtype=float)
    solved = np.zeros(n, bool)
    left_over = np.zeros(n, bool)  # for the single-point solver
    eye = np.eye(nj)
    work = np.arange(n)  # the points still iterating
    for _ in range(MAX_ACTIVE_SET):
        if work.size < FEW:  # an iteration on the batch costs what ~FEW single solves do
            left_over[work] = True
            break
        st = status[work]
        key = (st.astype(np.intp) + 1) @ powers
        seen = visited[work, key]
        visited[work, key] = True
        all_held = ~(st == 0).any(axis=1)
        off = seen | all_held
        if off.any():
            left_over[work[off]] = True
            work, st = work[~off], st[~off]
        if work.size == 0:
            break
        wk, hk, lok, hik, bk = w[work], h[work], lo[work], hi[work], b[work]
        free = st == 0
        held = ~free
        d_held = np.where(st == 1, hik, lok)
        v = np.where(free, sigma[work] * sqrt_beta[work], 0.0)
        # the held joints' block of D + H, the free joints' rows replaced by the identity
        m = np.where(held[:, :, None] & held[:, None, :], hk, 0.0)
        m += np.where(held, d_held, 1.0)[:, :, None] * eye
        rhs = np.stack([np.where(held, wk, 0.0), np.where(held, np.einsum("nij,nj->ni", hk, v), 0.0)], axis=2)
        try:
            pq = np.linalg.solve(m, rhs)
        except np.linalg.LinAlgError:  # a singular block (rare): every point on its own
            left_over[work] = True
            break
        p, q = pq[:, :, 0], pq[:, :, 1]
        den = (wk * v).sum(axis=1) - (wk * q).sum(axis=1)
        num = bk - (wk * p).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        no_multiplier = ~(den != 0.0) | ~(t > 0.0)
        reset = work[no_multiplier]
        if reset.size:  # the coupling changed a sign: every acting joint free again
            status[reset] = np.where(free0[reset], 0, -1)
            sigma[reset] = np.where(w[reset] >= 0.0, 1.0, -1.0)
        ok = ~no_multiplier
        work, st, free, held, d_held, v, p, q, t, wk, hk, lok, hik = (
            x[ok] for x in (work, st, free, held, d_held, v, p, q, t, wk, hk, lok, hik)
        )
        y = np.where(free, t[:, None] * v, p - t[:, None] * q)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(free, (wk - np.einsum("nij,nj->ni", hk, y)) / y, d_held)
            over, under = (d - hik) / hik, (lok - d) / lok
        # free joints outside their box: clamp the worst offender (the first one on a tie)
        out_by = np.where(free, np.maximum(over, under), -np.inf)
        j_out = np.argmax(out_by, axis=1)
        rows = np.arange(work.size)
        clamp = out_by[rows, j_out] > KKT_TOLERANCE
        ci = work[clamp]
        status[ci, j_out[clamp]] = np.where(over[clamp, j_out[clamp]] > KKT_TOLERANCE, 1, -1)
        # held joints with the wrong multiplier sign: free the worst one
        inside = ~clamp
        d = np.where(free, np.clip(d, lok, hik), d)
        ratio = y * y / (beta[work] * (t * t)[:, None])
        bad = np.where(held, np.where(st == -1, ratio - 1.0, 1.0 - ratio), -np.inf)
        j_bad = np.argmax(bad, axis=1)
        release = inside & (bad[rows, j_bad] > KKT_TOLERANCE)
        ri, rj = work[release], j_bad[release]
        status[ri, rj] = 0
        sigma[ri, rj] = np.where(y[release, rj] >= 0.0, 1.0, -1.0)
        # a KKT point: accepted where D + H - margin I is positive definite
        kkt = inside & ~release
        if kkt.any():
            stable = are_stable(d[kkt], hk[kkt], margin)
            idx = work[kkt]
            d_out[idx[stable]] = d[kkt][stable]
            solved[idx[stable]] = True
            left_over[idx[~stable]] = True
        work = np.sort(np.concatenate([work[clamp | release], reset]))
    left_over[work] = True  # no KKT point within the step limit
    return BatchSolution(d_out, solved & ~left_over)
