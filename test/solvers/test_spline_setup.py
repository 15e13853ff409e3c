"""The per-knot-vector setup: segment polynomials, Greville interpolation, polygon rows."""

import numpy as np
import pytest
from rehab_traj_planner.solvers import _limits_kernel, _spline_kernel
from rehab_traj_planner.solvers.limits import _linear_rows, ROW_WIDTH
from rehab_traj_planner.solvers.spline import (DEGREE, greville, inserted, interpolate, knots,
                                               segment_polynomials, split, uniform,
                                               velocity_scale, WIDTH)
from scipy.interpolate import BSpline


def breaks_of(lengths):
    """Return the breaks of segments with these relative lengths."""
    b = np.concatenate(([0.0], np.cumsum(lengths)))
    return tuple(float(v) for v in b[:-1] / b[-1]) + (1.0,)


def knot_vectors():
    """Return uniform, refined, random and very unequal (1:1000 neighbours) breaks."""
    rng = np.random.default_rng(20260611)
    return [uniform(1), uniform(2), uniform(7), uniform(16),
            split(uniform(7), {0, 3, 6}, 4),
            split(split(uniform(16), {3, 4, 5, 14}, 4), {4, 9}, 4),
            split(uniform(4), {1}, 1000),                  # 1:1000 where the cut ends
            breaks_of(np.tile([1.0, 1e-3], 8)),             # 1:1000 everywhere
            breaks_of(rng.uniform(0.1, 1.0, 3)),
            breaks_of(np.exp(rng.uniform(0.0, np.log(1000.0), 40)))]


BREAKS = knot_vectors()


def local_derivatives(coef, x, m):
    """Return d^m/dx^m of the polynomials coef (n, 6 basis, 6 powers) at x (n,)."""
    out = np.zeros(coef.shape[:2])
    for p in range(m, WIDTH):
        falling = np.prod(np.arange(p - m + 1, p + 1))
        out += coef[:, :, p] * falling * x[:, None] ** (p - m)
    return out


@pytest.mark.parametrize('breaks', BREAKS, ids=lambda b: f'{len(b) - 1}')
def test_segment_polynomials_are_the_clamped_quintic_b_splines(breaks):
    """On segment k the rows a are B_{k+a}(t_k + h_k x), as scipy evaluates them, and d/dx."""
    b = np.asarray(breaks)
    count = b.size - 1 + DEGREE
    coef = segment_polynomials(breaks)
    assert coef.shape == (b.size - 1, WIDTH, WIDTH) and coef.flags.c_contiguous
    assert not coef.flags.writeable and segment_polynomials(breaks) is coef
    rng = np.random.default_rng(len(breaks))
    # Random times on every segment, and the segment starts.
    seg = np.concatenate((np.repeat(np.arange(b.size - 1), 5), np.arange(b.size - 1)))
    x = np.concatenate((rng.random(seg.size - (b.size - 1)), np.zeros(b.size - 1)))
    t = b[seg] + np.diff(b)[seg] * x
    x = (t - b[seg]) / np.diff(b)[seg]                     # the local x of the rounded t
    basis = BSpline(knots(breaks), np.eye(count), DEGREE)
    window = seg[:, None] + np.arange(WIDTH)
    for m in range(WIDTH):
        expected = basis.derivative(m)(t) if m else basis(t)
        scaled = expected * np.diff(b)[seg][:, None] ** m    # d^m/dx^m = h^m d^m/dt^m
        local = np.take_along_axis(scaled, window, axis=1)
        scale = max(1.0, np.abs(local).max())
        np.testing.assert_allclose(local_derivatives(coef[seg], x, m), local,
                                   rtol=0.0, atol=1e-13 * scale, err_msg=f'order {m}')
        # Only the six basis functions B_k .. B_{k+5} are nonzero on segment k.
        outside = np.ones(scaled.shape, dtype=bool)
        np.put_along_axis(outside, window, False, axis=1)
        assert np.all(scaled[outside] == 0.0)


def test_the_compiled_recursion_refuses_bad_breaks_and_buffers():
    """Breaks that do not increase, or an output of the wrong size, raise ValueError."""
    good = np.array(uniform(3))
    for breaks, out in ((good, np.empty((3, WIDTH, WIDTH + 1))),
                        (good[:1], np.empty((0, WIDTH, WIDTH))),
                        (np.array([0.0, 0.5, 0.5, 1.0]), np.empty((3, WIDTH, WIDTH))),
                        (np.array([0.0, np.nan, 1.0]), np.empty((2, WIDTH, WIDTH)))):
        with pytest.raises(ValueError):
            _spline_kernel.polynomials(breaks, out)


