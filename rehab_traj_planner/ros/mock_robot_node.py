"""
The mock robot node `mock_robot`: the patient's arm on an impedance-controlled robot.

It closes the loop for tests and the demo without hardware:

* subscribes ``rehab_traj_planner/joint_trajectory`` (the planner's
  ``~/joint_trajectory`` in the same namespace; remap it for another
  planner). A trajectory is refused, as a real controller would, when it
  fails joint_trajectory_controller's acceptance rules or leaves the
  profile's safety envelope (planning.check_envelope: finite, inside the
  range of motion and the joint-speed limit, |effort| within the robot's
  torque limit; speeds from finite differences when the trajectory has
  none): the reason is logged and reported as ERROR on ``/diagnostics``,
  and the arm keeps doing what it did. A new trajectory replaces the one
  being executed.
* simulates the arm with the patient's passive muscles (simulation.py):
  the simulated patient's own torque follows the plan within their capacity
  (``simulated_patient.capacity_scale`` x the profile's voluntary capacity),
  the robot adds the trajectory's effort feedforward plus a PD impedance
  around the planned positions and velocities, integrated with RK4 at
  ``sim_rate`` Hz (>= 1 kHz);
* publishes ``joint_states`` (position, velocity, and the robot's torque as
  effort) every 1/``publish_rate`` s of simulated time, stamped with the
  simulated clock;
* runs in real time (``real_time_factor`` 1), faster (> 1) or as fast as
  possible (0: each trajectory is executed at once on receipt);
* after each trial (trajectory plus ``settle_time`` s of holding the goal)
  publishes the tracking report on ``tracking_error`` (JointTrajectory:
  positions = planned - measured position, velocities = planned - measured
  velocity, accelerations = the planned positions, which tell the planner
  which reach the report is of, effort = feedforward applied, at the
  trajectory's sample times; conversions.tracking_report_to_msg) and a
  status on ``/diagnostics``;
* service ``~/reset`` (std_srvs/srv/Trigger) puts the arm at rest at
  ``initial_position`` (the simulation's reset; set that parameter first);
* service ``~/stop`` (std_srvs/srv/Trigger) abandons the trajectory being
  executed, mid-way, and holds the current posture (no trial report).

The patient parameters are those of the planner (patient.PARAMETERS); they
come from ``--params-file`` (a ``/**`` or ``mock_robot`` section), from
``patient_file`` (a planner parameter file) or from live parameter changes.
They are the simulated patient's own, hidden from the planner: give the mock
robot a tightness (``muscles.*``) unlike the planner's profile and the
planner's ``~/identify`` measures it. The effort in ``joint_states`` is the
torque the robot applies, positive in the joint's direction: holding a
relaxed arm (``simulated_patient.capacity_scale`` 0) at rest it is the
static holding torque tau_static = -tau_muscles of eq. (15).
"""

import math
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.time import Time
from rehab_traj_planner.assist.simulation import ArmSimulation, HOLD_BLOCK, Impedance, Reference
from rehab_traj_planner.model.patient import patient_from_parameters, read_parameter_file
from rehab_traj_planner.planning import check_envelope, PlanningError
from rehab_traj_planner.ros.conversions import (
    declare_node_parameters, diagnostic_array, float_array, joint_trajectory_to_arrays,
    parameter_values, patient_parameter_descriptors, patient_parameter_values,
    trial_report_to_msg, validate_trajectory_msg)
from rehab_traj_planner.ros.harness import run_node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

NODE_NAME = 'mock_robot'
STATUS_NAME = 'mock_robot: trial'

# name: (default, kind, description, minimum, maximum, read_only)
NODE_PARAMETERS = {
    'joint_names': (['shoulder', 'elbow'], 'string[]',
                    'Names of the shoulder and elbow joints.', -math.inf, math.inf, True),
    'patient_file': ('', 'string',
                     'A planner patient parameter file (config/patients/*.yaml) whose values '
                     'initialise the patient parameters; empty for none.',
                     -math.inf, math.inf, True),
    'initial_position': ([math.radians(65.0), math.radians(90.0)], 'double[]',
                         'Posture, rad, the arm starts at and ~/reset puts it back to.',
                         -math.pi, math.pi, False),
    'publish_rate': (100.0, 'double', 'joint_states rate in simulated time, Hz.',
                     1.0, 1000.0, False),
    'sim_rate': (1000.0, 'double', 'Smallest RK4 integration rate, Hz (>= 1 kHz).',
                 1000.0, 100000.0, True),
    'real_time_factor': (1.0, 'double',
                         'Simulated seconds per wall-clock second; 0 runs each trajectory as '
                         'fast as possible on receipt.', 0.0, 100.0, False),
    'impedance.stiffness': ([60.0, 40.0], 'double[]',
                            'Robot PD stiffness around the planned positions, N m/rad.',
                            0.0, 10000.0, False),
    'impedance.damping': ([5.0, 3.0], 'double[]',
                          'Robot PD damping around the planned velocities, N m s/rad.',
                          0.0, 1000.0, False),
    'simulated_patient.capacity_scale': (1.0, 'double',
                                         "The simulated patient's true voluntary torque as a "
                                         "multiple of the profile's "
                                         'assistance.voluntary_capacity.', 0.0, 100.0, False),
    'use_feedforward': (True, 'bool',
                        'Apply the trajectory effort and static compensation; false is PD '
                        'alone.', -math.inf, math.inf, False),
    'settle_time': (0.3, 'double', 'Time the goal is held after a trajectory before the '
                    'trial is reported, s.', 0.0, 5.0, False),
    'goal_tolerance': (0.01, 'double', 'Hand distance from the goal after settling, m, above '
                       'which the trial status is WARN.', 0.0, 1.0, False),
}


