/*
 * The vector work of one interior-point iteration (solvers.interior), compiled: the
 * Newton system's banded Cholesky solve, the fraction to the boundary, the per-variable
 * clip inside the bounds and the multipliers' step (the log barrier of the slacks is in
 * _limits_kernel.c). Each replaced 2-10 NumPy or LAPACK calls whose overhead, not their
 * arithmetic, was most of an iteration's time.
 *
 * Band matrices are in LAPACK upper band storage, BAND = 11 superdiagonals, C order:
 * A[i][j] (i <= j <= i + BAND) at band[(BAND + i - j) * n + j].
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define BAND 11

static int
doubles(Py_buffer *b, Py_ssize_t n, const char *what)
{
    if (b->len != n * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "%s: %zd doubles expected", what, n);
        return -1;
    }
    return 0;
}

/* The rank-1 update of a pivot's full trailing triangle (BAND rows), its bounds fixed. */
static inline void
update_full(const double *restrict row, double *restrict next_rows)
{
    for (int a = 1; a <= BAND; a++) {
        double *restrict next = next_rows + (BAND + 1) * (a - 1);
        const double ra = row[a];
        for (int b = a; b <= BAND; b++)
            next[b - a] -= ra * row[b];
    }
}

/*
 * A = U^T U (upper band) into u laid out by row, U[i][i + d] at u[(BAND + 1) i + d]:
 * right-looking, as LAPACK dpbtf2 (a pivot, its row scaled by the pivot's reciprocal,
 * then the rank-1 update of the trailing triangle, whose rows are contiguous). The
 * diagonal slot keeps the reciprocal 1 / U[i][i], which the substitutions multiply by.
 * Returns 0 if A is not positive definite (a pivot <= 0 or not a number, as dpbtrf).
 */
static int
factor(const double *band, Py_ssize_t n, double *u)
{
    for (Py_ssize_t i = 0; i < n; i++)
        for (int d = 0; d <= BAND; d++)
            u[(BAND + 1) * i + d] = i + d < n ? band[(BAND - d) * n + i + d] : 0.0;
    for (Py_ssize_t j = 0; j < n; j++) {
        double *row = u + (BAND + 1) * j;
        if (!(row[0] > 0.0))
            return 0;
        const double inv = 1.0 / sqrt(row[0]);
        row[0] = inv;
        const int m = n - 1 - j < BAND ? (int)(n - 1 - j) : BAND;
        for (int d = 1; d <= m; d++)
            row[d] *= inv;
        if (m == BAND) {
            update_full(row, row + BAND + 1);
            continue;
        }
        for (int a = 1; a <= m; a++) {
            double *next = u + (BAND + 1) * (j + a);
            const double ra = row[a];
            for (int b = a; b <= m; b++)
                next[b - a] -= ra * row[b];
        }
    }
    return 1;
}

/*
 * x = A^{-1} b from the factor: U^T y = b forward, then U x = y backward, each row's
 * sum in four partial sums (the backward pass was bound by one chain of 11 additions).
 */
static void
substitute(const double *u, Py_ssize_t n, const double *b, double *x)
{
    for (Py_ssize_t j = 0; j < n; j++)
        x[j] = b[j];
    for (Py_ssize_t j = 0; j < n; j++) {
        const double *row = u + (BAND + 1) * j;
        const int m = n - 1 - j < BAND ? (int)(n - 1 - j) : BAND;
        const double y = x[j] * row[0];
        x[j] = y;
        for (int d = 1; d <= m; d++)
            x[j + d] -= row[d] * y;
    }
    for (Py_ssize_t j = n - 1; j >= 0; j--) {
        const double *row = u + (BAND + 1) * j;
        const int m = n - 1 - j < BAND ? (int)(n - 1 - j) : BAND;
        double sum[4] = {x[j], 0.0, 0.0, 0.0};
        for (int d = 1; d <= m; d++)
            sum[d & 3] -= row[d] * x[j + d];
        x[j] = ((sum[0] + sum[1]) + (sum[2] + sum[3])) * row[0];
    }
}

