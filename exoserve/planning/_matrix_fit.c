/* The full model's matrix match, compiled (exoserve.planning.matrix.solve_full's loop).
 *
 * Gauss-Newton, Levenberg-Marquardt damped, on the weighted compliance entries of
 * Bc = J (H + D)^-1 J^T in the joint compliances s = 1/D: each step the box QP of the damped
 * normal equations (box_qp_floats: a quick active set, then the primal active-set method; the
 * enumeration of every face, which is NumPy's, is called back), past the first steps of a
 * crawling match the geodesic acceleration (_curvature, _acceleration), a backtracking line
 * search along s + alpha step + alpha^2 acc / 2 clipped into the box, the damping's updates and
 * the stopping rules: the Python loop's floating-point operations in the same order (its
 * written-out kernels are the loops' floats; -ffp-contract=off), so the same iterates, bit for
 * bit (tests/test_matrix_fit_native.py). The Python function keeps the start, the choice of the
 * answer among the iterates and the status, and stays the reference: it runs its own loop where
 * this module was not built, with matrix._NATIVE False, and at more than 4 joints.
 *
 * Units as in matrix.py: D, its box lo and hi, H [N m/rad]; s and its box [rad/(N m)]; J [m/rad];
 * the entries' weights wn [N/m] and targets tn (unit-free: the target's compliance scaled by its
 * norm).
 *
 * fit(h, jac, wn, tn, lo, hi, s_lo, s_hi, d, max_iterations, every_face, lin_alg_error, check,
 *     timed_out, stall, geodesic, geodesic_after)
 *   -> (code, iterations, path)   code 0 ended, 2 timed out at the path's last D; path: the
 *   iterates as (D, residual (6,), Bc's entries (6,) in _TRIU's order), the start first
 */
#include "_small_linalg.h"

static const int TRIU[6][2] = {{0, 0}, {1, 1}, {2, 2}, {0, 1}, {0, 2}, {1, 2}};

typedef struct {
    int n;
    double h[NMAX][NMAX], j[3][NMAX], wn[6], tn[6], lo[NMAX], hi[NMAX], s_lo[NMAX], s_hi[NMAX];
} Fit;

typedef struct {
    double f, r[6], g[3][NMAX], w[NMAX][NMAX], bc[6];
} Eval;

static inline double dot0(int n, const double *a, const double *b) {
    double s = 0.0;
    for (int i = 0; i < n; i++) s = s + a[i] * b[i];
    return s;
}

/* At D: the squared residual, the residual, G = J M^-1, M^-1 and Bc's entries (evaluate());
 * 0 where M = H + D is not positive definite. */
static int evaluate(const Fit *F, const double *d, Eval *E) {
    const int n = F->n;
    double chol[NMAX][NMAX];
    if (!cholesky(n, (double (*)[NMAX])F->h, d, chol)) return 0;
    chol_inverse(n, chol, E->w);
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < n; c++) E->g[r][c] = dot0(n, F->j[r], E->w[c]);
    for (int k = 0; k < 6; k++) E->bc[k] = dot0(n, E->g[TRIU[k][0]], F->j[TRIU[k][1]]);
    for (int k = 0; k < 6; k++) E->r[k] = F->wn[k] * E->bc[k] - F->tn[k];
    double f = 0.0;
    for (int k = 0; k < 6; k++) f = f + E->r[k] * E->r[k];
    E->f = f;
    return 1;
}

/* The residual's Jacobian in s (6 x n): w_k g_ri g_ci D_i^2. */
static void jacobian(const Fit *F, const Eval *E, const double *d, double a[6][NMAX]) {
    for (int k = 0; k < 6; k++)
        for (int i = 0; i < F->n; i++)
            a[k][i] = F->wn[k] * E->g[TRIU[k][0]][i] * E->g[TRIU[k][1]][i] * (d[i] * d[i]);
}

/* matrix._times: A^T r, each entry summed over the rows in order from 0.0. */
static void times(int n, double a[6][NMAX], const double *r, double *out) {
    for (int i = 0; i < n; i++) out[i] = 0.0;
    for (int k = 0; k < 6; k++)
        for (int i = 0; i < n; i++) out[i] = out[i] + a[k][i] * r[k];
}

/* matrix._normal: A^T A. */
static void normal(int n, double a[6][NMAX], double out[][NMAX]) {
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) out[i][j] = 0.0;
    for (int k = 0; k < 6; k++)
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) out[i][j] = out[i][j] + a[k][i] * a[k][j];
}

