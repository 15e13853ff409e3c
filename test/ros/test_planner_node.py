"""The planner node, launch-free: each test has its own rclpy Context and executor threads."""

import itertools
import math
import os
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rehab_traj_planner import plan_reach
from rehab_traj_planner.assist.assistance import robot_feedforward
from rehab_traj_planner.model.goals import hand_to_posture
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import (FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters,
                                              read_parameter_file)
from rehab_traj_planner.model.postures import (default_duration, PAPER_REACHES, POSTURES,
                                               TABLE5_DURATIONS)
from rehab_traj_planner.planning import sample_times
from rehab_traj_planner.ros.cli import patient_file
from rehab_traj_planner.ros.conversions import (check_planned_trajectory, diagnostic_values,
                                                joint_trajectory_to_arrays, path_to_arrays,
                                                stamp_nanoseconds, tracking_report_to_msg,
                                                validate_trajectory_msg)
from rehab_traj_planner.ros.harness import (as_overrides, finish_process, PlannerClient,
                                            RosSession, session_domain_id, wait_until)
from rehab_traj_planner.ros.planner_node import PlannerNode
from sensor_msgs.msg import JointState
import yaml

pytestmark = pytest.mark.ros
JOINTS = ['shoulder', 'elbow']
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_names = itertools.count()


def hand(patient, posture):
    """Hand position (m) of a paper posture for a patient's arm."""
    return tuple(forward_kinematics(patient.arm, np.array(POSTURES[posture])))


class Rig:
    """A planner node and a client node, each spinning in its own thread."""

    def __init__(self, session, overrides=None, executor=None, namespace=None):
        self.namespace = f'/test_{os.getpid()}_{next(_names)}' if namespace is None \
            else namespace
        self.planner = session.spin(PlannerNode(
            context=session.context, namespace=self.namespace,
            parameter_overrides=as_overrides(overrides or {})), executor)
        self.client = session.spin(PlannerClient(session.context, namespace=self.namespace))
        assert self.client.plan_client.wait_for_service(timeout_sec=10.0)
        assert wait_until(lambda: self.planner.count_subscribers('~/joint_trajectory')
                          and self.planner.count_subscribers('/diagnostics')
                          and self.planner.count_subscribers('~/hand_path'), 10.0)

    def plan(self, start, goal, **kwargs):
        """Call ~/plan; returns (response, the diagnostic status of this request)."""
        count = self.client.count('plan_status')
        response = self.client.plan(start, goal, **kwargs)
        assert self.client.wait_for_count('plan_status', count + 1, 5.0)
        return response, self.client.last('plan_status')

    def quiet(self, names=('trajectories', 'paths', 'plan_status'), wait=0.15):
        """Count what was published, after waiting for stragglers."""
        time.sleep(wait)
        return {name: self.client.count(name) for name in names}

    def trial(self, start, goal, duration=None):
        """Plan a paper reach; returns (status, the published JointTrajectory)."""
        seen = self.client.count('trajectories')
        _, status = self.plan(hand(self.planner.patient, start),
                              hand(self.planner.patient, goal), duration=duration)
        assert status.level != DiagnosticStatus.ERROR, status.message
        assert self.client.wait_for_count('trajectories', seen + 1, 5.0)
        return status, self.client.last('trajectories')

    def trials(self, start, goal, duration=None):
        """Return how many tracking reports a paper reach has learned from."""
        if duration is None:
            duration = TABLE5_DURATIONS[start, goal]
        return self.planner.adaptation_trials(POSTURES[start], POSTURES[goal], duration)


