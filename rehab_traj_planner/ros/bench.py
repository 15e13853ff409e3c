"""
ROS benchmark: the planning service's round trip, request to response with the plan published.

The planner node spins in an executor thread of this process, then runs
as its own process (``python -m rehab_traj_planner serve``); a client
node calls ~/plan for the 9 paper reaches in turn (hand positions, Table 5
durations) and times each call from call_async to the response, and to
the arrival of the published JointTrajectory. It reports p50 and p99 for
the normal and the flexor-tightness arm. Targets (normal arm): p50 <=
10 ms, p99 <= 30 ms. Run with ``python -m rehab_traj_planner.ros.bench``.

``--soak`` (``make soak``, not in CI) instead sends 2,000 random reaches
of the flexor-tightness arm (500 distinct ones, the same in each quarter),
one after another, to the planner running as
its own process, and reports its resident memory growth (target < 10 MB)
and the p99 latency of the last quarter against the first (target within
20 %), and how many requests hit ``planning_time_limit``.
"""

import argparse
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np

from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES
from rehab_traj_planner.ros.conversions import diagnostic_values
from rehab_traj_planner.ros.harness import (as_overrides, PlannerClient, RosSession,
                                            session_domain_id, wait_until)
from rehab_traj_planner.ros.planner_node import PlannerNode

TARGET_P50_MS = 10.0
TARGET_P99_MS = 30.0
SOAK_PLANS = 2000
SOAK_RSS_MB = 10.0       # most the planner's resident memory may grow over the soak
SOAK_P99_DRIFT = 0.20    # most the last quarter's p99 may exceed the first quarter's


def _requests(patient):
    out = []
    for start, goal in PAPER_REACHES:
        hands = forward_kinematics(patient.arm, np.array([POSTURES[start], POSTURES[goal]]))
        out.append((f'{start}-{goal}', tuple(hands[0]), tuple(hands[1])))
    return out


def _time_requests(client, patient, repeats, warmup):
    response, published, solve = [], [], []
    requests = _requests(patient)
    for round_index in range(warmup + repeats):
        for _, start, goal in requests:
            seen = client.count('trajectories')
            statuses = client.count('plan_status')
            began = time.perf_counter()
            result = client.plan(start, goal)
            answered = time.perf_counter()
            if not result.plan.poses:
                raise RuntimeError(f'plan failed: {client.last("plan_status").message}')
            if not client.wait_for_count('trajectories', seen + 1, 5.0):
                raise RuntimeError('the trajectory was not received')
            with client.lock:
                arrived = client.trajectories[-1][0]
            if not client.wait_for_count('plan_status', statuses + 1, 5.0):
                raise RuntimeError('the diagnostics were not received')
            if round_index >= warmup:
                response.append(answered - began)
                published.append(arrived - began)
                values = diagnostic_values(client.last('plan_status'))
                solve.append(float(values['solve_time']))
    return {'response': np.array(response), 'published': np.array(published),
            'solve': np.array(solve)}


def _planner_process(patient, domain):
    """Start ``python -m rehab_traj_planner serve`` for a patient on a domain of its own."""
    from rehab_traj_planner.ros.cli import patient_file
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return subprocess.Popen(
        [sys.executable, '-m', 'rehab_traj_planner', 'serve', '--ros-args', '--params-file',
         patient_file(patient.name), '--log-level', 'warn'], env=env)


def _stop(server):
    server.send_signal(signal.SIGINT)
    try:
        server.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        server.kill()
        server.wait()


def _connect(session, record):
    """Return a client of the planner process, once its service and topics are matched."""
    client = session.spin(PlannerClient(session.context, record=record))
    if not client.plan_client.wait_for_service(timeout_sec=30.0):
        raise RuntimeError('the planner process did not come up')
    wait_until(lambda: client.count_publishers('/diagnostics') > 0 and
               client.count_publishers('rehab_traj_planner/joint_trajectory') > 0, 10.0)
    time.sleep(0.5)
    return client


def resident_mb(pid):
    """Return a process's resident set size (VmRSS), MB."""
    with open(f'/proc/{pid}/status', encoding='ascii') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f'no VmRSS for process {pid}')


def random_reaches(patient, count, seed=11, margin=0.15, min_move=0.35):
    """Return ``count`` (start, goal) hand points (m) of random postures inside the range."""
    rng = np.random.default_rng(seed)
    lower = np.asarray(patient.rom_lower) + margin
    upper = np.asarray(patient.rom_upper) - margin
    out = []
    while len(out) < count:
        q = rng.uniform(lower, upper, size=(2, 2))
        if np.max(np.abs(q[1] - q[0])) >= min_move:
            hands = forward_kinematics(patient.arm, q)
            out.append((tuple(hands[0]), tuple(hands[1])))
    return out


