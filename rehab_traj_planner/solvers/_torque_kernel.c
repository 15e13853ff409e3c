/*
 * J = int tau^T tau dt (eq. 22) over a quintic B-spline and its banded derivatives, in
 * one pass over the segments: the compiled core of solvers.torque_cost.
 *
 * Per segment: the l = l0 crossings of the muscles (the kink of eq. 12), Gauss-Legendre
 * nodes on the whole segment or on each piece between crossings, eq. (3) with its
 * partials and curvature at each node (as model.dynamics.inverse_dynamics_partials and
 * inverse_dynamics_curvature, which test/solvers checks this against), and the Hessian
 * term of the moving split points at each crossing. A line search's accepted trial is
 * evaluated twice, its value then its derivatives: the value pass keeps its crossings and
 * node states in a trace, which the exact pass at the same point reads back.
 *
 * Variables are the interleaved control points 2 i + j (point i, joint j); a node on
 * segment s depends on points s .. s + 5 only, the 12 local variables. The Hessian is
 * returned in LAPACK upper band storage, BAND = 11 superdiagonals.
 */
#define _POSIX_C_SOURCE 200809L
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>
#include <stdlib.h>
#include <pthread.h>
#include <unistd.h>
#include <time.h>

#define WIDTH 6
#define LOCAL 12
#define BAND 11
#define ORDERS 3
#define MAX_MUSCLES 16
#define SAMPLES 9                            /* samples per segment bracketing crossings */
#define MAX_CROSSINGS (MAX_MUSCLES * (SAMPLES - 1))
#define STATE 10        /* a node's record in a value pass's trace: z, sin and cos of the
                           elbow, tau; then each muscle's growth */
#define PARALLEL_SEGMENTS 128  /* a pass over this many segments runs as two halves; from
                                  32, the worker's polling slowed short reaches' ROS replies */
static Py_ssize_t split_segments = PARALLEL_SEGMENTS;   /* (set_split) */

enum { VALUE = 0, EXACT = 1, GAUSS_NEWTON = 2 };

typedef struct {
    double alpha, beta, delta, b[4];
} Arm;

typedef struct {
    int count;
    double lever[MAX_MUSCLES][2], offset[MAX_MUSCLES], l0[MAX_MUSCLES];
    double gain[MAX_MUSCLES], rate[MAX_MUSCLES];
} Muscles;

/* sin and cos of the elbow angle, once per node */
typedef struct {
    double s2, c2;
} Elbow;

/* M(q) of eq. (4) from cos q2: m00, m01 = m10, m11 */
static inline void
mass(const Arm *arm, double c2, double m[3])
{
    m[0] = arm->alpha + 2.0 * arm->beta * c2;
    m[1] = arm->delta + arm->beta * c2;
    m[2] = arm->delta;
}

/* l - l0 of muscle k at joint angles q (eq. 10: l = j . q + d) */
static inline double
stretch_of(const Muscles *mus, int k, const double q[2])
{
    const double *j = mus->lever[k];
    return j[0] * q[0] + j[1] * q[1] + mus->offset[k] - mus->l0[k];
}

/* tau of eq. (3) and each muscle's exp(rate stretch) of eq. (12) (1 while slack) */
static void
torque(const Arm *arm, const Muscles *mus, const double z[6], const Elbow *e, double tau[2],
       double growth[MAX_MUSCLES])
{
    const double b = arm->beta, s2 = e->s2, c2 = e->c2;
    const double w1 = z[2], w2 = z[3], a1 = z[4], a2 = z[5];
    double m[3];
    mass(arm, c2, m);
    const double m00 = m[0], m01 = m[1], m11 = m[2];
    /* eqs. (4)-(6): M qdd + C qd + B qd */
    tau[0] = m00 * a1 + m01 * a2 + arm->b[0] * w1 + arm->b[1] * w2 - b * s2 * (2.0 * w1 * w2 + w2 * w2);
    tau[1] = m01 * a1 + m11 * a2 + arm->b[2] * w1 + arm->b[3] * w2 + b * s2 * w1 * w1;
    /* eq. (12); tau_muscles = -(dl/dq)^T F */
    for (int k = 0; k < mus->count; k++) {
        const double *j = mus->lever[k];
        const double stretch = stretch_of(mus, k, z);
        growth[k] = stretch > 0.0 ? exp(mus->rate[k] * stretch) : 1.0;   /* exp(0) */
        const double force = mus->gain[k] * (growth[k] - 1.0);
        tau[0] += force * j[0];
        tau[1] += force * j[1];
    }
}

