"""
Benchmark (``make bench``): solver speed and accuracy on the paper's 18 reaches.

Prints, per reach and arm, J and iterations of both solvers, the fast solver's
median time, its cost error against a high-resolution solution and the goal
error of re-integrating the dynamics under the plan's torque; then the ROS
service round-trip. Targets are checked and reported, not asserted in tests.
"""

import argparse
import statistics
import sys
import time

import numpy as np

from rehab_traj_planner.model.dynamics import forward_dynamics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.planning import plan_reach
from rehab_traj_planner.solvers.fast import default_segments, solve_fast
from rehab_traj_planner.solvers.problem import ReachProblem
from scipy.integrate import solve_ivp

TARGET_MEDIAN_MS = {'normal': 1.5, 'flexor_tightness': 5.0}
TARGET_MAX_MS = 20.0


def _problem(patient, reach):
    start, goal = reach
    return ReachProblem(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[reach], patient.arm,
                        patient.muscles, patient.rom_lower, patient.rom_upper)


def _median_time(func, repeats):
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        func()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def _goal_error_deg(patient, reach):
    """Re-integrate eq. (18) under the plan's own torque (DOP853, tight tolerances)."""
    start, goal = reach
    plan = plan_reach(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[reach], patient)

    def rhs(t, x):
        return np.concatenate((x[2:], forward_dynamics(patient.arm, x[:2], x[2:],
                                                       plan.torque_at(t)[0], patient.muscles)))
    sol = solve_ivp(rhs, (0.0, plan.duration), np.concatenate((plan.start, [0.0, 0.0])),
                    method='DOP853', rtol=1e-11, atol=1e-12)
    return float(np.degrees(np.abs(sol.y[:2, -1] - plan.goal)).max())


def run_solvers(repeats, with_gradient):
    """Time and check both solvers on the 18 reaches; return (rows, all targets met)."""
    ok = True
    rows = []
    gradient = None
    if with_gradient:
        from rehab_traj_planner.solvers.gradient import solve_gradient
        gradient = solve_gradient
    print(f'{"arm":<17}{"reach":<7}{"J fast":>10}{"it":>4}{"ms":>7}{"rel.err":>9}'
          f'{"goal err":>10}{"J gradient":>12}{"it":>5}{"s":>7}{"dJ rel":>9}{"ratio":>8}')
    for patient in (NORMAL, FLEXOR_TIGHTNESS):
        times = []
        for reach in PAPER_REACHES:
            problem = _problem(patient, reach)
            fast = solve_fast(problem)
            seconds = _median_time(lambda: solve_fast(problem), repeats)
            times.append(seconds)
            fine = solve_fast(problem, segments=2 * default_segments(problem))
            rel = abs(fast.cost - fine.cost) / fine.cost
            goal = _goal_error_deg(patient, reach)
            row = {'arm': patient.name, 'reach': '-'.join(reach), 'cost': fast.cost,
                   'iterations': fast.iterations, 'ms': seconds * 1e3, 'rel_error': rel,
                   'goal_error_deg': goal, 'converged': fast.converged}
            ok &= fast.converged and rel <= 1e-5 and goal <= 1e-4 and seconds * 1e3 <= 20.0
            text = (f'{patient.name:<17}{row["reach"]:<7}{fast.cost:10.5f}{fast.iterations:4d}'
                    f'{seconds * 1e3:7.2f}{rel:9.1e}{goal:10.1e}')
            if gradient is not None:
                began = time.perf_counter()
                slow = gradient(problem)
                slow_s = time.perf_counter() - began
                row.update(gradient_cost=slow.cost, gradient_iterations=slow.iterations,
                           gradient_s=slow_s, gradient_converged=slow.converged)
                diff = abs(slow.cost - fast.cost) / fast.cost
                ok &= slow.converged and diff <= 1e-4
                flag = '' if slow.converged else ' NOT CONVERGED'
                text += (f'{slow.cost:12.5f}{slow.iterations:5d}{slow_s:7.2f}{diff:9.1e}'
                         f'{slow_s / seconds:8.0f}{flag}')
            print(text, flush=True)
            rows.append(row)
        median_ms = statistics.median(times) * 1e3
        worst_ms = max(times) * 1e3
        target = TARGET_MEDIAN_MS[patient.name]
        met = median_ms <= target and worst_ms <= TARGET_MAX_MS
        ok &= met
        print(f'{patient.name}: fast median {median_ms:.2f} ms (target {target} ms), '
              f'slowest {worst_ms:.2f} ms (target {TARGET_MAX_MS} ms): '
              f'{"met" if met else "MISSED"}', flush=True)
    return rows, ok


def main(argv=None):
    """Run the benchmark; exit non-zero when a target is missed."""
    parser = argparse.ArgumentParser(prog='python -m rehab_traj_planner.paper.bench')
    parser.add_argument('--repeats', type=int, default=31, help='timed solves per reach')
    parser.add_argument('--no-gradient', action='store_true', help='skip the slow solver')
    parser.add_argument('--no-ros', action='store_true', help='skip the ROS round-trip')
    args = parser.parse_args(argv)
    _, ok = run_solvers(args.repeats, not args.no_gradient)
    if not args.no_ros:
        from rehab_traj_planner.ros import bench as bench_ros
        ok &= bool(bench_ros.main([]) in (0, None))
    print('all targets met' if ok else 'SOME TARGETS MISSED')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