/* small_linalg.solve_small (and solve_small4, the same floats): Gaussian elimination with
 * partial pivoting (the first of the largest |entry|), the multipliers times the pivot's
 * inverse, the back substitution's sums from 0; 0 where a pivot is exactly zero. */
static int solve_small(int m, double a[][NMAX], const double *rhs, double *x) {
    double aug[NMAX][NMAX + 1];
    for (int i = 0; i < m; i++) {
        for (int j = 0; j < m; j++) aug[i][j] = a[i][j];
        aug[i][m] = rhs[i];
    }
    for (int col = 0; col < m; col++) {
        int piv = col;
        double big = fabs(aug[col][col]);
        for (int r = col + 1; r < m; r++)
            if (fabs(aug[r][col]) > big) {
                piv = r;
                big = fabs(aug[r][col]);
            }
        if (aug[piv][col] == 0.0) return 0;
        if (piv != col)
            for (int k = 0; k <= m; k++) {
                double t = aug[col][k];
                aug[col][k] = aug[piv][k];
                aug[piv][k] = t;
            }
        const double inv = 1.0 / aug[col][col];
        for (int r = col + 1; r < m; r++) {
            const double f = aug[r][col] * inv;
            if (f != 0.0)
                for (int k = col; k <= m; k++) aug[r][k] -= f * aug[col][k];
        }
    }
    for (int r = m - 1; r >= 0; r--) {
        double s = 0.0;
        for (int k = r + 1; k < m; k++) s = s + aug[r][k] * x[k];
        x[r] = (aug[r][m] - s) / aug[r][r];
    }
    return 1;
}

/* The free joints' system of a face: sub[i][j] = m[free_i][free_j]. */
static int solve_on(int n, double m[][NMAX], const int *free, int nf, const double *rhs, double *x) {
    double sub[NMAX][NMAX];
    (void)n;
    for (int a = 0; a < nf; a++)
        for (int b = 0; b < nf; b++) sub[a][b] = m[free[a]][free[b]];
    return solve_small(nf, sub, rhs, x);
}

static void clipped(int n, const double *x, const double *lo, const double *hi, double *out) {
    for (int i = 0; i < n; i++) {
        double v = x[i];
        v = lo[i] > v ? lo[i] : v;
        out[i] = hi[i] < v ? hi[i] : v;
    }
}

static inline double py_max_abs(int n, const double *v) {
    double m = fabs(v[0]);
    for (int i = 1; i < n; i++)
        if (fabs(v[i]) > m) m = fabs(v[i]);
    return m;
}

/* matrix._primal_active_set: 1 with x and held where it ends, 0 otherwise. */
static int primal_active_set(int n, double hl[][NMAX], const double *gl, const double *lo, const double *hi,
                             double g_tol, double *x, int *held) {
    for (int i = 0; i < n; i++) {
        x[i] = py_min(py_max(0.0, lo[i]), hi[i]);
        held[i] = x[i] <= lo[i] ? -1 : (x[i] >= hi[i] ? 1 : 0);
    }
    for (int it = 0; it < 30; it++) {
        int free[NMAX], nf = 0;
        for (int i = 0; i < n; i++)
            if (held[i] == 0) free[nf++] = i;
        double target[NMAX];
        memcpy(target, x, sizeof target);
        if (nf) {
            double rhs[NMAX], sol[NMAX];
            for (int a = 0; a < nf; a++) {
                const int i = free[a];
                double s = 0.0;
                for (int j = 0; j < n; j++)
                    if (held[j] != 0) s = s + hl[i][j] * x[j];
                rhs[a] = -gl[i] - s;
            }
            if (!solve_on(n, hl, free, nf, rhs, sol)) return 0;
            for (int a = 0; a < nf; a++) target[free[a]] = sol[a];
        }
        double alpha = 1.0;
        int block = -1;
        for (int a = 0; a < nf; a++) { /* the ratio test: the first bound the step meets */
            const int i = free[a];
            const double step = target[i] - x[i];
            double al;
            if (step > 0.0 && x[i] + step > hi[i])
                al = (hi[i] - x[i]) / step;
            else if (step < 0.0 && x[i] + step < lo[i])
                al = (lo[i] - x[i]) / step;
            else
                continue;
            if (al < alpha) {
                alpha = al;
                block = i;
            }
        }
        if (block >= 0) {
            for (int i = 0; i < n; i++) x[i] = x[i] + alpha * (target[i] - x[i]);
            x[block] = target[block] > x[block] ? hi[block] : lo[block];
            held[block] = x[block] >= hi[block] ? 1 : -1;
            continue;
        }
        memcpy(x, target, sizeof target);
        double worst = g_tol;
        int which = -1;
        for (int i = 0; i < n; i++)
            if (held[i] != 0) {
                const double wrong = (dot0(n, hl[i], x) + gl[i]) * (double)held[i];
                if (wrong > worst) {
                    worst = wrong;
                    which = i;
                }
            }
        if (which < 0) return 1;
        held[which] = 0;
    }
    return 0;
}