/* d tau / dz for z = (q, qd, qdd), d[i][k], the muscles' slope taken from the right at l0. */
static void
partials(const Arm *arm, const Muscles *mus, const double z[6], const Elbow *e,
         const double growth[MAX_MUSCLES], double d[2][6], double second[MAX_MUSCLES])
{
    const double b = arm->beta, s2 = e->s2, c2 = e->c2;
    const double w1 = z[2], w2 = z[3], a1 = z[4], a2 = z[5];
    double m[3];
    mass(arm, c2, m);
    const double m00 = m[0], m01 = m[1], m11 = m[2];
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
    for (int k = 0; k < mus->count; k++) {
        const double *j = mus->lever[k];
        const double stretch = stretch_of(mus, k, z);
        const double slope = stretch >= 0.0 ? mus->gain[k] * mus->rate[k] * growth[k] : 0.0;
        d[0][0] += slope * j[0] * j[0];
        d[0][1] += slope * j[0] * j[1];
        d[1][0] += slope * j[1] * j[0];
        d[1][1] += slope * j[1] * j[1];
        second[k] = slope * mus->rate[k];
    }
}

/* Sum_i lam_i d2 tau_i / dz dz, added to h (symmetric 6 x 6). */
static void
add_curvature(const Arm *arm, const Muscles *mus, const double z[6], const Elbow *e,
              const double lam[2], const double second[MAX_MUSCLES], double h[6][6])
{
    const double b = arm->beta, s2 = e->s2, c2 = e->c2;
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
read_arm(Py_buffer *arm_buf, Arm *arm)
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
    return 0;
}

