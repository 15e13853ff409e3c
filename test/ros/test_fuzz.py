"""
Property-based tests: random requests, valid and junk mixed, to plan_reach and the service.

Each gives either a plan inside the patient's envelope or a clean error
(ValueError / PlanningError; an ERROR status from the node), never an
escaping exception, a hang (the time limit bounds every solve) or a dead
node. 350 + 200 examples per run.
"""

import math

from diagnostic_msgs.msg import DiagnosticStatus
from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.planning import plan_reach, PlanningError
from rehab_traj_planner.ros.conversions import check_planned_trajectory
from rehab_traj_planner.ros.harness import RosSession, session_domain_id
from rehab_traj_planner.solvers.problem import COSTS
from test_planner_node import hand, Rig

pytestmark = [pytest.mark.ros, pytest.mark.filterwarnings('ignore::RuntimeWarning')]
OUTCOMES = {'api plan': 0, 'api error': 0, 'service plan': 0, 'service error': 0}
FUZZ = {'deadline': None, 'suppress_health_check': list(HealthCheck), 'database': None}
junk = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e-300])
# A posture well inside both profiles' range of motion (shoulder -20..120, elbow 0..135 deg).
inside = st.tuples(st.floats(-0.25, 2.0), st.floats(0.2, 2.2)).map(list)
angle = st.one_of(st.floats(-0.6, 2.6), st.floats(-10.0, 10.0), junk)
junk_posture = st.one_of(
    st.lists(angle, min_size=2, max_size=2),
    st.lists(angle, min_size=0, max_size=3),
    st.sampled_from([None, 'S1', [1.0, 'x'], {'a': 1}]))
VALID = {'start': inside, 'goal': inside, 'duration': st.floats(0.6, 1.5),
         'patient': st.sampled_from([None, NORMAL, FLEXOR_TIGHTNESS]),
         'solver': st.just('fast'), 'cost': st.sampled_from(COSTS), 'rate': st.just(100.0),
         'time_limit': st.sampled_from([0.25, None])}
JUNK = {'start': st.one_of(inside, junk_posture), 'goal': st.one_of(inside, junk_posture),
        'duration': st.one_of(st.floats(-1.0, 30.0), junk, st.sampled_from(
            [0.05, 20.0, '1', None])),
        'patient': st.sampled_from([None, NORMAL, 'normal']),
        'solver': st.sampled_from(['fast', 'gradient', 'slow']),
        'cost': st.sampled_from(COSTS + ('speed',)),
        'rate': st.one_of(st.just(100.0), st.floats(-10.0, 2e4), junk),
        'time_limit': st.sampled_from([0.25, -1.0, math.nan])}
requests = st.one_of(st.fixed_dictionaries(VALID), st.fixed_dictionaries(JUNK))


def assert_inside_envelope(plan, patient, start, goal):
    """Check a plan against the envelope independently of the planner's own checks."""
    for a in (plan.t, plan.q, plan.qd, plan.qdd, plan.tau):
        assert np.all(np.isfinite(a))
    assert np.all(plan.q >= patient.rom_lower) and np.all(plan.q <= patient.rom_upper)
    assert np.all(np.abs(plan.qd) <= patient.max_joint_velocity)
    # A posture a hair outside the range (within the patient's slack) starts on its bound.
    np.testing.assert_array_equal(plan.q[0], np.clip(start, patient.rom_lower, patient.rom_upper))
    np.testing.assert_array_equal(plan.q[-1], np.clip(goal, patient.rom_lower, patient.rom_upper))
    assert np.all(plan.qd[[0, -1]] == 0.0)


@settings(max_examples=350, **FUZZ)
@given(request=requests)
def test_plan_reach_gives_a_plan_inside_the_envelope_or_a_clean_error(request):
    try:
        plan = plan_reach(**request)
    except (ValueError, PlanningError) as err:
        assert str(err)
        OUTCOMES['api error'] += 1
        return
    OUTCOMES['api plan'] += 1
    start, goal, patient = request['start'], request['goal'], request['patient']
    assert_inside_envelope(plan, patient or NORMAL, np.asarray(start, dtype=float),
                           np.asarray(goal, dtype=float))


@pytest.fixture(scope='module')
def rig():
    """One planner and client for every example."""
    ros = RosSession(domain_id=session_domain_id(11))
    rig = Rig(ros, {'output_rate': 50.0})
    yield rig
    ros.close()


coordinate = st.one_of(st.floats(-0.8, 0.8), junk)
reachable = inside.map(lambda q: tuple(forward_kinematics(NORMAL.arm, np.array(q))))
point = st.one_of(reachable, reachable, st.tuples(coordinate, coordinate))


SERVICE_VALID = {'start': reachable, 'goal': reachable,
                 'duration': st.one_of(st.none(), st.floats(0.6, 1.5)),
                 'tolerance': st.one_of(st.just(0.0), st.floats(0.0, 0.2)),
                 'frame_id': st.just('shoulder')}
SERVICE_JUNK = {'start': st.one_of(point, st.none()), 'goal': point,
                'duration': st.one_of(st.none(), st.floats(0.0, 25.0)),
                'tolerance': st.one_of(st.just(0.0), st.floats(-0.1, 0.2), junk),
                'frame_id': st.sampled_from(['shoulder', 'map', ''])}


@settings(max_examples=200, **FUZZ)
@given(request=st.one_of(st.fixed_dictionaries(SERVICE_VALID),
                         st.fixed_dictionaries(SERVICE_JUNK)))
def test_the_service_answers_a_plan_inside_the_envelope_or_an_error(rig, request):
    seen = rig.client.count('trajectories')
    response, status = rig.plan(**request)
    if status.level == DiagnosticStatus.ERROR:
        assert status.message and len(response.plan.poses) == 0
        OUTCOMES['service error'] += 1
        return
    OUTCOMES['service plan'] += 1
    assert len(response.plan.poses) > 0
    assert rig.client.wait_for_count('trajectories', seen + 1, 5.0)
    msg = rig.client.last('trajectories')
    q = [list(msg.points[i].positions) for i in (0, -1)]
    assert check_planned_trajectory(msg, ['shoulder', 'elbow'], q[0], q[1], NORMAL) == []


def test_the_node_is_alive_after_the_fuzzing(rig):
    # Valid and junk were mixed: both outcomes occurred often (unless run alone).
    if sum(OUTCOMES.values()):
        assert min(OUTCOMES.values()) >= 20, OUTCOMES
    response, status = rig.plan(hand(NORMAL, 'S2'), hand(NORMAL, 'T2'))
    assert status.level == DiagnosticStatus.OK and len(response.plan.poses) > 0
