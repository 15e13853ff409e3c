/*
 * The rows of solvers.limits, compiled. Rows g(x) <= b touch a few neighbouring free
 * variables: cols (R, W) ascending, coefs (R, W), padding entries of coefficient 0.
 * For them: G x, G^T y and G^T diag(sigma) G into LAPACK upper band storage, and fused
 * for the interior point: its Newton terms in one pass, the log barrier of slacks, and the
 * linear rows' slacks with their log barrier in one pass.
 *
 * And the hand-corridor rows at their check times: the hand's signed distance
 * d = n . (hand(q) - hand0) from the start-goal line (eq. 1) and its gradient
 * n^T J(q) B on the 12 local control-point variables (eq. 23), as
 * model.kinematics.line_offset and jacobian, which test/solvers checks this against.
 * A check on segment s sits at q = sum_a B_a P_{s+a}; its local variable 2 a + j is the
 * free variable 2 (s + a) + j - 2 fixed, when that one is free.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

#define WIDTH 6
#define LOCAL 12
#define BAND 11

typedef struct {
    double l1, l2, mirror, ox, oy, nx, ny;
} Line;

static int
read_line(Py_buffer *b, Line *line)
{
    if (b->len != 7 * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError,
                        "line: 7 doubles (l1, l2, mirror x, origin x, y, normal x, y)");
        return -1;
    }
    const double *v = b->buf;
    *line = (Line){v[0], v[1], v[2], v[3], v[4], v[5], v[6]};
    return 0;
}

/* d at a check, and with grad != NULL dd/dq (n^T J). */
static double
offset(const Line *line, const double *basis, const double *loc, double grad[2])
{
    double q1 = 0.0, q2 = 0.0;
    for (int a = 0; a < WIDTH; a++) {
        q1 += basis[a] * loc[2 * a];
        q2 += basis[a] * loc[2 * a + 1];
    }
    const double s1 = sin(q1), c1 = cos(q1), s12 = sin(q1 + q2), c12 = cos(q1 + q2);
    const double x = line->mirror * (line->l1 * c1 + line->l2 * c12);
    const double y = line->l1 * s1 + line->l2 * s12;
    if (grad != NULL) {
        const double nx = line->nx * line->mirror, ny = line->ny;
        grad[0] = nx * (-line->l1 * s1 - line->l2 * s12) + ny * (line->l1 * c1 + line->l2 * c12);
        grad[1] = nx * (-line->l2 * s12) + ny * (line->l2 * c12);
    }
    return (x - line->ox) * line->nx + (y - line->oy) * line->ny;
}

static int
check_sizes(Py_ssize_t points, Py_ssize_t n, Py_buffer *seg, Py_buffer *basis)
{
    const long long *s = seg->buf;
    if (seg->len != n * (Py_ssize_t)sizeof(long long)
        || basis->len != n * WIDTH * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "corridor: inconsistent sizes");
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        if (s[i] < 0 || s[i] + WIDTH > points) {
            PyErr_SetString(PyExc_ValueError, "corridor: segment out of range");
            return -1;
        }
    return 0;
}

/*
 * distances(line, p, seg, basis, fixed, size, d, coefs): d at every check and, unless
 * coefs is empty, its gradient on the check's 12 local variables (n x 12).
 */
static PyObject *
distances(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer b[6];
    Py_ssize_t fixed, size;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nnw*w*", &b[0], &b[1], &b[2], &b[3], &fixed, &size,
                          &b[4], &b[5]))
        return NULL;
    PyObject *result = NULL;
    Line line;
    const Py_ssize_t n = b[4].len / (Py_ssize_t)sizeof(double);
    const Py_ssize_t points = b[1].len / (2 * (Py_ssize_t)sizeof(double));
    if (read_line(&b[0], &line) < 0 || check_sizes(points, n, &b[2], &b[3]) < 0)
        goto done;
    const int with_gradient = b[5].len > 0;
    if (with_gradient && b[5].len != n * LOCAL * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "corridor: inconsistent sizes");
        goto done;
    }
    const double *p = b[1].buf, *basis = b[3].buf;
    const long long *seg = b[2].buf;
    double *d = b[4].buf, *coefs = b[5].buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        double grad[2];
        const double *bas = basis + i * WIDTH;
        d[i] = offset(&line, bas, p + 2 * seg[i], with_gradient ? grad : NULL);
        if (!with_gradient)
            continue;
        for (int k = 0; k < LOCAL; k++) {
            const Py_ssize_t var = 2 * (seg[i] - fixed) + k;     /* free variable, if any */
            coefs[i * LOCAL + k] = (var >= 0 && var < size) ? bas[k / 2] * grad[k % 2] : 0.0;
        }
    }
    result = Py_NewRef(Py_None);