static int
read_muscles(Py_buffer *mus_buf, Muscles *mus)
{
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

/* d^m B_{s+a} / dt^m at local x, m = 0, 1, 2, from the power coefficients c[a][power]. */
static void
basis_at(const double *c, double h, double x, double out[ORDERS][WIDTH])
{
    double xp[WIDTH];
    xp[0] = 1.0;
    for (int k = 1; k < WIDTH; k++)
        xp[k] = xp[k - 1] * x;
    for (int a = 0; a < WIDTH; a++) {
        const double *ca = c + a * WIDTH;
        double v = 0.0, d1 = 0.0, d2 = 0.0;
        for (int k = 0; k < WIDTH; k++)
            v += ca[k] * xp[k];
        for (int k = 1; k < WIDTH; k++)
            d1 += k * ca[k] * xp[k - 1];
        for (int k = 2; k < WIDTH; k++)
            d2 += k * (k - 1) * ca[k] * xp[k - 2];
        out[0][a] = v;
        out[1][a] = d1 / h;
        out[2][a] = d2 / (h * h);
    }
}

/* q, qd, qdd at a node: z_{2o+j} = sum_a B_o,a P_{s+a, j}. */
static void
node_state(const double bas[ORDERS][WIDTH], const double *loc, double z[6])
{
    for (int o = 0; o < ORDERS; o++) {
        z[2 * o] = 0.0;
        z[2 * o + 1] = 0.0;
        for (int a = 0; a < WIDTH; a++) {
            z[2 * o] += bas[o][a] * loc[2 * a];
            z[2 * o + 1] += bas[o][a] * loc[2 * a + 1];
        }
    }
}

/*
 * The l = l0 crossings on one segment, sorted by x: l - l0 is a quintic in x with
 * control values g_a; by the convex hull it can change sign only where they do. Bracket
 * at SAMPLES, then Newton from the secant, kept in the bracket (1e-2 ... 1e-16).
 */
static int
segment_crossings(const Muscles *mus, const double *loc, const double *c, double xs[],
                  int ms[])
{
    int count = 0;
    for (int m = 0; m < mus->count; m++) {
        double g[WIDTH], lo = INFINITY, hi = -INFINITY;
        for (int a = 0; a < WIDTH; a++) {
            g[a] = stretch_of(mus, m, loc + 2 * a);
            lo = g[a] < lo ? g[a] : lo;
            hi = g[a] > hi ? g[a] : hi;
        }
        if (!(lo < 0.0 && hi > 0.0))
            continue;
        double poly[WIDTH] = {0.0}, value[SAMPLES];
        for (int a = 0; a < WIDTH; a++)
            for (int k = 0; k < WIDTH; k++)
                poly[k] += g[a] * c[a * WIDTH + k];
        for (int i = 0; i < SAMPLES; i++) {
            const double x = i / (SAMPLES - 1.0);
            double v = 0.0;
            for (int k = WIDTH - 1; k >= 0; k--)
                v = v * x + poly[k];
            value[i] = v;
        }
        for (int i = 0; i + 1 < SAMPLES; i++) {
            if (!(value[i] * value[i + 1] < 0.0))
                continue;
            const double a0 = i / (SAMPLES - 1.0), a1 = (i + 1) / (SAMPLES - 1.0);
            double root = a0 - value[i] * (a1 - a0) / (value[i + 1] - value[i]);
            for (int it = 0; it < 3; it++) {
                double v = 0.0, slope = 0.0;
                for (int k = WIDTH - 1; k >= 0; k--) {
                    slope = slope * root + v;
                    v = v * root + poly[k];
                }
                root -= v / (slope == 0.0 ? 1.0 : slope);
                root = root < a0 ? a0 : (root > a1 ? a1 : root);
            }
            int at = count++;              /* insertion, sorted by x */
            while (at > 0 && xs[at - 1] > root) {
                xs[at] = xs[at - 1];
                ms[at] = ms[at - 1];
                at--;
            }
            xs[at] = root;
            ms[at] = m;
        }
    }
    return count;
}

/*
 * Add one node's w tau^T tau to J and, by mode, its derivatives to the segment's local
 * gradient and (upper) Hessian on its 12 local variables. A record (not NULL) gets the
 * node's state, or gives it when kept (an exact pass after a value pass at the same p).
 */
static double
add_node(int mode, const Arm *arm, const Muscles *mus, const double bas[ORDERS][WIDTH],
         const double *loc, double w, double grad[LOCAL], double hess[LOCAL][LOCAL],
         double *record, int kept)
{
    double z[6], tau[2], growth[MAX_MUSCLES];
    Elbow e;
    if (kept) {             /* the node's state from the value pass at the same p */
        memcpy(z, record, 6 * sizeof(double));
        e.s2 = record[6];
        e.c2 = record[7];
        tau[0] = record[8];
        tau[1] = record[9];
        memcpy(growth, record + STATE, (size_t)mus->count * sizeof(double));
    } else {
        node_state(bas, loc, z);
        e.s2 = sin(z[1]);
        e.c2 = cos(z[1]);
        torque(arm, mus, z, &e, tau, growth);
        if (record != NULL) {
            memcpy(record, z, 6 * sizeof(double));
            record[6] = e.s2;
            record[7] = e.c2;
            record[8] = tau[0];
            record[9] = tau[1];
            memcpy(record + STATE, growth, (size_t)mus->count * sizeof(double));
        }
    }
    double d[2][6], second[MAX_MUSCLES];
    const double cost = w * (tau[0] * tau[0] + tau[1] * tau[1]);
    if (mode == VALUE)
        return cost;
    partials(arm, mus, z, &e, growth, d, second);
    /* dJ/dz = 2 w tau^T d, d2J/dz2 = 2 w (d^T d + sum_i tau_i d2 tau_i/dz2) */
    double h[6][6];
    for (int a = 0; a < 6; a++)
        for (int b = 0; b < 6; b++)
            h[a][b] = 2.0 * w * (d[0][a] * d[0][b] + d[1][a] * d[1][b]);
    if (mode == EXACT) {
        const double lam[2] = {2.0 * w * tau[0], 2.0 * w * tau[1]};
        add_curvature(arm, mus, z, &e, lam, second, h);
        double gz[6];
        for (int a = 0; a < 6; a++)
            gz[a] = 2.0 * w * (tau[0] * d[0][a] + tau[1] * d[1][a]);
        for (int a = 0; a < WIDTH; a++)          /* the local gradient L^T gz */
            for (int j = 0; j < 2; j++) {
                double g = 0.0;
                for (int o = 0; o < ORDERS; o++)
                    g += bas[o][a] * gz[2 * o + j];
                grad[2 * a + j] += g;
            }
    }
    /* L^T h L: t = h L (6 x 12), then the upper triangle of L^T t into the band */
    double t[6][LOCAL];
    for (int r = 0; r < 6; r++)
        for (int a = 0; a < WIDTH; a++)
            for (int j = 0; j < 2; j++) {
                double v = 0.0;
                for (int o = 0; o < ORDERS; o++)
                    v += h[r][2 * o + j] * bas[o][a];
                t[r][2 * a + j] = v;
            }
    for (int a = 0; a < WIDTH; a++)
        for (int j = 0; j < 2; j++) {
            const int row = 2 * a + j;
            for (int col = row; col < LOCAL; col++) {
                double v = 0.0;
                for (int o = 0; o < ORDERS; o++)
                    v += bas[o][a] * t[2 * o + j][col];
                hess[row][col] += v;
            }
        }
    return cost;
}

/*
 * The split points' Hessian term at a crossing of muscle m: d tau / dP jumps by
 * k D_m^T (D_m B) with k = dF/dl at l0+ (eq. 12), and the crossing moves by
 * dt_s/dP = -(D_m B) / (dl/dt).
 */
static void
add_crossing(const Arm *arm, const Muscles *mus, const double bas[ORDERS][WIDTH],
             const double *loc, int m, double hess[LOCAL][LOCAL])
{
    double z[6], tau[2], dl[LOCAL], growth[MAX_MUSCLES];
    node_state(bas, loc, z);
    const Elbow e = {sin(z[1]), cos(z[1])};
    torque(arm, mus, z, &e, tau, growth);
    const double *j = mus->lever[m];
    const double rate = fabs(j[0] * z[2] + j[1] * z[3]);
    if (rate == 0.0)
        return;
    const double kink = mus->gain[m] * mus->rate[m];
    const double scale = 2.0 * kink * (tau[0] * j[0] + tau[1] * j[1]) / rate;
    for (int a = 0; a < WIDTH; a++) {
        dl[2 * a] = bas[0][a] * j[0];
        dl[2 * a + 1] = bas[0][a] * j[1];
    }
    for (int row = 0; row < LOCAL; row++)
        for (int col = row; col < LOCAL; col++)
            hess[row][col] += scale * dl[row] * dl[col];
}

typedef struct {
    int mode;
    Arm arm;
    Muscles mus;
    Py_buffer bufs[10];
    int held;               /* buffers to release */
} Call;

static void
release(Call *call)
{
    for (int i = 0; i < call->held; i++)
        PyBuffer_Release(&call->bufs[i]);
}

/* What the segments of one pass share: the points, the spline, its nodes, the mode. */
typedef struct {
    const double *p, *coef, *hs, *xg, *wg, *table;
    int nodes, mode, kept;
    Py_ssize_t stride;          /* of the trace's node records */
} Pass;

/*
 * Segments from .. to - 1 of a pass, with their own sums (grad and hess hold the variables
 * from 2 from on; hess: width columns in band storage) and their own part of the trace
 * (at, before room; tracing: still being kept).
 */
typedef struct {
    const Call *call;
    const Pass *pass;
    Py_ssize_t from, to;
    double *grad, *hess;
    Py_ssize_t width;
    double *trace;
    Py_ssize_t at, room;
    int tracing;
    double cost;                /* their J, once passed */
} Half;

/*
 * Add up a Half's segments into its sums, its J into cost.
 * Compiled twice, for AVX2 and for baseline x86-64, with everything it calls inlined
 * (flatten); the loader picks one for the CPU. Contraction stays off (-std=c99) and no
 * sum is reordered, so both give the same bits; AVX2 only widens the vector loops (the
 * pass is 15-20 % faster). Other CPUs and compilers build the one baseline version.
 */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && defined(__ELF__)
__attribute__((target_clones("avx2", "default"), flatten))
#endif
static void
segment_pass(Half *half)
{
    const Call *call = half->call;
    const Pass *pass = half->pass;
    double *grad = half->grad, *hess = half->hess, *trace = half->trace;
    const Py_ssize_t width = half->width, room = half->room, first = 2 * half->from;
    const double *p = pass->p, *coef = pass->coef, *hs = pass->hs, *xg = pass->xg;
    const double *wg = pass->wg, *table = pass->table;
    const int nodes = pass->nodes, mode = pass->mode, kept = pass->kept;
    const Py_ssize_t stride = pass->stride;
    double cost = 0.0, xs[MAX_CROSSINGS + 2], bas[ORDERS][WIDTH];
    int ms[MAX_CROSSINGS];
    Py_ssize_t at = half->at;
    int tracing = half->tracing;
    for (Py_ssize_t s = half->from; s < half->to; s++) {
        const double *loc = p + 2 * s, *c = coef + s * WIDTH * WIDTH, h = hs[s];
        /* Gauss nodes on the whole segment, or on each piece between crossings */
        int crossings;
        if (kept) {
            crossings = (int)trace[at++];
            for (int k = 0; k < crossings; k++) {
                xs[k + 1] = trace[at++];
                ms[k] = (int)trace[at++];
            }
        } else {
            crossings = segment_crossings(&call->mus, loc, c, xs + 1, ms);
            if (tracing && at + 1 + 2 * crossings + (crossings + 1) * nodes * stride > room)
                tracing = 0;                         /* no room: J alone, not kept */
            if (tracing) {
                trace[at++] = crossings;
                for (int k = 0; k < crossings; k++) {
                    trace[at++] = xs[k + 1];
                    trace[at++] = ms[k];
                }
            }
        }
        xs[0] = 0.0;
        xs[crossings + 1] = 1.0;
        double g_seg[LOCAL] = {0.0}, h_seg[LOCAL][LOCAL] = {{0.0}};
        for (int k = 0; k <= crossings; k++) {
            const double lo = xs[k], width = xs[k + 1] - xs[k];
            if (width < 1e-12)
                continue;
            for (int i = 0; i < nodes; i++) {
                const double (*at_node)[WIDTH] = (const double (*)[WIDTH])bas;
                if (crossings == 0)      /* the nodes of the whole segment: tabulated */
                    at_node = (const double (*)[WIDTH])(table + (s * nodes + i) * ORDERS * WIDTH);
                else
                    basis_at(c, h, lo + width * xg[i], bas);
                double *record = kept || tracing ? trace + at : NULL;
                if (record != NULL)
                    at += stride;
                cost += add_node(mode, &call->arm, &call->mus, at_node, loc, width * h * wg[i],
                                 g_seg, h_seg, record, kept);
            }
        }
        if (mode == VALUE)
            continue;
        if (mode == EXACT)
            for (int k = 0; k < crossings; k++) {
                basis_at(c, h, xs[k + 1], bas);
                add_crossing(&call->arm, &call->mus, (const double (*)[WIDTH])bas, loc, ms[k],
                             h_seg);
            }
        /* the segment's sums onto its variables 2 s .. 2 s + 11 */
        for (int row = 0; row < LOCAL; row++) {
            grad[2 * s + row - first] += g_seg[row];
            for (int col = row; col < LOCAL; col++)
                hess[(BAND + row - col) * width + 2 * s + col - first] += h_seg[row][col];
        }
    }
    half->at = at;
    half->tracing = tracing;
    half->cost = cost;
}

/*
 * The second half of a long pass runs on one worker thread (POSIX threads), started at
 * the first such pass. It polls SPIN_TIME for the next half, then sleeps; a fork's child
 * starts its own (pthread_atfork; a fork's child has no threads but the forking one).
 * Kernel calls hold the GIL, so one runs at a time and one worker serves them all. With
 * one thread (set_threads(1), REHAB_PLANNER_THREADS=1, one CPU) the halves run one after
 * the other: the same sums, the same bits.
 */

static struct {
    pthread_mutex_t lock;
    pthread_cond_t wake, finished;
    Half *task;                 /* the half handed over, NULL when none */
    int busy;                   /* from the hand-over until the worker is done */
    int started;                /* the worker runs in this process */
    int wanted;                 /* threads a pass may use: 1 or 2 */
} worker = {PTHREAD_MUTEX_INITIALIZER, PTHREAD_COND_INITIALIZER, PTHREAD_COND_INITIALIZER,
            NULL, 0, 0, 1};

#define SPIN_TIME 5e-4     /* s: a thread polls this long for the other, then sleeps */

static double
now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

static inline void
relax(void)
{
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
}

static int
handed_over(void)
{
    return __atomic_load_n(&worker.task, __ATOMIC_ACQUIRE) != NULL;
}

static int
worker_idle(void)
{
    return !__atomic_load_n(&worker.busy, __ATOMIC_ACQUIRE);
}

/* Poll until ready() for SPIN_TIME, then wait on signal (under the lock) until it is. */
static void
await(int (*ready)(void), pthread_cond_t *signal)
{
    const double until = now() + SPIN_TIME;
    for (int i = 0; !ready(); i++) {
        relax();
        if ((i & 63) == 63 && now() > until) {
            pthread_mutex_lock(&worker.lock);
            while (!ready())
                pthread_cond_wait(signal, &worker.lock);
            pthread_mutex_unlock(&worker.lock);
            return;
        }
    }
}

static void *
worker_main(void *unused)
{
    (void)unused;
    for (;;) {
        await(handed_over, &worker.wake);
        segment_pass(__atomic_load_n(&worker.task, __ATOMIC_ACQUIRE));
        pthread_mutex_lock(&worker.lock);
        __atomic_store_n(&worker.task, NULL, __ATOMIC_RELEASE);
        __atomic_store_n(&worker.busy, 0, __ATOMIC_RELEASE);
        pthread_cond_signal(&worker.finished);
        pthread_mutex_unlock(&worker.lock);
    }
    return NULL;
}

/* A fork's child has no worker (threads do not survive fork): it starts its own. */
static void
forked_child(void)
{
    pthread_mutex_init(&worker.lock, NULL);
    pthread_cond_init(&worker.wake, NULL);
    pthread_cond_init(&worker.finished, NULL);
    worker.task = NULL;
    worker.busy = 0;
    worker.started = 0;
}

/* Hand a half to the worker, starting it if need be; 0 if there is none to take it. */
static int
submit(Half *half)
{
    if (worker.wanted < 2)
        return 0;
    if (!worker.started) {
        pthread_t thread;
        pthread_attr_t attr;
        if (pthread_attr_init(&attr) != 0)
            return 0;
        pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
        const int failed = pthread_create(&thread, &attr, worker_main, NULL);
        pthread_attr_destroy(&attr);
        if (failed) {
            worker.wanted = 1;
            return 0;
        }
        worker.started = 1;
    }
    pthread_mutex_lock(&worker.lock);
    __atomic_store_n(&worker.busy, 1, __ATOMIC_RELEASE);
    __atomic_store_n(&worker.task, half, __ATOMIC_RELEASE);
    pthread_cond_signal(&worker.wake);
    pthread_mutex_unlock(&worker.lock);
    return 1;
}

/* The second half's sums, zeroed: one buffer, grown as needed (calls hold the GIL). */
static double *scratch = NULL;
static Py_ssize_t scratch_room = 0;

static int
scratch_for(Py_ssize_t doubles)
{
    if (doubles > scratch_room) {
        double *grown = realloc(scratch, (size_t)doubles * sizeof(double));
        if (grown == NULL) {
            PyErr_NoMemory();
            return -1;
        }
        scratch = grown;
        scratch_room = doubles;
    }
    memset(scratch, 0, (size_t)doubles * sizeof(double));
    return 0;
}

static PyObject *
accumulate(PyObject *Py_UNUSED(self), PyObject *args)
{
    Call call = {0};
    Py_buffer *b = call.bufs;
    int kept = 0;
    Py_ssize_t split = 0;
    b[9].buf = NULL;
    b[9].len = 0;
    if (!PyArg_ParseTuple(args, "iy*y*y*y*y*y*y*w*w*|w*pn", &call.mode, &b[0], &b[1], &b[2],
                          &b[3], &b[4], &b[5], &b[8], &b[6], &b[7], &b[9], &kept, &split))
        return NULL;
    call.held = PyTuple_GET_SIZE(args) > 10 ? 10 : 9;
    /* arm, muscles, p (N + 5, 2), coef (N, 6, 6), h (N), gauss (x then w), table (the
     * basis at the nodes of each segment, node_basis), grad, hess */
    PyObject *result = NULL;
    if (read_arm(&b[0], &call.arm) < 0 || read_muscles(&b[1], &call.mus) < 0)
        goto done;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double);
    const Py_ssize_t size = b[2].len / dsz, segments = b[4].len / dsz;
    const int nodes = (int)(b[5].len / (2 * dsz));
    if (call.mode < VALUE || call.mode > GAUSS_NEWTON || size != 2 * (segments + WIDTH - 1)
        || b[3].len != segments * WIDTH * WIDTH * dsz || nodes < 1
        || b[5].len != 2 * nodes * dsz
        || b[8].len != segments * nodes * ORDERS * WIDTH * dsz
        || (call.mode != VALUE && (b[6].len != size * dsz
                                   || b[7].len != (BAND + 1) * size * dsz))
        || b[9].len % dsz != 0) {
        PyErr_SetString(PyExc_ValueError, "accumulate: inconsistent sizes");
        goto done;
    }
    /* The value pass's trace: trace[0] the doubles used (-1: no room), then per segment
     * its crossings (count, then x and muscle of each) and its nodes' records (STATE). */
    double *trace = b[9].buf;
    const Py_ssize_t room = b[9].len / dsz, stride = STATE + call.mus.count;
    if (kept && (call.mode != EXACT || room < 1 || !(trace[0] > 0.0))) {
        PyErr_SetString(PyExc_ValueError, "accumulate: no value pass kept to reuse");
        goto done;
    }
    const double *p = b[2].buf, *coef = b[3].buf, *hs = b[4].buf, *xg = b[5].buf;
    const double *wg = xg + nodes, *table = b[8].buf;
    double *grad = b[6].buf, *hess = b[7].buf;
    const int mode = call.mode;
    Pass pass = {p, coef, hs, xg, wg, table, nodes, mode, kept, stride};
    Half whole = {&call, &pass, 0, segments, grad, hess, size, trace, 1, room,
                  mode == VALUE && room > 0, 0.0};
    if (segments < (split > 0 ? split : split_segments)) {
        segment_pass(&whole);
    } else {
        /* Two halves side by side (the second on the worker thread, if there is one),
         * the second into its own sums, then added: the same bits either way. Each half
         * keeps its own part of the trace. */
        const Py_ssize_t half = segments / 2, lo2 = 2 * half, width = size - lo2;
        const Py_ssize_t middle = 1 + (room - 1) / 2;       /* the second half's trace */
        double *g2 = NULL, *h2 = NULL;
        if (mode != VALUE) {
            if (scratch_for(width * (BAND + 2)) < 0)
                goto done;
            g2 = scratch;
            h2 = scratch + width;
        }
        Half second = {&call, &pass, half, segments, g2, h2, width, trace, middle, room,
                       whole.tracing, 0.0};
        whole.to = half;
        whole.room = middle;
        const int shared = submit(&second);
        segment_pass(&whole);
        if (shared)
            await(worker_idle, &worker.finished);
        else
            segment_pass(&second);
        whole.cost += second.cost;
        if (mode != VALUE) {
            for (Py_ssize_t i = 0; i < width; i++)
                grad[lo2 + i] += g2[i];
            for (int d = 0; d <= BAND; d++)
                for (Py_ssize_t i = 0; i < width; i++)
                    hess[d * size + lo2 + i] += h2[d * width + i];
        }
        whole.tracing = whole.tracing && second.tracing;
        whole.at = second.at;
    }
    if (call.mode == VALUE && room > 0)
        trace[0] = whole.tracing ? (double)whole.at : -1.0;
    result = PyFloat_FromDouble(whole.cost);
done:
    release(&call);
    return result;
}

