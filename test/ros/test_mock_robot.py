"""The mock robot closing the loop with the planner, launch-free."""

import itertools
import os
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, read_parameter_file
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.ros.cli import patient_file
from rehab_traj_planner.ros.conversions import (diagnostic_values, joint_trajectory_to_arrays,
                                                stamp_nanoseconds, tracking_error_from_msg)
from rehab_traj_planner.ros.harness import (as_overrides, PlannerClient, RosSession,
                                            session_domain_id, set_parameters, stop_process,
                                            wait_until)
from rehab_traj_planner.ros.mock_robot_node import MockRobotNode
from rehab_traj_planner.ros.planner_node import PlannerNode
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros
JOINTS = ('shoulder', 'elbow')
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_names = itertools.count()


class Loop:
    """Planner, mock robot and client nodes in one Context, each in its own thread."""

    def __init__(self, session, patient=NORMAL, robot=None):
        self.namespace = f'/loop_{os.getpid()}_{next(_names)}'
        context = session.context
        self.patient = patient
        # No planning_time_limit: the simulated robot shares the process (and its GIL).
        self.planner = session.spin(PlannerNode(
            context=context, namespace=self.namespace,
            parameter_overrides=as_overrides({**patient.parameters,
                                              'planning_time_limit': 0.0})))
        robot_values = {**patient.parameters, 'real_time_factor': 0.0, **(robot or {})}
        self.robot = session.spin(MockRobotNode(
            context=context, namespace=self.namespace,
            parameter_overrides=as_overrides(robot_values)))
        self.client = session.spin(PlannerClient(context, namespace=self.namespace))
        assert self.client.plan_client.wait_for_service(timeout_sec=10.0)
        assert wait_until(lambda: self.robot.count_publishers(
            'rehab_traj_planner/joint_trajectory') and self.planner.count_subscribers(
            'tracking_error') and self.planner.count_subscribers('/diagnostics')
            and self.robot.count_subscribers('tracking_error') >= 2, 10.0)

    def hand(self, posture):
        """Hand point (m) of a paper posture."""
        return tuple(forward_kinematics(self.patient.arm, np.array(POSTURES[posture])))

    def place(self, posture):
        """Put the simulated arm at rest at a paper posture."""
        q = [float(v) for v in POSTURES[posture]]
        assert all(r.successful for r in set_parameters(self.robot, {'initial_position': q}))
        assert self.client.reset_robot().success

    def trajectory_publisher(self):
        """Return a publisher of our own trajectories to the robot, once it listens."""
        publisher = self.client.create_publisher(JointTrajectory,
                                                 'rehab_traj_planner/joint_trajectory', 10)
        assert wait_until(lambda: publisher.get_subscription_count() >= 1, 10.0)
        return publisher

    def trial(self, start, goal, timeout=30.0):
        """Place the arm at start, plan start -> goal, wait for the trial report."""
        self.place(start)
        counts = {k: self.client.count(k) for k in ('reports', 'plan_status', 'trial_status')}
        response = self.client.plan(self.hand(start), self.hand(goal))
        assert len(response.plan.poses) > 0
        for name in counts:
            assert self.client.wait_for_count(name, counts[name] + 1, timeout), name
        # The planner learns from the same report on its own thread: the next trial's plan
        # must not race it (the adaptation test failed once under load, as if it had).
        assert wait_until(lambda: not self.planner._pending, timeout)
        plan = diagnostic_values(self.client.last('plan_status'))
        trial = diagnostic_values(self.client.last('trial_status'))
        t, error, effort = tracking_error_from_msg(self.client.last('reports'), JOINTS)
        return {'plan': plan, 'trial': trial, 't': t, 'error': error, 'effort': effort,
                'rms': float(np.sqrt(np.mean(error ** 2)))}


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_the_mock_robot_reaches_the_goal_within_tolerance(session, patient):
    loop = Loop(session, patient)
    result = loop.trial('S1', 'T3')
    trial = result['trial']
    assert float(trial['final_hand_error']) < 0.002          # m, at the end of the plan
    assert float(trial['settled_hand_error']) < 0.001        # m, after settling
    assert loop.client.last('trial_status').level == DiagnosticStatus.OK
    # The report has one sample per trajectory point, at the same times.
    _, q, _, _, _ = joint_trajectory_to_arrays(loop.client.last('trajectories'), JOINTS)
    assert result['t'].size == q.shape[0]
    assert np.max(np.abs(result['effort'])) == pytest.approx(
        float(result['plan']['max_assist_torque']), abs=1e-6)
    # joint_states carry position, velocity and effort, stamped by the simulated clock.
    # All are delivered (a deep reliable queue), so the newest may still be in flight.

    def settled():
        return np.allclose(loop.client.joint_states[-1][1].position, POSTURES['T3'],
                           atol=np.radians(0.1))
    assert wait_until(settled, 10.0)
    states = [m for _, m in loop.client.joint_states]
    assert len(states) > 50
    last = states[-1]
    assert list(last.name) == list(JOINTS)
    assert len(last.position) == len(last.velocity) == len(last.effort) == 2
    np.testing.assert_allclose(last.position, POSTURES['T3'], atol=np.radians(0.1))
    stamps = [stamp_nanoseconds(m.header.stamp) for m in states]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


