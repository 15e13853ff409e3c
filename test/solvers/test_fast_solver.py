"""The fast minimum-cost solver and plan_reach: optimality, dynamics and the safety envelope."""

import dataclasses
import math

import numpy as np
import pytest
from rehab_traj_planner import plan_reach, PlanningError
from rehab_traj_planner.model.dynamics import forward_dynamics, inverse_dynamics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.paper.bench import sweep_cases
from rehab_traj_planner.planning import reach_problem
from rehab_traj_planner.solvers import fast, interior
from rehab_traj_planner.solvers.fast import COARSE_ITERATIONS, default_segments, LOCATE_TOL, \
    solve_fast
from rehab_traj_planner.solvers.interior import Solver
from rehab_traj_planner.solvers.problem import minimum_jerk_profile, ReachProblem
from rehab_traj_planner.solvers.spline import greville, uniform
from rehab_traj_planner.solvers.torque_cost import TorqueCost
from scipy.integrate import simpson, solve_ivp
from test_torque_kernel import dense


def paper_plan(start, goal, patient=NORMAL, **kwargs):
    return plan_reach(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[(start, goal)],
                      patient=patient, **kwargs)


def problem_of(start, goal, patient, cost='torque'):
    return ReachProblem(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[(start, goal)],
                        patient.arm, patient.muscles, patient.rom_lower, patient.rom_upper, cost)


def dense_cost(patient, t, q, qd, qdd):
    """J of eq. (22) by Simpson's rule on a dense grid: an independent quadrature."""
    tau = inverse_dynamics(patient.arm, q, qd, qdd, patient.muscles)
    return simpson(np.sum(tau ** 2, axis=1), x=t)


@pytest.mark.parametrize('pairs', [(('S1', 'T1'), ('S2', 'T2'), ('S3', 'T3')),
                                   (('S1', 'T2'), ('S2', 'T3')), (('S2', 'T1'), ('S3', 'T2'))])
def test_shifted_reaches_have_equal_cost_on_the_normal_arm(pairs):
    costs = [paper_plan(*pair).cost for pair in pairs]
    assert costs == pytest.approx([costs[0]] * len(costs), rel=1e-9)


@pytest.mark.parametrize('reach, patient', [(('S1', 'T1'), NORMAL), (('S1', 'T3'), NORMAL),
                                            (('S1', 'T3'), FLEXOR_TIGHTNESS),
                                            (('S3', 'T1'), FLEXOR_TIGHTNESS)])
def test_reintegrated_dynamics_reach_the_goal(reach, patient):
    plan = paper_plan(*reach, patient=patient)

    def rhs(t, x):
        tau = plan.torque_at(t)[0]
        return np.concatenate((x[2:], forward_dynamics(patient.arm, x[:2], x[2:], tau,
                                                       patient.muscles)))
    x0 = np.concatenate((plan.start, [0.0, 0.0]))
    sol = solve_ivp(rhs, (0.0, plan.duration), x0, method='DOP853', rtol=1e-11, atol=1e-12)
    assert np.degrees(np.abs(sol.y[:2, -1] - plan.goal)).max() < 1e-4
    assert np.abs(sol.y[2:, -1]).max() < 1e-5


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS])
def test_small_perturbations_never_lower_the_cost(patient):
    plan = paper_plan('S1', 'T2', patient=patient)
    t = np.linspace(0.0, plan.duration, 4001)
    q, qd, qdd = plan.evaluate(t)
    best = dense_cost(patient, t, q, qd, qdd)
    assert best == pytest.approx(plan.cost, rel=1e-7)
    rng = np.random.default_rng(3)
    tf = plan.duration
    s = t / tf
    for _ in range(12):
        # delta(T) = sum a_k sin(k pi T) sin(pi T)^2 keeps rest and position at both ends.
        k = rng.integers(1, 12, size=2)
        amp = rng.normal(scale=0.01, size=2)
        win, dwin, ddwin = (np.sin(np.pi * s) ** 2, np.pi * np.sin(2 * np.pi * s),
                            2 * np.pi ** 2 * np.cos(2 * np.pi * s))
        wave = np.sin(np.pi * k * s[:, None])
        dwave = np.pi * k * np.cos(np.pi * k * s[:, None])
        ddwave = -(np.pi * k) ** 2 * wave
        d0 = amp * wave * win[:, None]
        d1 = amp * (dwave * win[:, None] + wave * dwin[:, None]) / tf
        d2 = amp * (ddwave * win[:, None] + 2 * dwave * dwin[:, None]
                    + wave * ddwin[:, None]) / tf ** 2
        assert dense_cost(patient, t, q + d0, qd + d1, qdd + d2) > best