def report_of(trajectory, error=0.05):
    """Return the tracking report of a trajectory tracked with a constant error (rad)."""
    t, q, _, _, _ = joint_trajectory_to_arrays(trajectory, JOINTS)
    return tracking_report_to_msg(t, np.full(q.shape, error), q, JOINTS)


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_round_trip_of_all_nine_paper_reaches(session, patient):
    rig = Rig(session, read_parameter_file(patient_file(patient.name)))
    for start, goal in PAPER_REACHES:
        seen = rig.client.count('trajectories')
        response, status = rig.plan(hand(patient, start), hand(patient, goal))
        values = diagnostic_values(status)
        assert status.level == DiagnosticStatus.OK, status.message
        expected = plan_reach(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[start, goal],
                              patient)
        # The response: the hand path, one pose per sample, stamped from the start.
        expected_ns = [round(float(v) * 1e9) for v in expected.t]
        _, path = path_to_arrays(response.plan)
        assert response.plan.header.frame_id == 'shoulder'
        assert [stamp_nanoseconds(p.header.stamp) for p in response.plan.poses] == expected_ns
        np.testing.assert_allclose(path, expected.hand, atol=1e-9)
        # The diagnostics: cost, solve time, iterations, duration, peak speed, assistance.
        assert float(values['cost']) == pytest.approx(expected.cost, rel=1e-6)
        assert float(values['duration']) == TABLE5_DURATIONS[start, goal]
        assert int(values['iterations']) >= 1 and float(values['solve_time']) > 0.0
        assert float(values['peak_speed']) == pytest.approx(expected.metrics.peak_speed,
                                                            rel=1e-6)
        effort = robot_feedforward(expected.tau, patient)
        assert float(values['max_assist_torque']) == pytest.approx(np.max(np.abs(effort)),
                                                                   abs=1e-5)
        # The JointTrajectory passes the controller's and the planner's rules.
        assert rig.client.wait_for_count('trajectories', seen + 1, 5.0)
        msg = rig.client.last('trajectories')
        assert validate_trajectory_msg(msg, JOINTS) == []
        # Exactly the postures of the requested hand points (IK, elbow up).
        q_start = hand_to_posture(patient.arm, hand(patient, start), 'start')
        q_goal = hand_to_posture(patient.arm, hand(patient, goal), 'goal')
        np.testing.assert_allclose(q_goal, POSTURES[goal], atol=1e-12)
        assert check_planned_trajectory(msg, JOINTS, q_start, q_goal, patient) == []
        assert [stamp_nanoseconds(p.time_from_start) for p in msg.points] == expected_ns
        _, q, qd, qdd, eff = joint_trajectory_to_arrays(msg, JOINTS)
        np.testing.assert_allclose(q, expected.q, atol=1e-9)
        np.testing.assert_allclose(qd, expected.qd, atol=1e-8)
        np.testing.assert_allclose(qdd, expected.qdd, atol=1e-6)
        np.testing.assert_allclose(eff, effort, atol=1e-9)
        assert list(msg.points[-1].velocities) == [0.0, 0.0]
        assert float(values['unmet_torque']) == 0.0
    assert rig.client.count('paths') >= 1
    assert rig.quiet()['plan_status'] == len(PAPER_REACHES)     # one status per request


def test_output_effort_false_suits_a_position_only_controller(session):
    rig = Rig(session, {**FLEXOR_TIGHTNESS.parameters, 'output_effort': False})
    response, status = rig.plan(hand(FLEXOR_TIGHTNESS, 'S3'), hand(FLEXOR_TIGHTNESS, 'T3'))
    assert status.level == DiagnosticStatus.OK
    assert rig.client.wait_for_count('trajectories', 1)
    msg = rig.client.last('trajectories')
    assert all(len(p.effort) == 0 for p in msg.points)
    assert validate_trajectory_msg(msg, JOINTS, effort_command_interface=False) == []
    assert float(diagnostic_values(status)['max_assist_torque']) > 1.0


