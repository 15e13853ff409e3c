"""The planner under load and against its limits: threads, time, stale input, locks, gate."""

import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import plan_reach
from rehab_traj_planner.ros.conversions import joint_trajectory_to_arrays, path_to_arrays
from rehab_traj_planner.ros.harness import as_overrides, plan_request, wait_until
import rehab_traj_planner.ros.planner_node as planner_node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from test_planner_node import hand, report_of, Rig
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros


def test_parameters_inputs_and_services_are_served_while_a_plan_solves(session, monkeypatch):
    solving, release = threading.Event(), threading.Event()
    real = planner_node.plan_reach

    def slow_plan(*args, **kwargs):      # a deliberately slow plan: waits until released
        if args[2] != 0.8:
            solving.set()
            release.wait(10.0)
        return real(*args, **kwargs)
    monkeypatch.setattr(planner_node, 'plan_reach', slow_plan)
    rig = Rig(session)
    _, earlier = rig.trial('S1', 'T3', duration=0.8)      # awaits its tracking report
    reports = rig.client.create_publisher(JointTrajectory, 'tracking_error', 10)
    remote = AsyncParameterClient(rig.client, 'rehab_traj_planner')
    assert remote.wait_for_services(timeout_sec=10.0)
    publisher = rig.client.create_publisher(JointState, 'joint_states', 10)
    reset = rig.client.reset_adaptation_client
    assert wait_until(lambda: publisher.get_subscription_count() > 0, 10.0)
    result = {}
    thread = threading.Thread(target=lambda: result.update(
        response=rig.client.plan(hand(NORMAL, 'S2'), hand(NORMAL, 'T2'), timeout=20.0)))
    thread.start()
    try:
        assert solving.wait(10.0)
        latencies = []
        for _ in range(5):
            began = time.perf_counter()
            future = remote.get_parameters(['patient_name', 'planning_time_limit'])
            assert wait_until(future.done, 5.0, period=0.0005)
            latencies.append(time.perf_counter() - began)
            assert [v.string_value for v in future.result().values][0] == 'normal'
        publisher.publish(JointState(name=['shoulder', 'elbow'], position=[1.0, 1.2]))
        assert wait_until(lambda: rig.planner.latest_joint_state() is not None, 5.0)
        assert wait_until(lambda: reports.get_subscription_count() > 0, 5.0)
        reports.publish(report_of(earlier))
        assert wait_until(lambda: rig.trials('S1', 'T3', 0.8) == 1, 5.0)
        assert rig.client.call(reset, Trigger.Request(), 5.0).success
        assert rig.planner.set_parameters([Parameter('assistance.level',
                                                     value=0.5)])[0].successful
        assert 'response' not in result          # all of it while the plan was solving
    finally:
        release.set()
        thread.join(20.0)
    assert len(result['response'].plan.poses) > 0
    assert float(np.median(latencies)) < 0.050, latencies


def test_a_plan_past_the_time_limit_fails_and_publishes_nothing(session):
    # The gradient solver takes many iterations of milliseconds each: 1 ms is never enough.
    rig = Rig(session, {'solver': 'gradient', 'planning_time_limit': 0.001})
    before = rig.quiet()
    response, status = rig.plan(hand(NORMAL, 'S1'), hand(NORMAL, 'T1'))
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == 'no plan within 0.001 s'
    assert len(response.plan.poses) == 0
    after = rig.quiet()
    assert after['trajectories'] == before['trajectories']
    assert after['paths'] == before['paths']
    # The node carries on; 0 is no limit.
    assert rig.planner.set_parameters([Parameter('planning_time_limit',
                                                 value=0.0)])[0].successful
    response, status = rig.plan(hand(NORMAL, 'S1'), hand(NORMAL, 'T1'))
    assert status.level == DiagnosticStatus.OK, status.message
    assert rig.client.wait_for_count('trajectories', before['trajectories'] + 1)


def test_plan_reach_time_limit():
    with pytest.raises(planner_node.PlanningError, match=r'^no plan within 1e-06 s$'):
        plan_reach(POSTURES['S1'], POSTURES['T1'], 0.9, NORMAL, solver='gradient',
                   time_limit=1e-6)
    with pytest.raises(planner_node.PlanningError, match='no plan within'):
        plan_reach(POSTURES['S1'], POSTURES['T1'], 0.9, FLEXOR_TIGHTNESS, time_limit=1e-6)
    for bad in (-1.0, math.nan, 'soon'):
        with pytest.raises(ValueError, match='time_limit'):
            plan_reach(POSTURES['S1'], POSTURES['T1'], 0.9, time_limit=bad)
    assert plan_reach(POSTURES['S1'], POSTURES['T1'], 0.9, time_limit=0).converged


