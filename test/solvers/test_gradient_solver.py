"""Tests of the paper's first-order gradient algorithm (solvers/gradient.py, Appendix B)."""

import math

import numpy as np
import pytest
from rehab_traj_planner.model.dynamics import (forward_dynamics, inverse_dynamics, mass_matrix,
                                               state_jacobians)
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.solvers import gradient
from rehab_traj_planner.solvers.gradient import solve_gradient
from rehab_traj_planner.solvers.problem import minimum_jerk_motion, ReachProblem
from scipy.integrate import solve_bvp, solve_ivp

PATIENTS = {'normal': NORMAL, 'tightness': FLEXOR_TIGHTNESS}


def reach(patient, start, goal, cost='torque'):
    """Build the paper's reach start -> goal with its Table 5 duration."""
    pat = PATIENTS[patient]
    return ReachProblem(np.array(POSTURES[start]), np.array(POSTURES[goal]),
                        TABLE5_DURATIONS[(start, goal)], pat.arm, pat.muscles,
                        pat.rom_lower, pat.rom_upper, cost)


_SOLVED = {}


def solved(patient, start, goal):
    """Solve a reach once per test session."""
    key = (patient, start, goal)
    if key not in _SOLVED:
        _SOLVED[key] = solve_gradient(reach(*key))
    return _SOLVED[key]


def simpson(values, times):
    """Composite Simpson rule on an odd number of uniform samples."""
    h = times[1] - times[0]
    return h / 3.0 * (values[0] + values[-1] + 4.0 * values[1:-1:2].sum()
                      + 2.0 * values[2:-1:2].sum())


def cost_of_path(problem, q, qd, qdd, times):
    """J of eq. (22) of a joint motion, by inverse dynamics and Simpson's rule."""
    tau = inverse_dynamics(problem.arm, q, qd, qdd, problem.muscles)
    return simpson(np.sum(tau * tau, axis=-1), times)


def random_states(rng, n):
    """Postures across the workspace with brisk velocities and torques."""
    q = np.column_stack((rng.uniform(-0.4, 2.1, n), rng.uniform(0.0, 2.4, n)))
    qd = rng.uniform(-6.0, 6.0, (n, 2))
    tau = rng.uniform(-8.0, 8.0, (n, 2))
    return q, qd, tau