done:
    for (int i = 0; i < 6; i++)
        PyBuffer_Release(&b[i]);
    return result;
}

/* The rows' shape (R, W) from cols and coefs, checked against each other and size. */
static int
rows_shape(Py_buffer *cols, Py_buffer *coefs, Py_ssize_t rows, Py_ssize_t size, int *width)
{
    const Py_ssize_t entries = coefs->len / (Py_ssize_t)sizeof(double);
    if (rows <= 0 || entries % rows != 0 || cols->len != entries * (Py_ssize_t)sizeof(long long)) {
        PyErr_SetString(PyExc_ValueError, "rows: inconsistent sizes");
        return -1;
    }
    const int w = *width = (int)(entries / rows);
    for (const long long *c = cols->buf, *end = c + entries; c < end; c += w) {
        int bad = c[0] < 0 || c[w - 1] >= size || c[w - 1] - c[0] > BAND;
        for (int k = 1; k < w && !bad; k++)
            bad = c[k] < c[k - 1];
        if (bad) {
            PyErr_SetString(PyExc_ValueError, "rows: columns out of range or not ascending");
            return -1;
        }
    }
    return 0;
}

enum { APPLY = 0, TRANSPOSE = 1, GRAM = 2 };

/* Row r's products, each in one place: g . v[c], out[c] += y g, out += sigma g g^T (band). */
static double
row_apply(const long long *c, const double *g, int width, const double *v)
{
    double total = 0.0;
    for (int k = 0; k < width; k++)
        total += g[k] * v[c[k]];
    return total;
}

static void
row_transpose(const long long *c, const double *g, int width, double y, double *out)
{
    for (int k = 0; k < width; k++)
        out[c[k]] += g[k] * y;
}

static void
row_gram(const long long *c, const double *g, int width, double sigma, double *band,
         Py_ssize_t size)
{
    if (sigma == 0.0)
        return;
    for (int k = 0; k < width; k++) {
        if (g[k] == 0.0)
            continue;
        for (int a = 0; a <= k; a++)      /* a column listed twice: both products */
            if (g[a] != 0.0)
                band[(BAND + c[a] - c[k]) * size + c[k]] +=
                    (a < k && c[a] == c[k] ? 2.0 : 1.0) * sigma * g[k] * g[a];
    }
}

/*
 * rows(mode, cols, coefs, v, out): G x into out (APPLY, v = x), out += G^T y
 * (TRANSPOSE, v = y), or out += G^T diag(sigma) G in upper band storage (GRAM, v = sigma).
 */
static PyObject *
rows(PyObject *Py_UNUSED(self), PyObject *args)
{
    int mode, width;
    Py_buffer b[4];
    if (!PyArg_ParseTuple(args, "iy*y*y*w*", &mode, &b[0], &b[1], &b[2], &b[3]))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double);
    const Py_ssize_t n = (mode == APPLY ? b[3].len : b[2].len) / dsz;   /* rows */
    const Py_ssize_t size = mode == APPLY ? b[2].len / dsz
                            : mode == TRANSPOSE ? b[3].len / dsz : b[3].len / ((BAND + 1) * dsz);
    if (mode < APPLY || mode > GRAM || (mode == GRAM && b[3].len != (BAND + 1) * size * dsz)) {
        PyErr_SetString(PyExc_ValueError, "rows: inconsistent sizes");
        goto done;
    }
    if (n > 0 && rows_shape(&b[0], &b[1], n, size, &width) < 0)
        goto done;
    const long long *cols = b[0].buf;
    const double *coefs = b[1].buf, *v = b[2].buf;
    double *out = b[3].buf;
    for (Py_ssize_t r = 0; r < n; r++) {
        const double *g = coefs + r * width;
        const long long *c = cols + r * width;
        if (mode == APPLY)
            out[r] = row_apply(c, g, width, v);
        else if (mode == TRANSPOSE)
            row_transpose(c, g, width, v[r], out);
        else
            row_gram(c, g, width, v[r], out, size);
    }
    result = Py_NewRef(Py_None);
