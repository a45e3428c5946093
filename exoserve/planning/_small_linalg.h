/* The planner's compiled kernels' shared parts: the small dense linear algebra of
 * small_linalg.py (its loops, in their order: the same floats as the Python kernels, built with
 * -ffp-contract=off) and the conversions from and to Python lists. Included by each kernel's
 * module (static functions: one copy per module, nothing exported). Sizes up to NMAX joints. */
#ifndef EXOSERVE_SMALL_LINALG_H
#define EXOSERVE_SMALL_LINALG_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NMAX 4
/* x ** 2 as CPython computes it: the C library's pow(x, 2.0), which is not always x * x (glibc's
 * pow is not correctly rounded: about 1 in 1,000 random x differ in the last bit). The exponent
 * is read through a volatile so that the compiler does not fold the call into x * x. *overflow
 * is set where CPython raises OverflowError instead (a finite x whose square is not). */
static volatile double py_two = 2.0;
static inline double py_square(double x, int *overflow) {
    double r = pow(x, py_two);
    if (isinf(r) && isfinite(x)) *overflow = 1;
    return r;
}

/* The OverflowError CPython raises there (0 returned from an int function, NULL otherwise). */
static inline void set_square_overflow(void) {
    PyErr_SetString(PyExc_OverflowError, "(34, 'Numerical result out of range')");
}

/* -- small linear algebra: the loops of small_linalg.py, in their order -------------------- */

/* Cholesky factor of m (+ diag): 1 where positive definite. */
static inline int cholesky(int n, double m[][NMAX], const double *diag, double l[][NMAX]) {
    for (int j = 0; j < n; j++) {
        for (int i = 0; i < n; i++) l[j][i] = 0.0;
        for (int i = 0; i < j; i++) {
            double s = m[j][i];
            for (int k = 0; k < i; k++) s -= l[j][k] * l[i][k];
            l[j][i] = s / l[i][i];
        }
        double s = diag ? m[j][j] + diag[j] : m[j][j];
        for (int k = 0; k < j; k++) s -= l[j][k] * l[j][k];
        if (!(s > 0.0)) return 0;
        l[j][j] = sqrt(s);
    }
    return 1;
}

static inline void chol_solve(int n, double l[][NMAX], const double *rhs, double *x) {
    double z[NMAX];
    for (int i = 0; i < n; i++) {
        double s = rhs[i];
        for (int k = 0; k < i; k++) s -= l[i][k] * z[k];
        z[i] = s / l[i][i];
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = z[i];
        for (int k = i + 1; k < n; k++) s -= l[k][i] * x[k];
        x[i] = s / l[i][i];
    }
}

static inline void chol_inverse(int n, double l[][NMAX], double inv[][NMAX]) {
    double linv[NMAX][NMAX];
    memset(linv, 0, sizeof linv);
    for (int j = 0; j < n; j++) {
        linv[j][j] = 1.0 / l[j][j];
        for (int i = j + 1; i < n; i++) {
            double s = 0.0;
            for (int k = j; k < i; k++) s -= l[i][k] * linv[k][j];
            linv[i][j] = s / l[i][i];
        }
    }
    for (int i = 0; i < n; i++)
        for (int j = 0; j <= i; j++) {
            double s = 0.0;
            for (int k = i; k < n; k++) s += linv[k][i] * linv[k][j];
            inv[i][j] = s;
            inv[j][i] = s;
        }
}

/* phi = w^T (D + H)^-1 w and the factor of D + H; +inf (returns 0) where not positive definite. */
static inline int phi_factor(int n, double h[][NMAX], const double *w, const double *d, double *phi, double l[][NMAX]) {
    double z[NMAX];
    double acc = 0.0;
    for (int j = 0; j < n; j++) {
        for (int i = 0; i < n; i++) l[j][i] = 0.0;
        for (int i = 0; i < j; i++) {
            double s = h[j][i];
            for (int k = 0; k < i; k++) s -= l[j][k] * l[i][k];
            l[j][i] = s / l[i][i];
        }
        double s = h[j][j] + d[j];
        double t = w[j];
        for (int k = 0; k < j; k++) {
            s -= l[j][k] * l[j][k];
            t -= l[j][k] * z[k];
        }
        if (!(s > 0.0)) {
            *phi = INFINITY;
            return 0;
        }
        double pivot = sqrt(s);
        l[j][j] = pivot;
        z[j] = t / pivot;
        acc += z[j] * z[j];
    }
    *phi = acc;
    return 1;
}

