"""
The ROS commands of ``python -m rehab_traj_planner``: serve, mock-robot and demo.

``argv`` is what follows the command, ROS arguments included
(``--ros-args --params-file FILE``, ``-p name:=value``, ``-r __ns:=/ns``).
``demo --bag DIR`` also records the planned trajectories and paths and the
mock robot's joint states as a ROS 2 bag (rehab_traj_planner.ros.bags).
"""

import argparse
import os
import sys
import time

import numpy as np

PATIENT_FILES = ('normal', 'flexor_tightness', 'flexor_tightness_left')
DEMO_PATIENTS = ('normal', 'flexor_tightness')   # the paper's two arms


def serve(argv):
    """
    Run the planner node (`ros2 run rehab_traj_planner planner_node`); returns the exit code.

    ``--managed`` runs the lifecycle node, as ``--ros-args -p managed:=true`` does.
    """
    from rehab_traj_planner.ros.planner_node import main
    argv = list(argv or [])
    if '--managed' in argv[:argv.index('--ros-args') if '--ros-args' in argv else None]:
        argv.remove('--managed')
        argv += ['--ros-args', '-p', 'managed:=true']
    return main(['rehab_traj_planner'] + argv)


def mock_robot(argv):
    """Run the mock robot node (`ros2 run rehab_traj_planner mock_robot`); exit code."""
    from rehab_traj_planner.ros.mock_robot_node import main
    return main(['mock_robot'] + list(argv or []))


def patient_file(name):
    """
    Find a patient parameter file (config/patients/NAME.yaml).

    The source tree is searched first (the venv's editable install), then
    the package's installed share directory (a colcon workspace).
    """
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    candidates = [os.path.join(package, os.pardir, 'config', 'patients', f'{name}.yaml')]
    if not os.path.isfile(candidates[0]):
        try:
            from ament_index_python.packages import get_package_share_directory
            share = get_package_share_directory('rehab_traj_planner')
            candidates.append(os.path.join(share, 'config', 'patients', f'{name}.yaml'))
        except (ImportError, LookupError, OSError, ValueError):
            pass
    for path in candidates:
        if os.path.isfile(path):
            return os.path.normpath(path)
    raise FileNotFoundError(f'patient file {name}.yaml not found in {candidates}')


def _set_remote(client_node, node_name, values, timeout=10.0):
    """Set parameters through a node's parameter services; raise if any is rejected."""
    from rclpy.parameter_client import AsyncParameterClient

    from rehab_traj_planner.ros.harness import as_overrides, wait_until
    remote = AsyncParameterClient(client_node, node_name)
    if not remote.wait_for_services(timeout_sec=timeout):
        raise RuntimeError(f'parameter services of {node_name} are not available')
    future = remote.set_parameters_atomically(as_overrides(values))
    if not wait_until(future.done, timeout):
        raise RuntimeError(f'no answer from the parameter service of {node_name}')
    result = future.result().result
    if not result.successful:
        raise RuntimeError(f'{node_name} rejected the parameters: {result.reason}')


