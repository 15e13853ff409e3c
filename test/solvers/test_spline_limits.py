"""The spline solver's limits: range, speed, excursion, corridor, end accelerations, deadline."""

import dataclasses
import math
import time

import numpy as np
import pytest
from rehab_traj_planner import plan_reach, PlanningError
from rehab_traj_planner.model.dynamics import forward_dynamics
from rehab_traj_planner.model.kinematics import forward_kinematics, line_offset
from rehab_traj_planner.model.muscles import PAPER_F0
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import reach_problem
from rehab_traj_planner.solvers.fast import default_segments, InfeasibleError, solve_fast
from rehab_traj_planner.solvers.limits import CorridorLimits, Limits, LinearLimits
from rehab_traj_planner.solvers.problem import ReachProblem
from rehab_traj_planner.solvers.spline import BAND, QuinticPath, split, uniform
from scipy.integrate import solve_ivp

ROM_SLACK = 1e-9   # rad: the convex hull holds the path inside exactly, up to round-off


def problem_for(patient, start, goal, duration, **limits):
    return ReachProblem(np.asarray(start, float), np.asarray(goal, float), duration,
                        patient.arm, patient.muscles, patient.rom_lower, patient.rom_upper,
                        max_joint_velocity=patient.max_joint_velocity, **limits)


def random_patient(rng):
    enabled = [bool(v) for v in rng.random(6) < 0.5]
    return patient_from_parameters({
        'muscles.enabled': enabled,
        'muscles.l0_scale': [float(v) for v in rng.uniform(0.8, 1.1, 6)],
        'muscles.f0': [float(f * s) for f, s in zip(PAPER_F0, rng.uniform(0.5, 2.0, 6))]})


def random_posture(rng, patient):
    q = rng.uniform(patient.rom_lower, patient.rom_upper)
    on_edge = rng.random(2) < 0.25                 # some exactly on the boundary
    edge = np.where(rng.random(2) < 0.5, patient.rom_lower, patient.rom_upper)
    return np.where(on_edge, edge, q)


def dense(solution, duration, rate=1000.0):
    t = np.linspace(0.0, duration, int(rate * duration) + 2)
    return (t,) + tuple(solution.evaluate(t))


def assert_within_limits(problem, solution):
    t, q, qd, _ = dense(solution, problem.duration)
    assert np.all(q >= problem.rom_lower - ROM_SLACK)
    assert np.all(q <= problem.rom_upper + ROM_SLACK)
    if problem.max_joint_velocity is not None:
        assert np.all(np.abs(qd) <= problem.max_joint_velocity * (1.0 + 1e-9))
    if problem.max_excursion > 0.0:
        low = np.minimum(problem.start, problem.goal) - problem.max_excursion
        high = np.maximum(problem.start, problem.goal) + problem.max_excursion
        assert np.all(q >= low - ROM_SLACK) and np.all(q <= high + ROM_SLACK)
    return t, q, qd


def test_random_feasible_requests_converge_inside_every_limit():
    rng = np.random.default_rng(20261215)
    for case in range(24):
        patient = (NORMAL, FLEXOR_TIGHTNESS, random_patient(rng))[case % 3]
        start, goal = random_posture(rng, patient), random_posture(rng, patient)
        if np.allclose(start, goal):
            continue
        fastest = np.max(np.abs(goal - start) / patient.max_joint_velocity)
        duration = max(fastest * rng.uniform(1.05, 2.0),
                       float(np.exp(rng.uniform(np.log(0.1), np.log(4.0)))))
        excursion = math.radians(rng.choice([0.0, 10.0, 30.0]))
        problem = problem_for(patient, start, goal, duration, max_excursion=excursion)
        solution = solve_fast(problem)
        assert solution.converged, (case, solution.message)
        t, q, _ = assert_within_limits(problem, solution)
        assert np.allclose(q[0], start, atol=1e-12) and np.allclose(q[-1], goal, atol=1e-12)


def test_a_request_no_path_can_do_in_time_names_the_shortest_duration():
    start, goal = np.radians([-20.0, 0.0]), np.radians([120.0, 135.0])
    problem = problem_for(NORMAL, start, goal, 0.3)
    # 140 deg at 360 deg/s takes at least 0.389 s whatever the path.
    with pytest.raises(InfeasibleError, match='shoulder .* shortest feasible duration is '
                                              'above 0.389 s'):
        solve_fast(problem)


