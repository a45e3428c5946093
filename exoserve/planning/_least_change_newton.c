/* Least change's Newton method for one start, compiled (exoserve.planning.least_change._kkt_newton).
 *
 * The same method as the Python function, step for step: the same KKT system on the free joints,
 * the same pivot basis, shift, ratio test, l1-merit line search with its second-order
 * corrections, active set and give-up rules, on the same floating-point operations in the same
 * order (the Python loops' order; built with -ffp-contract=off, so no fused multiply-add), so
 * that its iterates are the Python method's, bit for bit where the C library's cos, acos and
 * hypot round as CPython's math module does (tests/test_least_change_native.py compares them on
 * random problems). The Python function stays the reference and the fallback: it runs where
 * this module was not built, for more than 4 joints, and with least_change._NATIVE False.
 *
 * Units as in least_change.py: D, its box and H [N m/rad], w [m/rad], b [m/N], c [kPa^2 per
 * (N m/rad)^2], beta [kPa per N m/rad]. The deadline is Python's: `check` (exoserve.deadline.check
 * as it is at the call) is called where the Python method calls it; a TimedOut it raises ends
 * the run with the last stable iterate (code 2), any other exception propagates.
 *
 * kkt_newton(cl, tl, bl, wl, hl, lol, hil, start, known, margin, faces, steps, check, timed_out,
 *            kkt_tolerance, limits)
 *   -> (code, d, value, iterations, cut)   code: 0 not converged, 1 converged, 2 timed out
 * limits: (max_newton, near_optimum, basin, blocked, no_step, corrections,
 *          ((crawl fraction, steps), ...))
 */
#include "_small_linalg.h"

#define NCRAWL_MAX 8
#define NFACES_HELD 81 /* 3^4 faces */

typedef struct {
    int n;
    double c[NMAX], t[NMAX], beta[NMAX], w[NMAX], h[NMAX][NMAX], lo[NMAX], hi[NMAX];
} Problem;

typedef struct {
    int max_newton, blocked, no_step, corrections, ncrawl;
    double near_optimum, basin;
    double crawl_cut[NCRAWL_MAX];
    int crawl_steps[NCRAWL_MAX];
} Limits;


/* Z^T (W + shift I) Z in the pivot basis (k, r), (m - 1) x (m - 1). */
static void pivot_projected(int m, double hess[][NMAX], int k, const double *r, double shift,
                            double out[][NMAX]) {
    double w_kk = hess[k][k] + shift;
    int qi = 0;
    for (int i = 0; i < m; i++) {
        if (i == k) continue;
        double r_i = r[i], w_ik = hess[i][k];
        int qj = 0;
        for (int j = 0; j < m; j++) {
            if (j == k) continue;
            out[qi][qj] =
                hess[i][j] - r[j] * w_ik - r_i * hess[k][j] + r_i * r[j] * w_kk + (i == j ? shift : 0.0);
            qj++;
        }
        qi++;
    }
}

static void orthonormal_reduced(int m, double z[][NMAX], int k, const double *r_all, double out[][NMAX]) {
    double r[NMAX], ar[NMAX];
    int mm = 0;
    for (int j = 0; j < m; j++)
        if (j != k) r[mm++] = r_all[j];
    double rr = 0.0;
    for (int j = 0; j < mm; j++) rr += r[j] * r[j];
    if (rr == 0.0) {
        for (int i = 0; i < mm; i++)
            for (int j = 0; j < mm; j++) out[i][j] = z[i][j];
        return;
    }
    double gamma = (1.0 / sqrt(1.0 + rr) - 1.0) / rr;
    for (int i = 0; i < mm; i++) {
        double s = 0.0;
        for (int j = 0; j < mm; j++) s += z[i][j] * r[j];
        ar[i] = s;
    }
    double rar = 0.0;
    for (int j = 0; j < mm; j++) rar += r[j] * ar[j];
    double g2 = gamma * gamma * rar;
    for (int i = 0; i < mm; i++)
        for (int j = 0; j < mm; j++)
            out[i][j] = z[i][j] + gamma * (r[i] * ar[j] + ar[i] * r[j]) + g2 * r[i] * r[j];
}

/* (p, lambda) of the KKT system by the pivot basis: 1 if solved (sol has m + 1 entries). */
static int kkt_solve(int m, double hess[][NMAX], const double *a, const double *rhs_g, double rhs_c,
                     double shift, int k, const double *r, double zc[][NMAX], int have_zc, double *sol) {
    double p_k = rhs_c / a[k];
    if (m == 1) {
        sol[0] = p_k;
        sol[1] = (rhs_g[0] - (hess[0][0] + shift) * p_k) / a[0];
        return 1;
    }
    if (!have_zc) return 0;
    double t[NMAX], rhs[NMAX], u[NMAX];
    for (int i = 0; i < m; i++) t[i] = rhs_g[i] - (hess[i][k] + (i == k ? shift : 0.0)) * p_k;
    double t_k = t[k];
    int q = 0;
    for (int j = 0; j < m; j++)
        if (j != k) {
            rhs[q] = t[j] - r[j] * t_k;
            q++;
        }
    chol_solve(m - 1, zc, rhs, u);
    q = 0;
    for (int j = 0; j < m; j++)
        if (j != k) {
            sol[j] = u[q];
            p_k -= r[j] * u[q];
            q++;
        }
    sol[k] = p_k;
    double dot = 0.0;
    for (int j = 0; j < m; j++) dot += hess[k][j] * sol[j];
    double lam = rhs_g[k] - dot - shift * p_k;
    sol[m] = lam / a[k];
    return 1;
}


/* -- the method -------------------------------------------------------------------------------- */

static double objective(const Problem *p, const double *z) {
    double total = 0.0;
    for (int i = 0; i < p->n; i++) {
        double e = z[i] - p->t[i];
        total += p->c[i] * e * e + p->beta[i] * z[i];
    }
    return total;
}