/* node_basis(coef, h, gauss, table): the basis of basis_at at every segment's nodes */
static PyObject *
node_basis(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_buffer coef, hs, gauss, table;
    if (!PyArg_ParseTuple(args, "y*y*y*w*", &coef, &hs, &gauss, &table))
        return NULL;
    PyObject *result = NULL;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double), segments = hs.len / dsz;
    const int nodes = (int)(gauss.len / (2 * dsz));
    if (coef.len != segments * WIDTH * WIDTH * dsz || nodes < 1
        || gauss.len != 2 * nodes * dsz
        || table.len != segments * nodes * ORDERS * WIDTH * dsz) {
        PyErr_SetString(PyExc_ValueError, "node_basis: inconsistent sizes");
        goto done;
    }
    const double *c = coef.buf, *h = hs.buf, *xg = gauss.buf;
    double (*out)[ORDERS][WIDTH] = table.buf;
    for (Py_ssize_t s = 0; s < segments; s++)
        for (int i = 0; i < nodes; i++)
            basis_at(c + s * WIDTH * WIDTH, h[s], xg[i], out[s * nodes + i]);
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&coef);
    PyBuffer_Release(&hs);
    PyBuffer_Release(&gauss);
    PyBuffer_Release(&table);
    return result;
}

static PyObject *
crossings(PyObject *Py_UNUSED(self), PyObject *args)
{
    Call call = {0};
    Py_buffer *b = call.bufs;
    if (!PyArg_ParseTuple(args, "y*y*y*w*w*w*", &b[0], &b[1], &b[2], &b[3], &b[4], &b[5]))
        return NULL;
    call.held = 6;
    /* muscles, p, coef, then out: segment (int64), x, muscle (int64), each N x MAX_CROSSINGS */
    PyObject *result = NULL;
    if (read_muscles(&b[0], &call.mus) < 0)
        goto done;
    const Py_ssize_t dsz = (Py_ssize_t)sizeof(double);
    const Py_ssize_t size = b[1].len / dsz, segments = b[2].len / (WIDTH * WIDTH * dsz);
    const Py_ssize_t cap = segments * MAX_CROSSINGS;
    if (size != 2 * (segments + WIDTH - 1) || b[3].len != cap * (Py_ssize_t)sizeof(long long)
        || b[4].len != cap * dsz || b[5].len != cap * (Py_ssize_t)sizeof(long long)) {
        PyErr_SetString(PyExc_ValueError, "crossings: inconsistent sizes");
        goto done;
    }
    const double *p = b[1].buf, *coef = b[2].buf;
    long long *seg_out = b[3].buf, *muscle_out = b[5].buf;
    double *x_out = b[4].buf;
    Py_ssize_t count = 0;
    double xs[MAX_CROSSINGS];
    int ms[MAX_CROSSINGS];
    for (Py_ssize_t s = 0; s < segments; s++) {
        const int k = segment_crossings(&call.mus, p + 2 * s, coef + s * WIDTH * WIDTH, xs, ms);
        for (int i = 0; i < k; i++, count++) {
            seg_out[count] = s;
            x_out[count] = xs[i];
            muscle_out[count] = ms[i];
        }
    }
    result = PyLong_FromSsize_t(count);
done:
    release(&call);
    return result;
}