def test_cost_matches_a_high_resolution_solution_on_a_tight_reach():
    problem = problem_of('S1', 'T2', FLEXOR_TIGHTNESS)
    default = solve_fast(problem)
    fine = solve_fast(problem, segments=2 * default_segments(problem))
    assert default.converged and fine.converged
    assert default.cost == pytest.approx(fine.cost, rel=1e-5)


def test_each_cost_is_lowest_under_its_own_criterion():
    plans = {cost: paper_plan('S1', 'T1', patient=FLEXOR_TIGHTNESS, cost=cost, rate=2000.0)
             for cost in ('torque', 'torque_change', 'jerk')}

    def criteria(plan):
        torque = simpson(np.sum(plan.tau ** 2, axis=1), x=plan.t)
        rate = np.gradient(plan.tau, plan.t, axis=0)
        return torque, simpson(np.sum(rate ** 2, axis=1), x=plan.t)
    torque_plan, change_plan = criteria(plans['torque']), criteria(plans['torque_change'])
    jerk_plan = criteria(plans['jerk'])
    assert torque_plan[0] < change_plan[0] and torque_plan[0] < jerk_plan[0]
    assert change_plan[1] < torque_plan[1] and change_plan[1] < jerk_plan[1]
    assert plans['jerk'].metrics.nc == pytest.approx(1.0, abs=1e-9)
    assert plans['jerk'].metrics.peak_time_percent == pytest.approx(50.0, abs=0.05)


def test_range_of_motion_constrains_the_optimum():
    free = paper_plan('S1', 'T3')
    assert math.degrees(free.q[:, 1].max()) > 100.0
    limit = math.radians(100.0)
    patient = patient_from_parameters({'range_of_motion.upper': [math.radians(120.0), limit]})
    bound = paper_plan('S1', 'T3', patient=patient)
    assert np.all(bound.q[:, 1] <= limit)
    assert bound.q[:, 1].max() == pytest.approx(limit, abs=math.radians(0.01))
    assert bound.cost > free.cost
    # A feasible competitor: shrink the free path's deviation from the minimum-jerk
    # joint interpolation until the elbow just touches the limit. It costs more.
    t = np.linspace(0.0, free.duration, 4001)
    q, qd, qdd = free.evaluate(t)
    s, sd, sdd = minimum_jerk_profile(t, free.duration)
    step = free.goal - free.start
    line = (free.start + s[:, None] * step, sd[:, None] * step, sdd[:, None] * step)
    alpha = min((limit - line[0][i, 1]) / (q[i, 1] - line[0][i, 1])
                for i in range(t.size) if q[i, 1] > line[0][i, 1] + 1e-9)
    squashed = [ln + alpha * (x - ln) for ln, x in zip(line, (q, qd, qdd))]
    assert np.all(squashed[0][:, 1] <= limit + 1e-12)
    assert dense_cost(patient, t, *squashed) > bound.cost


def test_start_or_goal_outside_the_range_is_an_error():
    patient = patient_from_parameters({'range_of_motion.upper': [math.radians(100.0),
                                                                 math.radians(135.0)]})
    with pytest.raises(ValueError, match="start: shoulder 110 deg is outside this patient's "
                                         'range -20..100 deg'):
        paper_plan('S1', 'T1', patient=patient)


def test_samples_are_at_the_rate_and_end_exactly_at_the_duration():
    plan = plan_reach(POSTURES['S2'], POSTURES['T1'], 0.6037, rate=100.0)
    assert plan.t[0] == 0.0 and plan.t[-1] == 0.6037
    assert np.diff(plan.t)[:-1] == pytest.approx(0.01, abs=1e-12)
    assert np.all(np.diff(plan.t) > 0.0)
    assert np.array_equal(plan.q[-1], POSTURES['T1']) and np.all(plan.qd[-1] == 0.0)
    for name in ('q', 'qd', 'qdd', 'tau', 'hand'):
        assert getattr(plan, name).shape == (plan.t.size, 2)
    assert plan.speed.shape == plan.t.shape and plan.converged


def test_a_solve_that_does_not_converge_is_reported():
    solution = solve_fast(problem_of('S1', 'T3', FLEXOR_TIGHTNESS), max_iterations=1)
    assert not solution.converged and 'iteration limit' in solution.message


def _slow(reach, scale, patient=FLEXOR_TIGHTNESS):
    problem = problem_of(*reach, patient)
    return ReachProblem(problem.start, problem.goal, problem.duration * scale, problem.arm,
                        problem.muscles, problem.rom_lower, problem.rom_upper)


