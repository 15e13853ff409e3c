/*
 * The clamped quintic B-spline basis on every segment, in the power basis of the local x:
 * the compiled core of solvers.spline.segment_polynomials. Each refined knot vector is
 * new, so its polynomials are made in every plan, 2-3 times.
 *
 * On segment k, t = b_k + h_k x, and B_{k+a}(x) = sum_m out[k][a][m] x^m, a = 0 .. 5, by
 * the Cox-de Boor recursion: B_{i,p} = (t - t_i) / (t_{i+p} - t_i) B_{i,p-1}
 * + (t_{i+p+1} - t) / (t_{i+p+1} - t_{i+1}) B_{i+1,p-1}.
 *
 * And knot insertion (Boehm): the control points of the same spline on a refined knot
 * vector, the warm start of each refinement. And a plan's samples from its polynomials.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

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

/*
 * Boehm's knot insertion of each new break u, t_k <= u < t_{k+1} (degree 5): Q_i = P_i for
 * i <= k - 5, (1 - a_i) P_{i-1} + a_i P_i with a_i = (u - t_i) / (t_{i+5} - t_i) for
 * k - 4 <= i <= k, P_{i-1} after. t and p grow in place (room for the final sizes).
 */
static void
insert_knot(double *t, Py_ssize_t *knots, double *p, Py_ssize_t *count, Py_ssize_t dim,
            double u)
{
    Py_ssize_t k = DEGREE;
    while (k + 1 < *knots - DEGREE - 1 && t[k + 1] <= u)
        k++;
    memmove(p + (k + 1) * dim, p + k * dim, (size_t)((*count - k) * dim) * sizeof(double));
    for (Py_ssize_t i = k; i >= k - DEGREE + 1; i--) {
        const double a = (u - t[i]) / (t[i + DEGREE] - t[i]);
        for (Py_ssize_t d = 0; d < dim; d++)
            p[i * dim + d] = (1.0 - a) * p[(i - 1) * dim + d] + a * p[i * dim + d];
    }
    memmove(t + k + 2, t + k + 1, (size_t)(*knots - k - 1) * sizeof(double));
    t[k + 1] = u;
    (*knots)++;
    (*count)++;
}

static PyObject *
refine(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer coarse, fine, points, out;
    if (!PyArg_ParseTuple(args, "y*y*y*w*", &coarse, &fine, &points, &out))
        return NULL;
    PyObject *result = NULL;
    double *t = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double);
    const Py_ssize_t n = coarse.len / dsz - 1, m = fine.len / dsz - 1;
    const Py_ssize_t dim = n >= 1 ? points.len / dsz / (n + DEGREE) : 0;
    if (n < 1 || m < n || dim < 1 || points.len != (n + DEGREE) * dim * dsz
        || out.len != (m + DEGREE) * dim * dsz) {
        PyErr_SetString(PyExc_ValueError, "refine: coarse (N + 1), fine (M + 1 >= N + 1) "
                        "breaks, points (N + 5, d), out (M + 5, d)");
        goto done;
    }
    const double *b = coarse.buf, *f = fine.buf;
    /* every coarse break is a fine one, both increasing, with the same ends */
    Py_ssize_t j = 0;
    for (Py_ssize_t i = 0; i <= m; i++) {
        if ((i > 0 && !(f[i] > f[i - 1])) || (j <= n && f[i] > b[j]))
            break;
        if (j <= n && f[i] == b[j])
            j++;
    }
    if (j != n + 1 || f[m] != b[n]) {
        PyErr_SetString(PyExc_ValueError, "refine: the fine breaks must increase and "
                        "contain every coarse break");
        goto done;
    }
    t = PyMem_Malloc((size_t)(m + 2 * DEGREE + 1) * sizeof(double));
    if (t == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t knots = n + 2 * DEGREE + 1, count = n + DEGREE;
    for (Py_ssize_t i = 0; i < knots; i++) {
        Py_ssize_t at = i - DEGREE;
        t[i] = b[at < 0 ? 0 : (at > n ? n : at)];
    }
    double *p = out.buf;
    memcpy(p, points.buf, (size_t)points.len);
    j = 0;
    for (Py_ssize_t i = 1; i < m; i++) {
        while (b[j] < f[i])
            j++;
        if (b[j] != f[i])
            insert_knot(t, &knots, p, &count, dim, f[i]);
    }
    result = Py_NewRef(Py_None);
done:
    PyMem_Free(t);
    PyBuffer_Release(&coarse);
    PyBuffer_Release(&fine);
    PyBuffer_Release(&points);
    PyBuffer_Release(&out);
    return result;
}

/*
 * Per segment k the power-basis coefficients in the local x of q and its first
 * orders - 1 time derivatives: out[k][j][2 m + c] for x^j of d^m q_c / dt^m, from the
 * control points p (N + 5, 2) and the basis polynomials coef (N, 6, 6); higher powers 0.
 * d/dt of sum c_j x^j is sum j c_j x^(j-1) / h_k.
 */