done:
    for (int i = 0; i < 4; i++)
        PyBuffer_Release(&b[i]);
    return result;
}

/*
 * barrier(cols, coefs, s, lam, mu, grad, sigma, barrier_grad, band): the interior point's
 * Newton terms in one pass: sigma = lam / s, barrier_grad = grad + G^T (mu / s) and
 * band = G^T diag(sigma) G (upper band storage), with rows' products.
 */
static PyObject *
barrier(PyObject *Py_UNUSED(self), PyObject *args)
{
    int width;
    double mu;
    Py_buffer b[8];
    if (!PyArg_ParseTuple(args, "y*y*y*y*dy*w*w*w*", &b[0], &b[1], &b[2], &b[3], &mu, &b[4],
                          &b[5], &b[6], &b[7]))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double);
    const Py_ssize_t n = b[2].len / dsz, size = b[4].len / dsz;
    if (n == 0 || b[3].len != n * dsz || b[5].len != n * dsz || b[6].len != size * dsz
        || b[7].len != (BAND + 1) * size * dsz) {
        PyErr_SetString(PyExc_ValueError, "barrier: inconsistent sizes");
        goto done;
    }
    if (rows_shape(&b[0], &b[1], n, size, &width) < 0)
        goto done;
    const long long *cols = b[0].buf;
    const double *coefs = b[1].buf, *s = b[2].buf, *lam = b[3].buf, *grad = b[4].buf;
    double *sigma = b[5].buf, *out = b[6].buf, *band = b[7].buf;
    for (Py_ssize_t i = 0; i < size; i++)
        out[i] = 0.0;
    for (Py_ssize_t i = 0; i < (BAND + 1) * size; i++)
        band[i] = 0.0;
    for (Py_ssize_t r = 0; r < n; r++) {
        sigma[r] = lam[r] / s[r];
        row_transpose(cols + r * width, coefs + r * width, width, mu / s[r], out);
        row_gram(cols + r * width, coefs + r * width, width, sigma[r], band, size);
    }
    for (Py_ssize_t i = 0; i < size; i++)
        out[i] = grad[i] + out[i];
    result = Py_NewRef(Py_None);
done:
    for (int i = 0; i < 8; i++)
        PyBuffer_Release(&b[i]);
    return result;
}

/*
 * The log barrier sum log s_r of slacks, nan when some s_r <= 0 (outside): the log of
 * the product of each LOG_BLOCK slacks in turn (one log instead of eight, the same sum
 * to rounding), of each slack alone in a block whose product leaves [1e-290, 1e290].
 * Summed in order, so every caller gets the same value for the same slacks.
 */
#define LOG_BLOCK 8
static double
log_sum(const double *s, Py_ssize_t n)
{
    double total = 0.0;
    Py_ssize_t r = 0;
    for (; r + LOG_BLOCK <= n; r += LOG_BLOCK) {
        double product = 1.0;
        int inside = 1;
        for (int k = 0; k < LOG_BLOCK; k++) {
            inside &= s[r + k] > 0.0;
            product *= s[r + k];
        }
        if (!inside)
            return NAN;
        if (product > 1e-290 && product < 1e290)
            total += log(product);
        else
            for (int k = 0; k < LOG_BLOCK; k++)
                total += log(s[r + k]);
    }
    for (; r < n; r++) {
        if (!(s[r] > 0.0))
            return NAN;
        total += log(s[r]);
    }
    return total;
}

/* log_barrier(s) -> sum log s, nan when some s <= 0 (slacks of any rows). */
static PyObject *
log_barrier(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer s;
    if (!PyArg_ParseTuple(args, "y*", &s))
        return NULL;
    const double total = log_sum(s.buf, s.len / (Py_ssize_t)sizeof(double));
    PyBuffer_Release(&s);
    return PyFloat_FromDouble(total);
}

/*
 * slack_barrier(cols, coefs, bounds, x, s) -> sum log s: the slacks s = b - G x and their
 * log barrier (log_sum).
 */
