"""
Clamped quintic B-spline joint paths on a knot vector (uniform, or locally refined).

The knots are the segment breaks, given in units of the duration as a tuple
0 = b_0 < ... < b_N = 1. Segment k covers t in [t_k, t_k + h_k]; on it each
joint is q(x) = sum_a B_a(x) P_{k+a}, x = (t - t_k) / h_k, a quintic in x, so the path
is C^4 and every quantity of eq. (3) at a time depends on six control points
per joint only: Hessians are banded. Rest at both ends fixes the first two
and last two control points (three with zero end acceleration). By the
convex-hull property the path lies between its control points' extremes,
and its velocity between those of the velocity control points.
"""

import functools

import numpy as np
from numpy.lib.stride_tricks import as_strided
from numpy.polynomial import legendre
from rehab_traj_planner.solvers import _spline_kernel
from scipy.linalg import get_lapack_funcs, LinAlgError

DEGREE = 5
WIDTH = DEGREE + 1          # control points acting on one segment
LOCAL = 2 * WIDTH           # local variables: six control points x two joints
BAND = LOCAL - 1            # upper bandwidth of the interleaved variables 2 i + j


@functools.lru_cache(maxsize=64)
def uniform(segments):
    """Return the breaks of N equal segments."""
    return tuple(np.linspace(0.0, 1.0, int(segments) + 1).tolist())


def split(breaks, which, parts):
    """Return the breaks with each segment in ``which`` cut into ``parts`` equal ones."""
    b = np.fromiter(breaks, float, len(breaks))
    cuts = np.ones(b.size - 1, dtype=int)
    cuts[[k for k in which if 0 <= k < cuts.size]] = parts
    seg = np.repeat(np.arange(cuts.size), cuts)
    step = np.arange(seg.size) - np.repeat(np.cumsum(cuts) - cuts, cuts) + 1.0
    # As np.linspace(b[k], b[k + 1], n + 1)[1:] per segment, the end exactly b[k + 1].
    inner = step * ((b[seg + 1] - b[seg]) / cuts[seg]) + b[seg]
    ends = np.cumsum(cuts) - 1
    inner[ends] = b[1:]
    return tuple(np.concatenate((b[:1], inner)).tolist())


@functools.lru_cache(maxsize=64)
def segment_polynomials(breaks):
    """
    Return the power-basis coefficients of B_{k+a} on segment k: (N, 6 basis, 6 powers).

    By the Cox-de Boor recursion on the clamped knots, compiled (_spline_kernel.c):
    a refined knot vector is new in every plan.
    """
    out = np.empty((len(breaks) - 1, WIDTH, WIDTH))
    _spline_kernel.polynomials(np.fromiter(breaks, float, len(breaks)), out)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=64)
def gauss(n):
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


# FALLING[m, p] = p (p - 1) ... (p - m + 1): d^m/dx^m x^p = FALLING[m, p] x^(p - m).
FALLING = np.array([[float(np.prod(np.arange(p - m + 1, p + 1))) for p in range(WIDTH)]
                    for m in range(WIDTH)])


def _power_rows(x, orders):
    """Return d^m/dx^m of (1, x, ..., x^5) at x for m < orders: (n, orders, 6)."""
    x = np.asarray(x, dtype=float)
    powers = x[..., None] ** np.arange(WIDTH)
    out = np.zeros(x.shape + (orders, WIDTH))
    for m in range(orders):
        out[..., m, m:] = FALLING[m, m:] * powers[..., :WIDTH - m]
    return out


@functools.lru_cache(maxsize=64)
def unit_basis(breaks, x, orders):
    """
    Return d^m B/dx^m at local x (a tuple) on every segment, for m < orders.

    A list over m of (N * len(x), 6) arrays, segment-major; divide by h^m for
    time derivatives.
    """
    x = np.asarray(x, dtype=float)
    segments = len(breaks) - 1
    seg = np.repeat(np.arange(segments), x.size)
    c = segment_polynomials(breaks)[seg]
    both = _power_rows(np.tile(x, segments), orders) @ np.swapaxes(c, 1, 2)   # (n, m, basis)
    out = [np.ascontiguousarray(both[:, m]) for m in range(orders)]
    for b in out:
        b.setflags(write=False)
    return out


def fixed_points(zero_acceleration):
    """Return the control points fixed at each end: rest (2), and zero acceleration (3)."""
    return 3 if zero_acceleration else 2