def test_failures_are_reported_publish_nothing_and_the_node_keeps_serving(session):
    rig = Rig(session, {'range_of_motion.upper': [math.radians(120.0),
                                                  math.radians(120.0)]})
    good = (hand(NORMAL, 'S2'), hand(NORMAL, 'T2'))
    arm = NORMAL.arm
    elbow_140 = tuple(forward_kinematics(arm, np.radians([20.0, 140.0])))
    bad = [
        ({'start': good[0], 'goal': (0.90, 0.10)},
         'goal (0.90, 0.10) m is out of reach: 0.906 m > 0.717 m'),
        ({'start': good[0], 'goal': elbow_140},
         "elbow 140 deg is outside this patient's range 0..120 deg"),
        ({'start': (0.0, 0.0), 'goal': good[1]}, 'start (0.00, 0.00) m is out of reach'),
        ({'start': good[0], 'goal': good[1], 'frame_id': 'map'},
         "start is in frame 'map', but this planner plans in 'shoulder'"),
        ({'start': None, 'goal': good[1]}, 'no joint_states received yet'),
        ({'start': good[0], 'goal': good[1], 'duration': 60.0}, 'duration must be between'),
        ({'start': good[0], 'goal': (math.nan, 0.3)}, 'goal must be a finite hand position'),
        ({'start': good[0], 'goal': good[0]}, 'nothing to plan'),
        ({'start': good[0], 'goal': (0.9, 0.1), 'tolerance': -1.0}, 'tolerance must be'),
    ]
    for kwargs, reason in bad:
        before = rig.quiet()
        response, status = rig.plan(**kwargs)
        assert status.level == DiagnosticStatus.ERROR
        assert reason in status.message, (reason, status.message)
        assert diagnostic_values(status)['reason'] == status.message
        assert len(response.plan.poses) == 0
        after = rig.quiet()
        assert after['trajectories'] == before['trajectories']
        assert after['paths'] == before['paths']
        assert after['plan_status'] == before['plan_status'] + 1
    response, status = rig.plan(*good)
    assert status.level == DiagnosticStatus.OK and len(response.plan.poses) > 0
    assert rig.client.wait_for_count('trajectories', 1)


def test_tolerance_moves_an_unreachable_goal_into_reach(session):
    rig = Rig(session)
    start = hand(NORMAL, 'S2')
    goal = (0.0, 0.72)                      # 3 mm beyond the 0.717 m reach
    _, status = rig.plan(start, goal)
    assert status.level == DiagnosticStatus.ERROR and 'out of reach' in status.message
    _, status = rig.plan(start, goal, tolerance=0.001)
    assert status.level == DiagnosticStatus.ERROR
    assert 'the nearest point this patient can reach is 3 mm away' in status.message
    response, status = rig.plan(start, goal, tolerance=0.01)
    assert status.level == DiagnosticStatus.OK
    moved = float(diagnostic_values(status)['goal_moved'])
    assert moved == pytest.approx(0.72 - NORMAL.arm.reach, abs=1e-4)
    end = path_to_arrays(response.plan)[1][-1]
    assert np.linalg.norm(end - goal) == pytest.approx(moved, abs=1e-6)


def test_duration_comes_from_the_stamps_or_the_defaults(session):
    rig = Rig(session, {'max_excursion': 0.0})   # S1-T3 in 0.8 s bends the elbow 33 deg past
    s1, t3 = hand(NORMAL, 'S1'), hand(NORMAL, 'T3')
    response, status = rig.plan(s1, t3, duration=1.25)
    assert float(diagnostic_values(status)['duration']) == 1.25
    assert path_to_arrays(response.plan)[0][-1] == pytest.approx(1.25)
    _, status = rig.plan(s1, t3)
    assert float(diagnostic_values(status)['duration']) == TABLE5_DURATIONS['S1', 'T3']
    other = tuple(forward_kinematics(NORMAL.arm, np.radians([40.0, 60.0])))
    _, status = rig.plan(s1, other)
    expected = default_duration(POSTURES['S1'], np.radians([40.0, 60.0]), NORMAL.arm)
    assert float(diagnostic_values(status)['duration']) == pytest.approx(expected, abs=1e-6)
    assert rig.planner.set_parameters([Parameter('default_duration', value=0.8)])[0].successful
    _, status = rig.plan(s1, t3)
    assert float(diagnostic_values(status)['duration']) == 0.8
    response, status = rig.plan(s1, t3, duration=1.0)      # stamps still win
    assert float(diagnostic_values(status)['duration']) == 1.0


def _remote_set(client, node_name, values):
    remote = AsyncParameterClient(client, node_name)
    assert remote.wait_for_services(timeout_sec=10.0)
    future = remote.set_parameters_atomically(as_overrides(values))
    assert wait_until(future.done, 10.0)
    return future.result().result


