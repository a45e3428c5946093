/* The reaching barrier's centring and predictor, compiled
 * (exoserve.planning.stability_margin.least_pressure_reaching).
 *
 * The barrier t g.D - sum log(D_i - lo_i) - sum log(hi_i - D_i) - log(phi(D)/b - 1)
 * - log det(D + H - m I) over the free joints, as the Python function computes it: one centring
 * (damped Newton steps on it at a fixed t, the Hessian shifted until positive definite, a
 * backtracking line search from 99 % of the box's room) and the predictor along the central path
 * to the next t, with the same floating-point operations in the same order (the Python loops'
 * and written-out kernels' order; -ffp-contract=off), so the same iterates, bit for bit
 * (tests/test_reaching_native.py). The Python function keeps the outer loop (t, the KKT finish
 * and the answer) and stays the reference: it runs its own centring where this module was not
 * built and with stability_margin._NATIVE False.
 *
 * Units as in stability_margin.py: D, its box, H and the margin m [N m/rad], w [m/rad], b [m/N],
 * g the objective's gradient (beta / beta.hi, unit-free per N m/rad).
 *
 * centre(g, w, h, lo, hi, free, margin, b, d, t, value0, steps, max_newton, budget, centred, check,
 *        timed_out) -> (code, d, value0, steps)   code 0 centred (or stopped), 1 the budget was
 *        spent before the step, 2 timed out at d
 * predict(g, w, h, lo, hi, free, margin, b, d, value0, t, t_next) -> (d, value0)
 */
#include "_small_linalg.h"

typedef struct {
    int n, nfree;
    int free[NMAX], free_j[NMAX];
    double g[NMAX], w[NMAX], h[NMAX][NMAX], h_margin[NMAX][NMAX], lo[NMAX], hi[NMAX], b;
} Barrier;

/* sum(a_i b_i): written out at 4 joints without sum()'s leading 0 (stability_margin._dot4),
 * else from 0.0 as sum() adds floats. */
static double dot(int n, const double *a, const double *b) {
    if (n == 4) return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    double s = 0.0;
    for (int i = 0; i < n; i++) s += a[i] * b[i];
    return s;
}

static double log_diag(int n, double l[][NMAX]) {
    if (n == 4) return log(l[0][0]) + log(l[1][1]) + log(l[2][2]) + log(l[3][3]);
    double s = 0.0;
    for (int i = 0; i < n; i++) s += log(l[i][i]);
    return s;
}

/* The barrier's value at d (+inf outside its domain), and the factors of D + H - m I and D + H. */
static double barrier_value(const Barrier *B, const double *d, double chol_m[][NMAX], double chol_d[][NMAX]) {
    double total = 0.0;
    for (int q = 0; q < B->nfree; q++) {
        int i = B->free_j[q];
        double below = d[i] - B->lo[i], above = B->hi[i] - d[i];
        if (!(below > 0.0 && above > 0.0)) return INFINITY;
        total -= log(below) + log(above);
    }
    if (!cholesky(B->n, (double (*)[NMAX])B->h_margin, d, chol_m)) return INFINITY;
    double phi;
    if (!phi_factor(B->n, (double (*)[NMAX])B->h, B->w, d, &phi, chol_d)) return INFINITY;
    double r = phi / B->b - 1.0;
    if (!(r > 0.0)) return INFINITY;
    return total - log(r) - 2.0 * log_diag(B->n, chol_m);
}

/* The barrier's gradient (without t g) and its Hessian's factor, pinned joints the identity's,
 * shifted until positive definite (stability_margin's newton_matrix). 0 where no shift made it,
 * -1 with Python's OverflowError set where a square overflows (as x ** 2 raises). */
