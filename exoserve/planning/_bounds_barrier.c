/* The bounds barrier's centring, compiled (exoserve.planning.barrier.solve_bounds).
 *
 * The barrier t f(D) - sum log(D_i - lo_i) - sum log(hi_i - D_i) - log det(D + H - m I)
 * - sum_j log(1 - phi_j(D) / b_j) over the free joints, phi_j(D) = w_j^T (D + H)^-1 w_j, with
 * f linear (g.D: least pressure) or smooth's separable quadratic
 * ((sum cc_i (D_i - t_i)^2 + g.D) / scale), as the Python function computes it: one centring
 * (damped Newton steps at a fixed t, the Newton system solved by Gaussian elimination with
 * partial pivoting, a backtracking line search from 99 % of the box's room) with the same
 * floating-point operations in the same order (the Python loops' and written-out kernels'
 * order; -ffp-contract=off), so the same iterates, bit for bit (tests/test_bounds_native.py).
 * The Python function keeps the rest (the start, t, the gap, the KKT finish, the predictor and
 * the answer) and stays the reference: it runs its own centring where this module was not built,
 * with barrier._NATIVE False, at more than 4 joints or more than 8 bounds.
 *
 * Units as in barrier.py: D, its box, H and the margin m [N m/rad], w_j [m/rad], b_j [m/N]; g
 * and cc in the objective's own units (unit-free per N m/rad once scaled).
 *
 * centre(linear, quadratic, ws, bs, lo, hi, h, margin, free, d, t, steps, max_newton, check,
 *        timed_out) -> (code, d, steps)
 *   code 0 centred (or stopped: no progress in double precision, max_newton steps), 2 timed out
 *   at d (check raised timed_out), 3 the Newton system was singular at d
 */
#include "_small_linalg.h"

#define MMAX 8 /* bounds */

typedef struct {
    int n, nfree, m, all_free, quadratic;
    int free[NMAX], free_j[NMAX];
    double lo[NMAX], hi[NMAX], h[NMAX][NMAX], h_margin[NMAX][NMAX];
    double ws[MMAX][NMAX], bs[MMAX];
    double linear[NMAX], cc[NMAX], target[NMAX], scale, obj_hess[NMAX];
} Bounds;

/* sum(a_i b_i) as sum() adds floats: from 0.0, left to right. */
static inline double dot0(int n, const double *a, const double *b) {
    double s = 0.0;
    for (int i = 0; i < n; i++) s = s + a[i] * b[i];
    return s;
}

/* f(D): the objective (barrier.solve_bounds's obj). */
static double objective(const Bounds *B, const double *x) {
    const int n = B->n;
    if (!B->quadratic) return dot0(n, B->linear, x);
    double quad = 0.0;
    for (int i = 0; i < n; i++) quad = quad + B->cc[i] * (x[i] - B->target[i]) * (x[i] - B->target[i]);
    return (quad + dot0(n, B->linear, x)) / B->scale;
}

/* What the barrier's value is built from at x: the factors and each bound's
 * (phi_j / b_j - 1, (D + H)^-1 w_j). */
typedef struct {
    double chol_m[NMAX][NMAX], chol_d[NMAX][NMAX];
    double val[MMAX], y[MMAX][NMAX];
} Found;

/* The barrier part's value at x (barrier._terms), with what its derivatives need; 0 outside
 * the domain. */
static int terms(const Bounds *B, const double *x, double *value, Found *F) {
    const int n = B->n;
    double v = 0.0;
    for (int q = 0; q < B->nfree; q++) {
        int i = B->free_j[q];
        double below = x[i] - B->lo[i], above = B->hi[i] - x[i];
        if (below <= 0.0 || above <= 0.0) return 0;
        v -= log(below) + log(above);
    }
    if (!cholesky(n, (double (*)[NMAX])B->h_margin, x, F->chol_m)) return 0;
    double logs = 0.0;
    for (int i = 0; i < n; i++) logs = logs + log(F->chol_m[i][i]);
    v -= 2.0 * logs;
    if (!cholesky(n, (double (*)[NMAX])B->h, x, F->chol_d)) return 0;
    for (int j = 0; j < B->m; j++) {
        chol_solve(n, F->chol_d, B->ws[j], F->y[j]);
        double val = dot0(n, B->ws[j], F->y[j]) / B->bs[j] - 1.0;
        if (!(val < 0.0)) return 0;
        v -= log(-val);
        F->val[j] = val;
    }
    *value = v;
    return 1;
}