static PyObject *
set_threads(PyObject *Py_UNUSED(self), PyObject *args)
{
    int threads;
    if (!PyArg_ParseTuple(args, "i", &threads))
        return NULL;
    if (threads != 1 && threads != 2) {
        PyErr_SetString(PyExc_ValueError, "threads: 1 or 2");
        return NULL;
    }
    worker.wanted = threads;
    Py_RETURN_NONE;
}

static PyObject *
set_split(PyObject *Py_UNUSED(self), PyObject *args)
{
    Py_ssize_t segments;
    if (!PyArg_ParseTuple(args, "n", &segments))
        return NULL;
    if (segments < 2) {
        PyErr_SetString(PyExc_ValueError, "segments: at least 2");
        return NULL;
    }
    split_segments = segments;
    Py_RETURN_NONE;
}

static PyObject *
threads(PyObject *Py_UNUSED(self), PyObject *Py_UNUSED(args))
{
    return PyLong_FromLong(worker.wanted);
}

static PyMethodDef methods[] = {
    {"accumulate", accumulate, METH_VARARGS,
     "accumulate(mode, arm, muscles, p, coef, h, gauss, table, grad, hess[, trace, kept,\n"
     "split]) -> J\n\n"
     "Return J and add, for mode 1 (exact), its gradient and Hessian, for mode 2 the\n"
     "Gauss-Newton Hessian, to grad and hess (upper band storage); table is\n"
     "node_basis's. A value pass (mode 0) writes its crossings and each node's q, qd,\n"
     "qdd, sin and cos of the elbow, tau and muscle growths to trace (doubles; trace[0]:\n"
     "the doubles used, -1 if it had no room); an exact pass with kept true reads them\n"
     "back instead of computing them again: for the same p, the same bits. split > 0\n"
     "replaces set_split's segments for this pass."},
    {"set_threads", set_threads, METH_VARARGS,
     "set_threads(n): passes over PARALLEL_SEGMENTS segments or more use n threads (1 or\n"
     "2), with the same bits either way."},
    {"set_split", set_split, METH_VARARGS,
     "set_split(segments): passes over this many segments or more run as two halves\n"
     "(PARALLEL_SEGMENTS by default; each half's sums apart, then added)."},
    {"threads", threads, METH_NOARGS, "threads() -> the threads a long pass uses."},
    {"node_basis", node_basis, METH_VARARGS,
     "node_basis(coef, h, gauss, table): the basis d^m B / dt^m (m < 3) at every\n"
     "segment's Gauss nodes, (N, nodes, 3, 6), for accumulate."},
    {"crossings", crossings, METH_VARARGS,
     "crossings(muscles, p, coef, seg, x, muscle) -> count\n\n"
     "Write the l = l0 crossings, sorted in time, to seg, x and muscle (room for\n"
     "MAX_CROSSINGS per segment)."},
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
    /* Two threads where there are two CPUs, unless REHAB_PLANNER_THREADS=1 */
    const char *wanted = getenv("REHAB_PLANNER_THREADS");
    worker.wanted = sysconf(_SC_NPROCESSORS_ONLN) >= 2 && !(wanted && strcmp(wanted, "1") == 0)
                    ? 2 : 1;
    pthread_atfork(NULL, NULL, forked_child);
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && (PyModule_AddIntConstant(m, "MAX_CROSSINGS", MAX_CROSSINGS) < 0
                      || PyModule_AddIntConstant(m, "STATE", STATE) < 0
                      || PyModule_AddIntConstant(m, "PARALLEL_SEGMENTS", PARALLEL_SEGMENTS) < 0)) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
