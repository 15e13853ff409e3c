"""Message conversions and joint_trajectory_controller's acceptance rules."""

import dataclasses
import math

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rehab_traj_planner import plan_reach
from rehab_traj_planner.assist.assistance import robot_feedforward
from rehab_traj_planner.assist.simulation import Reference, simulate_trial
from rehab_traj_planner.model.patient import (FLEXOR_TIGHTNESS, NORMAL, PARAMETERS,
                                              patient_from_parameters)
from rehab_traj_planner.model.postures import POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.ros.conversions import (
    check_planned_trajectory, declare_patient_parameters, diagnostic_array, diagnostic_values,
    duration_msg, hand_path_to_path, joint_state_arrays, joint_trajectory_to_arrays,
    MessageCache, path_to_arrays, plan_to_joint_trajectory, stamp_nanoseconds,
    tracking_error_from_msg, tracking_report_to_msg, tracking_set_point_from_msg,
    trial_report_to_msg, validate_trajectory_msg)
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

pytestmark = pytest.mark.ros
JOINTS = ['shoulder', 'elbow']


@pytest.fixture(scope='module')
def plan():
    reach = ('S1', 'T3')
    return plan_reach(POSTURES['S1'], POSTURES['T3'], TABLE5_DURATIONS[reach], FLEXOR_TIGHTNESS)


def _trajectory(n=3, joints=JOINTS):
    msg = JointTrajectory()
    msg.joint_names = list(joints)
    for i in range(n):
        point = JointTrajectoryPoint()
        point.positions = [0.1 * i] * len(joints)
        point.velocities = [0.0] * len(joints)
        point.time_from_start = duration_msg(0.1 * i)
        msg.points.append(point)
    return msg


def stamps_ns(stamps):
    """Return the integer nanoseconds of builtin Duration/Time messages, written out here."""
    return [stamp.sec * 1_000_000_000 + stamp.nanosec for stamp in stamps]


def plan_ns(plan):
    """Return the plan's sample times rounded to integer nanoseconds."""
    return [round(float(t) * 1e9) for t in plan.t]


@pytest.fixture(scope='module')
def odd_plan():
    """Plan a 0.787 s reach at 100 Hz: the last sample is 7 ms after the one before it."""
    plan = plan_reach(POSTURES['S2'], POSTURES['T1'], 0.787, FLEXOR_TIGHTNESS, rate=100.0)
    assert plan.t[-1] == 0.787 and plan.t[-2] == 0.78
    return plan


def test_planned_trajectory_passes_the_controller_and_the_planner_rules(plan):
    effort = robot_feedforward(plan.tau, FLEXOR_TIGHTNESS)
    msg = plan_to_joint_trajectory(plan, JOINTS, effort, plan.start, plan.goal)
    assert validate_trajectory_msg(msg, JOINTS) == []
    assert check_planned_trajectory(msg, JOINTS, plan.start, plan.goal, FLEXOR_TIGHTNESS) == []
    assert stamp_nanoseconds(msg.header.stamp) == 0


@pytest.mark.parametrize('with_effort, cached', [(True, False), (False, False), (False, True)],
                         ids=['effort', 'no_effort', 'cache_of_a_longer_plan'])
def test_every_trajectory_point_is_the_plans_sample(plan, odd_plan, with_effort, cached):
    cache = None
    if cached:
        cache = MessageCache()
        plan_to_joint_trajectory(plan, JOINTS, np.ones((plan.t.size, 2)), cache=cache)
    effort = robot_feedforward(odd_plan.tau, FLEXOR_TIGHTNESS) if with_effort else None
    plan = odd_plan
    msg = plan_to_joint_trajectory(plan, JOINTS, effort, plan.start, plan.goal, cache=cache)
    assert len(msg.points) == plan.t.size
    assert stamps_ns(p.time_from_start for p in msg.points) == plan_ns(plan)
    assert stamps_ns([msg.points[-1].time_from_start]) == [787_000_000]
    for i, point in enumerate(msg.points):
        assert list(point.positions) == plan.q[i].tolist()
        assert list(point.velocities) == plan.qd[i].tolist()
        assert list(point.accelerations) == plan.qdd[i].tolist()
        assert list(point.effort) == (effort[i].tolist() if with_effort else [])
    assert list(msg.points[0].velocities) == [0.0, 0.0]
    assert list(msg.points[-1].velocities) == [0.0, 0.0]
    assert list(msg.points[-1].positions) == plan.goal.tolist()
    # Read back, the arrays are the plan's, times to the nanosecond.
    t, q, qd, qdd, eff = joint_trajectory_to_arrays(msg, JOINTS)
    assert [round(v * 1e9) for v in t] == plan_ns(plan)
    for got, want in ((q, plan.q), (qd, plan.qd), (qdd, plan.qdd), (eff, effort)):
        np.testing.assert_array_equal(got, want)