def _failing(monkeypatch, fails):
    """Make each solve for which fails(solver) holds end as a creeping one does."""
    solve = Solver.solve
    tols = []

    def failing(self, x):
        tols.append(self.tol)
        if fails(self):
            self.last = (math.nan, False)
            return x, math.nan, False, 'iteration limit reached'
        return solve(self, x)
    monkeypatch.setattr(Solver, 'solve', failing)
    return tols


def test_a_fine_solve_that_fails_from_the_multi_start_is_retried_from_the_anchor(monkeypatch):
    problem = _slow(('S2', 'T2'), 4.0)
    plan = solve_fast(problem)
    fine = []

    def first_fine(solver):
        fine.append(solver.max_iterations != COARSE_ITERATIONS)
        return fine[-1] and fine.count(True) == 1
    _failing(monkeypatch, first_fine)
    retried = solve_fast(problem)
    assert fine.count(False) >= 2 and retried.converged
    assert retried.cost == pytest.approx(plan.cost, rel=1e-6)


def test_a_refined_solve_that_fails_leaves_the_plan_on_the_knots_before(monkeypatch):
    problem = _slow(('S2', 'T2'), 4.0)
    plan = solve_fast(problem)
    uniform = []      # the segments of the first fine solve, on uniform knots

    def refined(solver):
        if solver.max_iterations != COARSE_ITERATIONS and not uniform:
            uniform.append(solver.cost.path.segments)
        return bool(uniform) and solver.cost.path.segments > uniform[0]
    _failing(monkeypatch, refined)
    kept = solve_fast(problem)
    # Nested knots: the refined optimum is the lower, the uniform one close above it.
    assert kept.converged and plan.cost <= kept.cost <= plan.cost * (1.0 + 1e-4)
    assert kept.evaluate(0.5 * problem.duration)[0].shape == (1, 2)


def test_refined_knots_with_no_feasible_start_leave_the_plan_on_the_knots_before(monkeypatch):
    # Where no strictly feasible start can be made on the refined knots (the anchor's
    # guesses do not fit them either), the plan is finished on the knots before.
    problem = _slow(('S2', 'T2'), 4.0)
    plan = solve_fast(problem)
    kinked = fast._kinked

    def no_start(problem, breaks, riding, p):
        if len(breaks) - 1 > default_segments(problem) // fast.COARSENING * fast.COARSENING:
            raise fast.InfeasibleError('no path found')
        return kinked(problem, breaks, riding, p)
    monkeypatch.setattr(fast, '_kinked', no_start)
    kept = solve_fast(problem)
    assert kept.converged and plan.cost <= kept.cost <= plan.cost * (1.0 + 1e-4)


def test_a_sweep_reach_at_its_speed_bound_is_planned():
    # Seed 221 #26: 0.164 s at 0.99999 of its time-optimal bound, its end segments
    # graded down to 6e-7 s. Cut further, clipping its points a hair inside the box moved
    # its velocity by 6 rad/s, and no guess fitted the knots: "no path found".
    _, patient, start, goal, duration = sweep_cases(221, 150)[26]
    problem = reach_problem(patient, start, goal, duration)
    plan = solve_fast(problem)
    assert plan.converged
    t = np.linspace(0.0, duration, 2001)
    assert np.all(np.abs(plan.evaluate(t)[1]) <= patient.max_joint_velocity * (1.0 + 1e-9))


@pytest.mark.parametrize('seed, case', [(10, 16), (10, 19)])
def test_the_last_solve_of_a_plan_is_at_its_tolerance(monkeypatch, seed, case):
    # Sweep reaches whose second refinement pass finds nothing to cut: they had ended
    # on the looser solve that only locates where to refine.
    _, patient, start, goal, duration = sweep_cases(seed, 150)[case]
    tols = _failing(monkeypatch, lambda solver: False)
    plan = solve_fast(reach_problem(patient, start, goal, duration), tol=1e-9)
    assert plan.converged and LOCATE_TOL in tols and tols[-1] == 1e-9


def test_a_creeping_solve_starts_its_line_searches_near_the_last_step(monkeypatch):
    # Robustness seed 162 #11, a 19.8 s random-profile reach: a muscle rides l = l0 and
    # Newton creeps for hundreds of steps (with the muscle not held slack, as below).
    # Each line search had halved 8 times on average from a full step; after JAM_REUSE
    # short steps it starts at 4x the last one.
    _, patient, start, goal, duration = sweep_cases(162, 150)[11]
    monkeypatch.setattr(fast, '_riding', lambda attempt, x: ())   # no riding hold
    evaluations = []
    cost = TorqueCost.__call__
    monkeypatch.setattr(TorqueCost, '__call__',
                        lambda self, *args: evaluations.append(1) or cost(self, *args))
    plan = solve_fast(reach_problem(patient, start, goal, duration))
    assert plan.converged and plan.iterations > 300
    assert len(evaluations) < 6 * plan.iterations