def test_a_reach_just_slower_than_the_speed_limit_allows_is_planned_at_that_limit():
    start, goal = np.radians([-20.0, 0.0]), np.radians([120.0, 135.0])
    problem = problem_for(NORMAL, start, goal, 0.45)
    free = solve_fast(ReachProblem(start, goal, 0.45, NORMAL.arm))
    assert np.abs(dense(free, 0.45)[2]).max() > NORMAL.max_joint_velocity[0]
    solution = solve_fast(problem)
    assert solution.converged
    _, _, qd = assert_within_limits(problem, solution)
    assert np.abs(qd).max() > 0.99 * NORMAL.max_joint_velocity[0]
    assert solution.cost > free.cost


@pytest.mark.parametrize('margin', [1e-3, 1e-4])
def test_a_reach_a_hair_slower_than_its_time_optimal_bound_is_planned(margin):
    # 140 deg at 360 deg/s: 7/18 s. Feasible for any longer duration, with the path
    # speeding up to the limit at once: its end segments are cut until it can.
    start, goal = np.radians([-20.0, 0.0]), np.radians([120.0, 135.0])
    duration = 7.0 / 18.0 * (1.0 + margin)
    problem = problem_for(NORMAL, start, goal, duration)
    solution = solve_fast(problem)
    assert solution.converged, solution.message
    assert_within_limits(problem, solution)       # the speed limit too, at 1 kHz


def test_the_six_second_tightness_detour_and_its_excursion_limit():
    start, goal = np.radians([-7.55, 94.44]), np.radians([10.61, 38.23])
    unlimited = patient_from_parameters({**FLEXOR_TIGHTNESS.parameters, 'max_excursion': 0.0})
    plan = plan_reach(start, goal, 6.0, patient=unlimited)
    assert plan.converged
    # The free optimum parks the shoulder at full flexion, where the tight flexors go slack.
    assert plan.q[:, 0].max() == pytest.approx(FLEXOR_TIGHTNESS.rom_upper[0], abs=1e-6)
    # The shipped profile's default limit, 30 deg beyond the start-goal interval, holds.
    limit = math.radians(30.0)
    assert FLEXOR_TIGHTNESS.max_excursion == pytest.approx(limit)
    bounded = plan_reach(start, goal, 6.0, patient=FLEXOR_TIGHTNESS)
    assert bounded.converged
    t = np.linspace(0.0, 6.0, 6001)
    q = bounded.evaluate(t)[0]
    low, high = np.minimum(start, goal) - limit, np.maximum(start, goal) + limit
    assert np.all(q >= low - ROM_SLACK) and np.all(q <= high + ROM_SLACK)
    assert bounded.cost > plan.cost


@pytest.mark.parametrize('radius, excursion', [(0.3, None), (0.25, None), (0.2, 0.0)])
def test_a_corridor_whose_straight_line_the_arm_cannot_follow_is_still_planned(
        radius, excursion):
    # S1-T3's straight line passes closer to the shoulder than the elbow can bend, but
    # these corridors have room for a curved path. At 0.3 m the optimum without the
    # corridor keeps to it; narrower ones need the search for a path inside (phase one).
    changes = {'hand_corridor': radius}
    if excursion is not None:
        changes['max_excursion'] = excursion
    patient = patient_from_parameters({**NORMAL.parameters, **changes})
    start, goal = POSTURES['S1'], POSTURES['T3']
    plan = plan_reach(start, goal, 0.9, patient=patient)
    hand = forward_kinematics(patient.arm, plan.evaluate(np.linspace(0.0, 0.9, 901))[0])
    ends = forward_kinematics(patient.arm, np.stack((start, goal)))
    along = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
    rel = hand - ends[0]
    offset = np.abs(along[0] * rel[:, 1] - along[1] * rel[:, 0])
    assert offset.max() <= radius + 1e-4
    # Narrower than the straight line's miss: the path bends out to the corridor's edge.
    assert offset.max() > 0.1


def test_the_slowest_tightness_reach_converges():
    plan = plan_reach(POSTURES['S1'], POSTURES['T3'], 20.0, patient=FLEXOR_TIGHTNESS)
    assert plan.converged and np.isfinite(plan.cost)