static PyObject *
slack_barrier(PyObject *Py_UNUSED(self), PyObject *args)
{
    int width;
    Py_buffer b[5];
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*", &b[0], &b[1], &b[2], &b[3], &b[4]))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double);
    const Py_ssize_t n = b[2].len / dsz, size = b[3].len / dsz;
    if (n == 0 || b[4].len != n * dsz) {
        PyErr_SetString(PyExc_ValueError, "slack_barrier: inconsistent sizes");
        goto done;
    }
    if (rows_shape(&b[0], &b[1], n, size, &width) < 0)
        goto done;
    const long long *cols = b[0].buf;
    const double *coefs = b[1].buf, *bounds = b[2].buf, *x = b[3].buf;
    double *s = b[4].buf;
    for (Py_ssize_t r = 0; r < n; r++)
        s[r] = bounds[r] - row_apply(cols + r * width, coefs + r * width, width, x);
    result = PyFloat_FromDouble(log_sum(s, n));
done:
    for (int i = 0; i < 5; i++)
        PyBuffer_Release(&b[i]);
    return result;
}

/*
 * linear_rows(count, fixed, finite, cols, coefs, bound, point, segment, simple,
 * simple_var, simple_sign, speed, speed_point, ends, end_weights, end_joint, end_point):
 * the structure of solvers.limits' linear rows (see _linear_rows there), into buffers
 * sized by it. Blocks (joint j, kind: position or velocity, side: upper or lower) in that
 * order, those flagged in finite (8 bytes). A block's row r, point i = fixed - kind + r,
 * holds P_i (position) or P_{i+1} - P_i (velocity), on ROW_WIDTH = 2 consecutive free
 * columns from its first, shifted left at the end; entries on fixed points are its end
 * weights (start, goal) instead.
 */