static void clamp(const Problem *p, double *z) {
    for (int i = 0; i < p->n; i++) {
        double x = z[i];
        z[i] = x < p->lo[i] ? p->lo[i] : x > p->hi[i] ? p->hi[i] : x;
    }
}

static double max_abs_diff(int n, const double *x, const double *y) {
    double m = fabs(x[0] - y[0]);
    for (int i = 1; i < n; i++) {
        double v = fabs(x[i] - y[i]);
        if (v > m) m = v;
    }
    return m;
}

static int face_code(int n, const int *status) {
    int code = 0;
    for (int i = 0; i < n; i++) code = 3 * code + (status[i] + 1);
    return code;
}

static PyObject *face_tuple(int n, const int *status) {
    PyObject *t = PyTuple_New(n);
    if (!t) return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *v = PyLong_FromLong(status[i]);
        if (!v) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, v);
    }
    return t;
}


/* faces: a list of (face tuple, d list, max |d|); -1 on error, 1 met before, 0 recorded. */
static int met_before(PyObject *faces, int n, const int *status, const double *d, double basin) {
    if (faces == Py_None) return 0;
    Py_ssize_t count = PyList_GET_SIZE(faces);
    for (Py_ssize_t f = 0; f < count; f++) {
        PyObject *entry = PyList_GET_ITEM(faces, f);
        PyObject *face0 = PyTuple_GET_ITEM(entry, 0);
        int same = 1;
        for (int i = 0; i < n && same; i++) {
            long v = PyLong_AsLong(PyTuple_GET_ITEM(face0, i));
            if (v == -1 && PyErr_Occurred()) return -1;
            same = v == status[i];
        }
        if (!same) continue;
        double d0[NMAX];
        if (read_vector(PyTuple_GET_ITEM(entry, 1), n, d0, "faces") < 0) return -1;
        double d0_max = PyFloat_AsDouble(PyTuple_GET_ITEM(entry, 2));
        if (d0_max == -1.0 && PyErr_Occurred()) return -1;
        double worst = fabs(d[0] - d0[0]);
        for (int i = 1; i < n; i++) {
            double v = fabs(d[i] - d0[i]);
            if (v > worst) worst = v;
        }
        if (worst <= basin * d0_max) return 1;
    }
    PyObject *face = face_tuple(n, status);
    PyObject *dl = float_list(n, d);
    PyObject *entry = (face && dl) ? Py_BuildValue("(OOd)", face, dl, max_abs(n, d)) : NULL;
    Py_XDECREF(face);
    Py_XDECREF(dl);
    if (!entry) return -1;
    int rc = PyList_Append(faces, entry);
    Py_DECREF(entry);
    return rc < 0 ? -1 : 0;
}

static PyObject *result(int code, int n, const double *d, double value, int it, int cut) {
    PyObject *dl = float_list(n, d);
    if (!dl) return NULL;
    return Py_BuildValue("(iNdii)", code, dl, value, it, cut);
}


/* The held joint whose multiplier has the most wrong sign (first of ties), and by how much. */
static int wrong_bound(int n, const int *status, const double *res_f, double *worst) {
    int j = 0;
    double w = -INFINITY;
    for (int i = 0; i < n; i++) {
        double bad = status[i] == -1 ? -res_f[i] : status[i] == 1 ? res_f[i] : -INFINITY;
        if (bad > w) {
            j = i;
            w = bad;
        }
    }
    *worst = w;
    return j;
}

/* Both methods' start: each joint's status at d (-1 at lo, 1 at hi, 0 free), 2 c, and the
 * objective gradient's scale max|beta| + max|2 c (hi - lo)| [kPa per N m/rad] (the tolerances'). */
static double start_faces(const Problem *p, const double *d, int *status, double *two_c) {
    const int n = p->n;
    for (int i = 0; i < n; i++) status[i] = d[i] <= p->lo[i] ? -1 : d[i] >= p->hi[i] ? 1 : 0;
    for (int i = 0; i < n; i++) two_c[i] = 2.0 * p->c[i];
    double mr = fabs(two_c[0] * (p->hi[0] - p->lo[0]));
    for (int i = 1; i < n; i++) mr = py_max(mr, fabs(two_c[i] * (p->hi[i] - p->lo[i])));
    return max_abs(n, p->beta) + mr + 1e-300;
}

/* The problem's vectors and H from Python (n from w): 0, or -1 with an exception set. */
static int read_problem(Problem *p, const char *who, PyObject *cl, PyObject *tl, PyObject *bl, PyObject *wl,
                        PyObject *hl, PyObject *lol, PyObject *hil) {
    Py_ssize_t nn = PySequence_Size(wl);
    if (nn < 1 || nn > NMAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "%s: 1-%d joints, got %zd", who, NMAX, nn);
        return -1;
    }
    const int n = (int)nn;
    p->n = n;
    if (read_vector(cl, n, p->c, "c") < 0 || read_vector(tl, n, p->t, "target_d") < 0 ||
        read_vector(bl, n, p->beta, "beta") < 0 || read_vector(wl, n, p->w, "w") < 0 ||
        read_vector(lol, n, p->lo, "lo") < 0 || read_vector(hil, n, p->hi, "hi") < 0 ||
        read_matrix(hl, n, p->h, "h") < 0)
        return -1;
    return 0;
}

