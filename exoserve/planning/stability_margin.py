r"""Plans where the stability margin binds (docs/model.md §6b), along one direction with the coupling H.

Notation as in :mod:`exoserve.planning.least_pressure_coupled`: D [N m/rad] in [lo, hi],
H [N m/rad], w [m/rad], phi(D) [m/N], b = 1/k [m/N], beta [kPa per N m/rad]; the margin m
[N m/rad].

**Where the stability margin binds** (docs/model.md §6b), with S = {box, lambda_min(D + H) >=
m}: :func:`softest_with_margin` finds the largest :math:`\varphi` over S (not convex: a
convex function's maximum; a global search over every point where it can lie, see the comment
above it), and :func:`least_pressure_reaching` the least pressure with :math:`\varphi = b` in
S where the cheapest plan in S is stiffer than the target (not convex either: a local barrier
method).
"""

from __future__ import annotations

import math

import numpy as np

from exoserve import deadline
from exoserve.planning import kkt_polish
from exoserve.planning.least_pressure_coupled import KKT_TOLERANCE, DirectionSolution
from exoserve.planning.small_linalg import (
    box_room,
    chol_inverse,
    chol_solve,
    cholesky,
    floats,
    phi_factor,
    shifted,
)
from exoserve.stiffness.joint_space import compliance_only, is_stable

_MAX_NEWTON = 60  # most Newton steps of one centring of the barrier method
# least_pressure_reaching: from a gap bound this small (relative to the objective) on, each
# centring is followed by the active-set Newton finish (:mod:`exoserve.planning.kkt_polish`);
# where that fails, the barrier goes on as before. Its first t is left as it was: from a t 5-20
# times larger the barrier's path ended in another local optimum in 4 of 211 plans where the
# margin binds, 2 of them costlier (this problem is not convex)
_FINISH_GAP = 1e-3
# ... at most this many times: where it fails twice, the KKT system is degenerate for it (a
# double smallest eigenvalue, a bound that binds without a multiplier), and each try costs
# about ten Newton steps of the barrier
_FINISH_TRIES = 2
# The central path is followed with t growing tenfold a centring (it grew fiftyfold: each
# centring then crawled 20-60 Newton steps along the margin's curved boundary, and on 6 of 969
# margin-binding plans the long jump left the path for a local optimum up to 6.7 kPa
# costlier), each centring started from a predictor along the path (the tangent x_s =
# t^2 H^-1 g in s = 1/t, g the objective's gradient, H the barrier's Hessian at the centre),
# and the finish first tried at a tenth of the gap it was (1e-2, tried after the second
# centring at t x10 and failing in 45 % of the plans). Over those 969 plans: Newton steps
# 63,584 -> 53,275, CPU -9 % (paired), the same answers or cheaper ones
_T_FACTOR = 10.0
_PREDICT = True  # (False: each centring starts at the last centre)
_CENTRED = 1e-10  # a centring ends where Newton's decrement is below this (relative to the merit)
# least_pressure_reaching's Newton steps at most, the finish's included (a bound by design: 40
# centrings of up to 60 steps could take 2,400, about 80 ms). Over 300,000 random plans of
# bench/bench_plan_cpu.py (direction, band, band_rest, indices 0-99,999; counted by
# bench/bench_reaching_steps.py --no-budget) its 1,579 solves took 51-53 steps at the median
# and 123-137 at p99; four took more than 200: direction:82152 (409), band:6347 (220),
# band_rest:80697 (468: each of its last centrings ran all 60 steps and every finish failed)
# and band_rest:91236 (224). Where the budget ends the solve, the answer is its last iterate
# moved onto phi = b, not converged (`cut`): the caller's status is `approximate` and its
# message says why. Those four then cost 0.0002-0.54 % more total pressure (4.9 kPa at most
# in a bundle) and 14-68 % less CPU (issue 28)
_BUDGET = 200

# The reaching barrier's centring and predictor, compiled (exoserve/planning/_reaching_barrier.c,
# built by the install): the same operations in the same order as least_pressure_reaching's
# Python ones (tests/test_reaching_native.py compares the answers to the bit), several times
# quicker a Newton step (issue 28: the reaching solve was about 45 % of the slowest plans' CPU
# once least change was compiled). False, a tree that was not built, or more than 4 joints:
# the Python centring (the reference).
try:
    from exoserve.planning import _reaching_barrier as _native
except ImportError:  # a source tree that was not installed (e.g. a bench's --checkout)
    _native = None  # type: ignore[assignment]
_NATIVE = True
# ... and the softest plan's search along the curves of a double least eigenvalue
# (exoserve/planning/_margin_curves.c): _corank2_candidates's element-wise NumPy operations,
# entry by entry in the same order, so the same candidates to the bit
# (tests/test_margin_curves_native.py); its ~700 NumPy calls were a quarter of the slowest smooth
# plans' CPU (issue 28). Used and refused with _native, by _NATIVE.
try:
    from exoserve.planning import _margin_curves as _curves
except ImportError:
    _curves = None  # type: ignore[assignment]