HARD_SWEEP_REQUESTS = {
    # make bench sweep requests that once did not converge. A muscle grazes l0 for
    # seconds: the exact Hessian is indefinite there, and a new crossing changes its
    # segment's quadrature rule (seeds 105 and 111).
    'tight, 19.6 s': (FLEXOR_TIGHTNESS, (117.51, 0.0), (-20.0, 131.1), 19.638),
    # ... and, with steps cut to 1-25 % by the kinks, Newton crept by 1e-9 J per step (127).
    'tight, 8.8 s': (FLEXOR_TIGHTNESS, (118.42541449, 59.75019197), (63.06658536, 42.37264655),
                     8.827248439),
    'five muscles, 3.1 s': (patient_from_parameters({
        'muscles.enabled': [True, True, True, True, False, True],
        'muscles.l0_scale': [1.0294184, 0.86115385, 0.82476501, 0.85301035, 1.0, 0.91315101],
        'muscles.f0': [146.429739, 201.741095, 94.268019, 202.673149, 100.0, 176.153013]}),
        (-7.12536994, 75.40033665), (120.0, 52.1362438), 3.1215102),
    # The elbow rests on its range for the whole reach (seed 122): a Hessian shift scaled
    # by the barrier's weights on those 41 rows froze the shoulder.
    'elbow on its range, 2.2 s': (patient_from_parameters({
        'muscles.enabled': [True, True, True, True, False, True],
        'muscles.l0_scale': [1.02958195, 1.0754432, 0.87007207, 0.8142808, 1.0, 0.9527052],
        'muscles.f0': [155.74672, 159.588649, 181.586544, 134.290597, 100.0, 86.138339]}),
        (66.92021418, 0.0), (120.0, 0.0), 2.160308938),
    # A fast reach without muscles (seed 159): shifted by 1e-3 of its largest curvature,
    # the indefinite Hessian damped every step to linear convergence; Gauss-Newton does not.
    'normal, 0.25 s': (NORMAL, (-20.0, 14.13157428), (27.53931007, 0.0), 0.24786054),
    # The elbow pressed on its range for seconds, the steps cut to 1e-3-1e-6 (seed 162):
    # one of its solves needs 200-300 iterations, past the former limit of 100.
    'three muscles, 19.8 s': (patient_from_parameters({
        'muscles.enabled': [False, True, True, False, False, True],
        'muscles.l0_scale': [0.86563079, 0.9405944, 1.03988351, 1.09250269, 1.07087912,
                             0.96732055],
        'muscles.f0': [69.722281, 120.521749, 194.368539, 109.719339, 133.74328, 150.438363]}),
        (72.73331638, 62.55141693), (82.51545778, 0.0), 19.777726326)}


@pytest.mark.parametrize('case', sorted(HARD_SWEEP_REQUESTS))
def test_hard_sweep_requests_converge_no_worse_than_at_double_resolution(case):
    patient, start, goal, duration = HARD_SWEEP_REQUESTS[case]
    problem = reach_problem(patient, np.radians(start), np.radians(goal), duration)
    plan = solve_fast(problem)
    assert plan.converged, plan.message
    assert_within_limits(problem, plan)
    fine = solve_fast(problem, segments=2 * default_segments(problem), initial=plan)
    assert fine.converged
    assert plan.cost <= fine.cost * (1.0 + 1e-5)


def test_a_plan_with_active_limits_agrees_with_double_resolution():
    start, goal = np.radians([-7.55, 94.44]), np.radians([10.61, 38.23])
    problem = problem_for(FLEXOR_TIGHTNESS, start, goal, 3.0)
    default = solve_fast(problem)
    fine = solve_fast(problem, segments=2 * default_segments(problem))
    assert default.converged and fine.converged
    t, q, _, _ = dense(default, 3.0)
    assert q[:, 0].max() > FLEXOR_TIGHTNESS.rom_upper[0] - 1e-6     # the range binds
    assert default.cost == pytest.approx(fine.cost, rel=1e-5)