def soak(plans=SOAK_PLANS, patient=FLEXOR_TIGHTNESS, report=print, warmup=50):
    """
    Send ``plans`` random reaches to the planner process; report memory and latency drift.

    Returns (figures, targets_met).
    """
    domain = session_domain_id(9)
    server = _planner_process(patient, domain)
    reasons = {}
    latency = []
    try:
        with RosSession(domain_id=domain) as session:
            client = _connect(session, ('diagnostics',))
            # The same reaches in every quarter, so that the quarters' latencies compare
            # the node over time, not one random sample of reaches with another.
            quarter = random_reaches(patient, plans // 4)
            reaches = quarter[:warmup] + quarter * 4
            for i, (start, goal) in enumerate(reaches):
                if i == warmup:
                    rss_start = resident_mb(server.pid)
                count = client.count('plan_status')
                began = time.perf_counter()
                response = client.plan(start, goal)
                if i >= warmup:
                    latency.append(time.perf_counter() - began)
                if not response.plan.poses:
                    client.wait_for_count('plan_status', count + 1, 5.0)
                    reason = re.sub(r'[-\d.]+', '#', client.last('plan_status').message)
                    reasons[reason] = reasons.get(reason, 0) + 1
            rss_end = resident_mb(server.pid)
    finally:
        _stop(server)
    latency = np.array(latency) * 1000.0
    quarter = len(latency) // 4
    p99_first = float(np.percentile(latency[:quarter], 99))
    p99_last = float(np.percentile(latency[-quarter:], 99))
    figures = {'plans': plans, 'rss_start_mb': rss_start, 'rss_end_mb': rss_end,
               'rss_growth_mb': rss_end - rss_start, 'p50_ms': float(np.median(latency)),
               'p99_first_quarter_ms': p99_first, 'p99_last_quarter_ms': p99_last,
               'failed': sum(reasons.values()), 'reasons': reasons,
               'time_limit_hits': sum(n for r, n in reasons.items()
                                      if r.startswith('no plan within'))}
    ok = (figures['rss_growth_mb'] < SOAK_RSS_MB
          and p99_last <= (1.0 + SOAK_P99_DRIFT) * p99_first)
    report(f'Soak: {plans} random {patient.name} reaches through ~/plan (planner in its own '
           f'process, after {warmup} warm-up requests)')
    report(f'  resident memory {rss_start:.1f} -> {rss_end:.1f} MB: growth '
           f"{figures['rss_growth_mb']:+.2f} MB [target < {SOAK_RSS_MB:g} MB]")
    report(f"  latency p50 {figures['p50_ms']:.2f} ms; p99 first quarter {p99_first:.2f} ms, "
           f'last quarter {p99_last:.2f} ms ({(p99_last / p99_first - 1.0) * 100.0:+.0f} %) '
           f'[target within {SOAK_P99_DRIFT * 100:.0f} %]')
    report(f"  failed requests {figures['failed']} (planning_time_limit hit "
           f"{figures['time_limit_hits']} times): {reasons or 'none'}")
    report(f"  {'targets met' if ok else 'TARGETS MISSED'}")
    return figures, ok


def measure(patient, repeats=30, warmup=3, process=False):
    """
    Time ~/plan for the 9 paper reaches, ``repeats`` rounds each (s).

    ``process`` False spins the planner in a thread of this process; True
    runs ``python -m rehab_traj_planner serve`` with the patient's file as
    a separate process. Returns a dict with 'response' (request to
    response), 'published' (request to the JointTrajectory's arrival) and
    'solve' (the solver's own time, from the diagnostics) arrays.
    """
    record = ('trajectories', 'diagnostics')
    if not process:
        with RosSession(domain_id=session_domain_id(7)) as session:
            namespace = f'/bench_{os.getpid()}'
            planner = session.spin(PlannerNode(
                context=session.context, namespace=namespace,
                parameter_overrides=as_overrides(patient.parameters)))
            client = session.spin(PlannerClient(session.context, namespace=namespace,
                                                record=record))
            if not client.plan_client.wait_for_service(timeout_sec=10.0):
                raise RuntimeError('the planner service did not come up')
            wait_until(lambda: planner.count_subscribers('~/joint_trajectory') > 0, 5.0)
            time.sleep(0.2)
            return _time_requests(client, patient, repeats, warmup)
    server = _planner_process(patient, session_domain_id(8))
    try:
        with RosSession(domain_id=session_domain_id(8)) as session:
            return _time_requests(_connect(session, record), patient, repeats, warmup)
    finally:
        _stop(server)


def run(report=print, repeats=30):
    """
    Measure both arms, in process and as a separate process; report with ``report``.

    Returns (figures, targets_met); the targets apply to the normal arm.
    """
    figures = {}
    ok = True
    report('ROS service round trip (~/plan, request -> response, the JointTrajectory '
           f'published first), 9 paper reaches x {repeats} rounds:')
    for process in (False, True):
        where = 'planner in its own process' if process else 'planner in a thread'
        for patient in (NORMAL, FLEXOR_TIGHTNESS):
            times = measure(patient, repeats=repeats, process=process)
            row = {}
            for key in ('response', 'published', 'solve'):
                values = times[key] * 1000.0
                row[key] = {'p50': float(np.percentile(values, 50)),
                            'p99': float(np.percentile(values, 99)),
                            'max': float(np.max(values))}
            figures[f'{patient.name}, {where}'] = row
            response, published = row['response'], row['published']
            line = (f'  {patient.name:17s} {where:27s} response p50 '
                    f"{response['p50']:6.2f} ms  p99 {response['p99']:6.2f} ms"
                    f"  | trajectory received p50 {published['p50']:6.2f} ms"
                    f"  | solver p50 {row['solve']['p50']:5.2f} ms")
            if patient is NORMAL:
                met = (row['response']['p50'] <= TARGET_P50_MS
                       and row['response']['p99'] <= TARGET_P99_MS)
                ok &= met
                verdict = 'met' if met else 'MISSED'
                line += (f'  [target p50 <= {TARGET_P50_MS:g}, p99 <= {TARGET_P99_MS:g} ms: '
                         f'{verdict}]')
            report(line)
    return figures, ok


def main(argv=None):
    """Command line entry point; exit code 0 when the normal-arm targets are met."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=30,
                        help='rounds over the 9 reaches per arm (default 30)')
    parser.add_argument('--soak', type=int, nargs='?', const=SOAK_PLANS, metavar='PLANS',
                        help=f'run the soak instead: PLANS random reaches (default '
                             f'{SOAK_PLANS})')
    args = parser.parse_args([] if argv is None else argv)
    if args.soak:
        _, ok = soak(args.soak)
        return 0 if ok else 1
    _, ok = run(print, repeats=args.repeats)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
