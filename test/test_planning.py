"""
plan_reach's safety envelope: a solver result outside it is refused, never clipped into it.

The envelope: the range of motion, the speed limit, and the clinical limits
(max_excursion, hand_corridor); then end accelerations and the detour report.
"""

import json
import math

import numpy as np
import pytest
from rehab_traj_planner import plan_reach, planning, PlanningError
from rehab_traj_planner.model.dynamics import inverse_dynamics
from rehab_traj_planner.model.kinematics import forward_kinematics, inverse_kinematics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.solvers.problem import JointSolution, minimum_jerk_profile
from scipy.integrate import simpson

JOINTS = ('shoulder', 'elbow')
START = POSTURES['S2']      # (65, 90) deg, inside NORMAL's range
DURATION = 2.0              # s: slow enough for NORMAL's 360 deg/s
# The bumps below go far past the start-goal interval: the excursion limit is off.
UNLIMITED = patient_from_parameters({'max_excursion': 0.0})


def joint_motion(start, goal, duration, joint=0, bump=0.0):
    """
    Return evaluate(t) -> q, qd, qdd of a rest-to-rest joint motion.

    The minimum-jerk joint line plus ``bump`` (rad) times w(T) = 16 T^2 (1 - T)^2
    on ``joint``; w is 1 at mid-reach and at rest at both ends.
    """
    step = np.asarray(goal) - np.asarray(start)
    unit = np.eye(2)[joint]

    def evaluate(t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s, sd, sdd = minimum_jerk_profile(t, duration)
        tt = t / duration
        w = 16.0 * tt ** 2 * (1.0 - tt) ** 2
        wd = 32.0 * tt * (1.0 - tt) * (1.0 - 2.0 * tt) / duration
        wdd = 32.0 * (1.0 - 6.0 * tt + 6.0 * tt ** 2) / duration ** 2
        return (start + s[:, None] * step + bump * w[:, None] * unit,
                sd[:, None] * step + bump * wd[:, None] * unit,
                sdd[:, None] * step + bump * wdd[:, None] * unit)
    return evaluate


def use_solver_double(monkeypatch, evaluate):
    """Make both solvers return ``evaluate`` as a converged JointSolution."""
    def solve(problem, **_):
        return JointSolution(evaluate=evaluate, cost=1.0, iterations=1, converged=True,
                             message='test double', history=[])
    for name in planning.SOLVERS:
        monkeypatch.setitem(planning.SOLVER_FUNCTIONS, name, solve)


def bumped_reach(joint, peak):
    """
    Return goal, evaluate of a reach that takes ``joint`` to ``peak`` (rad) and back.

    From START the other joint moves 30 deg while ``joint`` goes out and back,
    at ``peak`` at mid-reach (t = 1 s) and nowhere else.
    """
    goal = START + np.radians(-30.0) * (1.0 - np.eye(2)[joint])
    return goal, joint_motion(START, goal, DURATION, joint, peak - START[joint])


@pytest.mark.parametrize('solver', ['fast', 'gradient'])
@pytest.mark.parametrize('side', ['lower', 'upper'])
@pytest.mark.parametrize('joint', [0, 1], ids=JOINTS)
def test_a_solution_outside_the_range_of_motion_is_refused(monkeypatch, joint, side, solver):
    bound = (NORMAL.rom_lower if side == 'lower' else NORMAL.rom_upper)[joint]
    outward = -1.0 if side == 'lower' else 1.0
    peak = bound + outward * math.radians(1.0)
    goal, evaluate = bumped_reach(joint, peak)
    use_solver_double(monkeypatch, evaluate)
    word = 'below' if side == 'lower' else 'above'
    with pytest.raises(PlanningError, match=rf'takes the {JOINTS[joint]} to '
                                            rf'{math.degrees(peak):.1f} deg, {word}'):
        plan_reach(START, goal, DURATION, UNLIMITED, solver=solver)
    # The same bump one degree inside the bound is published as the solver gave it.
    inside = bound - outward * math.radians(1.0)
    goal, evaluate = bumped_reach(joint, inside)
    use_solver_double(monkeypatch, evaluate)
    plan = plan_reach(START, goal, DURATION, UNLIMITED, solver=solver)
    np.testing.assert_array_equal(plan.q, evaluate(plan.t)[0])
    extreme = plan.q[:, joint].min() if side == 'lower' else plan.q[:, joint].max()
    assert extreme == pytest.approx(inside, abs=1e-12)


@pytest.mark.parametrize('direction', [1.0, -1.0], ids=['positive', 'negative'])
@pytest.mark.parametrize('joint', [0, 1], ids=JOINTS)
def test_a_solution_faster_than_the_patient_may_move_is_refused(monkeypatch, joint, direction):
    # The minimum-jerk line's peak speed is 15/8 |qf - q0| / tf at mid-reach (eq. 21).
    start = np.radians([60.0, 70.0])
    goal = start + direction * np.radians(40.0) * np.eye(2)[joint] + np.radians([5.0, 5.0])
    duration = 1.0
    peak = 15.0 / 8.0 * abs(goal[joint] - start[joint]) / duration
    use_solver_double(monkeypatch, joint_motion(start, goal, duration))
    for limit, refused in ((0.95 * peak, True), (1.05 * peak, False)):
        limits = [10.0, 10.0]
        limits[joint] = limit
        patient = patient_from_parameters({'max_joint_velocity': limits})
        if refused:
            with pytest.raises(PlanningError, match=rf'needs {JOINTS[joint]} speed '
                                                    rf'{math.degrees(peak):.0f} deg/s'):
                plan_reach(start, goal, duration, patient=patient)
        else:
            plan = plan_reach(start, goal, duration, patient=patient)
            assert np.max(np.abs(plan.qd[:, joint])) == pytest.approx(peak, rel=1e-9)


@pytest.mark.parametrize('side', ['lower', 'upper'])
@pytest.mark.parametrize('joint', [0, 1], ids=JOINTS)
def test_only_round_off_is_clipped_at_a_published_sample(monkeypatch, joint, side):
    # At 100 Hz over 2 s the sample t = 1 s is mid-reach, where the bump peaks.
    bound = (NORMAL.rom_lower if side == 'lower' else NORMAL.rom_upper)[joint]
    outward = -1.0 if side == 'lower' else 1.0
    goal, evaluate = bumped_reach(joint, bound + outward * 1e-13)
    use_solver_double(monkeypatch, evaluate)
    plan = plan_reach(START, goal, DURATION, UNLIMITED, rate=100.0)
    mid = int(np.flatnonzero(plan.t == 1.0)[0])
    assert outward * (evaluate(plan.t)[0][mid, joint] - bound) > 0.0
    assert plan.q[mid, joint] == bound
    np.testing.assert_allclose(plan.q, evaluate(plan.t)[0], rtol=0.0, atol=1e-13)
    # 1e-11 rad out at a sample is no round-off: refused, although the check between
    # samples allows the solvers more.
    goal, evaluate = bumped_reach(joint, bound + outward * 1e-11)
    use_solver_double(monkeypatch, evaluate)
    with pytest.raises(PlanningError, match=JOINTS[joint]):
        plan_reach(START, goal, DURATION, UNLIMITED, rate=100.0)


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_reported_torque_change_cost_is_the_integral_of_the_plans_torque_rate(patient):
    # J = int |dtau/dt|^2 dt (Uno, Kawato & Suzuki 1989), with dtau/dt by central
    # differences of the plan's own tau(t) and the integral by Simpson's rule.
    plan = plan_reach(POSTURES['S1'], POSTURES['T2'], 0.83, patient, cost='torque_change')
    t = np.linspace(0.0, plan.duration, 20001)
    rate = np.gradient(plan.torque_at(t), t, axis=0, edge_order=2)
    assert plan.cost == pytest.approx(simpson(np.sum(rate ** 2, axis=1), x=t), rel=1e-4)


# -- the clinical limits (issue 10) ----------------------------------------

ARMS = {'normal': NORMAL, 'flexor_tightness': FLEXOR_TIGHTNESS}


def profile(**changes):
    """Return the normal arm with some patient parameters changed."""
    return patient_from_parameters(changes)


def overshoot_of(q, start, goal):
    """Return the overshoot beyond [min(start, goal), max(start, goal)], rad, by clipping."""
    return np.max(np.abs(q - np.clip(q, np.minimum(start, goal), np.maximum(start, goal))),
                  axis=0)


def test_the_paper_reaches_keep_their_cost_under_the_default_excursion_limit():
    assert NORMAL.max_excursion == pytest.approx(math.radians(30.0))
    largest = (0.0, None)
    for name, patient in ARMS.items():
        off = patient_from_parameters(dict(patient.parameters, max_excursion=0.0))
        for start, goal in PAPER_REACHES:
            duration = TABLE5_DURATIONS[(start, goal)]
            limited = plan_reach(POSTURES[start], POSTURES[goal], duration, patient, rate=500.0)
            free = plan_reach(POSTURES[start], POSTURES[goal], duration, off, rate=500.0)
            assert limited.cost == pytest.approx(free.cost, rel=1e-6, abs=1e-9)
            over = overshoot_of(limited.q, limited.start, limited.goal)
            assert limited.detour.max_overshoot == pytest.approx(over, abs=1e-4)
            j = int(np.argmax(over))
            if over[j] > largest[0]:
                largest = (over[j], (name, start, goal, j))
    # Today's largest overshoot is the elbow of normal S1-T3, 27.5 deg: inside the 30 deg.
    assert math.degrees(largest[0]) == pytest.approx(27.5, abs=0.05)
    assert largest[1] == ('normal', 'S1', 'T3', 1)


def test_a_plan_beyond_the_excursion_limit_is_refused_not_clipped(monkeypatch):
    # The shoulder starts and ends at 65 deg and goes 40 deg past at mid-reach.
    goal, evaluate = bumped_reach(0, START[0] + math.radians(40.0))
    use_solver_double(monkeypatch, evaluate)
    with pytest.raises(PlanningError, match=r'takes the shoulder 40\.0 deg beyond the interval '
                                            r'between its start and goal, more than this '
                                            r"patient's max_excursion 30 deg"):
        plan_reach(START, goal, DURATION, NORMAL)
    for patient in (UNLIMITED, profile(max_excursion=math.radians(45.0))):
        plan = plan_reach(START, goal, DURATION, patient, rate=200.0)
        # The plan is the solver's motion, sample for sample: nothing was clipped.
        np.testing.assert_array_equal(plan.q, evaluate(plan.t)[0])
        assert math.degrees(plan.detour.max_overshoot[0]) == pytest.approx(40.0, abs=1e-9)
        assert plan.detour.max_overshoot[1] == 0.0


def test_a_plan_that_leaves_the_hand_corridor_is_refused(monkeypatch):
    goal, evaluate = bumped_reach(0, START[0] + math.radians(5.0))
    use_solver_double(monkeypatch, evaluate)
    # How far the bumped hand strays from the straight line, by the cross product.
    hand = forward_kinematics(NORMAL.arm, evaluate(np.linspace(0.0, DURATION, 100001))[0])
    a, b = hand[0], hand[-1]
    u = (b - a) / np.linalg.norm(b - a)
    stray = np.max(np.abs(u[0] * (hand[:, 1] - a[1]) - u[1] * (hand[:, 0] - a[0])))
    assert 0.01 < stray < 0.1
    narrow = profile(max_excursion=0.0, hand_corridor=0.01)
    with pytest.raises(PlanningError, match=f'takes the hand {stray * 1e3:.1f} mm from the '
                                            "straight start-goal line, outside this patient's "
                                            'hand_corridor of 10.0 mm'):
        plan_reach(START, goal, DURATION, narrow)
    wide = profile(max_excursion=0.0, hand_corridor=stray + 1e-4)
    plan = plan_reach(START, goal, DURATION, wide)
    np.testing.assert_array_equal(plan.q, evaluate(plan.t)[0])


def test_a_corridor_no_path_can_keep_is_refused_before_solving(monkeypatch):
    def no_solver(problem, **kwargs):
        raise AssertionError('the solver must not run')
    monkeypatch.setitem(planning.SOLVER_FUNCTIONS, 'fast', no_solver)
    arm = NORMAL.arm
    a, b = forward_kinematics(arm, np.stack((POSTURES['S1'], POSTURES['T3'])))
    # S1-T3's straight line passes nearer the shoulder than the hand can come (elbow 135 deg).
    s = np.clip(-a @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    nearest = np.linalg.norm(a + s * (b - a))
    l1, l2 = arm.length
    inner = math.sqrt(l1 ** 2 + l2 ** 2 + 2.0 * l1 * l2 * math.cos(math.radians(135.0)))
    assert nearest < inner
    with pytest.raises(PlanningError, match=f'hand_corridor of 20 mm.*passes {nearest * 1e3:.0f}'
                                            f' mm from the shoulder, closer than the hand can '
                                            f'come with the elbow bent to its 135 deg '
                                            f'\\({inner * 1e3:.0f} mm\\)'):
        plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, profile(hand_corridor=0.02))


def test_a_wide_corridor_around_the_unreachable_middle_is_passable():
    arm, lower, upper = NORMAL.arm, NORMAL.rom_lower, NORMAL.rom_upper
    start, goal = POSTURES['S1'], POSTURES['T3']
    a, b = forward_kinematics(arm, np.stack((start, goal)))
    u = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-u[1], u[0]])
    foot = a + (-a @ u) * u                   # the line's nearest point to the shoulder
    # A witness: hand lines a -> p -> b around the unreachable middle, p 0.45 m out.
    p = 0.45 * foot / np.linalg.norm(foot)
    s = np.linspace(0.0, 1.0, 400)[:, None]
    path = np.vstack((a + s * (p - a), p + s * (b - p)))
    q = inverse_kinematics(arm, path)
    assert np.all((q >= lower) & (q <= upper))
    offset = np.max(np.abs((path - a) @ normal))
    assert planning._corridor_passable(arm, start, goal, offset, lower, upper)
    # At 0.1 m the corridor's cross-section at the foot lies inside the unreachable disc.
    l1, l2 = arm.length
    inner = math.sqrt(l1 ** 2 + l2 ** 2 + 2.0 * l1 * l2 * math.cos(upper[1]))
    assert np.linalg.norm(foot) + 0.1 < inner
    assert not planning._corridor_passable(arm, start, goal, 0.1, lower, upper)


