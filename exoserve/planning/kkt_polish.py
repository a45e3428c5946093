r"""An active-set Newton finish for the barrier methods' along-direction problems.

The problems (:func:`exoserve.planning.barrier.solve_bounds` with a linear objective,
:func:`exoserve.planning.stability_margin.least_pressure_reaching`) are, for joint
stiffnesses D [N m/rad] (n of them),

.. math::

    \min_D g^T D \quad\text{s.t.}\quad s_j (\varphi_j(D) - b_j) \le 0,\quad
    \lambda_{\min}(D + H) \ge m,\quad \ell \le D \le u,

with :math:`\varphi_j(D) = w_j^T (D + H)^{-1} w_j` [m/N], :math:`s_j = +1` for a stiffness lower
bound (:math:`\varphi_j \le b_j`) and :math:`-1` for a target to reach (:math:`\varphi_j \ge
b_j`), g the objective's gradient (beta / beta.u: unit-free per N m/rad), m the stability
margin [N m/rad].

A log-barrier method approaches the optimum along its central path, linearly: each centring
gains a fixed factor, and its last digits cost most of its Newton steps (50-120 of them). Once a
centred iterate says which constraints bind (their slack, relative, below the square root of the
gap bound: on the central path slack x multiplier = 1/t), the optimum solves a square system,
the KKT conditions on that active set, and Newton's method on it converges quadratically from
the central point (a handful of steps). With y_j = (D + H)^-1 w_j (so
:math:`\nabla\varphi_j = -y_j^2`), and the margin's multiplier folded into its null vector
u ((D + H - mI) u = 0, :math:`\nabla\lambda_{\min} = v^2`, :math:`\mu v^2 = u^2`), the
unknowns are D on the joints off their bounds (F), the multipliers mu_j of the binding
bounds (A) and u (where the margin binds):

* :math:`g_i - \sum_{j \in A} \mu_j s_j y_{j,i}^2 - u_i^2 = 0` for i in F,
* :math:`\varphi_j(D) = b_j` for j in A,
* :math:`(D + H - mI)\,u = 0`.

Where the centred iterate is far from the KKT point (the reaching barrier can crawl along the
thin sliver between phi >= b and the margin), whole Newton steps diverge; the caller may then
ask for a second run whose steps are shortened until the residual falls (``damped_retry``).

The box's active set is corrected as usual (a joint that leaves its box is held at the bound,
one held with a multiplier of the wrong sign is freed), at most n times. The answer is accepted
only as a KKT point of the whole problem: every multiplier of its sign (mu_j >= 0; the margin's,
|u|^2, is), every constraint held (the bounds not in A; the margin: D + H - mI positive
semi-definite to rounding), no worse than the centred iterate, and

* convex (every s_j = +1): its objective below the centred iterate's by at most twice the gap
  bound (the barrier's own bound on how far that iterate is from the optimum);
* not convex (a target to reach): a local minimum, the Lagrangian's Hessian positive
  semi-definite on the binding constraints' tangent space (not a saddle of the KKT system).

Then it is moved toward the centred iterate (strictly feasible) by as little as makes it pass
the caller's own test (a fraction 1e-12 to 1e-2 of the way, tried in turn): every answer keeps
the margin strictly as computed, as the barrier's own iterates did. Where any test fails, None:
the caller's barrier goes on as before (the finish changes the work, not the answer).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from exoserve.planning.small_linalg import chol_inverse, chol_inverse4, cholesky, cholesky4, gauss_solve

_MAX_STEPS = 8  # Newton steps of one active set (quadratic from a centred start: 2-5 are used)
# ... given up after this many where the residual is still above this: from a centred start
# Newton's method is quadratic (below 1e-8 by then where it converges)
_QUADRATIC_BY, _QUADRATIC_LEFT = 4, 1e-4
# where whole steps diverge (they end above the residual they began with, or leave the stable
# set: the centred iterate is far from the KKT point, the barrier having crawled along the thin
# sliver between phi >= b and the margin, band:4919), Newton's method once more with each step
# shortened until the residual falls, at most this many steps; quadratic again (the test above)
# once whole steps are taken. Not where whole steps were converging, only slowly: a damped run
# there crept for all its steps (band:1802, 18 -> 26 ms). At most 16 steps: over the 970
# margin-binding bench bodies (band_rest:80697 among them) 30 damped runs were made, the 3 that
# succeed took 6-10 steps, and the 27 that fail crept on, 7 of them for 21-40 steps (~0.1 ms
# a step: band_rest:80697 spent 5.6 ms there before giving up). A failed run returns None and
# the barrier goes on as it would have: the cap changes the work, and an answer only where a
# run would have succeeded after 16 steps (none of those bodies)
_MAX_DAMPED_STEPS = 16
_LEAST_DAMPING = 1.0 / 128.0  # ... each step halved at most 7 times (band:4919 needs 1/64)
_TOLERANCE = 1e-12  # the KKT residuals, each relative to its own scale
_NUDGES = (1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2)  # fractions of the way to the centred iterate
# the Newton method's residual and Jacobian written out at 4 joints (_state4, _jacobian4: the same
# bits as its loops); False: the loops everywhere (the tests compare the two)
_WRITTEN_OUT = True
# ... and compiled (exoserve/planning/_kkt_newton.c, built by the install): the Newton loop from
# the multipliers' fit on, the same operations in the same order as the loops
# (tests/test_kkt_newton_native.py compares the answers to the bit); the finish was about 40 %
# of the slowest smooth plans' CPU once the barriers' centrings were compiled (issue 28).
# False, a tree that was not built, more than 4 joints or 8 bounds: the Python loop (the
# reference).
try:
    from exoserve.planning import _kkt_newton as _native
except ImportError:  # a source tree that was not installed (e.g. a bench's --checkout)
    _native = None  # type: ignore[assignment]
_NATIVE = True


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    """sum(a_i b_i), in order (as sum() adds: from 0)."""
    return sum(x * y for x, y in zip(a, b, strict=True))


def _dot4(a: Sequence[float], b: Sequence[float]) -> float:
    """:func:`_dot` of 4 entries written out (the same bits: 0.0 + the first term is sum()'s)."""
    return 0.0 + a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


def finish(
    g: Sequence[float],
    ws: Sequence[Sequence[float]],
    bs: Sequence[float],
    senses: Sequence[float],
    *,
    h: np.ndarray,
    lo: Sequence[float],
    hi: Sequence[float],
    margin: float,
    d: Sequence[float],
    free: Sequence[bool],
    gap: float,
    strictly_feasible: Callable[[list[float]], bool],
    binding: bool = False,
    damped_retry: bool = False,
) -> tuple[list[float], int, float] | None:
    """The local optimum the barrier's central path leads to, from its centred iterate ``d``
    [N m/rad] with gap bound ``gap`` (n_terms / t, in the units of g^T D), or None (see the
    module docstring). ``g`` the objective's gradient, ``ws`` [m/rad] and ``bs`` [m/N] the
    bounds, ``senses`` +1 (phi <= b) or -1 (phi >= b), ``h`` [N m/rad], the box ``lo``, ``hi``
    [N m/rad], ``margin`` [N m/rad], ``free`` the joints whose box is not a single point,
    ``strictly_feasible`` the caller's own test of an answer (strictly inside the constraints
    it must keep strictly); ``binding``: every bound and the margin are known to bind at the
    optimum (else each is judged from its slack); ``damped_retry``: where whole Newton steps
    diverge, once more with damped ones (``_MAX_DAMPED_STEPS``). Returns (D [N m/rad], Newton steps, how far
    D's objective is above the optimum found: a bound in g's units)."""
    if not (gap > 0.0 and math.isfinite(gap)):
        return None
    n = len(d)
    p = _Problem(g, ws, bs, senses, h=h, margin=margin)
    centre = np.array(d, float)
    lo_a, hi_a = np.array(lo, float), np.array(hi, float)
    free_a = np.array(free, bool)
    # which constraints bind: on the central path slack x multiplier = 1/t, so a binding one's
    # relative slack is about the gap, a slack one's of order one; the cut between, sqrt(gap)
    cut = math.sqrt(gap)
    dh = p.stiffness(centre)
    if binding:
        a_idx = np.arange(p.b.size)
    else:
        phi = np.einsum("ki,ki->k", p.w, p.w @ np.linalg.inv(dh))
        a_idx = np.flatnonzero(np.abs(phi / p.b - 1.0) < cut)
    eig, vec = np.linalg.eigh(dh - margin * p.eye)
    scale_d = float(np.max(np.abs(np.diag(dh))))
    margin_binds = binding or bool(eig[0] < cut * scale_d)
    if a_idx.size == 0 and not margin_binds:  # only the box binds: not this problem's optimum
        return None
    width = np.where(free_a, hi_a - lo_a, 1.0)
    side = np.zeros(n)  # -1 held at lo, +1 at hi, 0 free (the box's active set)
    side[free_a & (centre - lo_a < cut * width)] = -1.0
    side[free_a & (hi_a - centre < cut * width)] = 1.0
    x = np.where(side < 0.0, lo_a, np.where(side > 0.0, hi_a, centre))
    if np.any(side < 0.0) and cholesky(p.h.tolist(), x.tolist()) is None:
        # a joint near its lower bound, held there, leaves D + H not positive definite (where the
        # margin binds, a few per cent of a wide box below the centred iterate): it is not held
        # at first (the box's active set below holds it where Newton's answer leaves the box).
        # Held, the Newton run failed at its start (112 of the 136 failed first finishes over
        # 329 reaching solves); not held, 14 of those succeed a centring (10-35 steps) earlier
        side[side < 0.0] = 0.0
        x = np.where(side > 0.0, hi_a, centre)
    v = vec[:, 0]
    steps = 0
    for _ in range(n):  # the box's active set: a violated bound held, a wrong sign freed
        f_idx = np.flatnonzero(free_a & (side == 0.0))
        diverged = [False]
        solved = _newton(
            p, x, v, f_idx=f_idx, a_idx=a_idx, margin_binds=margin_binds, scale_d=scale_d, diverged=diverged
        )
        if solved is None and damped_retry and diverged[0]:
            solved = _newton(
                p, x, v, f_idx=f_idx, a_idx=a_idx, margin_binds=margin_binds, scale_d=scale_d, damped=True
            )
        if solved is None:
            return None
        x, mu, u, k, y = solved
        steps += k
        out = np.maximum(lo_a - x, x - hi_a) / width
        out[side != 0.0] = 0.0
        if np.any(out > 0.0):
            i = int(np.argmax(out))
            side[i] = -1.0 if x[i] < lo_a[i] else 1.0
            x[i] = lo_a[i] if side[i] < 0.0 else hi_a[i]
            continue
        box = p.g - (mu * p.s[a_idx]) @ (y[a_idx] ** 2) - (u**2 if margin_binds else 0.0)
        wrong = side * box / p.g_scale  # at lo the box's multiplier is +box, at hi -box
        if np.any(wrong > 1e-9):
            side[int(np.argmax(wrong))] = 0.0
            continue
        break
    else:
        return None
    # a KKT point of the whole problem (every multiplier of its sign, every constraint held),
    # a local minimum where the problem is not convex, and no worse than the centred iterate
    if np.any(mu < 0.0):
        return None
    dh = p.stiffness(x)
    bound = set(a_idx.tolist())  # (the bounds not in A, in order: np.setdiff1d's, ~20x quicker)
    rest = np.array([j for j in range(p.b.size) if j not in bound], dtype=np.intp)
    if rest.size and np.any(p.s[rest] * (np.einsum("ki,ki->k", p.w[rest], y[rest]) - p.b[rest]) > 0.0):
        return None
    eig, vec = np.linalg.eigh(dh - margin * p.eye)
    if eig[0] < -1e-12 * scale_d or (not margin_binds and eig[0] <= 0.0):
        return None
    f_idx = np.flatnonzero(free_a & (side == 0.0))
    if np.any(p.s < 0.0) and not _second_order(
        p, y, dh, eig=eig, vec=vec, mu=mu, u=u, a_idx=a_idx, f_idx=f_idx, margin_binds=margin_binds
    ):
        return None
    f_bar, f_star = float(p.g @ centre), float(p.g @ x)
    slack = 1e-12 * max(abs(f_bar), 1.0)
    if f_star > f_bar + slack:
        return None
    if np.all(p.s > 0.0) and f_bar - f_star > 2.0 * gap + slack:  # (convex: the gap bounds it)
        return None
    if np.all(p.s > 0.0):  # convex: toward the centred iterate, strictly inside
        toward = centre - x
    else:  # the bounds to reach are not convex: along a direction that eases every binding one
        toward = _inward(p, y, vec[:, 0], a_idx=a_idx, f_idx=f_idx, margin_binds=margin_binds, x=x)
        if toward is None:
            return None
    for theta in _NUDGES:
        inner = (x + theta * toward).tolist()
        if strictly_feasible(inner):
            return inner, steps, max(float(p.g @ (theta * toward)), 0.0)
    return None


def _inward(p: _Problem, y, v, *, a_idx, f_idx, margin_binds: bool, x) -> np.ndarray | None:
    """A move of the free joints [N m/rad] (as long as the largest D) along which every binding
    constraint eases at first order, the least-norm one: s_j y_j^2 . q = |s_j y_j^2| (each
    bound to reach: phi_j rises, and phi_j is convex, so it stays above b_j all along) and
    v^2 . q = |v^2| (the margin: its second-order loss is outrun for small steps)."""
    rows = [p.s[j] * y[j, f_idx] ** 2 for j in a_idx] + ([v[f_idx] ** 2] if margin_binds else [])
    if not rows or f_idx.size == 0:
        return None
    a = np.array(rows)
    rhs = np.linalg.norm(a, axis=1)
    try:
        q_f = a.T @ np.linalg.solve(a @ a.T, rhs)
    except np.linalg.LinAlgError:
        return None
    q = np.zeros(x.size)
    q[f_idx] = q_f
    size = float(np.max(np.abs(q)))
    if not (size > 0.0 and math.isfinite(size)):
        return None
    return q * (float(np.max(np.abs(x))) / size)


class _Problem:
    """The problem's data as arrays (see :func:`finish`)."""

    def __init__(self, g, ws, bs, senses, *, h, margin: float) -> None:
        self.g = np.array(g, float)
        self.b = np.array(bs, float)
        self.w = np.array(ws, float).reshape(self.b.size, self.g.size)
        self.s = np.array(senses, float)
        self.h = np.asarray(h, float)
        self.margin = margin
        self.eye = np.eye(self.g.size)
        self.g_scale = float(np.max(np.abs(self.g))) or 1.0

    def stiffness(self, x: np.ndarray) -> np.ndarray:
        """D + H [N m/rad]."""
        dh = self.h.copy()
        dh.flat[:: x.size + 1] += x
        return dh


def _newton(
    p: _Problem,
    x0,
    v,
    *,
    f_idx,
    a_idx,
    margin_binds: bool,
    scale_d: float,
    damped: bool = False,
    diverged: list[bool] | None = None,
):
    """Newton's method on the KKT system of one active set (the module docstring), from x0
    (v: the unit null vector's estimate) with the multipliers that fit its stationarity rows
    best: (D, mu, u, steps, y) or None where it does not converge. Python floats (n is 4:
    several times quicker than NumPy calls on 4-element arrays)."""
    n = x0.size
    fl, al = f_idx.tolist(), a_idx.tolist()
    nf, na = len(fl), len(al)
    nu = n if margin_binds else 0
    size = nf + na + nu
    hl, gl, wl, bl, sl = p.h.tolist(), p.g.tolist(), p.w.tolist(), p.b.tolist(), p.s.tolist()
    m = p.margin
    x = x0.tolist()
    chol = cholesky(hl, x)
    if chol is None:
        return None
    inv = chol_inverse(chol)
    dot = _dot4 if n == 4 else _dot
    ys = [[dot(r, wj) for r in inv] for wj in wl]
    cols = [[sl[j] * ys[j][i] ** 2 for i in fl] for j in al]
    if margin_binds:
        cols.append([float(v[i]) ** 2 for i in fl])
    if nf:
        fit = np.linalg.lstsq(np.array(cols).T, p.g[f_idx], rcond=None)[0].tolist()
    else:
        fit = [1.0] * len(cols)
    mu = fit[:na]
    sigma = math.sqrt(max(fit[-1], 0.0)) if margin_binds else 0.0
    u = [sigma * float(c) for c in v] if margin_binds else []
    g_scale = p.g_scale
    if _NATIVE and _native is not None and n <= 4 and len(bl) <= 8:
        # the same Newton loop compiled (_kkt_newton.c): the same operations, the same bits
        code, x_l, mu_l, u_l, steps_l, ys_l, off = _native.newton(
            h=hl, g=gl, ws=wl, bs=bl, senses=sl, free_idx=fl, active_idx=al, margin=m, scale_d=scale_d,
            g_scale=g_scale, margin_binds=margin_binds, x=x, mu=mu, u=u, damped=damped,
            max_steps=_MAX_DAMPED_STEPS if damped else _MAX_STEPS, quadratic_by=_QUADRATIC_BY,
            quadratic_left=_QUADRATIC_LEFT, tolerance=_TOLERANCE, least_damping=_LEAST_DAMPING,
        )  # fmt: skip
        if code == 1:
            return np.array(x_l), np.array(mu_l), np.array(u_l), steps_l, np.array(ys_l)
        if off and diverged is not None:
            diverged[0] = True
        return None

    def state(x, mu, u):
        """The scaled KKT residual at (x, mu, u) and what its Jacobian needs; None where
        D + H is not positive definite or the residual not finite."""
        chol = cholesky(hl, x)
        if chol is None:
            return None
        inv = chol_inverse(chol)
        ys = [[dot(r, wj) for r in inv] for wj in wl]
        r = [0.0] * size
        u_scale = scale_d * max(max(map(abs, u)), 1e-300) if margin_binds else 1.0
        if na == 1:  # (one bound: the sum over bounds is 0.0 + its one term, as sum() has it)
            mu_s, y0 = mu[0] * sl[al[0]], ys[al[0]]
            for a, i in enumerate(fl):
                stat = gl[i] - (0.0 + mu_s * y0[i] ** 2)
                if margin_binds:
                    stat -= u[i] * u[i]
                r[a] = stat / g_scale
        else:
            for a, i in enumerate(fl):
                stat = gl[i] - sum(mu[c] * sl[j] * ys[j][i] ** 2 for c, j in enumerate(al))
                if margin_binds:
                    stat -= u[i] * u[i]
                r[a] = stat / g_scale
        for c, j in enumerate(al):
            r[nf + c] = dot(wl[j], ys[j]) / bl[j] - 1.0
        if margin_binds:
            for row in range(n):
                r[nf + na + row] = (dot(hl[row], u) + (x[row] - m) * u[row]) / u_scale
        if not all(map(math.isfinite, r)):
            return None
        return r, inv, ys, u_scale

    def jacobian(x, mu, u, inv, ys, *, u_scale):
        """The KKT residual's Jacobian at (x, mu, u)."""
        jac = [[0.0] * size for _ in range(size)]
        for a, i in enumerate(fl):  # stationarity rows (scaled by 1/g_scale)
            row, inv_i = jac[a], inv[i]
            if na == 1:  # (as the sum below: 0.0 + its one term, the same product's order)
                j = al[0]
                y_j = ys[j]
                lead = 2.0 * mu[0] * sl[j] * y_j[i]
                for b, k in enumerate(fl):
                    row[b] = (0.0 + lead * y_j[k]) * (inv_i[k] / g_scale)
            else:
                for b, k in enumerate(fl):  # d(y_ji^2)/dD_k = -2 y_ji inv_ik y_jk
                    row[b] = sum(2.0 * mu[c] * sl[j] * ys[j][i] * ys[j][k] for c, j in enumerate(al))
                    row[b] *= inv_i[k] / g_scale
            for c, j in enumerate(al):
                row[nf + c] = -sl[j] * ys[j][i] ** 2 / g_scale
            if margin_binds:
                row[nf + na + i] = -2.0 * u[i] / g_scale
        for c, j in enumerate(al):  # d phi_j / dD_k = -y_jk^2
            row = jac[nf + c]
            for b, k in enumerate(fl):
                row[b] = -(ys[j][k] ** 2) / bl[j]
        if margin_binds:  # (D + H - m I) u: d/dD_k = e_k u_k, d/du = D + H - m I
            for rr in range(n):
                row, hr = jac[nf + na + rr], hl[rr]
                for k in range(n):
                    row[nf + na + k] = (hr[k] + ((x[rr] - m) if k == rr else 0.0)) / u_scale
            for b, k in enumerate(fl):
                jac[nf + na + k][b] = u[k] / u_scale
        return jac

    if _WRITTEN_OUT and n == 4 and margin_binds and na <= 1:
        # every finish of the planner's (4 joints, the margin binding, at most one bound): the
        # same residual and Jacobian written out, the same bits
        state = _state4(hl, gl, wl, bl, sl, fl=fl, al=al, m=m, scale_d=scale_d, g_scale=g_scale)
        jacobian = _jacobian4(hl, sl, bl, fl=fl, al=al, m=m, g_scale=g_scale)

    try:
        now = state(x, mu, u)
    except OverflowError:
        return None
    if now is None:
        return None
    steps = 0
    full = 0  # whole steps since the last shortened one (damped)
    last = math.inf
    first = max(map(abs, now[0]))
    for _ in range(_MAX_DAMPED_STEPS if damped else _MAX_STEPS):
        r, inv, ys, u_scale = now
        size_r = max(map(abs, r))
        if size_r <= _TOLERANCE or (size_r <= 1e2 * _TOLERANCE and size_r >= 0.5 * last):
            return np.array(x), np.array(mu), np.array(u), steps, np.array(ys)  # (or stalled)
        if (full if damped else steps) >= _QUADRATIC_BY and size_r > _QUADRATIC_LEFT:
            if diverged is not None:  # (whole steps that ended above where they began)
                diverged[0] = size_r > first
            return None  # not converging quadratically: the active set or the start is off
        last = size_r
        delta = gauss_solve(jacobian(x, mu, u, inv, ys, u_scale=u_scale), [-v for v in r])
        if delta is None:
            return None
        steps += 1
        alpha = 1.0
        while True:
            x_t = x[:]
            for b, k in enumerate(fl):
                x_t[k] += alpha * delta[b]
            mu_t = [a + alpha * b for a, b in zip(mu, delta[nf : nf + na], strict=True)]
            u_t = [a + alpha * b for a, b in zip(u, delta[nf + na :], strict=True)] if margin_binds else u
            try:
                trial = state(x_t, mu_t, u_t)
            except OverflowError:
                trial = None
            if not damped:
                if trial is None:  # a full step out of the stable set: too far off
                    if diverged is not None:
                        diverged[0] = True
                    return None
                break
            # damped: the step shortened until the residual falls (its largest entry)
            if trial is not None and max(map(abs, trial[0])) <= (1.0 - 1e-4 * alpha) * size_r:
                break
            alpha *= 0.5
            if alpha < _LEAST_DAMPING:
                return None
        full = full + 1 if alpha == 1.0 else 0
        x, mu, u, now = x_t, mu_t, u_t, trial
    return None


def _state4(hl, gl, wl, bl, sl, *, fl, al, m: float, scale_d: float, g_scale: float):
    """:func:`_newton`'s residual (its ``state``) at 4 joints, the margin binding and at most
    one bound (``al``), written out: the same floating-point operations in the same order as
    the loops, so the same bits (tests/test_kkt_finish.py holds it to them). The arguments are
    _newton's, as floats: H [N m/rad], g, the bounds' w [m/rad], b [m/N] and senses, the free
    joints ``fl``, the margin m [N m/rad], the scales of D [N m/rad] and of g."""
    (h00, h01, h02, h03), (h10, h11, h12, h13), (h20, h21, h22, h23), (h30, h31, h32, h33) = hl
    one = bool(al)
    j = al[0] if one else 0
    s_j, b_j = (sl[j], bl[j]) if one else (0.0, 1.0)  # (unread without a binding bound)
    w0, w1, w2, w3 = wl[j] if one else (0.0, 0.0, 0.0, 0.0)
    g_f = [gl[i] for i in fl]
    isfinite = math.isfinite

    def state(x, mu, u):
        chol = cholesky4(hl, x)
        if chol is None:
            return None
        inv = chol_inverse4(chol)
        (i00, i01, i02, i03), (i10, i11, i12, i13), (i20, i21, i22, i23), (i30, i31, i32, i33) = inv
        ys = [
            [
                0.0 + i00 * a0 + i01 * a1 + i02 * a2 + i03 * a3,
                0.0 + i10 * a0 + i11 * a1 + i12 * a2 + i13 * a3,
                0.0 + i20 * a0 + i21 * a1 + i22 * a2 + i23 * a3,
                0.0 + i30 * a0 + i31 * a1 + i32 * a2 + i33 * a3,
            ]
            for a0, a1, a2, a3 in wl
        ]
        u0, u1, u2, u3 = u
        u_scale = scale_d * max(max(abs(u0), abs(u1), abs(u2), abs(u3)), 1e-300)
        if one:  # (the sum over one bound: 0.0 + its one term, as the loop's sum() has it)
            y = ys[j]
            mu_s = mu[0] * s_j
            r = [(g - (0.0 + mu_s * y[i] ** 2) - u[i] * u[i]) / g_scale for g, i in zip(g_f, fl, strict=True)]
            r.append((0.0 + w0 * y[0] + w1 * y[1] + w2 * y[2] + w3 * y[3]) / b_j - 1.0)
        else:  # (no bound: the loop's empty sum, the integer 0)
            r = [(g - 0 - u[i] * u[i]) / g_scale for g, i in zip(g_f, fl, strict=True)]
        x0, x1, x2, x3 = x
        r.append((0.0 + h00 * u0 + h01 * u1 + h02 * u2 + h03 * u3 + (x0 - m) * u0) / u_scale)
        r.append((0.0 + h10 * u0 + h11 * u1 + h12 * u2 + h13 * u3 + (x1 - m) * u1) / u_scale)
        r.append((0.0 + h20 * u0 + h21 * u1 + h22 * u2 + h23 * u3 + (x2 - m) * u2) / u_scale)
        r.append((0.0 + h30 * u0 + h31 * u1 + h32 * u2 + h33 * u3 + (x3 - m) * u3) / u_scale)
        if not all(map(isfinite, r)):
            return None
        return r, inv, ys, u_scale

    return state


def _jacobian4(hl, sl, bl, *, fl, al, m: float, g_scale: float):
    """:func:`_newton`'s Jacobian of the residual :func:`_state4` gives, written out as it is
    (4 joints, the margin binding, at most one bound): the loops' floating-point operations in
    the same order, so the same bits; the rows of the free joints' stationarity, the bound's
    phi = b, then (D + H - m I) u = 0 (the unknowns: D on ``fl``, mu, u)."""
    one = bool(al)
    j = al[0] if one else 0
    s_j, b_j = (sl[j], bl[j]) if one else (0.0, 1.0)  # (unread without a binding bound)
    neg_s = -s_j
    # (D + H - m I)'s entries off its diagonal, as the loop adds them: H's + 0.0
    off = [[x + 0.0 for x in row] for row in hl]
    mu_zero = [0.0] if one else []
    pos = [fl.index(rr) if rr in fl else -1 for rr in range(4)]  # each joint's column among the free ones
    zeros = [0.0] * len(fl)

    def jacobian(x, mu, u, inv, ys, *, u_scale):
        rows = []
        if one:
            y = ys[j]
            y_f = [y[k] for k in fl]
            lead0 = 2.0 * mu[0] * s_j
            for i in fl:
                lead, inv_i = lead0 * y[i], inv[i]
                row = [(0.0 + lead * yk) * (inv_i[k] / g_scale) for yk, k in zip(y_f, fl, strict=True)]
                row.append(neg_s * y[i] ** 2 / g_scale)
                tail = [0.0, 0.0, 0.0, 0.0]
                tail[i] = -2.0 * u[i] / g_scale
                rows.append(row + tail)
            rows.append([-(yk**2) / b_j for yk in y_f] + [0.0, 0.0, 0.0, 0.0, 0.0])
        else:  # (no bound: the loop's empty sum, the integer 0, times inv_ik / g_scale)
            for i in fl:
                inv_i = inv[i]
                row = [0 * (inv_i[k] / g_scale) for k in fl]
                tail = [0.0, 0.0, 0.0, 0.0]
                tail[i] = -2.0 * u[i] / g_scale
                rows.append(row + tail)
        for rr in range(4):
            front = zeros[:]
            if pos[rr] >= 0:
                front[pos[rr]] = u[rr] / u_scale
            block = [v / u_scale for v in off[rr]]
            block[rr] = (hl[rr][rr] + (x[rr] - m)) / u_scale
            rows.append(front + mu_zero + block)
        return rows

    return jacobian


def _second_order(p: _Problem, y, dh, *, eig, vec, mu, u, a_idx, f_idx, margin_binds: bool) -> bool:
    """Whether the Lagrangian's Hessian is positive semi-definite on the tangent space of the
    binding constraints (the free joints): a local minimum, not a saddle of the KKT system.
    phi_j'' = 2 (y_j y_j^T o (D + H)^-1); lambda_min'' = 2 sum_k (v o v_k)(v o v_k)^T /
    (lambda_min - lambda_k), the margin's multiplier |u|^2."""
    if f_idx.size == 0:
        return True
    inv = np.linalg.inv(dh)
    hess = np.zeros_like(dh)
    for mu_j, j in zip(mu, a_idx, strict=True):
        hess += 2.0 * mu_j * p.s[j] * np.outer(y[j], y[j]) * inv
    rows = [y[j] ** 2 for j in a_idx]
    if margin_binds:
        v = vec[:, 0]
        weight = float(u @ u)
        for k in range(1, dh.shape[0]):
            q = v * vec[:, k]
            hess += 2.0 * weight * np.outer(q, q) / (eig[k] - eig[0])
        rows.append(v**2)
    hess = hess[np.ix_(f_idx, f_idx)]
    _, sv, vt = np.linalg.svd(np.array(rows)[:, f_idx])
    rank = int(np.sum(sv > 1e-12 * (sv[0] if sv.size else 1.0)))
    z = vt[rank:].T
    if z.shape[1] == 0:
        return True
    reduced = z.T @ hess @ z
    return bool(np.linalg.eigvalsh(reduced)[0] >= -1e-9 * max(float(np.max(np.abs(hess))), 1e-300))
