"""
Benchmark (``make bench``): solver speed and accuracy on the paper's 18 reaches and a sweep.

Prints, per reach and arm, J and iterations of both solvers, the fast solver's
and plan_reach's median times, the cost error against a double-resolution
solution and the goal error of re-integrating the dynamics under the plan's
torque; then a random sweep of the planning domain (issue 10: starts and goals
anywhere in the range, 0.05-20 s, any muscle profile) by profile and duration
band; then random reaches with a hand corridor; then the ROS service
round-trip. Targets are checked and reported, not asserted in tests.
"""

import argparse
import dataclasses
import math
import statistics
import sys
import time

import numpy as np

from rehab_traj_planner.model.dynamics import forward_dynamics
from rehab_traj_planner.model.muscles import N_MUSCLES, PAPER_F0
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.planning import plan_reach, PlanningError, reach_problem
from rehab_traj_planner.solvers.fast import default_segments, solve_fast
from rehab_traj_planner.solvers.problem import ReachProblem
from scipy.integrate import solve_ivp

TARGET_MEDIAN_MS = {'normal': 1.2, 'flexor_tightness': 2.5}   # plan_reach, all checks
TARGET_MAX_MS = 20.0
SWEEP_TARGETS_MS = (5.0, 30.0, 100.0)   # plan_reach p50, p99, slowest over the sweep
SWEEP_BANDS = ((0.05, 0.5), (0.5, 2.0), (2.0, 8.0), (8.0, 20.0))   # s
TIME_LIMIT = 0.25   # s, a planning time limit the node might set


def _problem(patient, reach):
    start, goal = reach
    return ReachProblem(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[reach], patient.arm,
                        patient.muscles, patient.rom_lower, patient.rom_upper,
                        max_joint_velocity=patient.max_joint_velocity)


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
    print(f'{"arm":<17}{"reach":<7}{"J fast":>12}{"it":>4}{"ms":>7}{"plan":>7}{"rel.err":>9}'
          f'{"goal err":>10}{"J gradient":>12}{"it":>5}{"s":>7}{"dJ rel":>9}{"ratio":>8}')
    for patient in (NORMAL, FLEXOR_TIGHTNESS):
        times = []
        for reach in PAPER_REACHES:
            problem = _problem(patient, reach)
            fast = solve_fast(problem)
            seconds = _median_time(lambda: solve_fast(problem), repeats)
            start, goal = (POSTURES[name] for name in reach)
            plan_s = _median_time(lambda: plan_reach(start, goal, problem.duration, patient),
                                  repeats)
            times.append(plan_s)
            fine = solve_fast(problem, segments=2 * default_segments(problem))
            rel = abs(fast.cost - fine.cost) / fine.cost
            goal = _goal_error_deg(patient, reach)
            row = {'arm': patient.name, 'reach': '-'.join(reach), 'cost': fast.cost,
                   'iterations': fast.iterations, 'ms': seconds * 1e3, 'rel_error': rel,
                   'goal_error_deg': goal, 'converged': fast.converged, 'plan_ms': plan_s * 1e3}
            ok &= fast.converged and rel <= 1e-5 and goal <= 1e-4 and plan_s * 1e3 <= 20.0
            text = (f'{patient.name:<17}{row["reach"]:<7}{fast.cost:12.7f}{fast.iterations:4d}'
                    f'{seconds * 1e3:7.2f}{plan_s * 1e3:7.2f}{rel:9.1e}{goal:10.1e}')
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
        print(f'{patient.name}: plan_reach median {median_ms:.2f} ms (target {target} ms), '
              f'slowest {worst_ms:.2f} ms (target {TARGET_MAX_MS} ms): '
              f'{"met" if met else "MISSED"}', flush=True)
    return rows, ok


def _sweep_profile(kind, rng):
    """Return the patient of one sweep case: a shipped profile or random muscles."""
    if kind != 'random':
        return {'normal': NORMAL, 'flexor_tightness': FLEXOR_TIGHTNESS}[kind]
    enabled = [bool(v) for v in rng.random(N_MUSCLES) < 0.5]
    if not any(enabled):
        enabled[int(rng.integers(N_MUSCLES))] = True
    return patient_from_parameters({
        'patient_name': 'random',
        'muscles.enabled': enabled,
        'muscles.l0_scale': [float(v) for v in rng.uniform(0.8, 1.1, N_MUSCLES)],
        'muscles.f0': [float(f * k) for f, k in zip(PAPER_F0, rng.uniform(0.5, 2.0, N_MUSCLES))]})