class MockRobotNode(Node):
    """Simulates the patient's arm on the robot and reports each trial's tracking."""

    def __init__(self, **kwargs):
        """Create the node; kwargs go to rclpy.node.Node. Raises ValueError on a bad profile."""
        super().__init__(NODE_NAME, **kwargs)
        declare_node_parameters(self, NODE_PARAMETERS)
        from_file = {}
        patient_file = self.get_parameter('patient_file').value
        if patient_file:
            from_file = read_parameter_file(patient_file)
        for name, default, descriptor in patient_parameter_descriptors():
            self.declare_parameter(name, from_file.get(name, default), descriptor)
        patient = patient_from_parameters(patient_parameter_values(self))
        self._values = self._node_values()
        self._check_node_values(self._values)
        self._lock = threading.RLock()
        self.sim = ArmSimulation(patient, rate=self._values['sim_rate'])
        self._apply(patient, self._values)
        self.sim.reset(self._values['initial_position'])
        self._origin_ns = self.get_clock().now().nanoseconds
        self._wall_last = None
        self._target = 0.0
        self._last_stamp = None
        self._next_publish = 0.0
        self.trials = 0
        self.rejected = 0
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._state_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._report_pub = self.create_publisher(JointTrajectory, 'tracking_error', 10)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointTrajectory, 'rehab_traj_planner/joint_trajectory',
                                 self._on_trajectory, 10)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self._timer = self.create_timer(1.0 / self._values['publish_rate'], self._on_timer)
        self.get_logger().info(
            f"simulating patient '{patient.name}' at {self.sim.rate:.0f} Hz, real-time factor "
            f"{self._values['real_time_factor']:g}")

    # -- parameters ---------------------------------------------------------

    def _node_values(self, changes=()):
        return parameter_values(self, NODE_PARAMETERS, changes)

    @staticmethod
    def _check_node_values(values):
        for name in ('initial_position', 'impedance.stiffness', 'impedance.damping'):
            value = values[name]
            low, high = NODE_PARAMETERS[name][3:5]
            if len(value) != 2 or not all(math.isfinite(v) and low <= v <= high for v in value):
                raise ValueError(f'{name} must be two values in [{low:g}, {high:g}]')
        names = values['joint_names']
        if len(names) != 2 or len(set(names)) != 2 or not all(names):
            raise ValueError(f'joint_names must be two different names, got {names}')
        Impedance(values['impedance.stiffness'], values['impedance.damping'])

    def _apply(self, patient, values):
        with self._lock:
            sim = self.sim
            sim.patient = patient
            sim.impedance = Impedance(values['impedance.stiffness'], values['impedance.damping'])
            sim.capacity = values['simulated_patient.capacity_scale'] * np.asarray(
                patient.voluntary_capacity, dtype=float)
            sim.use_feedforward = values['use_feedforward']
            sim.settle_time = values['settle_time']
            self._values = values

    def _on_set_parameters(self, params):
        try:
            patient = patient_from_parameters(patient_parameter_values(self, params))
            values = self._node_values(params)
            self._check_node_values(values)
        except (ValueError, TypeError) as err:
            reason = f'rejected, the previous profile stays in force: {err}'
            self.get_logger().error(f'parameter change {reason}')
            return SetParametersResult(successful=False, reason=reason)
        rate_changed = values['publish_rate'] != self._values['publish_rate']
        self._apply(patient, values)
        if rate_changed:
            self._timer.timer_period_ns = int(1e9 / values['publish_rate'])
        return SetParametersResult(successful=True)

    @property
    def patient(self):
        """Return the simulated patient profile."""
        with self._lock:
            return self.sim.patient

    # -- simulation -----------------------------------------------------------

    def _stamp(self):
        return Time(nanoseconds=self._origin_ns + int(round(self.sim.time * 1e9))).to_msg()

    def _publish_state(self):
        sim = self.sim
        stamp = self._stamp()
        if self._last_stamp == stamp:
            return          # nothing new since the last joint state
        self._last_stamp = stamp
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(self._values['joint_names'])
        msg.position = float_array(sim.q)
        msg.velocity = float_array(sim.qd)
        msg.effort = float_array(sim.robot_torque)
        self._state_pub.publish(msg)

    def _on_block(self):
        if self.sim.time + 1e-9 >= self._next_publish:
            self._publish_state()
            period = 1.0 / self._values['publish_rate']
            self._next_publish = (math.floor(self.sim.time / period + 1e-6) + 1) * period

    def _publish_reports(self, reports):
        for report in reports:
            self.trials += 1
            msg = trial_report_to_msg(report, self._values['joint_names'])
            msg.header.stamp = self._stamp()
            self._report_pub.publish(msg)
            settled_hand = float(np.linalg.norm(
                self.sim.hand - report.hand_des[-1]))
            summary = report.as_dict()
            level = DiagnosticStatus.OK
            message = (f'trial {self.trials}: final error {report.final_hand_error * 1000:.1f} '
                       f'mm, settled {settled_hand * 1000:.1f} mm, RMS '
                       f'{np.degrees(np.max(report.rms_error)):.2f} deg')
            if settled_hand > self._values['goal_tolerance']:
                level = DiagnosticStatus.WARN
                message += ': goal missed'
            summary.update(trial=self.trials, settled_hand_error=settled_hand,
                           patient=self.sim.patient.name)
            self._diagnostics_pub.publish(diagnostic_array(
                self._stamp(), STATUS_NAME, self.get_fully_qualified_name(), level, message,
                summary))
            self.get_logger().info(message)

    def _on_timer(self):
        now = self.get_clock().now().nanoseconds
        with self._lock:
            last, self._wall_last = self._wall_last, now
            if last is None:
                return
            factor = self._values['real_time_factor']
            elapsed = (now - last) * 1e-9
            self._target = max(self._target, self.sim.time) + elapsed * (factor or 1.0)
            reports = self.sim.advance_to(self._target, self._on_block)
            self._publish_reports(reports)

    def _refuse(self, reason):
        """Log why a trajectory is not executed and report it as ERROR on /diagnostics."""
        message = f'trajectory rejected: {reason}'
        self.get_logger().error(message)
        self.rejected += 1
        self._diagnostics_pub.publish(diagnostic_array(
            self._stamp(), STATUS_NAME, self.get_fully_qualified_name(), DiagnosticStatus.ERROR,
            message, {'reason': reason, 'rejected': self.rejected,
                      'patient': self.sim.patient.name}))

    def _on_trajectory(self, msg):
        with self._lock:
            names = list(self._values['joint_names'])
            errors = validate_trajectory_msg(msg, names)
            if errors:
                self._refuse(errors[0])
                return
            try:
                t, q, qd, qdd, effort = joint_trajectory_to_arrays(msg, names)
                speed = qd
                if speed is None:    # a controller would interpolate; estimate the speeds
                    speed = np.gradient(q, t, axis=0) if t.size > 1 else np.zeros_like(q)
                check_envelope(self.sim.patient, t, q, speed, effort, qdd)
                reference = Reference.from_state(t, q, qd, qdd, effort, self.sim.q, self.sim.qd)
            except (ValueError, PlanningError) as err:
                self._refuse(str(err))
                return
            if self.sim.busy:
                self.get_logger().warn('a new trajectory replaces the one being executed')
            if self._values['real_time_factor'] > 0.0:
                self.sim.execute(reference)
                return
            report = self.sim.run(reference, self._on_block)
            self._publish_state()
            self._publish_reports([report])

    def _on_reset(self, request, response):
        with self._lock:
            q = self._values['initial_position']
            self.sim.reset(q)
            self.sim.advance(HOLD_BLOCK)        # hold it one block, then report the state
            self._publish_state()
        response.success = True
        response.message = (f'arm at rest at {math.degrees(q[0]):.1f}, '
                            f'{math.degrees(q[1]):.1f} deg')
        return response

    def _on_stop(self, request, response):
        with self._lock:
            moving = self.sim.busy
            self.sim.reset(self.sim.q.copy(), self.sim.qd.copy())   # hold here, drop the trial
            self._publish_state()
            q = self.sim.q
        response.success = True
        response.message = (f"{'stopped mid-trajectory' if moving else 'no trajectory running'}"
                            f': holding {math.degrees(q[0]):.1f}, {math.degrees(q[1]):.1f} deg')
        self.get_logger().info(response.message)
        return response


def main(args=None):
    """Run the mock_robot node until shutdown; return the exit code."""
    return run_node(MockRobotNode, args)