# -- the softest plan with the stability margin -------------------------------------------------
#
# The stable set with the margin, S = {lo <= D <= hi : D + H - m I >= 0}, is convex, but the
# softest plan along c maximises the convex phi over it: not a convex problem (a convex
# function's maximum over a convex set lies at one of its extreme points, and there may be many
# local maxima). The maximum is found among every point where it can lie:
#
# * D = lo, where lo is in S (phi decreases in every D_i);
# * the box's corners in S;
# * the KKT points where lambda_min(D + H) = m is simple, with null vector v: every joint inside
#   its box has y_i^2 = mu v_i^2 (y = (D + H)^-1 w). With u = t v and y_i = sigma_i u_i for the
#   free joints (sigma_i a sign), every row of (D + H - m I) v = 0 and (D + H) y = w is linear in
#   (u, y) once each joint is named free (D_i = m - (H u)_i / u_i) or held at a bound: one small
#   linear system per choice of roles and signs (3^n 2^(n-1) at most, 120 for 4 joints);
# * (4 joints) the points where lambda_min = m is double: there the multiplier is a 2 x 2 matrix
#   and the linear trick no longer applies, but such points form curves. With the pivot block
#   {i, j} of P = D + H - m I positive definite, its Schur complement vanishes: its off-diagonal
#   entry gives D_j as a Moebius function of D_i, its diagonal the other two D's in closed form.
#   phi is maximised along each curve (a scan, then a zoom), its ends on the box included;
#   phi on the curves is a Cholesky written out over all their points at once (about 40 NumPy
#   operations, not one LAPACK call per point), and a plateau of the scan (a curve whose own
#   joint is pinned, lo_i = hi_i: one point) is zoomed on once.
#
# Checked against a brute-force search (a dense scan of the stable set's lower boundary, then
# SciPy SLSQP) in tests/test_full_model.py.

_CORANK2_SCAN = 96  # points per parametrised curve
_ZOOM_POINTS = 17  # points per zoom step of a curve's maximum
_ZOOM_STEPS = 6  # each step narrows the bracket eightfold (6: phi to 15 digits, as 10 did)