/* Gaussian elimination with partial pivoting on an (n x n+1) augmented matrix of rows `width`
 * long: 1 if solved (small_linalg.gauss_solve's operations). Defined once per row width. */
#define DEFINE_GAUSS_SOLVE(name, width)                                                    \
    static inline int name(int n, double m[][width], double *x) {                         \
        for (int k = 0; k < n; k++) {                                                     \
            int piv = k;                                                                  \
            double big = fabs(m[k][k]);                                                   \
            for (int i = k + 1; i < n; i++) {                                             \
                double v = fabs(m[i][k]);                                                 \
                if (v > big) {                                                            \
                    piv = i;                                                              \
                    big = v;                                                              \
                }                                                                         \
            }                                                                             \
            if (m[piv][k] == 0.0 || !isfinite(m[piv][k])) return 0;                       \
            if (piv != k)                                                                 \
                for (int j = 0; j <= n; j++) {                                            \
                    double tmp = m[k][j];                                                 \
                    m[k][j] = m[piv][j];                                                  \
                    m[piv][j] = tmp;                                                      \
                }                                                                         \
            double pv = m[k][k];                                                          \
            for (int i = k + 1; i < n; i++) {                                             \
                double f = m[i][k] / pv;                                                  \
                if (f != 0.0)                                                             \
                    for (int j = k; j <= n; j++) m[i][j] -= f * m[k][j];                  \
            }                                                                             \
        }                                                                                 \
        for (int i = n - 1; i >= 0; i--) {                                                \
            double s = m[i][n];                                                           \
            for (int j = i + 1; j < n; j++) s -= m[i][j] * x[j];                          \
            x[i] = s / m[i][i];                                                           \
        }                                                                                 \
        return 1;                                                                         \
    }

DEFINE_GAUSS_SOLVE(gauss_solve, NMAX + 2)

/* The largest alpha >= 0 that keeps the free joints free_j[0..nfree) in the box lo <= d + alpha
 * step <= hi (small_linalg.box_room; +inf where the step does not move them). */
static inline double box_room(int nfree, const int *free_j, const double *lo, const double *hi, const double *d,
                              const double *step) {
    double room = INFINITY;
    for (int q = 0; q < nfree; q++) {
        int i = free_j[q];
        double s = step[i];
        if (s < 0.0)
            room = (lo[i] - d[i]) / s < room ? (lo[i] - d[i]) / s : room;
        else if (s > 0.0)
            room = (hi[i] - d[i]) / s < room ? (hi[i] - d[i]) / s : room;
    }
    return room;
}

/* CPython's math.hypot (its own algorithm, not the C library's hypot: the same bits as the
 * Python method); NAN with an exception set where the call fails. */
static PyObject *py_hypot __attribute__((unused)) = NULL;

static inline double hypot_as_python(double x, double y) {
    PyObject *r = PyObject_CallFunction(py_hypot, "dd", x, y);
    if (!r) return NAN;
    double v = PyFloat_AsDouble(r);
    Py_DECREF(r);
    return v;
}

/* math.hypot, once per module (its init). */
static inline int init_py_hypot(void) {
    PyObject *math = PyImport_ImportModule("math");
    if (!math) return -1;
    py_hypot = PyObject_GetAttrString(math, "hypot");
    Py_DECREF(math);
    return py_hypot ? 0 : -1;
}

/* The least eigenvalue of a symmetric 1-3 x 3 matrix (its lower triangle), in closed form. */
static inline double lowest_eigenvalue(int n, double m[][NMAX]) {
    if (n == 1) return m[0][0];
    if (n == 2) {
        double a = m[0][0], b = m[1][0], c = m[1][1];
        return 0.5 * (a + c) - hypot_as_python(0.5 * (a - c), b);
    }
    double a00 = m[0][0], a10 = m[1][0], a11 = m[1][1], a20 = m[2][0], a21 = m[2][1], a22 = m[2][2];
    double off = a10 * a10 + a20 * a20 + a21 * a21;
    if (off == 0.0) {
        double lo = a00; /* min(a00, a11, a22): the first of the least */
        if (a11 < lo) lo = a11;
        if (a22 < lo) lo = a22;
        return lo;
    }
    double q = (a00 + a11 + a22) / 3.0;
    double b00 = a00 - q, b11 = a11 - q, b22 = a22 - q;
    double p = sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0);
    double det = b00 * (b11 * b22 - a21 * a21) - a10 * (a10 * b22 - a21 * a20) + a20 * (a10 * a21 - b11 * a20);
    double r = det / (2.0 * p * p * p);
    /* max(-1.0, min(1.0, r)) as Python's min and max pick */
    double mn = (r < 1.0) ? r : 1.0;
    r = (mn > -1.0) ? mn : -1.0;
    return q + 2.0 * p * cos(acos(r) / 3.0 + 2.0 * M_PI / 3.0);
}