def test_a_parameter_change_alters_the_next_plan_and_bad_values_are_rejected(session):
    rig = Rig(session)
    s1, t3 = hand(NORMAL, 'S1'), hand(NORMAL, 'T3')
    _, status = rig.plan(s1, t3)
    normal_cost = float(diagnostic_values(status)['cost'])
    # The therapist loads the tight profile through the parameter services.
    tight = read_parameter_file(patient_file('flexor_tightness'))
    result = _remote_set(rig.client, f'{rig.namespace}/rehab_traj_planner', tight)
    assert result.successful, result.reason
    _, status = rig.plan(s1, t3)
    tight_cost = float(diagnostic_values(status)['cost'])
    assert diagnostic_values(status)['patient'] == 'flexor_tightness'
    assert tight_cost == pytest.approx(plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9,
                                                  FLEXOR_TIGHTNESS).cost, rel=1e-6)
    assert abs(tight_cost - normal_cost) > 1.0
    invalid = [
        ({'muscles.l0_scale': [0.9, 1.0, 0.9]}, 'must have 6 entries'),
        ({'arm.mass': [2.0, -1.0]}, 'arm.mass[1] = -1 is out of range'),
        ({'muscles.l0_scale': [0.0, 1.0, 0.9, 1.0, 0.9, 1.0]}, 'muscles.l0_scale[0] = 0'),
        ({'arm.length': [0.3, math.nan]}, 'must be finite'),
        ({'range_of_motion.lower': [0.5, 0.0], 'range_of_motion.upper': [0.4, 2.0]},
         'shoulder lower'),
        ({'assistance.forgetting_factor': 1.0}, 'forgetting_factor must be < 1'),
        ({'assistance.voluntary_capacity': [1.0, 2.0, 3.0]}, 'must have 2 entries'),
        ({'muscles.enabled': [True, False]}, 'must have 6 entries'),
        ({'solver': 'newton'}, 'solver must be one of'),
    ]
    for values, reason in invalid:
        result = _remote_set(rig.client, f'{rig.namespace}/rehab_traj_planner', values)
        assert not result.successful
        assert reason in result.reason and 'previous profile stays in force' in result.reason
        assert rig.planner.patient.name == 'flexor_tightness'
        assert rig.planner.patient.l0_scale == FLEXOR_TIGHTNESS.l0_scale
    # A range the descriptor itself rejects, and a read-only parameter.
    result = rig.planner.set_parameters([Parameter('assistance.level', value=1.5)])[0]
    assert not result.successful
    result = rig.planner.set_parameters([Parameter('frame_id', value='world')])[0]
    assert not result.successful and 'read-only' in result.reason
    _, status = rig.plan(s1, t3)
    assert float(diagnostic_values(status)['cost']) == pytest.approx(tight_cost, rel=1e-9)
    # Assistance parameters change the published effort of the next plan.
    assert rig.planner.set_parameters([Parameter('assistance.level', value=0.5)])[0].successful
    _, status = rig.plan(s1, t3)
    full = robot_feedforward(plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9,
                                        FLEXOR_TIGHTNESS).tau, FLEXOR_TIGHTNESS)
    assert float(diagnostic_values(status)['max_assist_torque']) == pytest.approx(
        0.5 * np.max(np.abs(full)), abs=1e-5)


def test_the_clinical_limits_are_live_parameters_and_the_detour_is_diagnosed(session):
    rig = Rig(session)
    node = f'{rig.namespace}/rehab_traj_planner'
    s1, t3 = hand(NORMAL, 'S1'), hand(NORMAL, 'T3')
    _, status = rig.plan(s1, t3)
    values = diagnostic_values(status)
    expected = plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, NORMAL).detour
    assert [float(v) for v in values['max_overshoot'].split(', ')] == pytest.approx(
        expected.max_overshoot, abs=1e-6)
    assert float(values['path_length_ratio']) == pytest.approx(expected.path_length_ratio,
                                                               rel=1e-6)
    assert float(values['dwell_fraction']) == pytest.approx(expected.dwell_fraction, abs=1e-6)
    # A corridor no path can keep on S1-T3 is refused with the reason; nothing is published.
    assert _remote_set(rig.client, node, {'hand_corridor': 0.02}).successful
    before = rig.quiet()
    response, status = rig.plan(s1, t3)
    assert status.level == DiagnosticStatus.ERROR
    assert 'hand_corridor of 20 mm' in status.message and 'from the shoulder' in status.message
    assert rig.quiet()['trajectories'] == before['trajectories'] and not response.plan.poses
    # Zero end accelerations: the next plan is that of the changed profile.
    result = _remote_set(rig.client, node, {'hand_corridor': 0.0,
                                            'boundary_acceleration': 'zero'})
    assert result.successful, result.reason
    _, status = rig.plan(s1, t3)
    smooth = patient_from_parameters({'boundary_acceleration': 'zero'})
    assert float(diagnostic_values(status)['cost']) == pytest.approx(
        plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, smooth).cost, rel=1e-6)
    # Bad values are rejected with the reason; the profile in force stays.
    result = _remote_set(rig.client, node, {'boundary_acceleration': 'smooth'})
    assert not result.successful and 'must be one of free, zero' in result.reason
    assert not rig.planner.set_parameters([Parameter('max_excursion', value=-0.1)])[0].successful
    patient = rig.planner.patient
    assert patient.boundary_acceleration == 'zero' and patient.hand_corridor == 0.0
    assert patient.max_excursion == pytest.approx(math.radians(30.0))
    described = rig.planner.describe_parameter('boundary_acceleration')
    assert 'one of free, zero' in described.additional_constraints


