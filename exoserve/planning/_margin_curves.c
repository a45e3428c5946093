/* The softest plan's search along the curves of a double least eigenvalue, compiled
 * (exoserve.planning.stability_margin._corank2_candidates, 4 joints).
 *
 * Where lambda_min(D + H) = m is double, D lies on one of 12 curves: for a pivot block {i, j}
 * of P = D + H - m I (either order) positive definite, its Schur complement on the other two
 * joints {k, q} vanishes, so D_j is a Moebius function of D_i and D_k, D_q follow in closed form.
 * phi(D) = w^T (D + H)^-1 w is maximised along each curve: a scan of 96 points, then six zoom
 * steps of 17 points on each of the scan's local maxima. The Python function does this on NumPy
 * arrays, about 700 calls of a few microseconds on a few hundred entries each; this module does
 * the same element-wise operations, entry by entry, in the same order (NumPy's element-wise +,
 * -, *, / and sqrt are correctly rounded, as C's are; -ffp-contract=off), so the same candidates
 * to the bit (tests/test_margin_curves_native.py). The Python function stays the reference: it
 * runs where this module was not built and with stability_margin._NATIVE False.
 *
 * Units as in stability_margin.py: D, its box lo and hi, H and the margin m [N m/rad], w [m/rad],
 * phi [m/N].
 *
 * candidates(w, h, lo, hi, margin, tolerance, pivots, scan, zoom, zoom_steps, check) -> list of
 *   [D_0..D_3]: the curves' local maxima of phi in the box (each row finite), in the Python
 *   function's order; check() is called where the Python function calls deadline.check (after
 *   the scan, after each zoom step) and what it raises propagates.
 */
#include "_small_linalg.h"

#define CURVES 12
#define SCAN_MAX 256
#define ZOOM_MAX 64
#define FOUND_MAX (CURVES * SCAN_MAX)

typedef struct {
    double h[4][4], w[4], lo[4], hi[4], low[4], top[4], margin;
} Curves;

/* D on the curve of pivot (i, j, k, q) at D_i = x (stability_margin._corank2_curve); NAN in
 * every entry where the pivot block is not positive definite. */
static void curve_point(const Curves *C, const int *pv, double x, double *d) {
    const int i = pv[0], j = pv[1], k = pv[2], q = pv[3];
    const double margin = C->margin;
    const double a = x - margin + C->h[i][i];
    const double c = C->h[i][j];
    const double h_kj = C->h[k][j], h_jq = C->h[j][q], h_ki = C->h[k][i], h_iq = C->h[i][q], h_kq = C->h[k][q];
    const double num = a * h_kj * h_jq - c * (h_ki * h_jq + h_kj * h_iq) + h_kq * c * c;
    const double den = h_kq * a - h_ki * h_iq;
    const double e = num / den;
    const double det = a * e - c * c;
    const double inv_ii = e / det, inv_ij = -c / det, inv_jj = a / det;
    double cols[4];
    cols[0] = x;
    cols[1] = e + margin - C->h[j][j];
    for (int r = 0; r < 2; r++) {
        const int p = pv[2 + r];
        const double hp_i = C->h[p][i], hp_j = C->h[p][j];
        const double quad = inv_ii * hp_i * hp_i + 2.0 * inv_ij * hp_i * hp_j + inv_jj * hp_j * hp_j;
        cols[2 + r] = margin - C->h[p][p] + quad;
    }
    if (!(a > 0.0 && e > 0.0 && det > 0.0)) {
        for (int r = 0; r < 4; r++) d[r] = NAN;
        return;
    }
    for (int r = 0; r < 4; r++) d[pv[r]] = cols[r];
}

/* phi [m/N] at d on a curve (stability_margin._curve_compliances): -inf where d is NaN, outside
 * the box (to the tolerance) or D + H is not positive definite as computed. */
