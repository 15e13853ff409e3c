"""
ROS benchmark: the planning service's round trip, request to response with the plan published.

The planner node spins in an executor thread of this process, then runs
as its own process (``python -m rehab_traj_planner serve``); a client
node calls ~/plan for the 9 paper reaches in turn (hand positions, Table 5
durations) and times each call from call_async to the response, and to
the arrival of the published JointTrajectory. It reports p50 and p99 for
the normal and the flexor-tightness arm. Targets (normal arm): p50 <=
10 ms, p99 <= 30 ms. Run with ``python -m rehab_traj_planner.ros.bench``.
"""

import argparse
import os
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
    from rehab_traj_planner.ros.cli import patient_file
    domain = session_domain_id(8)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    server = subprocess.Popen(
        [sys.executable, '-m', 'rehab_traj_planner', 'serve', '--ros-args', '--params-file',
         patient_file(patient.name), '--log-level', 'warn'], env=env)
    try:
        with RosSession(domain_id=domain) as session:
            client = session.spin(PlannerClient(session.context, record=record))
            if not client.plan_client.wait_for_service(timeout_sec=30.0):
                raise RuntimeError('the planner process did not come up')
            wait_until(lambda: client.count_publishers('/diagnostics') > 0 and
                       client.count_publishers('rehab_traj_planner/joint_trajectory') > 0,
                       10.0)
            time.sleep(0.5)
            return _time_requests(client, patient, repeats, warmup)
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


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
    args = parser.parse_args([] if argv is None else argv)
    _, ok = run(print, repeats=args.repeats)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