/* matrix.box_qp_floats: the minimiser of 1/2 x^T hess x + g^T x over the box, face updated;
 * 1, 0 where no face's system is regular (Python's LinAlgError), -1 with another exception. */
static int box_qp(int n, double hess[][NMAX], const double *g, const double *lo, const double *hi, int *face,
                  PyObject *every_face, PyObject *lin_alg_error, double *out) {
    double hl[NMAX][NMAX];
    memcpy(hl, hess, sizeof hl);
    double dmax = fabs(hl[0][0]);
    for (int i = 1; i < n; i++)
        if (fabs(hl[i][i]) > dmax) dmax = fabs(hl[i][i]);
    const double ridge = 1e-13 * py_max(dmax, 1e-300);
    for (int i = 0; i < n; i++) hl[i][i] += ridge;
    int held[NMAX];
    memcpy(held, face, sizeof held);
    double above[NMAX], below[NMAX];
    for (int i = 0; i < n; i++) {
        double e = hi[i] - lo[i];
        e = 1e-12 * (1e-300 > e ? 1e-300 : e);
        above[i] = hi[i] + e;
        below[i] = lo[i] - e;
    }
    int have_tol = 0;
    double g_tol = 0.0;
    int seen[8][NMAX], nseen = 0;
    double x[NMAX];
    for (int it = 0; it < 8; it++) {
        int dup = 0;
        for (int q = 0; q < nseen && !dup; q++) dup = memcmp(seen[q], held, sizeof held) == 0;
        if (dup) break;
        memcpy(seen[nseen++], held, sizeof held);
        int free[NMAX], nf = 0, fixed[NMAX], nfix = 0;
        for (int i = 0; i < n; i++) {
            if (held[i] == 0)
                free[nf++] = i;
            else
                fixed[nfix++] = i;
        }
        if (nfix) {
            for (int i = 0; i < n; i++) x[i] = held[i] == 1 ? hi[i] : lo[i];
            if (nf) {
                double rhs[NMAX], sol[NMAX];
                for (int a = 0; a < nf; a++) {
                    const int i = free[a];
                    double s = 0.0;
                    for (int b = 0; b < nfix; b++) s = s + hl[i][fixed[b]] * x[fixed[b]];
                    rhs[a] = -g[i] - s;
                }
                if (!solve_on(n, hl, free, nf, rhs, sol)) break;
                for (int a = 0; a < nf; a++) x[free[a]] = sol[a];
            }
        } else { /* (no joint held: the whole system, -g - 0 = -g) */
            double rhs[NMAX];
            for (int i = 0; i < n; i++) rhs[i] = -g[i];
            if (!solve_small(n, hl, rhs, x)) break;
        }
        int moved = 0;
        for (int a = 0; a < nf; a++) {
            const int i = free[a];
            if (x[i] > above[i]) {
                held[i] = 1;
                moved = 1;
            } else if (x[i] < below[i]) {
                held[i] = -1;
                moved = 1;
            }
        }
        if (moved) continue;
        int wrong = 0;
        if (nfix) { /* at lo the multiplier is the gradient (>= 0), at hi its negative */
            if (!have_tol) {
                g_tol = 1e-12 * (py_max_abs(n, g) + 1e-300);
                have_tol = 1;
            }
            for (int b = 0; b < nfix; b++) {
                const int i = fixed[b];
                const double grad = dot0(n, hl[i], x);
                if ((grad + g[i]) * (double)held[i] > g_tol) {
                    held[i] = 0;
                    wrong = 1;
                }
            }
        }
        if (!wrong) {
            memcpy(face, held, sizeof held);
            clipped(n, x, lo, hi, out);
            return 1;
        }
    }
    int held2[NMAX] = {0};
    if (primal_active_set(n, hl, g, lo, hi, 1e-12 * (py_max_abs(n, g) + 1e-300), x, held2)) {
        memcpy(face, held2, sizeof held2);
        clipped(n, x, lo, hi, out);
        return 1;
    }
    /* the enumeration of every face: NumPy's, called back (the un-ridged Hessian) */
    PyObject *rows = PyList_New(n);
    if (!rows) return -1;
    for (int i = 0; i < n; i++) {
        PyObject *row = float_list(n, hess[i]);
        if (!row) {
            Py_DECREF(rows);
            return -1;
        }
        PyList_SET_ITEM(rows, i, row);
    }
    PyObject *gl = float_list(n, g), *lol = float_list(n, lo), *hil = float_list(n, hi);
    PyObject *res = (gl && lol && hil) ? PyObject_CallFunctionObjArgs(every_face, rows, gl, lol, hil, NULL) : NULL;
    Py_DECREF(rows);
    Py_XDECREF(gl);
    Py_XDECREF(lol);
    Py_XDECREF(hil);
    if (!res) {
        if (PyErr_ExceptionMatches(lin_alg_error)) {
            PyErr_Clear();
            return 0;
        }
        return -1;
    }
    const int rc = read_vector(res, n, out, "every_face");
    Py_DECREF(res);
    return rc < 0 ? -1 : 1;
}