static PyObject *kkt_newton(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {
        "c", "target_d", "beta", "w", "h", "lo", "hi", "b", "start", "known", "margin", "faces",
        "steps", "check", "timed_out", "kkt_tolerance", "limits", NULL};
    PyObject *cl, *tl, *bl, *wl, *hl, *lol, *hil, *start, *known, *faces, *check, *timed_out, *limits;
    double b, margin, kkt_tol;
    int steps;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOdOOdOiOOdO", kwlist, &cl, &tl, &bl, &wl, &hl,
                                     &lol, &hil, &b, &start, &known, &margin, &faces, &steps, &check,
                                     &timed_out, &kkt_tol, &limits))
        return NULL;
    Problem P;
    Problem *p = &P;
    if (read_problem(p, "kkt_newton", cl, tl, bl, wl, hl, lol, hil) < 0) return NULL;
    const int n = p->n;
    if (faces != Py_None && !PyList_Check(faces)) {
        PyErr_SetString(PyExc_TypeError, "faces: a list or None");
        return NULL;
    }
    Limits L;
    {
        PyObject *crawls;
        if (!PyArg_ParseTuple(limits, "iddiiiO", &L.max_newton, &L.near_optimum, &L.basin, &L.blocked,
                              &L.no_step, &L.corrections, &crawls))
            return NULL;
        PyObject *seq = PySequence_Fast(crawls, "crawls");
        if (!seq) return NULL;
        L.ncrawl = (int)PySequence_Fast_GET_SIZE(seq);
        if (L.ncrawl > NCRAWL_MAX) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "crawls: too many");
            return NULL;
        }
        for (int j = 0; j < L.ncrawl; j++) {
            PyObject *item = fast_item(seq, j, L.ncrawl, "crawls");
            Py_XINCREF(item); /* (held: its conversion may run Python code) */
            const int bad = !item || !PyArg_ParseTuple(item, "di", &L.crawl_cut[j], &L.crawl_steps[j]);
            Py_XDECREF(item);
            if (bad) {
                Py_DECREF(seq);
                return NULL;
            }
        }
        Py_DECREF(seq);
    }
    double d[NMAX];
    if (read_vector(start, n, d, "start") < 0) return NULL;
    PyObject *kseq = PySequence_Fast(known, "known");
    if (!kseq) return NULL;
    Py_ssize_t nknown = PySequence_Fast_GET_SIZE(kseq);
    double *known_d = PyMem_Malloc(sizeof(double) * (size_t)(nknown * n + 1));
    double *known_max = PyMem_Malloc(sizeof(double) * (size_t)(nknown + 1));
    PyObject *out = NULL;
    if (!known_d || !known_max) {
        PyErr_NoMemory();
        Py_DECREF(kseq);
        goto done;
    }
    for (Py_ssize_t q = 0; q < nknown; q++) {
        if (fast_row(kseq, q, nknown, n, known_d + q * n, "known") < 0) {
            Py_DECREF(kseq);
            goto done;
        }
        known_max[q] = max_abs(n, known_d + q * n);
    }
    Py_DECREF(kseq);

#define FINISH(expr)  \
    do {              \
        out = (expr); \
        goto done;    \
    } while (0)
