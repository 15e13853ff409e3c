"""The interior point's stopping rules on a cost whose line search cannot succeed."""

import numpy as np
import pytest
from rehab_traj_planner.model.patient import NORMAL
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import reach_problem
from rehab_traj_planner.solvers import fast
from rehab_traj_planner.solvers.interior import BACKTRACK_MIN, interpolated_step, Solver, \
    STALLED
from rehab_traj_planner.solvers.limits import box
from rehab_traj_planner.solvers.spline import BAND, uniform


class Frozen:
    """
    J0 + |x - c|^2 / 2 with exact derivatives, but 1e-3 more anywhere but at x0.

    A line search from x0 cannot succeed, as on a path riding l = l0 whose
    predicted decrease is below the quadrature's noise.
    """

    def __init__(self, c, x0):
        self.c, self.x0 = c, x0

    def __call__(self, x, order=2):
        value = 1.0 + 0.5 * np.sum((x - self.c) ** 2)
        value += 0.0 if np.array_equal(x, self.x0) else 1e-3
        if order == 0:
            return value, None, None, None
        hess = np.zeros((BAND + 1, x.size))
        hess[BAND] = 1.0
        return value, x - self.c, hess, lambda: hess


@pytest.fixture(scope='module')
def attempt():
    return fast._Attempt(reach_problem(NORMAL, POSTURES['S1'], POSTURES['T2'], 1.0), uniform(16))


@pytest.mark.parametrize('interpolating', [False, True], ids=['halving', 'interpolating'])
@pytest.mark.parametrize('share, converged', [(0.6 * STALLED, True), (6.0 * STALLED, False)])
def test_newton_stalled_ends_converged_only_within_the_accuracy(attempt, share, converged,
                                                                interpolating):
    x0 = attempt.anchor
    # Newton's predicted decrease from x0 is |x0 - c|^2 = share (J = 1 + share / 2).
    c = x0 + np.sqrt(share / x0.size)
    solver = Solver(Frozen(c, x0), attempt.limits, None, 1e-10, 50)
    solver.interpolating = interpolating
    x, value, ok, message = solver.solve(x0)
    assert ok == converged and np.array_equal(x, x0)
    assert message == ('converged' if converged else 'line search failed')


@pytest.mark.parametrize('interpolating', [False, True], ids=['halving', 'interpolating'])
@pytest.mark.parametrize('pull, converged', [(2e-3, True), (1e-2, False)])
def test_interior_point_stalled_ends_converged_only_within_the_accuracy(attempt, pull, converged,
                                                                        interpolating):
    # A shoulder control point 0.1 mrad inside its upper bound, pulled beyond it by
    # pull: the interior point's first line search cannot succeed. Its predicted decrease
    # grows with the pull; 2 mrad is below STALLED J, 10 mrad is not.
    upper = box(attempt.path.problem)[1][0]
    starts = []
    for i in range(0, attempt.anchor.size, 2):
        x0 = attempt.anchor.copy()
        x0[i] = upper - 1e-4
        if attempt.limits.strict(x0):
            starts.append((i, x0))
    i, x0 = starts[0]
    c = x0.copy()
    c[i] = upper + pull
    solver = Solver(Frozen(c, x0), attempt.limits, None, 1e-10, 50)
    solver.interpolating = interpolating
    solver.mu_start = 1e-6          # a warm start: the barrier already small
    x, value, ok, message = solver.solve(x0)
    assert ok == converged
    assert message == ('converged' if converged else 'line search failed')


@pytest.mark.parametrize('tol, locating, share, converged', [
    (1e-8, False, 8e-6, False),    # a final answer: the noise floor stays 1e-6 J at 1e-8
    (1e-10, False, 8e-6, False),
    (1e-7, True, 2e-5, True),      # a solve that only locates where to refine: 1e3 tol
    (1e-7, False, 2e-5, False)])
def test_the_noise_floor_of_a_final_solve_does_not_loosen_with_its_tolerance(
        attempt, tol, locating, share, converged):
    x0 = attempt.anchor
    c = x0 + np.sqrt(share / x0.size)     # predicted decrease share, above STALLED
    solver = Solver(Frozen(c, x0), attempt.limits, None, tol, 50)
    solver.locating = locating
    x, value, ok, message = solver.solve(x0)
    assert share > STALLED and ok == converged and np.array_equal(x, x0)


@pytest.mark.parametrize('curvature', [0.3, 1.0, 2.0, 4.0])
def test_an_interpolated_step_is_the_minimum_of_the_quadratic_merit(curvature):
    # phi(a) - phi(0) = slope a + c a^2 has its minimum at -slope / (2 c); from a
    # rejected trial at alpha = 0.8 the next is that minimum, within [0.1, 0.5] alpha.
    slope, alpha = -1.0, 0.8
    rise = slope * alpha + curvature * alpha ** 2
    expected = min(max(-slope / (2.0 * curvature), BACKTRACK_MIN * alpha), 0.5 * alpha)
    assert interpolated_step(alpha, slope, rise) == pytest.approx(expected, rel=1e-12)
    assert BACKTRACK_MIN * alpha <= interpolated_step(alpha, slope, rise) <= 0.5 * alpha


def test_an_interpolated_step_is_cut_tenfold_at_most_and_halved_without_a_merit():
    # A rise far above the slope's prediction (J climbing into the exponential range of a
    # tight muscle) cuts the step to BACKTRACK_MIN of itself, not below; a trial
    # without a finite merit (outside the corridor, NaN barrier) is halved.
    assert interpolated_step(1.0, -1e-3, 10.0) == BACKTRACK_MIN
    # A merit that fell, but by less than Armijo asks: the quadratic's minimum is past
    # alpha / 2, so the step is halved.
    assert interpolated_step(1.0, -1e-3, -5e-8) == 0.5
    assert interpolated_step(0.5, -1e-3, float('nan')) == 0.25
    assert interpolated_step(0.5, -1e-3, float('inf')) == 0.25