class DemoRun:
    """Plan the 9 paper reaches for a patient over ROS and execute each on the mock robot."""

    def __init__(self, session, namespace):
        """Start the planner, the mock robot (as fast as possible) and a client."""
        from rclpy.parameter import Parameter

        from rehab_traj_planner.ros.mock_robot_node import MockRobotNode
        from rehab_traj_planner.ros.planner_node import PlannerNode
        from rehab_traj_planner.ros.harness import PlannerClient, wait_until
        context = session.context
        self.namespace = namespace
        # No planning_time_limit: the planner shares this Python process (and its GIL)
        # with the simulated robot, so its wall-clock solve time is not its own.
        self.planner = session.spin(PlannerNode(
            context=context, namespace=namespace,
            parameter_overrides=[Parameter('planning_time_limit', value=0.0)]))
        self.robot = session.spin(MockRobotNode(
            context=context, namespace=namespace,
            parameter_overrides=[Parameter('real_time_factor', value=0.0)]))
        self.planned = 0            # reaches planned (and executed) so far
        self.client = session.spin(PlannerClient(
            context, namespace=namespace, record=('diagnostics', 'reports', 'trajectories')))
        if not self.client.plan_client.wait_for_service(timeout_sec=10.0):
            raise RuntimeError('the planner service did not come up')
        wait_until(lambda: self.robot.count_publishers('rehab_traj_planner/joint_trajectory')
                   and self.planner.count_subscribers('tracking_error'), 10.0)

    def trial_end_ns(self):
        """Return the stamp (simulated clock, ns) of the last trial report, 0 if none."""
        report = self.client.last('reports')
        if report is None:
            return 0
        return report.header.stamp.sec * 10 ** 9 + report.header.stamp.nanosec

    def load_patient(self, path):
        """Switch the planner and the mock robot to a patient file, as a therapist would."""
        from rehab_traj_planner.model.patient import read_parameter_file
        values = read_parameter_file(path)
        for node in ('rehab_traj_planner', 'mock_robot'):
            _set_remote(self.client, f'{self.namespace}/{node}', values)
        return values

    def reach(self, start, goal, patient):
        """Plan start -> goal (joint postures) through ~/plan and execute it; returns a row."""
        from rehab_traj_planner.model.kinematics import forward_kinematics, hand_speed
        from rehab_traj_planner.ros.conversions import (diagnostic_values,
                                                        joint_trajectory_to_arrays,
                                                        path_to_arrays,
                                                        tracking_error_from_msg)
        client = self.client
        _set_remote(client, f'{self.namespace}/mock_robot',
                    {'initial_position': [float(v) for v in start]})
        client.reset_robot()
        hands = forward_kinematics(patient.arm, np.array([start, goal]))
        counts = {name: client.count(name)
                  for name in ('reports', 'plan_status', 'trial_status', 'trajectories')}
        response = client.plan(tuple(hands[0]), tuple(hands[1]))
        client.wait_for_count('plan_status', counts['plan_status'] + 1, 5.0)
        status = client.last('plan_status')
        if not response.plan.poses:
            raise RuntimeError(f'planning failed: {status.message}')
        self.planned += 1
        for name in ('trajectories', 'reports', 'trial_status'):
            if not client.wait_for_count(name, counts[name] + 1, 30.0):
                raise RuntimeError(f'no {name} message for the trial')
        values = diagnostic_values(status)
        trial = diagnostic_values(client.last('trial_status'))
        t, hand = path_to_arrays(response.plan)
        _, planned_q, planned_qd, _, _ = joint_trajectory_to_arrays(
            client.last('trajectories'), ('shoulder', 'elbow'))
        t_report, error, effort = tracking_error_from_msg(client.last('reports'),
                                                          ('shoulder', 'elbow'))
        executed = forward_kinematics(patient.arm, planned_q - error)
        speed = hand_speed(patient.arm, planned_q, planned_qd)
        return {'t': t, 'hand': hand, 'executed': executed, 'speed': speed, 'effort': effort,
                'duration': float(values['duration']), 'cost': float(values['cost']),
                'peak_percent': float(values['peak_speed_time_percent']),
                'peak_speed': float(values['peak_speed']),
                'max_assist': float(values['max_assist_torque']),
                'solve_ms': 1000.0 * float(values['solve_time']),
                'final_mm': 1000.0 * float(trial['final_hand_error']),
                'rms_deg': float(np.degrees(np.sqrt(np.mean(error ** 2)))),
                't_report': t_report}


def _table(name, rows):
    lines = [f'{name}',
             f"  {'reach':7s} {'T (s)':>6s} {'cost (N^2 m^2 s)':>17s} {'peak speed %':>13s} "
             f"{'max assist (N m)':>17s} {'final error (mm)':>17s} {'solve (ms)':>11s}"]
    for reach, row in rows:
        lines.append(f"  {reach:7s} {row['duration']:6.2f} {row['cost']:17.3f} "
                     f"{row['peak_percent']:13.1f} {row['max_assist']:17.2f} "
                     f"{row['final_mm']:17.2f} {row['solve_ms']:11.2f}")
    return '\n'.join(lines)