@pytest.mark.parametrize('duration', [1.0, 2.7])
def test_greville_points_and_velocity_scales_are_their_definitions(duration):
    """Knot averages (t_{i+1} + ... + t_{i+5}) / 5 and 5 / (t_{i+6} - t_{i+1}), to the bit."""
    for breaks in BREAKS:
        t = duration * np.concatenate((np.zeros(DEGREE), breaks, np.ones(DEGREE)))
        i = np.arange(len(breaks) - 1 + DEGREE)
        assert np.array_equal(knots(breaks, duration), t)
        assert np.array_equal(greville(breaks, duration),
                              np.mean([t[i + k] for k in range(1, DEGREE + 1)], axis=0))
        assert np.array_equal(velocity_scale(breaks, duration),
                              DEGREE / (t[i[:-1] + DEGREE + 1] - t[i[:-1] + 1]))


@pytest.mark.parametrize('breaks', BREAKS, ids=lambda b: f'{len(b) - 1}')
def test_interpolation_solves_the_greville_collocation_system(breaks):
    """The control points are the dense solution of B_j(x_i) P_j = values_i."""
    count = len(breaks) - 1 + DEGREE
    values = np.random.default_rng(count).normal(size=(count, 3))
    design = BSpline.design_matrix(np.clip(greville(breaks), 0.0, 1.0), knots(breaks),
                                   DEGREE).toarray()
    points = interpolate(breaks, 2.5, values)
    assert points.shape == values.shape
    np.testing.assert_allclose(design @ points, values, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(points, np.linalg.solve(design, values), rtol=0.0,
                               atol=1e-10 * np.abs(points).max())


def test_interpolation_reproduces_a_spline_on_coarser_nested_knots():
    """A spline on uniform(7) is one on its refinements: interpolation returns it exactly."""
    coarse = uniform(7)
    p = np.random.default_rng(7).normal(size=(len(coarse) - 1 + DEGREE, 2))
    spline = BSpline(knots(coarse, 2.0), p, DEGREE)
    t = np.linspace(0.0, 2.0, 301)
    for fine in (split(coarse, {0, 3, 6}, 4), split(split(coarse, {2}, 1000), {5}, 3)):
        points = interpolate(fine, 2.0, spline(greville(fine, 2.0)))
        np.testing.assert_allclose(BSpline(knots(fine, 2.0), points, DEGREE)(t), spline(t),
                                   rtol=0.0, atol=1e-12 * np.abs(p).max())


@pytest.mark.parametrize('breaks', BREAKS, ids=lambda b: f'{len(b) - 1}')
def test_knot_insertion_keeps_the_spline_and_its_hull(breaks):
    """On refined breaks the inserted points give scipy's same spline, inside the old hull."""
    rng = np.random.default_rng(len(breaks) + 1)
    cut = set(rng.choice(len(breaks) - 1, size=max(1, (len(breaks) - 1) // 3), replace=False))
    fine = split(split(breaks, cut, 4), {0, len(breaks) - 1}, 3)
    p = rng.normal(size=(len(breaks) - 1 + DEGREE, 2))
    points = inserted(breaks, fine, p)
    assert points.shape == (len(fine) - 1 + DEGREE, 2)
    t = np.concatenate((np.asarray(fine), rng.random(500)))
    np.testing.assert_allclose(BSpline(knots(fine), points, DEGREE)(t),
                               BSpline(knots(breaks), p, DEGREE)(t),
                               rtol=0.0, atol=1e-13 * np.abs(p).max())
    # Convex combinations of the old points: the same ends, within their extremes.
    np.testing.assert_array_equal(points[[0, -1]], p[[0, -1]])
    assert np.all(points >= p.min(axis=0) - 1e-15) and np.all(points <= p.max(axis=0) + 1e-15)
    np.testing.assert_array_equal(inserted(breaks, breaks, p), p)


def test_knot_insertion_refuses_breaks_that_do_not_nest():
    """Fine breaks missing a coarse one, not increasing, or wrong sizes raise ValueError."""
    coarse, p = uniform(4), np.zeros((4 + DEGREE, 2))
    for fine in (uniform(5), split(uniform(2), {0}, 4), (0.0, 0.5, 0.25, 0.75, 1.0),
                 (0.0, 0.25, 0.5, 0.75, 0.9, 0.8, 1.0), uniform(4)[:-1] + (2.0,)):
        with pytest.raises(ValueError):
            inserted(coarse, fine, p)
    with pytest.raises(ValueError):
        inserted(coarse, split(coarse, {1}, 2), p[1:])


def reference_rows(matrix, fixed):
    """Return cols, coefs, ends of a dense matrix's rows on a free column, as laid out."""
    count = matrix.shape[1]
    free = count - 2 * fixed
    cols, coefs, ends = [], [], []
    for row in matrix:
        touched = np.flatnonzero(row[fixed:count - fixed])
        if touched.size == 0:
            continue
        # ROW_WIDTH consecutive free columns from the first one touched, shifted left at the end.
        first = min(touched[0], max(free - ROW_WIDTH, 0))
        cols.append([min(first + o, free - 1) for o in range(ROW_WIDTH)])
        coefs.append([row[fixed + first + o] if first + o < free else 0.0
                      for o in range(ROW_WIDTH)])
        ends.append([row[:fixed].sum(), row[count - fixed:].sum()])
    return (np.array(cols, dtype=int).reshape(-1, ROW_WIDTH),
            np.array(coefs, dtype=float).reshape(-1, ROW_WIDTH),
            np.array(ends, dtype=float).reshape(-1, 2))


POLYGON_BREAKS = [uniform(1), uniform(2), uniform(3), uniform(7), uniform(16),
                  split(uniform(7), {0, 3, 6}, 4), BREAKS[5], BREAKS[-1]]


@pytest.mark.parametrize('fixed', [2, 3])
@pytest.mark.parametrize('breaks', POLYGON_BREAKS, ids=lambda b: f'{len(b) - 1}')
def test_linear_rows_are_the_rows_of_the_dense_polygon_matrices(breaks, fixed):
    """P = I P and V_j = s_j (P_{j+1} - P_j), s_j = 5 / (t_{j+6} - t_{j+1}), row by row."""
    count = len(breaks) - 1 + DEGREE
    t = knots(breaks)
    j = np.arange(count - 1)
    speed = np.zeros((count - 1, count))
    speed[j, j] = -DEGREE / (t[j + DEGREE + 1] - t[j + 1])
    speed[j, j + 1] = DEGREE / (t[j + DEGREE + 1] - t[j + 1])
    scale = velocity_scale(breaks, 1.0)
    expected = (reference_rows(np.eye(count), fixed), reference_rows(speed, fixed))
    every = _linear_rows.__wrapped__(count, fixed, (True,) * 8)
    ends = np.zeros((len(every.cols), 2))
    ends[every.ends] = every.end_weights
    start = 0
    # Blocks (joint, position or velocity, upper or lower side) in that order.
    for block in range(8):
        joint, kind, side = block >> 2, (block >> 1) & 1, block & 1
        cols, coefs, weights = expected[kind]
        rows = slice(start, start + len(cols))
        start += len(cols)
        sign = 1.0 - 2.0 * side
        s_j = scale[every.point[rows]][:, None] if kind else 1.0
        got = ((every.cols[rows] - joint) // 2, sign * every.coefs[rows] * s_j,
               ends[rows] * s_j)
        for a, b in zip(got, (cols, coefs, weights)):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))
        assert np.all(every.cols[rows] % 2 == joint) and np.all(every.bound[rows] == block)
        assert np.all(every.sign[rows] == sign)
        # Position rows bound one variable: P_j, the free point j - fixed.
        assert np.all(every.simple[rows] == (kind == 0))
        if kind == 0:
            np.testing.assert_array_equal(every.simple_var[rows],
                                          2 * (every.point[rows] - fixed) + joint)
            assert np.all(every.simple_sign[rows] == sign)
    assert start == len(every.cols)
    # Each row's segment starts at its point j, clipped to the segments of free points.
    inner = (every.point >= fixed) & (every.point <= count - fixed - WIDTH)
    np.testing.assert_array_equal(every.segment[inner], every.point[inner])
    assert np.all((every.segment >= 0) & (every.segment <= len(breaks) - 2))
    np.testing.assert_array_equal(every.speed, np.flatnonzero((every.bound >> 1) & 1))
    np.testing.assert_array_equal(every.speed_point, every.point[every.speed])
    # Blocks that are not finite are left out, the others kept in order.
    rng = np.random.default_rng(count + fixed)
    for _ in range(4):
        finite = tuple(bool(v) for v in rng.random(8) < 0.5)
        some = _linear_rows.__wrapped__(count, fixed, finite)
        keep = np.array([finite[b] for b in every.bound], dtype=bool)
        for name in ('cols', 'coefs', 'bound', 'point', 'segment', 'simple', 'simple_var',
                     'simple_sign'):
            np.testing.assert_array_equal(getattr(some, name), getattr(every, name)[keep])


def test_the_compiled_rows_refuse_inconsistent_buffers():
    """Buffers not of the sizes the count and flags give raise ValueError."""
    rows = _linear_rows.__wrapped__(12, 2, (True,) * 8)
    buffers = [rows.cols, rows.coefs, rows.bound, rows.point, rows.segment, rows.simple,
               rows.simple_var, rows.simple_sign, rows.speed, rows.speed_point, rows.ends,
               rows.end_weights, rows.end_joint, rows.end_point]
    for count, fixed, finite in ((13, 2, bytes(8 * [1])), (12, 2, bytes(7 * [1])),
                                 (12, 0, bytes(8 * [1])), (3, 2, bytes(8 * [1]))):
        with pytest.raises(ValueError):
            _limits_kernel.linear_rows(count, fixed, finite, *buffers)


@pytest.mark.parametrize('index', range(len(BREAKS)))
def test_the_motion_as_piecewise_polynomials_is_the_b_spline_and_its_derivatives(index):
    # QuinticPath.piecewise, which plans are sampled with, against scipy's BSpline of the
    # same control points on [0, 2.5 s], at random times (unsorted), the breaks and both
    # ends; nan outside, and any shape of times.
    from rehab_traj_planner.model.patient import NORMAL
    from rehab_traj_planner.model.postures import POSTURES
    from rehab_traj_planner.planning import reach_problem
    from rehab_traj_planner.solvers.spline import QuinticPath
    breaks = BREAKS[index]
    path = QuinticPath(reach_problem(NORMAL, POSTURES['S1'], POSTURES['T2'], 2.5), breaks)
    rng = np.random.default_rng(index)
    p = rng.normal(size=(path.count, 2))
    t = np.concatenate((rng.uniform(0.0, 2.5, 200), 2.5 * np.asarray(breaks)))
    spline = BSpline(knots(breaks, 2.5), p, DEGREE)
    got = path.piecewise(p)(t)
    for m in range(3):
        want = spline.derivative(m)(t) if m else spline(t)
        assert np.max(np.abs(got[:, 2 * m:2 * m + 2] - want)) <= 1e-11 * np.abs(want).max()
    outside = path.piecewise(p)(np.array([-1e-9, 2.5 + 1e-9, np.nan]))
    assert outside.shape == (3, 6) and np.all(np.isnan(outside))
    assert np.array_equal(path.piecewise(p)(t[:6].reshape(2, 3)), got[:6].reshape(2, 3, 6))
    assert np.array_equal(path.piecewise(p, 1)(t[5]), got[5, :2])


def test_the_polynomial_kernels_refuse_buffers_that_do_not_fit():
    starts, coefs, t = np.array([0.0, 1.0, 2.0]), np.zeros((2, 6, 3)), np.zeros(4)
    for args in ((starts[:1], coefs, t, np.empty((4, 3))),      # no segment
                 (starts, coefs[:1], t, np.empty((4, 3))),      # one segment's coefs for two
                 (starts, coefs, t, np.empty((4, 2))),          # out too narrow
                 (starts, coefs, t[:3], np.empty((4, 3)))):     # out too long
        with pytest.raises(ValueError):
            _spline_kernel.evaluate(*args)
    out = np.empty((4, 3))
    _spline_kernel.evaluate(starts, coefs, t, out)
    assert np.array_equal(out, np.zeros((4, 3)))
    coef, h, p = np.zeros((2, 6, 6)), np.ones(2), np.zeros((7, 2))
    for args in ((coef, h, p[:6], np.empty((2, 6, 2))),        # a control point short
                 (coef[:1], h, p, np.empty((2, 6, 2))),        # one segment's basis for two
                 (coef, h, p, np.empty((2, 6, 14))),           # orders above 6
                 (coef, h, p, np.empty((2, 6, 3)))):           # an odd column count
        with pytest.raises(ValueError):
            _spline_kernel.packed(*args)