def _sweep_posture(rng, patient):
    """Return a posture inside the range, each joint on its boundary one time in five."""
    q = rng.uniform(patient.rom_lower, patient.rom_upper)
    edge = np.where(rng.random(2) < 0.5, patient.rom_lower, patient.rom_upper)
    return np.where(rng.random(2) < 0.2, edge, q)


def sweep_cases(seed, count):
    """Draw the sweep's requests: (profile kind, patient, start, goal, duration)."""
    rng = np.random.default_rng(seed)
    kinds = ('normal', 'flexor_tightness', 'random')
    cases = []
    for i in range(count):
        kind = kinds[i % 3]
        patient = _sweep_profile(kind, rng)
        start = _sweep_posture(rng, patient)
        goal = _sweep_posture(rng, patient)
        while np.allclose(start, goal, atol=1e-6):
            goal = _sweep_posture(rng, patient)
        # Log-uniform in 0.05-20 s: half the cases are slower than 1 s.
        duration = float(np.exp(rng.uniform(np.log(0.05), np.log(20.0))))
        cases.append((kind, patient, start, goal, duration))
    return cases


def _percentile(values, p):
    return float(np.percentile(values, p)) if values else math.nan


def resolution_gaps(problem, plan):
    """
    Return |J - J2| / J2 of a plan for the nearer and for the warm double-resolution solve.

    Two solves at twice the default segments: warm from the plan, and cold from
    the usual initial guesses. Each that converges is a converged solution of
    the finer problem; they differ where the finer problem's interior point ends
    on another bound or local optimum (the warm one then often higher than the
    plan). The warm gap is the earlier rounds' measure: the cold solve's where
    the warm one does not converge. inf where neither converges.
    """
    segments = 2 * default_segments(problem)
    warm = solve_fast(problem, segments=segments, initial=plan)
    cold = solve_fast(problem, segments=segments)
    gaps = [abs(plan.cost - f.cost) / f.cost if f.converged else math.inf for f in (warm, cold)]
    return min(gaps), gaps[0] if warm.converged else gaps[1]


def _timed_plan(start, goal, duration, patient, repeats, clock=time.perf_counter):
    """Plan ``repeats`` times; return the plan (None if refused), its message, the least s."""
    least = math.inf
    for _ in range(repeats):
        began = clock()
        try:
            plan, message = plan_reach(start, goal, duration, patient), ''
        except PlanningError as err:
            plan, message = None, str(err)
        least = min(least, clock() - began)
        if plan is None:
            break
    return plan, message, least