#define FAIL(dd, it) FINISH(result(0, n, (dd), INFINITY, (it), 0))
#define CONVERGED(it) FINISH(result(1, n, d, objective(p, d), (it), 0))

    clamp(p, d);
    double chol[NMAX][NMAX];
    if (!cholesky(n, p->h, d, chol)) FAIL(d, 0);
    double h_margin[NMAX][NMAX];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) h_margin[i][j] = p->h[i][j] - (i == j ? margin : 0.0);
    int status[NMAX];
    double nu = 0.0, two_c[NMAX];
    const double scale_f = start_faces(p, d, status, two_c), g_tol = 1e-9 * scale_f;
    int crawling[NCRAWL_MAX] = {0};
    int blocked = 0, no_step = 0;
    unsigned char held[NFACES_HELD];
    memset(held, 0, sizeof held);
    const int cap = L.max_newton < steps ? L.max_newton : steps;
    for (int it = 1; it <= cap; it++) {
        int face = face_code(n, status);
        if (no_step > L.no_step || held[face]) FAIL(d, it); /* the active set cycles */
        held[face] = 1;
        no_step += 1;
        switch (call_check(check, timed_out)) {
            case 1: FINISH(result(2, n, d, INFINITY, it, 0)); /* every iterate is stable */
            case -1: FINISH(NULL);
            default: break;
        }
        for (Py_ssize_t q = 0; q < nknown; q++)
            if (max_abs_diff(n, d, known_d + q * n) <= L.near_optimum * known_max[q]) FAIL(d, it);
        double y[NMAX], inv[NMAX][NMAX], grad_f[NMAX], y2[NMAX], res_f[NMAX];
        chol_solve(n, chol, p->w, y);
        double phi = 0.0;
        for (int i = 0; i < n; i++) phi += p->w[i] * y[i];
        chol_inverse(n, chol, inv);
        for (int i = 0; i < n; i++) grad_f[i] = p->beta[i] + two_c[i] * (d[i] - p->t[i]);
        for (int i = 0; i < n; i++) y2[i] = y[i] * y[i];
        int idx[NMAX], m = 0;
        for (int i = 0; i < n; i++)
            if (status[i] == 0) idx[m++] = i;
        double den = 0.0, num = 0.0;
        for (int q = 0; q < m; q++) den += y2[idx[q]] * y2[idx[q]];
        for (int q = 0; q < m; q++) num += grad_f[idx[q]] * y2[idx[q]];
        const double mu = den > 0.0 ? num / den : 0.0;
        const double res_c = (phi - b) / b;
        for (int i = 0; i < n; i++) res_f[i] = grad_f[i] - mu * y2[i];
        int stationary = fabs(res_c) <= kkt_tol;
        if (stationary && m > 0) {
            double worst = fabs(res_f[idx[0]]);
            for (int q = 1; q < m; q++) worst = py_max(worst, fabs(res_f[idx[q]]));
            stationary = worst <= g_tol;
        }
        if (stationary) { /* on this face: release a bound whose multiplier has the wrong sign */
            double worst;
            int j = wrong_bound(n, status, res_f, &worst);
            if (m < n && worst > g_tol) {
                int met = met_before(faces, n, status, d, L.basin);
                if (met < 0) FINISH(NULL);
                if (met) FAIL(d, it);
                status[j] = 0;
                continue;
            }
            CONVERGED(it);
        }
        if (m == 0) { /* every joint at a bound, the constraint unmet: free the most effective */
            int best = 0;
            double gain_best = y2[0] * (p->hi[0] - p->lo[0]);
            for (int i = 1; i < n; i++) {
                double g = y2[i] * (p->hi[i] - p->lo[i]);
                if (g > gain_best) {
                    best = i;
                    gain_best = g;
                }
            }
            status[best] = 0;
            continue;
        }
        const double two_mu = 2.0 * mu;
        double hess[NMAX][NMAX], a[NMAX];
        for (int q = 0; q < m; q++)
            for (int r = 0; r < m; r++) hess[q][r] = two_mu * y[idx[q]] * y[idx[r]] * inv[idx[q]][idx[r]];
        for (int q = 0; q < m; q++) hess[q][q] += two_c[idx[q]];
        int finite = 1, any_a = 0;
        for (int q = 0; q < m; q++) {
            a[q] = -y2[idx[q]] / b;
            finite = finite && isfinite(a[q]);
            any_a = any_a || a[q] != 0.0;
            for (int r = 0; r < m; r++) finite = finite && isfinite(hess[q][r]);
        }
        if (!finite || !any_a) FAIL(d, it); /* overflowed, or the free joints do not move phi */
        double h_max = 0.0;
        for (int q = 0; q < m; q++) {
            double row_max = fabs(hess[q][0]);
            for (int r = 1; r < m; r++) row_max = py_max(row_max, fabs(hess[q][r]));
            h_max = q == 0 ? row_max : py_max(h_max, row_max);
        }
        h_max += 1e-300;
        double shift = 0.0;
        int k = 0; /* the pivot basis: the first entry of a largest in size */
        for (int j = 1; j < m; j++)
            if (fabs(a[j]) > fabs(a[k])) k = j;
        double r[NMAX];
        for (int j = 0; j < m; j++) r[j] = a[j] / a[k];
        double zc[NMAX][NMAX];
        int have_zc = 0;
        if (m > 1) {
            double z_mat[NMAX][NMAX];
            pivot_projected(m, hess, k, r, 0.0, z_mat);
            have_zc = cholesky(m - 1, z_mat, NULL, zc);
            if (!have_zc) { /* the shift from the reduced Hessian's least eigenvalue */
                double ortho[NMAX][NMAX];
                orthonormal_reduced(m, z_mat, k, r, ortho);
                double low = lowest_eigenvalue(m - 1, ortho);
                if (PyErr_Occurred()) FINISH(NULL);
                if (low <= 0.0) shift = 2.0 * (-low) + 1e-8 * h_max;
                for (int t = 0; t < 60; t++) { /* raise the shift until the inertia is (m, 1) */
                    switch (call_check(check, timed_out)) {
                        case 1: FINISH(result(2, n, d, INFINITY, it, 0));
                        case -1: FINISH(NULL);
                        default: break;
                    }
                    pivot_projected(m, hess, k, r, shift, z_mat);
                    have_zc = cholesky(m - 1, z_mat, NULL, zc);
                    if (have_zc) break;
                    shift = py_max(2.0 * shift, 1e-8 * h_max);
                }
            }
        }
        double rhs_g[NMAX], sol[NMAX + 1];
        for (int q = 0; q < m; q++) rhs_g[q] = -grad_f[idx[q]];
        if (!kkt_solve(m, hess, a, rhs_g, -res_c, shift, k, r, zc, have_zc, sol)) {
            /* (rounding: the pivot basis's reduced matrix not positive definite) */
            double kkt[NMAX + 1][NMAX + 2];
            for (int q = 0; q < m; q++) {
                for (int s = 0; s < m; s++) kkt[q][s] = hess[q][s] + (q == s ? shift : 0.0);
                kkt[q][m] = a[q];
                kkt[q][m + 1] = rhs_g[q];
            }
            for (int s = 0; s < m; s++) kkt[m][s] = a[s];
            kkt[m][m] = 0.0;
            kkt[m][m + 1] = -res_c;
            if (!gauss_solve(m + 1, kkt, sol)) FAIL(d, it);
        }
        double step[NMAX] = {0.0};
        for (int q = 0; q < m; q++) step[idx[q]] = sol[q];
        nu = py_max(nu, 2.0 * fabs(sol[m]) + 1e-12 * scale_f);
        int blocking = 0; /* the ratio test: the longest step in the box, the joint that stops it */
        double room_min = INFINITY;
        for (int q = 0; q < m; q++) {
            int i = idx[q];
            double s = step[i];
            double room = s < 0.0 ? (p->lo[i] - d[i]) / s : s > 0.0 ? (p->hi[i] - d[i]) / s : INFINITY;
            if (room < room_min) {
                blocking = i;
                room_min = room;
            }
        }
        const double alpha_max = py_min(1.0, room_min);
        if (max_abs(n, step) * py_max(alpha_max, 1e-300) <= 1e-13 * max_abs(n, d)) {
            if (alpha_max < 1.0) { /* pressed against a bound: hold it there */
                status[blocking] = step[blocking] < 0 ? -1 : 1;
                continue;
            }
            double worst; /* no progress possible on this face: stationary up to rounding */
            int j = wrong_bound(n, status, res_f, &worst);
            if (m < n && worst > g_tol) {
                int met = met_before(faces, n, status, d, L.basin);
                if (met < 0) FINISH(NULL);
                if (met) FAIL(d, it);
                status[j] = 0;
                continue;
            }
            if (fabs(res_c) <= 1e-7) CONVERGED(it);
            FAIL(d, it);
        }
        const double m0 = objective(p, d) + nu * fabs(phi - b) / b;
        double slope = 0.0;
        for (int q = 0; q < m; q++) slope += grad_f[idx[q]] * sol[q];
        slope -= nu * fabs(res_c);
        const double accept = m0 + 1e-4 * py_min(slope, 0.0) + 1e-14 * fabs(m0); /* at alpha = 1 */
        double alpha = alpha_max;
        no_step = 0;
        memset(held, 0, sizeof held);
        double trial[NMAX], chol_t[NMAX][NMAX];
        int accepted = 0;
        while (alpha > 1e-12 * alpha_max) {
            for (int i = 0; i < n; i++) {
                double x = d[i] + alpha * step[i];
                trial[i] = x < p->lo[i] ? p->lo[i] : x > p->hi[i] ? p->hi[i] : x;
            }
            if (alpha == alpha_max && alpha_max < 1.0) /* (a bound is its own clamp) */
                trial[blocking] = step[blocking] < 0 ? p->lo[blocking] : p->hi[blocking];
            double phi_t;
            int ok_t = phi_factor(p->n, p->h, p->w, trial, &phi_t, chol_t);
            if (alpha == alpha_max) { /* the whole step */
                double scratch[NMAX][NMAX];
                if (!ok_t && margin > 0.0 && !cholesky(n, h_margin, d, scratch)) {
                    blocked += 1;
                    if (blocked >= L.blocked) FAIL(d, it); /* heading for the edge of stability */
                } else {
                    blocked = 0;
                }
            }
            double m_t = ok_t ? objective(p, trial) + nu * fabs(phi_t - b) / b : INFINITY;
            if (m_t <= m0 + 1e-4 * alpha * py_min(slope, 0.0) + 1e-14 * fabs(m0)) {
                accepted = 1;
                break;
            }
            if (alpha == 1.0 && isfinite(m_t)) { /* second-order corrections onto phi = b */
                double aa = 0.0, a_s[NMAX], soc[NMAX], chol_s[NMAX][NMAX];
                for (int q = 0; q < m; q++) aa += a[q] * a[q];
                for (int q = 0; q < m; q++) a_s[q] = a[q];
                for (int i = 0; i < n; i++) soc[i] = trial[i];
                double phi_s = phi_t;
                int corrected = 0;
                for (int t = 0; t < L.corrections; t++) {
                    for (int q = 0; q < m; q++) soc[idx[q]] -= ((phi_s - b) / b) * a_s[q] / aa;
                    clamp(p, soc);
                    double phi_c;
                    if (!phi_factor(p->n, p->h, p->w, soc, &phi_c, chol_s)) break;
                    if (objective(p, soc) + nu * fabs(phi_c - b) / b <= accept) {
                        corrected = 1;
                        break;
                    }
                    if (!(fabs(phi_c - b) <= 0.5 * fabs(phi_s - b))) break; /* not closing in */
                    phi_s = phi_c;
                    double y_s[NMAX];
                    chol_solve(n, chol_s, p->w, y_s);
                    for (int q = 0; q < m; q++) a_s[q] = -y_s[idx[q]] * y_s[idx[q]] / b;
                    aa = 0.0;
                    for (int q = 0; q < m; q++) aa += a_s[q] * a_s[q];
                }
                if (corrected) {
                    memcpy(trial, soc, sizeof trial);
                    memcpy(chol_t, chol_s, sizeof chol_t);
                    accepted = 1;
                    break;
                }
            }
            alpha *= 0.5;
        }
        if (!accepted) FAIL(d, it);
        if (alpha == alpha_max && alpha_max < 1.0) status[blocking] = step[blocking] < 0 ? -1 : 1;
        for (int j = 0; j < L.ncrawl; j++) {
            crawling[j] = alpha < L.crawl_cut[j] * alpha_max ? crawling[j] + 1 : 0;
            if (crawling[j] >= L.crawl_steps[j]) FAIL(trial, it); /* crawling: the next start may */
        }
        memcpy(d, trial, sizeof d);
        memcpy(chol, chol_t, sizeof chol);
    }
    out = result(0, n, d, INFINITY, cap, cap < L.max_newton);
