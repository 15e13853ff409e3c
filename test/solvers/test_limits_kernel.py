"""The compiled hand-corridor rows (_limits_kernel.c) against model.kinematics."""

import dataclasses

import numpy as np
import pytest
from rehab_traj_planner.model.arm import ArmParameters
from rehab_traj_planner.model.kinematics import jacobian, line_offset
from rehab_traj_planner.model.patient import NORMAL
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import reach_problem
from rehab_traj_planner.solvers import _limits_kernel
from rehab_traj_planner.solvers.limits import CorridorLimits
from rehab_traj_planner.solvers.spline import QuinticPath, split, uniform


def corridor(side, zero_acceleration=False):
    """Return corridor rows on a refined knot vector and random free control points."""
    patient = dataclasses.replace(NORMAL, arm=ArmParameters(side=side), hand_corridor=0.05)
    problem = reach_problem(patient, POSTURES['S1'], POSTURES['T2'], 1.3)
    path = QuinticPath(problem, split(uniform(9), {0, 4}, 4), zero_acceleration)
    rng = np.random.default_rng(len(side))
    x = path.free_of(np.linspace(problem.start, problem.goal, path.count))
    return CorridorLimits(path), x + rng.normal(0.0, 0.05, x.size)


@pytest.mark.parametrize('side', ['right', 'left'])
@pytest.mark.parametrize('zero_acceleration', [False, True])
def test_distances_and_gradients_are_those_of_the_kinematics(side, zero_acceleration):
    rows, x = corridor(side, zero_acceleration)
    path, problem = rows.path, rows.path.problem
    p = path.full(x)
    q = path.values(p, rows.seg, [rows.basis])[0]
    d = line_offset(problem.arm, problem.start, problem.goal, q)
    assert np.abs(rows.distance(x) - d).max() <= 1e-15
    assert np.abs(rows.linearize(x) - d).max() <= 1e-15
    # dd/dP = n^T J(q) B on each check's control points, where they are free.
    along = np.einsum('i,nij->nj', rows.line[1], jacobian(problem.arm, q))
    dense = np.zeros((rows.seg.size, p.size))
    for i, s in enumerate(rows.seg):
        for a in range(6):
            dense[i, 2 * (s + a):2 * (s + a) + 2] = rows.basis[i, a] * along[i]
    dense = dense[:, 2 * path.fixed:p.size - 2 * path.fixed]
    got = np.zeros_like(dense)
    np.add.at(got, (np.arange(rows.seg.size)[:, None], rows.cols[:rows.seg.size]),
              rows.coefs[:rows.seg.size])
    assert np.abs(got - dense).max() <= 1e-14
    assert np.array_equal(rows.coefs[rows.seg.size:], -rows.coefs[:rows.seg.size])


def test_the_gradient_is_the_derivative_of_the_distance():
    rows, x = corridor('right')
    rows.linearize(x)
    h = 1e-6
    steps = np.eye(x.size) * h
    numeric = np.column_stack([(rows.distance(x + e) - rows.distance(x - e)) / (2 * h)
                               for e in steps])
    exact = np.zeros_like(numeric)
    n = rows.seg.size
    np.add.at(exact, (np.arange(n)[:, None], rows.cols[:n]), rows.coefs[:n])
    assert np.abs(exact - numeric).max() <= 1e-8 * np.abs(exact).max()


def test_inconsistent_buffers_are_an_error_not_a_crash():
    rows, x = corridor('right')
    p = rows.path.full(x)
    d, none, fixed, size = np.empty(rows.seg.size), np.empty(0), rows.path.fixed, rows.size
    with pytest.raises(ValueError, match='line'):
        _limits_kernel.distances(rows._line[:6], p, rows.seg, rows.basis, fixed, size, d, none)
    with pytest.raises(ValueError, match='segment out of range'):
        _limits_kernel.distances(rows._line, p, rows.seg + 4, rows.basis, fixed, size, d, none)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        _limits_kernel.distances(rows._line, p, rows.seg, rows.basis, fixed, size, d[1:], none)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        _limits_kernel.distances(rows._line, p, rows.seg, rows.basis, fixed, size, d, d)
    cols, coefs = rows.cols, rows.coefs
    with pytest.raises(ValueError, match='inconsistent sizes'):
        _limits_kernel.rows(2, cols, coefs, np.ones(len(rows)), np.zeros((12, 5)).ravel()[1:])
    with pytest.raises(ValueError, match='inconsistent sizes'):
        _limits_kernel.rows(0, cols, coefs[1:], x, np.empty(len(rows)))
    with pytest.raises(ValueError, match='out of range'):
        _limits_kernel.rows(1, cols, coefs, np.ones(len(rows)), np.zeros(size - 1))


