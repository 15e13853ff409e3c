"""
The planner's ``~/identify`` service (std_srvs/Trigger): measure static holds, fit the muscles.

HoldIdentifier drives the arm to each hold posture in turn with the
planner's own trajectories (plan_reach within the patient's envelope, the
planner's pre-publish check, its ``~/joint_trajectory`` publisher). Once
joint_states show the arm within REACH_TOLERANCE of the hold, it lets the
arm settle for ``identify.settle_time`` s of robot time (the joint_states
stamps), then averages the measured position and effort of
``identify.average_time`` s of joint_states. The effort is the torque the
robot supplies to hold the relaxed arm: tau_static = -tau_muscles (eq. 15,
model-notes.md's sign). With every hold measured it fits the passive
muscles (model/identification.py) and reports the fit, its uncertainties
and its warnings in the response message and on ``/diagnostics`` (status
``rehab_traj_planner: identify``). The identified profile becomes the
planner's parameters only when ``identify.apply`` is true; it is written to
``identify.output_file`` (a ``--params-file`` for any node) when that is set.

The service runs in its own callback group and waits on joint_states that
its own subscription (another group) delivers, so the node must be spun by
a MultiThreadedExecutor (run_node does). A hold whose effort reaches the
robot's torque limit is dropped and named: a saturated effort is not the
holding torque.
"""

import collections
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rehab_traj_planner.assist.assistance import robot_feedforward
from rehab_traj_planner.model.identification import (default_hold_postures, identify,
                                                     write_holds_csv)
from rehab_traj_planner.model.muscles import MUSCLE_NAMES
from rehab_traj_planner.model.patient import write_parameter_file
from rehab_traj_planner.model.postures import default_duration
from rehab_traj_planner.planning import plan_reach, PlanningError
from rehab_traj_planner.ros.conversions import (declare_node_parameters, diagnostic_array,
                                                joint_state_arrays, parameter_values,
                                                plan_to_joint_trajectory, stamp_nanoseconds)
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

STATUS_NAME = 'rehab_traj_planner: identify'
MOVE_STRETCH = (1.0, 1.5, 2.0, 3.0)   # duration multiples tried for a move between holds
MAX_GRID = 10            # levels per joint of identify.grid
REACH_TOLERANCE = 0.2   # rad; a hold measured further from its posture was never reached
SATURATION = 0.999     # share of the robot torque limit at which an effort counts as saturated

# name: (default, kind, description, minimum, maximum, read_only)
IDENTIFY_PARAMETERS = {
    'identify.apply': (False, 'bool',
                       "Make the identified profile the planner's parameters after ~/identify; "
                       'false only reports it (and writes identify.output_file).',
                       -math.inf, math.inf, False),
    'identify.output_file': ('', 'string',
                             'Parameter file (/** section, for --params-file) the identified '
                             'profile is written to; empty writes none.',
                             -math.inf, math.inf, False),
    'identify.holds_file': ('', 'string',
                            'CSV file (th1_deg,th2_deg,tau1,tau2) the measured holds are '
                            'written to, for `python -m rehab_traj_planner identify`; empty '
                            'writes none.', -math.inf, math.inf, False),
    'identify.grid': ([4, 4], 'integer[]',
                      'Hold postures: shoulder levels x elbow levels (2..10 each) of a grid '
                      'over the range of motion, its outer levels 3 deg inside the bounds.',
                      -math.inf, math.inf, False),
    'identify.settle_time': (1.0, 'double',
                             'Robot time (joint_states stamps), s, the arm is left to settle '
                             'once it has arrived at a hold (within 0.2 rad, at or after the '
                             "move's planned end), before averaging.", 0.0, 30.0, False),
    'identify.average_time': (0.5, 'double',
                              'Robot time, s, of joint_states averaged at each hold.',
                              0.01, 30.0, False),
    'identify.rest_velocity': (0.01, 'double',
                               'Largest joint speed, rad/s, of every state averaged: the window '
                               'slides on until the arm is at rest (or identify.timeout).',
                               0.0, 1.0, False),
    'identify.fit_f0': (False, 'bool', "Fit F0 too; false holds it at the profile's.",
                        -math.inf, math.inf, False),
    'identify.timeout': (30.0, 'double',
                         'Longest wall-clock wait, s, for the joint_states of one hold.',
                         1.0, 600.0, False),
}