done:
    PyMem_Free(known_d);
    PyMem_Free(known_max);
    return out;
}


/* -- the convex case (least_change_convex) ------------------------------------------------------ */

/* (phi = w.y, the factor of D + H, y = (D + H)^-1 w) as small_linalg.phi_floats: 0 where D + H
 * is not positive definite. (phi from y here, not from the forward substitution.) */
static int phi_floats(const Problem *p, const double *d, double *phi, double l[][NMAX], double *y) {
    if (!cholesky(p->n, (double (*)[NMAX])p->h, d, l)) {
        *phi = INFINITY;
        return 0;
    }
    chol_solve(p->n, l, p->w, y);
    double s = 0.0;
    for (int i = 0; i < p->n; i++) s += p->w[i] * y[i];
    *phi = s;
    return 1;
}

/* least_change._onto_level: trial moved back onto phi = b along phi's gradient on the free
 * joints, at most `corrections` times while phi closes in by half: 1 with (soc, phi, factor, y)
 * at the last stable point, or 0. */
static int onto_level(const Problem *p, double b, const double *trial, double phi_t, const double *y_t,
                      const int *free, int nfree, int corrections, double kkt_tol, double *soc_out,
                      double *phi_out, double chol_out[][NMAX], double *y_out) {
    const int n = p->n;
    double soc[NMAX], y_s[NMAX], phi_s = phi_t;
    memcpy(soc, trial, sizeof(double) * n);
    memcpy(y_s, y_t, sizeof(double) * n);
    int found = 0;
    for (int t = 0; t < corrections; t++) {
        double g2[NMAX], gg = 0.0;
        for (int q = 0; q < nfree; q++) g2[q] = y_s[free[q]] * y_s[free[q]];
        for (int q = 0; q < nfree; q++) gg += g2[q] * g2[q];
        if (!(gg > 0.0)) break;
        double step = (phi_s - b) / gg;
        for (int q = 0; q < nfree; q++) {
            int i = free[q];
            double x = soc[i] + step * g2[q];
            soc[i] = x < p->lo[i] ? p->lo[i] : x > p->hi[i] ? p->hi[i] : x;
        }
        double phi_c, chol_c[NMAX][NMAX], y_c[NMAX];
        if (!phi_floats(p, soc, &phi_c, chol_c, y_c) || !(fabs(phi_c - b) <= 0.5 * fabs(phi_s - b))) break;
        found = 1;
        memcpy(soc_out, soc, sizeof(double) * n);
        *phi_out = phi_c;
        memcpy(chol_out, chol_c, sizeof(chol_c));
        memcpy(y_out, y_c, sizeof(double) * n);
        phi_s = phi_c;
        memcpy(y_s, y_c, sizeof(double) * n);
        if (fabs(phi_c - b) <= kkt_tol * b) break;
    }
    return found;
}

