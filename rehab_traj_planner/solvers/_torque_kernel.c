/*
 * J = sum_n w_n tau_n^T tau_n (eq. 22 by quadrature) and its banded derivatives over a
 * quintic B-spline, node by node in one pass: the compiled form of
 * solvers.torque_cost's sum of model.dynamics.inverse_dynamics_partials and
 * inverse_dynamics_curvature (eqs. 3-9, 12), which test/solvers checks it against.
 *
 * Variables are the interleaved control points 2 i + j (point i, joint j); a node
 * on segment s depends on points s .. s + 5 only, the 12 local variables. The
 * Hessian is returned in LAPACK upper band storage, BAND = 11 superdiagonals.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define WIDTH 6
#define LOCAL 12
#define BAND 11
#define ORDERS 3
#define MAX_MUSCLES 16

enum { VALUE = 0, EXACT = 1, GAUSS_NEWTON = 2 };

typedef struct {
    double alpha, beta, delta, b[4];
} Arm;

typedef struct {
    int count;
    double lever[MAX_MUSCLES][2], offset[MAX_MUSCLES], l0[MAX_MUSCLES];
    double gain[MAX_MUSCLES], rate[MAX_MUSCLES];
} Muscles;

/* tau of eq. (3) and, when d is not NULL, d tau / dz for z = (q, qd, qdd): d[i][k]. */
static void
torque(const Arm *arm, const Muscles *mus, const double z[6], double tau[2], double d[2][6],
       double second[MAX_MUSCLES])
{
    const double b = arm->beta, s2 = sin(z[1]), c2 = cos(z[1]);
    const double w1 = z[2], w2 = z[3], a1 = z[4], a2 = z[5];
    const double m00 = arm->alpha + 2.0 * b * c2, m01 = arm->delta + b * c2, m11 = arm->delta;
    /* eqs. (4)-(6): M qdd + C qd + B qd */
    tau[0] = m00 * a1 + m01 * a2 + arm->b[0] * w1 + arm->b[1] * w2 - b * s2 * (2.0 * w1 * w2 + w2 * w2);
    tau[1] = m01 * a1 + m11 * a2 + arm->b[2] * w1 + arm->b[3] * w2 + b * s2 * w1 * w1;
    if (d != NULL) {
        d[0][0] = 0.0;
        d[1][0] = 0.0;
        d[0][1] = -b * s2 * (2.0 * a1 + a2) - b * c2 * (2.0 * w1 * w2 + w2 * w2);
        d[1][1] = -b * s2 * a1 + b * c2 * w1 * w1;
        d[0][2] = arm->b[0] - 2.0 * b * s2 * w2;
        d[0][3] = arm->b[1] - 2.0 * b * s2 * (w1 + w2);
        d[1][2] = arm->b[2] + 2.0 * b * s2 * w1;
        d[1][3] = arm->b[3];
        d[0][4] = m00;
        d[0][5] = m01;
        d[1][4] = m01;
        d[1][5] = m11;
    }
    /* eq. (12), with the slope taken from the right at l = l0; tau_muscles = -(dl/dq)^T F */
    for (int k = 0; k < mus->count; k++) {
        const double *j = mus->lever[k];
        const double stretch = j[0] * z[0] + j[1] * z[1] + mus->offset[k] - mus->l0[k];
        const double growth = exp(mus->rate[k] * (stretch > 0.0 ? stretch : 0.0));
        const double force = mus->gain[k] * (growth - 1.0);
        tau[0] += force * j[0];
        tau[1] += force * j[1];
        if (d != NULL) {
            const double slope = stretch >= 0.0 ? mus->gain[k] * mus->rate[k] * growth : 0.0;
            d[0][0] += slope * j[0] * j[0];
            d[0][1] += slope * j[0] * j[1];
            d[1][0] += slope * j[1] * j[0];
            d[1][1] += slope * j[1] * j[1];
            second[k] = slope * mus->rate[k];
        }
    }
}

