"""
The ROS 2 planner node `rehab_traj_planner`: minimum-torque reaches on request.

Interfaces (relative names resolve in the node's namespace):

* service ``~/plan`` (nav_msgs/srv/GetPlan): start and goal hand positions
  (m) in the ``frame_id`` frame; a start with an empty frame_id starts from
  the latest ``joint_states``. Duration = goal.stamp - start.stamp when
  positive, else ``default_duration`` (0: Table 5's law). ``tolerance``
  (m): how far the goal may be moved to the nearest point the patient can
  reach inside their range of motion (0 = exact). The response is the hand
  path, one pose per output sample stamped with its time from the start; it
  is empty on failure.
* ``~/joint_trajectory`` (trajectory_msgs/JointTrajectory) and
  ``~/hand_path`` (nav_msgs/Path, transient local) on success only.
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): one status per request,
  OK with the plan's figures; WARN with the same figures when the plan is
  published but part of its required torque is unmet (beyond the patient's
  capacity and the robot's share, key ``unmet_torque``); or ERROR with the
  reason. Every trajectory passes joint_trajectory_controller's acceptance
  rules (conversions.validate_trajectory_msg) before it is published.
* ``joint_states`` (sensor_msgs/JointState) in; ``tracking_error``
  (trajectory_msgs/JointTrajectory, the mock robot's trial report) in, for
  the trial-to-trial adaptation of the assistance. A report names its reach
  by the planned positions it carries; it trains only the published
  trajectory of that reach still awaiting its report.
* service ``~/identify`` (std_srvs/srv/Trigger): measure static holds and
  identify the passive muscles (ros/identification.py, parameters identify.*).
* service ``~/reset_adaptation`` (std_srvs/srv/Trigger): forget what was
  learned. That is also done whenever a parameter changes that alters the
  required torque or the assistance: ``patient_name``, ``arm.*``,
  ``muscles.*``, ``assistance.*``, ``max_excursion``, ``hand_corridor`` or
  ``boundary_acceleration``.

Every patient parameter of patient.PARAMETERS is declared with its
descriptor and can be changed live; each change is validated as a whole
profile and an invalid one is rejected with the reason, the previous
profile staying in force. A request uses one snapshot of the profile and of
the node's settings, taken once when it starts. With ``lock_safety_limits``
(read-only, set at start-up) the safety limits (SAFETY_LIMITS) are declared
read-only for the life of the node.

Time and input limits: a solve longer than ``planning_time_limit`` s is
abandoned (ERROR "no plan within 0.25 s", nothing published); a start from
``joint_states`` older than ``joint_state_timeout`` s (by receipt time) is
refused with its age. Before anything is published, the trajectory as it
will be sent passes the safety envelope (planning.check_envelope: finite,
inside the range of motion and the joint-speed limit, |effort| within the
robot's torque limit) and joint_trajectory_controller's acceptance rules;
otherwise the request fails with the reason and nothing is published.

Threads and locking. run_node spins the node in a MultiThreadedExecutor
with ``executor_threads`` threads, one per callback group (CALLBACK_GROUPS,
created in one place, _callback_groups): ``plan`` (~/plan), ``inputs``
(joint_states, tracking_error), ``services`` (~/reset_adaptation and any
later service), and the node's default group, which serves the parameter
services (and, when managed, the lifecycle services). Each group is
mutually exclusive, so plans are solved one at a time, in arrival order,
and each publishes its trajectory before its response is sent: no two
plans interleave their publications, while parameters, joint states,
reports, resets and diagnostics are served during a solve. One
threading.Lock guards the shared state: the profile and settings snapshot,
the adaptation memory, the pending trials, the latest joint state and the
active flag. It is held only to read or swap these (never while solving):
a parameter change is validated outside it and swapped in atomically, and
a request copies the snapshot once under it, so a plan never mixes two
profiles. A second lock, taken after the first when both are held,
makes the active check and a plan's publications one step, so a planner
deactivated (managed node) publishes nothing afterwards; a tracking report
that comes back while publish() runs takes only the first.

Managed node (``managed:=true``, managed_planner_node.ManagedPlannerNode, a
rclpy LifecycleNode
with the same name, services and topics): configure validates and loads
the profile and creates the interfaces (failing that it stays unconfigured
and logs the reason); activate opens ~/plan and the trajectory and path
publishers; while inactive ~/plan answers ERROR "planner inactive" and
publishes no trajectory; cleanup and shutdown release the publishers,
subscriptions and services (the profile is reloaded on configure).
~/identify (ros/identification.py) is created on the first configure and
kept: while the planner is inactive it cannot publish, and answers failure.
"""