def test_feedforward_tracks_better_than_pd_alone(session):
    loop = Loop(session, FLEXOR_TIGHTNESS)
    with_ff = loop.trial('S3', 'T3')
    assert set_parameters(loop.robot, {'use_feedforward': False})[0].successful
    pd_only = loop.trial('S3', 'T3')
    assert with_ff['rms'] < 0.2 * pd_only['rms']
    assert float(with_ff['trial']['final_hand_error']) < \
        0.2 * float(pd_only['trial']['final_hand_error'])


def test_adaptation_cuts_the_error_and_assistance_fades_when_not_needed(session):
    loop = Loop(session, NORMAL, robot={'simulated_patient.capacity_scale': 0.3})
    weak = [loop.trial('S1', 'T3') for _ in range(5)]
    errors = [r['rms'] for r in weak]
    assist = [float(np.sqrt(np.mean(r['effort'] ** 2))) for r in weak]
    trials = [int(r['plan']['adaptation_trial']) for r in weak]
    assert trials == [0, 1, 2, 3, 4]
    assert all(b < a for a, b in zip(errors, errors[1:]))
    assert errors[-1] < 0.5 * errors[0]
    assert all(b > a for a, b in zip(assist, assist[1:]))
    # The patient recovers: their own torque now covers the need, and the
    # assistance fades trial after trial.
    assert set_parameters(loop.robot, {'simulated_patient.capacity_scale': 10.0})[0].successful
    strong = [loop.trial('S1', 'T3') for _ in range(5)]
    applied = [float(np.sqrt(np.mean(r['effort'] ** 2))) for r in strong]
    assert all(b < a for a, b in zip(applied, applied[1:]))
    assert applied[-1] < 0.5 * applied[0]
    # Another reach has its own history; a reset forgets everything.
    other = loop.trial('S2', 'T2')
    assert int(other['plan']['adaptation_trial']) == 0
    assert loop.client.call(loop.client.reset_adaptation_client, Trigger.Request()).success
    assert int(loop.trial('S1', 'T3')['plan']['adaptation_trial']) == 0
    # So does loading another patient.
    loop.trial('S1', 'T3')
    assert set_parameters(loop.planner, {'patient_name': 'next patient'})[0].successful
    assert int(loop.trial('S1', 'T3')['plan']['adaptation_trial']) == 0


def test_real_time_mode_takes_the_reach_duration(session):
    # Speed is the benchmarks' business: here only simulated time is asserted, and of
    # the wall clock only the bound no load can break, not faster than real time.
    settle = 0.1
    loop = Loop(session, NORMAL, robot={'real_time_factor': 1.0, 'settle_time': settle})
    loop.place('S2')
    count = loop.client.count('reports')
    began = time.monotonic()
    loop.client.plan(loop.hand('S2'), loop.hand('T2'))          # 0.72 s reach
    assert loop.client.wait_for_count('reports', count + 1, 30.0)
    elapsed = time.monotonic() - began
    assert elapsed >= 0.8 * 0.72
    assert loop.client.wait_for_count('trial_status', 1, 5.0)
    assert float(diagnostic_values(loop.client.last('trial_status'))['duration']) == \
        pytest.approx(0.72)
    # joint_states during the trial, by the simulated clock: the trial ends at the
    # report's stamp and began the reach's duration plus the settling before.
    end = stamp_nanoseconds(loop.client.last('reports').header.stamp)
    begin = end - round((0.72 + settle) * 1e9)

    def received_to_the_end():
        with loop.client.lock:
            return any(stamp_nanoseconds(m.header.stamp) >= end
                       for _, m in loop.client.joint_states[-5:])
    # joint_states is best effort and its subscriber spins in another thread: on a
    # loaded machine the last of it can arrive after the report.
    wait_until(received_to_the_end, 5.0)
    with loop.client.lock:
        stamps = np.array([stamp_nanoseconds(m.header.stamp) for _, m in loop.client.joint_states
                           if begin <= stamp_nanoseconds(m.header.stamp) <= end])
    assert stamps.size >= 10
    steps = np.diff(stamps) * 1e-9
    assert np.all(steps > 0.0)                                  # strictly increasing
    # 100 Hz (publish_rate) in simulated time: 10 ms apart, or a whole number of 10 ms
    # where the best-effort subscription dropped one.
    periods = steps / 0.01
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-4)
    assert np.min(np.round(periods)) == 1