/* Sum_i lam_i d2 tau_i / dz dz, added to h (symmetric 6 x 6). */
static void
add_curvature(const Arm *arm, const Muscles *mus, const double z[6], const double lam[2],
              const double second[MAX_MUSCLES], double h[6][6])
{
    const double b = arm->beta, s2 = sin(z[1]), c2 = cos(z[1]);
    const double w1 = z[2], w2 = z[3], a1 = z[4], a2 = z[5], l1 = lam[0], l2 = lam[1];
    const double q2w1 = l1 * (-2.0 * b * c2 * w2) + l2 * (2.0 * b * c2 * w1);
    const double q2w2 = l1 * (-2.0 * b * c2 * (w1 + w2));
    const double q2a1 = -b * s2 * (2.0 * l1 + l2), q2a2 = -b * s2 * l1;
    h[1][1] += l1 * (-b * c2 * (2.0 * a1 + a2) + b * s2 * (2.0 * w1 * w2 + w2 * w2))
               + l2 * (-b * c2 * a1 - b * s2 * w1 * w1);
    h[1][2] += q2w1;
    h[2][1] += q2w1;
    h[1][3] += q2w2;
    h[3][1] += q2w2;
    h[1][4] += q2a1;
    h[4][1] += q2a1;
    h[1][5] += q2a2;
    h[5][1] += q2a2;
    h[2][2] += 2.0 * b * s2 * l2;
    h[2][3] += -2.0 * b * s2 * l1;
    h[3][2] += -2.0 * b * s2 * l1;
    h[3][3] += -2.0 * b * s2 * l1;
    for (int k = 0; k < mus->count; k++) {
        const double *j = mus->lever[k];
        const double c = (l1 * j[0] + l2 * j[1]) * second[k];
        h[0][0] += c * j[0] * j[0];
        h[0][1] += c * j[0] * j[1];
        h[1][0] += c * j[1] * j[0];
        h[1][1] += c * j[1] * j[1];
    }
}

static int
read_model(Py_buffer *arm_buf, Py_buffer *mus_buf, Arm *arm, Muscles *mus)
{
    if (arm_buf->len != 7 * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "arm: 7 doubles (alpha, beta, delta, B row-major)");
        return -1;
    }
    const double *a = arm_buf->buf;
    arm->alpha = a[0];
    arm->beta = a[1];
    arm->delta = a[2];
    memcpy(arm->b, a + 3, 4 * sizeof(double));
    Py_ssize_t k = mus_buf->len / (Py_ssize_t)(6 * sizeof(double));
    if (mus_buf->len % (Py_ssize_t)(6 * sizeof(double)) != 0 || k > MAX_MUSCLES) {
        PyErr_SetString(PyExc_ValueError, "muscles: rows of 6 doubles (c1, c2, d, l0, gain, rate)");
        return -1;
    }
    const double *m = mus_buf->buf;
    mus->count = (int)k;
    for (int i = 0; i < mus->count; i++, m += 6) {
        mus->lever[i][0] = m[0];
        mus->lever[i][1] = m[1];
        mus->offset[i] = m[2];
        mus->l0[i] = m[3];
        mus->gain[i] = m[4];
        mus->rate[i] = m[5];
    }
    return 0;
}