def _riding_reach(seed=189, case=2):
    # Robustness seed 189 #2, an 8.8 s random-profile reach whose biarticular muscle
    # rides l = l0 for seconds: Newton crept for hundreds of steps in each solve.
    _, patient, start, goal, duration = sweep_cases(seed, 150)[case]
    return reach_problem(patient, start, goal, duration)


def test_a_path_riding_l0_is_held_on_the_slack_side_at_no_higher_cost(monkeypatch):
    problem = _riding_reach()
    held = solve_fast(problem)
    monkeypatch.setattr(fast, '_riding', lambda attempt, x: ())   # no riding hold
    crept = solve_fast(problem)
    assert held.converged and crept.converged
    # Held slack, the path gives up the l0 crossings it would ride: 1.2e-7 of J here.
    assert held.cost <= crept.cost * (1.0 + 1e-6)
    assert held.iterations < 0.5 * crept.iterations


@pytest.mark.parametrize('module, rule, seed, case, share', [
    # Robustness seed 265 #77, a 19.2 s random-profile reach: its first fine solve
    # converged in 20-odd iterations along l0, and each refined solve crept along it
    # again (49k segment evaluations, 32k with the rule). Seed 149 #31 was this case until
    # the fine solves' line searches interpolated: its first solve now converges sooner.
    (fast, 'RIDE_CONVERGED', 265, 77, 0.7),
    # Seed 261 #74, a 14.7 s random-profile reach: its exact Hessian is indefinite at
    # nearly every step of its first fine solve, and the steps shifted by 1e-6 of the
    # largest curvature were cut to 1/4-1/8 for 90 iterations (the shift now grows).
    (interior, 'SHIFT_RUN', 261, 74, 0.5),
], ids=['slow-solve-riding-l0-held', 'shift-grows'])
def test_a_rule_against_creeping_cuts_the_work_at_no_higher_cost(
        monkeypatch, module, rule, seed, case, share):
    (plan, work), (crept, crept_work) = _with_and_without(
        monkeypatch, _riding_reach(seed, case), module, rule)
    assert plan.converged and crept.converged
    assert plan.cost <= crept.cost * (1.0 + 1e-6)
    assert work < share * crept_work


def test_interpolated_line_searches_cut_the_work_at_no_higher_cost(monkeypatch):
    # Sweep seed 21 #145, a 17.2 s tightness reach: along Newton steps into the tight
    # muscles' exponential range J rose many times faster than its model, the halving line
    # searches took 4-5 trials a step, and the slowly converged first fine solve sent the
    # plan into the riding hold, whose refined solves crept for 170 steps.
    _, patient, start, goal, duration = sweep_cases(21, 150)[145]
    problem = reach_problem(patient, start, goal, duration)
    work = []
    accumulate = TorqueCost.accumulate
    monkeypatch.setattr(TorqueCost, 'accumulate',
                        lambda self, *args: work.append(self.path.segments)
                        or accumulate(self, *args))
    plan = solve_fast(problem)
    interpolated = sum(work)
    monkeypatch.setattr(interior, 'interpolated_step', lambda alpha, slope, rise: 0.5 * alpha)
    work.clear()
    halved = solve_fast(problem)
    assert plan.converged and halved.converged
    assert plan.cost <= halved.cost * (1.0 + 1e-6)
    assert interpolated < 0.25 * sum(work)


def test_a_reach_too_short_for_the_multi_start_halves_its_line_searches(monkeypatch):
    # Sweep seed 241 #5, a 1.19 s reach with four random muscles and a single start: with
    # interpolated cuts its fine solve ended in another local minimum, 3.4e-2 higher.
    _, patient, start, goal, duration = sweep_cases(241, 150)[5]
    assert duration < fast.MULTISTART_DURATION
    problem = reach_problem(patient, start, goal, duration)
    plan = solve_fast(problem)
    monkeypatch.setattr(Solver, '_backtrack',
                        lambda self, alpha, slope, rise: interior.interpolated_step(
                            alpha, slope, rise))
    interpolated = solve_fast(problem)
    assert plan.converged and interpolated.converged
    assert plan.cost < interpolated.cost * (1.0 - 1e-2)