def test_a_start_from_stale_joint_states_is_refused_with_its_age(session):
    rig = Rig(session, {'joint_state_timeout': 0.05})
    publisher = rig.client.create_publisher(JointState, 'joint_states', 10)
    assert wait_until(lambda: publisher.get_subscription_count() > 0, 10.0)
    publisher.publish(JointState(name=['shoulder', 'elbow'], position=list(POSTURES['S2']),
                                 velocity=[0.0, 0.0]))
    assert wait_until(lambda: rig.planner.latest_joint_state() is not None, 5.0)
    time.sleep(0.2)
    _, status = rig.plan(None, hand(NORMAL, 'T2'))
    assert status.level == DiagnosticStatus.ERROR
    assert 'older than joint_state_timeout 0.05 s' in status.message
    age = float(status.message.split('are ')[1].split(' s old')[0])
    assert age >= 0.2
    assert rig.planner.set_parameters([Parameter('joint_state_timeout',
                                                 value=30.0)])[0].successful
    _, status = rig.plan(None, hand(NORMAL, 'T2'))
    assert status.level == DiagnosticStatus.OK, status.message


def test_locked_safety_limits_are_read_only_for_the_life_of_the_node(session):
    rig = Rig(session, {'lock_safety_limits': True})
    assert rig.planner.locked_limits == tuple(
        name for name in planner_node.SAFETY_LIMITS if name in NORMAL.parameters)
    assert {'range_of_motion.lower', 'range_of_motion.upper', 'max_joint_velocity',
            'assistance.max_robot_torque'} <= set(rig.planner.locked_limits)
    assert len(rig.planner.locked_limits) == 6      # max_excursion, hand_corridor too
    for name in rig.planner.locked_limits:
        old = NORMAL.parameters[name]
        value = [0.5 * v for v in old] if isinstance(old, list) else old + 0.1
        result = rig.planner.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and 'read-only' in result.reason, (name, result.reason)
    assert rig.planner.patient.parameters == NORMAL.parameters
    result = rig.planner.set_parameters([Parameter('lock_safety_limits', value=False)])[0]
    assert not result.successful and 'read-only' in result.reason
    # Other parameters stay live; an unlocked node accepts a new range.
    assert rig.planner.set_parameters([Parameter('assistance.level',
                                                 value=0.5)])[0].successful
    free = Rig(session)
    assert free.planner.set_parameters([Parameter(
        'range_of_motion.upper', value=[1.5, 2.0])])[0].successful


def _assert_refused(rig, reason):
    before = rig.quiet()
    response, status = rig.plan(hand(NORMAL, 'S1'), hand(NORMAL, 'T3'))
    assert status.level == DiagnosticStatus.ERROR
    assert status.message.startswith('refusing to publish: '), status.message
    assert reason in status.message, status.message
    assert len(response.plan.poses) == 0
    after = rig.quiet()
    assert after['trajectories'] == before['trajectories']
    assert after['paths'] == before['paths']


