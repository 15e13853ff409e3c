"""
Conversions between the core library and ROS 2 messages and parameters.

* Plan -> trajectory_msgs/JointTrajectory (positions, velocities,
  accelerations, assist-as-needed effort) and hand path -> nav_msgs/Path.
* JointTrajectory -> arrays for the mock robot, and a TrialReport <->
  the tracking-error JointTrajectory the mock robot reports after a trial
  (errors, and the planned positions they refer to, which name the reach).
* diagnostic_msgs/DiagnosticArray for one status.
* Patient parameters: ParameterDescriptors built from patient.PARAMETERS,
  and the flat value snapshot patient_from_parameters() validates.
* The acceptance check of joint_trajectory_controller (ros2_controllers,
  Jazzy: JointTrajectoryController::validate_trajectory_msg), which the
  planner runs on every trajectory before it publishes it (and the mock
  robot on every trajectory it receives); check_planned_trajectory adds
  the planner's own promises, an independent check for the tests.
"""

import array
import math

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.parameter import Parameter
from rehab_traj_planner.model.patient import PARAMETERS
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

NS_PER_S = 1_000_000_000
FLOAT_EPSILON = float(np.finfo(np.float32).eps)   # JTC's zero-velocity test
PARAMETER_TYPES = {
    'double': Parameter.Type.DOUBLE, 'string': Parameter.Type.STRING,
    'bool': Parameter.Type.BOOL, 'integer': Parameter.Type.INTEGER,
    'double[]': Parameter.Type.DOUBLE_ARRAY, 'bool[]': Parameter.Type.BOOL_ARRAY,
    'string[]': Parameter.Type.STRING_ARRAY, 'integer[]': Parameter.Type.INTEGER_ARRAY}


# -- time ------------------------------------------------------------------

def to_nanoseconds(seconds):
    """Round seconds to integer nanoseconds."""
    return int(round(float(seconds) * NS_PER_S))


