"""
The bad-input matrix: each row for the service and for the API/CLI alike.

Each bad input gets a clear error, nothing is published, and the node keeps
serving (its last good profile in force).
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rehab_traj_planner.cli import main as cli_main
from rehab_traj_planner.model.goals import resolve_goal
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import plan_reach, PlanningError
from rehab_traj_planner.ros.conversions import tracking_report_to_msg
from rehab_traj_planner.ros.harness import plan_request, RosSession, session_domain_id, wait_until
from sensor_msgs.msg import JointState
from test_planner_node import hand, report_of, Rig
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
ELBOW_UPPER = math.radians(120.0)
PATIENT = patient_from_parameters({**NORMAL.parameters, 'range_of_motion.upper': [
    NORMAL.rom_upper[0], ELBOW_UPPER]})
S2, T2 = hand(NORMAL, 'S2'), hand(NORMAL, 'T2')
ELBOW_140 = tuple(forward_kinematics(NORMAL.arm, np.radians([20.0, 140.0])))
NEAR = (0.05, 0.05)                       # 0.07 m < |L1 - L2| = 0.121 m


@pytest.fixture(scope='module')
def rig():
    """One planner (elbow range 0..120 deg) and client for every row of the matrix."""
    ros = RosSession(domain_id=session_domain_id(7))
    rig = Rig(ros, PATIENT.parameters)
    rig.publisher = rig.client.create_publisher(JointState, 'joint_states', 10)
    rig.reports = rig.client.create_publisher(JointTrajectory, 'tracking_error', 10)
    yield rig
    ros.close()


def expect_error(rig, request, reason):
    """Call ~/plan; assert ERROR with ``reason``, nothing published, the node still serving."""
    before = rig.quiet(wait=0.05)
    count = rig.client.count('plan_status')
    response = rig.client.call(rig.client.plan_client, request)
    assert rig.client.wait_for_count('plan_status', count + 1, 5.0)
    status = rig.client.last('plan_status')
    assert status.level == DiagnosticStatus.ERROR
    assert reason in status.message, (reason, status.message)
    assert len(response.plan.poses) == 0
    after = rig.quiet(wait=0.05)
    assert (after['trajectories'], after['paths']) == (before['trajectories'], before['paths'])
    response, status = rig.plan(S2, T2)
    assert status.level == DiagnosticStatus.OK and len(response.plan.poses) > 0


def request_with(start=S2, goal=T2, duration=None, tolerance=0.0, frame_id='shoulder',
                 **fields):
    """Build a GetPlan request, then set dotted ``fields`` (e.g. goal__pose__position__z)."""
    request = plan_request(start, goal, duration, tolerance, frame_id)
    for path, value in fields.items():
        *names, last = path.split('__')
        target = request
        for name in names:
            target = getattr(target, name)
        setattr(target, last, value)
    return request


def api_error(call, reason, error=(ValueError, PlanningError)):
    """Assert the API call raises a clear error with ``reason``."""
    with pytest.raises(error) as info:
        call()
    assert reason in str(info.value), (reason, str(info.value))


def cli_error(argv, reason, capsys):
    """Assert `python -m rehab_traj_planner plan ...` fails with ``reason`` on stderr."""
    assert cli_main(['plan'] + argv) != 0
    assert reason in capsys.readouterr().err


NAN, INF = math.nan, math.inf
POSE_FIELDS = ['goal__pose__position__x', 'goal__pose__position__y', 'goal__pose__position__z',
               'goal__pose__orientation__w', 'start__pose__position__x',
               'start__pose__orientation__z']


@pytest.mark.parametrize('field', POSE_FIELDS)
@pytest.mark.parametrize('value', [NAN, INF])
def test_non_finite_pose_fields(rig, field, value, capsys):
    what = field.split('__')[0]
    expect_error(rig, request_with(**{field: value}), f'{what} must be a finite hand position')
    api_error(lambda: resolve_goal(PATIENT, (value, 0.3)), 'finite hand position')
    api_error(lambda: plan_reach([value, 1.0], POSTURES['T2'], 0.7, PATIENT),
              'two finite joint angles')
    cli_error([f'{value},90', 'T2'], 'must be finite angles', capsys)


@pytest.mark.parametrize('tolerance', [NAN, INF, -0.01])
def test_non_finite_or_negative_tolerance(rig, tolerance):
    expect_error(rig, request_with(tolerance=tolerance), 'tolerance must be a distance >= 0 m')
    api_error(lambda: resolve_goal(PATIENT, T2, tolerance), 'tolerance must be a distance')


@pytest.mark.parametrize('goal, reason', [((0.90, 0.10), '0.906 m > 0.717 m'),
                                          (NEAR, '0.071 m < 0.121 m')])
def test_a_goal_outside_the_reachable_annulus(rig, goal, reason):
    expect_error(rig, request_with(goal=goal), f'is out of reach: {reason}')
    api_error(lambda: resolve_goal(PATIENT, goal), reason)


def test_a_posture_outside_the_patients_range(rig, capsys):
    reason = "elbow 140 deg is outside this patient's range 0..120 deg"
    expect_error(rig, request_with(goal=ELBOW_140), reason)
    expect_error(rig, request_with(start=ELBOW_140), reason)
    api_error(lambda: plan_reach(POSTURES['S2'], np.radians([20.0, 140.0]), 0.7, PATIENT),
              reason)
    cli_error(['S2', '20,140'], "elbow 140 deg is outside this patient's range 0..135 deg",
              capsys)


def test_start_equal_to_goal(rig, capsys):
    expect_error(rig, request_with(start=T2, goal=T2), 'nothing to plan')
    api_error(lambda: plan_reach(POSTURES['T2'], POSTURES['T2'], 0.7, PATIENT),
              'nothing to plan')
    cli_error(['T2', 'T2'], 'nothing to plan', capsys)


@pytest.mark.parametrize('duration', [0.01, 25.0])
def test_a_duration_out_of_range(rig, duration, capsys):
    expect_error(rig, request_with(duration=duration), 'duration must be between 0.05 and 20 s')
    api_error(lambda: plan_reach(POSTURES['S2'], POSTURES['T2'], duration, PATIENT),
              'duration must be between 0.05 and 20 s')
    cli_error(['S2', 'T2', '--duration', str(duration)], 'duration must be between', capsys)
    api_error(lambda: plan_reach(POSTURES['S2'], POSTURES['T2'], NAN, PATIENT),
              'duration must be between')


def test_a_duration_too_short_for_the_speed_limit_names_the_shortest(rig, capsys):
    # S2 -> T1 in 0.2 s needs more than 2 pi rad/s; the jerk cost is time-scalable, so the
    # shortest feasible duration the reason names is exact: planning at it succeeds.
    rig.planner.set_parameters([Parameter('cost', value='jerk')])
    try:
        expect_error(rig, request_with(hand(NORMAL, 'S2'), hand(NORMAL, 'T1'), 0.2),
                     'the shortest feasible duration is about')
    finally:
        rig.planner.set_parameters([Parameter('cost', value='torque')])
    with pytest.raises(PlanningError) as info:
        plan_reach(POSTURES['S2'], POSTURES['T1'], 0.2, PATIENT, cost='jerk')
    shortest = float(str(info.value).split('about ')[1].split(' s)')[0])
    assert 0.2 < shortest
    plan = plan_reach(POSTURES['S2'], POSTURES['T1'], shortest, PATIENT, cost='jerk')
    assert np.max(np.abs(plan.qd)) <= np.max(PATIENT.max_joint_velocity)
    api_error(lambda: plan_reach(POSTURES['S2'], POSTURES['T1'], shortest - 0.02, PATIENT,
                                 cost='jerk'), 'shortest feasible duration')
    cli_error(['S2', 'T1', '--duration', '0.2', '--cost', 'jerk'],
              'the shortest feasible duration is about', capsys)


@pytest.mark.parametrize('where', ['start', 'goal'])
def test_an_unknown_frame_id(rig, where):
    request = request_with()
    getattr(request, where).header.frame_id = 'map'
    expect_error(rig, request, f"{where} is in frame 'map', but this planner plans in "
                               "'shoulder'")


def _publish_state(rig, **fields):
    state = JointState(name=['shoulder', 'elbow'], position=list(POSTURES['S2']),
                       velocity=[0.0, 0.0])
    for name, value in fields.items():
        setattr(state, name, value)
    previous = rig.planner.latest_joint_state()
    rig.publisher.publish(state)
    assert wait_until(lambda: rig.planner.latest_joint_state() is not previous, 5.0)


def test_start_from_current_with_bad_joint_states(rig):
    from_current = request_with(start=None)
    if rig.planner.latest_joint_state() is None:
        expect_error(rig, from_current, 'no joint_states received yet')
    assert wait_until(lambda: rig.publisher.get_subscription_count() > 0, 10.0)
    rows = [({'position': [NAN, 1.0]}, "no valid position for 'shoulder'"),
            ({'velocity': [0.0, NAN]}, 'non-finite velocities'),
            ({'name': ['shoulder'], 'position': [1.0], 'velocity': []},
             "joint_states has no joint 'elbow'"),
            ({'name': ['upper_arm', 'forearm']}, "joint_states has no joint 'shoulder'")]
    for fields, reason in rows:
        _publish_state(rig, **fields)
        expect_error(rig, from_current, reason)
    rig.planner.set_parameters([Parameter('joint_state_timeout', value=0.05)])
    try:
        _publish_state(rig)
        time.sleep(0.1)
        expect_error(rig, from_current, 'older than joint_state_timeout 0.05 s')
    finally:
        rig.planner.set_parameters([Parameter('joint_state_timeout', value=0.5)])


def test_tracking_reports_malformed_non_finite_or_of_no_pending_reach(rig):
    assert wait_until(lambda: rig.reports.get_subscription_count() > 0, 10.0)
    _, trajectory = rig.trial('S2', 'T2', duration=0.8)
    good = report_of(trajectory)
    t = np.array([0.0, 0.4, 0.8])
    nan = report_of(trajectory)
    for point in nan.points:
        point.positions = [NAN, 0.0]
    short = report_of(trajectory)
    short.points = short.points[:1]
    other = tracking_report_to_msg(t, np.zeros((3, 2)), np.tile(POSTURES['S3'], (3, 1)),
                                   ['shoulder', 'elbow'])
    renamed = report_of(trajectory)
    renamed.joint_names = ['a', 'b']
    for msg in (nan, short, other, renamed, JointTrajectory()):
        rig.reports.publish(msg)
    time.sleep(0.3)
    assert rig.trials('S2', 'T2', 0.8) == 0           # none of them trained anything
    rig.reports.publish(good)
    assert wait_until(lambda: rig.trials('S2', 'T2', 0.8) == 1, 5.0)
    response, status = rig.plan(S2, T2)
    assert status.level == DiagnosticStatus.OK


@pytest.mark.parametrize('name, value, reason', [
    ('arm.mass', 'heavy', 'type'),                        # type
    ('arm.mass', [1.0, 2.0, 3.0], 'must have 2 entries'),  # length
    ('arm.mass', [1.8, -2.0], 'arm.mass[1] = -2 is out of range'),   # sign
    ('assistance.level', 2.0, 'out of range'),            # range (the descriptor's)
    ('range_of_motion.lower', [NAN, 0.0], 'must be finite'),
    ('planning_time_limit', -1.0, 'out of range'),
    ('joint_state_timeout', 0.0, 'out of range'),
])
def test_invalid_parameters_are_rejected_and_the_profile_kept(rig, name, value, reason):
    before = rig.planner.patient
    result = rig.planner.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert reason in result.reason or 'type' in result.reason, result.reason
    assert rig.planner.patient is before
    if name in NORMAL.parameters and reason != 'type':
        api_error(lambda: patient_from_parameters({**PATIENT.parameters, name: value}),
                  'out of range' if 'range' in reason else reason.split(' is')[0])
    response, status = rig.plan(S2, T2)
    assert status.level == DiagnosticStatus.OK
