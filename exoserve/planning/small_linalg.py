r"""Plain-float linear algebra for the planner's few-unknown problems (n <= 8, lists of floats).

The along-direction solvers (:mod:`~exoserve.planning.least_pressure_coupled`,
:mod:`~exoserve.planning.least_change`, :mod:`~exoserve.planning.stability_margin`) and the
matrix target work on 4 joints; at that size Python floats are several times quicker than NumPy
calls on 4-element arrays. The matrices here are the joint stiffness D + H [N m/rad] and the
Hessians built from it; the functions themselves are unit-free.
"""

from __future__ import annotations

import math
from operator import mul

import numpy as np


def floats(x) -> list:
    """An array (or nested sequence) as Python floats; a list is taken as it is."""
    if isinstance(x, list):
        return x
    return x.tolist() if isinstance(x, np.ndarray) else np.asarray(x, float).tolist()


def box_room(d: list[float], step: list[float], lo: list[float], hi: list[float], joints) -> float:
    """The largest alpha >= 0 with lo_i <= d_i + alpha step_i <= hi_i for the given joints
    (+inf where the step does not move them); d inside the box."""
    room = math.inf
    for i in joints:
        s = step[i]
        if s < 0.0:
            room = min(room, (lo[i] - d[i]) / s)
        elif s > 0.0:
            room = min(room, (hi[i] - d[i]) / s)
    return room