@pytest.mark.parametrize('patient', sorted(PATIENTS))
def test_scalar_dynamics_matches_forward_dynamics(patient):
    """The RK4 loop's Python-float f equals dynamics.forward_dynamics (eq. 18)."""
    pat = PATIENTS[patient]
    rows = gradient._muscle_rows(pat.muscles)
    accel = gradient._scalar_dynamics(pat.arm)
    q, qd, tau = random_states(np.random.default_rng(1), 400)
    expected = forward_dynamics(pat.arm, q, qd, tau, pat.muscles)
    got = np.array([
        accel(*qi, *qdi, *ti, tuple(r for r, on in zip(rows, gradient._stretched_now(rows, *qi))
                                    if on))
        for qi, qdi, ti in zip(q.tolist(), qd.tolist(), tau.tolist())])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_stage_jacobians_match_state_jacobians():
    """On the branch of eq. (12) that holds, the stage Jacobians equal dynamics.state_jacobians."""
    pat = FLEXOR_TIGHTNESS
    rows = gradient._muscle_rows(pat.muscles)
    q, qd, tau = random_states(np.random.default_rng(2), 300)
    stretched = np.array([gradient._stretched_now(rows, *qi) for qi in q.tolist()])
    assert stretched.any() and not stretched.all()
    f_x, f_u = gradient._stage_jacobians(pat.arm, rows, q, qd, tau, stretched)
    _, f_x_ref, f_u_ref = state_jacobians(pat.arm, q, qd, tau, pat.muscles)
    np.testing.assert_allclose(f_x, f_x_ref, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(f_u, f_u_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('patient, start, goal',
                         [('normal', 'S1', 'T3'), ('tightness', 'S1', 'T2')])
def test_influence_functions_match_finite_differences(patient, start, goal):
    """(B.2)-(B.3) loads are the derivatives of the integrated psi and J, kinks included."""
    problem = reach(patient, start, goal)
    n = 120
    h = problem.duration / n
    t = np.linspace(0.0, problem.duration, n + 1)
    # Half-way between the initial guess and the optimum the tightness path crosses l0.
    tau = 0.5 * (minimum_jerk_motion(problem, t)[3]
                 + solve_gradient(problem, n_steps=n).grid_torque)
    rows = gradient._muscle_rows(problem.muscles)
    accel = gradient._scalar_dynamics(problem.arm)
    x0 = np.concatenate((problem.start, np.zeros(2)))
    traj = gradient._forward(accel, rows, x0, tau, h)
    if rows:
        assert np.any(traj.length < 1.0), 'expected a step split at an l = l0 crossing'
    loads = gradient._backward(problem.arm, rows, traj, tau, h)
    rng = np.random.default_rng(3)
    for _ in range(3):
        direction = rng.standard_normal(tau.shape)
        predicted = np.einsum('kab,ka->b', loads, direction)
        step = 1e-5
        plus = tau + step * direction
        minus = tau - step * direction
        numeric = np.append(
            (gradient._forward(accel, rows, x0, plus, h).states[-1]
             - gradient._forward(accel, rows, x0, minus, h).states[-1]) / (2.0 * step),
            (gradient._torque_cost(plus, h) - gradient._torque_cost(minus, h)) / (2.0 * step))
        np.testing.assert_allclose(predicted, numeric, rtol=1e-6,
                                   atol=1e-7 * np.abs(numeric).max())


@pytest.mark.parametrize('patient', sorted(PATIENTS))
@pytest.mark.parametrize('start, goal', PAPER_REACHES)
def test_converges_on_every_paper_reach(patient, start, goal):
    """All 18 reaches converge, meet x(tf) = (goal, 0, 0) and beat the minimum-jerk guess."""
    problem = reach(patient, start, goal)
    sol = solved(patient, start, goal)
    assert sol.converged, sol.message
    assert sol.iterations == len(sol.history) - 1
    final = sol.grid_state[-1]
    np.testing.assert_allclose(final[:2], problem.goal, atol=1e-7)
    np.testing.assert_allclose(final[2:], 0.0, atol=1e-6)
    times = np.linspace(0.0, problem.duration, 4001)
    q, qd, qdd, _ = minimum_jerk_motion(problem, times)
    assert sol.cost < cost_of_path(problem, q, qd, qdd, times)
    last = sol.history[-1]
    assert last['psi_norm'] < gradient.DEFAULT_TOL_PSI
    assert last['gradient_norm'] < gradient.DEFAULT_TOL_GRAD


@pytest.mark.parametrize('patient, start, goal',
                         [('normal', 'S2', 'T1'), ('tightness', 'S1', 'T1')])
def test_reintegrated_torques_reach_the_goal(patient, start, goal):
    """solve_ivp on eq. (18) with the returned torques ends at rest at the goal."""
    problem = reach(patient, start, goal)
    sol = solved(patient, start, goal)
    t_grid, tau_grid = sol.grid_time, sol.grid_torque

    def rhs(t, x):
        tau = [np.interp(t, t_grid, tau_grid[:, 0]), np.interp(t, t_grid, tau_grid[:, 1])]
        qdd = forward_dynamics(problem.arm, x[:2], x[2:], tau, problem.muscles)
        return np.concatenate((x[2:], qdd))

    x0 = np.concatenate((problem.start, np.zeros(2)))
    out = solve_ivp(rhs, (0.0, problem.duration), x0, method='DOP853', rtol=1e-11,
                    atol=1e-12, max_step=t_grid[1])
    assert out.success
    np.testing.assert_allclose(out.y[:2, -1], problem.goal, atol=1e-6)
    np.testing.assert_allclose(out.y[2:, -1], 0.0, atol=1e-5)
    # The cost of that motion is the cost the solver reports.
    times = np.linspace(0.0, problem.duration, 4001)
    tau = np.column_stack([np.interp(times, t_grid, tau_grid[:, j]) for j in range(2)])
    assert simpson(np.sum(tau * tau, axis=1), times) == pytest.approx(sol.cost, rel=1e-9)


def test_evaluate_reproduces_the_grid_smoothly():
    """evaluate() passes through the grid's q, qd, qdd = f(x, tau) and is C2."""
    problem = reach('tightness', 'S1', 'T1')
    sol = solved('tightness', 'S1', 'T1')
    q, qd, qdd = sol.evaluate(sol.grid_time)
    np.testing.assert_allclose(q, sol.grid_state[:, :2], atol=1e-12)
    np.testing.assert_allclose(qd, sol.grid_state[:, 2:], atol=1e-11)
    expected = forward_dynamics(problem.arm, sol.grid_state[:, :2], sol.grid_state[:, 2:],
                                sol.grid_torque, problem.muscles)
    np.testing.assert_allclose(qdd, expected, atol=1e-9)
    # No jumps at the nodes: across 2 ns, q, qd, qdd change by the rate of change only
    # (|qd|, |qdd|, |jerk| < 1e5 here; a jump in qdd would be of order h |jerk| ~ 10).
    inner = sol.grid_time[1:-1]
    for order in range(3):
        left = sol.evaluate(inner - 1e-9)[order]
        right = sol.evaluate(inner + 1e-9)[order]
        assert np.abs(left - right).max() < 2e-4
    # At rest at both ends, and clipped outside [0, tf].
    ends = sol.evaluate(np.array([-1.0, 0.0, problem.duration, problem.duration + 1.0]))
    np.testing.assert_allclose(ends[0][[0, 1]], [problem.start] * 2, atol=1e-12)
    np.testing.assert_allclose(ends[0][[2, 3]], [problem.goal] * 2, atol=1e-7)
    np.testing.assert_allclose(ends[1], 0.0, atol=1e-6)


@pytest.mark.parametrize('patient, start, goal',
                         [('normal', 'S2', 'T1'), ('tightness', 'S1', 'T1')])
def test_rest_to_rest_perturbations_never_lower_the_cost(patient, start, goal):
    """Joint paths q* + e phi that keep both ends at rest (psi = 0) cost more (local minimum)."""
    problem = reach(patient, start, goal)
    sol = solved(patient, start, goal)
    times = np.linspace(0.0, problem.duration, 8001)
    q, qd, qdd = sol.evaluate(times)
    best = cost_of_path(problem, q, qd, qdd, times)
    assert best == pytest.approx(sol.cost, rel=1e-6)
    tf = problem.duration
    tt = times / tf
    for mode in range(1, 5):
        for joint in range(2):
            # phi = T^2 (1 - T)^2 sin(m pi T): zero with its slope at both ends.
            w = tt ** 2 * (1.0 - tt) ** 2
            dw = 2.0 * tt * (1.0 - tt) * (1.0 - 2.0 * tt)
            ddw = 2.0 - 12.0 * tt + 12.0 * tt ** 2
            k = mode * math.pi
            sn, cs = np.sin(k * tt), np.cos(k * tt)
            phi = np.zeros_like(q)
            dphi = np.zeros_like(q)
            ddphi = np.zeros_like(q)
            phi[:, joint] = w * sn
            dphi[:, joint] = (dw * sn + k * w * cs) / tf
            ddphi[:, joint] = (ddw * sn + 2.0 * k * dw * cs - k * k * w * sn) / tf ** 2
            rise = [cost_of_path(problem, q + a * phi, qd + a * dphi, qdd + a * ddphi,
                                 times) - best for a in (-0.02, 0.02)]
            assert min(rise) > 0.0
            # Stationary too: the first-order change is small next to the second-order one.
            assert abs(rise[1] - rise[0]) < 0.02 * (rise[0] + rise[1])


def test_agrees_with_an_independent_boundary_value_solution():
    """Pontryagin's two-point BVP (x, lambda; tau = -M^-1 lambda_w / 2) by solve_bvp gives J."""
    problem = reach('normal', 'S2', 'T1')
    arm = problem.arm

    def torque(y):
        m_inv = np.linalg.inv(mass_matrix(arm, y[:2].T))
        return -0.5 * np.einsum('kji,kj->ki', m_inv, y[6:].T)

    def rhs(t, y):
        qdd, f_x, _ = state_jacobians(arm, y[:2].T, y[2:4].T, torque(y))
        return np.vstack((y[2:4], qdd.T, -np.einsum('kji,kj->ik', f_x, y[4:].T)))

    def bc(ya, yb):
        return np.concatenate((ya[:4] - np.r_[problem.start, 0.0, 0.0],
                               yb[:4] - np.r_[problem.goal, 0.0, 0.0]))

    times = np.linspace(0.0, problem.duration, 101)
    q, qd, _, tau = minimum_jerk_motion(problem, times)
    lam_w = -2.0 * np.einsum('kij,kj->ki', mass_matrix(arm, q), tau)
    guess = np.vstack((q.T, qd.T, np.zeros((2, times.size)), lam_w.T))
    out = solve_bvp(rhs, bc, times, guess, tol=1e-8, max_nodes=20000)
    assert out.success, out.message
    fine = np.linspace(0.0, problem.duration, 20001)
    tau = torque(out.sol(fine))
    reference = simpson(np.sum(tau * tau, axis=1), fine)
    assert solved('normal', 'S2', 'T1').cost == pytest.approx(reference, rel=1e-6)


def test_equivalent_normal_reaches_cost_the_same():
    """Without muscles M depends on th2 only: S1-T1, S2-T2 and S3-T3 are one motion."""
    costs = [solved('normal', s, g).cost for s, g in (('S1', 'T1'), ('S2', 'T2'), ('S3', 'T3'))]
    assert max(costs) - min(costs) < 1e-8 * costs[0]


def test_cost_converges_with_the_grid():
    """Halving the step changes J by far less than 1e-5 (RK4 on a piecewise-linear tau)."""
    problem = reach('tightness', 'S1', 'T3')
    coarse = solve_gradient(problem, n_steps=150)
    assert coarse.converged, coarse.message
    fine = solved('tightness', 'S1', 'T3')
    assert abs(coarse.cost - fine.cost) < 1e-6 * fine.cost


def test_history_and_recorded_paths():
    """History has one entry per iteration; 'q' is recorded every record_every iterations."""
    problem = reach('normal', 'S1', 'T1')
    sol = solve_gradient(problem, n_steps=100, record_every=3)
    assert sol.converged, sol.message
    for i, entry in enumerate(sol.history):
        assert entry['iteration'] == i
        assert {'cost', 'psi_norm', 'gradient_norm'} <= set(entry)
        assert ('q' in entry) == (i % 3 == 0)
        if 'q' in entry:
            assert entry['q'].shape == (101, 2)
    assert sol.history[-1]['cost'] == sol.cost
    assert sol.history[0]['cost'] > sol.cost


def test_iteration_limit_is_reported_not_raised():
    """A run stopped by max_iterations returns converged=False and says why."""
    sol = solve_gradient(reach('tightness', 'S1', 'T3'), max_iterations=2)
    assert not sol.converged
    assert 'max_iterations' in sol.message
    assert sol.iterations == 2
    assert np.isfinite(sol.cost)


def test_unreachable_straight_line_falls_back_to_a_joint_path():
    """If the straight hand line passes too near the shoulder, STEP (a) uses a joint path."""
    problem = ReachProblem(np.radians([0.0, 140.0]), np.radians([170.0, 140.0]), 0.8,
                           NORMAL.arm)
    with pytest.raises(ValueError):
        minimum_jerk_motion(problem, np.linspace(0.0, 0.8, 11))
    sol = solve_gradient(problem, n_steps=100)
    assert sol.converged, sol.message
    assert 'joint path' in sol.message
    np.testing.assert_allclose(sol.grid_state[-1, :2], problem.goal, atol=1e-7)


def test_failures_are_reported_not_raised(monkeypatch):
    """A non-finite state or a singular I_psipsi gives converged=False with the reason."""
    problem = reach('normal', 'S2', 'T1')
    with monkeypatch.context() as patch:
        patch.setattr(gradient, '_forward', lambda *args: None)
        sol = solve_gradient(problem, n_steps=50)
    assert not sol.converged and 'non-finite' in sol.message
    assert np.isnan(sol.cost)
    with monkeypatch.context() as patch:
        patch.setattr(gradient, '_backward',
                      lambda arm, rows, traj, tau, h: np.zeros((tau.shape[0], 2, 5)))
        sol = solve_gradient(problem, n_steps=50)
    assert not sol.converged and 'singular' in sol.message
    assert np.isfinite(sol.cost)


def test_other_costs_are_refused():
    """The paper's gradient algorithm is only implemented for the torque cost."""
    for cost in ('torque_change', 'jerk'):
        with pytest.raises(ValueError, match="'torque' cost"):
            solve_gradient(reach('normal', 'S2', 'T1', cost=cost))


@pytest.mark.parametrize('kwargs', [{'epsilon': 0.0}, {'epsilon': 1.5}, {'n_steps': 2},
                                    {'n_steps': 10.5}, {'weight': -1.0},
                                    {'weight': math.inf}, {'tol_psi': 0.0},
                                    {'max_iterations': -1}, {'record_every': -2}])
def test_bad_arguments_raise(kwargs):
    """Arguments outside their documented ranges raise ValueError."""
    with pytest.raises(ValueError):
        solve_gradient(reach('normal', 'S2', 'T1'), **kwargs)


@pytest.mark.slow
def test_matches_the_fast_solver_on_the_paper_reaches():
    """Both solvers find the same minimum of J on all 18 reaches (1e-4 relative)."""
    fast = pytest.importorskip('rehab_traj_planner.solvers.fast')
    for patient in sorted(PATIENTS):
        for start, goal in PAPER_REACHES:
            problem = reach(patient, start, goal)
            other = fast.solve_fast(problem)
            mine = solved(patient, start, goal)
            assert other.converged and mine.converged
            assert mine.cost == pytest.approx(other.cost, rel=1e-4), (patient, start, goal)