static double curve_compliance(const Curves *C, const double *d) {
    for (int r = 0; r < 4; r++)
        if (!(d[r] >= C->low[r] && d[r] <= C->top[r])) return -INFINITY;
    double l[4][4], z[4];
    int pd = 1;
    for (int r = 0; r < 4; r++) {
        for (int c = 0; c < r; c++) {
            double acc = C->h[r][c];
            for (int k = 0; k < c; k++) acc = acc - l[r][k] * l[c][k];
            l[r][c] = acc / l[c][c];
        }
        double piv = C->h[r][r] + d[r];
        for (int k = 0; k < r; k++) piv = piv - l[r][k] * l[r][k];
        pd &= piv > 0.0;
        l[r][r] = sqrt(piv > 0.0 ? piv : NAN);
        double acc = C->w[r];
        for (int k = 0; k < r; k++) acc = acc - l[r][k] * z[k];
        z[r] = acc / l[r][r];
    }
    if (!pd) return -INFINITY;
    double phi = 0.0;
    for (int r = 0; r < 4; r++) phi = phi + z[r] * z[r];
    return phi;
}

/* NumPy's maximum and minimum: NaN where either is NaN, else the first where they are equal. */
static inline double np_maximum(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static inline double np_minimum(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

static int call(PyObject *check) {
    PyObject *res = PyObject_CallNoArgs(check);
    if (!res) return -1;
    Py_DECREF(res);
    return 0;
}

/* A search's work arrays (allocated per call). */
typedef struct {
    double grids[CURVES][SCAN_MAX], f[CURVES][SCAN_MAX];
    double low[FOUND_MAX], top[FOUND_MAX];
    int piv_of[FOUND_MAX];
} Work;

/* The scan and the zoom of candidates(), on its read arguments: the list of candidates, or NULL
 * with an exception set. */
static PyObject *search(const Curves *C, int pivots[CURVES][4], const double *scan, int S, const double *zoom,
                        int P, int zoom_steps, PyObject *check, Work *W) {
    for (int b = 0; b < CURVES; b++) {
        const int i = pivots[b][0];
        for (int s = 0; s < S; s++) {
            double d[4];
            W->grids[b][s] = C->lo[i] + (C->hi[i] - C->lo[i]) * scan[s];
            curve_point(C, pivots[b], W->grids[b][s], d);
            W->f[b][s] = curve_compliance(C, d);
        }
    }
    if (call(check) < 0) return NULL;
    /* its local maxima (a plateau's first point alone), in row-major order */
    int found = 0;
    for (int b = 0; b < CURVES; b++)
        for (int s = 0; s < S; s++) {
            const double v = W->f[b][s];
            const double left = s > 0 ? W->f[b][s - 1] : -INFINITY, right = s < S - 1 ? W->f[b][s + 1] : -INFINITY;
            if (isfinite(v) && v > left && v >= right) {
                W->low[found] = W->grids[b][s > 0 ? s - 1 : 0];
                W->top[found] = W->grids[b][s < S - 1 ? s + 1 : S - 1];
                W->piv_of[found] = b;
                found++;
            }
        }
    if (found == 0) return PyList_New(0); /* (no zoom, no more checks) */
    /* the zoom: each step over every maximum, then check() */
    for (int step = 0; step < zoom_steps; step++) {
        for (int c = 0; c < found; c++) {
            const int *pv = pivots[W->piv_of[c]];
            double best_x = NAN, best_v = NAN;
            for (int p = 0; p < P; p++) {
                double d[4];
                const double x = W->low[c] + (W->top[c] - W->low[c]) * zoom[p];
                curve_point(C, pv, x, d);
                const double v = curve_compliance(C, d);
                /* np.argmax: the first of the largest, the first NaN where there is one */
                if (p == 0 || (!isnan(best_v) && (isnan(v) || v > best_v))) {
                    best_v = v;
                    best_x = x;
                }
            }
            const double width = (W->top[c] - W->low[c]) / (double)(P - 1);
            const double new_low = np_maximum(best_x - width, W->low[c]), new_top = np_minimum(best_x + width, W->top[c]);
            W->low[c] = new_low;
            W->top[c] = new_top;
        }
        if (call(check) < 0) return NULL;
    }
    PyObject *out = PyList_New(0);
    if (!out) return NULL;
    for (int c = 0; c < found; c++) {
        double d[4];
        curve_point(C, pivots[W->piv_of[c]], 0.5 * (W->low[c] + W->top[c]), d);
        if (!isfinite(curve_compliance(C, d))) continue;
        PyObject *row = float_list(4, d);
        if (!row || PyList_Append(out, row) < 0) {
            Py_XDECREF(row);
            Py_DECREF(out);
            return NULL;
        }
        Py_DECREF(row);
    }
    return out;
}

static PyObject *candidates(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *kwlist[] = {"w", "h", "lo", "hi", "margin", "tolerance", "pivots", "scan", "zoom",
                             "zoom_steps", "check", NULL};
    PyObject *w, *h, *lo, *hi, *pivots_in, *scan_in, *zoom_in, *check;
    double margin, tolerance;
    int zoom_steps;
    (void)self;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOddOOOiO", kwlist, &w, &h, &lo, &hi, &margin, &tolerance,
                                     &pivots_in, &scan_in, &zoom_in, &zoom_steps, &check))
        return NULL;
    Curves CC;
    Curves *C = &CC;
    C->margin = margin;
    if (read_vector(w, 4, C->w, "w") < 0 || read_vector(lo, 4, C->lo, "lo") < 0 ||
        read_vector(hi, 4, C->hi, "hi") < 0 || read_matrix(h, 4, C->h, "h") < 0)
        return NULL;
    for (int r = 0; r < 4; r++) {
        C->low[r] = C->lo[r] * (1.0 - tolerance);
        C->top[r] = C->hi[r] * (1.0 + tolerance);
    }
    int pivots[CURVES][4];
    {
        PyObject *rows = PySequence_Fast(pivots_in, "pivots");
        if (!rows) return NULL;
        if (PySequence_Fast_GET_SIZE(rows) != CURVES) {
            Py_DECREF(rows);
            return PyErr_Format(PyExc_ValueError, "pivots: expected %d rows", CURVES);
        }
        for (int b = 0; b < CURVES; b++) {
            double row[4];
            if (fast_row(rows, b, CURVES, 4, row, "pivots") < 0) {
                Py_DECREF(rows);
                return NULL;
            }
            int seen = 0;
            for (int r = 0; r < 4; r++) {
                /* (checked before the cast: a cast of NaN or of 1e300 to int is undefined) */
                if (!(row[r] >= 0.0 && row[r] <= 3.0) || row[r] != floor(row[r]) || (seen >> (int)row[r]) & 1) {
                    Py_DECREF(rows);
                    return PyErr_Format(PyExc_ValueError, "pivots: each row the joints 0-3, each once");
                }
                pivots[b][r] = (int)row[r];
                seen |= 1 << pivots[b][r];
            }
        }
        Py_DECREF(rows);
    }
    Py_ssize_t ns = PySequence_Size(scan_in), nz = PySequence_Size(zoom_in);
    if (ns < 2 || ns > SCAN_MAX || nz < 2 || nz > ZOOM_MAX) {
        if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "scan: 2-%d points, zoom: 2-%d", SCAN_MAX, ZOOM_MAX);
        return NULL;
    }
    const int S = (int)ns, P = (int)nz;
    double scan[SCAN_MAX], zoom[ZOOM_MAX];
    if (read_vector(scan_in, S, scan, "scan") < 0 || read_vector(zoom_in, P, zoom, "zoom") < 0) return NULL;

    /* the scan and the maxima's brackets: 110 kB, the call's own (check() runs Python code, so
     * another thread or a nested search may run meanwhile: nothing static) */
    Work *W = PyMem_Malloc(sizeof(Work));
    if (!W) return PyErr_NoMemory();
    PyObject *out = search(C, pivots, scan, S, zoom, P, zoom_steps, check, W);
    PyMem_Free(W);
    return out;
}

static PyMethodDef methods[] = {
    {"candidates", (PyCFunction)(void (*)(void))candidates, METH_VARARGS | METH_KEYWORDS,
     "The softest plan's candidates on the curves of a double least eigenvalue (see the module's source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_margin_curves",
    "The softest plan's search along the curves of a double least eigenvalue, compiled: "
    "exoserve.planning.stability_margin uses it where it was built (its NumPy search is its reference "
    "and fallback).",
    -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__margin_curves(void) { return PyModule_Create(&module); }