def duration_msg(seconds):
    """Return the builtin_interfaces/Duration of a non-negative number of seconds."""
    ns = to_nanoseconds(seconds)
    return Duration(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def time_msg(seconds):
    """Return the builtin_interfaces/Time of a non-negative number of seconds."""
    ns = to_nanoseconds(seconds)
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def stamp_seconds(stamp):
    """Return the seconds of a builtin Time or Duration message."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_nanoseconds(stamp):
    """Return the integer nanoseconds of a builtin Time or Duration message."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def float_array(values):
    """Return a float64 array.array (the fast path of message array fields)."""
    return array.array('d', np.ascontiguousarray(values, dtype=float).tobytes())


class MessageCache:
    """
    Trajectory points and poses kept from one plan to the next and refilled in place.

    Like the preallocated message of a realtime publisher, this avoids
    building hundreds of message objects for every request. Whoever uses it
    must be done with the previous messages (published, response sent)
    before asking for new ones: the planner's service callbacks run one at a
    time, and rclpy serialises a message when it is published or answered.
    """

    def __init__(self):
        """Start empty."""
        self._points = []
        self._poses = []

    def points(self, n):
        """Return n JointTrajectoryPoint objects."""
        while len(self._points) < n:
            self._points.append(JointTrajectoryPoint())
        return self._points[:n]

    def poses(self, n):
        """Return n PoseStamped objects."""
        while len(self._poses) < n:
            self._poses.append(PoseStamped())
        return self._poses[:n]


# -- plans -----------------------------------------------------------------

def _stamps(t):
    ns = np.round(np.asarray(t, dtype=float) * NS_PER_S).astype(np.int64)
    return (ns // NS_PER_S).tolist(), (ns % NS_PER_S).tolist()


def plan_to_joint_trajectory(plan, joint_names, effort=None, start=None, goal=None,
                             cache=None):
    """
    Build the JointTrajectory a joint_trajectory_controller executes for a Plan.

    ``header.stamp`` is zero (start on receipt); time_from_start is the
    plan's sample time; the first and last points are exactly ``start`` and
    ``goal`` (rad, default the plan's ends) at rest (velocities exactly 0.0).
    ``effort`` (n x 2, N m) fills the effort fields, None leaves them empty.
    ``cache`` (a MessageCache) reuses its point objects.
    """
    t = np.asarray(plan.t, dtype=float)
    q = np.array(plan.q, dtype=float)
    qd = np.array(plan.qd, dtype=float)
    qdd = np.asarray(plan.qdd, dtype=float)
    if start is not None:
        q[0] = start
    if goal is not None:
        q[-1] = goal
    qd[0] = 0.0
    qd[-1] = 0.0
    secs, nsecs = _stamps(t)
    msg = JointTrajectory()
    msg.joint_names = list(joint_names)
    points = cache.points(t.size) if cache is not None else [
        JointTrajectoryPoint() for _ in range(t.size)]
    rows = zip(q.tolist(), qd.tolist(), qdd.tolist(),
               effort.tolist() if effort is not None else [[]] * t.size, secs, nsecs)
    for point, (pos, vel, acc, eff, sec, nanosec) in zip(points, rows):
        point.positions = array.array('d', pos)
        point.velocities = array.array('d', vel)
        point.accelerations = array.array('d', acc)
        point.effort = array.array('d', eff)
        stamp = point.time_from_start
        stamp.sec, stamp.nanosec = sec, nanosec
    msg.points = points
    return msg


def hand_path_to_path(t, hand, frame_id, cache=None):
    """
    Build the nav_msgs/Path of a hand path (m), poses stamped with time from the start.

    Orientation is the identity. ``cache`` (a MessageCache) reuses its poses.
    """
    secs, nsecs = _stamps(t)
    hand = np.asarray(hand, dtype=float)
    msg = Path()
    msg.header.frame_id = frame_id
    poses = cache.poses(len(secs)) if cache is not None else [
        PoseStamped() for _ in secs]
    for pose, sec, nanosec, (x, y) in zip(poses, secs, nsecs, hand.tolist()):
        header = pose.header
        header.frame_id = frame_id
        header.stamp.sec, header.stamp.nanosec = sec, nanosec
        position = pose.pose.position
        position.x, position.y, position.z = x, y, 0.0
    msg.poses = poses
    return msg


def path_to_arrays(msg):
    """Return the times (s) and hand positions (m, n x 2) of a nav_msgs/Path."""
    t = np.array([stamp_seconds(p.header.stamp) for p in msg.poses])
    hand = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses]).reshape(-1, 2)
    return t, hand


def joint_trajectory_to_arrays(msg, joint_names):
    """
    Return t (s), q, qd, qdd, effort (n x 2 or None) in ``joint_names`` order.

    Raises ValueError when a joint is missing or a field has the wrong size.
    """
    names = list(msg.joint_names)
    try:
        order = [names.index(name) for name in joint_names]
    except ValueError:
        raise ValueError(f'trajectory joints {names} do not include {list(joint_names)}') \
            from None
    t = np.array([stamp_nanoseconds(p.time_from_start) for p in msg.points], dtype=float) / \
        NS_PER_S

    def field(name, required):
        rows = [getattr(p, name) for p in msg.points]
        if not required and all(len(r) == 0 for r in rows):
            return None
        if any(len(r) != len(names) for r in rows):
            raise ValueError(f'trajectory {name} must have {len(names)} values at every point')
        return np.array([[r[i] for i in order] for r in rows], dtype=float).reshape(-1, 2)
    return (t, field('positions', True), field('velocities', False),
            field('accelerations', False), field('effort', False))


# -- tracking reports --------------------------------------------------------