def test_invalid_trajectories_are_rejected_and_bad_parameters_refused(session):
    loop = Loop(session, NORMAL)
    loop.place('S2')
    publisher = loop.trajectory_publisher()
    msg = JointTrajectory(joint_names=list(JOINTS))      # no points
    count = loop.robot.trials
    publisher.publish(msg)
    time.sleep(0.3)
    assert loop.robot.trials == count and not loop.robot.sim.busy
    result = loop.robot.set_parameters([Parameter('impedance.stiffness', value=[1.0])])[0]
    assert not result.successful and 'two values' in result.reason
    result = loop.robot.set_parameters([Parameter('arm.mass', value=[1.0, -2.0])])[0]
    assert not result.successful and 'previous profile stays in force' in result.reason
    result = loop.robot.set_parameters([Parameter('sim_rate', value=2000.0)])[0]
    assert not result.successful and 'read-only' in result.reason
    assert loop.robot.set_parameters([Parameter('muscles.enabled', value=list(
        FLEXOR_TIGHTNESS.muscles_enabled))])[0].successful
    assert loop.robot.patient.muscles is not None


def test_planner_and_mock_robot_as_separate_processes(tmp_path):
    domain = session_domain_id(60)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    path = patient_file('flexor_tightness')
    commands = {
        'planner': ['serve', '--ros-args', '--params-file', path],
        'robot': ['mock-robot', '--ros-args', '-p', f'patient_file:={path}', '-p',
                  'real_time_factor:=0.0', '-p', f"initial_position:={list(POSTURES['S1'])}"],
    }
    logs, processes = {}, {}
    for name, args in commands.items():
        logs[name] = open(tmp_path / f'{name}.log', 'w+')
        processes[name] = subprocess.Popen([sys.executable, '-m', 'rehab_traj_planner', *args],
                                           cwd=REPO, env=env, stdout=logs[name],
                                           stderr=subprocess.STDOUT)
    ros = RosSession(domain_id=domain)
    try:
        client = ros.spin(PlannerClient(ros.context))
        assert client.plan_client.wait_for_service(timeout_sec=30.0)
        assert client.reset_client.wait_for_service(timeout_sec=30.0)
        assert wait_until(lambda: client.count_publishers('tracking_error') > 0
                          and client.count_subscribers('rehab_traj_planner/joint_trajectory')
                          >= 2, 30.0)
        time.sleep(0.5)
        assert client.reset_robot().success
        arm = FLEXOR_TIGHTNESS.arm
        start, goal = (tuple(forward_kinematics(arm, np.array(POSTURES[p]))) for p in
                       ('S1', 'T3'))
        response = client.plan(start, goal)
        assert len(response.plan.poses) == 91
        assert client.wait_for_count('reports', 1, 30.0)
        t, error, _ = tracking_error_from_msg(client.last('reports'), JOINTS)
        assert t.size == 91 and np.degrees(np.max(np.abs(error))) < 0.5
        assert client.wait_for_count('trial_status', 1, 10.0)
        trial = diagnostic_values(client.last('trial_status'))
        assert trial['patient'] == 'flexor_tightness'
        assert float(trial['settled_hand_error']) < 0.001
        # The planner takes the report on its own input thread: wait for its log line
        # before stopping it, rather than racing the shutdown.
        planner_log = tmp_path / 'planner.log'
        assert wait_until(lambda: 'trial 1 of this reach' in planner_log.read_text(), 20.0)
    finally:
        ros.close()
        outputs = {}
        for name, process in processes.items():
            code = stop_process(process)
            logs[name].seek(0)
            outputs[name] = (code, logs[name].read())
            logs[name].close()
    for name, (code, output) in outputs.items():
        assert code == 0, f'{name}:\n{output}'
    assert 'trial 1 of this reach' in outputs['planner'][1]


