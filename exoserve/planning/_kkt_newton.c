/* The KKT finish's Newton method on one active set, compiled (exoserve.planning.kkt_polish._newton).
 *
 * The unknowns are D on the free joints F, the multipliers mu of the binding bounds A and,
 * where the margin binds, u (the margin's null vector scaled by its multiplier); the residual:
 *   (g_i - sum_{j in A} mu_j s_j y_{j,i}^2 - u_i^2) / g_scale   for i in F,
 *   phi_j(D) / b_j - 1                                          for j in A,
 *   ((D + H - m I) u)_r / u_scale                                for every joint r (margin),
 * with y_j = (D + H)^-1 w_j and u_scale = scale_d max(max |u_i|, 1e-300). Newton's method on it
 * from the caller's start (whole steps, or each shortened until the residual falls: damped),
 * with the Python function's give-up rules, as the Python function computes it (its loops, and
 * the written-out _state4 and _jacobian4, which are the same floats): the same floating-point
 * operations in the same order (-ffp-contract=off), so the same iterates, bit for bit
 * (tests/test_kkt_newton_native.py). The Python function keeps the start (the multipliers'
 * least-squares fit) and the answer, and stays the reference: it runs its own loop where this
 * module was not built, with kkt_polish._NATIVE False, at more than 4 joints or 8 bounds.
 *
 * Units as in kkt_polish.py: D, H, the margin m and scale_d [N m/rad], w_j [m/rad], b_j [m/N],
 * g the objective's gradient (unit-free per N m/rad), s_j the senses (+1 or -1).
 *
 * newton(h, g, ws, bs, senses, free_idx, active_idx, margin, scale_d, g_scale, margin_binds,
 *        x, mu, u, damped, max_steps, quadratic_by, quadratic_left, tolerance, least_damping)
 *   -> (code, x, mu, u, steps, ys, diverged)   code 1 converged (x, mu, u, ys its answer), 0 not
 */
#include "_small_linalg.h"

#define MMAX 8
#define KMAX (NMAX + MMAX + NMAX) /* unknowns */

typedef struct {
    int n, m, nf, na, nu, size, margin_binds;
    int fl[NMAX], al[MMAX];
    double h[NMAX][NMAX], g[NMAX], ws[MMAX][NMAX], bs[MMAX], s[MMAX];
    double margin, scale_d, g_scale;
} Kkt;

/* What state() found at (x, mu, u): the residual and what the Jacobian needs. */
typedef struct {
    double r[KMAX], inv[NMAX][NMAX], ys[MMAX][NMAX], u_scale;
} State;

static inline double dot0(int n, const double *a, const double *b) {
    double s = 0.0;
    for (int i = 0; i < n; i++) s = s + a[i] * b[i];
    return s;
}

/* Python's max(map(abs, v)): the first of the largest. */
static inline double py_max_abs(int n, const double *v) {
    double m = fabs(v[0]);
    for (int i = 1; i < n; i++)
        if (fabs(v[i]) > m) m = fabs(v[i]);
    return m;
}

/* The scaled KKT residual at (x, mu, u) (the Python function's state()): 0 where D + H is not
 * positive definite, a square overflows (x ** 2 raises there, which the caller takes as None) or
 * the residual is not finite. */
static int state(const Kkt *K, const double *x, const double *mu, const double *u, State *S) {
    const int n = K->n, nf = K->nf, na = K->na;
    double chol[NMAX][NMAX];
    if (!cholesky(n, (double (*)[NMAX])K->h, x, chol)) return 0;
    chol_inverse(n, chol, S->inv);
    for (int j = 0; j < K->m; j++)
        for (int i = 0; i < n; i++) S->ys[j][i] = dot0(n, S->inv[i], K->ws[j]);
    S->u_scale = K->margin_binds ? K->scale_d * py_max(py_max_abs(n, u), 1e-300) : 1.0;
    int overflow = 0;
    for (int a = 0; a < nf; a++) {
        const int i = K->fl[a];
        double sum = 0.0;
        for (int c = 0; c < na; c++) {
            const int j = K->al[c];
            sum = sum + mu[c] * K->s[j] * py_square(S->ys[j][i], &overflow);
        }
        double stat = K->g[i] - sum;
        if (K->margin_binds) stat -= u[i] * u[i];
        S->r[a] = stat / K->g_scale;
    }
    if (overflow) return 0;
    for (int c = 0; c < na; c++) {
        const int j = K->al[c];
        S->r[nf + c] = dot0(n, K->ws[j], S->ys[j]) / K->bs[j] - 1.0;
    }
    if (K->margin_binds)
        for (int row = 0; row < n; row++)
            S->r[nf + na + row] = (dot0(n, K->h[row], u) + (x[row] - K->margin) * u[row]) / S->u_scale;
    for (int k = 0; k < K->size; k++)
        if (!isfinite(S->r[k])) return 0;
    return 1;
}

/* The residual's Jacobian at (x, mu, u) (the Python function's jacobian()), as an augmented
 * matrix whose last column is -r. */