from dataclasses import dataclass
import math
import threading
import time
import traceback

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile
from rehab_traj_planner.assist.assistance import (AdaptationMemory, assistance_shortfall,
                                                  robot_feedforward)
from rehab_traj_planner.model.goals import resolve_goal, resolve_start
from rehab_traj_planner.model.patient import PARAMETER_SPECS, patient_from_parameters
from rehab_traj_planner.model.postures import default_duration
from rehab_traj_planner.planning import check_envelope, plan_reach, PlanningError
from rehab_traj_planner.ros.conversions import (
    declare_node_parameters, declare_patient_parameters, diagnostic_array, hand_path_to_path,
    joint_state_arrays, joint_trajectory_to_arrays, MessageCache, parameter_values,
    patient_parameter_values, plan_to_joint_trajectory, stamp_nanoseconds,
    tracking_error_from_msg, tracking_set_point_from_msg, validate_trajectory_msg)
from rehab_traj_planner.ros.harness import run_node
from rehab_traj_planner.ros.identification import HoldIdentifier
from rehab_traj_planner.ros.planner_settings import NODE_PARAMETERS, Settings
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

NODE_NAME = 'rehab_traj_planner'
STATUS_NAME = 'rehab_traj_planner: plan'
PLAN_QUEUE = 1000        # ~/plan requests held while earlier ones solve (services_default: 10)
MAX_PENDING = 32         # published trajectories awaiting their tracking report
# Parameters whose change alters the required torque or the assistance: the
# learned assistance is forgotten when any of them changes.
ADAPTATION_KEYS = ('patient_name', 'arm.', 'muscles.', 'assistance.', 'max_excursion',
                   'hand_corridor', 'boundary_acceleration')
# The safety limits lock_safety_limits makes read-only (those of them the profile has).
SAFETY_LIMITS = ('range_of_motion.lower', 'range_of_motion.upper', 'max_joint_velocity',
                 'max_excursion', 'hand_corridor', 'assistance.max_robot_torque')
# One mutually exclusive callback group each; the node's default group serves parameters.
CALLBACK_GROUPS = ('plan', 'inputs', 'services')
INACTIVE = 'planner inactive'


@dataclass(eq=False)      # compared by identity
class PendingTrial:
    """A published trajectory of one reach, awaiting the robot's tracking report."""

    start: np.ndarray
    goal: np.ndarray
    duration: float
    t: np.ndarray
    positions: np.ndarray    # the published positions, which a report carries back
    learned: np.ndarray
    patient: object

    def same_reach(self, start, goal, duration):
        """Tell whether this trial is of the reach start -> goal (rad) in duration (s)."""
        return (np.array_equal(self.start, start) and np.array_equal(self.goal, goal)
                and abs(self.duration - duration) <= 1e-6)

    def matches(self, t, set_point):
        """Tell whether a report's times (s) and planned positions (rad) are of this trial."""
        return (t.size == self.t.size and set_point.shape == self.positions.shape
                and self.same_reach(set_point[0], set_point[-1], t[-1])
                and np.max(np.abs(t - self.t)) <= 1e-6
                and np.max(np.abs(set_point - self.positions)) <= 1e-9)