def test_the_ends_are_at_rest_even_when_the_samples_are_not(odd_plan):
    # The conversion promises rest at both ends itself, whatever the samples hold.
    moving = dataclasses.replace(odd_plan, qd=odd_plan.qd + 1e-3)
    msg = plan_to_joint_trajectory(moving, JOINTS, None)
    assert list(msg.points[0].velocities) == [0.0, 0.0]
    assert list(msg.points[-1].velocities) == [0.0, 0.0]
    assert list(msg.points[1].velocities) == moving.qd[1].tolist()
    assert validate_trajectory_msg(msg, JOINTS) == []
    # An explicit start and goal replace the end positions, exactly.
    start, goal = odd_plan.start + 1e-7, odd_plan.goal - 1e-7
    msg = plan_to_joint_trajectory(odd_plan, JOINTS, None, start, goal)
    assert list(msg.points[0].positions) == start.tolist()
    assert list(msg.points[-1].positions) == goal.tolist()


def test_without_effort_a_position_only_controller_accepts_it(plan):
    effort = robot_feedforward(plan.tau, FLEXOR_TIGHTNESS)
    with_effort = plan_to_joint_trajectory(plan, JOINTS, effort)
    assert validate_trajectory_msg(with_effort, JOINTS, effort_command_interface=False) == [
        'Trajectories with effort fields are only supported for controllers using the '
        "'effort' command interface."]
    msg = plan_to_joint_trajectory(plan, JOINTS, None)
    assert validate_trajectory_msg(msg, JOINTS, effort_command_interface=False) == []
    assert check_planned_trajectory(msg, JOINTS, plan.start, plan.goal, FLEXOR_TIGHTNESS,
                                    with_effort=False) == []


def test_message_cache_reuses_points_without_leaking_old_values(plan):
    cache = MessageCache()
    first = plan_to_joint_trajectory(plan, JOINTS, np.ones((plan.t.size, 2)), cache=cache)
    assert len(first.points[0].effort) == 2
    short = plan_reach(POSTURES['S2'], POSTURES['T1'], 0.6, FLEXOR_TIGHTNESS)
    second = plan_to_joint_trajectory(short, JOINTS, None, cache=cache)
    assert len(second.points) == short.t.size
    assert all(len(p.effort) == 0 for p in second.points)
    assert validate_trajectory_msg(second, JOINTS) == []
    path = hand_path_to_path(short.t, short.hand, 'shoulder', cache)
    assert len(path.poses) == short.t.size


@pytest.mark.parametrize('breakage, reason', [
    (lambda m: setattr(m, 'joint_names', ['shoulder']), "don't match the controller joints"),
    (lambda m: setattr(m, 'points', []), 'Empty trajectory received.'),
    (lambda m: setattr(m, 'joint_names', ['shoulder', 'wrist']),
     "Incoming joint wrist doesn't match the controller's joints."),
    (lambda m: setattr(m.points[-1], 'velocities', [0.0, 1e-3]),
     'Velocity of last trajectory point of joint elbow is not zero'),
    (lambda m: setattr(m.points[2], 'time_from_start', duration_msg(0.1)),
     'Time between points 1 and 2 is not strictly increasing'),
    (lambda m: setattr(m.points[1], 'positions', [0.1]),
     'Mismatch between joint_names size (2) and positions (1) at point #1.'),
    (lambda m: setattr(m.points[1], 'positions', []),
     'Mismatch between joint_names size (2) and positions (0) at point #1.'),
    (lambda m: setattr(m.points[0], 'velocities', [0.0, 0.0, 0.0]),
     'Mismatch between joint_names size (2) and velocities (3) at point #0.'),
    (lambda m: setattr(m.points[0], 'accelerations', [0.0]),
     'Mismatch between joint_names size (2) and accelerations (1) at point #0.'),
])
def test_controller_rejects_what_joint_trajectory_controller_rejects(breakage, reason):
    msg = _trajectory()
    assert validate_trajectory_msg(msg, JOINTS) == []
    breakage(msg)
    errors = validate_trajectory_msg(msg, JOINTS)
    assert len(errors) == 1 and reason in errors[0]