static int newton_matrix(const Barrier *B, const double *d, double chol_m[][NMAX], double chol_d[][NMAX],
                         double *grad, double chol[][NMAX]) {
    const int n = B->n;
    double y[NMAX], inv[NMAX][NMAX], n_inv[NMAX][NMAX], hess[NMAX][NMAX];
    chol_solve(n, chol_d, B->w, y);
    double phi = dot(n, B->w, y);
    chol_inverse(n, chol_d, inv);
    chol_inverse(n, chol_m, n_inv);
    double br = B->b * (phi / B->b - 1.0);
    double y2[NMAX];
    for (int i = 0; i < n; i++) y2[i] = y[i] * y[i];
    for (int i = 0; i < n; i++) grad[i] = y2[i] / br - n_inv[i][i];
    double br2 = br * br;
    int overflow = 0;
    for (int i = 0; i < n; i++)
        for (int j = i; j < n; j++) {
            double m_ij = n_inv[i][j];
            hess[i][j] = hess[j][i] = y2[i] * y2[j] / br2 - 2.0 * y[i] * y[j] * inv[i][j] / br + py_square(m_ij, &overflow);
        }
    if (overflow) {
        set_square_overflow();
        return -1;
    }
    for (int q = 0; q < B->nfree; q++) {
        int i = B->free_j[q];
        double below = d[i] - B->lo[i], above = B->hi[i] - d[i];
        grad[i] += 1.0 / above - 1.0 / below;
        hess[i][i] += 1.0 / (below * below) + 1.0 / (above * above);
    }
    for (int i = 0; i < n; i++)
        if (!B->free[i]) {
            for (int j = 0; j < n; j++) hess[i][j] = hess[j][i] = 0.0;
            hess[i][i] = 1.0;
        }
    double shift = 0.0, h_scale = NAN, diag[NMAX];
    for (int tries = 0; tries < 2000; tries++) {
        for (int i = 0; i < n; i++) diag[i] = shift;
        if (cholesky(n, hess, diag, chol)) return 1;
        if (h_scale != h_scale) {
            h_scale = fabs(hess[0][0]);
            for (int i = 0; i < n; i++)
                for (int j = 0; j < n; j++) h_scale = py_max(h_scale, fabs(hess[i][j]));
        }
        shift = py_max(4.0 * shift, 1e-10 * h_scale);
    }
    return 0;
}

static int read_barrier(Barrier *B, PyObject *g, PyObject *w, PyObject *h, PyObject *lo, PyObject *hi,
                        PyObject *free, double margin, double b) {
    Py_ssize_t nn = PySequence_Size(w);
    if (nn < 1 || nn > NMAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "reaching barrier: 1-%d joints, got %zd", NMAX, nn);
        return -1;
    }
    const int n = (int)nn;
    B->n = n;
    B->b = b;
    double fr[NMAX];
    if (read_vector(g, n, B->g, "g") < 0 || read_vector(w, n, B->w, "w") < 0 || read_vector(lo, n, B->lo, "lo") < 0 ||
        read_vector(hi, n, B->hi, "hi") < 0 || read_matrix(h, n, B->h, "h") < 0 || read_vector(free, n, fr, "free") < 0)
        return -1;
    B->nfree = 0;
    for (int i = 0; i < n; i++) {
        B->free[i] = fr[i] != 0.0;
        if (B->free[i]) B->free_j[B->nfree++] = i;
        for (int j = 0; j < n; j++) B->h_margin[i][j] = B->h[i][j] - (i == j ? margin : 0.0);
    }
    return 0;
}

/* The point d from Python, inside the barrier's domain, with its factors: 0, or -1 with an
 * exception set. */
static int read_point(const Barrier *B, const char *who, PyObject *d_in, double *d, double chol_m[][NMAX],
                      double chol_d[][NMAX]) {
    if (read_vector(d_in, B->n, d, "d") < 0) return -1;
    if (!isfinite(barrier_value(B, d, chol_m, chol_d))) {
        PyErr_Format(PyExc_ValueError, "%s: d is outside the barrier's domain", who);
        return -1;
    }
    return 0;
}

static PyObject *centre(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {
        "g", "w", "h", "lo", "hi", "free", "margin", "b", "d", "t", "value0", "steps", "max_newton",
        "budget", "centred", "check", "timed_out", NULL};
    PyObject *g, *w, *h, *lo, *hi, *free, *d_in, *check, *timed_out;
    double margin, b, t, value0, centred;
    int steps, max_newton, budget;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOddOddiiidOO", kwlist, &g, &w, &h, &lo, &hi, &free,
                                     &margin, &b, &d_in, &t, &value0, &steps, &max_newton, &budget, &centred,
                                     &check, &timed_out))
        return NULL;
    Barrier BB;
    const Barrier *B = &BB;
    if (read_barrier(&BB, g, w, h, lo, hi, free, margin, b) < 0) return NULL;
    const int n = B->n;
    double d[NMAX], chol_m[NMAX][NMAX], chol_d[NMAX][NMAX];
    if (read_point(B, "centre", d_in, d, chol_m, chol_d) < 0) return NULL;
    int code = 0;
    double current = t * dot(n, B->g, d) + value0;
    for (int k = 0; k < max_newton; k++) {
        int rc = call_check(check, timed_out);
        if (rc < 0) return NULL;
        if (rc == 1) {
            code = 2;
            break;
        }
        if (steps >= budget) {
            code = 1;
            break;
        }
        double b_grad[NMAX], chol[NMAX][NMAX];
        const int made = newton_matrix(B, d, chol_m, chol_d, b_grad, chol);
        if (made < 0) return NULL;
        if (!made) {
            PyErr_SetString(PyExc_ArithmeticError, "centre: no shift made the barrier's Hessian positive definite");
            return NULL;
        }
        double grad[NMAX], step[NMAX];
        for (int i = 0; i < n; i++) grad[i] = B->free[i] ? t * B->g[i] + b_grad[i] : 0.0;
        chol_solve(n, chol, grad, step);
        for (int i = 0; i < n; i++) step[i] = -step[i];
        double decrement = -dot(n, grad, step);
        steps += 1;
        if (decrement <= centred * py_max(1.0, fabs(current))) break;
        double alpha = py_min(1.0, 0.99 * box_room(B->nfree, B->free_j, B->lo, B->hi, d, step)); /* 99 % of the room in the box */
        double trial[NMAX], cm_t[NMAX][NMAX], cd_t[NMAX][NMAX], bv_trial = INFINITY, v_trial = INFINITY;
        int accepted = 0;
        while (alpha > 1e-14) {
            for (int i = 0; i < n; i++) trial[i] = d[i] + alpha * step[i];
            bv_trial = barrier_value(B, trial, cm_t, cd_t);
            v_trial = t * dot(n, B->g, trial) + bv_trial;
            if (v_trial <= current - 0.25 * alpha * decrement) {
                accepted = 1;
                break;
            }
            alpha *= 0.5;
        }
        if (!accepted) break;
        double moved = alpha * max_abs(n, step);
        memcpy(d, trial, sizeof d);
        memcpy(chol_m, cm_t, sizeof chol_m);
        memcpy(chol_d, cd_t, sizeof chol_d);
        current = v_trial;
        value0 = bv_trial;
        if (moved <= 1e-13 * max_abs(n, d)) break; /* no progress in double precision */
    }
    PyObject *dl = float_list(n, d);
    if (!dl) return NULL;
    return Py_BuildValue("(iNdi)", code, dl, value0, steps);
}