def _adaptation_changed(old, new):
    """Tell whether two profiles differ in anything the learned assistance depends on."""
    return any(old.parameters.get(name) != new.parameters.get(name)
               for name in set(old.parameters) | set(new.parameters)
               if name.startswith(ADAPTATION_KEYS))


class RequestError(ValueError):
    """A request the planner cannot serve, with the reason for the clinician's engineer."""


def _callback_groups():
    """Create the node's callback groups (CALLBACK_GROUPS), one place for all of them."""
    return {name: MutuallyExclusiveCallbackGroup() for name in CALLBACK_GROUPS}


def _finite_pose(pose, what):
    """Raise RequestError unless every field of a geometry_msgs/Pose is finite."""
    p, o = pose.position, pose.orientation
    values = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
    if not all(math.isfinite(v) for v in values):
        raise RequestError(f'{what} must be a finite hand position, but its pose has a '
                           f'non-finite field: position ({p.x}, {p.y}, '
                           f'{p.z}), orientation ({o.x}, {o.y}, {o.z}, {o.w})')


class _Planner:
    """What PlannerNode and ManagedPlannerNode share: parameters, inputs and ~/plan."""

    # One thread per group, + the default group (parameters), + ~/identify's two groups
    # (its reentrant service waits on its own joint_states subscription).
    executor_threads = len(CALLBACK_GROUPS) + 3

    def _declare(self):
        """Declare the node and patient parameters; lock the safety limits if asked."""
        try:
            declare_node_parameters(self, NODE_PARAMETERS)
            self.locked_limits = tuple(
                name for name in SAFETY_LIMITS if name in PARAMETER_SPECS
            ) if self.get_parameter('lock_safety_limits').value else ()
            declare_patient_parameters(self, read_only=self.locked_limits)
        except ParameterException as err:     # e.g. outside its descriptor's range
            raise ValueError(str(err)) from None
        self._lock = threading.Lock()
        self._publishing = threading.Lock()
        self._groups = _callback_groups()
        self._active = False
        self._interfaces = []
        self._identifier = None
        self._cache = MessageCache()
        self._settings = self._patient = self._memory = None
        self._pending = []          # PendingTrial, oldest first
        self._joint_state = None    # (JointState, receipt time.monotonic() s)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _load(self):
        """Validate the parameters as a whole profile and load it; ValueError if invalid."""
        settings = Settings.from_values(self._node_values())
        patient = patient_from_parameters(patient_parameter_values(self))
        with self._lock:
            self._settings, self._patient = settings, patient
            self._memory = AdaptationMemory(tolerance=settings.adaptation_key_tolerance)
            self._pending = []
            self._joint_state = None

    def _open(self, create_publisher):
        """Create the topics and services; ``create_publisher`` makes the outputs."""
        groups = self._groups
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._trajectory_pub = create_publisher(JointTrajectory, '~/joint_trajectory', 10)
        self._path_pub = create_publisher(Path, '~/hand_path', latched)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._interfaces = [
            self._diagnostics_pub,
            self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                     qos_profile_sensor_data, callback_group=groups['inputs']),
            self.create_subscription(JointTrajectory, 'tracking_error', self._on_tracking_error,
                                     10, callback_group=groups['inputs']),
            self.create_service(GetPlan, '~/plan', self._on_plan,
                                qos_profile=QoSProfile(depth=PLAN_QUEUE),
                                callback_group=groups['plan']),
            self.create_service(Trigger, '~/reset_adaptation', self._on_reset_adaptation,
                                callback_group=groups['services']),
        ]
        if self._identifier is None:    # ~/identify and identify.*: once, kept for life
            self._identifier = HoldIdentifier(self, self._publish_checked)

    def _release(self):
        """Destroy what _open created and forget the loaded profile's state."""
        with self._publishing, self._lock:
            self._active = False
            interfaces, self._interfaces = self._interfaces, []
            self._pending = []
            self._joint_state = None
        destroy = {'Publisher': self.destroy_publisher, 'Subscription': self.destroy_subscription,
                   'Service': self.destroy_service}
        for entity in interfaces:
            destroy[type(entity).__name__](entity)
        for publisher in (getattr(self, '_trajectory_pub', None),
                          getattr(self, '_path_pub', None)):
            if publisher is not None:
                self.destroy_publisher(publisher)
        self._trajectory_pub = self._path_pub = None

    def _announce(self):
        self.get_logger().info(
            f"planning for patient '{self._patient.name}' with the {self._settings.solver} "
            f'solver; service {self.resolve_service_name("~/plan")}')

    # -- parameters ---------------------------------------------------------

    def _node_values(self, changes=()):
        return parameter_values(self, NODE_PARAMETERS, changes)

    def _on_set_parameters(self, params):
        """Validate a change as a whole profile; swap the snapshot atomically if it is valid."""
        patient_change = any(p.name in PARAMETER_SPECS for p in params)
        node_change = any(p.name in NODE_PARAMETERS for p in params)
        try:
            patient = settings = None
            if patient_change or self._patient is None:
                patient = patient_from_parameters(patient_parameter_values(self, params))
            if node_change or self._settings is None:
                settings = Settings.from_values(self._node_values(params))
        except (ValueError, TypeError) as err:
            reason = f'rejected, the previous profile stays in force: {err}'
            self.get_logger().error(f'parameter change {reason}')
            return SetParametersResult(successful=False, reason=reason)
        with self._lock:
            if self._patient is None:      # not configured: validated, loaded on configure
                return SetParametersResult(successful=True)
            patient = patient or self._patient
            settings = settings or self._settings
            if _adaptation_changed(self._patient, patient):
                self._memory.reset()
                self._pending.clear()
            self._memory.tolerance = settings.adaptation_key_tolerance
            self._patient, self._settings = patient, settings
        if patient_change:
            self.get_logger().info(f"patient profile '{patient.name}' in force")
        return SetParametersResult(successful=True)

    @property
    def patient(self):
        """Return the patient profile in force (a snapshot)."""
        with self._lock:
            return self._patient

    @property
    def settings(self):
        """Return the node settings in force (a snapshot)."""
        with self._lock:
            return self._settings

    # -- inputs --------------------------------------------------------------

    def _on_joint_state(self, msg):
        with self._lock:
            self._joint_state = (msg, time.monotonic())

    def latest_joint_state(self):
        """Return the latest joint_states message received (or None)."""
        with self._lock:
            return None if self._joint_state is None else self._joint_state[0]

    def _on_tracking_error(self, msg):
        with self._lock:
            settings = self._settings
        try:
            t, error, _ = tracking_error_from_msg(msg, settings.joint_names)
            set_point = tracking_set_point_from_msg(msg, settings.joint_names)
        except ValueError as err:
            self.get_logger().warn(f'malformed tracking report ignored: {err}')
            return
        if set_point is None or t.size < 2:
            self.get_logger().warn('tracking report without the planned positions it refers '
                                   'to (accelerations): it names no reach, ignored')
            return
        if not np.all(np.isfinite(error)):
            self.get_logger().warn('tracking report with non-finite errors ignored')
            return
        with self._lock:
            pending = next((p for p in self._pending if p.matches(t, set_point)), None)
            if pending is None:
                history = None
            else:
                patient = pending.patient
                history = self._memory.update(pending.start, pending.goal, pending.duration,
                                              pending.t, pending.learned, error,
                                              patient.forgetting_factor,
                                              patient.adaptation_gain, patient.max_robot_torque)
                self._pending.remove(pending)
        if history is None:
            self.get_logger().warn('tracking report of no published trajectory awaiting one '
                                   '(another reach, or forgotten): ignored')
            return
        rms = np.degrees(np.sqrt(np.mean(error ** 2, axis=0)))
        self.get_logger().info(
            f'trial {history.trials} of this reach: RMS tracking error {rms[0]:.2f} deg '
            f'(shoulder), {rms[1]:.2f} deg (elbow); assistance adapted')

    def _on_reset_adaptation(self, request, response):
        with self._lock:
            count = len(self._memory)
            self._memory.reset()
            self._pending.clear()
        response.success = True
        response.message = f'forgot the learned assistance of {count} reach(es)'
        return response

    def adaptation_trials(self, start, goal, duration):
        """How many trial reports the reach (joint postures, s) has learned from."""
        with self._lock:
            history = self._memory.find(start, goal, duration)
            return 0 if history is None else history.trials

    # -- planning ------------------------------------------------------------

    def _resolve(self, request, patient, settings, joint_state):
        """Start and goal postures, duration and notes of a request, or RequestError."""
        if self._identifier is not None and self._identifier.busy:
            raise RequestError('~/identify is driving the arm through its holds: plan after it')
        notes = {}
        start, goal = request.start, request.goal
        frame = settings.frame_id
        if start.header.frame_id == '':
            q0 = self._current_posture(patient, settings, joint_state)
            notes['start_from'] = 'joint_states'
        elif start.header.frame_id != frame:
            raise RequestError(f"start is in frame '{start.header.frame_id}', but this planner "
                               f"plans in '{frame}'")
        else:
            _finite_pose(start.pose, 'start')
            p = start.pose.position
            q0 = resolve_start(patient, (p.x, p.y))
        if goal.header.frame_id not in ('', frame):
            raise RequestError(f"goal is in frame '{goal.header.frame_id}', but this planner "
                               f"plans in '{frame}'")
        _finite_pose(goal.pose, 'goal')
        p = goal.pose.position
        q1, moved = resolve_goal(patient, (p.x, p.y), request.tolerance)
        if moved > 0.0:
            notes['goal_moved'] = moved
        span = stamp_nanoseconds(goal.header.stamp) - stamp_nanoseconds(start.header.stamp)
        if span > 0:
            duration = span * 1e-9
            notes['duration_from'] = 'request stamps'
        elif settings.default_duration > 0.0:
            duration = settings.default_duration
            notes['duration_from'] = 'default_duration'
        else:
            duration = default_duration(q0, q1, patient.arm)
            notes['duration_from'] = 'Table 5'
        return q0, q1, duration, notes

    @staticmethod
    def _current_posture(patient, settings, joint_state):
        """Return the arm's posture from the latest joint_states: fresh, valid, at rest."""
        if joint_state is None:
            raise RequestError('no joint_states received yet: cannot start from the '
                               "arm's current posture")
        msg, received = joint_state
        age = time.monotonic() - received
        if age > settings.joint_state_timeout:
            raise RequestError(f'the latest joint_states are {age:.2f} s old, older than '
                               f'joint_state_timeout {settings.joint_state_timeout:g} s: '
                               "cannot start from the arm's current posture")
        try:
            q0, qd0 = joint_state_arrays(msg, settings.joint_names)
        except ValueError as err:
            raise RequestError(str(err)) from None
        if qd0 is not None and not np.all(np.isfinite(qd0)):
            raise RequestError(f'joint_states has non-finite velocities {qd0.tolist()}: '
                               'cannot tell that the arm is at rest')
        if qd0 is not None and np.any(np.abs(qd0) > settings.start_velocity_tolerance):
            speed = np.degrees(np.max(np.abs(qd0)))
            raise RequestError(f'the arm is moving ({speed:.0f} deg/s): a reach starts at '
                               'rest')
        try:
            return patient.check_posture(q0, 'start (from joint_states)')
        except ValueError as err:
            raise RequestError(str(err)) from None

    def _on_plan(self, request, response):
        began = time.perf_counter()
        with self._lock:
            patient, settings, joint_state = self._patient, self._settings, self._joint_state
            active = self._active
        response.plan = Path()
        response.plan.header.frame_id = settings.frame_id
        try:
            if not active:
                raise RequestError(INACTIVE)
            q0, q1, duration, notes = self._resolve(request, patient, settings, joint_state)
            plan = plan_reach(q0, q1, duration, patient=patient, solver=settings.solver,
                              cost=settings.cost, rate=settings.output_rate,
                              time_limit=settings.planning_time_limit)
            with self._lock:
                learned, trials = self._memory.learned(q0, q1, duration, plan.t)
            effort = robot_feedforward(plan.tau, patient, learned)
            shortfall = assistance_shortfall(plan.tau, patient, effort)
            trajectory = plan_to_joint_trajectory(
                plan, settings.joint_names, effort if settings.output_effort else None, q0, q1,
                self._cache)
            self._check_publishable(trajectory, patient, settings)
            path = hand_path_to_path(plan.t, plan.hand, settings.frame_id, self._cache)
            positions = plan.q.copy()
            positions[0], positions[-1] = q0, q1
            pending = PendingTrial(q0, q1, duration, plan.t, positions, learned, patient)
            # Await the report before publishing: it may come back at once.
            with self._lock:
                self._pending = [p for p in self._pending if not p.same_reach(
                    q0, q1, duration)][-(MAX_PENDING - 1):] + [pending]
            try:
                with self._publishing:     # the active check and the publications, one step
                    if not self._active:
                        raise RequestError(INACTIVE)
                    self._trajectory_pub.publish(trajectory)
                    self._path_pub.publish(path)
            except Exception:
                with self._lock:
                    if pending in self._pending:
                        self._pending.remove(pending)
                raise
            response.plan = path
            self._report_success(plan, effort, shortfall, patient, settings, trials, notes,
                                 began)
        except (ValueError, PlanningError) as err:
            self._report_failure(str(err), request, patient, began)
        except Exception as err:   # keep serving whatever went wrong
            self.get_logger().error(traceback.format_exc())
            self._report_failure(f'internal error: {type(err).__name__}: {err}', request,
                                 patient, began)
        return response

    def _publish_checked(self, trajectory, plan, effort, settings):
        """Publish a trajectory of ours (~/identify's) once _check_publishable passes."""
        self._check_publishable(trajectory, plan.patient, settings)
        with self._publishing:
            if not self._active:
                raise RequestError(INACTIVE)
            self._trajectory_pub.publish(trajectory)

    @staticmethod
    def _check_publishable(trajectory, patient, settings):
        """
        Refuse a trajectory outside the safety envelope or one the controller would reject.

        The gate reads the message as it will be sent: every point finite,
        inside the range of motion and the joint-speed limit, and |effort|
        within the robot's torque limit (planning.check_envelope), then
        joint_trajectory_controller's acceptance rules.
        """
        try:
            t, q, qd, qdd, effort = joint_trajectory_to_arrays(trajectory, settings.joint_names)
            check_envelope(patient, t, q, qd, effort, qdd)
        except (ValueError, PlanningError) as err:
            raise PlanningError(f'refusing to publish: {err}') from None
        errors = validate_trajectory_msg(trajectory, list(settings.joint_names),
                                         effort_command_interface=settings.output_effort)
        if errors:
            raise PlanningError('refusing to publish: joint_trajectory_controller would reject '
                                f'the trajectory: {errors[0]}')

    def _report_success(self, plan, effort, shortfall, patient, settings, trials, notes,
                        began):
        assist = np.max(np.abs(effort), axis=0)
        values = {
            'patient': patient.name, 'solver': plan.solver, 'cost_function': plan.cost_name,
            'cost': plan.cost, 'solve_time': plan.solve_time,
            'iterations': plan.iterations, 'converged': plan.converged,
            'duration': plan.duration, 'samples': int(plan.t.size),
            'peak_speed': plan.metrics.peak_speed,
            'peak_speed_time_percent': plan.metrics.peak_time_percent,
            'max_overshoot': list(plan.detour.max_overshoot),
            'path_length_ratio': plan.detour.path_length_ratio,
            'dwell_fraction': plan.detour.dwell_fraction,
            'max_assist_torque': float(np.max(assist)),
            'max_assist_torque_shoulder': float(assist[0]),
            'max_assist_torque_elbow': float(assist[1]),
            'unmet_torque': float(np.max(shortfall.peak)),
            'unmet_torque_shoulder': float(shortfall.peak[0]),
            'unmet_torque_elbow': float(shortfall.peak[1]),
            'adaptation_trial': trials,
            'start_deg': np.degrees(plan.start).round(2).tolist(),
            'goal_deg': np.degrees(plan.goal).round(2).tolist(),
            'effort_published': settings.output_effort,
            'request_time': time.perf_counter() - began,
        }
        values.update(notes)
        message = (f'planned {plan.duration:.2f} s reach, cost {plan.cost:.3g}, peak speed '
                   f'{plan.metrics.peak_speed:.2f} m/s, max assist {np.max(assist):.2f} N m')
        if 'goal_moved' in notes:
            message += f", goal moved {notes['goal_moved'] * 1000.0:.0f} mm into reach"
        level = DiagnosticStatus.OK
        if shortfall:
            level = DiagnosticStatus.WARN
            message = f'{shortfall.message} ({message})'
            self.get_logger().warn(f'plan published with unmet torque: {shortfall.message}')
        self._diagnostics_pub.publish(diagnostic_array(
            self.get_clock().now().to_msg(), STATUS_NAME, self.get_fully_qualified_name(),
            level, message, values))
        self.get_logger().debug(message)

    def _report_failure(self, reason, request, patient, began):
        self.get_logger().error(f'plan request failed: {reason}')
        start, goal = request.start.pose.position, request.goal.pose.position
        values = {'reason': reason, 'patient': patient.name,
                  'start': 'joint_states' if request.start.header.frame_id == '' else
                  f'({start.x:.3f}, {start.y:.3f}) m',
                  'goal': f'({goal.x:.3f}, {goal.y:.3f}) m',
                  'request_time': time.perf_counter() - began}
        self._diagnostics_pub.publish(diagnostic_array(
            self.get_clock().now().to_msg(), STATUS_NAME, self.get_fully_qualified_name(),
            DiagnosticStatus.ERROR, reason, values))


