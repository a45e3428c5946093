r"""Plain-float linear algebra for the planner's few-unknown problems (n <= 8, lists of floats).

The along-direction solvers (:mod:`~exoserve.planning.least_pressure_coupled`,
:mod:`~exoserve.planning.least_change`, :mod:`~exoserve.planning.stability_margin`) and the
matrix target work on 4 joints; at that size Python floats are several times quicker than NumPy
calls on 4-element arrays. The matrices here are the joint stiffness D + H [N m/rad] and the
Hessians built from it; the functions themselves are unit-free.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable

import numpy as np


def floats(x) -> list:
    """An array (or nested sequence) as Python floats; a list is taken as it is."""
    if isinstance(x, list):
        return x
    return x.tolist() if isinstance(x, np.ndarray) else np.asarray(x, float).tolist()


def shifted(h: list[list[float]], m: float) -> list[list[float]]:
    """H - m I as lists of floats (H square, floats; m a float in H's units): the matrix whose
    Cholesky factor at D, ``cholesky(shifted(H, m), D)``, tests lambda_min(D + H) > m."""
    return [[x - (m if i == j else 0.0) for j, x in enumerate(row)] for i, row in enumerate(h)]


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


def dots(pairs: Iterable[tuple[list[float], list[float]]], n: int) -> list[float]:
    """The dot products of vector pairs (a, b), each of length ``n``, as ``sum(map(mul, a, b))``
    gives them (the same bits: 0.0 + a_0 b_0 + a_1 b_1 + ..., left to right), written out at
    n = 4 (where the map and the sum cost more than the arithmetic); unit-free."""
    if n == 4:
        return [0.0 + a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3 for (a0, a1, a2, a3), (b0, b1, b2, b3) in pairs]
    return [sum(map(operator.mul, a, b)) for a, b in pairs]


def rows_dot_rows(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    """A B^T from the rows of A and B (each of one length n): entry (i, j) the dot product of row
    i of A and row j of B, the bits of ``sum(map(mul, a_i, b_j))`` (:func:`dots`), written out
    at n = 4; unit-free."""
    if b and len(b[0]) == 4:
        return [[0.0 + x0 * y0 + x1 * y1 + x2 * y2 + x3 * y3 for y0, y1, y2, y3 in b] for x0, x1, x2, x3 in a]
    return [[sum(map(operator.mul, x, y)) for y in b] for x in a]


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


def solve_small4(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """:func:`solve_small` written out for 1-4 unknowns (the same pivots and operations in the
    same order, so the same bits: tests/test_small_linalg.py holds it to them), about four times
    quicker; :func:`solve_small` itself at other sizes. None if a is singular.

    Each size eliminates its first column (the pivot: the first of the largest |entry|, as max()
    with a key picks it, NaN never chosen) and hands the reduced system to the next size down:
    partial pivoting's later columns are those of the reduced system, so the floats are the
    loop's."""
    n = len(rhs)
    if n == 3:
        return _solve_small3(a, rhs)
    if n == 2:
        return _solve_small2(a, rhs)
    if n == 1:
        return None if a[0][0] == 0.0 else [(rhs[0] - 0) / a[0][0]]  # (the loop's empty sum: 0)
    if n != 4:
        return solve_small(a, rhs)
    (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = a
    b0, b1, b2, b3 = rhs
    aug = [
        [a00, a01, a02, a03, b0],
        [a10, a11, a12, a13, b1],
        [a20, a21, a22, a23, b2],
        [a30, a31, a32, a33, b3],
    ]
    p, big = 0, abs(a00)
    v = abs(a10)
    if v > big:
        p, big = 1, v
    v = abs(a20)
    if v > big:
        p, big = 2, v
    if abs(a30) > big:
        p = 3
    r0 = aug[p]
    if r0[0] == 0.0:
        return None
    if p:
        aug[p] = aug[0]
    _, p1, p2, p3, p4 = r0
    inv = 1.0 / r0[0]
    sub, rest = [], []
    for row in (aug[1], aug[2], aug[3]):  # (the eliminated column itself is never read again)
        f = row[0] * inv
        if f != 0.0:
            sub.append([row[1] - f * p1, row[2] - f * p2, row[3] - f * p3])
            rest.append(row[4] - f * p4)
        else:
            sub.append(row[1:4])
            rest.append(row[4])
    xs = _solve_small3(sub, rest)
    if xs is None:
        return None
    x1, x2, x3 = xs
    return [(p4 - (0.0 + p1 * x1 + p2 * x2 + p3 * x3)) / r0[0], x1, x2, x3]


def _solve_small3(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """:func:`solve_small4` at 3 unknowns."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    b0, b1, b2 = rhs
    aug = [[a00, a01, a02, b0], [a10, a11, a12, b1], [a20, a21, a22, b2]]
    p, big = 0, abs(a00)
    v = abs(a10)
    if v > big:
        p, big = 1, v
    if abs(a20) > big:
        p = 2
    r0 = aug[p]
    if r0[0] == 0.0:
        return None
    if p:
        aug[p] = aug[0]
    _, p1, p2, p3 = r0
    inv = 1.0 / r0[0]
    sub, rest = [], []
    for row in (aug[1], aug[2]):
        f = row[0] * inv
        if f != 0.0:
            sub.append([row[1] - f * p1, row[2] - f * p2])
            rest.append(row[3] - f * p3)
        else:
            sub.append(row[1:3])
            rest.append(row[3])
    xs = _solve_small2(sub, rest)
    if xs is None:
        return None
    x1, x2 = xs
    return [(p3 - (0.0 + p1 * x1 + p2 * x2)) / r0[0], x1, x2]


def _solve_small2(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """:func:`solve_small4` at 2 unknowns."""
    (a00, a01), (a10, a11) = a
    b0, b1 = rhs
    r0, r1 = [a00, a01, b0], [a10, a11, b1]
    if abs(a10) > abs(a00):
        r0, r1 = r1, r0
    if r0[0] == 0.0:
        return None
    _, p1, p2 = r0
    f = r1[0] * (1.0 / r0[0])
    u1, u2 = (r1[1] - f * p1, r1[2] - f * p2) if f != 0.0 else (r1[1], r1[2])
    if u1 == 0.0:
        return None
    x1 = (u2 - 0) / u1
    return [(p2 - (0.0 + p1 * x1)) / r0[0], x1]


def _cholesky_loop(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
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


def _chol_solve_loop(chol: list[list[float]], rhs: list[float]) -> list[float]:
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


def _chol_inverse_loop(chol: list[list[float]]) -> list[list[float]]:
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


def _phi_factor_loop(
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


def _phi_floats_loop(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None, list[float]]:
    """(phi [m/N], the Cholesky factor of D + H, y = (D + H)^-1 w) on floats; (+inf, None, [])
    where D + H is not positive definite."""
    chol = _cholesky_loop(h, d)
    if chol is None:
        return math.inf, None, []
    y = _chol_solve_loop(chol, w)
    return sum(a * x for a, x in zip(w, y, strict=True)), chol, y


def gauss_solve(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """x with a x = rhs (a small square matrix, lists of floats) by Gaussian elimination with
    partial pivoting, or None where a pivot is exactly zero (singular, as LAPACK's dgesv).
    tests/test_small_linalg.py holds it to the max()-pivot version's numbers, bit for bit."""
    n = len(rhs)
    m = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for k in range(n):
        # the pivot: the first of the largest |entry| (as max() with a key picks it; NaN never
        # chosen over the diagonal), by a plain loop (a key function is a Python call per row)
        p, big = k, abs(m[k][k])
        for i in range(k + 1, n):
            v = abs(m[i][k])
            if v > big:
                p, big = i, v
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


def gauss_solve4(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """:func:`gauss_solve` written out for 1-4 unknowns (the same pivots, the same multipliers
    f = a_ik / pivot and the same operations in the same order, so the same bits, None where it
    gives None: tests/test_small_linalg.py holds it to them), :func:`gauss_solve` itself at
    other sizes. Each size eliminates its first column (the pivot: the first of the largest
    |entry|, exactly zero or not finite refused) and hands the rows below, in the loop's order
    after its row swap, to the next size down; the columns it eliminates are never read again."""
    n = len(rhs)
    if n == 4:
        (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = a
        b0, b1, b2, b3 = rhs
        return _gauss4(
            [a00, a01, a02, a03, b0],
            [a10, a11, a12, a13, b1],
            [a20, a21, a22, a23, b2],
            [a30, a31, a32, a33, b3],
        )
    if 1 <= n <= 3:
        rows = [[*row, r] for row, r in zip(a, rhs, strict=True)]
        return _gauss3(*rows) if n == 3 else _gauss2(*rows) if n == 2 else _gauss1(rows[0])
    return gauss_solve(a, rhs)


def _gauss4(r0: list[float], r1: list[float], r2: list[float], r3: list[float]) -> list[float] | None:
    """:func:`gauss_solve4` on the augmented rows of 4 unknowns."""
    big = abs(r0[0])
    p = 0
    v = abs(r1[0])
    if v > big:
        p, big = 1, v
    v = abs(r2[0])
    if v > big:
        p, big = 2, v
    if abs(r3[0]) > big:
        p = 3
    if p == 1:
        r0, r1 = r1, r0
    elif p == 2:
        r0, r2 = r2, r0
    elif p == 3:
        r0, r3 = r3, r0
    piv, p1, p2, p3, p4 = r0
    if piv == 0.0 or not math.isfinite(piv):
        return None
    rows = []
    for row in (r1, r2, r3):
        f = row[0] / piv
        rows.append(
            [row[1] - f * p1, row[2] - f * p2, row[3] - f * p3, row[4] - f * p4] if f != 0.0 else row[1:]
        )
    xs = _gauss3(*rows)
    if xs is None:
        return None
    x1, x2, x3 = xs
    return [(p4 - p1 * x1 - p2 * x2 - p3 * x3) / piv, x1, x2, x3]


def _gauss3(r0: list[float], r1: list[float], r2: list[float]) -> list[float] | None:
    """:func:`gauss_solve4` on the augmented rows of 3 unknowns."""
    big = abs(r0[0])
    p = 0
    v = abs(r1[0])
    if v > big:
        p, big = 1, v
    if abs(r2[0]) > big:
        p = 2
    if p == 1:
        r0, r1 = r1, r0
    elif p == 2:
        r0, r2 = r2, r0
    piv, p1, p2, p3 = r0
    if piv == 0.0 or not math.isfinite(piv):
        return None
    rows = []
    for row in (r1, r2):
        f = row[0] / piv
        rows.append([row[1] - f * p1, row[2] - f * p2, row[3] - f * p3] if f != 0.0 else row[1:])
    xs = _gauss2(*rows)
    if xs is None:
        return None
    x1, x2 = xs
    return [(p3 - p1 * x1 - p2 * x2) / piv, x1, x2]


def _gauss2(r0: list[float], r1: list[float]) -> list[float] | None:
    """:func:`gauss_solve4` on the augmented rows of 2 unknowns."""
    if abs(r1[0]) > abs(r0[0]):
        r0, r1 = r1, r0
    piv, p1, p2 = r0
    if piv == 0.0 or not math.isfinite(piv):
        return None
    f = r1[0] / piv
    xs = _gauss1([r1[1] - f * p1, r1[2] - f * p2] if f != 0.0 else r1[1:])
    if xs is None:
        return None
    x1 = xs[0]
    return [(p2 - p1 * x1) / piv, x1]


def _gauss1(r0: list[float]) -> list[float] | None:
    """:func:`gauss_solve4` on the augmented row of 1 unknown."""
    piv, p1 = r0
    if piv == 0.0 or not math.isfinite(piv):
        return None
    return [p1 / piv]


def null_space_of_row(a: list[float]) -> list[list[float]]:
    """(m, m - 1) orthonormal basis of {p : a.p = 0} (rows of lists): the columns of a
    Householder reflection that maps e_1 onto the direction of a, but the first."""
    norm = math.sqrt(sum(x * x for x in a))
    v = [x / norm for x in a]
    v[0] += 1.0 if v[0] >= 0.0 else -1.0
    vv = sum(x * x for x in v)
    m = len(a)
    return [[(1.0 if i == j else 0.0) - 2.0 * v[i] * v[j] / vv for j in range(1, m)] for i in range(m)]


def phi_factor4(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None]:
    """:func:`phi_factor` for 4 joints written out (the same operations in the same order, so
    the same bits): about twice as quick as the loops."""
    h0, h1, h2, h3 = h
    s = h0[0] + d[0]
    if not s > 0.0:
        return math.inf, None
    l00 = math.sqrt(s)
    z0 = w[0] / l00
    phi = 0.0 + z0 * z0
    l10 = h1[0] / l00
    s = h1[1] + d[1] - l10 * l10
    if not s > 0.0:
        return math.inf, None
    l11 = math.sqrt(s)
    z1 = (w[1] - l10 * z0) / l11
    phi += z1 * z1
    l20 = h2[0] / l00
    l21 = (h2[1] - l20 * l10) / l11
    s = h2[2] + d[2] - l20 * l20 - l21 * l21
    if not s > 0.0:
        return math.inf, None
    l22 = math.sqrt(s)
    z2 = (w[2] - l20 * z0 - l21 * z1) / l22
    phi += z2 * z2
    l30 = h3[0] / l00
    l31 = (h3[1] - l30 * l10) / l11
    l32 = (h3[2] - l30 * l20 - l31 * l21) / l22
    s = h3[3] + d[3] - l30 * l30 - l31 * l31 - l32 * l32
    if not s > 0.0:
        return math.inf, None
    l33 = math.sqrt(s)
    z3 = (w[3] - l30 * z0 - l31 * z1 - l32 * z2) / l33
    phi += z3 * z3
    return phi, [[l00, 0.0, 0.0, 0.0], [l10, l11, 0.0, 0.0], [l20, l21, l22, 0.0], [l30, l31, l32, l33]]


def chol_solve4(chol: list[list[float]], rhs: list[float]) -> list[float]:
    """:func:`chol_solve` for 4 unknowns written out (the same bits)."""
    (l00, _, _, _), (l10, l11, _, _), (l20, l21, l22, _), (l30, l31, l32, l33) = chol
    z0 = rhs[0] / l00
    z1 = (rhs[1] - l10 * z0) / l11
    z2 = (rhs[2] - l20 * z0 - l21 * z1) / l22
    z3 = (rhs[3] - l30 * z0 - l31 * z1 - l32 * z2) / l33
    x3 = z3 / l33
    x2 = (z2 - l32 * x3) / l22
    x1 = (z1 - l21 * x2 - l31 * x3) / l11
    x0 = (z0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return [x0, x1, x2, x3]


def chol_inverse4(chol: list[list[float]]) -> list[list[float]]:
    """:func:`chol_inverse` for 4 unknowns written out (the same bits)."""
    (l00, _, _, _), (l10, l11, _, _), (l20, l21, l22, _), (l30, l31, l32, l33) = chol
    m00 = 1.0 / l00
    m10 = (0.0 - l10 * m00) / l11
    m20 = (0.0 - l20 * m00 - l21 * m10) / l22
    m30 = (0.0 - l30 * m00 - l31 * m10 - l32 * m20) / l33
    m11 = 1.0 / l11
    m21 = (0.0 - l21 * m11) / l22
    m31 = (0.0 - l31 * m11 - l32 * m21) / l33
    m22 = 1.0 / l22
    m32 = (0.0 - l32 * m22) / l33
    m33 = 1.0 / l33
    i00 = 0.0 + m00 * m00 + m10 * m10 + m20 * m20 + m30 * m30
    i10 = 0.0 + m11 * m10 + m21 * m20 + m31 * m30
    i11 = 0.0 + m11 * m11 + m21 * m21 + m31 * m31
    i20 = 0.0 + m22 * m20 + m32 * m30
    i21 = 0.0 + m22 * m21 + m32 * m31
    i22 = 0.0 + m22 * m22 + m32 * m32
    i30 = 0.0 + m33 * m30
    i31 = 0.0 + m33 * m31
    i32 = 0.0 + m33 * m32
    i33 = 0.0 + m33 * m33
    return [[i00, i10, i20, i30], [i10, i11, i21, i31], [i20, i21, i22, i32], [i30, i31, i32, i33]]


def cholesky4(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
    """:func:`cholesky` for a 4 x 4 matrix written out (the same bits)."""
    m0, m1, m2, m3 = m
    e0, e1, e2, e3 = m0[0], m1[1], m2[2], m3[3]
    if diag is not None:
        e0, e1, e2, e3 = e0 + diag[0], e1 + diag[1], e2 + diag[2], e3 + diag[3]
    if not e0 > 0.0:
        return None
    l00 = math.sqrt(e0)
    l10 = m1[0] / l00
    s = e1 - l10 * l10
    if not s > 0.0:
        return None
    l11 = math.sqrt(s)
    l20 = m2[0] / l00
    l21 = (m2[1] - l20 * l10) / l11
    s = e2 - l20 * l20 - l21 * l21
    if not s > 0.0:
        return None
    l22 = math.sqrt(s)
    l30 = m3[0] / l00
    l31 = (m3[1] - l30 * l10) / l11
    l32 = (m3[2] - l30 * l20 - l31 * l21) / l22
    s = e3 - l30 * l30 - l31 * l31 - l32 * l32
    if not s > 0.0:
        return None
    return [[l00, 0.0, 0.0, 0.0], [l10, l11, 0.0, 0.0], [l20, l21, l22, 0.0], [l30, l31, l32, math.sqrt(s)]]


def cholesky2(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
    """:func:`cholesky` for a 2 x 2 matrix written out (the same bits as the loops)."""
    m0, m1 = m
    e0, e1 = m0[0], m1[1]
    if diag is not None:
        e0, e1 = e0 + diag[0], e1 + diag[1]
    if not e0 > 0.0:
        return None
    l00 = math.sqrt(e0)
    l10 = m1[0] / l00
    s = e1 - l10 * l10
    if not s > 0.0:
        return None
    return [[l00, 0.0], [l10, math.sqrt(s)]]


def chol_solve2(chol: list[list[float]], rhs: list[float]) -> list[float]:
    """:func:`chol_solve` for 2 unknowns written out (the same bits)."""
    (l00, _), (l10, l11) = chol
    z0 = rhs[0] / l00
    z1 = (rhs[1] - l10 * z0) / l11
    x1 = z1 / l11
    return [(z0 - l10 * x1) / l00, x1]


def cholesky3(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
    """:func:`cholesky` for a 3 x 3 matrix written out (the same bits as the loops): the
    reduced Hessians of least change's Newton steps on 4 free joints are 3 x 3."""
    m0, m1, m2 = m
    e0, e1, e2 = m0[0], m1[1], m2[2]
    if diag is not None:
        e0, e1, e2 = e0 + diag[0], e1 + diag[1], e2 + diag[2]
    if not e0 > 0.0:
        return None
    l00 = math.sqrt(e0)
    l10 = m1[0] / l00
    s = e1 - l10 * l10
    if not s > 0.0:
        return None
    l11 = math.sqrt(s)
    l20 = m2[0] / l00
    l21 = (m2[1] - l20 * l10) / l11
    s = e2 - l20 * l20 - l21 * l21
    if not s > 0.0:
        return None
    return [[l00, 0.0, 0.0], [l10, l11, 0.0], [l20, l21, math.sqrt(s)]]


def chol_solve3(chol: list[list[float]], rhs: list[float]) -> list[float]:
    """:func:`chol_solve` for 3 unknowns written out (the same bits)."""
    (l00, _, _), (l10, l11, _), (l20, l21, l22) = chol
    z0 = rhs[0] / l00
    z1 = (rhs[1] - l10 * z0) / l11
    z2 = (rhs[2] - l20 * z0 - l21 * z1) / l22
    x2 = z2 / l22
    x1 = (z1 - l21 * x2) / l11
    x0 = (z0 - l10 * x1 - l20 * x2) / l00
    return [x0, x1, x2]


def phi_floats4(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None, list[float]]:
    """:func:`phi_floats` for 4 joints written out (the same bits)."""
    chol = cholesky4(h, d)
    if chol is None:
        return math.inf, None, []
    y = chol_solve4(chol, w)
    return 0.0 + w[0] * y[0] + w[1] * y[1] + w[2] * y[2] + w[3] * y[3], chol, y


def lowest_eigenvalue(m: list[list[float]]) -> float:
    """The least eigenvalue of a symmetric matrix of size 1-3 (its lower triangle read), in
    closed form (the 3 x 3 by the trigonometric solution of the characteristic cubic); larger
    sizes by ``numpy.linalg.eigvalsh``. Its absolute error is a few ulps of the largest entry,
    as eigvalsh's: about ten times quicker than that call on 3 x 3."""
    n = len(m)
    if n == 1:
        return m[0][0]
    if n == 2:
        a, b, c = m[0][0], m[1][0], m[1][1]
        return 0.5 * (a + c) - math.hypot(0.5 * (a - c), b)
    if n != 3:
        return float(np.linalg.eigvalsh(np.array(m))[0])
    a00, a10, a11, a20, a21, a22 = m[0][0], m[1][0], m[1][1], m[2][0], m[2][1], m[2][2]
    off = a10 * a10 + a20 * a20 + a21 * a21
    if off == 0.0:
        return min(a00, a11, a22)
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    det = b00 * (b11 * b22 - a21 * a21) - a10 * (a10 * b22 - a21 * a20) + a20 * (a10 * a21 - b11 * a20)
    r = max(-1.0, min(1.0, det / (2.0 * p * p * p)))
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0 + 2.0 * math.pi / 3.0)


# -- the factorisations the solvers call: written out at n = 4 (the Cholesky factor and solve
# at n = 2 and 3 too), the loops at other sizes ---------------------------------------------------
#
# The written-out kernels above perform the loops' floating-point operations in the same order, so
# the numbers are the same, bit for bit (tests/test_small_linalg.py checks it against the loops);
# in CPython they are 3-7 times quicker, the loops' bookkeeping costing more than their
# arithmetic at these sizes (the 2 x 2 and 3 x 3 ones are least change's reduced Hessians).


def cholesky(m: list[list[float]], diag: list[float] | None = None) -> list[list[float]] | None:
    """Lower Cholesky factor of a small symmetric matrix m (+ diag(``diag``)), lists of floats,
    or None where it is not positive definite (written out at n = 2-4:
    :func:`cholesky4`, :func:`cholesky3`, :func:`cholesky2`)."""
    n = len(m)
    if n == 4:
        return cholesky4(m, diag)
    return cholesky3(m, diag) if n == 3 else cholesky2(m, diag) if n == 2 else _cholesky_loop(m, diag)


def chol_solve(chol: list[list[float]], rhs: list[float]) -> list[float]:
    """x with L L^T x = rhs (written out at n = 2-4: :func:`chol_solve4`, :func:`chol_solve3`,
    :func:`chol_solve2`)."""
    n = len(rhs)
    if n == 4:
        return chol_solve4(chol, rhs)
    if n == 3:
        return chol_solve3(chol, rhs)
    return chol_solve2(chol, rhs) if n == 2 else _chol_solve_loop(chol, rhs)


def chol_inverse(chol: list[list[float]]) -> list[list[float]]:
    """(L L^T)^-1 from L: L^-1 by forward substitution, then L^-T L^-1 (:func:`chol_inverse4`
    at n = 4)."""
    return chol_inverse4(chol) if len(chol) == 4 else _chol_inverse_loop(chol)


def phi_factor(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None]:
    """(phi = w^T (D + H)^-1 w [m/N], the Cholesky factor L of D + H) on floats, phi as
    |L^-1 w|^2 from the forward substitution done alongside the factorisation; (+inf, None)
    where D + H is not positive definite (:func:`phi_factor4` at n = 4)."""
    return phi_factor4(d, h, w) if len(w) == 4 else _phi_factor_loop(d, h, w)


def phi_floats(
    d: list[float], h: list[list[float]], w: list[float]
) -> tuple[float, list[list[float]] | None, list[float]]:
    """(phi [m/N], the Cholesky factor of D + H, y = (D + H)^-1 w) on floats; (+inf, None, [])
    where D + H is not positive definite (:func:`phi_floats4` at n = 4)."""
    return phi_floats4(d, h, w) if len(w) == 4 else _phi_floats_loop(d, h, w)