def test_controller_options_mirror_the_jazzy_parameters():
    msg = _trajectory(joints=['shoulder'])
    assert validate_trajectory_msg(msg, JOINTS, allow_partial_joints_goal=True) == []
    msg = _trajectory()
    msg.joint_names = []
    assert validate_trajectory_msg(msg, [], allow_partial_joints_goal=True) == [
        'Empty joint names on incoming trajectory.']
    msg = _trajectory()
    msg.points[-1].velocities = [0.5, 0.0]
    assert validate_trajectory_msg(msg, JOINTS,
                                   allow_nonzero_velocity_at_trajectory_end=True) == []
    msg = _trajectory()
    msg.header.stamp.sec = 100
    assert validate_trajectory_msg(msg, JOINTS, now_ns=200 * 10 ** 9) == [
        'Received trajectory with non-zero start time that ends in the past']
    assert validate_trajectory_msg(msg, JOINTS, now_ns=50 * 10 ** 9) == []
    msg = _trajectory()
    for point in msg.points:
        point.positions = []
    assert validate_trajectory_msg(msg, JOINTS, allow_integration_in_goal_trajectories=True) \
        == []
    msg.points[0].velocities = []
    assert validate_trajectory_msg(msg, JOINTS, allow_integration_in_goal_trajectories=True) \
        == ['The given trajectory has no position, velocity, or acceleration points.']


def test_planner_rules_catch_what_the_controller_would_let_through(plan):
    msg = plan_to_joint_trajectory(plan, JOINTS, robot_feedforward(plan.tau, NORMAL))
    msg.header.stamp.sec = 5
    msg.points[-1].positions = [float(plan.goal[0]) + 1e-6, float(plan.goal[1])]
    msg.points[-1].velocities = [0.0, 1e-9]       # within float epsilon for the controller
    errors = check_planned_trajectory(msg, JOINTS, plan.start, plan.goal, FLEXOR_TIGHTNESS)
    assert 'header.stamp is not zero' in errors
    assert any('is not the goal' in e for e in errors)
    assert 'last point velocities are not exactly 0.0' in errors
    narrow = patient_from_parameters({**FLEXOR_TIGHTNESS.parameters,
                                      'range_of_motion.upper': [1.7, 1.7]})
    msg = plan_to_joint_trajectory(plan, JOINTS, None)
    errors = check_planned_trajectory(msg, JOINTS, plan.start, plan.goal, narrow, False)
    assert 'positions leave the range of motion' in errors


def test_hand_path_has_one_pose_per_sample_stamped_from_the_start(odd_plan):
    plan = odd_plan
    path = hand_path_to_path(plan.t, plan.hand, 'shoulder')
    assert path.header.frame_id == 'shoulder'
    assert stamps_ns(p.header.stamp for p in path.poses) == plan_ns(plan)
    assert [[p.pose.position.x, p.pose.position.y] for p in path.poses] == plan.hand.tolist()
    t, hand = path_to_arrays(path)
    assert [round(v * 1e9) for v in t] == plan_ns(plan)
    np.testing.assert_array_equal(hand, plan.hand)
    assert all(p.header.frame_id == 'shoulder' for p in path.poses)
    assert all(p.pose.orientation.w == 1.0 and p.pose.position.z == 0.0 for p in path.poses)