class PlannerNode(_Planner, Node):
    """Serves ~/plan, publishes trajectories with assist-as-needed effort, adapts per trial."""

    def __init__(self, **kwargs):
        """
        Create the node; kwargs go to rclpy.node.Node (context, namespace, overrides...).

        Raises ValueError when the initial parameters are not a valid profile.
        """
        super().__init__(NODE_NAME, **kwargs)
        self._declare()
        self._load()
        self._open(self.create_publisher)
        self._active = True
        self._announce()


def is_managed(context=None):
    """
    Tell whether the ``managed`` parameter of this node is true in its ROS arguments.

    A short-lived probe node of the same name (no parameter services, no
    rosout) reads it, so --params-file sections and -p overrides count alike.
    """
    probe = Node(NODE_NAME, context=context, start_parameter_services=False,
                 enable_rosout=False)
    try:
        return bool(probe.declare_parameter('managed', False).value)
    finally:
        probe.destroy_node()


def make_node(**kwargs):
    """Create the planner node the ``managed`` parameter asks for."""
    if is_managed(kwargs.get('context')):
        from rehab_traj_planner.ros.managed_planner_node import ManagedPlannerNode
        return ManagedPlannerNode(**kwargs)
    return PlannerNode(**kwargs)


def main(args=None):
    """Run the rehab_traj_planner node until shutdown; return the exit code."""
    return run_node(make_node, args)