def solve_small(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """x with a x = rhs by Gaussian elimination with partial pivoting (a few unknowns, floats:
    several times quicker than numpy.linalg on 1-3 unknowns); None if a is singular."""
    m = len(rhs)
    aug = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for col in range(m):
        piv = max(range(col, m), key=lambda r: abs(aug[r][col]))
        if aug[piv][col] == 0.0:
            return None
        aug[col], aug[piv] = aug[piv], aug[col]
        pivot_row = aug[col]
        inv = 1.0 / pivot_row[col]
        for r in range(col + 1, m):
            f = aug[r][col] * inv
            if f != 0.0:
                row = aug[r]
                for k in range(col, m + 1):
                    row[k] -= f * pivot_row[k]
    x = [0.0] * m
    for r in range(m - 1, -1, -1):
        row = aug[r]
        x[r] = (row[m] - sum(row[k] * x[k] for k in range(r + 1, m))) / row[r]
    return x


def cholesky(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
    """Lower Cholesky factor of a small symmetric matrix m (+ diag(``diag``)), lists of floats,
    or None where it is not positive definite."""
    n = len(m)
    chol: list[list[float]] = []
    for j in range(n):
        m_j = m[j]
        row_j = [0.0] * n
        for i in range(j):  # row j below the diagonal, from the rows above
            row_i = chol[i]
            s = m_j[i]
            for k in range(i):
                s -= row_j[k] * row_i[k]
            row_j[i] = s / row_i[i]
        s = m_j[j] if diag is None else m_j[j] + diag[j]
        for k in range(j):
            s -= row_j[k] * row_j[k]
        if not s > 0.0:
            return None
        row_j[j] = math.sqrt(s)
        chol.append(row_j)
    return chol


def chol_solve(chol: list[list[float]], rhs: list[float]) -> list[float]:
    """x with L L^T x = rhs."""
    n = len(rhs)
    z = [0.0] * n
    for i in range(n):
        row = chol[i]
        s = rhs[i]
        for k in range(i):
            s -= row[k] * z[k]
        z[i] = s / row[i]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        s = z[i]
        for k in range(i + 1, n):
            s -= chol[k][i] * x[k]
        x[i] = s / chol[i][i]
    return x


def chol_inverse(chol: list[list[float]]) -> list[list[float]]:
    """(L L^T)^-1 from L: L^-1 by forward substitution, then L^-T L^-1."""
    n = len(chol)
    linv = [[0.0] * n for _ in range(n)]
    for j in range(n):
        linv[j][j] = 1.0 / chol[j][j]
        for i in range(j + 1, n):
            row = chol[i]
            s = 0.0
            for k in range(j, i):
                s -= row[k] * linv[k][j]
            linv[i][j] = s / row[i]
    inv = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(i, n):
                s += linv[k][i] * linv[k][j]
            inv[i][j] = s
            inv[j][i] = s
    return inv


def phi_factor(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None]:
    """(phi = w^T (D + H)^-1 w [m/N], the Cholesky factor L of D + H) on floats, phi as
    |L^-1 w|^2 from the forward substitution done alongside the factorisation (no back
    substitution); (+inf, None) where D + H is not positive definite."""
    n = len(w)
    chol: list[list[float]] = []
    z = [0.0] * n
    phi = 0.0
    for j in range(n):
        h_j = h[j]
        row_j = [0.0] * n
        for i in range(j):
            row_i = chol[i]
            s = h_j[i]
            for k in range(i):
                s -= row_j[k] * row_i[k]
            row_j[i] = s / row_i[i]
        s = h_j[j] + d[j]
        t = w[j]
        for k in range(j):
            s -= row_j[k] * row_j[k]
            t -= row_j[k] * z[k]
        if not s > 0.0:
            return math.inf, None
        pivot = math.sqrt(s)
        row_j[j] = pivot
        z[j] = t / pivot
        phi += z[j] * z[j]
        chol.append(row_j)
    return phi, chol


def phi_floats(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None, list[float]]:
    """(phi [m/N], the Cholesky factor of D + H, y = (D + H)^-1 w) on floats; (+inf, None, [])
    where D + H is not positive definite."""
    chol = cholesky(h, d)
    if chol is None:
        return math.inf, None, []
    y = chol_solve(chol, w)
    return sum(a * x for a, x in zip(w, y, strict=True)), chol, y


def gauss_solve(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """x with a x = rhs (a small square matrix, lists of floats) by Gaussian elimination with
    partial pivoting, or None where a pivot is exactly zero (singular, as LAPACK's dgesv)."""
    n = len(rhs)
    m = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(m[i][k]))
        if m[p][k] == 0.0 or not math.isfinite(m[p][k]):
            return None
        if p != k:
            m[k], m[p] = m[p], m[k]
        row_k = m[k]
        piv = row_k[k]
        for i in range(k + 1, n):
            row_i = m[i]
            f = row_i[k] / piv
            if f != 0.0:
                for j in range(k, n + 1):
                    row_i[j] -= f * row_k[j]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        row = m[i]
        s = row[n]
        for j in range(i + 1, n):
            s -= row[j] * x[j]
        x[i] = s / row[i]
    return x


def null_space_of_row(a: list[float]) -> list[list[float]]:
    """(m, m - 1) orthonormal basis of {p : a.p = 0} (rows of lists): the columns of a
    Householder reflection that maps e_1 onto the direction of a, but the first."""
    norm = math.sqrt(sum(x * x for x in a))
    v = [x / norm for x in a]
    v[0] += 1.0 if v[0] >= 0.0 else -1.0
    vv = sum(x * x for x in v)
    m = len(a)
    return [[(1.0 if i == j else 0.0) - 2.0 * v[i] * v[j] / vv for j in range(1, m)] for i in range(m)]


def projected_hessian(hess: list[list[float]], z: list[list[float]]) -> list[list[float]]:
    """Z^T W Z for W = ``hess`` (m x m) and Z = ``z`` (m x (m - 1), rows of lists): the lower
    triangle and the diagonal, each entry summed in the order of the plain double loop
    (sum_r z_rp sum_s W_rs z_sq), with the upper triangle a copy of the lower. Enough for
    :func:`cholesky` and ``numpy.linalg.eigvalsh`` (both read the lower triangle), and about
    four times quicker than the loop on 4 joints (products by ``map``, the half not used left
    out)."""
    m = len(z)
    cols = [[row[q] for row in z] for q in range(m - 1)]  # Z's columns
    hz = [[sum(map(mul, hess_r, col)) for hess_r in hess] for col in cols]  # (W Z)'s columns
    out = [[0.0] * (m - 1) for _ in range(m - 1)]
    for p in range(m - 1):
        col_p, row_p = cols[p], out[p]
        for q in range(p + 1):
            v = sum(map(mul, col_p, hz[q]))
            row_p[q] = v
            out[q][p] = v
    return out


def gauss_solve_quick(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """:func:`gauss_solve` to the bit (the same pivots, the same operations in the same
    order), with the pivot search and the row updates written without per-element calls:
    about twice as quick on 5 unknowns."""
    n = len(rhs)
    m = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for k in range(n):
        p, best = k, abs(m[k][k])
        for i in range(k + 1, n):
            v = abs(m[i][k])
            if v > best:
                p, best = i, v
        if m[p][k] == 0.0 or not math.isfinite(m[p][k]):
            return None
        if p != k:
            m[k], m[p] = m[p], m[k]
        row_k = m[k]
        piv = row_k[k]
        tail_k = row_k[k:]
        for i in range(k + 1, n):
            row_i = m[i]
            f = row_i[k] / piv
            if f != 0.0:
                row_i[k:] = [x - f * y for x, y in zip(row_i[k:], tail_k, strict=True)]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        row = m[i]
        s = row[n]
        for j in range(i + 1, n):
            s -= row[j] * x[j]
        x[i] = s / row[i]
    return x