def tracking_report_to_msg(t, error, set_point, joint_names, velocity_error=None,
                           feedforward=None):
    """
    Build a tracking-error report, the JointTrajectory a trial is reported with.

    One point per executed trajectory sample, at its time_from_start ``t``
    (s): positions = the tracking error q_planned - q_measured (rad),
    velocities = qd_planned - qd_measured (rad/s, empty if None),
    accelerations = the planned positions ``set_point`` the error is measured
    from (rad; they name the reach, so the planner never credits a report to
    another reach of the same duration), effort = the robot feedforward
    applied (N m, empty if None). All arrays are n x 2 in joint order.
    """
    msg = JointTrajectory()
    msg.joint_names = list(joint_names)
    error = np.asarray(error, dtype=float)
    set_point = np.asarray(set_point, dtype=float)
    empty = np.zeros((len(t), 0))
    velocity_error = empty if velocity_error is None else np.asarray(velocity_error, float)
    feedforward = empty if feedforward is None else np.asarray(feedforward, float)
    points = []
    for i, ti in enumerate(t):
        point = JointTrajectoryPoint()
        point.positions = float_array(error[i])
        point.velocities = float_array(velocity_error[i])
        point.accelerations = float_array(set_point[i])
        point.effort = float_array(feedforward[i])
        point.time_from_start = duration_msg(ti)
        points.append(point)
    msg.points = points
    return msg


def trial_report_to_msg(report, joint_names):
    """Build the mock robot's tracking report of a simulation.TrialReport (see above)."""
    return tracking_report_to_msg(report.t, report.error, report.q_des, joint_names,
                                  report.velocity_error, report.feedforward)


def tracking_error_from_msg(msg, joint_names):
    """Return the times (s), position error (rad, n x 2) and feedforward of a report."""
    t, error, _, _, effort = joint_trajectory_to_arrays(msg, joint_names)
    return t, error, effort


def tracking_set_point_from_msg(msg, joint_names):
    """Return the planned positions (rad, n x 2) a report's errors refer to, None if absent."""
    return joint_trajectory_to_arrays(msg, joint_names)[3]


# -- diagnostics -------------------------------------------------------------