static void jacobian(const Kkt *K, const double *x, const double *mu, const double *u, const State *S,
                     double jac[][KMAX + 1]) {
    const int n = K->n, nf = K->nf, na = K->na, size = K->size;
    int overflow = 0; /* (never set: state() squared the same entries) */
    for (int a = 0; a < size; a++)
        for (int b = 0; b <= size; b++) jac[a][b] = 0.0;
    for (int a = 0; a < nf; a++) { /* stationarity rows (scaled by 1/g_scale) */
        const int i = K->fl[a];
        for (int b = 0; b < nf; b++) {
            const int k = K->fl[b];
            double sum = 0.0;
            for (int c = 0; c < na; c++) {
                const int j = K->al[c];
                sum = sum + 2.0 * mu[c] * K->s[j] * S->ys[j][i] * S->ys[j][k];
            }
            jac[a][b] = sum * (S->inv[i][k] / K->g_scale);
        }
        for (int c = 0; c < na; c++) {
            const int j = K->al[c];
            jac[a][nf + c] = -K->s[j] * py_square(S->ys[j][i], &overflow) / K->g_scale;
        }
        if (K->margin_binds) jac[a][nf + na + i] = -2.0 * u[i] / K->g_scale;
    }
    for (int c = 0; c < na; c++) { /* d phi_j / dD_k = -y_jk^2 */
        const int j = K->al[c];
        for (int b = 0; b < nf; b++) {
            const int k = K->fl[b];
            jac[nf + c][b] = -py_square(S->ys[j][k], &overflow) / K->bs[j];
        }
    }
    if (K->margin_binds) { /* (D + H - m I) u: d/dD_k = e_k u_k, d/du = D + H - m I */
        for (int rr = 0; rr < n; rr++)
            for (int k = 0; k < n; k++)
                jac[nf + na + rr][nf + na + k] = (K->h[rr][k] + (k == rr ? x[rr] - K->margin : 0.0)) / S->u_scale;
        for (int b = 0; b < nf; b++) {
            const int k = K->fl[b];
            jac[nf + na + k][b] = u[k] / S->u_scale;
        }
    }
    for (int a = 0; a < size; a++) jac[a][size] = -S->r[a];
}

/* small_linalg.gauss_solve at up to KMAX unknowns (the header's, at its larger size). */
DEFINE_GAUSS_SOLVE(gauss_solve_k, KMAX + 1)

static int read_indices(PyObject *obj, int limit, int count_max, int *out, int *count, const char *name) {
    PyObject *seq = PySequence_Fast(obj, name);
    if (!seq) return -1;
    Py_ssize_t len = PySequence_Fast_GET_SIZE(seq);
    if (len > count_max) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: at most %d entries", name, count_max);
        return -1;
    }
    for (Py_ssize_t a = 0; a < len; a++) {
        long v;
        if (fast_long(seq, a, len, &v, name) < 0) {
            Py_DECREF(seq);
            return -1;
        }
        if (v < 0 || v >= limit) {
            Py_DECREF(seq);
            PyErr_Format(PyExc_ValueError, "%s: indices 0-%d", name, limit - 1);
            return -1;
        }
        out[a] = (int)v;
    }
    *count = (int)len;
    Py_DECREF(seq);
    return 0;
}