def _with_and_without(monkeypatch, problem, module, rule):
    """Plan with a rule and with its trigger never reached: (plan, work) of each."""
    work = []
    accumulate = TorqueCost.accumulate
    monkeypatch.setattr(TorqueCost, 'accumulate',
                        lambda self, *args: work.append(self.path.segments)
                        or accumulate(self, *args))
    out = []
    for trigger in (getattr(module, rule), 10 ** 6):
        monkeypatch.setattr(module, rule, trigger)
        work.clear()
        out.append((solve_fast(problem), sum(work)))   # segment passes: machine-free work
    return out


def test_riding_stretches_are_found_from_the_muscle_lengths():
    problem = _riding_reach()
    attempt = fast._Attempt(problem, uniform(40))
    muscles = problem.muscles
    k = 0
    rest = np.linalg.lstsq(muscles.jacobian[k:k + 1], [muscles.l0[k] - muscles.offset[k]],
                           rcond=None)[0]          # a posture where muscle k is at l0
    p = attempt.path.full(attempt.anchor)
    p[10:22] = rest                                # 12 control points at l = l0
    t = greville(attempt.path.breaks, attempt.path.tf)
    assert fast._riding(attempt, attempt.path.free_of(p)) == ((k, t[11], t[20]),)
    p[16] += 1e-3                                  # runs of 6 and 5 points: too short
    assert fast._riding(attempt, attempt.path.free_of(p)) == ()
    # The rows held slack there: l0 - l at each point, by the model's muscle lengths.
    held = fast._Attempt(problem, attempt.path.breaks, ((k, t[11], t[20]),))
    x = held.path.free_of(p)
    lengths = muscles.lengths(held.path.full(x))[:, k]
    assert held.kinks.slack(x) == pytest.approx(muscles.l0[k] - lengths[11:21], abs=1e-12)


def test_a_plan_faster_than_the_patient_may_move_is_refused():
    slow = patient_from_parameters({'max_joint_velocity': [1.0, 1.0]})
    # The shoulder moves 105 deg: at 57 deg/s no path does it in less than 1.83 s.
    with pytest.raises(PlanningError, match='speed limit 57 deg/s: the shortest feasible '
                                            'duration is above 1.833 s'):
        paper_plan('S1', 'T3', patient=slow)


@pytest.mark.parametrize('kwargs, message', [
    ({'start': [0.1]}, 'start must be two finite joint angles'),
    ({'goal': [0.1, float('nan')]}, 'goal must be two finite'),
    ({'duration': -1.0}, 'duration must be between'),
    ({'rate': 0.0}, 'rate must be between'),
    ({'solver': 'magic'}, 'solver must be one of fast, gradient'),
    ({'cost': 'energy'}, 'cost must be one of torque, torque_change, jerk'),
    ({'patient': 'normal.yaml'}, 'patient must come from load_patient'),
    ({'goal': POSTURES['S1']}, 'nothing to plan'),
])
def test_bad_arguments_raise_value_error(kwargs, message):
    args = {'start': POSTURES['S1'], 'goal': POSTURES['T1'], 'duration': 0.72}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        plan_reach(**args)


@pytest.mark.parametrize('start, goal', [('S2', (-20.0, 0.0)), ('S2', (-20.0, 60.0)),
                                         ('S1', (-20.0, 25.0)), ('S3', (120.0, 135.0))])
@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_goals_on_the_range_of_motion_boundary(start, goal, patient):
    patient = patient_from_parameters(dict(patient.parameters, max_excursion=0.0))
    plan = plan_reach(POSTURES[start], np.radians(goal), 0.9, patient=patient)
    assert np.all(plan.q >= patient.rom_lower) and np.all(plan.q <= patient.rom_upper)
    assert np.array_equal(plan.q[-1], np.radians(goal))


@pytest.mark.parametrize('reach, scale', [(('S1', 'T2'), 2.4), (('S2', 'T1'), 2.5),
                                          (('S2', 'T2'), 4.0), (('S3', 'T1'), 2.3)])
def test_slow_tightness_reaches_converge_to_the_optimum(reach, scale):
    problem = problem_of(*reach, FLEXOR_TIGHTNESS)
    slow = ReachProblem(problem.start, problem.goal, problem.duration * scale, problem.arm,
                        problem.muscles, problem.rom_lower, problem.rom_upper)
    default, fine = solve_fast(slow), solve_fast(slow, segments=2 * default_segments(slow))
    assert default.converged and fine.converged
    assert default.cost == pytest.approx(fine.cost, rel=1e-5)


@pytest.mark.parametrize('seed, case', [(10, 143), (10, 109), (10, 118)])
def test_where_the_spline_strains_it_is_refined_to_its_double_resolution(seed, case):
    # Sweep reaches of 0.4-4.2 s with muscles whose plans were 4.1e-5 to 1.5e-4 above
    # the same problem solved at double resolution until the knots where q^(5) jumps
    # were cut (refinement.rough); within 1e-5 of the better of a warm and a cold finer solve.
    _assert_within_its_double_resolution(*sweep_cases(seed, 150)[case][1:])