/* convex_newton(cl, tl, bl, wl, hl, lol, hil, b, start, margin, check, timed_out, kkt_tolerance,
 *               limits) -> (code, d, value, iterations)   code: 0 not converged, 1 converged,
 *               2 timed out (d: the last iterate that keeps the margin, or None)
 * limits: (max_newton, corrections, still, (crawl fraction, steps), (edge ratio, steps)) */
static PyObject *convex_newton(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {
        "c", "target_d", "beta", "w", "h", "lo", "hi", "b", "start", "margin", "check", "timed_out",
        "kkt_tolerance", "limits", NULL};
    PyObject *cl, *tl, *bl, *wl, *hl, *lol, *hil, *start, *check, *timed_out;
    double b, margin, kkt_tol, crawl_cut, edge_ratio;
    int max_newton, corrections, still_max, crawl_steps, edge_steps;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOdOdOOd(iii(di)(di))", kwlist, &cl, &tl, &bl, &wl,
                                     &hl, &lol, &hil, &b, &start, &margin, &check, &timed_out, &kkt_tol,
                                     &max_newton, &corrections, &still_max, &crawl_cut, &crawl_steps,
                                     &edge_ratio, &edge_steps))
        return NULL;
    Problem P;
    Problem *p = &P;
    if (read_problem(p, "convex_newton", cl, tl, bl, wl, hl, lol, hil) < 0) return NULL;
    const int n = p->n;
    double d[NMAX];
    if (read_vector(start, n, d, "start") < 0) return NULL;
