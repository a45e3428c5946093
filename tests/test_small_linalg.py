"""The plain-float linear algebra written out for 4 x 4 matrices gives the general loops' numbers
bit for bit (issue 28: the reaching barrier's factorisations, ~60 % of its CPU time, were the
general loops' bookkeeping more than their arithmetic)."""

from __future__ import annotations

import numpy as np

from exoserve.planning import small_linalg as sl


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
        assert sl.fast_cholesky(m) == sl.cholesky(m)
        chol = sl.cholesky(m, diag)
        assert sl.fast_cholesky(m, diag) == chol
        assert sl.fast_phi_factor(diag, m, w) == sl.phi_factor(diag, m, w)
        if chol is None:
            refused += 1
            continue
        factored += 1
        assert sl.fast_chol_solve(chol, w) == sl.chol_solve(chol, w)
        assert sl.fast_chol_inverse(chol) == sl.chol_inverse(chol)
    assert factored > 1500 and refused > 500, (factored, refused)


def test_the_written_out_factorisations_fall_back_to_the_general_ones_at_other_sizes():
    rng = np.random.default_rng(10)
    for n in (1, 2, 3, 5, 6):
        a = rng.normal(size=(n, n))
        m, w, d = (a @ a.T + n * np.eye(n)).tolist(), rng.normal(size=n).tolist(), [0.5] * n
        chol = sl.cholesky(m, d)
        assert sl.fast_cholesky(m, d) == chol
        assert sl.fast_chol_solve(chol, w) == sl.chol_solve(chol, w)
        assert sl.fast_chol_inverse(chol) == sl.chol_inverse(chol)
        assert sl.fast_phi_factor(d, m, w) == sl.phi_factor(d, m, w)
        np.testing.assert_allclose(
            np.array(sl.fast_chol_inverse(chol)), np.linalg.inv(np.array(m) + 0.5 * np.eye(n))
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


def test_the_quicker_gaussian_elimination_gives_gauss_solves_numbers_bit_for_bit():
    """gauss_solve (its pivot found by a plain loop) against the max()-pivot version, on random
    systems of 1-9 unknowns over ten decades, with repeated columns (singular), zero rows, ties
    for the pivot and NaN entries."""
    rng = np.random.default_rng(11)
    solved = refused = 0
    for k in range(4000):
        n = int(rng.integers(1, 10))
        a = rng.normal(size=(n, n)) * 10 ** rng.uniform(-5, 5, size=(n, 1))
        if k % 5 == 0:
            a[:, 0] = a[:, -1]
        if k % 7 == 0:
            a[int(rng.integers(n)), :] = 0.0
        if k % 11 == 0:
            a[int(rng.integers(n)), 0] = np.nan
        if k % 13 == 0:
            a[:, 0] = np.round(a[:, 0])  # (ties for the first pivot)
        rhs = rng.normal(size=n).tolist()
        want, got = _gauss_solve_max_pivot(a.tolist(), rhs), sl.gauss_solve(a.tolist(), rhs)
        if want is None:
            assert got is None
            refused += 1
            continue
        assert got is not None
        np.testing.assert_array_equal(np.array(got), np.array(want))  # (NaN where both are)
        solved += 1
    assert solved > 2000 and refused > 300, (solved, refused)
