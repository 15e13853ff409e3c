"""
Launch-free ROS 2 harness: nodes in their own rclpy Context, executors in threads.

Used by the demo, the ROS benchmark and the tests. A RosSession owns one
Context (optionally on its own ROS domain) and spins each node it is given
in its own executor thread; closing it stops the executors, joins the
threads, destroys the nodes and shuts the context down. A PlannerClient is
a node that calls the planner's ~/plan service and records what the planner
and the mock robot publish.
"""

import os
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import (ExternalShutdownException, MultiThreadedExecutor,
                             SingleThreadedExecutor)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rehab_traj_planner.ros.conversions import time_msg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

PLAN_STATUS = 'rehab_traj_planner: plan'
SPIN_PERIOD = 0.05   # s a spin thread waits for work before it looks whether to stop
TRIAL_STATUS = 'mock_robot: trial'


def node_executor(node, context=None):
    """
    Return the executor a node is spun in.

    A node with ``executor_threads`` (the planner: one thread per callback
    group) gets a MultiThreadedExecutor with that many threads; any other a
    SingleThreadedExecutor.
    """
    threads = getattr(node, 'executor_threads', None)
    if threads:
        return MultiThreadedExecutor(num_threads=threads, context=context)
    return SingleThreadedExecutor(context=context)


def run_node(make_node, args=None):
    """
    Spin one node made by ``make_node()`` (a node class) in the default context until shutdown.

    The body of each node's main(); returns the process exit code (1 when the
    node refuses its parameters). The executor is multi-threaded: a service
    that waits on subscriptions (the planner's ~/identify) needs it.
    """
    rclpy.init(args=args)
    code = 0
    node = None
    try:
        node = make_node()
        executor = node_executor(node)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as err:
        print(f'{make_node.__name__}: {err}', file=sys.stderr)
        code = 1
    except Exception:
        # Ctrl-C shuts the context down under a running callback, whose publish then
        # fails (RCLError: the publisher's context is invalid): a clean stop, not an error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def stop_process(process, timeout=15.0):
    """Stop a node process with SIGINT, as Ctrl-C would (kill it after ``timeout`` s)."""
    process.send_signal(signal.SIGINT)
    try:
        return process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


def finish_process(process, log):
    """Stop a node process (stop_process) and return (exit code, what it wrote to ``log``)."""
    code = stop_process(process)
    log.seek(0)
    output = log.read()
    log.close()
    return code, output


def session_domain_id(salt=0):
    """Return a ROS domain id (1..100) from the process id, to keep test runs apart."""
    return 1 + (os.getpid() + int(salt)) % 100