#define CFAIL(it) return Py_BuildValue("(iNdi)", 0, float_list(n, d), INFINITY, (it))
    clamp(p, d);
    double phi, chol[NMAX][NMAX], y[NMAX];
    if (!phi_floats(p, d, &phi, chol, y)) CFAIL(0);
    int status[NMAX];
    double two_c[NMAX];
    const double scale_f = start_faces(p, d, status, two_c), g_tol = 1e-9 * scale_f;
    double lam = -1.0, nu = 0.0;
    double best[NMAX];
    int have_best = 0;
    double h_shift[NMAX][NMAX];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) h_shift[i][j] = p->h[i][j] - (i == j ? margin : 0.0);
    int still = 0, crawl = 0, edge = 0;
    for (int it = 1; it <= max_newton; it++) {
        double scratch[NMAX][NMAX];
        int breaks = margin > 0.0 && !cholesky(n, h_shift, d, scratch);
        if (!breaks) {
            memcpy(best, d, sizeof best);
            have_best = 1;
        }
        switch (call_check(check, timed_out)) {
            case 1:
                if (have_best) return Py_BuildValue("(iNdi)", 2, float_list(n, best), INFINITY, it);
                return Py_BuildValue("(iOdi)", 2, Py_None, INFINITY, it);
            case -1: return NULL;
            default: break;
        }
        double y2[NMAX], grad_f[NMAX], g[NMAX];
        for (int i = 0; i < n; i++) y2[i] = y[i] * y[i];
        for (int i = 0; i < n; i++) grad_f[i] = p->beta[i] + two_c[i] * (d[i] - p->t[i]);
        int free[NMAX], nfree = 0;
        for (int i = 0; i < n; i++)
            if (status[i] == 0) free[nfree++] = i;
        if (lam < 0.0) { /* the least-squares multiplier on the free joints */
            int pool[NMAX], np_ = 0;
            if (nfree)
                for (int q = 0; q < nfree; q++) pool[np_++] = free[q];
            else
                for (int i = 0; i < n; i++) pool[np_++] = i;
            double den = 0.0, num = 0.0;
            for (int q = 0; q < np_; q++) den += y2[pool[q]] * y2[pool[q]];
            for (int q = 0; q < np_; q++) num += grad_f[pool[q]] * y2[pool[q]];
            lam = py_max(den > 0.0 ? num / den : 0.0, 0.0);
        }
        for (int i = 0; i < n; i++) g[i] = grad_f[i] - lam * y2[i];
        double res_c = (phi - b) / b;
        int stationary = fabs(res_c) <= kkt_tol;
        for (int q = 0; q < nfree && stationary; q++) stationary = fabs(g[free[q]]) <= g_tol;
        if (stationary) { /* a bound whose multiplier has the wrong sign is released */
            int j = -1;
            double worst = g_tol;
            for (int i = 0; i < n; i++) {
                double bad = status[i] == -1 ? -g[i] : status[i] == 1 ? g[i] : -INFINITY;
                if (bad > worst) {
                    j = i;
                    worst = bad;
                }
            }
            if (j >= 0) {
                status[j] = 0;
                continue;
            }
            return Py_BuildValue("(iNdi)", 1, float_list(n, d), objective(p, d), it);
        }
        if (!nfree) { /* every joint at a bound: free those that move phi toward b */
            int side = phi > b ? -1 : 1, any = 0;
            for (int i = 0; i < n; i++)
                if (status[i] == side && y2[i] > 0.0) {
                    status[i] = 0;
                    any = 1;
                }
            if (!any) CFAIL(it);
            continue;
        }
        double inv[NMAX][NMAX], hess[NMAX][NMAX];
        chol_inverse(n, chol, inv);
        double two_lam = 2.0 * lam;
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) hess[i][j] = two_lam * y[i] * y[j] * inv[i][j];
        for (int i = 0; i < n; i++) hess[i][i] += two_c[i];
        double step[NMAX] = {0.0}, d_lam;
        int held[NMAX], nheld = 0;
        for (;;) {
            double rhs_g[NMAX], a_f[NMAX], x1[NMAX], x2[NMAX], p_f[NMAX], wm[NMAX][NMAX], w_chol[NMAX][NMAX];
            for (int q = 0; q < nfree; q++) {
                int i = free[q];
                double s = 0.0;
                for (int k = 0; k < nheld; k++) s += hess[i][held[k]] * step[held[k]];
                rhs_g[q] = -g[i] - s;
            }
            double s = 0.0;
            for (int k = 0; k < nheld; k++) s += y2[held[k]] * step[held[k]];
            double rhs_c = b - phi + s;
            for (int q = 0; q < nfree; q++)
                for (int r = 0; r < nfree; r++) wm[q][r] = hess[free[q]][free[r]];
            if (!cholesky(nfree, wm, NULL, w_chol)) CFAIL(it);
            chol_solve(nfree, w_chol, rhs_g, x1);
            for (int q = 0; q < nfree; q++) a_f[q] = y2[free[q]];
            chol_solve(nfree, w_chol, a_f, x2);
            double den = 0.0, ax1 = 0.0;
            for (int q = 0; q < nfree; q++) den += a_f[q] * x2[q];
            if (!(den > 0.0)) CFAIL(it);
            for (int q = 0; q < nfree; q++) ax1 += a_f[q] * x1[q];
            d_lam = -(rhs_c + ax1) / den;
            for (int q = 0; q < nfree; q++) p_f[q] = x1[q] + d_lam * x2[q];
            int k_bad = -1, side = 0;
            double worst = kkt_tol;
            for (int q = 0; q < nfree; q++) {
                int i = free[q];
                double nw = d[i] + p_f[q];
                double over = (nw - p->hi[i]) / p->hi[i], under = (p->lo[i] - nw) / p->lo[i];
                if (over > worst) {
                    k_bad = q;
                    worst = over;
                    side = 1;
                }
                if (under > worst) {
                    k_bad = q;
                    worst = under;
                    side = -1;
                }
            }
            if (k_bad < 0) {
                for (int q = 0; q < nfree; q++) step[free[q]] = p_f[q];
                break;
            }
            int j = free[k_bad]; /* held at the bound it crossed, for this step and after */
            for (int q = k_bad; q < nfree - 1; q++) free[q] = free[q + 1];
            nfree--;
            status[j] = side;
            step[j] = (side == 1 ? p->hi[j] : p->lo[j]) - d[j];
            held[nheld++] = j;
            if (!nfree) {
                d_lam = 0.0;
                break;
            }
        }
        nu = py_max(nu, 2.0 * fabs(lam + d_lam) * b + 1e-12 * scale_f);
        double viol = fabs(phi - b) / b;
        double m0 = objective(p, d) + nu * viol;
        double slope = 0.0;
        for (int i = 0; i < n; i++) slope += grad_f[i] * step[i];
        slope -= nu * viol;
        double alpha = 1.0, trial[NMAX], phi_t = INFINITY, chol_t[NMAX][NMAX], y_t[NMAX];
        int corrected = 0;
        for (;;) {
            for (int i = 0; i < n; i++) {
                double x = d[i] + alpha * step[i];
                trial[i] = x < p->lo[i] ? p->lo[i] : x > p->hi[i] ? p->hi[i] : x;
            }
            if (phi_floats(p, trial, &phi_t, chol_t, y_t)) {
                double m_t = objective(p, trial) + nu * fabs(phi_t - b) / b;
                if (m_t <= m0 + 1e-4 * alpha * py_min(slope, 0.0) + 1e-14 * fabs(m0)) break;
                if (alpha == 1.0 && nfree) { /* corrected back onto phi = b */
                    double soc[NMAX], phi_c, chol_c[NMAX][NMAX], y_c[NMAX];
                    if (onto_level(p, b, trial, phi_t, y_t, free, nfree, corrections, kkt_tol, soc, &phi_c,
                                   chol_c, y_c) &&
                        objective(p, soc) + nu * fabs(phi_c - b) / b <=
                            m0 + 1e-4 * py_min(slope, 0.0) + 1e-14 * fabs(m0)) {
                        memcpy(trial, soc, sizeof trial);
                        phi_t = phi_c;
                        memcpy(chol_t, chol_c, sizeof chol_t);
                        memcpy(y_t, y_c, sizeof y_t);
                        corrected = 1;
                        break;
                    }
                }
            }
            alpha *= 0.5;
            if (alpha < 1e-12) CFAIL(it);
        }
        double lam_before = lam;
        lam = py_max(lam + alpha * d_lam, 0.1 * lam);
        if (corrected) { /* on phi = b, the primal step ahead of the multiplier: both estimated again */
            lam = -1.0;
            nu = 0.0;
        }
        double moved = fabs(trial[0] - d[0]);
        for (int i = 1; i < n; i++) moved = py_max(moved, fabs(trial[i] - d[i]));
        edge = (breaks && fabs(phi_t - b) > edge_ratio * fabs(phi - b)) ? edge + 1 : 0;
        if (edge >= edge_steps) CFAIL(it); /* heading for the edge of stability */
        memcpy(d, trial, sizeof d);
        memcpy(chol, chol_t, sizeof chol);
        phi = phi_t;
        memcpy(y, y_t, sizeof y);
        if (moved <= 1e-13 * max_abs(n, d) && fabs(lam - lam_before) <= 1e-12 * lam) {
            still += 1;
            if (still >= still_max) CFAIL(it); /* stuck on this face */
        } else {
            still = 0;
        }
        crawl = alpha < crawl_cut ? crawl + 1 : 0;
        if (crawl >= crawl_steps) CFAIL(it); /* creeping */
        for (int k = 0; k < nheld; k++) { /* a shortened step left a joint short of its bound */
            int j = held[k];
            if (d[j] != (status[j] == 1 ? p->hi[j] : p->lo[j])) status[j] = 0;
        }
    }
    CFAIL(max_newton);