def test_the_patient_file_parameter_sets_the_simulated_patient(session):
    values = read_parameter_file(patient_file('flexor_tightness'))
    robot = MockRobotNode(context=session.context, namespace='/patient_file',
                          parameter_overrides=[Parameter('patient_file',
                                                         value=patient_file('flexor_tightness'))])
    try:
        assert robot.patient.name == values['patient_name']
        assert robot.patient.muscles_enabled == FLEXOR_TIGHTNESS.muscles_enabled
    finally:
        robot.destroy_node()


def _trajectory(t, q, qd=None, effort=None):
    """Build a JointTrajectory of the given points (the controller's rules are not checked)."""
    from trajectory_msgs.msg import JointTrajectoryPoint
    from rehab_traj_planner.ros.conversions import duration_msg
    msg = JointTrajectory(joint_names=list(JOINTS))
    for i, ti in enumerate(t):
        point = JointTrajectoryPoint(positions=[float(v) for v in q[i]],
                                     time_from_start=duration_msg(float(ti)))
        if qd is not None:
            point.velocities = [float(v) for v in qd[i]]
        if effort is not None:
            point.effort = [float(v) for v in effort[i]]
        msg.points.append(point)
    return msg


def test_the_mock_robot_refuses_what_leaves_the_envelope_and_says_so(session):
    loop = Loop(session, NORMAL)
    loop.place('S2')
    publisher = loop.trajectory_publisher()
    s2 = np.array(POSTURES['S2'])
    t = np.linspace(0.0, 2.0, 21)
    ramp = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)            # rest to rest
    far = s2 + np.outer(ramp, np.radians([200.0, 0.0]) - [s2[0], 0.0])   # shoulder to 200 deg
    fast = s2 + np.outer(ramp, [0.5, 0.0])
    fast_qd = np.outer(np.pi / 4.0 * np.sin(np.pi * t / 2.0), [0.5, 0.0])
    fast_qd[:, 0] *= 80.0                                 # 31 rad/s: beyond 2 pi rad/s
    strong = np.tile([30.0, 0.0], (t.size, 1))            # beyond the 15 N m shoulder limit
    cases = [(_trajectory(t, far), "above this patient's range"),
             (_trajectory(t, fast, fast_qd), "above this patient's limit"),
             (_trajectory(t, fast, np.zeros_like(fast), strong), "robot's torque limit"),
             (JointTrajectory(joint_names=list(JOINTS)), 'Empty trajectory received.')]
    for msg, reason in cases:
        count = loop.client.count('trial_status')
        trials = loop.robot.trials
        publisher.publish(msg)
        assert loop.client.wait_for_count('trial_status', count + 1, 5.0)
        status = loop.client.last('trial_status')
        assert status.level == DiagnosticStatus.ERROR
        assert reason in status.message, (reason, status.message)
        assert loop.robot.trials == trials and not loop.robot.sim.busy
        np.testing.assert_allclose(loop.robot.sim.q, s2, atol=1e-3)   # the arm stayed put
    # A trajectory inside the envelope is executed.
    count = loop.client.count('reports')
    publisher.publish(_trajectory(t, fast, np.zeros_like(fast)))
    assert loop.client.wait_for_count('reports', count + 1, 10.0)


def test_stop_holds_the_current_posture_mid_trajectory(session):
    loop = Loop(session, NORMAL, robot={'real_time_factor': 1.0})
    loop.place('S1')
    assert loop.client.stop_client.wait_for_service(timeout_sec=10.0)
    reports = loop.client.count('reports')
    response = loop.client.plan(loop.hand('S1'), loop.hand('T3'), duration=4.0)   # time to stop it
    assert len(response.plan.poses) > 0
    assert wait_until(lambda: loop.robot.sim.busy, 5.0)
    start = loop.robot.sim.time
    assert wait_until(lambda: loop.robot.sim.time > start + 0.5, 10.0)
    answer = loop.client.call(loop.client.stop_client, Trigger.Request())
    assert answer.success and answer.message.startswith('stopped mid-trajectory')
    with loop.robot._lock:
        stopped = loop.robot.sim.q.copy()
        assert not loop.robot.sim.busy
    stopped_at = loop.robot.sim.time
    assert wait_until(lambda: loop.robot.sim.time > stopped_at + 1.5, 10.0)
    held = loop.robot.sim.q.copy()
    goal, begin = np.array(POSTURES['T3']), np.array(POSTURES['S1'])
    assert np.max(np.abs(held - stopped)) < np.radians(3.0)       # held where it stopped
    assert np.max(np.abs(held - goal)) > np.radians(5.0)           # not at the goal
    assert np.max(np.abs(held - begin)) > np.radians(5.0)          # it had moved
    assert loop.client.count('reports') == reports                 # no trial report