class RosSession:
    """One rclpy Context whose nodes spin in executor threads."""

    def __init__(self, domain_id=None, args=None):
        """Initialise a new Context (``args`` may hold --ros-args); discovery on this host."""
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.context = Context()
        rclpy.init(args=args, context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self._executors = []
        self._threads = []
        self.nodes = []
        self._stop = threading.Event()

    def spin(self, node, executor=None):
        """Spin ``node`` in its own executor thread (default node_executor) and return it."""
        executor = executor or node_executor(node, self.context)
        executor.add_node(node)
        thread = threading.Thread(target=self._spin, args=(executor, self._stop), daemon=True,
                                  name=f'spin-{node.get_name()}')
        self._executors.append(executor)
        self._threads.append(thread)
        self.nodes.append(node)
        thread.start()
        return node

    @staticmethod
    def _spin(executor, stop):
        # spin_once in a loop, so that close() can stop the thread before it shuts the
        # executor down: shutdown() under a running spin() destroys guard conditions
        # that spin is still triggering ("cannot use Destroyable").
        try:
            while not stop.is_set() and executor.context.ok():
                executor.spin_once(timeout_sec=SPIN_PERIOD)
        except Exception:   # the context was shut down under the executor
            if executor.context.ok():
                raise

    def close(self):
        """Stop every spin thread, shut the executors down, destroy the nodes and the context."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        for executor in self._executors:
            executor.shutdown(timeout_sec=2.0)
        for node in self.nodes:
            node.destroy_node()
        self._executors, self._threads, self.nodes = [], [], []
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        """Use as a context manager."""
        return self

    def __exit__(self, *exc):
        """Close on leaving the block."""
        self.close()


def wait_until(predicate, timeout=10.0, period=0.002):
    """Poll ``predicate`` until it is true or ``timeout`` s pass; returns its last value."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(period)


def hand_pose(x, y, frame_id='shoulder', stamp=None):
    """Build a PoseStamped hand target (m); ``stamp`` in s or None for zero."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = time_msg(stamp)
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    return msg


def plan_request(start, goal, duration=None, tolerance=0.0, frame_id='shoulder'):
    """Build a GetPlan request from hand points (m); ``start`` None: from joint_states."""
    request = GetPlan.Request()
    if start is None:
        request.start = PoseStamped()
        request.start.header.frame_id = ''
    else:
        request.start = hand_pose(*start, frame_id=frame_id, stamp=0.0)
    request.goal = hand_pose(*goal, frame_id=frame_id, stamp=duration)
    request.tolerance = float(tolerance)
    return request


class PlannerClient(Node):
    """
    Calls ~/plan and records trajectories, paths, diagnostics, reports and joint states.

    ``planner`` is the planner's node name relative to this node's namespace.
    """

    RECORDS = ('trajectories', 'paths', 'diagnostics', 'reports', 'joint_states')

    def __init__(self, context, name='planner_client', namespace=None,
                 planner='rehab_traj_planner', robot='mock_robot', record=RECORDS):
        """Create the client, the subscriptions named in ``record`` and the service clients."""
        super().__init__(name, context=context, namespace=namespace)
        self.lock = threading.Lock()
        self.trajectories = []
        self.paths = []
        self.plan_status = []
        self.trial_status = []
        self.reports = []
        self.joint_states = []
        if 'trajectories' in record:
            self.create_subscription(JointTrajectory, f'{planner}/joint_trajectory',
                                     self._store('trajectories'), 10)
        if 'paths' in record:
            latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.create_subscription(Path, f'{planner}/hand_path', self._store('paths'),
                                     latched)
        if 'diagnostics' in record:
            self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        if 'reports' in record:
            self.create_subscription(JointTrajectory, 'tracking_error', self._store('reports'),
                                     10)
        if 'joint_states' in record:
            # A trial's states can come in one burst (real_time_factor 0): keep them all.
            self.create_subscription(JointState, 'joint_states', self._store('joint_states'),
                                     QoSProfile(depth=1000))
        self.plan_client = self.create_client(GetPlan, f'{planner}/plan')
        self.reset_client = self.create_client(Trigger, f'{robot}/reset')
        self.stop_client = self.create_client(Trigger, f'{robot}/stop')
        self.reset_adaptation_client = self.create_client(
            Trigger, f'{planner}/reset_adaptation')

    def _store(self, name):
        def callback(msg):
            with self.lock:
                getattr(self, name).append((time.perf_counter(), msg))
        return callback

    def _on_diagnostics(self, msg):
        with self.lock:
            for status in msg.status:
                if status.name == PLAN_STATUS:
                    self.plan_status.append((time.perf_counter(), status))
                elif status.name == TRIAL_STATUS:
                    self.trial_status.append((time.perf_counter(), status))

    def count(self, name):
        """Return how many messages of a kind were recorded."""
        with self.lock:
            return len(getattr(self, name))

    def last(self, name):
        """Return the last recorded message of a kind (or None)."""
        with self.lock:
            items = getattr(self, name)
            return items[-1][1] if items else None

    def wait_for_count(self, name, count, timeout=10.0):
        """Wait until ``count`` messages of a kind were recorded; True if they were."""
        return bool(wait_until(lambda: self.count(name) >= count, timeout))

    def call(self, client, request, timeout=10.0):
        """Call a service from any thread (the node spins elsewhere); returns the response."""
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f'service {client.srv_name} is not available')
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(future)
            raise TimeoutError(f'no response from {client.srv_name} within {timeout} s')
        return future.result()

    def plan(self, start, goal, duration=None, tolerance=0.0, frame_id='shoulder',
             timeout=10.0):
        """Call ~/plan with hand points (m; start None = from joint_states)."""
        return self.call(self.plan_client,
                         plan_request(start, goal, duration, tolerance, frame_id), timeout)

    def reset_robot(self, timeout=10.0):
        """Call the mock robot's ~/reset."""
        return self.call(self.reset_client, Trigger.Request(), timeout)


def set_parameters(node, values):
    """Set parameters on a node in this process; returns the SetParametersResult list."""
    return node.set_parameters([Parameter(name, value=value) for name, value in values.items()])


def as_overrides(values):
    """Turn a flat mapping into rclpy parameter_overrides."""
    return [Parameter(name, value=list(value) if isinstance(value, (tuple, np.ndarray))
                      else value) for name, value in values.items()]
