"""The reaching barrier's written-out pieces (:mod:`exoserve.planning.stability_margin`, issue 28's
CPU tail).

* ``_reach_terms4``, ``_dot4`` and ``_log_diag4`` (the barrier's gradient and Hessian, its
  objective and its log-determinant at n = 4) give the loops' floats bit for bit, so the barrier
  takes the same path: its line search and stopping rules compare floats.
* ``_onto_level`` (Newton's method along the segment, for the answer's last move onto phi = b)
  lands where ``_toward``'s bisection does, to rounding, and never past the level."""

from __future__ import annotations

import struct

import numpy as np

from exoserve.planning import stability_margin as sm
from exoserve.planning.small_linalg import chol_inverse, cholesky, floats, phi_factor


def _bits(x) -> object:
    """A float, list or tuple as the bytes of its floats (so -0.0 != 0.0)."""
    if isinstance(x, (list, tuple)):
        return [_bits(v) for v in x]
    if isinstance(x, float):
        return struct.pack("<d", x)
    return x


def _spd(rng: np.random.Generator, scale: float) -> list[list[float]]:
    a = rng.normal(size=(4, 4)) * scale
    return floats(a @ a.T + 0.1 * scale * scale * np.eye(4))


def test_the_written_out_barrier_terms_give_the_loops_bits():
    rng = np.random.default_rng(28)
    for _ in range(500):
        scale = 10.0 ** rng.uniform(-2.0, 2.0)
        inv = chol_inverse(cholesky(_spd(rng, scale)))
        n_inv = chol_inverse(cholesky(_spd(rng, scale)))
        y = floats(rng.normal(size=4) * 10.0 ** rng.uniform(-3.0, 1.0))
        br = float(10.0 ** rng.uniform(-6.0, 1.0))
        assert _bits(sm._reach_terms4(y, inv, n_inv, br)) == _bits(sm._reach_terms(y, inv, n_inv, br))
        a, b = floats(rng.normal(size=4)), floats(rng.normal(size=4) * scale)
        assert _bits(sm._dot4(a, b)) == _bits(sm._dot(a, b))
        chol = cholesky(_spd(rng, scale))
        assert _bits(sm._log_diag4(chol)) == _bits(sm._log_diag(chol))


def test_newton_onto_the_level_lands_where_the_bisection_does_and_never_past_it():
    """Random segments from a plan softer than b to a stiffer one (phi decreasing along it):
    phi >= b at Newton's point and within 1e-12 of b (relative), as at the bisection's; the
    two points within 1e-9 of the segment of each other (where phi is flat along it, a point
    1e-12 of the segment off is on the level to rounding too)."""
    rng = np.random.default_rng(29)
    checked = 0
    for _ in range(400):
        a = rng.normal(size=(4, 4))
        h = 0.5 * (a + a.T) * rng.uniform(0.0, 3.0)
        lo_eig = float(np.linalg.eigvalsh(h)[0])
        soft = np.full(4, max(0.0, -lo_eig)) + rng.uniform(0.05, 2.0, 4)
        stiff = soft + rng.uniform(0.0, 50.0, 4)
        w = rng.normal(size=4)
        p_soft = phi_factor(floats(soft), floats(h), floats(w))[0]
        p_stiff = phi_factor(floats(stiff), floats(h), floats(w))[0]
        if not p_soft > p_stiff * (1.0 + 1e-6):
            continue
        b = p_stiff + float(rng.uniform(1e-6, 1.0)) * (p_soft - p_stiff)
        bis = np.array(sm._toward(soft, stiff, h, w, b))
        new = np.array(sm._onto_level(soft, stiff, h, w, b))
        span = float(np.max(np.abs(stiff - soft)))
        assert float(np.max(np.abs(new - bis))) <= 1e-9 * span, (bis, new)
        phi = phi_factor(floats(new), floats(h), floats(w))[0]
        phi_bis = phi_factor(floats(bis), floats(h), floats(w))[0]
        assert phi >= b
        assert phi <= b * (1.0 + 1e-12), (phi / b - 1.0, phi_bis / b - 1.0)
        checked += 1
    assert checked >= 300