def test_the_patient_files_load_with_params_file():
    # The patient files are keyed '/**', so they apply to every node they are given to
    # (the planner and the mock robot); here the planner in the root namespace.
    path = patient_file('flexor_tightness')
    with open(path, encoding='utf-8') as stream:
        assert list(yaml.safe_load(stream)) == ['/**']
    ros = RosSession(domain_id=session_domain_id(),
                     args=['test', '--ros-args', '--params-file', path])
    try:
        rig = Rig(ros, namespace='')
        assert rig.planner.patient.name == 'flexor_tightness'
        assert rig.planner.patient.muscles_enabled == FLEXOR_TIGHTNESS.muscles_enabled
        _, status = rig.plan(hand(FLEXOR_TIGHTNESS, 'S2'), hand(FLEXOR_TIGHTNESS, 'T2'))
        assert diagnostic_values(status)['patient'] == 'flexor_tightness'
    finally:
        ros.close()


def test_the_planner_parameter_file_names_every_parameter_and_starts_a_node():
    from rehab_traj_planner.ros.identification import IDENTIFY_PARAMETERS
    from rehab_traj_planner.ros.planner_node import NODE_PARAMETERS
    path = os.path.join(REPO, 'config', 'planner.yaml')
    assert sorted(read_parameter_file(path)) == sorted({**NODE_PARAMETERS,
                                                        **IDENTIFY_PARAMETERS})
    ros = RosSession(domain_id=session_domain_id(),
                     args=['test', '--ros-args', '--params-file', path])
    try:
        rig = Rig(ros, namespace='')
        _, status = rig.plan(hand(NORMAL, 'S2'), hand(NORMAL, 'T2'))
        assert status.level == DiagnosticStatus.OK, status.message
    finally:
        ros.close()


def test_an_invalid_initial_profile_stops_the_node_with_the_reason(session):
    with pytest.raises(ValueError, match='shoulder lower'):
        PlannerNode(context=session.context, namespace='/bad_profile',
                    parameter_overrides=as_overrides({'range_of_motion.lower': [1.0, 0.0],
                                                      'range_of_motion.upper': [0.5, 2.0]}))