/* matrix._curvature: Bc'' along v, its entries in _TRIU's order. */
static void curvature(int n, const Eval *E, const double *d, const double *v, double *out) {
    double c1[NMAX], c2[NMAX], gd[3][NMAX], gc[3][NMAX], wgd[3][NMAX];
    for (int i = 0; i < n; i++) {
        c1[i] = -v[i] * d[i] * d[i];
        c2[i] = 2.0 * v[i] * v[i] * d[i] * d[i] * d[i];
    }
    for (int r = 0; r < 3; r++)
        for (int i = 0; i < n; i++) {
            gd[r][i] = E->g[r][i] * c1[i];
            gc[r][i] = E->g[r][i] * c2[i];
        }
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < n; c++) wgd[r][c] = dot0(n, gd[r], E->w[c]);
    for (int k = 0; k < 6; k++) {
        const int i = TRIU[k][0], j = TRIU[k][1];
        const double first = dot0(n, gd[i], wgd[j]), second = dot0(n, gc[i], E->g[j]);
        out[k] = 2.0 * first - second;
    }
}

/* matrix._acceleration: 1 with acc, 0 where there is none. */
static int acceleration(int n, double damped[][NMAX], double a[6][NMAX], const double *r_vv, const double *step,
                        const int *face, double geodesic, double *acc) {
    int free[NMAX], nf = 0;
    for (int i = 0; i < n; i++)
        if (face[i] == 0) free[nf++] = i;
    if (!nf) return 0;
    double rhs_all[NMAX], rhs[NMAX], sol[NMAX];
    times(n, a, r_vv, rhs_all);
    for (int q = 0; q < nf; q++) rhs[q] = -rhs_all[free[q]];
    if (!solve_on(n, damped, free, nf, rhs, sol)) return 0;
    for (int i = 0; i < n; i++) acc[i] = 0.0;
    for (int q = 0; q < nf; q++) acc[free[q]] = sol[q];
    const double acc2 = dot0(n, acc, acc), step2 = dot0(n, step, step);
    if (!(4.0 * acc2 <= geodesic * geodesic * step2)) return 0; /* (NaN too) */
    return 1;
}

static int append_iterate(PyObject *path, int n, const double *d, const Eval *E) {
    PyObject *dl = float_list(n, d), *rl = float_list(6, E->r), *bl = float_list(6, E->bc);
    PyObject *item = (dl && rl && bl) ? PyTuple_Pack(3, dl, rl, bl) : NULL;
    Py_XDECREF(dl);
    Py_XDECREF(rl);
    Py_XDECREF(bl);
    if (!item) return -1;
    const int rc = PyList_Append(path, item);
    Py_DECREF(item);
    return rc;
}