static PyObject *predict(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {
        "g", "w", "h", "lo", "hi", "free", "margin", "b", "d", "value0", "t", "t_next", NULL};
    PyObject *g, *w, *h, *lo, *hi, *free, *d_in;
    double margin, b, value0, t, t_next;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOddOddd", kwlist, &g, &w, &h, &lo, &hi, &free, &margin,
                                     &b, &d_in, &value0, &t, &t_next))
        return NULL;
    Barrier BB;
    const Barrier *B = &BB;
    if (read_barrier(&BB, g, w, h, lo, hi, free, margin, b) < 0) return NULL;
    const int n = B->n;
    double d[NMAX], chol_m[NMAX][NMAX], chol_d[NMAX][NMAX];
    if (read_point(B, "predict", d_in, d, chol_m, chol_d) < 0) return NULL;
    double b_grad[NMAX], chol[NMAX][NMAX];
    const int made = newton_matrix(B, d, chol_m, chol_d, b_grad, chol);
    if (made < 0) return NULL;
    if (!made) {
        PyErr_SetString(PyExc_ArithmeticError, "predict: no shift made the barrier's Hessian positive definite");
        return NULL;
    }
    double rhs[NMAX], x_s[NMAX], step[NMAX];
    for (int i = 0; i < n; i++) rhs[i] = B->free[i] ? B->g[i] : 0.0;
    chol_solve(n, chol, rhs, x_s);
    for (int i = 0; i < n; i++) x_s[i] = t * t * x_s[i];
    double ds = 1.0 / t_next - 1.0 / t;
    for (int i = 0; i < n; i++) step[i] = ds * x_s[i];
    double alpha = py_min(1.0, 0.99 * box_room(B->nfree, B->free_j, B->lo, B->hi, d, step));
    double merit = t_next * dot(n, B->g, d) + value0;
    while (alpha > 1e-6) {
        double trial[NMAX], cm[NMAX][NMAX], cd[NMAX][NMAX];
        for (int i = 0; i < n; i++) trial[i] = d[i] + alpha * step[i];
        double bv = barrier_value(B, trial, cm, cd);
        if (t_next * dot(n, B->g, trial) + bv < merit) {
            PyObject *dl = float_list(n, trial);
            if (!dl) return NULL;
            return Py_BuildValue("(Nd)", dl, bv);
        }
        alpha *= 0.5;
    }
    PyObject *dl = float_list(n, d);
    if (!dl) return NULL;
    return Py_BuildValue("(Nd)", dl, value0);
}

static PyMethodDef methods[] = {
    {"centre", (PyCFunction)(void (*)(void))centre, METH_VARARGS | METH_KEYWORDS,
     "One centring of the reaching barrier (see the module's source)."},
    {"predict", (PyCFunction)(void (*)(void))predict, METH_VARARGS | METH_KEYWORDS,
     "The reaching barrier's predictor to the next t (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_reaching_barrier",
    "The reaching barrier's centring and predictor, compiled: exoserve.planning.stability_margin uses "
    "them where they were built (its Python centring is their reference and fallback).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__reaching_barrier(void) { return PyModule_Create(&module); }
