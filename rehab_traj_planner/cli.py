"""
Command line: plan, field, identify, serve, mock-robot, demo and reproduce.

Angles are degrees only here, for humans; everything inside is in radians.
"""

import argparse
import json
import math
import re
import sys

import numpy as np

from rehab_traj_planner.model.muscles import static_field_grid
from rehab_traj_planner.model.patient import load_patient, NORMAL
from rehab_traj_planner.model.postures import default_duration, parse_posture
from rehab_traj_planner.planning import plan_reach, PlanningError, SOLVERS
from rehab_traj_planner.solvers.problem import COSTS


NEGATIVE_POSTURE = re.compile(r'^-\d[\d.]*,')


def _patient(path):
    return NORMAL if path is None else load_patient(path)


def _plan_command(args):
    patient = _patient(args.patient)
    start, goal = parse_posture(args.start), parse_posture(args.goal)
    duration = args.duration
    if duration is None:
        duration = default_duration(start, goal, patient.arm)
    plan = plan_reach(start, goal, duration, patient=patient, solver=args.solver,
                      cost=args.cost, rate=args.rate)
    if args.bag:
        from rehab_traj_planner.ros.bags import write_plan_bag
        write_plan_bag(args.bag, plan)
    if args.json:
        json.dump(plan.as_dict(), sys.stdout)
        sys.stdout.write('\n')
        return
    m = plan.metrics
    print(f'{args.start.strip()} -> {args.goal.strip()}  patient {plan.patient_name}  '
          f'solver {plan.solver}  '
          f'cost {plan.cost_name}')
    print(f'duration {plan.duration:.3f} s  J {plan.cost:.6g}  iterations {plan.iterations}  '
          f'solve {plan.solve_time * 1e3:.1f} ms')
    print(f'NC {m.nc:.4f}  MxC {m.mxc:.4f} m  MdC {m.mdc:.4f} m  TC {m.tc:.4f} m  '
          f'W {m.w:+.5f} m^2')
    print(f'peak speed {m.peak_speed:.3f} m/s at {m.peak_time_percent:.1f} %  '
          f'mean speed {m.mean_speed:.3f} m/s')
    over = np.degrees(plan.detour.max_overshoot)
    print(f'overshoot shoulder {over[0]:.1f} deg, elbow {over[1]:.1f} deg  path length ratio '
          f'{plan.detour.path_length_ratio:.3f}  dwell {plan.detour.dwell_fraction:.1%}')
    print(f'{"t (s)":>7} {"th1 (deg)":>10} {"th2 (deg)":>10} {"x (m)":>8} {"y (m)":>8} '
          f'{"v (m/s)":>8} {"tau1 (N m)":>11} {"tau2 (N m)":>11}')
    step = max(1, int(round(0.05 * args.rate)))
    rows = sorted(set(range(0, plan.t.size, step)) | {plan.t.size - 1})
    for i in rows:
        th = np.degrees(plan.q[i])
        print(f'{plan.t[i]:7.3f} {th[0]:10.2f} {th[1]:10.2f} {plan.hand[i, 0]:8.3f} '
              f'{plan.hand[i, 1]:8.3f} {plan.speed[i]:8.3f} {plan.tau[i, 0]:11.3f} '
              f'{plan.tau[i, 1]:11.3f}')


def _field_command(args):
    patient = _patient(args.patient)
    workspace = ((patient.rom_lower[0], patient.rom_upper[0]),
                 (patient.rom_lower[1], patient.rom_upper[1]))
    th1, th2, hand, field = static_field_grid(patient.muscles, patient.arm, workspace,
                                              (args.th1_points, args.th2_points))
    if args.json:
        json.dump({'patient': patient.name, 'th1': th1.tolist(), 'th2': th2.tolist(),
                   'hand': hand.tolist(), 'static_field': field.tolist(), 'unit': 'N m'},
                  sys.stdout)
        sys.stdout.write('\n')
        return
    print(f'static field |tau_static| (eq. 15), N m, patient {patient.name}; '
          f'max {field.max():.2f} N m')
    print('th1\\th2 ' + ''.join(f'{round(math.degrees(b)):7d}' for b in th2))
    for a, row in zip(th1, field):
        print(f'{round(math.degrees(a)):7d} ' + ''.join(f'{v:7.2f}' for v in row))


def _identify_command(args):
    from rehab_traj_planner.model.identification import identify, read_holds_csv
    from rehab_traj_planner.model.patient import write_parameter_file
    base = _patient(args.patient)
    q, tau = read_holds_csv(args.holds)
    name = args.name or f'{base.name}_identified'
    result = identify(q, tau, base, fit_f0=args.fit_f0, name=name)
    if args.out:
        write_parameter_file(args.out, result.parameters,
                             f'Patient profile {name}: muscles identified from {len(q)} static '
                             f'holds in {args.holds}\n(python -m rehab_traj_planner identify); '
                             f'residual RMS {np.max(result.rms_residual):.3f} N m.')
    if args.json:
        json.dump(dict(result.as_dict(), patient=name, out=args.out), sys.stdout)
        sys.stdout.write('\n')
        return
    print(f'identified from {len(q)} holds in {args.holds}, base profile {base.name}')
    print(result.table())
    if args.out:
        print(f'profile {name} written to {args.out}')