def test_reintegrating_a_constrained_plan_reaches_the_goal():
    start, goal = np.radians([-7.55, 94.44]), np.radians([10.61, 38.23])
    problem = problem_for(FLEXOR_TIGHTNESS, start, goal, 3.0)
    solution = solve_fast(problem)

    def rhs(t, x):
        q, qd, qdd = solution.evaluate(np.array([t]))
        tau = problem.torque(q, qd, qdd)[0]
        return np.concatenate((x[2:], forward_dynamics(problem.arm, x[:2], x[2:], tau,
                                                       problem.muscles)))
    sol = solve_ivp(rhs, (0.0, 3.0), np.concatenate((start, [0.0, 0.0])), method='DOP853',
                    rtol=1e-11, atol=1e-12)
    assert np.degrees(np.abs(sol.y[:2, -1] - goal)).max() < 1e-4


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_zero_boundary_acceleration_starts_and_ends_without_a_torque_step(patient):
    start, goal = np.array(POSTURES['S3']), np.array(POSTURES['T1'])
    free = solve_fast(problem_for(patient, start, goal, 0.66))
    zero = solve_fast(problem_for(patient, start, goal, 0.66, boundary_acceleration='zero'))
    assert free.converged and zero.converged
    _, qd, qdd = zero.evaluate(np.array([0.0, 0.66]))
    assert np.abs(qdd).max() < 1e-9 and np.abs(qd).max() < 1e-12
    assert np.abs(free.evaluate(np.array([0.0]))[2]).max() > 1.0    # rad/s^2: free ends jump
    assert zero.cost > free.cost


def test_the_hand_stays_in_its_corridor():
    start, goal = np.array(POSTURES['S1']), np.array(POSTURES['T1'])
    free = solve_fast(problem_for(NORMAL, start, goal, 0.72))
    problem = problem_for(NORMAL, start, goal, 0.72, hand_corridor=0.01)
    solution = solve_fast(problem)
    assert solution.converged
    hand0, hand1 = forward_kinematics(NORMAL.arm, np.stack((start, goal)))
    normal = np.array([hand0[1] - hand1[1], hand1[0] - hand0[0]]) / np.linalg.norm(hand1 - hand0)

    def offset(sol):
        return np.abs((forward_kinematics(NORMAL.arm, dense(sol, 0.72)[1]) - hand0) @ normal)
    assert offset(free).max() > 0.02
    assert offset(solution).max() <= 0.01 + 1e-4
    assert solution.cost > free.cost


NARROW_CORRIDORS = {
    # Tight flexors, random corridor reaches that once did not converge. A plan carried
    # over to finer knots left the corridor by 10 um between its old check times ...
    '36 mm, 1.8 s': ((5.83814545, 1.01208163), (8.24071401, 81.34141368), 1.76667283, 0.036015),
    # ... and interior-point steps along the corridor's curved edge were cut to 1-3 %.
    '158 mm, 5.2 s': ((54.10831732, 52.88711276), (-0.65416363, 110.41364585), 5.23549777,
                      0.158166),
    '28 mm, 3.5 s': ((52.17031058, 16.41319899), (-17.71752054, 114.3278721), 3.4727065,
                     0.027948),
    # ... and a re-solve for the stray check crept along it past the former 100 iterations
    # (corridor sweep seed 21).
    '240 mm, 5.0 s': ((-17.88554302, 18.25132821), (78.11115089, 43.50902815), 5.01450773,
                      0.240419),
    # ... and along its edge Armijo cut the steps to 1e-3 for 650 iterations, past the
    # former limit of 600 (near corridor sweep seed 24, which needed 550, past 400) ...
    '197 mm, 3.7 s': ((-16.48810507, 50.79573251), (69.78259219, 15.58907131), 3.71765336,
                      0.196737),
    # ... and there the barrier must stay re-centred, however long the short steps last
    # (seed 19; the run limit for jammed steps holds without curved rows only).
    '75 mm, 3.0 s': ((-6.05712082, 29.57740842), (65.03027974, 41.67828825), 3.00850073,
                     0.074554)}


@pytest.mark.parametrize('case', sorted(NARROW_CORRIDORS))
def test_narrow_corridors_on_the_tight_arm_are_planned_and_kept(case):
    start, goal, duration, radius = NARROW_CORRIDORS[case]
    patient = dataclasses.replace(FLEXOR_TIGHTNESS, hand_corridor=radius)
    problem = reach_problem(patient, np.radians(start), np.radians(goal), duration)
    solution = solve_fast(problem)
    assert solution.converged, solution.message
    _, q, _ = assert_within_limits(problem, solution)
    offset = line_offset(patient.arm, problem.start, problem.goal, q)
    assert np.abs(offset).max() <= radius + 1e-6