#undef CFAIL
}

/* least_change.soften_set: base with the given joints softened together, D_S = base_S - tau
 * (base_S - lo_S), tau in [0, 1] such that phi = b (from the stiff side), by regula falsi with
 * the Illinois modification; the same operations in the same order as the Python function (its
 * phi_factor is the loops' and phi_factor4's floats). Returns D, or None where even tau = 1 (or
 * the edge of stability) does not soften enough. */
static PyObject *soften_set(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"joints", "base", "w", "h", "b", "lo", NULL};
    PyObject *joints_in, *base_in, *w_in, *h_in, *lo_in;
    double b;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOdO", kwlist, &joints_in, &base_in, &w_in, &h_in, &b, &lo_in))
        return NULL;
    Py_ssize_t nn = PySequence_Size(w_in);
    if (nn < 1 || nn > NMAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "soften_set: 1-%d joints, got %zd", NMAX, nn);
        return NULL;
    }
    const int n = (int)nn;
    double base[NMAX], w[NMAX], h[NMAX][NMAX], lo[NMAX], chol[NMAX][NMAX];
    if (read_vector(base_in, n, base, "base") < 0 || read_vector(w_in, n, w, "w") < 0 ||
        read_matrix(h_in, n, h, "h") < 0 || read_vector(lo_in, n, lo, "lo") < 0)
        return NULL;
    int sel[NMAX] = {0};
    PyObject *seq = PySequence_Fast(joints_in, "joints");
    if (!seq) return NULL;
    for (Py_ssize_t a = 0; a < PySequence_Fast_GET_SIZE(seq); a++) {
        long v;
        if (fast_long(seq, a, PySequence_Fast_GET_SIZE(seq), &v, "joints") < 0) {
            Py_DECREF(seq);
            return NULL;
        }
        if (v < 0 || v >= n) {
            Py_DECREF(seq);
            return PyErr_Format(PyExc_ValueError, "soften_set: joints 0-%d", n - 1);
        }
        sel[v] = 1;
    }
    Py_DECREF(seq);
    double gap[NMAX], d[NMAX], phi;
    for (int i = 0; i < n; i++) {
        gap[i] = sel[i] ? base[i] - lo[i] : 0.0;
        d[i] = sel[i] ? lo[i] : base[i];
    }
#define SOFTENED(tau, out)                                                                                 \
    for (int i = 0; i < n; i++) (out)[i] = gap[i] != 0.0 || isnan(gap[i]) ? base[i] - (tau) * gap[i] : base[i]
    phi_factor(n, h, w, d, &phi, chol);
    double f_low = phi - b; /* at tau = 1 (+inf: unstable) */
    if (f_low < 0.0) Py_RETURN_NONE;
    double low = 1.0, top = 0.0; /* tau: phi(top) <= b < phi(low) */
    phi_factor(n, h, w, base, &phi, chol);
    double f_top = phi - b;
    if (f_top >= 0.0) return float_list(n, base); /* the base is (just) soft enough */
    double gap_top = -f_top;
    int side = 0;
    const double width = 9.5367431640625e-07; /* 2.0 ** -20 */
    for (int it = 0; it < 40; it++) {
        if (low - top <= width || gap_top <= 1e-9 * b) break;
        double mid;
        if (isfinite(f_low)) {
            mid = top - f_top * (low - top) / (f_low - f_top);
            if (!(top < mid && mid < low)) mid = 0.5 * (low + top);
        } else
            mid = 0.5 * (low + top);
        double dm[NMAX];
        SOFTENED(mid, dm);
        phi_factor(n, h, w, dm, &phi, chol);
        const double f_mid = phi - b;
        if (f_mid > 0.0) {
            low = mid;
            f_low = f_mid;
            if (side == -1) f_top *= 0.5;
            side = -1;
        } else {
            top = mid;
            f_top = f_mid;
            gap_top = -f_mid;
            if (side == 1) f_low *= 0.5;
            side = 1;
        }
    }
    double out[NMAX];
    SOFTENED(top, out);
#undef SOFTENED
    return float_list(n, out);
}

static PyMethodDef methods[] = {
    {"kkt_newton", (PyCFunction)(void (*)(void))kkt_newton, METH_VARARGS | METH_KEYWORDS,
     "least_change._kkt_newton's method for one start, compiled (see the module's source)."},
    {"convex_newton", (PyCFunction)(void (*)(void))convex_newton, METH_VARARGS | METH_KEYWORDS,
     "least_change.least_change_convex's primal-dual Newton method, compiled (see the module's source)."},
    {"soften_set", (PyCFunction)(void (*)(void))soften_set, METH_VARARGS | METH_KEYWORDS,
     "least_change.soften_set, compiled (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_least_change_newton",
    "Least change's Newton method for one start, compiled: exoserve.planning.least_change uses it "
    "where it was built (the Python function is its reference and fallback).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__least_change_newton(void) {
    if (init_py_hypot() < 0) return NULL;
    return PyModule_Create(&module);
}