class QuinticPath:
    """The joint paths of one problem: N segments, control points P (N + 5, 2)."""

    def __init__(self, problem, breaks, zero_acceleration=False):
        self.problem = problem
        self.breaks = breaks
        self.segments = len(breaks) - 1
        self.tf = problem.duration
        self.starts = self.tf * np.asarray(breaks)
        self.h = np.diff(self.starts)                               # segment lengths, s
        self.count = self.segments + DEGREE
        self.fixed = fixed_points(zero_acceleration)
        self.coef = segment_polynomials(breaks)
        self._local = np.arange(WIDTH)
        self._inner = slice(self.fixed, self.count - self.fixed)
        self._ends = np.zeros((self.count, 2))      # full()'s template: the fixed points
        self._ends[:self.fixed] = problem.start
        self._ends[self.count - self.fixed:] = problem.goal

    @property
    def free(self):
        """Return the number of free control points per joint."""
        return self.count - 2 * self.fixed

    def full(self, x):
        """Return all control points (N + 5, 2) from the free ones x (flat, interleaved)."""
        p = self._ends.copy()
        p[self._inner] = np.reshape(x, (-1, 2))
        return p

    def free_of(self, p):
        """Return the free control points of a full set, flat."""
        return np.array(p[self.fixed:self.count - self.fixed]).ravel()

    def basis_everywhere(self, x, orders=3):
        """Return the time-derivative basis at local x (a tuple) on every segment."""
        h = np.repeat(self.h, len(x))[:, None]
        return [b * h ** -m for m, b in enumerate(unit_basis(self.breaks, x, orders))]

    def basis(self, seg, x, orders=3):
        """Return d^m B_{seg+a}/dt^m at local x, a = 0..5, for m < orders: list of (n, 6)."""
        both = _power_rows(x, orders) @ np.swapaxes(self.coef[seg], 1, 2)   # (n, m, basis)
        h = self.h[seg][:, None]
        return [both[:, m] * h ** -m for m in range(orders)]

    def locate(self, t):
        """Return the segment of each time t (s) and the local x in [0, 1] on it."""
        return _locate(self.starts, self.h, t)

    def local_points(self, p, seg):
        """Return the six control points acting on each sample: (n, 6, 2)."""
        return p[seg[:, None] + self._local]

    def values(self, p, seg, basis):
        """Return q and its time derivatives at samples: list of (n, 2)."""
        loc = self.local_points(p, seg)
        stacked = np.stack(basis, axis=1) if len(basis) > 1 else basis[0][:, None]
        return list(np.swapaxes(stacked @ loc, 0, 1))      # (orders, n, 2)

    def windows(self, p):
        """Return the six control points acting on every segment, a view: (N, 6, 2)."""
        return windows(p)

    def values_everywhere(self, p, stacked, orders):
        """
        Return q and its time derivatives at the same local samples on every segment.

        ``stacked`` is (N, samples x orders, 6), sample-major within a
        segment; returns (N x samples, orders, 2).
        """
        return (stacked @ self.windows(p)).reshape(-1, orders, 2)

    def packed(self, p, orders=3):
        """
        Return per segment the power-basis coefficients in x of q and its time derivatives.

        Side by side: (N, 6 powers, orders x 2), column 2 m + j for d^m q_j / dt^m
        (the higher powers 0). Compiled (_spline_kernel.packed).
        """
        out = np.empty((self.segments, WIDTH, 2 * orders))
        _spline_kernel.packed(self.coef, self.h, np.ascontiguousarray(p, dtype=float), out)
        return out

    def piecewise(self, p, orders=3):
        """Return q and its time derivatives (side by side, orders x 2) as a function of t, s."""
        return Piecewise(self.starts, self.packed(p, orders))

    def velocity_rows(self):
        """Return D with the velocity control points V = D P per joint, (N + 4, N + 5), 1/s."""
        return velocity_matrix(self.breaks, self.tf)


class Piecewise:
    """
    A piecewise polynomial in the local x of each segment, callable at times t (s).

    ``coefs`` (N, 6 powers, C) on the segments between the N + 1 increasing
    ``starts``; nan outside them. Compiled (_spline_kernel.evaluate).
    """

    def __init__(self, starts, coefs):
        self.starts = np.ascontiguousarray(starts, dtype=float)
        self.coefs = np.ascontiguousarray(coefs, dtype=float)

    def __call__(self, t):
        """Return the C values at each time: (..., C) for t of shape (...)."""
        t = np.asarray(t, dtype=float)
        out = np.empty(t.shape + (self.coefs.shape[2],))
        _spline_kernel.evaluate(self.starts, self.coefs, np.ascontiguousarray(t).ravel(), out)
        return out