def _assert_within_its_double_resolution(patient, start, goal, duration):
    """Assert the plan is within 1e-5 of the better of two solves at double resolution."""
    problem = reach_problem(patient, start, goal, duration)
    plan = solve_fast(problem)
    segments = 2 * default_segments(problem)
    finer = [solve_fast(problem, segments=segments, initial=plan),
             solve_fast(problem, segments=segments)]
    best = min(f.cost for f in finer if f.converged)
    assert plan.converged and plan.cost == pytest.approx(best, rel=1e-5)


@pytest.mark.parametrize('seed, case', [(21, 134), (21, 133)])
def test_short_reaches_are_refined_around_l0_crossings(seed, case):
    # Sweep reaches of 0.94 and 0.65 s whose muscles cross l0: 3.5e-4 and 1.8e-5 above
    # the same problem solved at double resolution while only reaches of 1 s or more
    # had their crossings refined.
    _, patient, start, goal, duration = sweep_cases(seed, 150)[case]
    assert duration < 1.0
    _assert_within_its_double_resolution(patient, start, goal, duration)


def test_a_path_crossing_l0_too_often_to_refine_is_held_slack_and_refined():
    # Sweep seed 70 #62, a 17.7 s reach with two tight muscles: its first fine solve
    # converged in 17 iterations (below fast.RIDE_CONVERGED) with 18 crossings of l0 (over
    # the then CROSSING_REFINE_MAX, now fast.RIDE_CROSSINGS), so nothing was refined: 8.9e-5
    # above its double
    # resolution. Its riding stretches are now searched and held, and it is refined.
    _assert_within_its_double_resolution(*sweep_cases(70, 150)[62][1:])


@pytest.mark.parametrize('seed, case', [(11, 63), (10, 110), (10, 28), (11, 58)])
def test_reaches_at_their_limits_are_refined_until_their_cost_settles(seed, case):
    # Sweep reaches whose plans were 1.4e-5 to 3.5e-4 from the same problem at double
    # resolution with two refinement passes: a 0.32 s reach at both joints' speed limits
    # (needs the extra passes), a 0.17 s one at 0.99 of its speed bound (its double
    # resolution's graded ends were never cut), a 1.9 s one whose shoulder touches its
    # range inside the elbow's binding stretch (no junction: the touching row's convex
    # hull held J up by 2.9e-5), and a 14 s tightness reach whose crossings moved on the
    # second pass.
    _assert_within_its_double_resolution(*sweep_cases(seed, 150)[case][1:])


@pytest.mark.parametrize('seed, case', [(377, 16), (380, 82), (15, 11), (372, 80), (612, 110),
                                        (373, 89), (496, 32)])
def test_reaches_from_or_to_their_bounds_are_refined_to_their_double_resolution(seed, case):
    # Sweep reaches (but 15 #11, of seeds no rule had been tuned on) 1.5e-5 to 4.4e-3 above
    # the same problem at double resolution, each with a joint starting or ending on its
    # range or speed limit:
    # 377 #16 (0.38 s): its speed row was 1.7e-4 from its bound in the loose solve, over
    #   BINDING_SLACK, so the row's convex hull was not weighed (refinement.HULL_SLACK);
    # 380 #82 (6.4 s) and 15 #11 (10.2 s): an end on its bound binds, so their l0 crossings
    #   were not cut again on the second pass;
    # 372 #80 (13.9 s): 19 crossings, over the former CROSSING_REFINE_MAX of 16;
    # 612 #110 (0.19 s), 373 #89 (0.37 s) and 496 #32 (0.34 s), within 5e-4, 8e-5 and 6e-5
    #   of their speed bound: the grading of their end segments took the levels the
    #   refinement had (fast.GRADED_PASSES; 496 #32 needs 6).
    _assert_within_its_double_resolution(*sweep_cases(seed, 150)[case][1:])


@pytest.mark.parametrize('seed, case', [(651, 113), (937, 68)])
def test_a_plan_straining_far_more_than_the_paper_reaches_is_refined_for_it(seed, case):
    # Unseen sweep reaches (2.9 and 12.3 s) with no junction and no crossing, 1.0e-5 and
    # 1.4e-5 above their double resolution: a knot strained 447 and 354 times ROUGHNESS of
    # the mean joint speed, but strained segments were cut only in plans re-solved anyway
    # (refinement.STRAIN_ALONE).
    _assert_within_its_double_resolution(*sweep_cases(seed, 150)[case][1:])