/* The barrier part's gradient and Hessian at x from what terms found there (barrier._derivs
 * and _add_box); 0 with Python's OverflowError set where a square overflows (as x ** 2 raises). */
static int derivs(const Bounds *B, const double *x, Found *F, double *grad, double hess[][NMAX]) {
    const int n = B->n;
    double n_inv[NMAX][NMAX], inv[NMAX][NMAX];
    chol_inverse(n, F->chol_m, n_inv);
    chol_inverse(n, F->chol_d, inv);
    for (int i = 0; i < n; i++) grad[i] = -n_inv[i][i];
    int overflow = 0;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) hess[i][j] = py_square(n_inv[i][j], &overflow);
    if (overflow) {
        set_square_overflow();
        return 0;
    }
    for (int k = 0; k < B->m; k++) {
        const double val = F->val[k], b = B->bs[k];
        const double *y = F->y[k];
        double gr[NMAX];
        for (int i = 0; i < n; i++) gr[i] = -(y[i] * y[i]) / b;
        for (int i = 0; i < n; i++) {
            grad[i] = grad[i] + gr[i] / (-val);
            for (int j = 0; j < n; j++)
                hess[i][j] = hess[i][j] + (2.0 * y[i] * y[j] * inv[i][j] / b) / (-val) + gr[i] * gr[j] / (val * val);
        }
    }
    for (int q = 0; q < B->nfree; q++) {
        int i = B->free_j[q];
        double below = x[i] - B->lo[i], above = B->hi[i] - x[i];
        grad[i] += -1.0 / below + 1.0 / above;
        hess[i][i] += 1.0 / (below * below) + 1.0 / (above * above);
    }
    return 1;
}

static int read_bounds(Bounds *B, PyObject *linear, PyObject *quadratic, PyObject *ws, PyObject *bs, PyObject *lo,
                       PyObject *hi, PyObject *h, double margin, PyObject *free) {
    Py_ssize_t nn = PySequence_Size(lo);
    if (nn < 1 || nn > NMAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "bounds barrier: 1-%d joints, got %zd", NMAX, nn);
        return -1;
    }
    Py_ssize_t mm = PySequence_Size(ws);
    if (mm < 0 || mm > MMAX || PySequence_Size(bs) != mm) {
        if (!PyErr_Occurred())
            PyErr_Format(PyExc_ValueError, "bounds barrier: 0-%d bounds with one b each, got %zd", MMAX, mm);
        return -1;
    }
    const int n = (int)nn;
    B->n = n;
    B->m = (int)mm;
    double fr[NMAX];
    if (read_vector(linear, n, B->linear, "linear") < 0 || read_vector(lo, n, B->lo, "lo") < 0 ||
        read_vector(hi, n, B->hi, "hi") < 0 || read_matrix(h, n, B->h, "h") < 0 ||
        read_vector(free, n, fr, "free") < 0 || read_vector(bs, B->m, B->bs, "bs") < 0)
        return -1;
    for (int j = 0; j < B->m; j++) {
        PyObject *wj = PySequence_GetItem(ws, j);
        if (!wj) return -1;
        int rc = read_vector(wj, n, B->ws[j], "ws");
        Py_DECREF(wj);
        if (rc < 0) return -1;
    }
    B->quadratic = quadratic != Py_None;
    for (int i = 0; i < n; i++) B->obj_hess[i] = 0.0;
    if (B->quadratic) {
        PyObject *cc = NULL, *target = NULL;
        if (!PyArg_ParseTuple(quadratic, "OOd", &cc, &target, &B->scale)) return -1;
        if (read_vector(cc, n, B->cc, "cc") < 0 || read_vector(target, n, B->target, "t") < 0) return -1;
        for (int i = 0; i < n; i++) B->obj_hess[i] = 2.0 * B->cc[i] / B->scale;
    }
    B->nfree = 0;
    for (int i = 0; i < n; i++) {
        B->free[i] = fr[i] != 0.0;
        if (B->free[i]) B->free_j[B->nfree++] = i;
        for (int j = 0; j < n; j++) B->h_margin[i][j] = B->h[i][j] - (i == j ? margin : 0.0);
    }
    B->all_free = B->nfree == n;
    return 0;
}