def test_the_gate_refuses_what_leaves_the_envelope_whatever_produced_it(session, monkeypatch):
    # Faults injected past plan_reach's own checks: the gate reads the message itself.
    rig = Rig(session)
    real_plan, real_effort = planner_node.plan_reach, planner_node.robot_feedforward

    def beyond_range(*args, **kwargs):
        plan = real_plan(*args, **kwargs)
        plan.q[plan.t.size // 2, 1] = NORMAL.rom_upper[1] + 0.01
        return plan
    monkeypatch.setattr(planner_node, 'plan_reach', beyond_range)
    _assert_refused(rig, "above this patient's range")

    def too_fast(*args, **kwargs):
        plan = real_plan(*args, **kwargs)
        plan.qd[plan.t.size // 2, 0] = NORMAL.max_joint_velocity[0] * 1.01
        return plan
    monkeypatch.setattr(planner_node, 'plan_reach', too_fast)
    _assert_refused(rig, "above this patient's limit")

    def not_finite(*args, **kwargs):
        plan = real_plan(*args, **kwargs)
        plan.qdd[3, 0] = math.nan
        return plan
    monkeypatch.setattr(planner_node, 'plan_reach', not_finite)
    _assert_refused(rig, 'not finite')
    monkeypatch.setattr(planner_node, 'plan_reach', real_plan)
    monkeypatch.setattr(planner_node, 'robot_feedforward',
                        lambda *a, **k: 1.5 * np.asarray(NORMAL.max_robot_torque)
                        * np.ones_like(real_effort(*a, **k)))
    _assert_refused(rig, "exceeds the robot's torque limit")
    monkeypatch.setattr(planner_node, 'robot_feedforward', real_effort)
    _, status = rig.plan(hand(NORMAL, 'S1'), hand(NORMAL, 'T3'))
    assert status.level == DiagnosticStatus.OK, status.message


def test_eight_clients_fifty_requests_each_while_the_profile_switches(session):
    from rclpy.qos import QoSProfile
    # No time limit here: on a loaded machine a solve may take longer than 0.25 s, and
    # this test is about concurrency (the limit has its own test).
    rig = Rig(session, {'output_rate': 50.0, 'planning_time_limit': 0.0})
    clients = [rig.client.create_client(planner_node.GetPlan, 'rehab_traj_planner/plan',
                                        qos_profile=QoSProfile(depth=100))
               for _ in range(8)]
    received = []
    rig.client.create_subscription(JointTrajectory, 'rehab_traj_planner/joint_trajectory',
                                   received.append, QoSProfile(depth=1000))
    assert all(c.wait_for_service(timeout_sec=10.0) for c in clients)
    start = hand(NORMAL, 'S2')
    middle = np.array(hand(NORMAL, 'T2')) - [0.0, 0.1]
    goals = {(c, k): tuple(middle + [0.002 * (k - 25), 0.004 * (c - 4)])
             for c in range(8) for k in range(50)}
    profiles = [NORMAL.parameters, FLEXOR_TIGHTNESS.parameters]
    stop = threading.Event()

    def switch():
        for k in range(10 ** 6):
            if stop.is_set():
                return
            rig.planner.set_parameters_atomically(as_overrides(profiles[k % 2]))
            time.sleep(0.005)
    answered = {c: [] for c in range(8)}
    lock = threading.Lock()
    switcher = threading.Thread(target=switch)
    switcher.start()
    try:
        futures = []
        for k in range(50):
            for c in range(8):
                future = clients[c].call_async(plan_request(start, goals[c, k]))

                def done(f, c=c, k=k):
                    with lock:
                        answered[c].append((k, f.result()))
                future.add_done_callback(done)
                futures.append(future)
        assert wait_until(lambda: all(f.done() for f in futures), 120.0, period=0.01)
    finally:
        stop.set()
        switcher.join()
    assert wait_until(lambda: len(received) >= 400, 10.0)
    time.sleep(0.2)
    assert len(received) == 400                 # one trajectory per request, none twice
    by_goal = {}
    for msg in received:
        key = tuple(np.round(forward_kinematics(NORMAL.arm, np.array(
            msg.points[-1].positions)), 9))
        assert key not in by_goal
        by_goal[key] = msg
    patients = {'normal': NORMAL, 'flexor_tightness': FLEXOR_TIGHTNESS}
    order = {id(msg): i for i, msg in enumerate(received)}
    checked = 0
    for c in range(8):
        assert sorted(k for k, _ in answered[c]) == list(range(50))
        positions = []
        for k, response in sorted(answered[c]):
            end = path_to_arrays(response.plan)[1][-1]
            np.testing.assert_allclose(end, goals[c, k], atol=1e-9)     # its own plan
            msg = by_goal[tuple(np.round(end, 9))]
            positions.append(order[id(msg)])
            if k % 10 == 0:      # one profile, never a mix: the plan of one of the two
                t, q, _, _, effort = joint_trajectory_to_arrays(msg, ['shoulder', 'elbow'])
                matches = []
                for patient in patients.values():
                    plan = plan_reach(q[0], q[-1], t[-1], patient, rate=50.0)
                    effort_of = planner_node.robot_feedforward(plan.tau, patient)
                    matches.append(np.allclose(plan.q, q, atol=1e-9)
                                   and np.allclose(effort_of, effort, atol=1e-9))
                assert sum(matches) == 1
                checked += 1
        # A client's trajectories arrive in the order of its responses.
        assert positions == sorted(positions)
    assert checked == 40
