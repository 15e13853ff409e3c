"""~/identify end to end: the planner measures a hidden patient on the mock robot, launch-free."""

import itertools
import os

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from rclpy.executors import MultiThreadedExecutor
from rehab_traj_planner.model.identification import read_holds_csv
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import (FLEXOR_TIGHTNESS, load_patient,
                                              patient_from_parameters)
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import plan_reach
from rehab_traj_planner.ros.conversions import diagnostic_values, path_to_arrays
from rehab_traj_planner.ros.harness import as_overrides, PlannerClient, wait_until
from rehab_traj_planner.ros.identification import joint_state_effort, STATUS_NAME
from rehab_traj_planner.ros.mock_robot_node import MockRobotNode
from rehab_traj_planner.ros.planner_node import PlannerNode
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros
_names = itertools.count()
# The hidden patient: all six muscles, tightness unlike the planner's flexor profile.
HIDDEN_SCALES = [0.95, 1.05, 0.92, 1.1, 0.9, 1.05]
HIDDEN = patient_from_parameters({**FLEXOR_TIGHTNESS.parameters, 'patient_name': 'hidden',
                                  'muscles.enabled': [True] * 6,
                                  'muscles.l0_scale': HIDDEN_SCALES})


def start_loop(session, planner_values, robot=True):
    namespace = f'/ident_{os.getpid()}_{next(_names)}'
    context = session.context
    # No planning_time_limit: the simulated robot shares the process (and its GIL).
    planner_values = {'planning_time_limit': 0.0, **planner_values}
    planner = session.spin(PlannerNode(context=context, namespace=namespace,
                                       parameter_overrides=as_overrides(planner_values)),
                           MultiThreadedExecutor(num_threads=4, context=context))
    if robot:
        # The relaxed hidden patient (no voluntary torque); moves run at once on receipt.
        session.spin(MockRobotNode(context=context, namespace=namespace,
                                   parameter_overrides=as_overrides({
                                       **HIDDEN.parameters, 'real_time_factor': 0.0,
                                       'simulated_patient.capacity_scale': 0.0})))
    client = session.spin(PlannerClient(context, namespace=namespace))
    if robot:
        assert wait_until(lambda: planner.count_subscribers('~/joint_trajectory') >= 2, 10.0)
    identify = client.create_client(Trigger, 'rehab_traj_planner/identify')
    client.identify_status = []

    def on_diagnostics(msg):
        with client.lock:
            client.identify_status.extend(s for s in msg.status if s.name == STATUS_NAME)
    client.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    return planner, client, identify


def identify_status(client):
    with client.lock:
        return list(client.identify_status)


def test_identify_recovers_the_hidden_patient_applies_it_and_plans_with_it(session, tmp_path):
    out, holds = tmp_path / 'identified.yaml', tmp_path / 'holds.csv'
    planner, client, identify = start_loop(session, {
        **FLEXOR_TIGHTNESS.parameters, 'identify.apply': True,
        'identify.output_file': str(out), 'identify.holds_file': str(holds),
        'identify.settle_time': 0.6, 'identify.average_time': 0.2,
        # At 0.01 rad/s (the default) an arm still settling can hold M qdd ~ 0.1 N m.
        'identify.rest_velocity': 0.002,
        'identify.grid': [3, 3]})   # 9 holds (the default 16 cost CI twice the time)
    assert wait_until(lambda: client.count('joint_states') > 0, 10.0)
    assert identify.wait_for_service(timeout_sec=10.0)
    future = identify.call_async(Trigger.Request())
    # While it drives the arm, the planner plans nothing else, and identifies once.
    assert client.wait_for_count('trajectories', 1, 30.0)
    refused = client.plan(None, tuple(forward_kinematics(HIDDEN.arm, np.array(POSTURES['T2']))))
    assert len(refused.plan.poses) == 0
    assert wait_until(lambda: '~/identify is driving the arm' in (
        client.last('plan_status').message if client.count('plan_status') else ''), 5.0)
    assert client.call(identify, Trigger.Request()).message == \
        'an identification is already running'
    assert wait_until(future.done, 240.0)
    response = future.result()
    assert response.success, response.message
    assert 'muscles.l0_scale[0] (pectoralis major)' in response.message
    assert 'applied' in response.message and 'not applied' not in response.message
    # The planner's profile is now the identified one: the hidden scales within 1 %.
    patient = planner.patient
    assert patient.name == 'flexor_tightness_identified'
    assert patient.muscles_enabled == (True,) * 6
    assert np.array(patient.l0_scale) == pytest.approx(HIDDEN_SCALES, rel=0.01)
    # Reported on /diagnostics with the values and their uncertainties.
    assert wait_until(lambda: identify_status(client), 5.0)
    status = identify_status(client)[-1]
    values = diagnostic_values(status)
    assert status.level == DiagnosticStatus.OK, status.message
    assert float(values['muscles.l0_scale[2]']) == pytest.approx(0.92, rel=0.01)
    assert 0.0 < float(values['muscles.l0_scale[2].uncertainty']) < 0.01
    assert int(values['holds']) == 9
    # The file is a complete profile; the holds are the measured ones.
    assert load_patient(out).parameters == patient.parameters
    q, tau = read_holds_csv(holds)
    assert q.shape == (9, 2)
    # At rest the effort is the holding torque of eq. (15) at the measured posture, up to
    # the inertia of what motion is left: |M qdd| ~ |M| w v_rest = 0.5 * 14 * 0.01 N m.
    assert np.max(np.abs(tau - HIDDEN.muscles.static_torque(q))) < 0.1
    # Planning with it: the hidden patient's optimal reach.
    arm = patient.arm
    start, goal = (forward_kinematics(arm, np.array(POSTURES[p])) for p in ('S1', 'T3'))
    reply = client.plan(tuple(start), tuple(goal), duration=0.9)
    t, hand = path_to_arrays(reply.plan)
    true = plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, HIDDEN)
    assert hand.shape == true.hand.shape
    assert np.max(np.abs(hand - true.hand)) < 0.002
    plan = diagnostic_values(client.last('plan_status'))
    assert abs(float(plan['cost']) / true.cost - 1.0) < 0.01


