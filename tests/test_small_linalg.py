"""The plain-float linear algebra of :mod:`exoserve.planning.small_linalg` (issue 28's CPU tail).

* The 4 x 4 kernels written out (``cholesky4``, ``chol_solve4``, ``chol_inverse4``,
  ``phi_factor4``, ``phi_floats4``), which ``cholesky``, ``chol_solve``, ``chol_inverse``,
  ``phi_factor`` and ``phi_floats`` use at n = 4, give the general loops' floats bit for bit
  (``_cholesky_loop`` and kin, the oracle), so the solves that call them (least change, the
  reaching barrier, the KKT finish) take the same paths: every give-up rule compares floats. Written out
  they are 3-7 times quicker in CPython, where the loops' bookkeeping cost more than their
  arithmetic.
* ``gauss_solve``'s pivot search by a plain loop gives the max()-pivot version's numbers.
* The closed-form least eigenvalue is LAPACK's to rounding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exoserve.planning import small_linalg as sl
from tests.bits import bits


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
        phi, chol = sl._phi_factor_loop(d, h, w)
        assert bits(sl.phi_factor4(d, h, w)) == bits((phi, chol))
        assert bits(sl.cholesky4(h, d)) == bits(sl._cholesky_loop(h, d))
        assert bits(sl.phi_floats4(d, h, w)) == bits(sl._phi_floats_loop(d, h, w))
        if chol is None:
            unstable += 1
            continue
        factored += 1
        assert bits(sl.chol_solve4(chol, w)) == bits(sl._chol_solve_loop(chol, w))
        assert bits(sl.chol_inverse4(chol)) == bits(sl._chol_inverse_loop(chol))
        gram = (np.array(chol) @ np.array(chol).T).tolist()
        assert bits(sl.cholesky4(gram)) == bits(sl._cholesky_loop(gram))
    assert factored > 5_000 and unstable > 1_000, (factored, unstable)


@pytest.mark.parametrize("n", [2, 3])
def test_the_written_out_2_and_3_factorisations_and_solves_are_the_loops_to_the_bit(n):
    """cholesky3, chol_solve3 and their 2 x 2 kin (least change's reduced Hessians on four and
    three free joints) against the loops: positive definite, indefinite and nearly singular
    matrices over twelve decades, with and without a diagonal to add, signed zeros among the
    entries."""
    factor, solve = (sl.cholesky3, sl.chol_solve3) if n == 3 else (sl.cholesky2, sl.chol_solve2)
    rng = np.random.default_rng(2816 + n)
    factored = refused = 0
    for t in range(20_000):
        a = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-6.0, 6.0)
        m = a @ a.T if t % 3 else a + a.T
        if t % 17 == 0:
            m[0, 1] = m[1, 0] = -0.0
        if t % 19 == 0:  # nearly singular
            m = m + (1e-12 - np.linalg.eigvalsh(m)[0]) * np.eye(n)
        diag = (np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(-6.0, 6.0)).tolist() if t % 2 else None
        m_l = m.tolist()
        chol = sl._cholesky_loop(m_l, diag)
        assert bits(factor(m_l, diag)) == bits(chol)
        assert bits(sl.cholesky(m_l, diag)) == bits(chol)
        if chol is None:
            refused += 1
            continue
        factored += 1
        rhs = np.where(rng.random(n) < 0.2, -0.0, rng.normal(size=n)).tolist()
        assert bits(solve(chol, rhs)) == bits(sl._chol_solve_loop(chol, rhs))
        assert bits(sl.chol_solve(chol, rhs)) == bits(sl._chol_solve_loop(chol, rhs))
    assert factored > 10_000 and refused > 2_000, (factored, refused)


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


def _matrices(count: int, seed: int):
    """Random symmetric 4 x 4 matrices over twelve decades (two in three positive definite with
    a diagonal >= 0 to add, the rest indefinite with any diagonal), right-hand sides."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        a = rng.normal(size=(4, 4)) * 10 ** rng.uniform(-3, 3)
        m = a @ a.T if k % 3 else a + a.T
        diag = rng.normal(size=4) * 10 ** rng.uniform(-3, 3)
        diag = np.abs(diag) if k % 3 else diag
        yield m.tolist(), diag.tolist(), rng.normal(size=4).tolist()


def test_the_written_out_factorisations_give_the_general_loops_numbers_bit_for_bit():
    factored = refused = 0
    for m, diag, w in _matrices(3000, 9):
        assert sl.cholesky(m) == sl._cholesky_loop(m)
        chol = sl._cholesky_loop(m, diag)
        assert sl.cholesky(m, diag) == chol
        assert sl.phi_factor(diag, m, w) == sl._phi_factor_loop(diag, m, w)
        if chol is None:
            refused += 1
            continue
        factored += 1
        assert sl.chol_solve(chol, w) == sl._chol_solve_loop(chol, w)
        assert sl.chol_inverse(chol) == sl._chol_inverse_loop(chol)
    assert factored > 1500 and refused > 500, (factored, refused)


def test_the_written_out_factorisations_fall_back_to_the_general_ones_at_other_sizes():
    rng = np.random.default_rng(10)
    for n in (1, 2, 3, 5, 6):
        a = rng.normal(size=(n, n))
        m, w, d = (a @ a.T + n * np.eye(n)).tolist(), rng.normal(size=n).tolist(), [0.5] * n
        chol = sl._cholesky_loop(m, d)
        assert sl.cholesky(m, d) == chol
        assert sl.chol_solve(chol, w) == sl._chol_solve_loop(chol, w)
        assert sl.chol_inverse(chol) == sl._chol_inverse_loop(chol)
        assert sl.phi_factor(d, m, w) == sl._phi_factor_loop(d, m, w)
        assert sl.phi_floats(d, m, w) == sl._phi_floats_loop(d, m, w)
        np.testing.assert_allclose(
            np.array(sl.chol_inverse(chol)), np.linalg.inv(np.array(m) + 0.5 * np.eye(n))
        )