def _rank1_patterns(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every choice of joint roles (-1 at lo, 0 free, +1 at hi; at least one free) and signs of
    the free joints (the first free one +1): (roles (C, n) int8, signs (C, n))."""
    cached = _PATTERNS.get(n)
    if cached is not None:
        return cached
    roles, signs = [], []
    for combo in np.ndindex(*(3,) * n):
        role = np.array(combo, np.int8) - 1
        free = np.flatnonzero(role == 0)
        if free.size == 0:
            continue
        for flips in np.ndindex(*(2,) * (free.size - 1)):
            sign = np.zeros(n)
            sign[free] = np.concatenate([[1.0], 1.0 - 2.0 * np.array(flips, float)])
            roles.append(role)
            signs.append(sign)
    out = (np.array(roles, np.int8), np.array(signs))
    _PATTERNS[n] = out
    return out


_PATTERNS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _rank1_candidates(w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float):
    """(C, n) D of the KKT points with a simple lambda_min(D + H) = margin, one per choice of
    roles and signs whose linear system is regular and whose D lies in the box (unchecked for
    stability: the caller tests every candidate)."""
    n = w.size
    roles, sign = _rank1_patterns(n)
    pinned = hi - lo <= 1e-12 * np.maximum(np.abs(hi), 1.0)
    keep = ~np.any((roles == 0) & pinned, axis=1)
    roles, sign = roles[keep], sign[keep]
    count = roles.shape[0]
    free = (roles == 0)[:, :, None]
    held = np.where(roles == 1, hi, lo)  # (C, n): the stiffness of the joints at a bound
    eye = np.eye(n)
    sys_ = np.zeros((count, 2 * n, 2 * n))
    # rows 0..n-1, unknowns (u, y): held joint i: (D_i - m) u_i + (H u)_i = 0;
    # free joint i: y_i - sigma_i u_i = 0
    sys_[:, :n, :n] = np.where(free, -sign[:, :, None] * eye, h + (held - margin)[:, :, None] * eye)
    sys_[:, :n, n:] = np.where(free, eye, 0.0)
    # rows n..2n-1: held i: D_i y_i + (H y)_i = w_i; free i: sigma_i (m u_i - (H u)_i) + (H y)_i = w_i
    sys_[:, n:, :n] = np.where(free, sign[:, :, None] * (margin * eye - h), 0.0)
    sys_[:, n:, n:] = h + np.where(free, 0.0, held[:, :, None] * eye)
    rhs = np.concatenate([np.zeros(n), w])
    try:
        x = np.linalg.solve(sys_, np.broadcast_to(rhs, (count, 2 * n))[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # one of them is singular: each alone, the singular ones left out
        x = np.full((count, 2 * n), np.nan)
        for i in range(count):
            try:
                x[i] = np.linalg.solve(sys_[i], rhs)
            except np.linalg.LinAlgError:
                pass
    u = x[:, :n]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(free[:, :, 0], margin - (u @ h.T) / u, held)
    ok = np.all(np.isfinite(d), axis=1)
    ok &= np.all(d >= lo * (1.0 - KKT_TOLERANCE), axis=1) & np.all(d <= hi * (1.0 + KKT_TOLERANCE), axis=1)
    return np.minimum(np.maximum(d[ok], lo), hi)


def _corank2_curve(x: np.ndarray, pivot: np.ndarray, h: np.ndarray, margin: float) -> np.ndarray:
    """(B * S, 4) D where D + H - margin I has rank 2, at D_i = x (B, S) for the pivots (B, 4)
    rows (i, j, k, m), one per row of x: the block {i, j} positive definite, the Schur
    complement on {k, m} zero; NaN rows where the block is not positive definite. Row-major:
    row b * S + s is x[b, s]. Each pivot's entries of H are taken once (B, 1) and broadcast
    along its S points."""
    i, j, k, q = (col[:, None] for col in pivot.T)
    a = x - margin + h[i, i]
    c = h[i, j]
    h_kj, h_jq, h_ki, h_iq, h_kq = h[k, j], h[j, q], h[k, i], h[i, q], h[k, q]
    num = a * h_kj * h_jq - c * (h_ki * h_jq + h_kj * h_iq) + h_kq * c * c
    den = h_kq * a - h_ki * h_iq
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        e = num / den  # the Schur complement's off-diagonal entry vanishes
        det = a * e - c * c
        inv_ii, inv_ij, inv_jj = e / det, -c / det, a / det
        cols = [x, e + margin - h[j, j]]
        for p in (k, q):  # the Schur complement's diagonal vanishes
            hp_i, hp_j = h[p, i], h[p, j]
            quad = inv_ii * hp_i * hp_i + 2.0 * inv_ij * hp_i * hp_j + inv_jj * hp_j * hp_j
            cols.append(margin - h[p, p] + quad)
    # joint-major (4, B, S), so that the (B * S, 4) answer's columns are contiguous
    d = np.empty((4,) + x.shape)
    rows = np.arange(x.shape[0])
    for role, col in enumerate(cols):
        d[pivot[:, role], rows] = col
    d[:, ~((a > 0.0) & (e > 0.0) & (det > 0.0))] = np.nan
    return d.reshape(4, -1).T


def _in_box(d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) whether each row of d (N, n) [N m/rad] lies in the box (to KKT_TOLERANCE, relative);
    False for NaN rows. Column by column: np.all(..., axis=1) over the short rows of a curve's
    scan cost ~7 times as much."""
    low, top = lo * (1.0 - KKT_TOLERANCE), hi * (1.0 + KKT_TOLERANCE)
    ok = (d[:, 0] >= low[0]) & (d[:, 0] <= top[0])
    for c in range(1, d.shape[1]):
        ok &= (d[:, c] >= low[c]) & (d[:, c] <= top[c])
    return ok


def _compliances_in_box(d: np.ndarray, h: np.ndarray, w: np.ndarray, lo, hi) -> np.ndarray:
    """phi [m/N] at each row of d (N, n), -inf where a row is NaN or outside the box."""
    out = np.full(d.shape[0], -math.inf)
    ok = _in_box(d, lo, hi)
    if ok.any():
        m = h + d[ok][:, :, None] * np.eye(w.size)
        y = np.linalg.solve(m, np.broadcast_to(w, (int(ok.sum()), w.size))[:, :, None])[:, :, 0]
        out[ok] = y @ w
    return out


def _curve_compliances(d: np.ndarray, h: np.ndarray, w: np.ndarray, lo, hi) -> np.ndarray:
    """phi [m/N] at each row of d (N, n) of a curve where D + H is positive definite (the
    margin's rank-2 curves with margin > 0), -inf where a row is NaN, outside the box or where
    D + H is not positive definite as computed.

    The same phi as :func:`_compliances_in_box`, but by a Cholesky factorisation written out
    entry by entry over all rows at once (phi = |L^-1 w|^2, D + H = L L^T): about 40 NumPy
    operations on (N,) arrays instead of N LAPACK calls (a scan of the curves was ~1,000 4 x 4
    solves, ~10 ms of a plan's CPU time)."""
    out = np.full(d.shape[0], -math.inf)
    ok = _in_box(d, lo, hi)
    if not ok.any():
        return out
    dd = d[ok]
    n = w.size
    low: list[list[np.ndarray]] = []  # the Cholesky factor's rows, each entry (M,)
    z: list[np.ndarray] = []  # L^-1 w
    pd = np.ones(dd.shape[0], bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        for r in range(n):
            row: list[np.ndarray] = []
            for c in range(r):
                acc = h[r, c]
                for k in range(c):
                    acc = acc - row[k] * low[c][k]
                row.append(acc / low[c][c])
            piv = h[r, r] + dd[:, r]
            for k in range(r):
                piv = piv - row[k] * row[k]
            pd &= piv > 0.0
            row.append(np.sqrt(np.where(piv > 0.0, piv, np.nan)))
            low.append(row)
            acc = w[r]
            for k in range(r):
                acc = acc - row[k] * z[k]
            z.append(acc / row[r])
        phi = sum(x * x for x in z)
    out[ok] = np.where(pd, phi, -math.inf)
    return out


def _corank2_candidates(w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float):
    """(K, 4) D of the local maxima of phi along the curves where lambda_min(D + H) = margin is
    double (every pivot block, each curve parametrised by either joint of its block), in the
    box; each found by a scan of the curve, then refined by zooming in on it."""
    if _NATIVE and _curves is not None:  # the same search compiled (_margin_curves.c), the same bits
        rows = _curves.candidates(
            w=w.tolist(), h=h.tolist(), lo=lo.tolist(), hi=hi.tolist(), margin=float(margin),
            tolerance=KKT_TOLERANCE, pivots=_PIVOTS_LIST, scan=_SCAN_LIST, zoom=_ZOOM_LIST,
            zoom_steps=_ZOOM_STEPS, check=deadline.check,
        )  # fmt: skip
        return np.array(rows, float).reshape(-1, 4)
    pivots = _PIVOTS
    scan = np.linspace(0.0, 1.0, _CORANK2_SCAN)
    grids = lo[pivots[:, 0], None] + (hi - lo)[pivots[:, 0], None] * scan  # (12, S): D_i
    d = _corank2_curve(grids, pivots, h, margin)
    f = _curve_compliances(d, h, w, lo, hi).reshape(len(pivots), _CORANK2_SCAN)
    deadline.check()  # (no candidate is known to keep the margin yet) the scan: ~1,000 solves
    left = np.concatenate([np.full((len(pivots), 1), -math.inf), f[:, :-1]], axis=1)
    right = np.concatenate([f[:, 1:], np.full((len(pivots), 1), -math.inf)], axis=1)
    # the scan's local maxima, a plateau's first point alone: where the curve's own joint is
    # pinned (lo_i = hi_i) its 96 points are one, and each was zoomed on (96 times the work)
    curve, at = np.nonzero(np.isfinite(f) & (f > left) & (f >= right))
    if curve.size == 0:
        return np.empty((0, 4))
    low = grids[curve, np.maximum(at - 1, 0)]
    top = grids[curve, np.minimum(at + 1, _CORANK2_SCAN - 1)]
    piv = pivots[curve]
    steps = np.linspace(0.0, 1.0, _ZOOM_POINTS)
    idx = np.arange(curve.size)
    for _ in range(_ZOOM_STEPS):
        x = low[:, None] + (top - low)[:, None] * steps  # (B, P)
        vals = _curve_compliances(_corank2_curve(x, piv, h, margin), h, w, lo, hi)
        best = x[idx, np.argmax(vals.reshape(curve.size, _ZOOM_POINTS), axis=1)]
        width = (top - low) / (_ZOOM_POINTS - 1)
        low, top = np.maximum(best - width, low), np.minimum(best + width, top)
        deadline.check()  # each zoom step: B x 17 solves
    out = _corank2_curve(0.5 * (low + top)[:, None], piv, h, margin)
    return out[np.isfinite(_curve_compliances(out, h, w, lo, hi))]


# (i, j, k, m): the pivot block {i, j} of the 4 joints (either order), the rest {k, m}
_PIVOTS = np.array(
    [(i, j, *(p for p in range(4) if p not in (i, j))) for i in range(4) for j in range(4) if i != j]
)


_PIVOTS_LIST = _PIVOTS.tolist()
_SCAN_LIST = np.linspace(0.0, 1.0, _CORANK2_SCAN).tolist()
_ZOOM_LIST = np.linspace(0.0, 1.0, _ZOOM_POINTS).tolist()

_BOUND_STEPS = 16  # softest_lower_bound's bisection (any point that keeps the margin bounds it)


def softest_lower_bound(w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> float:
    """A lower bound on :func:`softest_with_margin`'s phi [m/N], in ~18 factorisations (the
    search takes 1-3 ms): phi at the last point of the segment from ``hi`` (which keeps the
    margin [N m/rad]) toward ``lo`` [N m/rad] that keeps it too, found by bisection (the stable
    set with the margin is convex, so the segment leaves it once). Any plan with the margin is
    at most as soft as the softest; -inf where ``hi`` breaks the margin."""
    hl, wl, a, z = floats(h), floats(w), floats(hi), floats(lo)
    h_margin = shifted(hl, margin)
    if cholesky(h_margin, a) is None:
        return -math.inf
    t_in, t_out = 0.0, 1.0
    for _ in range(_BOUND_STEPS):
        mid = 0.5 * (t_in + t_out)
        if cholesky(h_margin, [u + mid * (v - u) for u, v in zip(a, z, strict=True)]) is not None:
            t_in = mid
        else:
            t_out = mid
    return phi_factor([u + t_in * (v - u) for u, v in zip(a, z, strict=True)], hl, wl)[0]


_SOFTEST: list = [None, None]  # the last call's key and answer (a plan asks twice at most)


def softest_with_margin(
    w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float
) -> DirectionSolution:
    """The softest plan along c that keeps the stability margin (:func:`_softest_with_margin`);
    the last answer is kept, so a plan that needs it twice (smooth's check whether the target
    is reachable with the margin, then its least-pressure fallback) searches once."""
    key = (w.tobytes(), h.tobytes(), lo.tobytes(), hi.tobytes(), float(margin))
    if _SOFTEST[0] == key:
        sol = _SOFTEST[1]
        return sol._replace(d=sol.d.copy())
    sol = _softest_with_margin(w, h, lo, hi, margin)
    _SOFTEST[0], _SOFTEST[1] = key, sol._replace(d=sol.d.copy())
    return sol


def _softest_with_margin(
    w: np.ndarray, h: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float
) -> DirectionSolution:
    """The softest plan along c that keeps the stability margin: D [N m/rad] maximising
    phi(D) = w^T (D + H)^-1 w over lo <= D <= hi with lambda_min(D + H) >= ``margin``
    [N m/rad], and phi there (``value``, m/N). The stiffest plan hi must keep the margin.

    A global search among every point where the maximum can lie (see the comment above):
    lo, the box's corners, the KKT points of a simple and (4 joints) of a double smallest
    eigenvalue. ``iterations``: the candidates examined. The answer is strictly inside the
    stable set: lambda_min(D + H) >= margin holds as computed."""
    if is_stable(lo, h, margin):
        return DirectionSolution(lo.copy(), compliance_only(lo, h, w), True, 1)
    n = w.size
    corners = np.array(np.meshgrid(*([[0.0, 1.0]] * n), indexing="ij")).reshape(n, -1).T
    cands = [lo + corners * (hi - lo), _rank1_candidates(w, h, lo, hi, margin)]
    if n == 4:
        cands.append(_corank2_candidates(w, h, lo, hi, margin))
    d = np.concatenate(cands)
    deadline.check()  # (no candidate is known to keep the margin yet)
    # stable with the margin to rounding (a candidate on the boundary may miss it by 1e-15)
    slack = 1e-9 * max(margin, 1.0)
    m = h + (d - (margin - slack))[:, :, None] * np.eye(n)
    stable = np.linalg.eigvalsh(m)[:, 0] > 0.0
    phi = _compliances_in_box(d[stable], h, w, lo, hi)
    best = d[stable][int(np.argmax(phi))] if phi.size else hi.copy()
    # onto the stable side: toward the stiffest plan, as little as it takes
    for theta in (0.0, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2, 1.0):
        inner = best + theta * (hi - best)
        if is_stable(inner, h, margin):
            return DirectionSolution(inner, compliance_only(inner, h, w), True, d.shape[0])
    return DirectionSolution(hi.copy(), compliance_only(hi, h, w), True, d.shape[0])


def _toward(d_from, d_to, h, w, b: float) -> list[float]:
    """The point of the segment from d_from (phi >= b [m/N]) to d_to (phi < b) where phi = b, on
    the d_from side (bisection: phi is convex along the segment, so it crosses b once). Python
    floats (60 factorisations of a 4 x 4 matrix, written out: ~0.15 ms).

    A bisection, not Newton's method (monotone from the d_from side, 6-8 factorisations): the
    reaching barrier starts at this point, and its path is sensitive to the start's last bits
    (from Newton's point, 1e-15 of the segment away, 5 of 468 answers changed, 3 costlier, one
    by 0.5 kPa)."""
    a, z, hl, wl = floats(d_from), floats(d_to), floats(h), floats(w)
    gap = [v - u for u, v in zip(a, z, strict=True)]
    t_in, t_out = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (t_in + t_out)
        if phi_factor([u + mid * g for u, g in zip(a, gap, strict=True)], hl, wl)[0] >= b:
            t_in = mid
        else:
            t_out = mid
    return [u + t_in * g for u, g in zip(a, gap, strict=True)]


_LEVEL_STEPS = 30  # most Newton steps of _onto_level (quadratic: 2-5 are used from the barrier's answer)


def _onto_level(d_from, d_to, h, w, b: float) -> list[float]:
    """The point of the segment from d_from (phi >= b [m/N]) to d_to (phi < b) where phi = b, on
    the d_from side, to rounding: Newton's method on phi along the segment from d_from. phi is
    convex along the segment, so each Newton point is short of the crossing (phi >= b there in
    exact arithmetic) and they rise to it quadratically; a point that rounding puts past it
    (phi < b as :func:`phi_factor` computes it, the bisection's test) is not taken: the answer
    is a few ulps of t short of it, where phi >= b as computed. The point
    :func:`_toward`'s bisection finds (60 factorisations), phi to rounding, in 2-5."""
    a, z, hl, wl = floats(d_from), floats(d_to), floats(h), floats(w)
    gap = [v - u for u, v in zip(a, z, strict=True)]
    # the least change of t that moves the point (its largest entry by a few ulps)
    tick = 4.0 * math.ulp(max(map(abs, a))) / max(max(map(abs, gap)), 1e-300)
    t, x = 0.0, a
    phi, chol = phi_factor(a, hl, wl)
    for _ in range(_LEVEL_STEPS):
        if not (chol is not None and phi > b):
            break
        y = chol_solve(chol, wl)
        slope = -sum(g * v * v for g, v in zip(gap, y, strict=True))  # d phi / dt
        if not slope < 0.0:
            break
        t_new = min(t + (phi - b) / -slope, 1.0)
        x_new = [u + t_new * g for u, g in zip(a, gap, strict=True)]
        if x_new == x:
            break  # (the step is below the rounding of the point)
        phi_new, chol_new = phi_factor(x_new, hl, wl)
        if not phi_new >= b:  # past the crossing by rounding: stepped back a few ulps at a time
            back = max(4.0 * math.ulp(t_new), tick)
            while back < t_new - t:
                x_back = [u + (t_new - back) * g for u, g in zip(a, gap, strict=True)]
                if phi_factor(x_back, hl, wl)[0] >= b:
                    x = x_back
                    break
                back *= 16.0
            break
        t, x, phi, chol = t_new, x_new, phi_new, chol_new
    return x


# the Cholesky factors of D + H - m I and of D + H at a point inside the reaching barrier's domain
Factors = tuple[list[list[float]], list[list[float]]] | None


def _dot(a: list[float], b: list[float]) -> float:
    """sum(a_i b_i), in order."""
    return sum(x * y for x, y in zip(a, b, strict=True))


def _dot4(a: list[float], b: list[float]) -> float:
    """:func:`_dot` of 4 entries written out (the same bits: sum's first 0 + x is x)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


def _log_diag(chol: list[list[float]]) -> float:
    """sum(log L_ii), in order: log det(L L^T) / 2."""
    return sum(math.log(chol[i][i]) for i in range(len(chol)))


def _log_diag4(chol: list[list[float]]) -> float:
    """:func:`_log_diag` of a 4 x 4 factor written out (the same bits)."""
    log = math.log
    return log(chol[0][0]) + log(chol[1][1]) + log(chol[2][2]) + log(chol[3][3])


def _reach_terms(y: list[float], inv, n_inv, br: float) -> tuple[list[float], list[list[float]]]:
    """The reaching barrier's gradient and Hessian without the box's terms, at a point where
    y = (D + H)^-1 w [1/N], inv = (D + H)^-1 and n_inv = (D + H - m I)^-1 [rad/(N m)], br =
    phi - b [m/N] > 0: -log(phi/b - 1) has the Hessian -phi''/(b r) + phi' phi'^T / (b r)^2 with
    phi'' = 2 (y y^T o inv), and -log det(D + H - m I) the gradient -diag(n_inv) and the Hessian
    n_inv o n_inv. Each entry (i, j) computed once, for j >= i: the (j, i) formula gives the
    same float (the products commute, 2 y_j y_i = 2 y_i y_j exactly, the inverses are
    symmetric)."""
    n = len(y)
    y2 = [x * x for x in y]
    grad = [y2[i] / br - n_inv[i][i] for i in range(n)]
    br2 = br * br
    hess = [[0.0] * n for _ in range(n)]
    for i in range(n):
        yi, y2i, inv_i, n_inv_i, row = y[i], y2[i], inv[i], n_inv[i], hess[i]
        for j in range(i, n):
            row[j] = hess[j][i] = y2i * y2[j] / br2 - 2.0 * yi * y[j] * inv_i[j] / br + n_inv_i[j] ** 2
    return grad, hess


def _reach_terms4(y: list[float], inv, n_inv, br: float) -> tuple[list[float], list[list[float]]]:
    """:func:`_reach_terms` for 4 joints written out: the same floating-point operations in
    the same order (the same bits), without the loops' bookkeeping (~40 % of its time; one
    call per Newton step of the reaching barrier)."""
    y0, y1, y2, y3 = y
    s0, s1, s2, s3 = y0 * y0, y1 * y1, y2 * y2, y3 * y3
    br2 = br * br
    i0, i1, i2, i3 = inv
    m0, m1, m2, m3 = n_inv
    h01 = s0 * s1 / br2 - 2.0 * y0 * y1 * i0[1] / br + m0[1] ** 2
    h02 = s0 * s2 / br2 - 2.0 * y0 * y2 * i0[2] / br + m0[2] ** 2
    h03 = s0 * s3 / br2 - 2.0 * y0 * y3 * i0[3] / br + m0[3] ** 2
    h12 = s1 * s2 / br2 - 2.0 * y1 * y2 * i1[2] / br + m1[2] ** 2
    h13 = s1 * s3 / br2 - 2.0 * y1 * y3 * i1[3] / br + m1[3] ** 2
    h23 = s2 * s3 / br2 - 2.0 * y2 * y3 * i2[3] / br + m2[3] ** 2
    hess = [
        [s0 * s0 / br2 - 2.0 * y0 * y0 * i0[0] / br + m0[0] ** 2, h01, h02, h03],
        [h01, s1 * s1 / br2 - 2.0 * y1 * y1 * i1[1] / br + m1[1] ** 2, h12, h13],
        [h02, h12, s2 * s2 / br2 - 2.0 * y2 * y2 * i2[2] / br + m2[2] ** 2, h23],
        [h03, h13, h23, s3 * s3 / br2 - 2.0 * y3 * y3 * i3[3] / br + m3[3] ** 2],
    ]
    return [s0 / br - m0[0], s1 / br - m1[1], s2 / br - m2[2], s3 / br - m3[3]], hess


def least_pressure_reaching(
    beta: np.ndarray,
    w: np.ndarray,
    h: np.ndarray,
    b: float,
    lo: np.ndarray,
    hi: np.ndarray,
    margin: float,
    soft: np.ndarray,
    cheap: np.ndarray,
) -> DirectionSolution:
    """Least beta.D [kPa + const] with phi(D) = b [m/N], lo <= D <= hi, lambda_min(D + H) >=
    ``margin``, where the margin binds: ``cheap``, the least-pressure plan with the margin, is
    stiffer than the target (phi(cheap) < b) and ``soft``, a plan with the margin, softer
    (phi(soft) > b).

    Not convex: phi >= b is the outside of a convex set. The optimum lies on both the margin
    and phi = b. A log-barrier method, every iterate strictly inside (phi > b, the margin, the
    box), each centring a Newton method whose Hessian (the constraint's part is not positive
    semi-definite) is shifted until positive definite, started on the segment from ``soft`` to
    ``cheap`` just softer than the target; t grows tenfold a centring, each centring started
    from a predictor along the central path (see ``_T_FACTOR``); the answer is a local
    optimum, moved along the segment to ``cheap`` onto phi = b (which only lowers the
    pressure). Where no strictly feasible start is found, that segment's point at phi = b is
    returned (``converged`` False). ``iterations``: Newton steps."""
    n = w.size
    bl, wl, hl, lol, hil = (floats(x) for x in (beta, w, h, lo, hi))
    joints = range(n)
    free = [u - v > 1e-12 * max(abs(u), 1.0) for u, v in zip(hil, lol, strict=True)]
    free_j = [i for i in joints if free[i]]
    h_margin = shifted(hl, margin)
    phi_soft = phi_factor(floats(soft), hl, wl)[0]
    start = _toward(soft, cheap, h, w, min(b * 1.01, 0.5 * (b + phi_soft)))
    start = [
        min(max(x, v + 1e-6 * (u - v)), u - 1e-6 * (u - v)) if free[i] else v
        for i, (x, v, u) in enumerate(zip(start, lol, hil, strict=True))
    ]
    scale = sum(x * y for x, y in zip(bl, hil, strict=True))
    g_obj = [x / scale for x in bl]

    dot = _dot4 if n == 4 else _dot

    def obj(d: list[float]) -> float:
        return dot(g_obj, d)

    log_diag = _log_diag4 if n == 4 else _log_diag

    def barrier_value(d: list[float]) -> tuple[float, Factors]:
        """The barrier's value at d, +inf outside its domain (the box, the margin, phi > b);
        and the Cholesky factors of D + H - m I and D + H found on the way (for
        :func:`barrier_terms` at the point the line search accepts: not factored twice)."""
        total = 0.0
        for i in free_j:
            below, above = d[i] - lol[i], hil[i] - d[i]
            if not (below > 0.0 and above > 0.0):
                return math.inf, None
            total -= math.log(below) + math.log(above)
        chol = cholesky(h_margin, d)
        if chol is None:
            return math.inf, None
        phi, chol_d = phi_factor(d, hl, wl)
        r = phi / b - 1.0
        if not r > 0.0:
            return math.inf, None
        assert chol_d is not None  # (phi finite: D + H is positive definite)
        return total - math.log(r) - 2.0 * log_diag(chol), (chol, chol_d)

    def barrier_terms(d: list[float], factors: Factors) -> tuple[list[float], list[list[float]]]:
        """The barrier's gradient and Hessian at d (inside its domain), from the factors
        :func:`barrier_value` found there (the same numbers as factoring again)."""
        assert factors is not None  # (d is inside the domain)
        chol_m, chol_d = factors
        y = chol_solve(chol_d, wl)
        phi = dot(wl, y)
        inv = chol_inverse(chol_d)
        n_inv = chol_inverse(chol_m)  # (D + H - m I)^-1
        br = b * (phi / b - 1.0)  # b r, r = phi / b - 1 > 0
        grad, hess = (_reach_terms4 if n == 4 else _reach_terms)(y, inv, n_inv, br)
        for i in free_j:
            below, above = d[i] - lol[i], hil[i] - d[i]
            grad[i] += 1.0 / above - 1.0 / below
            hess[i][i] += 1.0 / (below * below) + 1.0 / (above * above)
        return grad, hess

    def keeps_margin(d: list[float]) -> bool:
        """In the box, strictly inside the margin (the answer's own test), phi >= b."""
        inside = all(v <= x <= u for x, v, u in zip(d, lol, hil, strict=True))
        return inside and cholesky(h_margin, d) is not None and phi_factor(d, hl, wl)[0] >= b

    value0, factors = barrier_value(start)
    if value0 == math.inf:
        seg = np.array(_toward(soft, cheap, h, w, b))
        return DirectionSolution(seg, float(beta @ seg), False, 0)
    d = start
    n_terms = 2 + n + 2 * len(free_j)
    t = max(1.0, n_terms / max(obj(d), 1e-12))
    steps = 0
    converged = False
    tries = 0

    def newton_matrix(d: list[float], factors: Factors) -> tuple:
        """(d, the barrier's gradient there, the Cholesky factor of its Hessian (the pinned
        joints' rows and columns the identity's) shifted until positive definite by as little
        as it takes)."""
        b_grad, hess = barrier_terms(d, factors)
        for i in joints:
            if not free[i]:
                hess[i] = [0.0] * n
                for row in hess:
                    row[i] = 0.0
                hess[i][i] = 1.0
        shift, h_scale = 0.0, math.nan  # (the scale: only where a shift is needed)
        while True:
            chol = cholesky(hess, [shift] * n)
            if chol is not None:
                break
            if h_scale != h_scale:
                h_scale = max(abs(x) for row in hess for x in row)
            shift = max(4.0 * shift, 1e-10 * h_scale)
        return d, b_grad, chol

    def predicted(d: list[float], value0: float, factors: Factors, *, t: float, t_next: float, chol):
        """The predictor from the centre d at t: the central path's point at t_next to first
        order in s = 1/t (x_s = t^2 H^-1 g, ``chol`` H's factor at d, g the objective's
        gradient), the step halved until inside the barrier's domain with a merit at t_next
        below d's (d, its barrier value and factors where none is, after 20 halvings)."""
        x_s = [t * t * x for x in chol_solve(chol, [g_obj[i] if free[i] else 0.0 for i in joints])]
        ds = 1.0 / t_next - 1.0 / t
        step = [ds * x for x in x_s]
        alpha = min(1.0, 0.99 * box_room(d, step, lol, hil, free_j))
        merit = t_next * obj(d) + value0
        while alpha > 1e-6:
            trial = [x + alpha * s for x, s in zip(d, step, strict=True)]
            bv_trial, f_trial = barrier_value(trial)
            if t_next * obj(trial) + bv_trial < merit:
                return trial, bv_trial, f_trial
            alpha *= 0.5
        return d, value0, factors

    newton_at: tuple | None = None  # newton_matrix at the last point it was needed
    cut = False
    native = _native if _NATIVE and n <= 4 else None
    barrier_data = {  # the barrier, for the compiled centring and predictor
        "g": g_obj, "w": wl, "h": hl, "lo": lol, "hi": hil, "free": [float(x) for x in free],
        "margin": float(margin), "b": float(b),
    }  # fmt: skip
    for _ in range(40):
        if native is not None:  # the same centring compiled (_reaching_barrier.c), the same bits
            code, d, value0, steps = native.centre(
                **barrier_data, d=d, t=t, value0=value0, steps=steps, max_newton=_MAX_NEWTON,
                budget=_BUDGET, centred=_CENTRED, check=deadline.check, timed_out=deadline.TimedOut,
            )  # fmt: skip
            if code == 2:
                raise deadline.TimedOut(np.array(d))  # strictly inside: phi > b and the margin kept
            cut = code == 1
        else:
            current = t * obj(d) + value0  # (value0, factors: the barrier at d)
            for _ in range(_MAX_NEWTON):
                deadline.check(np.array(d))  # strictly inside: phi > b and the margin kept
                if steps >= _BUDGET:
                    cut = True
                    break
                if newton_at is None or newton_at[0] is not d:
                    # (the barrier's part does not depend on t: a centring that starts where the
                    # last one stopped takes it, and the shifted Hessian's factor, as they were)
                    newton_at = newton_matrix(d, factors)
                _, b_grad, chol = newton_at
                grad = [t * g_obj[i] + b_grad[i] if free[i] else 0.0 for i in joints]
                step = [-x for x in chol_solve(chol, grad)]
                decrement = -dot(grad, step)
                steps += 1
                if decrement <= _CENTRED * max(1.0, abs(current)):
                    break
                # from 99 % of the room left in the box (not halving back into it)
                alpha = min(1.0, 0.99 * box_room(d, step, lol, hil, free_j))
                while alpha > 1e-14:
                    trial = [x + alpha * s for x, s in zip(d, step, strict=True)]
                    bv_trial, f_trial = barrier_value(trial)
                    v_trial = t * obj(trial) + bv_trial
                    if v_trial <= current - 0.25 * alpha * decrement:
                        break
                    alpha *= 0.5
                else:
                    break
                moved = alpha * max(map(abs, step))
                d, current, value0, factors = trial, v_trial, bv_trial, f_trial
                if moved <= 1e-13 * max(map(abs, d)):
                    break  # no progress in double precision: centred as far as it goes
        if cut:  # the budget is spent: the last iterate (strictly inside), not converged
            break
        if n_terms / t <= 1e-10 * max(1.0, obj(d)):
            converged = True
            break
        if tries < _FINISH_TRIES and n_terms / t <= _FINISH_GAP * max(1.0, obj(d)):
            tries += 1  # (the binding constraints are plain by now)
            done = kkt_polish.finish(
                g_obj,
                [wl],
                [b],
                [-1.0],
                h=h,
                lo=lol,
                hi=hil,
                margin=margin,
                d=d,
                free=free,
                gap=n_terms / t,
                strictly_feasible=keeps_margin,
                binding=True,
                damped_retry=tries == _FINISH_TRIES,  # (the last try alone: a failed one costs)
            )
            if done is not None:
                d, converged = done[0], True
                steps += done[1]
                break
        t_next = t * _T_FACTOR
        if _PREDICT and native is not None:
            d, value0 = native.predict(**barrier_data, d=d, value0=value0, t=t, t_next=t_next)
        elif _PREDICT:  # the next centring from the predictor (at the centre where it fails)
            if newton_at is None or newton_at[0] is not d:
                newton_at = newton_matrix(d, factors)
            d, value0, factors = predicted(d, value0, factors, t=t, t_next=t_next, chol=newton_at[2])
        t = t_next
    out = np.array(_onto_level(d, cheap, h, w, b))
    return DirectionSolution(out, float(beta @ out), converged, steps, cut=cut)