class IdentifyError(RuntimeError):
    """The holds could not be measured or fitted; the message says why."""


def joint_state_effort(msg, joint_names):
    """Return the effort (N m) of named joints in a JointState, or raise ValueError."""
    names, effort = list(msg.name), list(msg.effort)
    if len(effort) != len(names):
        raise ValueError('joint_states carries no effort: the robot must report the joint '
                         'torque it applies')
    values = np.array([effort[names.index(joint)] for joint in joint_names])
    if not np.all(np.isfinite(values)):
        raise ValueError('joint_states effort is not finite')
    return values


class HoldIdentifier:
    """Serves ~/identify for a PlannerNode; ``publish(trajectory, plan, effort, settings)``."""

    def __init__(self, node, publish):
        """Declare identify.*, subscribe joint_states and create ~/identify on ``node``."""
        self._node = node
        self._publish = publish
        try:
            declare_node_parameters(node, IDENTIFY_PARAMETERS)
        except ParameterException as err:
            raise ValueError(str(err)) from None
        self._states = collections.deque(maxlen=200000)   # (stamp ns, JointState)
        self._arrived = threading.Condition()
        self._busy = threading.Lock()
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        node.create_subscription(JointState, 'joint_states', self._on_joint_state, qos,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self._diagnostics_pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # Reentrant, so that a second call while one runs is answered at once (busy).
        node.create_service(Trigger, '~/identify', self._on_identify,
                            callback_group=ReentrantCallbackGroup())

    @property
    def busy(self):
        """Tell whether an identification is driving the arm now."""
        return self._busy.locked()

    def _on_joint_state(self, msg):
        with self._arrived:
            self._states.append((stamp_nanoseconds(msg.header.stamp), msg))
            self._arrived.notify_all()

    # -- measuring -----------------------------------------------------------

    def _latest(self, timeout):
        """Return the newest joint state (stamp ns, msg), waiting up to ``timeout`` s."""
        with self._arrived:
            if not self._arrived.wait_for(lambda: self._states, timeout):
                raise IdentifyError('no joint_states received: cannot identify (is the robot '
                                    'publishing, and the node spun by a MultiThreadedExecutor?)')
            return self._states[-1]

    def _first(self, predicate, timeout):
        """Wait for the first recorded state (stamp ns, msg) satisfying ``predicate``."""
        seen = [0]

        def found():
            states = self._states
            for k in range(seen[0], len(states)):
                if predicate(*states[k]):
                    return states[k]
            seen[0] = len(states)
            return None
        with self._arrived:
            return self._arrived.wait_for(found, timeout)

    def _not_reached(self, target, timeout, limit, joint_names):
        """Say why the arm did not reach a hold: the robot's torque limit, or no motion."""
        with self._arrived:
            last = self._states[-1][1] if self._states else None
        if last is None:
            return f'no joint_states within {timeout:g} s'
        q, _ = joint_state_arrays(last, joint_names)
        where = (f'the arm stays at ({math.degrees(q[0]):.0f}, {math.degrees(q[1]):.0f}) deg, '
                 f'{math.degrees(np.max(np.abs(q - target))):.0f} deg from it, after '
                 f'{timeout:g} s')
        try:
            effort = joint_state_effort(last, joint_names)
        except ValueError:
            effort = np.zeros(2)
        if np.any(np.abs(effort) >= limit):
            return (f'{where}, the robot at its torque limit ({np.round(effort, 2).tolist()} '
                    "N m): this patient's muscles need more to hold it; narrow the range of "
                    'motion or identify.grid')
        return f'{where}: is the robot executing ~/joint_trajectory?'

    def _measure(self, target, earliest, options, joint_names, limit):
        """
        Wait for the arm at ``target``, let it settle, average position and effort.

        Arrival is the first joint state stamped at or after ``earliest`` (ns,
        the move's planned end) within REACH_TOLERANCE of the target, so a
        robot that starts the move late is waited for. After settle_time the
        first average_time of states all at rest (joint speed <=
        rest_velocity) is averaged. Returns the mean position, the mean
        effort and the sample count.
        """
        timeout = options['identify.timeout']

        def at_target(stamp, msg):
            q, _ = joint_state_arrays(msg, joint_names)
            return stamp >= earliest and np.max(np.abs(q - target)) <= REACH_TOLERANCE
        try:
            arrival = self._first(at_target, timeout)
            if arrival is None:
                raise IdentifyError(self._not_reached(target, timeout, limit, joint_names))
            start = arrival[0] + int(options['identify.settle_time'] * 1e9)
            span = int(options['identify.average_time'] * 1e9)
            rest = options['identify.rest_velocity']
            deadline = time.monotonic() + timeout
            while True:
                end = start + span
                if self._first(lambda stamp, _: stamp >= end,
                               max(0.0, deadline - time.monotonic())) is None:
                    raise IdentifyError(f'the arm did not come to rest (joint speed <= '
                                        f'{rest:g} rad/s for {span * 1e-9:g} s) within '
                                        f'{timeout:g} s of arriving')
                with self._arrived:
                    window = [(stamp, msg) for stamp, msg in self._states
                              if start <= stamp <= end]
                arrays = [joint_state_arrays(m, joint_names) for _, m in window]
                moving = [stamp for (stamp, _), (_, qd) in zip(window, arrays)
                          if qd is not None and np.max(np.abs(qd)) > rest]
                if window and not moving:
                    break
                start = (moving[-1] + 1) if moving else end     # slide past the motion
            effort = np.array([joint_state_effort(m, joint_names) for _, m in window])
        except ValueError as err:
            raise IdentifyError(str(err)) from None
        q = np.array([a[0] for a in arrays])
        return q.mean(axis=0), effort.mean(axis=0), len(window)

    def _move(self, start, goal, patient, settings):
        """
        Plan start -> goal with the planner's settings and publish it; return its duration.

        Table 5's duration law first; a move that plan_reach refuses at that
        duration (too fast for the patient's speed limit when the shoulder
        moves at full extension, or crossing a range bound on the way) is
        given more time.
        """
        base = default_duration(start, goal, patient.arm)
        for stretch in MOVE_STRETCH:
            duration = base * stretch
            try:
                plan = plan_reach(start, goal, duration, patient=patient,
                                  solver=settings.solver, cost=settings.cost,
                                  rate=settings.output_rate)
                break
            except PlanningError:
                if stretch == MOVE_STRETCH[-1]:
                    raise
        effort = robot_feedforward(plan.tau, patient)
        trajectory = plan_to_joint_trajectory(plan, settings.joint_names,
                                              effort if settings.output_effort else None,
                                              start, goal)
        self._publish(trajectory, plan, effort, settings)
        return duration

    def measure_holds(self, patient, settings, options):
        """Drive to each hold and measure it; return postures, torques and notes."""
        grid = options['identify.grid']
        if len(grid) != 2 or not all(2 <= n <= MAX_GRID for n in grid):
            raise IdentifyError(f'identify.grid must be two level counts in 2..{MAX_GRID}, '
                                f'got {list(grid)}')
        postures = default_hold_postures(patient, grid)
        if self._node.count_subscribers('~/joint_trajectory') == 0:
            raise IdentifyError('nothing subscribes to ~/joint_trajectory: no robot to drive '
                                'to the holds')
        names = settings.joint_names
        stamp, msg = self._latest(options['identify.timeout'])
        try:
            now, _ = joint_state_arrays(msg, names)
        except ValueError as err:
            raise IdentifyError(str(err)) from None
        current = np.clip(now, patient.rom_lower, patient.rom_upper)
        limit = np.asarray(patient.max_robot_torque) * SATURATION
        q, tau, notes = [], [], []
        for i, target in enumerate(postures):
            label = (f'hold {i + 1} ({math.degrees(target[0]):.0f}, '
                     f'{math.degrees(target[1]):.0f} deg)')
            with self._arrived:
                self._states.clear()      # this hold's states only
            began = self._latest(options['identify.timeout'])[0]
            duration = 0.0
            if not np.allclose(current, target, atol=1e-6):
                try:
                    duration = self._move(current, target, patient, settings)
                except (ValueError, PlanningError) as err:
                    raise IdentifyError(f'{label}: {err}') from None
            current = target
            try:
                mean_q, mean_tau, count = self._measure(target, began + int(duration * 1e9),
                                                        options, names, limit)
            except IdentifyError as err:
                raise IdentifyError(f'{label}: {err}') from None
            if np.any(np.abs(mean_tau) >= limit):
                notes.append(f'{label} dropped: the effort {np.round(mean_tau, 2).tolist()} '
                             "N m reaches the robot's torque limit")
                continue
            q.append(mean_q)
            tau.append(mean_tau)
            self._node.get_logger().info(
                f'{label}: {count} joint states, holding torque '
                f'({mean_tau[0]:.3f}, {mean_tau[1]:.3f}) N m')
        if not q:
            raise IdentifyError('every hold was dropped: ' + '; '.join(notes))
        return np.array(q), np.array(tau), notes

    # -- the service ---------------------------------------------------------

    def _on_identify(self, request, response):
        if not self._busy.acquire(blocking=False):
            response.success = False
            response.message = 'an identification is already running'
            return response
        began = time.perf_counter()
        node = self._node
        patient, settings = node.patient, node.settings
        try:
            options = parameter_values(node, IDENTIFY_PARAMETERS)
            q, tau, notes = self.measure_holds(patient, settings, options)
            name = patient.name if patient.name.endswith('_identified') else \
                f'{patient.name}_identified'
            result = identify(q, tau, patient, fit_f0=options['identify.fit_f0'], name=name)
            response.success, response.message = self._conclude(result, notes, options,
                                                                began)
        except (IdentifyError, ValueError) as err:
            response.success, response.message = False, f'identification failed: {err}'
            node.get_logger().error(response.message)
            self._diagnose(DiagnosticStatus.ERROR, response.message,
                           {'reason': str(err), 'patient': patient.name,
                            'request_time': time.perf_counter() - began})
        finally:
            self._busy.release()
        return response

    def _conclude(self, result, notes, options, began):
        """Write, apply and report an identification; return (success, message)."""
        node = self._node
        warnings = notes + result.warnings
        values = {'patient': result.patient.name, 'holds': int(result.q.shape[0]),
                  'rms_residual': float(np.max(result.rms_residual)),
                  'max_residual': result.max_residual, 'sigma': result.sigma,
                  'rank': result.rank}
        parts = []
        for param, value, sd, ok in zip(result.names, result.values, result.uncertainty,
                                        result.identifiable):
            values[param] = float(value)
            values[param + '.uncertainty'] = float(sd)
            muscle = MUSCLE_NAMES[int(param.split('[')[1].rstrip(']'))]
            if ok:
                parts.append(f'{param} ({muscle}) {value:.4f} +- {sd:.4f}')
        enabled = result.parameters['muscles.enabled']
        values['muscles.enabled'] = [bool(v) for v in enabled]
        success = True
        written = options['identify.output_file']
        try:
            if written:
                write_parameter_file(written, result.parameters,
                                     f'Patient profile {result.patient.name}, identified by '
                                     f'~/identify from {result.q.shape[0]} static holds.')
            if options['identify.holds_file']:
                write_holds_csv(options['identify.holds_file'], result.q, result.tau)
        except (OSError, ValueError) as err:
            warnings.append(str(err))
            success = False
        applied = False
        if options['identify.apply']:
            outcome = node.set_parameters_atomically([
                Parameter(key, value=result.parameters[key])
                for key in ('patient_name', 'muscles.enabled', 'muscles.l0_scale',
                            'muscles.f0')])
            applied = outcome.successful
            if not applied:
                warnings.append(f'not applied: {outcome.reason}')
                success = False
        values.update(applied=applied, output_file=written or 'none',
                      warnings=' | '.join(warnings) or 'none',
                      request_time=time.perf_counter() - began)
        message = (f'identified {result.patient.name} from {result.q.shape[0]} holds: '
                   + '; '.join(parts) + f'; residual RMS {np.max(result.rms_residual):.3f} '
                   f"N m; {'applied' if applied else 'not applied'}"
                   + (f'; written to {written}' if written else ''))
        if warnings:
            message += '; warnings: ' + ' | '.join(warnings)
        level = DiagnosticStatus.OK if success and not warnings else DiagnosticStatus.WARN
        self._diagnose(level, message, values)
        node.get_logger().info(message)
        return success, message

    def _diagnose(self, level, message, values):
        node = self._node
        self._diagnostics_pub.publish(diagnostic_array(
            node.get_clock().now().to_msg(), STATUS_NAME, node.get_fully_qualified_name(),
            level, message, values))