def test_a_corridor_whose_line_the_elbow_cannot_follow_is_refused():
    problem = problem_for(NORMAL, POSTURES['S1'], POSTURES['T3'], 0.9, hand_corridor=0.01)
    with pytest.raises(InfeasibleError, match='hand corridor'):
        solve_fast(problem)


def test_a_passed_deadline_stops_the_solver():
    problem = problem_for(FLEXOR_TIGHTNESS, POSTURES['S1'], POSTURES['T3'], 0.9)
    solution = solve_fast(problem, deadline=time.perf_counter())
    assert not solution.converged and solution.message == 'time limit reached'


def test_plan_reach_refuses_for_speed_only_when_no_path_can_do_it():
    slow = patient_from_parameters({'max_joint_velocity': [1.0, 1.0]})
    plan = plan_reach(POSTURES['S1'], POSTURES['T3'], 2.0, patient=slow)
    assert np.abs(plan.evaluate(np.linspace(0.0, 2.0, 2001))[1]).max() <= 1.0 + 1e-9
    with pytest.raises(PlanningError, match='speed limit'):
        plan_reach(POSTURES['S1'], POSTURES['T3'], 1.8, patient=slow)


@pytest.mark.parametrize('zero_acceleration', [False, True])
def test_limit_rows_are_the_control_polygons_of_the_path_and_its_velocity(zero_acceleration):
    """The slack of every linear row from scipy's B-spline coefficients of q and dq/dt."""
    from rehab_traj_planner.solvers.limits import box, SPEED_MARGIN
    from rehab_traj_planner.solvers.spline import knots
    from scipy.interpolate import BSpline
    problem = problem_for(NORMAL, POSTURES['S1'], POSTURES['T2'], 1.7, max_excursion=0.3)
    breaks = split(uniform(7), {0, 3, 6}, 4)          # locally refined, non-uniform knots
    path = QuinticPath(problem, breaks, zero_acceleration)
    rng = np.random.default_rng(3)
    x = path.free_of(np.linspace(problem.start, problem.goal, path.count)) \
        + rng.normal(0.0, 0.2, 2 * path.free)
    p = path.full(x)                                   # the fixed end points included
    velocity = BSpline(knots(breaks, problem.duration), p, 5).derivative().c[:path.count - 1]
    lower, upper = box(problem)
    vmax = problem.max_joint_velocity * (1.0 - SPEED_MARGIN)
    fixed, count = path.fixed, path.count
    expected = []
    # Rows by joint, position or velocity, upper or lower: those touching a free point.
    for j in range(2):
        position, speed = p[fixed:count - fixed, j], velocity[fixed - 1:count - fixed, j]
        expected += [upper[j] - position, position - lower[j], vmax[j] - speed, speed + vmax[j]]
    limits = LinearLimits(path)
    np.testing.assert_allclose(limits.slack(x), np.concatenate(expected), rtol=0.0, atol=1e-12)
    # The box rows are the simple bounds, each on its own variable.
    simple = np.flatnonzero(limits.simple)
    assert simple.size == 4 * path.free
    assert np.array_equal(np.sort(limits.simple_var[simple]),
                          np.repeat(np.arange(2 * path.free), 2))


def test_the_segments_where_the_hand_strays_from_its_corridor_are_found():
    # The corridor rows hold at check times only; after a solve the path is checked
    # densely and the segments where the hand strays are cut. Against a dense check
    # of the same spline, segment by segment, on a path that strays in some.
    from rehab_traj_planner.model.kinematics import line_offset
    from rehab_traj_planner.solvers import fast
    from rehab_traj_planner.solvers.spline import uniform
    start, goal = np.array(POSTURES['S1']), np.array(POSTURES['T1'])
    problem = problem_for(NORMAL, start, goal, 0.8, hand_corridor=0.004)
    attempt = fast._Attempt(problem, uniform(10))
    x = attempt.anchor + np.random.default_rng(5).normal(0.0, 0.01, attempt.anchor.size)
    found = fast._strays(attempt, x)
    path = attempt.path
    p = path.full(x)
    expected = []
    for k in range(path.segments):
        t = np.linspace(path.starts[k], path.starts[k] + path.h[k], 400)
        q = path.piecewise(p, 1)(t)
        if np.abs(line_offset(NORMAL.arm, start, goal, q)).max() > 0.004 + 1e-6:
            expected.append(k)
    assert 0 < len(expected) < path.segments
    assert found.tolist() == expected