def run_sweep(seed, count, repeats=1):
    """
    Plan every sweep request with plan_reach at 100 Hz; print the table; return targets met.

    Each request is timed ``repeats`` times and its least time kept: on a machine whose
    speed drifts, two versions of the code compare better so.
    """
    rows = []
    for kind, patient, start, goal, duration in sweep_cases(seed, count):
        plan, message, seconds = _timed_plan(start, goal, duration, patient, repeats)
        outcome = 'ok' if plan is not None else 'refused'
        fastest = float(np.max(np.abs(goal - start) / patient.max_joint_velocity))
        gap = warm_gap = math.nan
        if plan is not None:
            gap, warm_gap = resolution_gaps(reach_problem(patient, start, goal, duration), plan)
        # Refusing is right only if no path can do it: faster than the time-optimal bound.
        infeasible = duration <= fastest * (1.0 + 1e-6)
        rows.append({'kind': kind, 'duration': duration, 'ms': seconds * 1e3,
                     'outcome': outcome, 'infeasible': infeasible, 'gap': gap,
                     'warm_gap': warm_gap,
                     'message': message, 'detour': plan.detour if plan else None})
        if outcome == 'ok' and not gap <= 1e-5:
            print(f'  gap {gap:.1e} (warm {warm_gap:.1e}): {kind} {np.degrees(start).round(2)} -> '
                  f'{np.degrees(goal).round(2)} deg, {duration:.3f} s', flush=True)
        if outcome != 'ok' and not infeasible:
            print(f'  DEFECT: feasible request refused: {kind} {np.degrees(start).round(2)} -> '
                  f'{np.degrees(goal).round(2)} deg, {duration:.3f} s: {message}', flush=True)
    timing = f', least of {repeats}' if repeats > 1 else ''
    print(f'random sweep, seed {seed}, {count} requests (plan_reach at 100 Hz, all checks'
          f'{timing}):')
    print(f'{"profile":<17}{"duration s":<12}{"feasible":>9}{"converged":>10}{"refused":>8}'
          f'{"p50 ms":>8}{"p99 ms":>8}{"slowest":>9}{"gap J":>9}{">0.25 s":>8}')
    for kind in ('normal', 'flexor_tightness', 'random'):
        for low, high in SWEEP_BANDS:
            band = [r for r in rows if r['kind'] == kind and low <= r['duration'] < high]
            _print_band(kind, f'{low:g}-{high:g}', band)
    _print_band('all', '0.05-20', rows)
    _print_detours(rows)
    ms = [r['ms'] for r in rows if r['outcome'] == 'ok']
    defects = sum(r['outcome'] != 'ok' and not r['infeasible'] for r in rows)
    worst_gap = max((r['gap'] for r in rows if r['outcome'] == 'ok'), default=0.0)
    warm = [r['warm_gap'] for r in rows if r['outcome'] == 'ok']
    print(f'gap: {sum(not r["gap"] <= 1e-5 for r in rows if r["outcome"] == "ok")} plans over '
          f'1e-5 of the nearer double-resolution solve, worst {worst_gap:.1e}; of the warm '
          f'one alone (the measure before the refinement round): '
          f'{sum(not g <= 1e-5 for g in warm)} over, worst {max(warm, default=0.0):.1e}')
    p50, p99, slowest = _percentile(ms, 50), _percentile(ms, 99), max(ms, default=math.nan)
    met = (defects == 0 and worst_gap <= 1e-5 and p50 <= SWEEP_TARGETS_MS[0]
           and p99 <= SWEEP_TARGETS_MS[1] and slowest <= SWEEP_TARGETS_MS[2])
    print(f'sweep: {defects} feasible requests not planned, worst gap {worst_gap:.1e} '
          f'(target 1e-5), p50 {p50:.1f} ms, p99 {p99:.1f} ms, slowest {slowest:.1f} ms '
          f'(targets {SWEEP_TARGETS_MS[0]:g}/{SWEEP_TARGETS_MS[1]:g}/{SWEEP_TARGETS_MS[2]:g} ms): '
          f'{"met" if met else "MISSED"}', flush=True)
    return rows, met


