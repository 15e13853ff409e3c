"""The managed planner, driven through lifecycle_msgs as a lifecycle manager would."""

import os
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from rehab_traj_planner.model.patient import NORMAL
from rehab_traj_planner.ros.harness import (as_overrides, finish_process, PlannerClient,
                                            RosSession, session_domain_id, wait_until)
from rehab_traj_planner.ros.managed_planner_node import ManagedPlannerNode
from test_planner_node import hand

pytestmark = pytest.mark.ros
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Manager:
    """A client of the planner's lifecycle services (a lifecycle manager's view)."""

    def __init__(self, client):
        self.client = client
        self.change = client.create_client(ChangeState, 'rehab_traj_planner/change_state')
        self.get = client.create_client(GetState, 'rehab_traj_planner/get_state')

    def state(self):
        return self.client.call(self.get, GetState.Request(), 10.0).current_state.id

    def first_state(self, timeout=30.0):
        """
        Return the state once the node answers at all (get_state is idempotent).

        Right after discovery a first request can be lost before the reply path is
        matched, so it is asked again, in short calls, until one is answered.
        """
        deadline = time.monotonic() + timeout
        while True:
            try:
                return self.client.call(self.get, GetState.Request(), 2.0).current_state.id
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise

    def transition(self, transition_id):
        request = ChangeState.Request()
        request.transition.id = transition_id
        return self.client.call(self.change, request, 10.0).success

    def plan(self):
        """Plan S2 -> T2; returns (poses, status, trajectories published meanwhile)."""
        seen = self.client.count('trajectories')
        count = self.client.count('plan_status')
        response = self.client.plan(hand(NORMAL, 'S2'), hand(NORMAL, 'T2'))
        assert self.client.wait_for_count('plan_status', count + 1, 5.0)
        if len(response.plan.poses):
            assert self.client.wait_for_count('trajectories', seen + 1, 5.0)
        else:
            wait_until(lambda: False, 0.2)
        return (len(response.plan.poses), self.client.last('plan_status'),
                self.client.count('trajectories') - seen)


def services(node, namespace):
    """Return the services the planner node serves (clients are not counted)."""
    return {name for name, _ in node.get_service_names_and_types_by_node(
        'rehab_traj_planner', namespace)}


def test_configure_activate_deactivate_cleanup_shutdown(session):
    namespace = f'/managed_{os.getpid()}'
    planner = session.spin(ManagedPlannerNode(
        context=session.context, namespace=namespace,
        parameter_overrides=as_overrides({'range_of_motion.lower': [2.5, 0.0]})))  # > upper
    client = session.spin(PlannerClient(session.context, namespace=namespace))
    manager = Manager(client)
    plan_service = f'{namespace}/rehab_traj_planner/plan'
    assert manager.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert plan_service not in services(client, namespace)
    # configure validates the profile: an invalid one leaves it unconfigured, with the reason.
    assert not manager.transition(Transition.TRANSITION_CONFIGURE)
    assert manager.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert 'range_of_motion' in planner.configure_error
    result = planner.set_parameters_atomically(as_overrides({'range_of_motion.lower': [
        NORMAL.rom_lower[0], NORMAL.rom_lower[1]]}))
    assert result.successful, result.reason
    assert manager.transition(Transition.TRANSITION_CONFIGURE)
    assert manager.state() == State.PRIMARY_STATE_INACTIVE
    assert client.plan_client.wait_for_service(timeout_sec=10.0)
    assert wait_until(lambda: planner.count_subscribers('/diagnostics'), 10.0)
    poses, status, published = manager.plan()
    assert (poses, status.level, status.message, published) == (
        0, DiagnosticStatus.ERROR, 'planner inactive', 0)
    # activate opens ~/plan and the publishers.
    assert manager.transition(Transition.TRANSITION_ACTIVATE)
    assert manager.state() == State.PRIMARY_STATE_ACTIVE
    assert wait_until(lambda: planner.count_subscribers(
        f'{namespace}/rehab_traj_planner/joint_trajectory'), 10.0)
    poses, status, published = manager.plan()
    assert status.level == DiagnosticStatus.OK, status.message
    assert poses > 0 and published == 1
    # deactivate: ERROR "planner inactive", nothing published.
    assert manager.transition(Transition.TRANSITION_DEACTIVATE)
    assert manager.state() == State.PRIMARY_STATE_INACTIVE
    poses, status, published = manager.plan()
    assert (poses, status.level, status.message, published) == (
        0, DiagnosticStatus.ERROR, 'planner inactive', 0)
    # cleanup releases the interfaces; configure again brings them back.
    assert manager.transition(Transition.TRANSITION_CLEANUP)
    assert manager.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert wait_until(lambda: plan_service not in services(client, namespace), 10.0)
    assert f'{namespace}/rehab_traj_planner/reset_adaptation' not in services(client,
                                                                              namespace)
    assert manager.transition(Transition.TRANSITION_CONFIGURE)
    assert manager.transition(Transition.TRANSITION_ACTIVATE)
    assert wait_until(lambda: plan_service in services(client, namespace), 10.0)
    poses, status, published = manager.plan()
    assert status.level == DiagnosticStatus.OK and published == 1
    assert manager.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert manager.state() == State.PRIMARY_STATE_FINALIZED
    assert wait_until(lambda: plan_service not in services(client, namespace), 10.0)


def test_serve_managed_runs_the_lifecycle_node(tmp_path):
    domain = session_domain_id(60)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    log = open(tmp_path / 'planner.log', 'w+')
    process = subprocess.Popen([sys.executable, '-m', 'rehab_traj_planner', 'serve', '--managed'],
                               cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    ros = RosSession(domain_id=domain)
    try:
        client = ros.spin(PlannerClient(ros.context, namespace=''))
        manager = Manager(client)
        assert manager.get.wait_for_service(timeout_sec=30.0)
        assert manager.first_state() == State.PRIMARY_STATE_UNCONFIGURED
        assert manager.transition(Transition.TRANSITION_CONFIGURE)
        assert manager.transition(Transition.TRANSITION_ACTIVATE)
        assert client.plan_client.wait_for_service(timeout_sec=10.0)
        for _ in range(50):     # until discovery has matched the diagnostics topic too
            response = client.plan(hand(NORMAL, 'S2'), hand(NORMAL, 'T2'))
            if client.wait_for_count('plan_status', 1, 0.2):
                break
        assert len(response.plan.poses) == 73
    finally:
        ros.close()
        code, output = finish_process(process, log)
    assert code == 0, output