def _ros_command(name):
    def run(args):
        from rehab_traj_planner.ros import cli as ros_cli
        return getattr(ros_cli, name)(args.ros_args)
    return run


def _reproduce_command(args):
    from rehab_traj_planner.paper.reproduce import reproduce
    reproduce(args.out, quick=args.quick)


# The ROS commands parse their own options (ros/cli.py): name -> (function, help).
ROS_COMMANDS = {'serve': ('serve', 'run the ROS 2 planner node'),
                'mock-robot': ('mock_robot', 'run the ROS 2 mock robot node'),
                'demo': ('demo', 'plan and execute the paper reaches over ROS 2')}


def build_parser():
    """Build the argument parser of ``python -m rehab_traj_planner``."""
    parser = argparse.ArgumentParser(
        prog='python -m rehab_traj_planner',
        description='Patient-specific minimum-torque reaching trajectories (planar 2-link arm).')
    sub = parser.add_subparsers(dest='command', required=True)
    plan = sub.add_parser('plan', help='plan one reach and print it')
    plan.add_argument('start', help="start posture: S1-S3, T1-T3 or 'th1,th2' in degrees")
    plan.add_argument('goal', help="goal posture: S1-S3, T1-T3 or 'th1,th2' in degrees")
    plan.add_argument('--duration', type=float, help='seconds (default: Table 5, or the '
                      'duration law fitted to it)')
    plan.add_argument('--patient', help='patient parameter file (default: Table 1, no muscles)')
    plan.add_argument('--solver', choices=SOLVERS, default='fast')
    plan.add_argument('--cost', choices=COSTS, default='torque')
    plan.add_argument('--rate', type=float, default=100.0, help='output samples per second')
    plan.add_argument('--json', action='store_true', help='print the plan as one JSON object')
    plan.add_argument('--bag', help='also write the plan as a ROS 2 bag in this directory')
    plan.set_defaults(run=_plan_command)
    field = sub.add_parser('field', help='print the muscle static field on a workspace grid')
    field.add_argument('--patient', help='patient parameter file')
    field.add_argument('--json', action='store_true')
    field.add_argument('--th1-points', type=int, default=15)
    field.add_argument('--th2-points', type=int, default=10)
    field.set_defaults(run=_field_command)
    ident = sub.add_parser('identify', help='identify the passive muscles from static holds')
    ident.add_argument('holds', help='CSV file with columns th1_deg,th2_deg,tau1,tau2: '
                       'posture in degrees, torque (N m) the robot needed to hold the relaxed '
                       'arm there')
    ident.add_argument('--out', help='write the identified profile to this parameter file')
    ident.add_argument('--patient', help='base profile (arm, range, F0; default: Table 1)')
    ident.add_argument('--fit-f0', action='store_true', help='fit F0 too (default: held)')
    ident.add_argument('--name', help='patient_name of the profile (default: BASE_identified)')
    ident.add_argument('--json', action='store_true', help='print the fit as one JSON object')
    ident.set_defaults(run=_identify_command)
    for name, (func, text) in ROS_COMMANDS.items():
        ros = sub.add_parser(name, help=text)
        ros.add_argument('ros_args', nargs=argparse.REMAINDER,
                         help='further arguments, e.g. --ros-args --params-file FILE')
        ros.set_defaults(run=_ros_command(func))
    reproduce = sub.add_parser('reproduce', help="regenerate the paper's figures and tables")
    reproduce.add_argument('--out', default='out/reproduce', help='output directory')
    reproduce.add_argument('--quick', action='store_true', help='a reduced set, for tests')
    reproduce.set_defaults(run=_reproduce_command)
    return parser


def main(argv=None):
    """Run the command line; return the process exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ROS_COMMANDS:
        # argparse's REMAINDER drops a leading option ('demo --bag DIR'): hand everything
        # after a ROS command, --ros-args included, over to its own parser untouched.
        args = argparse.Namespace(run=_ros_command(ROS_COMMANDS[argv[0]][0]),
                                  ros_args=argv[1:])
    else:
        # A posture such as '-20,0' is a value, not an option: a leading space keeps
        # argparse from reading it as one (parse_posture strips it).
        argv = [' ' + a if NEGATIVE_POSTURE.match(a) else a for a in argv]
        args = build_parser().parse_args(argv)
    try:
        result = args.run(args)
    except (ValueError, PlanningError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2 if isinstance(err, ValueError) else 1
    return int(result or 0)