static PyObject *centre(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"linear", "quadratic", "ws", "bs", "lo", "hi", "h", "margin", "free", "d",
                             "t", "steps", "max_newton", "check", "timed_out", NULL};
    PyObject *linear, *quadratic, *ws, *bs, *lo, *hi, *h, *free, *d_in, *check, *timed_out;
    double margin, t;
    int steps, max_newton;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOOOOdOOdiiOO", kwlist, &linear, &quadratic, &ws, &bs, &lo,
                                     &hi, &h, &margin, &free, &d_in, &t, &steps, &max_newton, &check, &timed_out))
        return NULL;
    Bounds BB;
    const Bounds *B = &BB;
    if (read_bounds(&BB, linear, quadratic, ws, bs, lo, hi, h, margin, free) < 0) return NULL;
    const int n = B->n;
    double d[NMAX], bvalue;
    Found found;
    if (read_vector(d_in, n, d, "d") < 0) return NULL;
    if (!terms(B, d, &bvalue, &found)) {
        PyErr_SetString(PyExc_ValueError, "centre: d is outside the barrier's domain");
        return NULL;
    }
    double b_grad[NMAX], b_hess[NMAX][NMAX];
    if (!derivs(B, d, &found, b_grad, b_hess)) return NULL;
    double f_d = objective(B, d);
    int code = 0;
    for (int k = 0; k < max_newton; k++) {
        int rc = call_check(check, timed_out);
        if (rc < 0) return NULL;
        if (rc == 1) {
            code = 2;
            break;
        }
        const double value = t * f_d + bvalue;
        double g_obj[NMAX], grad[NMAX];
        for (int i = 0; i < n; i++)
            g_obj[i] = B->quadratic ? (2.0 * B->cc[i] * (d[i] - B->target[i]) + B->linear[i]) / B->scale
                                    : B->linear[i];
        for (int i = 0; i < n; i++) grad[i] = B->free[i] ? t * g_obj[i] + b_grad[i] : 0.0;
        /* the Newton system: the Hessian of t f + barrier on the free joints (barrier's
         * newton_hessian: 1 on a held joint's diagonal, 0 elsewhere in its row and column) */
        double m[NMAX][NMAX + 2];
        for (int i = 0; i < n; i++) {
            for (int j = 0; j < n; j++) m[i][j] = (B->all_free || (B->free[i] && B->free[j])) ? b_hess[i][j] : 0.0;
            if (!B->free[i]) m[i][i] = 1.0;
            m[i][n] = grad[i];
        }
        for (int i = 0; i < n; i++)
            if (B->free[i] && B->obj_hess[i] != 0.0) m[i][i] += t * B->obj_hess[i];
        double step[NMAX];
        if (!gauss_solve(n, m, step)) {
            code = 3;
            break;
        }
        for (int i = 0; i < n; i++) step[i] = -step[i];
        double decrement = -dot0(n, grad, step);
        steps += 1;
        if (decrement <= 1e-14 * py_max(1.0, fabs(value))) break;
        double alpha = py_min(1.0, 0.99 * box_room(B->nfree, B->free_j, B->lo, B->hi, d, step)); /* 99 % of the room in the box */
        double longest = max_abs(n, step);
        if (alpha * longest <= 1e-13 * max_abs(n, d)) break; /* no progress in double precision */
        double trial[NMAX], bv_trial = 0.0, f_trial = 0.0;
        Found at_trial;
        int accepted = 0, timed = 0;
        while (alpha > 1e-14) {
            rc = call_check(check, timed_out);
            if (rc < 0) return NULL;
            if (rc == 1) {
                timed = 1;
                break;
            }
            for (int i = 0; i < n; i++) trial[i] = d[i] + alpha * step[i];
            if (terms(B, trial, &bv_trial, &at_trial)) {
                f_trial = objective(B, trial);
                if (t * f_trial + bv_trial <= value - 0.25 * alpha * decrement) {
                    accepted = 1;
                    break;
                }
            }
            alpha *= 0.5;
        }
        if (timed) {
            code = 2;
            break;
        }
        if (!accepted) break;
        double moved = alpha * longest;
        memcpy(d, trial, sizeof d);
        f_d = f_trial;
        bvalue = bv_trial;
        if (!derivs(B, d, &at_trial, b_grad, b_hess)) return NULL;
        if (moved <= 1e-13 * max_abs(n, d)) break; /* (as above) */
    }
    PyObject *dl = float_list(n, d);
    if (!dl) return NULL;
    return Py_BuildValue("(iNi)", code, dl, steps);
}

static PyMethodDef methods[] = {
    {"centre", (PyCFunction)(void (*)(void))centre, METH_VARARGS | METH_KEYWORDS,
     "One centring of the bounds barrier (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_bounds_barrier",
    "The bounds barrier's centring, compiled: exoserve.planning.barrier.solve_bounds uses it where it "
    "was built (its Python centring is its reference and fallback).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__bounds_barrier(void) { return PyModule_Create(&module); }