def _gauss_solve_max_pivot(a: list[list[float]], rhs: list[float]) -> list[float] | None:
    """gauss_solve as it was before its pivot search became a plain loop: the pivot by max()
    with a key function (the reference the loop must match, bit for bit)."""
    n = len(rhs)
    m = [row[:] + [r] for row, r in zip(a, rhs, strict=True)]
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(m[i][k]))
        if m[p][k] == 0.0 or not np.isfinite(m[p][k]):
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


def _systems(count: int, seed: int, most: int = 5):
    """Random systems of 1 to ``most`` unknowns over ten decades: repeated columns (singular), zero rows
    and scattered zero entries, ties for the pivot (rounded columns, integer matrices), NaN
    entries and zero right-hand sides."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        n = int(rng.integers(1, most + 1))
        a = rng.normal(size=(n, n)) * 10 ** rng.uniform(-5, 5, size=(n, 1))
        if k % 5 == 0:
            a[:, 0] = a[:, -1]
        if k % 7 == 0:
            a[int(rng.integers(n)), :] = 0.0
        if k % 13 == 0:
            a[:, 0] = np.round(a[:, 0])
        if k % 17 == 0:
            a[int(rng.integers(n)), int(rng.integers(n))] = np.nan
        if k % 19 == 0:
            a = np.round(a)
        if k % 23 == 0:
            a[rng.random((n, n)) < 0.4] = 0.0
        rhs = rng.normal(size=n)
        if k % 29 == 0:
            rhs[rng.random(n) < 0.5] = 0.0
        yield a.tolist(), rhs.tolist()


def test_the_quicker_gaussian_elimination_gives_gauss_solves_numbers_bit_for_bit():
    """gauss_solve (its pivot found by a plain loop) against the max()-pivot version, on random
    systems of 1-9 unknowns over ten decades, with repeated columns (singular), zero rows, ties
    for the pivot and NaN entries."""
    solved = refused = 0
    for a, rhs in _systems(4000, 11, most=9):
        want, got = _gauss_solve_max_pivot(a, rhs), sl.gauss_solve(a, rhs)
        if want is None:
            assert got is None
            refused += 1
            continue
        assert got is not None
        np.testing.assert_array_equal(np.array(got), np.array(want))  # (NaN where both are)
        solved += 1
    assert solved > 2000 and refused > 300, (solved, refused)


def test_the_written_out_gaussian_elimination_is_solve_smalls_to_the_bit():
    """solve_small4 (written out at 1-4 unknowns, the box QP's and the geodesic acceleration's
    solves in the matrix fit) gives solve_small's floats bit for bit, None where it does, and is
    solve_small itself at 5 unknowns."""
    solved, refused = {}, {}
    for a, rhs in _systems(60_000, 2811):
        want = sl.solve_small(a, rhs)
        assert bits(sl.solve_small4(a, rhs)) == bits(want)
        counts = refused if want is None else solved
        counts[len(rhs)] = counts.get(len(rhs), 0) + 1
    assert all(solved[n] > 5_000 and refused[n] > 1_000 for n in range(1, 6)), (solved, refused)


def test_the_written_out_dot_products_are_sum_map_mul_to_the_bit():
    """dots and rows_dot_rows (written out at n = 4) against sum(map(mul, a, b)), the loops they
    replace in the matrix fit: signed zeros (0.0 + -0.0 is 0.0, as sum's start 0 gives), NaN and
    values over twenty decades, at n = 1-6."""
    import operator

    rng = np.random.default_rng(2813)
    for _ in range(3000):
        n = int(rng.integers(1, 7))
        a = rng.normal(size=(3, n)) * 10 ** rng.uniform(-10, 10, size=(3, n))
        b = rng.normal(size=(4, n)) * 10 ** rng.uniform(-10, 10, size=(4, n))
        a[rng.random((3, n)) < 0.2] = -0.0
        b[rng.random((4, n)) < 0.2] = 0.0
        a[rng.random((3, n)) < 0.02] = np.nan
        al, bl = a.tolist(), b.tolist()
        want = [[sum(map(operator.mul, x, y)) for y in bl] for x in al]
        assert bits(sl.rows_dot_rows(al, bl)) == bits(want)
        pairs = [(x, y) for x in al for y in bl]
        assert bits(sl.dots(pairs, n)) == bits([w for row in want for w in row])


def test_the_written_out_gauss_solve_is_gauss_solves_to_the_bit():
    """gauss_solve4 (written out at 1-4 unknowns, the smooth min_stiffness barrier's Newton
    steps) gives gauss_solve's floats bit for bit (signed zeros and NaN included), None where it
    does (a zero or NaN pivot), and is gauss_solve itself at 5 unknowns."""
    solved, refused = {}, {}
    for k, (a, rhs) in enumerate(_systems(60_000, 2917)):
        if k % 31 == 0:  # signed zeros and infinities
            a = [[-0.0 if x == 0.0 else x for x in row] for row in a]
            rhs = [-0.0 if x == 0.0 else x for x in rhs]
            a[0][-1] = -math.inf if k % 62 == 0 else a[0][-1]
        want = sl.gauss_solve(a, rhs)
        assert bits(sl.gauss_solve4(a, rhs)) == bits(want)
        counts = refused if want is None else solved
        counts[len(rhs)] = counts.get(len(rhs), 0) + 1
    assert all(solved[n] > 5_000 and refused[n] > 1_000 for n in range(1, 6)), (solved, refused)