def test_the_paper_reaches_on_the_normal_arm_keep_their_one_solve(monkeypatch):
    # Their knots strain up to 136 times ROUGHNESS of the mean speed, under STRAIN_ALONE,
    # and nothing else needs cutting: no refined knots, one solve each.
    from rehab_traj_planner.solvers import refinement
    refined, original = [], refinement.refined_breaks

    def recording(*args):
        refined.append(args)
        return original(*args)
    monkeypatch.setattr(refinement, 'refined_breaks', recording)
    for start, goal in TABLE5_DURATIONS:
        solve_fast(problem_of(start, goal, NORMAL))
    assert refined == []


def test_where_the_corridor_binds_later_passes_do_not_cut_the_crossings(monkeypatch):
    # Cut again on the second pass of seed 25 #15 of the corridor sweep (5.6 s), its
    # crossings added three segments to cut, and the solve on those knots crept along the
    # corridor's edge (199 iterations against 114) for 4e-9 of J. Elsewhere they are cut on
    # every pass (the goal of sweep seed 380 #82 lies on its range: a limit always binds).
    from rehab_traj_planner.paper.bench import corridor_cases
    from rehab_traj_planner.solvers import refinement
    asked, cuts = [], refinement.cuts

    def recording(*args, **kwargs):
        asked.append(kwargs.get('crossings'))
        return cuts(*args, **kwargs)
    monkeypatch.setattr(refinement, 'cuts', recording)
    patient, start, goal, duration = corridor_cases(25, 60)[15]
    plan_reach(start, goal, duration, patient)
    assert asked[0] is True and len(asked) >= 2 and all(a == 'unbound' for a in asked[1:])
    asked.clear()
    _, patient, start, goal, duration = sweep_cases(380, 150)[82]
    plan_reach(start, goal, duration, patient)
    assert len(asked) >= 2 and all(a is True for a in asked)


# J of the 18 paper reaches by the global-polynomial solver at 40 terms (README,
# "Reference costs of the 18 paper reaches"), an independent discretisation.
POLYNOMIAL_COSTS = {
    'normal': {('S1', 'T1'): 4.0089223088, ('S1', 'T2'): 8.8081472162,
               ('S1', 'T3'): 14.0127113173, ('S2', 'T1'): 1.8693867103,
               ('S2', 'T2'): 4.0089223088, ('S2', 'T3'): 8.8081472162,
               ('S3', 'T1'): 8.7537237882, ('S3', 'T2'): 1.8693867103,
               ('S3', 'T3'): 4.0089223088},
    'flexor_tightness': {('S1', 'T1'): 6.7767162914, ('S1', 'T2'): 10.9547022586,
                         ('S1', 'T3'): 24.8007310898, ('S2', 'T1'): 6.3579567217,
                         ('S2', 'T2'): 10.0569753122, ('S2', 'T3'): 29.2154656497,
                         ('S3', 'T1'): 8.8380708230, ('S3', 'T2'): 15.5556989896,
                         ('S3', 'T3'): 45.0404037708},
}


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=['normal', 'tightness'])
def test_the_paper_reaches_keep_their_costs(patient):
    # Issue 10: J to 1e-6. Tightness S1-T2, S1-T3 and S3-T1 missed it (1.6-3.8e-6 above)
    # while their l0 crossings were not refined.
    for (start, goal), cost in POLYNOMIAL_COSTS[patient.name].items():
        assert solve_fast(problem_of(start, goal, patient)).cost == pytest.approx(cost, rel=1e-6)


@pytest.mark.parametrize('patient, duration', [(NORMAL, None), (FLEXOR_TIGHTNESS, 6.0)],
                         ids=['paper-normal', 'tightness-6s'])
def test_the_cost_is_the_torque_integral_on_fast_and_slow_reaches(patient, duration):
    # Against Simpson's rule on 40,001 samples. Four Gauss nodes per segment below 2 s
    # (torque_cost.SLOW_REACH) would err by 5e-7 on the paper's 0.9 s reach.
    problem = problem_of('S1', 'T3', patient)
    if duration is not None:
        problem = dataclasses.replace(problem, duration=duration)
    solution = solve_fast(problem)
    t = np.linspace(0.0, problem.duration, 40001)
    assert solution.cost == pytest.approx(dense_cost(patient, t, *solution.evaluate(t)),
                                          rel=1e-7)


def test_a_five_second_reach_is_as_accurate_as_a_paper_reach():
    problem = problem_of('S1', 'T3', NORMAL)
    slow = ReachProblem(problem.start, problem.goal, 5.0, problem.arm)
    fine = solve_fast(slow, segments=2 * default_segments(slow))
    assert solve_fast(slow).cost == pytest.approx(fine.cost, rel=1e-5)