def corridor_cases(seed, count):
    """Draw the corridor sweep's requests: (patient, start, goal, duration)."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(count):
        base = (NORMAL, FLEXOR_TIGHTNESS)[i % 2]
        patient = dataclasses.replace(base, hand_corridor=float(rng.uniform(0.02, 0.3)))
        start = rng.uniform(patient.rom_lower, patient.rom_upper)
        goal = rng.uniform(patient.rom_lower, patient.rom_upper)
        cases.append((patient, start, goal, float(rng.uniform(0.3, 6.0))))
    return cases


def run_corridor_sweep(seed, count):
    """
    Plan random reaches with a hand corridor; print outcomes and times; True if all converged.

    Corridors of 0.02-0.3 m, durations 0.3-6 s, the shipped profiles by turns,
    starts and goals anywhere in the range. A refusal naming the corridor says
    no path was found inside it; 'not converged' is a defect.
    """
    outcomes, ms = {'planned': 0, 'refused (corridor)': 0, 'refused (other)': 0,
                    'not converged': 0}, []
    for patient, start, goal, duration in corridor_cases(seed, count):
        began = time.perf_counter()
        try:
            plan_reach(start, goal, duration, patient)
            outcome = 'planned'
        except PlanningError as err:
            outcome = ('not converged' if 'did not converge' in str(err) else
                       'refused (corridor)' if 'corridor' in str(err) else 'refused (other)')
            if outcome == 'not converged':
                print(f'  DEFECT: {patient.name} {np.degrees(start).round(2)} -> '
                      f'{np.degrees(goal).round(2)} deg, {duration:.3f} s, corridor '
                      f'{patient.hand_corridor:.3f} m: {err}', flush=True)
        outcomes[outcome] += 1
        if outcome == 'planned':
            ms.append((time.perf_counter() - began) * 1e3)
    late = sum(m > TIME_LIMIT * 1e3 for m in ms)
    print(f'corridor sweep, seed {seed}, {count} requests: '
          + ', '.join(f'{k} {v}' for k, v in outcomes.items())
          + f'; planned p50 {_percentile(ms, 50):.1f} ms, p90 {_percentile(ms, 90):.1f} ms, '
          f'p99 {_percentile(ms, 99):.1f} ms, slowest {max(ms, default=math.nan):.1f} ms, '
          f'{late} over {TIME_LIMIT:g} s', flush=True)
    return outcomes['not converged'] == 0


def _print_detours(rows):
    """Print the detour report (issue 10) of the planned sweep requests by duration band."""
    print('detour report of the planned requests (max over the band; median in brackets):')
    print(f'{"duration s":<12}{"plans":>6}{"overshoot deg":>22}{"path length ratio":>22}'
          f'{"dwell fraction":>20}')
    for low, high in SWEEP_BANDS:
        found = [r['detour'] for r in rows if r['detour'] and low <= r['duration'] < high]
        if not found:
            continue
        over = [math.degrees(max(d.max_overshoot)) for d in found]
        ratio = [d.path_length_ratio for d in found]
        dwell = [d.dwell_fraction for d in found]
        print(f'{f"{low:g}-{high:g}":<12}{len(found):>6}'
              + ''.join(f'{max(v):>13.2f} ({_percentile(v, 50):5.2f})'
                        for v in (over, ratio, dwell)), flush=True)


def _print_band(kind, label, band):
    if not band:
        return
    done = [r for r in band if r['outcome'] == 'ok']
    ms = [r['ms'] for r in done]
    feasible = sum(not r['infeasible'] for r in band)
    gap = max((r['gap'] for r in done), default=math.nan)
    late = sum(r['ms'] > TIME_LIMIT * 1e3 for r in band)
    print(f'{kind:<17}{label:<12}{feasible:>9}{len(done):>10}{len(band) - len(done):>8}'
          f'{_percentile(ms, 50):8.1f}{_percentile(ms, 99):8.1f}{max(ms, default=math.nan):9.1f}'
          f'{gap:9.1e}{late:>8}', flush=True)


def _positive_int(text):
    """Parse a count of at least 1 for argparse."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be at least 1, got {value}')
    return value


def main(argv=None):
    """Run the benchmark; exit non-zero when a target is missed."""
    parser = argparse.ArgumentParser(prog='python -m rehab_traj_planner.paper.bench')
    parser.add_argument('--repeats', type=int, default=31, help='timed solves per reach')
    parser.add_argument('--no-gradient', action='store_true', help='skip the slow solver')
    parser.add_argument('--no-ros', action='store_true', help='skip the ROS round-trip')
    parser.add_argument('--seed', type=int, default=10, help='seed of the random sweep')
    parser.add_argument('--cases', type=int, default=150, help='requests in the random sweep')
    parser.add_argument('--no-sweep', action='store_true', help='skip the random sweep')
    parser.add_argument('--sweep-repeats', type=_positive_int, default=1,
                        help='time each sweep request this many times, keep the least')
    parser.add_argument('--corridor-cases', type=int, default=60,
                        help='random reaches with a hand corridor (0: none)')
    args = parser.parse_args(argv)
    _, ok = run_solvers(args.repeats, not args.no_gradient)
    if not args.no_sweep:
        ok &= run_sweep(args.seed, args.cases, args.sweep_repeats)[1]
    if args.corridor_cases > 0:
        ok &= run_corridor_sweep(args.seed, args.corridor_cases)
    if not args.no_ros:
        from rehab_traj_planner.ros import bench as bench_ros
        ok &= bool(bench_ros.main([]) in (0, None))
    print('all targets met' if ok else 'SOME TARGETS MISSED')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
