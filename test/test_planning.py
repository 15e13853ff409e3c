"""plan_reach's safety envelope: a solver result outside it is refused, never clipped into it."""

import math

import numpy as np
import pytest
from rehab_traj_planner import plan_reach, planning, PlanningError
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.solvers.problem import JointSolution, minimum_jerk_profile
from scipy.integrate import simpson

JOINTS = ('shoulder', 'elbow')
START = POSTURES['S2']      # (65, 90) deg, inside NORMAL's range
DURATION = 2.0              # s: slow enough for NORMAL's 360 deg/s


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
        plan_reach(START, goal, DURATION, solver=solver)
    # The same bump one degree inside the bound is published as the solver gave it.
    inside = bound - outward * math.radians(1.0)
    goal, evaluate = bumped_reach(joint, inside)
    use_solver_double(monkeypatch, evaluate)
    plan = plan_reach(START, goal, DURATION, solver=solver)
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
    plan = plan_reach(START, goal, DURATION, rate=100.0)
    mid = int(np.flatnonzero(plan.t == 1.0)[0])
    assert outward * (evaluate(plan.t)[0][mid, joint] - bound) > 0.0
    assert plan.q[mid, joint] == bound
    np.testing.assert_allclose(plan.q, evaluate(plan.t)[0], rtol=0.0, atol=1e-13)
    # 1e-11 rad out at a sample is no round-off: refused, although the check between
    # samples allows the solvers more.
    goal, evaluate = bumped_reach(joint, bound + outward * 1e-11)
    use_solver_double(monkeypatch, evaluate)
    with pytest.raises(PlanningError, match=JOINTS[joint]):
        plan_reach(START, goal, DURATION, rate=100.0)


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_reported_torque_change_cost_is_the_integral_of_the_plans_torque_rate(patient):
    # J = int |dtau/dt|^2 dt (Uno, Kawato & Suzuki 1989), with dtau/dt by central
    # differences of the plan's own tau(t) and the integral by Simpson's rule.
    plan = plan_reach(POSTURES['S1'], POSTURES['T2'], 0.83, patient, cost='torque_change')
    t = np.linspace(0.0, plan.duration, 20001)
    rate = np.gradient(plan.torque_at(t), t, axis=0, edge_order=2)
    assert plan.cost == pytest.approx(simpson(np.sum(rate ** 2, axis=1), x=t), rel=1e-4)
