"""The 4-joint kernels written out are the loops to the bit; the closed-form least eigenvalue
is LAPACK's to rounding (issue 28: smooth's least change).

The least change (:mod:`exoserve.planning.least_change`) spends its time in these kernels on
4 x 4 matrices; written out they are 3-6 times quicker than the loops of
:mod:`exoserve.planning.small_linalg`, and give the same floats, so the solves take the same
paths (every give-up rule compares floats)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from exoserve.planning import small_linalg as sl


def _bits(x) -> object:
    """A float, list or tuple as the bytes of its floats (so -0.0 != 0.0 and NaN == NaN)."""
    if isinstance(x, (list, tuple)):
        return [_bits(v) for v in x]
    if isinstance(x, float):
        return struct.pack("<d", x)
    return x


def _stiffness_cases(rng: np.random.Generator, count: int):
    """(d [N m/rad], H [N m/rad], w [m/rad]) over many scales: a coupling H that is zero (the
    joints model), sparse or dense and indefinite, entries of w that are zero, and points where
    D + H is not positive definite."""
    for t in range(count):
        a = rng.normal(size=(4, 4)) * 10.0 ** rng.uniform(-2.0, 2.0)
        h = 0.5 * (a + a.T)
        if t % 4 == 0:
            h = np.zeros((4, 4))
        elif t % 7 == 0:
            h[0, 1] = h[1, 0] = 0.0
        d = np.abs(rng.normal(size=4)) * 10.0 ** rng.uniform(-1.0, 2.0)
        w = rng.normal(size=4)
        if t % 11 == 0:
            w[2] = 0.0
        yield d.tolist(), h.tolist(), w.tolist()


def test_the_written_out_4_joint_kernels_are_the_loops_to_the_bit():
    rng = np.random.default_rng(2810)
    factored = unstable = 0
    for d, h, w in _stiffness_cases(rng, 20_000):
        phi, chol = sl.phi_factor(d, h, w)
        assert _bits(sl.phi_factor4(d, h, w)) == _bits((phi, chol))
        assert _bits(sl.cholesky4(h, d)) == _bits(sl.cholesky(h, d))
        assert _bits(sl.phi_floats4(d, h, w)) == _bits(sl.phi_floats(d, h, w))
        if chol is None:
            unstable += 1
            continue
        factored += 1
        assert _bits(sl.chol_solve4(chol, w)) == _bits(sl.chol_solve(chol, w))
        assert _bits(sl.chol_inverse4(chol)) == _bits(sl.chol_inverse(chol))
        gram = (np.array(chol) @ np.array(chol).T).tolist()
        assert _bits(sl.cholesky4(gram)) == _bits(sl.cholesky(gram))
    assert factored > 5_000 and unstable > 1_000, (factored, unstable)


@pytest.mark.parametrize("size", [1, 2, 3])
def test_the_least_eigenvalue_in_closed_form_is_lapacks(size):
    rng = np.random.default_rng(2812 + size)
    for t in range(5_000):
        a = rng.normal(size=(size, size)) * 10.0 ** rng.uniform(-3.0, 3.0)
        a = 0.5 * (a + a.T)
        if t % 10 == 0:
            a = np.diag(np.diag(a))
        elif t % 13 == 0 and size == 3:  # three eigenvalues nearly equal
            a = np.eye(3) * a[0, 0] + 1e-9 * abs(a[0, 0]) * a
        expected = float(np.linalg.eigvalsh(a)[0])
        assert abs(sl.lowest_eigenvalue(a.tolist()) - expected) <= 1e-13 * float(np.abs(a).max())