def test_zero_boundary_acceleration_starts_and_ends_the_torque_without_a_step():
    start, goal, duration = POSTURES['S3'], POSTURES['T1'], TABLE5_DURATIONS[('S3', 'T1')]
    for arm in (NORMAL, FLEXOR_TIGHTNESS):
        smooth = patient_from_parameters(dict(arm.parameters, boundary_acceleration='zero'))
        free = plan_reach(start, goal, duration, arm, rate=1000.0)
        zero = plan_reach(start, goal, duration, smooth, rate=1000.0)
        # The torque that holds the arm at rest at the start and at the goal (eq. 3, qd = 0).
        hold = inverse_dynamics(arm.arm, np.stack((start, goal)), np.zeros((2, 2)),
                                np.zeros((2, 2)), arm.muscles)
        np.testing.assert_allclose(zero.tau[[0, -1]], hold, atol=1e-9)
        np.testing.assert_allclose(zero.qdd[[0, -1]], 0.0, atol=1e-9)
        # Free ends step the shoulder torque by M(q0) qdd(0), over 1 N m here.
        assert abs(free.tau[0, 0] - hold[0, 0]) > 1.0
        # Continuous: a microsecond in, the torque has barely moved from the holding torque.
        t = np.array([1e-6, duration - 1e-6])
        assert np.max(np.abs(zero.torque_at(t) - hold)) < 0.01
        assert abs(free.torque_at(t)[0, 0] - hold[0, 0]) > 1.0


def test_the_gradient_solver_keeps_the_papers_free_end_accelerations():
    with pytest.raises(ValueError, match="gradient solver .* boundary_acceleration 'free'"):
        plan_reach(POSTURES['S1'], POSTURES['T1'], 0.72, profile(boundary_acceleration='zero'),
                   solver='gradient')


def test_every_plan_reports_its_detour():
    plan = plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, NORMAL, rate=1000.0)
    report = json.loads(json.dumps(plan.as_dict()))['detour']
    assert report['path_length_ratio'] == pytest.approx(plan.metrics.nc, rel=1e-12)
    assert report['max_overshoot'] == pytest.approx(
        overshoot_of(plan.q, plan.start, plan.goal), abs=1e-4)
    assert 0.0 < report['dwell_fraction'] < 0.05