static PyObject *
band_solve(PyObject *self, PyObject *args)
{
    Py_buffer band, rhs, out;
    if (!PyArg_ParseTuple(args, "y*y*w*", &band, &rhs, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = rhs.len / (Py_ssize_t)sizeof(double);
    double *u = NULL;
    if (doubles(&band, (BAND + 1) * n, "band") < 0 || doubles(&out, n, "out") < 0)
        goto done;
    u = PyMem_Malloc((size_t)((BAND + 1) * n + 1) * sizeof(double));
    if (u == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    int ok = factor(band.buf, n, u);
    if (ok) {
        double *x = out.buf;
        substitute(u, n, rhs.buf, x);
        for (Py_ssize_t i = 0; i < n && ok; i++)
            ok = isfinite(x[i]);
    }
    result = PyBool_FromLong(ok);
done:
    PyMem_Free(u);
    PyBuffer_Release(&band);
    PyBuffer_Release(&rhs);
    PyBuffer_Release(&out);
    return result;
}

/* min(1, fraction * min v_i / -dv_i) over the entries with dv_i < 0 (and mask_i, if any). */
static double
fraction_of(const double *v, const double *dv, const char *mask, Py_ssize_t n, double fraction)
{
    double least = INFINITY;
    for (Py_ssize_t i = 0; i < n; i++)
        if (dv[i] < 0.0 && (mask == NULL || mask[i])) {
            const double ratio = v[i] / -dv[i];
            least = ratio < least ? ratio : least;
        }
    const double alpha = fraction * least;
    return alpha < 1.0 ? alpha : 1.0;
}

static PyObject *
to_boundary(PyObject *self, PyObject *args)
{
    Py_buffer v, dv, mask;
    double fraction;
    if (!PyArg_ParseTuple(args, "y*y*y*d", &v, &dv, &mask, &fraction))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = v.len / (Py_ssize_t)sizeof(double);
    if (doubles(&dv, n, "dv") < 0)
        goto done;
    if (mask.len != 0 && mask.len != n) {
        PyErr_SetString(PyExc_ValueError, "mask: one byte per entry, or empty for all");
        goto done;
    }
    result = PyFloat_FromDouble(fraction_of(v.buf, dv.buf, mask.len ? mask.buf : NULL, n,
                                            fraction));
done:
    PyBuffer_Release(&v);
    PyBuffer_Release(&dv);
    PyBuffer_Release(&mask);
    return result;
}

static PyObject *
keep_inside(PyObject *self, PyObject *args)
{
    Py_buffer start, step, lower, upper, out;
    double alpha, share;
    if (!PyArg_ParseTuple(args, "y*y*dy*y*dw*", &start, &step, &alpha, &lower, &upper, &share,
                          &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = start.len / (Py_ssize_t)sizeof(double);
    if (doubles(&step, n, "step") < 0 || doubles(&lower, n, "lower") < 0
        || doubles(&upper, n, "upper") < 0 || doubles(&out, n, "out") < 0)
        goto done;
    const double *s = start.buf, *d = step.buf, *lo = lower.buf, *hi = upper.buf;
    double *o = out.buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = s[i] + alpha * d[i];
        if (isfinite(lo[i])) {
            const double low = lo[i] + share * (s[i] - lo[i]);
            v = v > low ? v : low;
        }
        if (isfinite(hi[i])) {
            const double high = hi[i] - share * (hi[i] - s[i]);
            v = v < high ? v : high;
        }
        o[i] = v;
    }
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&start);
    PyBuffer_Release(&step);
    PyBuffer_Release(&lower);
    PyBuffer_Release(&upper);
    PyBuffer_Release(&out);
    return result;
}

static PyObject *
dual_step(PyObject *self, PyObject *args)
{
    Py_buffer s, lam, sigma, ds, out;
    double mu, fraction;
    if (!PyArg_ParseTuple(args, "dy*y*y*y*dw*", &mu, &s, &lam, &sigma, &ds, &fraction, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t n = s.len / (Py_ssize_t)sizeof(double);
    double *dlam = NULL;
    if (doubles(&lam, n, "lam") < 0 || doubles(&sigma, n, "sigma") < 0
        || doubles(&ds, n, "ds") < 0 || doubles(&out, n, "out") < 0)
        goto done;
    dlam = PyMem_Malloc((size_t)(n + 1) * sizeof(double));
    if (dlam == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const double *a = s.buf, *l = lam.buf, *g = sigma.buf, *d = ds.buf;
    for (Py_ssize_t i = 0; i < n; i++)
        dlam[i] = mu / a[i] - l[i] - g[i] * d[i];
    const double step = fraction_of(l, dlam, NULL, n, fraction);
    double *o = out.buf;
    for (Py_ssize_t i = 0; i < n; i++)
        o[i] = l[i] + step * dlam[i];
    result = Py_NewRef(Py_None);
done:
    PyMem_Free(dlam);
    PyBuffer_Release(&s);
    PyBuffer_Release(&lam);
    PyBuffer_Release(&sigma);
    PyBuffer_Release(&ds);
    PyBuffer_Release(&out);
    return result;
}

static PyMethodDef methods[] = {
    {"band_solve", band_solve, METH_VARARGS,
     "band_solve(band, rhs, out): out = A^{-1} rhs for A symmetric positive definite in\n"
     "upper band storage (left unchanged); False if A is not positive definite or the\n"
     "solution is not finite."},
    {"to_boundary", to_boundary, METH_VARARGS,
     "to_boundary(v, dv, mask, fraction): min(1, fraction * min v_i / -dv_i) over the\n"
     "entries with dv_i < 0 that mask flags (bytes; empty: all)."},
    {"keep_inside", keep_inside, METH_VARARGS,
     "keep_inside(start, step, alpha, lower, upper, share, out): start + alpha step\n"
     "clipped to within each finite bound by share of the slack start had to it."},
    {"dual_step", dual_step, METH_VARARGS,
     "dual_step(mu, s, lam, sigma, ds, fraction, out): lam moved along\n"
     "dlam = mu / s - lam - sigma ds as far as the fraction to the boundary allows."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "_interior_kernel",
    .m_doc = "Compiled vector work of solvers.interior: banded Cholesky, fraction to the "
             "boundary, clip, multipliers' step.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__interior_kernel(void)
{
    return PyModule_Create(&module);
}