/* Python objects in and out */

/* Entry i of a sequence read by PySequence_Fast whose length was n (borrowed), or NULL with an
 * exception set where the sequence no longer has n entries: an entry's __float__ or __index__ is
 * Python code, which may have changed a list while it was read. */
static inline PyObject *fast_item(PyObject *seq, Py_ssize_t i, Py_ssize_t n, const char *name) {
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_ValueError, "%s: changed while it was read", name);
        return NULL;
    }
    return PySequence_Fast_GET_ITEM(seq, i);
}

/* Entry i of such a sequence as a float: 0, or -1 with an exception set. A float is read as it
 * is; anything else is held while its __float__ runs. */
static inline int fast_float(PyObject *seq, Py_ssize_t i, Py_ssize_t n, double *out, const char *name) {
    PyObject *item = fast_item(seq, i, n, name);
    if (!item) return -1;
    if (PyFloat_CheckExact(item)) {
        *out = PyFloat_AS_DOUBLE(item);
        return 0;
    }
    Py_INCREF(item);
    *out = PyFloat_AsDouble(item);
    Py_DECREF(item);
    return *out == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* Entry i of such a sequence as a C long (held while its __index__ runs): 0, or -1 with an
 * exception set. */
static inline int fast_long(PyObject *seq, Py_ssize_t i, Py_ssize_t n, long *out, const char *name) {
    PyObject *item = fast_item(seq, i, n, name);
    if (!item) return -1;
    Py_INCREF(item);
    *out = PyLong_AsLong(item);
    Py_DECREF(item);
    return *out == -1 && PyErr_Occurred() ? -1 : 0;
}

static inline int read_vector(PyObject *obj, int n, double *out, const char *name) {
    PyObject *seq = PySequence_Fast(obj, name);
    if (!seq) return -1;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: expected %d entries", name, n);
        return -1;
    }
    for (int i = 0; i < n; i++)
        if (fast_float(seq, i, n, &out[i], name) < 0) {
            Py_DECREF(seq);
            return -1;
        }
    Py_DECREF(seq);
    return 0;
}

/* Row i of such a sequence of rows as width floats (held while it is read): 0, or -1 with an
 * exception set. */
static inline int fast_row(PyObject *seq, Py_ssize_t i, Py_ssize_t n, int width, double *out, const char *name) {
    PyObject *row = fast_item(seq, i, n, name);
    if (!row) return -1;
    Py_INCREF(row);
    const int r = read_vector(row, width, out, name);
    Py_DECREF(row);
    return r;
}

/* An n x n matrix from a sequence of n sequences of n floats: 0, or -1 with an exception set. */
static inline int read_matrix(PyObject *obj, int n, double m[][NMAX], const char *name) {
    PyObject *rows = PySequence_Fast(obj, name);
    if (!rows) return -1;
    if (PySequence_Fast_GET_SIZE(rows) != n) {
        Py_DECREF(rows);
        PyErr_Format(PyExc_ValueError, "%s: expected %d rows", name, n);
        return -1;
    }
    for (int i = 0; i < n; i++)
        if (fast_row(rows, i, n, n, m[i], name) < 0) {
            Py_DECREF(rows);
            return -1;
        }
    Py_DECREF(rows);
    return 0;
}

static inline PyObject *float_list(int n, const double *x) {
    PyObject *list = PyList_New(n);
    if (!list) return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(x[i]);
        if (!f) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, i, f);
    }
    return list;
}

/* Python's min(a, b) and max(a, b): the first argument unless the second is strictly smaller
 * (larger). */
static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double py_max(double a, double b) { return b > a ? b : a; }

static inline double max_abs(int n, const double *x) {
    double m = fabs(x[0]);
    for (int i = 1; i < n; i++)
        if (fabs(x[i]) > m) m = fabs(x[i]);
    return m;
}

/* 0 to go on, 1 timed out, -1 another exception. */
static inline int call_check(PyObject *check, PyObject *timed_out) {
    PyObject *res = PyObject_CallNoArgs(check);
    if (res) {
        Py_DECREF(res);
        return 0;
    }
    if (PyErr_ExceptionMatches(timed_out)) {
        PyErr_Clear();
        return 1;
    }
    return -1;
}

#endif