def test_arrays_follow_the_requested_joint_order(plan):
    msg = plan_to_joint_trajectory(plan, ['elbow', 'shoulder'],
                                   np.zeros((plan.t.size, 2)))
    _, q, _, _, _ = joint_trajectory_to_arrays(msg, ['shoulder', 'elbow'])
    np.testing.assert_allclose(q[1:-1], plan.q[1:-1, ::-1])
    with pytest.raises(ValueError, match='do not include'):
        joint_trajectory_to_arrays(msg, ['shoulder', 'wrist'])


def test_trial_report_round_trip(plan):
    effort = robot_feedforward(plan.tau, FLEXOR_TIGHTNESS)
    report = simulate_trial(FLEXOR_TIGHTNESS, Reference(plan.t, plan.q, plan.qd, plan.qdd,
                                                        effort), settle_time=0.0)
    msg = trial_report_to_msg(report, JOINTS)
    t, error, applied = tracking_error_from_msg(msg, JOINTS)
    np.testing.assert_allclose(t, plan.t, atol=1e-9)
    np.testing.assert_allclose(error, report.error)
    np.testing.assert_allclose(applied, report.feedforward)
    # The report carries the planned positions it refers to: they name the reach.
    set_point = tracking_set_point_from_msg(msg, JOINTS)
    np.testing.assert_array_equal(set_point, plan.q)
    assert list(msg.points[0].accelerations) == [float(v) for v in plan.q[0]]
    bare = tracking_report_to_msg(plan.t, report.error, plan.q, JOINTS)
    assert all(len(p.velocities) == len(p.effort) == 0 for p in bare.points)
    np.testing.assert_array_equal(tracking_set_point_from_msg(bare, JOINTS), plan.q)
    old_style = trial_report_to_msg(report, JOINTS)
    for point in old_style.points:
        point.accelerations = []
    assert tracking_set_point_from_msg(old_style, JOINTS) is None


def test_diagnostics_and_joint_states():
    msg = diagnostic_array(duration_msg(1.0), 'x', 'hw', DiagnosticStatus.ERROR, 'why',
                           {'cost': 1.23456789, 'ok': True, 'deg': [1.0, 2.5], 'n': 3})
    status = msg.status[0]
    assert status.level == DiagnosticStatus.ERROR and status.message == 'why'
    assert diagnostic_values(status) == {'cost': '1.23456789', 'ok': 'true', 'deg': '1, 2.5',
                                         'n': '3'}
    state = JointState(name=['elbow', 'wrist', 'shoulder'], position=[1.0, 2.0, 3.0],
                       velocity=[0.1, 0.2, 0.3])
    q, qd = joint_state_arrays(state, JOINTS)
    np.testing.assert_allclose(q, [3.0, 1.0])
    np.testing.assert_allclose(qd, [0.3, 0.1])
    q, qd = joint_state_arrays(JointState(name=JOINTS, position=[0.5, 0.6]), JOINTS)
    assert qd is None
    with pytest.raises(ValueError, match="no joint 'elbow'"):
        joint_state_arrays(JointState(name=['shoulder'], position=[0.0]), JOINTS)
    assert stamp_nanoseconds(Duration(sec=2, nanosec=5)) == 2_000_000_005


def test_declared_patient_parameters_enforce_their_types_and_ranges(session):
    # What rclpy itself does with the descriptors, on a real node: a value out of a
    # declared range or of the wrong type never reaches the planner's own validation.
    node = Node('descriptor_test', context=session.context)
    try:
        declare_patient_parameters(node)
        for spec in PARAMETERS:
            assert node.describe_parameter(spec.name).description == spec.description
            own = node.get_parameter(spec.name)
            assert node.set_parameters([own])[0].successful, spec.name     # not read-only
            wrong = 'x' if spec.kind != 'string' else 1.0
            assert not node.set_parameters([Parameter(spec.name, value=wrong)])[0].successful
            if spec.kind == 'double':
                # rclpy accepts values within a relative 1e-6 of a bound.
                for bound, side in ((spec.minimum, -1.0), (spec.maximum, 1.0)):
                    value = bound + side * 1e-3 * max(1.0, abs(bound))
                    if math.isfinite(value):
                        result = node.set_parameters([Parameter(spec.name, value=value)])[0]
                        assert not result.successful, (spec.name, value)
    finally:
        node.destroy_node()