def diagnostic_array(stamp, name, hardware_id, level, message, values):
    """Build a DiagnosticArray of one status; ``values`` maps keys to printable values."""
    status = DiagnosticStatus()
    status.level = level
    status.name = name
    status.hardware_id = hardware_id
    status.message = message
    status.values = [KeyValue(key=str(k), value=_format(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def _format(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.9g}'
    if isinstance(value, (list, tuple, np.ndarray)):
        return ', '.join(_format(float(v)) if isinstance(v, (float, np.floating)) else str(v)
                         for v in value)
    return str(value)


def diagnostic_values(status):
    """Return a DiagnosticStatus's key values as a dict of strings."""
    return {kv.key: kv.value for kv in status.values}


# -- parameters --------------------------------------------------------------

def parameter_descriptor(description, kind, minimum=-math.inf, maximum=math.inf,
                         read_only=False, additional_constraints=''):
    """
    Build a ParameterDescriptor: description, type, range and read_only flag.

    A finite [minimum, maximum] becomes a FloatingPointRange for a double
    (rclpy enforces it on scalars); for arrays it is stated in the
    constraints, which the node's on-set callback enforces per element.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    descriptor.type = PARAMETER_TYPES[kind].value
    bounded = math.isfinite(minimum) and math.isfinite(maximum)
    if kind == 'double' and bounded:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(minimum), to_value=float(maximum), step=0.0)]
    constraints = [additional_constraints] if additional_constraints else []
    if bounded and kind == 'double[]':
        constraints.append(f'each value in [{minimum:g}, {maximum:g}]')
    descriptor.additional_constraints = '; '.join(constraints)
    return descriptor


def patient_parameter_descriptors(read_only=()):
    """Return (name, default, ParameterDescriptor) of each patient.PARAMETERS entry."""
    out = []
    for spec in PARAMETERS:
        locked = spec.name in read_only
        extra = []
        if spec.size:
            extra.append(f'exactly {spec.size} values')
        if spec.exclusive_minimum:
            extra.append(f'each value > {spec.minimum:g}')
        if spec.choices:
            extra.append(f"one of {', '.join(spec.choices)}")
        if locked:
            extra.append('read-only: locked by lock_safety_limits')
        descriptor = parameter_descriptor(spec.description, spec.kind, spec.minimum,
                                          spec.maximum, locked, '; '.join(extra))
        default = list(spec.default) if isinstance(spec.default, list) else spec.default
        out.append((spec.name, default, descriptor))
    return out


def declare_node_parameters(node, table):
    """Declare a node's own parameters: name -> (default, kind, description, min, max, ro)."""
    for name, (default, kind, description, low, high, read_only) in table.items():
        node.declare_parameter(name, default, parameter_descriptor(
            description, kind, low, high, read_only))


def declare_patient_parameters(node, read_only=()):
    """Declare every patient parameter on a node, with its descriptor (``read_only`` names)."""
    for name, default, descriptor in patient_parameter_descriptors(read_only):
        node.declare_parameter(name, default, descriptor)


def python_value(value):
    """Return a parameter value as plain Python (array.array -> list)."""
    if isinstance(value, array.array):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


def parameter_values(node, names, changes=()):
    """Return the node's values of ``names``, with ``changes`` (Parameters) applied."""
    values = {name: python_value(node.get_parameter(name).value) for name in names}
    for param in changes:
        if param.name in values:
            values[param.name] = python_value(param.value)
    return values


def patient_parameter_values(node, changes=()):
    """Return the node's flat patient parameters, with ``changes`` (Parameters) applied."""
    return parameter_values(node, [spec.name for spec in PARAMETERS], changes)


# -- joint states ------------------------------------------------------------

def joint_state_arrays(msg, joint_names):
    """
    Return positions and velocities (None if absent) of named joints in a JointState.

    Raises ValueError naming a missing joint or a malformed message.
    """
    names = list(msg.name)
    positions = list(msg.position)
    velocities = list(msg.velocity)
    q, qd = [], []
    for joint in joint_names:
        if joint not in names:
            raise ValueError(f"joint_states has no joint '{joint}' (it has {names})")
        i = names.index(joint)
        if i >= len(positions) or not math.isfinite(positions[i]):
            raise ValueError(f"joint_states has no valid position for '{joint}'")
        q.append(positions[i])
        if len(velocities) == len(names):
            qd.append(velocities[i])
    return np.array(q), (np.array(qd) if len(qd) == len(joint_names) else None)


# -- joint_trajectory_controller acceptance ---------------------------------

def validate_trajectory_msg(msg, joints, *, allow_partial_joints_goal=False,
                            allow_nonzero_velocity_at_trajectory_end=False,
                            allow_integration_in_goal_trajectories=False,
                            effort_command_interface=True, now_ns=None):
    """
    Say why joint_trajectory_controller (Jazzy) rejects a JointTrajectory; [] if it accepts.

    Mirrors JointTrajectoryController::validate_trajectory_msg with the
    controller's ``joints`` and its parameters: all controller joints named
    (unless partial goals are allowed), joint names non-empty and known,
    points non-empty, last point at rest (|v| <= float epsilon) unless
    allowed otherwise, a non-zero header stamp must not end in the past,
    time_from_start strictly increasing, positions of joint size at every
    point (velocities, accelerations and effort empty or of joint size), and
    effort only for a controller with an effort command interface.
    """
    errors = []
    names = list(msg.joint_names)
    points = list(msg.points)
    if not allow_partial_joints_goal and len(names) != len(joints):
        return ["Joints on incoming trajectory don't match the controller joints."]
    if not names:
        return ['Empty joint names on incoming trajectory.']
    if not points:
        return ['Empty trajectory received.']
    for name in names:
        if name not in joints:
            return [f"Incoming joint {name} doesn't match the controller's joints."]
    if not allow_nonzero_velocity_at_trajectory_end:
        for i, v in enumerate(points[-1].velocities):
            if abs(v) > FLOAT_EPSILON:
                return [f'Velocity of last trajectory point of joint {names[i]} is not zero: '
                        f'{v:.15f}']
    start_ns = stamp_nanoseconds(msg.header.stamp)
    if start_ns != 0 and now_ns is not None:
        end_ns = start_ns + stamp_nanoseconds(points[-1].time_from_start)
        if end_ns < now_ns:
            return ['Received trajectory with non-zero start time that ends in the past']
    previous = None
    count = len(names)
    for i, point in enumerate(points):
        current = stamp_nanoseconds(point.time_from_start)
        if i > 0 and current <= previous:
            return [f'Time between points {i - 1} and {i} is not strictly increasing, it is '
                    f'{previous * 1e-9:f} and {current * 1e-9:f} respectively']
        previous = current
        fields = (('positions', point.positions), ('velocities', point.velocities),
                  ('accelerations', point.accelerations))
        if allow_integration_in_goal_trajectories:
            if all(len(values) == 0 for _, values in fields):
                return ['The given trajectory has no position, velocity, or acceleration points.']
            for field, values in fields:
                if len(values) and len(values) != count:
                    errors.append(_mismatch(count, field, len(values), i))
        else:
            for field, values in fields:
                if (field == 'positions' or len(values)) and len(values) != count:
                    errors.append(_mismatch(count, field, len(values), i))
        if errors:
            return errors[:1]
        if not effort_command_interface and len(point.effort):
            return ['Trajectories with effort fields are only supported for controllers using '
                    "the 'effort' command interface."]
    return []


def _mismatch(count, field, size, i):
    return f'Mismatch between joint_names size ({count}) and {field} ({size}) at point #{i}.'


def check_planned_trajectory(msg, joint_names, start, goal, patient, with_effort=True):
    """
    Say why a planned JointTrajectory breaks this package's rules; [] if it keeps them.

    On top of the controller's acceptance (validate_trajectory_msg) the
    planner promises: header.stamp zero; the first point at 0 s exactly at
    ``start``; the last point exactly at ``goal`` with velocities exactly 0.0;
    positions, velocities and accelerations of joint size and finite at
    every point; every position inside the patient's range of motion and
    every velocity within their limit; effort present (and within the
    robot's torque limit) exactly when ``with_effort``.
    """
    errors = validate_trajectory_msg(msg, list(joint_names),
                                     effort_command_interface=with_effort)
    if errors:
        return errors
    if list(msg.joint_names) != list(joint_names):
        errors.append(f'joint names {list(msg.joint_names)} != {list(joint_names)}')
    if stamp_nanoseconds(msg.header.stamp) != 0:
        errors.append('header.stamp is not zero')
    points = msg.points
    if stamp_nanoseconds(points[0].time_from_start) != 0:
        errors.append('the first point is not at time_from_start 0')
    try:
        t, q, qd, qdd, effort = joint_trajectory_to_arrays(msg, joint_names)
    except ValueError as err:
        return errors + [str(err)]
    if qd is None or qdd is None:
        return errors + ['velocities and accelerations must be given at every point']
    if not all(np.all(np.isfinite(a)) for a in (q, qd, qdd)):
        errors.append('non-finite positions, velocities or accelerations')
    if start is not None and list(points[0].positions) != [float(v) for v in start]:
        errors.append(f'first point {list(points[0].positions)} is not the start {list(start)}')
    if list(points[-1].positions) != [float(v) for v in goal]:
        errors.append(f'last point {list(points[-1].positions)} is not the goal {list(goal)}')
    if list(points[-1].velocities) != [0.0] * len(joint_names):
        errors.append('last point velocities are not exactly 0.0')
    lower, upper = np.asarray(patient.rom_lower), np.asarray(patient.rom_upper)
    if np.any(q < lower) or np.any(q > upper):
        errors.append('positions leave the range of motion')
    if np.any(np.abs(qd) > np.asarray(patient.max_joint_velocity)):
        errors.append('velocities exceed the joint velocity limit')
    if with_effort:
        if effort is None:
            errors.append('effort missing')
        elif np.any(np.abs(effort) > np.asarray(patient.max_robot_torque) + 1e-12):
            errors.append('effort exceeds the robot torque limit')
    elif effort is not None:
        errors.append('effort present although output_effort is false')
    return errors