static PyObject *fit(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"h", "jac", "wn", "tn", "lo", "hi", "s_lo", "s_hi", "d", "max_iterations",
                             "every_face", "lin_alg_error", "check", "timed_out", "stall", "geodesic",
                             "geodesic_after", NULL};
    PyObject *h, *jac_in, *wn, *tn, *lo, *hi, *s_lo, *s_hi, *d_in, *every_face, *lin_alg_error, *check, *timed_out;
    int max_iterations, geodesic_after;
    double stall, geodesic;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOOOiOOOOddi", kwlist, &h, &jac_in, &wn, &tn, &lo, &hi,
                                     &s_lo, &s_hi, &d_in, &max_iterations, &every_face, &lin_alg_error, &check,
                                     &timed_out, &stall, &geodesic, &geodesic_after))
        return NULL;
    Fit FF;
    Fit *F = &FF;
    Py_ssize_t nn = PySequence_Size(lo);
    if (nn < 1 || nn > NMAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "matrix fit: 1-%d joints, got %zd", NMAX, nn);
        return NULL;
    }
    const int n = (int)nn;
    F->n = n;
    double d[NMAX];
    if (read_matrix(h, n, F->h, "h") < 0 || read_vector(wn, 6, F->wn, "wn") < 0 || read_vector(tn, 6, F->tn, "tn") < 0 ||
        read_vector(lo, n, F->lo, "lo") < 0 || read_vector(hi, n, F->hi, "hi") < 0 ||
        read_vector(s_lo, n, F->s_lo, "s_lo") < 0 || read_vector(s_hi, n, F->s_hi, "s_hi") < 0 ||
        read_vector(d_in, n, d, "d") < 0)
        return NULL;
    {
        PyObject *rows = PySequence_Fast(jac_in, "jac");
        if (!rows) return NULL;
        if (PySequence_Fast_GET_SIZE(rows) != 3) {
            Py_DECREF(rows);
            return PyErr_Format(PyExc_ValueError, "jac: expected 3 rows");
        }
        for (int r = 0; r < 3; r++)
            if (fast_row(rows, r, 3, n, F->j[r], "jac") < 0) {
                Py_DECREF(rows);
                return NULL;
            }
        Py_DECREF(rows);
    }
    Eval at, trial_at;
    if (!evaluate(F, d, &at)) return PyErr_Format(PyExc_ValueError, "matrix fit: the start is not stable");
    double s[NMAX], a[6][NMAX];
    for (int i = 0; i < n; i++) s[i] = 1.0 / d[i];
    jacobian(F, &at, d, a);
    PyObject *path = PyList_New(0);
    if (!path || append_iterate(path, n, d, &at) < 0) {
        Py_XDECREF(path);
        return NULL;
    }
    double mu = 0.0, f = at.f;
    int stalled = 0, iters = 0, code = 0;
    int face[NMAX] = {0};
    while (iters < max_iterations) {
        const int rc = call_check(check, timed_out);
        if (rc < 0) goto fail;
        if (rc == 1) {
            code = 2;
            break;
        }
        iters += 1;
        double ata[NMAX][NMAX], atr[NMAX], damped[NMAX][NMAX];
        normal(n, a, ata);
        times(n, a, at.r, atr);
        memcpy(damped, ata, sizeof damped);
        if (mu > 0.0) { /* (as ata + c I in floats: c on the diagonal, + 0.0 off it) */
            double dmax = ata[0][0];
            for (int i = 1; i < n; i++) dmax = py_max(dmax, ata[i][i]);
            const double c = mu * dmax;
            for (int i = 0; i < n; i++)
                for (int j = 0; j < n; j++) damped[i][j] = i == j ? ata[i][i] + c : ata[i][j] + 0.0;
        }
        double room_lo[NMAX], room_hi[NMAX], stl[NMAX];
        for (int i = 0; i < n; i++) {
            room_lo[i] = F->s_lo[i] - s[i];
            room_hi[i] = F->s_hi[i] - s[i];
        }
        const int qp = box_qp(n, damped, atr, room_lo, room_hi, face, every_face, lin_alg_error, stl);
        if (qp < 0) goto fail;
        if (qp == 0) break;
        double acc[NMAX];
        int have_acc = 0;
        if (mu > 0.0 && iters > geodesic_after) {
            double curv[6], r_vv[6];
            curvature(n, &at, d, stl, curv);
            for (int k = 0; k < 6; k++) r_vv[k] = F->wn[k] * curv[k];
            have_acc = acceleration(n, damped, a, r_vv, stl, face, geodesic, acc);
        }
        if (!have_acc)
            for (int i = 0; i < n; i++) acc[i] = 0.0;
        const double f0 = f;
        double alpha = 1.0, s_t[NMAX], trial[NMAX];
        int accepted = 0;
        while (alpha > 1e-8) {
            const double c = have_acc ? 0.5 * alpha * alpha : 0.0;
            for (int i = 0; i < n; i++) { /* each clipped into its box: min(max(., a), b) */
                double t = s[i] + (alpha * stl[i] + c * acc[i]);
                t = F->s_lo[i] > t ? F->s_lo[i] : t;
                t = F->s_hi[i] < t ? F->s_hi[i] : t;
                s_t[i] = t;
                t = 1.0 / t;
                t = F->lo[i] > t ? F->lo[i] : t;
                trial[i] = F->hi[i] < t ? F->hi[i] : t;
            }
            if (evaluate(F, trial, &trial_at) && trial_at.f <= f0) {
                accepted = 1;
                break;
            }
            alpha *= 0.5;
        }
        if (!accepted) break;
        if (iters > geodesic_after)
            mu = alpha < 1.0 ? py_max(2.0 * mu, 1e-8) : (mu > 1e-14 ? 0.5 * mu : 0.0);
        else
            mu = alpha < 0.5 ? py_max(10.0 * mu, 1e-8) : (mu > 1e-14 ? 0.1 * mu : 0.0);
        at = trial_at;
        f = at.f;
        double diff[NMAX];
        for (int i = 0; i < n; i++) diff[i] = trial[i] - d[i];
        const double moved = py_max_abs(n, diff);
        stalled = f0 - f <= stall * f0 ? stalled + 1 : 0;
        memcpy(d, trial, sizeof d);
        memcpy(s, s_t, sizeof s);
        jacobian(F, &at, d, a);
        if (append_iterate(path, n, d, &at) < 0) goto fail;
        if (moved <= 1e-12 * py_max_abs(n, d) || stalled >= 3) break;
    }
    return Py_BuildValue("(iiN)", code, iters, path);