def test_start_from_the_latest_joint_state_matched_by_name(session):
    rig = Rig(session)
    publisher = rig.client.create_publisher(JointState, 'joint_states', 10)
    assert wait_until(lambda: publisher.get_subscription_count() > 0, 10.0)
    q0 = np.radians([70.0, 80.0])
    state = JointState(name=['wrist', 'elbow', 'shoulder'],
                       position=[0.3, float(q0[1]), float(q0[0])], velocity=[0.0, 0.0, 0.0])
    publisher.publish(state)
    wait_until(lambda: rig.planner.latest_joint_state() is not None, 5.0)
    goal = hand(NORMAL, 'T2')
    seen = rig.client.count('trajectories')
    response, status = rig.plan(None, goal)
    assert status.level == DiagnosticStatus.OK, status.message
    assert diagnostic_values(status)['start_from'] == 'joint_states'
    assert rig.client.wait_for_count('trajectories', seen + 1)
    first = rig.client.last('trajectories').points[0]
    assert list(first.positions) == [float(q0[0]), float(q0[1])]
    np.testing.assert_allclose(path_to_arrays(response.plan)[1][0],
                               forward_kinematics(NORMAL.arm, q0), atol=1e-12)
    # A moving arm is no start for a rest-to-rest reach.
    state.velocity = [0.0, 0.5, 0.0]
    publisher.publish(state)
    wait_until(lambda: list(rig.planner.latest_joint_state().velocity)[1] == 0.5, 5.0)
    _, status = rig.plan(None, goal)
    assert status.level == DiagnosticStatus.ERROR and 'the arm is moving' in status.message
    state.name = ['shoulder', 'knee']
    state.position, state.velocity = [0.1, 0.2], []
    publisher.publish(state)
    wait_until(lambda: 'knee' in rig.planner.latest_joint_state().name, 5.0)
    _, status = rig.plan(None, goal)
    assert "joint_states has no joint 'elbow'" in status.message


def test_a_plan_in_flight_uses_one_consistent_profile(session):
    from rclpy.executors import MultiThreadedExecutor
    rig = Rig(session, executor=MultiThreadedExecutor(num_threads=3, context=session.context))
    s1, t3 = hand(NORMAL, 'S1'), hand(NORMAL, 'T3')
    costs = {p.name: plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, p).cost
             for p in (NORMAL, FLEXOR_TIGHTNESS)}
    profiles = [NORMAL.parameters, FLEXOR_TIGHTNESS.parameters]
    stop = threading.Event()

    def switch():
        for k in itertools.count():
            if stop.is_set():
                return
            rig.planner.set_parameters_atomically(as_overrides(profiles[k % 2]))
            time.sleep(0.001)
    thread = threading.Thread(target=switch)
    thread.start()
    try:
        seen = set()
        for _ in range(30):
            _, status = rig.plan(s1, t3)
            values = diagnostic_values(status)
            assert status.level == DiagnosticStatus.OK, status.message
            seen.add(values['patient'])
            assert float(values['cost']) == pytest.approx(costs[values['patient']], rel=1e-6)
    finally:
        stop.set()
        thread.join()
    assert seen == {'normal', 'flexor_tightness'}