def _locate(starts, h, t):
    """Return the segment of each t (breaks ``starts``, lengths ``h``) and x in [0, 1] on it."""
    seg = np.minimum(np.maximum(np.searchsorted(starts, t, side='right') - 1, 0), h.size - 1)
    return seg, np.minimum(np.maximum((t - starts[seg]) / h[seg], 0.0), 1.0)


def windows(values):
    """Return rows i .. i + 5 of (N + 5, ...) values for every segment i, a view: (N, 6, ...)."""
    values = np.ascontiguousarray(values)
    return as_strided(values, (values.shape[0] - DEGREE, WIDTH) + values.shape[1:],
                      (values.strides[0],) + values.strides, writeable=False)


def knots(breaks, duration=1.0):
    """Return the clamped knot vector on [0, duration]."""
    b = duration * np.fromiter(breaks, float, len(breaks))
    return np.concatenate((np.zeros(DEGREE), b, np.full(DEGREE, b[-1])))


def greville(breaks, duration=1.0, derivative=0):
    """
    Return the Greville abscissae (knot averages) of the N + 5 control points.

    With ``derivative`` m, those of the m-th derivative's spline (degree 5 - m,
    N + 5 - m points, the clamped knots without m at each end).
    """
    degree = DEGREE - derivative
    t = knots(breaks, duration)[derivative:len(breaks) + 2 * DEGREE - derivative]
    count = t.size - degree - 1       # (t_{i+1} + ... + t_{i+degree}) / degree, in order
    total = t[1:count + 1] + t[2:count + 2]
    for k in range(3, degree + 1):
        total += t[k:count + k]
    return total / degree


def inserted(coarse, fine, p):
    """
    Return the control points on the ``fine`` breaks of the spline with ``p`` on ``coarse``.

    Knot insertion (Boehm, compiled in _spline_kernel.c): the same spline to round-off,
    each new point a convex combination of the old ones. ``fine`` must contain every
    break of ``coarse`` (as split() makes it).
    """
    p = np.ascontiguousarray(p, dtype=float)
    out = np.empty((len(fine) - 1 + DEGREE,) + p.shape[1:])
    _spline_kernel.refine(np.fromiter(coarse, float, len(coarse)),
                          np.fromiter(fine, float, len(fine)), p, out)
    return out


def velocity_scale(breaks, duration):
    """
    Return s with the velocity spline's control points V_i = s_i (P_{i+1} - P_i), 1/s.

    s_i = 5 / (t_{i+6} - t_{i+1}) for the clamped knots.
    """
    t = knots(breaks, duration)
    count = len(breaks) - 1 + DEGREE - 1
    return DEGREE / (t[DEGREE + 1:DEGREE + 1 + count] - t[1:1 + count])


def velocity_matrix(breaks, duration):
    """Return D with the velocity spline's control points V = D P, (N + 4, N + 5), 1/s."""
    scale = velocity_scale(breaks, duration)
    i = np.arange(scale.size)
    d = np.zeros((scale.size, scale.size + 1))
    d[i, i] = -scale
    d[i, i + 1] = scale
    return d


def interpolate(breaks, duration, values):
    """
    Return the control points (N + 5, k) of the spline through values at the Greville points.

    Exact for any spline on a coarser nested knot vector (it lies in this space). The
    collocation matrix does not depend on ``duration``, which only scales the abscissae.
    """
    b = np.fromiter(breaks, float, len(breaks))
    x = np.minimum(np.maximum(greville(breaks), 0.0), 1.0)
    count = x.size
    seg, local = _locate(b, np.diff(b), x)
    # Row i: B_{seg_i + a}(x_i), a = 0..5, from the segment polynomials.
    rows = np.einsum('ip,iap->ia', local[:, None] ** np.arange(WIDTH),
                     segment_polynomials(breaks)[seg])
    # x_i in [t_{i+1}, t_{i+5}] lies on a segment i - 5 .. i: row i is in the band, which
    # LAPACK's gbsv (called as scipy's solve_banded does) stores as ab[10 + i - j, j].
    i = np.arange(count)
    assert np.all((seg <= i) & (seg >= i - DEGREE))
    cols = seg[:, None] + np.arange(WIDTH)
    ab = np.zeros((3 * DEGREE + 1, count))
    ab[2 * DEGREE + i[:, None] - cols, cols] = rows
    values = np.asarray_chkfinite(values)
    gbsv, = get_lapack_funcs(('gbsv',), (ab, values))
    _, _, out, info = gbsv(DEGREE, DEGREE, ab, values, overwrite_ab=True)
    if info > 0:
        raise LinAlgError('singular matrix')
    if info < 0:
        raise ValueError(f'illegal value in {-info}-th argument of internal gbsv')
    return out