static PyObject *
linear_rows(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_ssize_t count, fixed;
    Py_buffer b[15];
    if (!PyArg_ParseTuple(args, "nny*w*w*w*w*w*w*w*w*w*w*w*w*w*w*", &count, &fixed, &b[0],
                          &b[1], &b[2], &b[3], &b[4], &b[5], &b[6], &b[7], &b[8], &b[9],
                          &b[10], &b[11], &b[12], &b[13], &b[14]))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t free = count - 2 * fixed, i8 = (Py_ssize_t)sizeof(long long);
    const Py_ssize_t d8 = (Py_ssize_t)sizeof(double);
    const unsigned char *finite = b[0].buf;
    Py_ssize_t rows = 0, speeds = 0, ends = 0;
    if (b[0].len == 8 && free >= 0 && fixed >= 1)
        for (int k = 0; k < 8; k++)
            if (finite[k] && free > 0) {
                const int kind = (k >> 1) & 1;
                rows += free + kind;
                speeds += kind ? free + 1 : 0;
                ends += kind ? 2 : 0;
            }
    if (b[0].len != 8 || free < 0 || fixed < 1 || b[1].len != 2 * rows * i8
        || b[2].len != 2 * rows * d8 || b[3].len != rows * i8 || b[4].len != rows * i8
        || b[5].len != rows * i8 || b[6].len != rows || b[7].len != rows * i8
        || b[8].len != rows * d8 || b[9].len != speeds * i8 || b[10].len != speeds * i8
        || b[11].len != ends * i8 || b[12].len != 2 * ends * d8 || b[13].len != ends * i8
        || b[14].len != ends * i8) {
        PyErr_SetString(PyExc_ValueError, "linear_rows: inconsistent sizes");
        goto done;
    }
    long long *cols = b[1].buf, *bound = b[3].buf, *point = b[4].buf, *segment = b[5].buf;
    long long *simple_var = b[7].buf, *speed = b[9].buf, *speed_point = b[10].buf;
    long long *end_row = b[11].buf, *end_joint = b[13].buf, *end_point = b[14].buf;
    double *coefs = b[2].buf, *simple_sign = b[8].buf, *end_weights = b[12].buf;
    unsigned char *simple = b[6].buf;
    Py_ssize_t at = 0, sp = 0, en = 0;
    for (int k = 0; k < 8 && free > 0; k++) {
        if (!finite[k])
            continue;
        const int j = k >> 2, kind = (k >> 1) & 1, side = k & 1, width = kind + 1;
        const double sign = 1.0 - 2.0 * side, value[2] = {kind ? -1.0 : 1.0, 1.0};
        for (Py_ssize_t r = 0; r < free + width - 1; r++, at++) {
            Py_ssize_t first = r - (width - 1) > 0 ? r - (width - 1) : 0;
            first = first < (free - 2 > 0 ? free - 2 : 0) ? first : (free - 2 > 0 ? free - 2 : 0);
            double coef[2] = {0.0, 0.0}, weight[2] = {0.0, 0.0};
            for (int o = 0; o < width; o++) {
                const Py_ssize_t shift = width - 1 - o;
                if (r < shift)
                    weight[0] += value[o];
                else if (r >= shift + free)
                    weight[1] += value[o];
                else
                    coef[r - shift - first] = value[o];
            }
            int pick = -1, nonzero = 0;
            for (int c = 0; c < 2; c++) {
                const Py_ssize_t col = first + c < free - 1 ? first + c : free - 1;
                cols[2 * at + c] = 2 * col + j;
                coefs[2 * at + c] = coef[c] * sign;
                if (coefs[2 * at + c] != 0.0) {
                    nonzero++;
                    pick = pick < 0 ? c : pick;
                }
            }
            pick = pick < 0 ? 0 : pick;
            const Py_ssize_t i = fixed - width + 1 + r;
            Py_ssize_t seg = i > fixed ? i : fixed;
            seg = seg < count - fixed - WIDTH ? seg : count - fixed - WIDTH;
            seg = seg > 0 ? seg : 0;
            bound[at] = 4 * j + 2 * kind + side;
            point[at] = i;
            segment[at] = seg < count - WIDTH ? seg : count - WIDTH;
            simple[at] = kind == 0 && nonzero == 1;
            simple_var[at] = cols[2 * at + pick];
            simple_sign[at] = coefs[2 * at + pick];
            if (kind) {
                speed[sp] = at;
                speed_point[sp++] = i;
            }
            if (weight[0] != 0.0 || weight[1] != 0.0) {
                end_row[en] = at;
                end_weights[2 * en] = weight[0];
                end_weights[2 * en + 1] = weight[1];
                end_joint[en] = j;
                end_point[en++] = i;
            }
        }
    }
    result = Py_NewRef(Py_None);
done:
    for (int i = 0; i < 15; i++)
        PyBuffer_Release(&b[i]);
    return result;
}

static PyMethodDef methods[] = {
    {"distances", distances, METH_VARARGS,
     "distances(line, p, seg, basis, fixed, size, d, coefs): the hand's distance from the\n"
     "line at the checks and, unless coefs is empty, its gradient on their 12 local\n"
     "variables (0 on fixed control points)."},
    {"barrier", barrier, METH_VARARGS,
     "barrier(cols, coefs, s, lam, mu, grad, sigma, barrier_grad, band): sigma = lam / s,\n"
     "barrier_grad = grad + G^T (mu / s), band = G^T diag(sigma) G (upper band storage)."},
    {"log_barrier", log_barrier, METH_VARARGS,
     "log_barrier(s) -> sum log s, or nan when some s <= 0 (outside)."},
    {"slack_barrier", slack_barrier, METH_VARARGS,
     "slack_barrier(cols, coefs, bounds, x, s) -> sum log s: s = bounds - G x, and the log\n"
     "barrier (nan when some s <= 0)."},
    {"linear_rows", linear_rows, METH_VARARGS,
     "linear_rows(count, fixed, finite, cols, coefs, bound, point, segment, simple,\n"
     "simple_var, simple_sign, speed, speed_point, ends, end_weights, end_joint,\n"
     "end_point): the structure of the linear rows into buffers of its sizes."},
    {"rows", rows, METH_VARARGS,
     "rows(mode, cols, coefs, v, out): G x (mode 0), out += G^T y (1) or\n"
     "out += G^T diag(sigma) G in upper band storage (2)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "_limits_kernel",
    .m_doc = "Compiled rows of solvers.limits: G x, G^T y, G^T diag(sigma) G, the corridor.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__limits_kernel(void)
{
    return PyModule_Create(&module);
}