def test_the_planner_runs_as_its_own_process(tmp_path):
    domain = session_domain_id(50)          # a domain of its own, so the root namespace
    namespace = ''
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    log = open(tmp_path / 'planner.log', 'w+')
    process = subprocess.Popen(
        [sys.executable, '-m', 'rehab_traj_planner', 'serve', '--ros-args', '--params-file',
         patient_file('flexor_tightness')],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    ros = RosSession(domain_id=domain)
    try:
        client = ros.spin(PlannerClient(ros.context, namespace=namespace))
        assert client.plan_client.wait_for_service(timeout_sec=30.0), 'no service'
        response = None
        for _ in range(50):     # until discovery has matched the diagnostics topic too
            response = client.plan(hand(FLEXOR_TIGHTNESS, 'S1'), hand(FLEXOR_TIGHTNESS, 'T3'))
            if client.wait_for_count('plan_status', 1, 0.2):
                break
        assert len(response.plan.poses) == 91
        status = client.last('plan_status')
        assert status.level == DiagnosticStatus.OK
        assert diagnostic_values(status)['patient'] == 'flexor_tightness'
        response = client.plan(hand(FLEXOR_TIGHTNESS, 'S1'), (0.9, 0.1))
        assert len(response.plan.poses) == 0
        response = client.plan(hand(FLEXOR_TIGHTNESS, 'S2'), hand(FLEXOR_TIGHTNESS, 'T2'))
        assert len(response.plan.poses) == 73
        assert stamp_nanoseconds(response.plan.poses[-1].header.stamp) == 720_000_000
    finally:
        ros.close()
        code, output = finish_process(process, log)
    assert code == 0, output
    assert 'plan request failed: goal (0.90, 0.10) m is out of reach' in output


def test_unmet_torque_is_published_with_a_warning(session):
    limited = {**FLEXOR_TIGHTNESS.parameters, 'assistance.max_robot_torque': [2.0, 2.0]}
    rig = Rig(session, limited)
    status, msg = rig.trial('S3', 'T3')
    values = diagnostic_values(status)
    # Published, but the clinician's engineer is told the robot cannot cover the need.
    patient = patient_from_parameters(limited)
    start, goal = (hand_to_posture(patient.arm, hand(patient, p)) for p in ('S3', 'T3'))
    # At level 1 the patient gives up to the capacity c and the robot up to 2 N m more:
    # max |tau| - c - 2 N m is left unmet.
    tau = plan_reach(start, goal, TABLE5_DURATIONS['S3', 'T3'], patient).tau
    unmet = np.max(np.abs(tau), axis=0) - patient.voluntary_capacity - 2.0
    assert status.level == DiagnosticStatus.WARN
    assert status.message.startswith(
        f'the robot cannot supply {unmet[0]:.1f} N m of the shoulder torque this reach needs '
        '(limit 2.0 N m): give the reach more time or raise assistance.max_robot_torque')
    assert float(values['unmet_torque']) == pytest.approx(unmet[0], abs=1e-6)
    assert float(values['unmet_torque_shoulder']) == pytest.approx(unmet[0], abs=1e-6)
    assert float(values['unmet_torque_elbow']) == pytest.approx(unmet[1], abs=1e-6)
    assert validate_trajectory_msg(msg, JOINTS) == []
    assert check_planned_trajectory(msg, JOINTS, start, goal, patient) == []
    assert float(values['max_assist_torque']) == pytest.approx(2.0)
    # The robot's limit is enough for another reach: OK, nothing unmet.
    status, _ = rig.trial('S1', 'T1')
    assert status.level == DiagnosticStatus.OK
    assert float(diagnostic_values(status)['unmet_torque']) == 0.0


def test_assistance_level_zero_switches_the_assistance_off_even_after_learning(session):
    rig = Rig(session, {**FLEXOR_TIGHTNESS.parameters, 'assistance.level': 0.0})
    _, msg = rig.trial('S1', 'T3')
    rig.planner._on_tracking_error(report_of(msg, 0.1))
    assert rig.trials('S1', 'T3') == 1
    status, msg = rig.trial('S1', 'T3')
    values = diagnostic_values(status)
    assert int(values['adaptation_trial']) == 1
    assert float(values['max_assist_torque']) == 0.0
    assert all(list(p.effort) == [0.0, 0.0] for p in msg.points)
    # Level 0 leaves the patient's whole deficit unmet, and says so.
    assert status.level == DiagnosticStatus.WARN
    assert status.message.startswith('with assistance.level 0 nobody supplies')


def test_a_change_that_alters_the_torque_or_assistance_forgets_what_was_learned(session):
    rig = Rig(session)
    keep = [('max_joint_velocity', [6.0, 6.0]), ('output_rate', 200.0),
            ('range_of_motion.upper', [2.0, 2.3]), ('patient_name', 'normal')]
    forget = [('arm.mass', [2.1, 1.9]), ('muscles.f0', [110.0] * 6),
              ('muscles.enabled', [True] + [False] * 5), ('assistance.adaptation_gain', 10.0),
              ('assistance.level', 0.8), ('arm.height', 1.8), ('max_excursion', 0.0),
              ('boundary_acceleration', 'zero'), ('patient_name', 'someone'),
              ('hand_corridor', 0.5)]
    for (name, value), forgets in [(k, False) for k in keep] + [(f, True) for f in forget]:
        _, msg = rig.trial('S1', 'T3')
        rig.planner._on_tracking_error(report_of(msg))
        assert rig.trials('S1', 'T3') >= 1
        assert rig.planner.set_parameters([Parameter(name, value=value)])[0].successful, name
        assert (rig.trials('S1', 'T3') == 0) == forgets, name


def test_a_report_trains_only_its_own_reach(session):
    rig = Rig(session, {'max_excursion': 0.0})   # S1-T3 in 0.8 s bends the elbow 33 deg past
    # Two reaches of the same duration are published before either is reported.
    _, first = rig.trial('S1', 'T3', duration=0.8)
    _, second = rig.trial('S2', 'T2', duration=0.8)
    rig.planner._on_tracking_error(report_of(first))        # the late report of the first
    assert rig.trials('S1', 'T3', 0.8) == 1 and rig.trials('S2', 'T2', 0.8) == 0
    rig.planner._on_tracking_error(report_of(first))        # a duplicate trains nothing
    assert rig.trials('S1', 'T3', 0.8) == 1
    rig.planner._on_tracking_error(report_of(second))
    assert rig.trials('S2', 'T2', 0.8) == 1
    # A report that does not say which reach it is of trains nothing.
    _, third = rig.trial('S2', 'T2', duration=0.8)
    bare = report_of(third)
    for point in bare.points:
        point.accelerations = []
    rig.planner._on_tracking_error(bare)
    assert rig.trials('S2', 'T2', 0.8) == 1
    # A report that comes back before publish() returns still finds its trial.
    publisher = rig.planner._trajectory_pub

    class Echo:
        def publish(self, msg):
            publisher.publish(msg)
            rig.planner._on_tracking_error(report_of(msg))
    rig.planner._trajectory_pub = Echo()
    try:
        rig.trial('S3', 'T1', duration=0.8)
    finally:
        rig.planner._trajectory_pub = publisher
    assert rig.trials('S3', 'T1', 0.8) == 1


def test_unusable_node_parameters_are_rejected(session):
    rig = Rig(session)
    invalid = [
        ([('solver', 'gradient'), ('cost', 'torque_change')], "solver 'gradient' implements"),
        ([('default_duration', 0.01)], 'default_duration = 0.01 s is too short'),
    ]
    for values, reason in invalid:
        result = rig.planner.set_parameters_atomically(
            [Parameter(name, value=value) for name, value in values])
        assert not result.successful and reason in result.reason, result.reason
    assert rig.planner.set_parameters([Parameter('cost', value='torque_change')])[0].successful
    result = rig.planner.set_parameters([Parameter('solver', value='gradient')])[0]
    assert not result.successful and "solver 'gradient' implements" in result.reason
    assert rig.planner.settings.solver == 'fast'
    # Gradient with the closed-form jerk cost is usable, and so are 0 and 0.05 s.
    assert all(r.successful for r in rig.planner.set_parameters(
        [Parameter('cost', value='jerk'), Parameter('solver', value='gradient'),
         Parameter('default_duration', value=0.05), Parameter('default_duration', value=0.0)]))
    # Samples sparser than 20 Hz are refused.
    assert not rig.planner.set_parameters([Parameter('output_rate', value=10.0)])[0].successful
    assert rig.planner.set_parameters([Parameter('output_rate', value=20.0)])[0].successful
    _, status = rig.plan(hand(NORMAL, 'S2'), hand(NORMAL, 'T2'))
    assert status.level == DiagnosticStatus.OK, status.message
    assert diagnostic_values(status)['cost_function'] == 'jerk'
    assert int(diagnostic_values(status)['samples']) == sample_times(0.72, 20.0).size
    # The same values refuse to start the node, with the reason.
    invalid.append(([('output_rate', 10.0)], 'output_rate out of range Min: 20.0'))
    for values, reason in invalid:
        with pytest.raises(ValueError, match=reason):
            PlannerNode(context=session.context, namespace='/bad_settings',
                        parameter_overrides=as_overrides(dict(values)))


def test_a_trajectory_the_controller_would_reject_is_never_published(session, monkeypatch):
    import rehab_traj_planner.ros.planner_node as planner_node
    build = planner_node.plan_to_joint_trajectory

    def moving_at_the_end(*args, **kwargs):
        msg = build(*args, **kwargs)
        msg.points[-1].velocities = [0.0, 0.01]
        return msg
    rig = Rig(session)
    monkeypatch.setattr(planner_node, 'plan_to_joint_trajectory', moving_at_the_end)
    before = rig.quiet()
    response, status = rig.plan(hand(NORMAL, 'S1'), hand(NORMAL, 'T3'))
    assert status.level == DiagnosticStatus.ERROR
    assert status.message.startswith('refusing to publish: joint_trajectory_controller would '
                                     'reject the trajectory: Velocity of last trajectory point')
    assert len(response.plan.poses) == 0
    after = rig.quiet()
    assert after['trajectories'] == before['trajectories']
    assert after['paths'] == before['paths']