static PyObject *newton(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"h", "g", "ws", "bs", "senses", "free_idx", "active_idx", "margin", "scale_d",
                             "g_scale", "margin_binds", "x", "mu", "u", "damped", "max_steps", "quadratic_by",
                             "quadratic_left", "tolerance", "least_damping", NULL};
    PyObject *h, *g, *ws, *bs, *senses, *free_idx, *active_idx, *x_in, *mu_in, *u_in;
    double margin, scale_d, g_scale, quadratic_left, tolerance, least_damping;
    int margin_binds, damped, max_steps, quadratic_by;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOdddpOOOpiiddd", kwlist, &h, &g, &ws, &bs, &senses,
                                     &free_idx, &active_idx, &margin, &scale_d, &g_scale, &margin_binds, &x_in,
                                     &mu_in, &u_in, &damped, &max_steps, &quadratic_by, &quadratic_left, &tolerance,
                                     &least_damping))
        return NULL;
    Kkt KK;
    Kkt *K = &KK;
    Py_ssize_t nn = PySequence_Size(g), mm = PySequence_Size(bs);
    if (nn < 1 || nn > NMAX || mm < 0 || mm > MMAX) {
        if (!PyErr_Occurred())
            PyErr_Format(PyExc_ValueError, "KKT Newton: 1-%d joints and 0-%d bounds, got %zd and %zd", NMAX, MMAX, nn,
                         mm);
        return NULL;
    }
    const int n = (int)nn;
    K->n = n;
    K->m = (int)mm;
    K->margin = margin;
    K->scale_d = scale_d;
    K->g_scale = g_scale;
    K->margin_binds = margin_binds;
    if (read_vector(g, n, K->g, "g") < 0 || read_matrix(h, n, K->h, "h") < 0 || read_vector(bs, K->m, K->bs, "bs") < 0 ||
        read_vector(senses, K->m, K->s, "senses") < 0)
        return NULL;
    {
        PyObject *rows = PySequence_Fast(ws, "ws");
        if (!rows) return NULL;
        if (PySequence_Fast_GET_SIZE(rows) != K->m) {
            Py_DECREF(rows);
            return PyErr_Format(PyExc_ValueError, "ws: expected %d rows", K->m);
        }
        for (int j = 0; j < K->m; j++)
            if (fast_row(rows, j, K->m, n, K->ws[j], "ws") < 0) {
                Py_DECREF(rows);
                return NULL;
            }
        Py_DECREF(rows);
    }
    if (read_indices(free_idx, n, NMAX, K->fl, &K->nf, "free_idx") < 0 ||
        read_indices(active_idx, K->m > 0 ? K->m : 1, MMAX, K->al, &K->na, "active_idx") < 0)
        return NULL;
    if (K->m == 0 && K->na > 0) return PyErr_Format(PyExc_ValueError, "active_idx: no bounds to bind");
    K->nu = margin_binds ? n : 0;
    K->size = K->nf + K->na + K->nu;
    if (K->size < 1) return PyErr_Format(PyExc_ValueError, "KKT Newton: no unknowns");
    double x[NMAX], mu[MMAX], u[NMAX];
    if (read_vector(x_in, n, x, "x") < 0 || read_vector(mu_in, K->na, mu, "mu") < 0) return NULL;
    Py_ssize_t nu_in = PySequence_Size(u_in);
    if (nu_in != K->nu) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "u: expected %d entries", K->nu);
        return NULL;
    }
    if (K->nu && read_vector(u_in, n, u, "u") < 0) return NULL;
    const int nf = K->nf, na = K->na, size = K->size;

    int code = 0, diverged = 0, steps = 0;
    State now, trial;
    memset(&now, 0, sizeof now);
    if (!state(K, x, mu, u, &now)) goto done;
    int full = 0; /* whole steps since the last shortened one (damped) */
    double last = INFINITY;
    const double first = py_max_abs(size, now.r);
    for (int it = 0; it < max_steps; it++) {
        const double size_r = py_max_abs(size, now.r);
        if (size_r <= tolerance || (size_r <= 1e2 * tolerance && size_r >= 0.5 * last)) {
            code = 1; /* converged (or stalled) */
            goto done;
        }
        if ((damped ? full : steps) >= quadratic_by && size_r > quadratic_left) {
            diverged = size_r > first; /* (whole steps that ended above where they began) */
            goto done;
        }
        last = size_r;
        double jac[KMAX][KMAX + 1], delta[KMAX];
        jacobian(K, x, mu, u, &now, jac);
        if (!gauss_solve_k(size, jac, delta)) goto done;
        steps += 1;
        double alpha = 1.0, x_t[NMAX], mu_t[MMAX], u_t[NMAX];
        for (;;) {
            memcpy(x_t, x, sizeof x);
            for (int b = 0; b < nf; b++) x_t[K->fl[b]] += alpha * delta[b];
            for (int c = 0; c < na; c++) mu_t[c] = mu[c] + alpha * delta[nf + c];
            if (margin_binds)
                for (int k = 0; k < n; k++) u_t[k] = u[k] + alpha * delta[nf + na + k];
            else
                memcpy(u_t, u, sizeof u);
            const int ok = state(K, x_t, mu_t, u_t, &trial);
            if (!damped) {
                if (!ok) { /* a full step out of the stable set: too far off */
                    diverged = 1;
                    goto done;
                }
                break;
            }
            /* damped: the step shortened until the residual falls (its largest entry) */
            if (ok && py_max_abs(size, trial.r) <= (1.0 - 1e-4 * alpha) * size_r) break;
            alpha *= 0.5;
            if (alpha < least_damping) goto done;
        }
        full = alpha == 1.0 ? full + 1 : 0;
        memcpy(x, x_t, sizeof x);
        memcpy(mu, mu_t, sizeof mu);
        memcpy(u, u_t, sizeof u);
        now = trial;
    }
done:;
    PyObject *xl = float_list(n, x), *mul = float_list(na, mu), *ul = float_list(K->nu, u);
    PyObject *ysl = PyList_New(K->m);
    if (!xl || !mul || !ul || !ysl) goto fail;
    for (int j = 0; j < K->m; j++) {
        PyObject *row = float_list(n, now.ys[j]);
        if (!row) goto fail;
        PyList_SET_ITEM(ysl, j, row);
    }
    return Py_BuildValue("(iNNNiNi)", code, xl, mul, ul, steps, ysl, diverged);
fail:
    Py_XDECREF(xl);
    Py_XDECREF(mul);
    Py_XDECREF(ul);
    Py_XDECREF(ysl);
    return NULL;
}

static PyMethodDef methods[] = {
    {"newton", (PyCFunction)(void (*)(void))newton, METH_VARARGS | METH_KEYWORDS,
     "The KKT finish's Newton method on one active set (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kkt_newton",
    "The KKT finish's Newton method on one active set, compiled: exoserve.planning.kkt_polish uses it "
    "where it was built (its Python loop is its reference and fallback).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kkt_newton(void) { return PyModule_Create(&module); }