static PyObject *
accumulate(PyObject *Py_UNUSED(self), PyObject *args)
{
    int mode;
    Py_buffer arm_buf, mus_buf, p_buf, seg_buf, w_buf, basis_buf, grad_buf, hess_buf;
    if (!PyArg_ParseTuple(args, "iy*y*y*y*y*y*w*w*", &mode, &arm_buf, &mus_buf, &p_buf,
                          &seg_buf, &w_buf, &basis_buf, &grad_buf, &hess_buf))
        return NULL;
    PyObject *result = NULL;
    Arm arm;
    Muscles mus;
    const Py_ssize_t size = p_buf.len / (Py_ssize_t)sizeof(double);   /* 2 x points */
    const Py_ssize_t n = w_buf.len / (Py_ssize_t)sizeof(double);
    if (read_model(&arm_buf, &mus_buf, &arm, &mus) < 0)
        goto done;
    if (mode < VALUE || mode > GAUSS_NEWTON || size % 2 != 0
        || seg_buf.len != n * (Py_ssize_t)sizeof(long long)
        || basis_buf.len != n * ORDERS * WIDTH * (Py_ssize_t)sizeof(double)
        || (mode != VALUE && (grad_buf.len != size * (Py_ssize_t)sizeof(double)
                              || hess_buf.len != (BAND + 1) * size * (Py_ssize_t)sizeof(double)))) {
        PyErr_SetString(PyExc_ValueError, "accumulate: inconsistent sizes");
        goto done;
    }
    const double *p = p_buf.buf, *w = w_buf.buf, *basis = basis_buf.buf;
    const long long *seg = seg_buf.buf;
    double *grad = grad_buf.buf, *hess = hess_buf.buf;
    double cost = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const long long s = seg[i];
        if (s < 0 || 2 * (s + WIDTH) > size) {
            PyErr_SetString(PyExc_ValueError, "accumulate: segment out of range");
            goto done;
        }
        if (w[i] == 0.0)
            continue;
        const double *bas = basis + i * ORDERS * WIDTH, *loc = p + 2 * s;
        double z[6] = {0.0}, tau[2], d[2][6], second[MAX_MUSCLES];
        for (int o = 0; o < ORDERS; o++)
            for (int a = 0; a < WIDTH; a++) {
                z[2 * o] += bas[o * WIDTH + a] * loc[2 * a];
                z[2 * o + 1] += bas[o * WIDTH + a] * loc[2 * a + 1];
            }
        torque(&arm, &mus, z, tau, mode == VALUE ? NULL : d, second);
        cost += w[i] * (tau[0] * tau[0] + tau[1] * tau[1]);
        if (mode == VALUE)
            continue;
        /* dJ/dz = 2 w tau^T d, d2J/dz2 = 2 w (d^T d + sum_i tau_i d2 tau_i/dz2) */
        double h[6][6];
        for (int a = 0; a < 6; a++)
            for (int b = 0; b < 6; b++)
                h[a][b] = 2.0 * w[i] * (d[0][a] * d[0][b] + d[1][a] * d[1][b]);
        if (mode == EXACT) {
            const double lam[2] = {2.0 * w[i] * tau[0], 2.0 * w[i] * tau[1]};
            add_curvature(&arm, &mus, z, lam, second, h);
            double gz[6];
            for (int a = 0; a < 6; a++)
                gz[a] = 2.0 * w[i] * (tau[0] * d[0][a] + tau[1] * d[1][a]);
            /* z_{2o+j} = sum_a B_o,a P_{s+a, j}: local gradient L^T gz */
            for (int a = 0; a < WIDTH; a++)
                for (int j = 0; j < 2; j++) {
                    double g = 0.0;
                    for (int o = 0; o < ORDERS; o++)
                        g += bas[o * WIDTH + a] * gz[2 * o + j];
                    grad[2 * (s + a) + j] += g;
                }
        }
        /* L^T h L: t = h L (6 x 12), then the upper triangle of L^T t into the band */
        double t[6][LOCAL];
        for (int r = 0; r < 6; r++)
            for (int a = 0; a < WIDTH; a++)
                for (int j = 0; j < 2; j++) {
                    double v = 0.0;
                    for (int o = 0; o < ORDERS; o++)
                        v += h[r][2 * o + j] * bas[o * WIDTH + a];
                    t[r][2 * a + j] = v;
                }
        const Py_ssize_t base = 2 * s;
        for (int a = 0; a < WIDTH; a++)
            for (int j = 0; j < 2; j++) {
                const int row = 2 * a + j;
                for (int col = row; col < LOCAL; col++) {
                    double v = 0.0;
                    for (int o = 0; o < ORDERS; o++)
                        v += bas[o * WIDTH + a] * t[2 * o + j][col];
                    hess[(BAND + row - col) * size + base + col] += v;
                }
            }
    }
    result = PyFloat_FromDouble(cost);
done:
    PyBuffer_Release(&arm_buf);
    PyBuffer_Release(&mus_buf);
    PyBuffer_Release(&p_buf);
    PyBuffer_Release(&seg_buf);
    PyBuffer_Release(&w_buf);
    PyBuffer_Release(&basis_buf);
    PyBuffer_Release(&grad_buf);
    PyBuffer_Release(&hess_buf);
    return result;
}

static PyMethodDef methods[] = {
    {"accumulate", accumulate, METH_VARARGS,
     "accumulate(mode, arm, muscles, p, seg, w, basis, grad, hess) -> J\n\n"
     "Add the nodes' share of J, and for mode 1 (exact) its gradient and Hessian, for\n"
     "mode 2 the Gauss-Newton Hessian, to grad and hess (upper band storage)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "_torque_kernel",
    .m_doc = "Compiled node loop of the spline torque cost (solvers.torque_cost).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__torque_kernel(void)
{
    return PyModule_Create(&module);
}
