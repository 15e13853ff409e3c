/*
 * The clamped quintic B-spline basis on every segment, in the power basis of the local x:
 * the compiled core of solvers.spline.segment_polynomials. Each refined knot vector is
 * new, so its polynomials are made in every plan, 2-3 times.
 *
 * On segment k, t = b_k + h_k x, and B_{k+a}(x) = sum_m out[k][a][m] x^m, a = 0 .. 5, by
 * the Cox-de Boor recursion: B_{i,p} = (t - t_i) / (t_{i+p} - t_i) B_{i,p-1}
 * + (t_{i+p+1} - t) / (t_{i+p+1} - t_{i+1}) B_{i+1,p-1}.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#define DEGREE 5
#define WIDTH 6

/* t_{k+s} - b_k, s = 0 .. 11, of the clamped knots t_0 .. t_{N+10} (b_0 and b_N 6 times) */
static void
near_knots(const double *b, Py_ssize_t n, Py_ssize_t k, double near[2 * WIDTH])
{
    for (int s = 0; s < 2 * WIDTH; s++) {
        Py_ssize_t i = k + s - DEGREE;
        i = i < 0 ? 0 : (i > n ? n : i);
        near[s] = b[i] - b[k];
    }
}

static void
segment(const double near[2 * WIDTH], double out[WIDTH][WIDTH])
{
    /* level p - 1 in cur[j][m]: x^m of B_{k+6-p+j,p-1}; level 1 is 1 - x and x */
    double cur[WIDTH][WIDTH] = {{1.0, -1.0}, {0.0, 1.0}};
    const double h = near[DEGREE + 1];
    for (int p = 2; p <= DEGREE; p++) {
        /* pair r (B_{i,p-1}, i = k+6-p+r): (t_hi - t) / den = A - C x, (t - t_lo) / den
         * = C x - E, with lo = t_i, hi = t_{i+p}, den = hi - lo */
        double a[WIDTH], c[WIDTH], e[WIDTH], next[WIDTH][WIDTH];
        for (int r = 0; r < p; r++) {
            const double hi = near[DEGREE + 1 + r], lo = near[DEGREE + 1 - p + r];
            const double den = hi - lo;
            a[r] = hi / den;
            c[r] = h / den;
            e[r] = lo / den;
        }
        for (int j = 0; j <= p; j++)
            for (int m = 0; m <= p; m++) {
                double v = 0.0;
                if (j > 0) {          /* (C x - E) B_{k+5-p+j,p-1}: pair j - 1 */
                    v += m > 0 ? c[j - 1] * cur[j - 1][m - 1] : 0.0;
                    v += -e[j - 1] * cur[j - 1][m];
                }
                if (j < p) {          /* (A - C x) B_{k+6-p+j,p-1}: pair j */
                    v += m > 0 ? -c[j] * cur[j][m - 1] : 0.0;
                    v += a[j] * cur[j][m];
                }
                next[j][m] = v;
            }
        for (int j = 0; j <= p; j++)
            for (int m = 0; m < WIDTH; m++)
                cur[j][m] = m <= p ? next[j][m] : 0.0;
    }
    for (int j = 0; j < WIDTH; j++)
        for (int m = 0; m < WIDTH; m++)
            out[j][m] = cur[j][m];
}

static PyObject *
polynomials(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer breaks, out;
    if (!PyArg_ParseTuple(args, "y*w*", &breaks, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double), n = breaks.len / dsz - 1;
    if (n < 1 || breaks.len != (n + 1) * dsz || out.len != n * WIDTH * WIDTH * dsz) {
        PyErr_SetString(PyExc_ValueError,
                        "polynomials: breaks (N + 1 doubles), out (N x 6 x 6 doubles)");
        goto done;
    }
    const double *b = breaks.buf;
    for (Py_ssize_t k = 0; k < n; k++)
        if (!(b[k + 1] > b[k])) {
            PyErr_SetString(PyExc_ValueError, "polynomials: breaks must increase");
            goto done;
        }
    double (*o)[WIDTH][WIDTH] = out.buf;
    for (Py_ssize_t k = 0; k < n; k++) {
        double near[2 * WIDTH];
        near_knots(b, n, k, near);
        segment(near, o[k]);
    }
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&breaks);
    PyBuffer_Release(&out);
    return result;
}

static PyMethodDef methods[] = {
    {"polynomials", polynomials, METH_VARARGS,
     "polynomials(breaks, out): out[k][a][m], the x^m coefficient of B_{k+a} on segment k\n"
     "(t = b_k + h_k x) of the clamped quintic B-spline on the increasing breaks."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "_spline_kernel",
    .m_doc = "Compiled Cox-de Boor recursion of solvers.spline: the segments' polynomials.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__spline_kernel(void)
{
    return PyModule_Create(&module);
}