@pytest.mark.parametrize('weights', ['all rows', 'a few rows'])
def test_limit_rows_scatter_g_transpose_sigma_g_as_a_dense_product_does(weights):
    # The corridor's lower rows mirror its upper ones and share their products, and rows
    # of zero weight are skipped: checked against G^T diag(sigma) G built densely.
    start, goal = np.array(POSTURES['S1']), np.array(POSTURES['T3'])
    problem = problem_for(FLEXOR_TIGHTNESS, start, goal, 2.0, hand_corridor=0.15,
                          max_excursion=math.radians(30.0))
    path = QuinticPath(problem, split(uniform(8), {2, 5}, 4))
    limits = Limits([LinearLimits(path), CorridorLimits(path)])
    rng = np.random.default_rng(7)
    x = path.free_of(np.linspace(start, goal, path.count)) + rng.normal(0.0, 0.01, 2 * path.free)
    limits.linearize(x)
    dense = np.zeros((len(limits), x.size))
    row = 0
    for part in limits.sets:
        np.add.at(dense, (row + np.arange(len(part))[:, None], part.cols), part.coefs)
        row += len(part)
    sigma = rng.uniform(0.5, 2.0, len(limits))
    if weights == 'a few rows':
        sigma[rng.random(sigma.size) < 0.9] = 0.0
    band = np.zeros((BAND + 1, x.size))
    limits.add_weighted(band, sigma)
    full = dense.T @ (sigma[:, None] * dense)
    i, j = np.triu_indices(x.size)
    inside = j - i <= BAND
    assert np.allclose(band[BAND + i[inside] - j[inside], j[inside]], full[i[inside], j[inside]],
                       rtol=1e-12, atol=1e-12 * np.abs(full).max())
    assert np.all(full[i[~inside], j[~inside]] == 0.0)
    y, dx = rng.normal(size=len(limits)), rng.normal(size=x.size)
    assert np.allclose(limits.transpose(y), dense.T @ y)
    assert np.allclose(limits.direction(dx), dense @ dx)


@pytest.mark.parametrize('zero_acceleration', [False, True], ids=['free', 'zero'])
def test_hull_gaps_are_how_far_each_control_point_lies_beyond_the_path(zero_acceleration):
    """From scipy's B-spline of q and of dq/dt at the Greville abscissae; and their segments."""
    from rehab_traj_planner.solvers.spline import knots
    from scipy.interpolate import BSpline
    problem = problem_for(NORMAL, POSTURES['S1'], POSTURES['T2'], 1.7, max_excursion=0.3)
    breaks = split(uniform(7), {0, 3, 6}, 4)
    path = QuinticPath(problem, breaks, zero_acceleration)
    rng = np.random.default_rng(11)
    x = path.free_of(np.linspace(problem.start, problem.goal, path.count)) \
        + rng.normal(0.0, 0.2, 2 * path.free)
    p = path.full(x)
    t = knots(breaks, problem.duration)
    position = BSpline(t, p, 5)
    velocity = position.derivative()
    v, tv = velocity.c[:path.count - 1], velocity.t
    fixed, count = path.fixed, path.count
    expected, where = [], []
    for j in range(2):            # the rows' order, as the polygon test above lays it out
        points = np.arange(fixed, count - fixed)
        speeds = np.arange(fixed - 1, count - fixed)
        at_point = np.array([t[i + 1:i + 6].mean() for i in points])
        at_speed = np.array([tv[i + 1:i + 5].mean() for i in speeds])
        gap = p[points, j] - position(at_point)[:, j]
        speed_gap = v[speeds, j] - velocity(at_speed)[:, j]
        expected += [gap, -gap, speed_gap, -speed_gap]
        where += [at_point, at_point, at_speed, at_speed]
    rows = LinearLimits(path)
    gaps, segments = rows.hull_gaps(x, np.arange(len(rows)), rows.slack(x))
    starts = problem.duration * np.asarray(breaks[:-1])
    expected_segments = np.searchsorted(starts, np.concatenate(where), side='right') - 1
    np.testing.assert_array_equal(segments, expected_segments)
    np.testing.assert_allclose(gaps, np.concatenate(expected), rtol=0.0, atol=1e-9)