def test_identify_without_a_robot_fails_with_the_reason_and_keeps_the_profile(session):
    planner, client, identify = start_loop(session, {
        **FLEXOR_TIGHTNESS.parameters, 'identify.apply': True, 'identify.timeout': 1.0},
        robot=False)
    response = client.call(identify, Trigger.Request(), timeout=30.0)
    assert not response.success
    assert 'no joint_states received' in response.message
    assert planner.patient.parameters == FLEXOR_TIGHTNESS.parameters
    assert wait_until(lambda: identify_status(client), 5.0)
    assert identify_status(client)[-1].level == DiagnosticStatus.ERROR


def test_a_profile_written_by_identify_loads_with_params_file(session, tmp_path):
    from rehab_traj_planner.model.patient import write_parameter_file
    path = tmp_path / 'profile.yaml'
    write_parameter_file(path, {**HIDDEN.parameters, 'arm.side': 'left'})
    node = PlannerNode(context=session.context, namespace=f'/pf_{os.getpid()}',
                       cli_args=['--ros-args', '--params-file', str(path)])
    try:
        assert node.patient.parameters == load_patient(path).parameters
        assert node.patient.arm.side == 'left' and node.patient.name == 'hidden'
    finally:
        node.destroy_node()


def joint_state(position, effort=(0.0, 0.0), names=('elbow', 'shoulder')):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(position[1]), float(position[0])]
    msg.velocity = [0.0, 0.0]
    msg.effort = [float(effort[1]), float(effort[0])] if effort is not None else []
    return msg


def test_effort_is_read_by_joint_name_and_its_absence_is_named():
    assert joint_state_effort(joint_state((0.1, 0.2), (-1.5, 2.5)),
                              ('shoulder', 'elbow')).tolist() == [-1.5, 2.5]
    with pytest.raises(ValueError, match='joint_states carries no effort'):
        joint_state_effort(joint_state((0.1, 0.2), None), ('shoulder', 'elbow'))


@pytest.mark.parametrize('effort, why', [
    ((1.0, 1.0), 'is the robot executing ~/joint_trajectory?'),
    ((-15.0, -3.0), "the robot at its torque limit ([-15.0, -3.0] N m): this patient's "
     'muscles need more to hold it')])
def test_a_hold_never_reached_fails_with_where_the_arm_stays_and_why(session, effort, why):
    # joint_states keep coming, at rest where the arm started: the first hold is never
    # reached, so nothing is averaged there and the profile stays.
    planner, client, identify = start_loop(session, {
        **FLEXOR_TIGHTNESS.parameters, 'identify.apply': True, 'identify.timeout': 1.0},
        robot=False)
    still = joint_state(np.radians([65.0, 90.0]), effort)
    publisher = client.create_publisher(JointState, 'joint_states', 10)

    def publish():
        still.header.stamp = client.get_clock().now().to_msg()
        publisher.publish(still)
    client.create_timer(0.02, publish)
    assert wait_until(lambda: client.count('joint_states') > 0, 10.0)
    response = client.call(identify, Trigger.Request(), timeout=30.0)
    assert not response.success
    assert ('hold 1 (-17, 3 deg): the arm stays at (65, 90) deg, 87 deg from it, after 1 s'
            in response.message) and why in response.message
    assert planner.patient.parameters == FLEXOR_TIGHTNESS.parameters
    assert client.count('trajectories') == 1      # the move to hold 1 was published