def test_row_products_are_the_dense_ones_with_a_column_listed_twice():
    # G x, G^T y and G^T diag(sigma) G of random rows, one of which lists a column twice.
    rng = np.random.default_rng(5)
    size, rows = 30, 40
    first = rng.integers(0, size - 6, rows)
    cols = np.minimum(first[:, None] + np.sort(rng.integers(0, 8, (rows, 6)), axis=1),
                      size - 1)
    cols[0] = [3, 4, 4, 5, 6, 7]
    coefs = rng.normal(size=(rows, 6))
    dense = np.zeros((rows, size))
    np.add.at(dense, (np.arange(rows)[:, None], cols), coefs)
    x, y, sigma = rng.normal(size=size), rng.normal(size=rows), rng.uniform(0.0, 2.0, rows)
    out = np.empty(rows)
    _limits_kernel.rows(0, cols, coefs, x, out)
    assert np.allclose(out, dense @ x, rtol=1e-13, atol=1e-13)
    back = np.zeros(size)
    _limits_kernel.rows(1, cols, coefs, y, back)
    assert np.allclose(back, dense.T @ y, rtol=1e-13, atol=1e-13)
    band = np.zeros((12, size))
    _limits_kernel.rows(2, cols, coefs, sigma, band)
    full = dense.T @ (sigma[:, None] * dense)
    i, j = np.triu_indices(size)
    inside = j - i <= 11
    assert np.allclose(band[11 + i[inside] - j[inside], j[inside]], full[i[inside], j[inside]],
                       rtol=1e-12, atol=1e-12)


def test_fused_barrier_products_equal_the_separate_ones_bit_for_bit():
    # Limits with one linear set take the fused compiled pass (barrier, slack_barrier); it
    # must give the interior point exactly what the separate row products give.
    from rehab_traj_planner.solvers.limits import Limits, LinearLimits
    from rehab_traj_planner.solvers.spline import BAND
    problem = reach_problem(dataclasses.replace(NORMAL, max_excursion=0.3), POSTURES['S1'],
                            POSTURES['T2'], 0.9)
    path = QuinticPath(problem, split(uniform(9), {0, 4}, 4))
    linear = LinearLimits(path)
    limits = Limits([linear])
    assert limits._linear is linear
    rng = np.random.default_rng(4)
    from rehab_traj_planner.solvers.fast import _Attempt
    x = _Attempt(problem, path.breaks).anchor          # strictly inside every limit
    assert linear.slack(x).min() > 0.0
    s, lam = rng.uniform(1e-6, 1.0, (2, len(linear)))
    grad, mu = rng.normal(size=2 * path.free), 3e-4
    like = np.ones((BAND + 1, 2 * path.free))
    sigma, barrier_grad, band = limits.barrier_terms(grad, s, lam, mu, like)
    expected_band = np.zeros_like(like)
    linear.add_weighted(expected_band, lam / s)
    assert np.array_equal(sigma, lam / s)
    assert np.array_equal(barrier_grad, grad + linear.transpose(mu / s))
    assert np.array_equal(band, expected_band)
    slack, log_s = limits.slack_barrier(x)
    assert np.array_equal(slack, linear.slack(x))
    assert log_s == _limits_kernel.log_barrier(slack)
    outside = x.copy()
    outside[0] = 10.0                                     # beyond the shoulder's range
    slack, log_s = limits.slack_barrier(outside)
    assert np.isnan(log_s) and np.array_equal(slack, linear.slack(outside))


def test_log_barrier_is_nan_outside():
    s = np.random.default_rng(2).uniform(1e-9, 10.0, 500)
    assert _limits_kernel.log_barrier(s) == pytest.approx(np.sum(np.log(s)), rel=1e-14)
    for bad in (0.0, -1e-300, np.nan):
        for at in (123, 498):                 # inside a block of eight, and in the tail
            t = s.copy()
            t[at] = bad
            assert np.isnan(_limits_kernel.log_barrier(t))
    assert _limits_kernel.log_barrier(np.empty(0)) == 0.0


@pytest.mark.parametrize('size', [7, 8, 501])
def test_log_barrier_of_slacks_pressed_on_their_bounds_or_far_off_them(size):
    # Blocks whose product would underflow (eight slacks of 1e-40) or overflow sum their
    # logs one by one.
    rng = np.random.default_rng(size)
    s = 10.0 ** rng.uniform(-45.0, 45.0, size)
    assert _limits_kernel.log_barrier(s) == pytest.approx(np.sum(np.log(s)), rel=1e-13)
    assert _limits_kernel.log_barrier(np.full(size, 1e-40)) == pytest.approx(
        size * np.log(1e-40), rel=1e-14)
    assert _limits_kernel.log_barrier(np.full(size, 1e40)) == pytest.approx(
        size * np.log(1e40), rel=1e-14)