def _figures(out_dir, results, patients):
    """Write the demo's figures; returns their paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from rehab_traj_planner.model.kinematics import forward_kinematics, hand_mirror
    from rehab_traj_planner.model.muscles import PAPER_WORKSPACE, static_field_grid
    from rehab_traj_planner.model.postures import POSTURES

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    names = list(results)
    fig, axes = plt.subplots(1, len(names), figsize=(6.2 * len(names), 5.6), squeeze=False)
    for ax, name in zip(axes[0], names):
        patient = patients[name]
        if patient.muscles is not None:
            _, _, grid_hand, field = static_field_grid(patient.muscles, patient.arm)
            filled = ax.contourf(grid_hand[..., 0], grid_hand[..., 1], field, levels=20,
                                 cmap='viridis')
            fig.colorbar(filled, ax=ax, label='static field |tau_static| (N m)')
        else:
            (lo1, hi1), (lo2, hi2) = PAPER_WORKSPACE
            edge = np.concatenate([
                np.stack((np.linspace(lo1, hi1, 50), np.full(50, lo2)), -1),
                np.stack((np.full(50, hi1), np.linspace(lo2, hi2, 50)), -1),
                np.stack((np.linspace(hi1, lo1, 50), np.full(50, hi2)), -1),
                np.stack((np.full(50, lo1), np.linspace(hi2, lo2, 50)), -1)])
            outline = forward_kinematics(patient.arm, edge)
            ax.fill(outline[:, 0], outline[:, 1], color='0.93')
            ax.text(0.02, 0.02, 'no passive muscles: static field 0', transform=ax.transAxes)
        for k, (reach, row) in enumerate(results[name]):
            color = f'C{k % 10}'
            ax.plot(row['hand'][:, 0], row['hand'][:, 1], color=color, lw=1.8, label=reach)
            ax.plot(row['executed'][:, 0], row['executed'][:, 1], color=color, lw=1.0,
                    ls='--')
        for posture, q in POSTURES.items():
            x, y = forward_kinematics(patient.arm, np.array(q))
            ax.plot(x, y, 'ko', ms=4)
            ax.annotate(posture, (x, y), textcoords='offset points', xytext=(4, 4))
        ax.set_title(f'{name.replace("_", " ")}: hand paths\n(solid planned, dashed executed '
                     'on the mock robot)')
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_xlim(*sorted(np.array([-0.6, 0.75]) * hand_mirror(patient.arm)[0]))
        ax.set_ylim(-0.3, 0.75)
        ax.set_aspect('equal')
        ax.legend(fontsize=7, loc='upper right')
    paths.append(_save_figure(plt, fig, out_dir, 'demo_hand_paths.png'))

    fig, axes = plt.subplots(1, len(names), figsize=(6.2 * len(names), 4.2), squeeze=False,
                             sharey=True)
    for ax, name in zip(axes[0], names):
        for k, (reach, row) in enumerate(results[name]):
            ax.plot(100.0 * row['t'] / row['t'][-1], row['speed'], color=f'C{k % 10}',
                    label=f"{reach} ({row['duration']:.2f} s)")
        ax.set_title(f'{name.replace("_", " ")}: planned hand speed')
        ax.set_xlabel('time (% of duration)')
        ax.set_ylabel('hand speed (m/s)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    paths.append(_save_figure(plt, fig, out_dir, 'demo_speed_profiles.png'))

    fig, axes = plt.subplots(2, len(names), figsize=(6.2 * len(names), 6.0), squeeze=False,
                             sharex=True)
    for col, name in enumerate(names):
        for joint, label in enumerate(('shoulder', 'elbow')):
            ax = axes[joint][col]
            for k, (reach, row) in enumerate(results[name]):
                ax.plot(100.0 * row['t_report'] / row['t_report'][-1], row['effort'][:, joint],
                        color=f'C{k % 10}', label=reach)
            ax.set_title(f'{name.replace("_", " ")}: robot assist torque, {label}')
            ax.set_ylabel('N m')
            ax.grid(alpha=0.3)
        axes[1][col].set_xlabel('time (% of duration)')
    axes[0][0].legend(fontsize=7, ncol=3)
    paths.append(_save_figure(plt, fig, out_dir, 'demo_assistance.png'))
    return paths


def _save_figure(plt, fig, out_dir, file_name):
    """Lay out, write and close a demo figure; return its path."""
    fig.tight_layout()
    path = os.path.join(out_dir, file_name)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


class DemoRecorder:
    """
    Record a DemoRun's plans and joint states into a bags.BagRecorder.

    A node of its own in the session subscribes to the topics by the names
    the planner and the mock robot actually publish on (namespace and
    remappings resolved): the planner's ~/joint_trajectory and latched
    ~/hand_path, and the mock robot's joint_states.
    """

    # joint_states come in bursts (a whole trial at once when the mock robot runs as
    # fast as possible): keep them all until the recorder's executor takes them.
    JOINT_STATES_DEPTH = 10000

    def __init__(self, session, run, bag):
        """Subscribe the recorder node and wait until it sees every publisher."""
        from nav_msgs.msg import Path
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from rehab_traj_planner.ros.harness import wait_until
        self.bag = bag
        self.trajectory_topic = run.planner.resolve_topic_name('~/joint_trajectory')
        self.path_topic = run.planner.resolve_topic_name('~/hand_path')
        self.joint_states_topic = run.robot.resolve_topic_name('joint_states')
        self.types = {self.trajectory_topic: 'trajectory_msgs/msg/JointTrajectory',
                      self.path_topic: 'nav_msgs/msg/Path',
                      self.joint_states_topic: 'sensor_msgs/msg/JointState'}
        self.node = Node('demo_bag_recorder', context=session.context,
                         namespace=run.namespace)
        bag.record(self.node, self.trajectory_topic, JointTrajectory)
        bag.record(self.node, self.path_topic, Path, latched=True)
        self._last_state_ns = None
        bag.record(self.node, self.joint_states_topic, JointState,
                   QoSProfile(depth=self.JOINT_STATES_DEPTH), callback=self._on_state)
        session.spin(self.node)
        if not wait_until(lambda: all(self.node.count_publishers(topic)
                                      for topic in self.types), 10.0):
            raise RuntimeError(f'the bag recorder does not see the publishers of '
                               f'{", ".join(self.types)}')

    def _on_state(self, msg):
        self._last_state_ns = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec

    def wait_for(self, plans, until_ns, timeout=30.0):
        """
        Wait until the bag holds ``plans`` plans and the joint states up to ``until_ns``.

        ``until_ns`` is a joint_states header stamp (the mock robot's simulated
        clock), e.g. that of the last trial's tracking report: the recorder
        may still be working through a trial's burst of joint states when the
        trial is over. Return True if it caught up within ``timeout`` s.
        """
        from rehab_traj_planner.ros.harness import wait_until

        def done():
            counts = self.bag.counts
            last = self._last_state_ns
            return (counts.get(self.trajectory_topic, 0) >= plans
                    and counts.get(self.path_topic, 0) >= plans
                    and last is not None and last >= until_ns)
        return bool(wait_until(done, timeout))

    def summary(self):
        """Return the lines that describe the (closed) bag: path, storage and counts."""
        counts = self.bag.counts
        lines = [f'bag: {self.bag.path} ({self.bag.storage}), '
                 f'{sum(counts.values())} messages']
        width = max(len(topic) for topic in self.types)
        for topic, kind in self.types.items():
            lines.append(f'  {topic:{width}s} {counts.get(topic, 0):6d}  {kind}')
        return lines


def open_bag(path, storage='mcap'):
    """
    Open a new bags.BagRecorder at ``path`` for the demo.

    Like ``ros2 bag record -o``, refuse a path that exists, unless it is an
    empty directory (which the bag then takes): raise ValueError.
    """
    from rehab_traj_planner.ros.bags import BagRecorder
    if os.path.isdir(path) and not os.listdir(path):
        os.rmdir(path)
    elif os.path.exists(path):
        what = 'directory' if os.path.isdir(path) else 'file'
        raise ValueError(f'bag directory {path} already exists as a non-empty {what}: '
                         'give a new or empty directory')
    return BagRecorder(path, storage=storage)


def _reach_count(text):
    value = int(text)
    if not 1 <= value <= 9:
        raise argparse.ArgumentTypeError(f'must be 1 to 9, got {value}')
    return value


def demo(argv):
    """
    Plan and execute the 9 paper reaches for the normal and the tight arm over ROS 2.

    Starts the planner and the mock robot in this process, switches both to
    each patient file through their parameter services, plans each reach
    through ~/plan and executes it on the mock robot, prints the table,
    shows trial-to-trial adaptation on one reach and writes the figures.
    With --bag, records every plan (trajectory and hand path) and the mock
    robot's joint states, of all trials, as a ROS 2 bag.
    """
    from rehab_traj_planner.model.patient import patient_from_parameters
    from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES
    from rehab_traj_planner.ros.harness import RosSession, session_domain_id

    parser = argparse.ArgumentParser(prog='python -m rehab_traj_planner demo',
                                     description=demo.__doc__.strip().splitlines()[0])
    parser.add_argument('--out', default='out', help='folder for the figures (default out/)')
    parser.add_argument('--no-figures', action='store_true', help='print the tables only')
    parser.add_argument('--trials', type=int, default=5,
                        help='trials of the adaptation example (default 5, 0 to skip)')
    parser.add_argument('--patients', nargs='+', choices=PATIENT_FILES,
                        default=list(DEMO_PATIENTS),
                        help="patient files to run, in order (default: the paper's two)")
    parser.add_argument('--reaches', type=_reach_count, default=9,
                        help="plan only the first N of the paper's 9 reaches (default 9)")
    parser.add_argument('--bag', metavar='DIR',
                        help='record the plans and joint states as a ROS 2 bag in DIR '
                        '(new or empty)')
    parser.add_argument('--bag-storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='storage of the bag (default mcap)')
    argv = list(argv or [])
    split = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    args = parser.parse_args(argv[:split])
    reaches = PAPER_REACHES[:args.reaches]

    began = time.monotonic()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    results, patients = {}, {}
    ros_args = argv[split:] or ['--ros-args', '--log-level', 'warn']
    bag = open_bag(args.bag, args.bag_storage) if args.bag else None
    recorder = None
    try:
        with RosSession(domain_id=session_domain_id(11), args=['demo'] + ros_args) as session:
            run = DemoRun(session, f'/demo_{os.getpid()}')
            print(f'planner {run.planner.get_fully_qualified_name()} and mock robot '
                  f'{run.robot.get_fully_qualified_name()} started')
            if bag is not None:
                recorder = DemoRecorder(session, run, bag)
                print(f'recording {", ".join(recorder.types)} to the bag {bag.path}')
            for name in args.patients:
                path = patient_file(name)
                values = run.load_patient(path)
                patient = patient_from_parameters(values)
                patients[patient.name] = patient
                rows = []
                for start, goal in reaches:
                    row = run.reach(POSTURES[start], POSTURES[goal], patient)
                    rows.append((f'{start}-{goal}', row))
                results[patient.name] = rows
                print(_table(f'\n{patient.name} ({os.path.relpath(path)}): {len(rows)} paper '
                             'reaches planned through ~/plan, executed on the mock robot', rows))
            if args.trials > 0:
                _adaptation_example(run, list(patients.values())[-1], args.trials)
            if recorder is not None and not recorder.wait_for(run.planned, run.trial_end_ns()):
                print(f'warning: the bag misses some of the {run.planned} plans made or of '
                      'their joint states', file=sys.stderr)
    except KeyboardInterrupt:
        if bag is not None:         # keep what was recorded, as ros2 bag record does
            bag.close()
        raise
    except BaseException:
        if bag is not None:
            bag.abort()
        raise
    if bag is not None:
        bag.close()
        print()
        for line in recorder.summary():
            print(line)
    paths = [] if args.no_figures else _figures(args.out, results, patients)
    for path in paths:
        print(f'figure: {path}')
    print(f'demo finished in {time.monotonic() - began:.1f} s')
    return 0


def _adaptation_example(run, patient, trials):
    """Repeat S1-T3 with a simulated patient weaker than the profile and show the adaptation."""
    from rehab_traj_planner.model.postures import POSTURES
    _set_remote(run.client, f'{run.namespace}/mock_robot',
                {'simulated_patient.capacity_scale': 0.3})
    run.client.call(run.client.reset_adaptation_client, _trigger())
    print(f'\nadaptation (Emken et al. 2007, f = {patient.forgetting_factor:g}, g = '
          f'{patient.adaptation_gain:g} N m/rad): {patient.name}, S1-T3, simulated patient at '
          '30 % of the profile capacity')
    print(f"  {'trial':>5s} {'RMS error (deg)':>16s} {'final error (mm)':>17s} "
          f"{'max assist (N m)':>17s}")
    for k in range(trials):
        row = run.reach(POSTURES['S1'], POSTURES['T3'], patient)
        print(f"  {k + 1:5d} {row['rms_deg']:16.3f} {row['final_mm']:17.2f} "
              f"{row['max_assist']:17.2f}")
    _set_remote(run.client, f'{run.namespace}/mock_robot',
                {'simulated_patient.capacity_scale': 1.0})


def _trigger():
    from std_srvs.srv import Trigger
    return Trigger.Request()


if __name__ == '__main__':
    sys.exit(demo(sys.argv[1:]))