static PyObject *
packed(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer coef, lengths, points, out;
    if (!PyArg_ParseTuple(args, "y*y*y*w*", &coef, &lengths, &points, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double), n = lengths.len / dsz;
    const Py_ssize_t orders = n >= 1 ? out.len / dsz / (n * WIDTH * 2) : 0;
    if (n < 1 || orders < 1 || orders > WIDTH || lengths.len != n * dsz
        || coef.len != n * WIDTH * WIDTH * dsz || points.len != (n + DEGREE) * 2 * dsz
        || out.len != n * WIDTH * 2 * orders * dsz) {
        PyErr_SetString(PyExc_ValueError, "packed: coef (N x 6 x 6), h (N), p (N + 5, 2), "
                        "out (N x 6 x 2 orders, orders <= 6)");
        goto done;
    }
    const double (*c)[WIDTH][WIDTH] = coef.buf;
    const double *h = lengths.buf, *pts = points.buf;
    const Py_ssize_t cols = 2 * orders;
    double *o = out.buf;
    for (Py_ssize_t k = 0; k < n; k++, o += WIDTH * cols) {
        const double *pk = pts + 2 * k;
        for (int j = 0; j < WIDTH; j++)
            for (int d = 0; d < 2; d++) {
                double v = 0.0;
                for (int a = 0; a < WIDTH; a++)
                    v += c[k][a][j] * pk[2 * a + d];
                o[j * cols + d] = v;
            }
        for (Py_ssize_t m = 1; m < orders; m++)
            for (int j = 0; j < WIDTH; j++)
                for (int d = 0; d < 2; d++)
                    o[j * cols + 2 * m + d] = j + m < WIDTH
                        ? o[(j + 1) * cols + 2 * (m - 1) + d] * ((double)(j + 1) / h[k]) : 0.0;
    }
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&coef);
    PyBuffer_Release(&lengths);
    PyBuffer_Release(&points);
    PyBuffer_Release(&out);
    return result;
}

/*
 * A piecewise polynomial at times t: on segment k (starts[k] <= t < starts[k + 1], the
 * last one closed), out[i][c] = sum_m coefs[k][m][c] x^m with x = (t - starts[k]) / h_k,
 * by Horner; nan outside [starts[0], starts[N]]. Sorted times find their segment by
 * walking on from the last one.
 */
static PyObject *
evaluate(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer starts, coefs, times, out;
    if (!PyArg_ParseTuple(args, "y*y*y*w*", &starts, &coefs, &times, &out))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double), n = starts.len / dsz - 1;
    const Py_ssize_t samples = times.len / dsz;
    const Py_ssize_t columns = n >= 1 ? coefs.len / dsz / (n * WIDTH) : 0;
    if (n < 1 || columns < 1 || starts.len != (n + 1) * dsz
        || coefs.len != n * WIDTH * columns * dsz || times.len != samples * dsz
        || out.len != samples * columns * dsz) {
        PyErr_SetString(PyExc_ValueError, "evaluate: starts (N + 1 doubles), coefs "
                        "(N x 6 x C), times (n), out (n x C)");
        goto done;
    }
    const double *b = starts.buf, *c = coefs.buf, *t = times.buf;
    double *o = out.buf;
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i < samples; i++, o += columns) {
        const double u = t[i];
        if (!(u >= b[0] && u <= b[n])) {
            for (Py_ssize_t j = 0; j < columns; j++)
                o[j] = Py_NAN;
            continue;
        }
        if (u < b[k])
            k = 0;
        if (u >= b[k + 1]) {
            /* bisect within [k, n - 1] for b[k] <= u < b[k + 1] (u = b[n]: the last) */
            Py_ssize_t lo = k, hi = n - 1;
            while (lo < hi) {
                const Py_ssize_t mid = lo + (hi - lo + 1) / 2;
                if (b[mid] <= u)
                    lo = mid;
                else
                    hi = mid - 1;
            }
            k = lo;
        }
        const double x = (u - b[k]) / (b[k + 1] - b[k]);
        const double *ck = c + k * WIDTH * columns;
        for (Py_ssize_t j = 0; j < columns; j++) {
            double v = ck[DEGREE * columns + j];
            for (int m = DEGREE - 1; m >= 0; m--)
                v = v * x + ck[m * columns + j];
            o[j] = v;
        }
    }
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&starts);
    PyBuffer_Release(&coefs);
    PyBuffer_Release(&times);
    PyBuffer_Release(&out);
    return result;
}

static PyMethodDef methods[] = {
    {"polynomials", polynomials, METH_VARARGS,
     "polynomials(breaks, out): out[k][a][m], the x^m coefficient of B_{k+a} on segment k\n"
     "(t = b_k + h_k x) of the clamped quintic B-spline on the increasing breaks."},
    {"refine", refine, METH_VARARGS,
     "refine(coarse, fine, points, out): out, the control points (M + 5, d) on the fine\n"
     "breaks of the spline with points (N + 5, d) on the coarse ones, by knot insertion;\n"
     "the fine breaks must contain the coarse ones."},
    {"packed", packed, METH_VARARGS,
     "packed(coef, h, p, out): out[k][j][2 m + c], the x^j coefficient of d^m q_c / dt^m on\n"
     "segment k of the spline with control points p (N + 5, 2); orders = out's columns / 2."},
    {"evaluate", evaluate, METH_VARARGS,
     "evaluate(starts, coefs, times, out): out[i][c], the polynomial coefs[k][m][c] in the\n"
     "local x of t_i's segment k on the breaks starts (s); nan outside them."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "_spline_kernel",
    .m_doc = "Compiled Cox-de Boor recursion, knot insertion and evaluation of solvers.spline.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__spline_kernel(void)
{
    return PyModule_Create(&module);
}