fail:
    Py_DECREF(path);
    return NULL;
}

/* box_qp(hess, g, lo, hi, face, every_face, lin_alg_error) -> (x, face): the fit's box QP alone
 * (matrix.box_qp_floats), for its tests; lin_alg_error raised where no face's system is regular. */
static PyObject *box_qp_py(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"hess", "g", "lo", "hi", "face", "every_face", "lin_alg_error", NULL};
    PyObject *hess_in, *g_in, *lo_in, *hi_in, *face_in, *every_face, *lin_alg_error;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOO", kwlist, &hess_in, &g_in, &lo_in, &hi_in, &face_in,
                                     &every_face, &lin_alg_error))
        return NULL;
    Py_ssize_t nn = PySequence_Size(g_in);
    if (nn < 1 || nn > NMAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "box_qp: 1-%d variables, got %zd", NMAX, nn);
        return NULL;
    }
    const int n = (int)nn;
    double hess[NMAX][NMAX], g[NMAX], lo[NMAX], hi[NMAX], fv[NMAX], x[NMAX];
    if (read_matrix(hess_in, n, hess, "hess") < 0 || read_vector(g_in, n, g, "g") < 0 ||
        read_vector(lo_in, n, lo, "lo") < 0 || read_vector(hi_in, n, hi, "hi") < 0 ||
        read_vector(face_in, n, fv, "face") < 0)
        return NULL;
    int face[NMAX] = {0};
    for (int i = 0; i < n; i++) {
        if (!(fv[i] == -1.0 || fv[i] == 0.0 || fv[i] == 1.0))
            return PyErr_Format(PyExc_ValueError, "face: -1, 0 or 1 each");
        face[i] = (int)fv[i];
    }
    const int rc = box_qp(n, hess, g, lo, hi, face, every_face, lin_alg_error, x);
    if (rc < 0) return NULL;
    if (rc == 0) {
        PyErr_SetString(lin_alg_error, "no face of the box has a stationary point in it");
        return NULL;
    }
    PyObject *xl = float_list(n, x), *fl = PyList_New(n);
    if (!xl || !fl) {
        Py_XDECREF(xl);
        Py_XDECREF(fl);
        return NULL;
    }
    for (int i = 0; i < n; i++) PyList_SET_ITEM(fl, i, PyLong_FromLong(face[i]));
    return Py_BuildValue("(NN)", xl, fl);
}

static PyMethodDef methods[] = {
    {"fit", (PyCFunction)(void (*)(void))fit, METH_VARARGS | METH_KEYWORDS,
     "The full model's matrix match, compiled (see the module's source)."},
    {"box_qp", (PyCFunction)(void (*)(void))box_qp_py, METH_VARARGS | METH_KEYWORDS,
     "The fit's box QP alone (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_matrix_fit",
    "The full model's matrix match (Gauss-Newton), compiled: exoserve.planning.matrix uses it where it "
    "was built (its Python loop is its reference and fallback).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__matrix_fit(void) { return PyModule_Create(&module); }