@pytest.mark.parametrize('reach', [('S1', 'T3'), ('S2', 'T2'), ('S3', 'T1')])
def test_torque_change_converges_on_tight_reaches(reach):
    plan = paper_plan(*reach, patient=FLEXOR_TIGHTNESS, cost='torque_change')
    assert plan.converged and plan.cost > 0.0


@pytest.mark.parametrize('scale', [1.0, 3.0])
def test_newton_derivatives_match_finite_differences_across_kinks(scale):
    from rehab_traj_planner.solvers import fast
    from rehab_traj_planner.solvers.spline import uniform
    base = problem_of('S1', 'T2', FLEXOR_TIGHTNESS)
    problem = ReachProblem(base.start, base.goal, base.duration * scale, base.arm,
                           base.muscles, base.rom_lower, base.rom_upper)
    attempt = fast._Attempt(problem, uniform(6))
    x = attempt.anchor
    cost = attempt.cost
    assert cost.quadrature.crossings(attempt.path.full(x))[0].size > 0
    _, grad, hess_band, _ = cost(x, 2)
    hess = dense(hess_band)
    h = 1e-6
    steps = np.eye(x.size) * h
    fd_grad = np.array([(cost(x + e, 0)[0] - cost(x - e, 0)[0]) / (2 * h) for e in steps])
    assert grad == pytest.approx(fd_grad, abs=1e-6 * np.abs(fd_grad).max())
    fd_hess = np.column_stack([(cost(x + e, 2)[1] - cost(x - e, 2)[1]) / (2 * h) for e in steps])
    assert hess == pytest.approx(fd_hess, abs=1e-6 * np.abs(fd_hess).max())


def test_torque_change_derivatives_match_finite_differences_across_kinks():
    from rehab_traj_planner.solvers import polynomial
    base = problem_of('S1', 'T2', FLEXOR_TIGHTNESS)
    problem = ReachProblem(base.start, base.goal, base.duration, base.arm, base.muscles,
                           base.rom_lower, base.rom_upper, 'torque_change')
    path = polynomial._Path(problem, polynomial.default_terms(problem))
    c = polynomial._initial_coefficients(path)
    terms = polynomial._COST_TERMS['torque_change']
    assert path.crossings(c)[0].size > 0
    _, grad, _, _ = terms(path, c, 2)
    h = 1e-6
    steps = [e.reshape(c.shape) * h for e in np.eye(c.size)]
    fd_grad = np.array([(terms(path, c + e, 0)[0] - terms(path, c - e, 0)[0]) / (2 * h)
                        for e in steps])
    assert grad == pytest.approx(fd_grad, abs=1e-6 * np.abs(fd_grad).max())


def test_a_de_leva_patient_plans_its_own_arm():
    patient = patient_from_parameters({'arm.height': 1.62, 'arm.body_mass': 58.0,
                                       'arm.sex': 'female'})
    plan = paper_plan('S1', 'T1', patient=patient)
    assert plan.converged and plan.cost < paper_plan('S1', 'T1').cost
    assert np.linalg.norm(plan.hand[-1]) < 0.66


def test_the_envelope_holds_between_samples_too():
    free = plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, rate=4.0, solver='gradient')
    dense = free.evaluate(np.linspace(0.0, 0.9, 901))[0][:, 1]
    assert dense.max() > free.q[:, 1].max() + math.radians(0.05)
    limit = 0.5 * (dense.max() + free.q[:, 1].max())
    patient = patient_from_parameters({'range_of_motion.upper': [math.radians(120.0), limit]})
    with pytest.raises(PlanningError, match='elbow'):
        plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, patient=patient, rate=4.0,
                   solver='gradient')


def test_zero_end_acceleration_costs_less_the_finer_the_path():
    """
    Under J = int tau^T tau, qdd(0) = qdd(T) = 0 only adds a short torque ramp.

    Paths with zero end acceleration come arbitrarily close to the free
    optimum (in L2), so J falls towards it as the path is resolved more
    finely and the ramp gets shorter: the ramp is as short as the
    resolution allows.
    """
    def cost(ends, segments=None):
        problem = ReachProblem(POSTURES['S3'], POSTURES['T1'], 0.66, NORMAL.arm,
                               boundary_acceleration=ends)
        solution = solve_fast(problem, segments=segments)
        assert solution.converged
        return solution.cost
    free = cost('free')
    coarse, fine = cost('zero', 16), cost('zero', 64)   # nested knot vectors
    assert free < fine < coarse
