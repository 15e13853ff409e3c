"""The benchmark's sweep timing: the least of repeated plans, on a scripted clock."""

import itertools

import numpy as np
import pytest
from rehab_traj_planner.model.patient import NORMAL
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.paper import bench


def _scripted_clock(readings):
    calls = itertools.chain(readings, itertools.repeat(readings[-1]))
    return lambda: next(calls)


def test_a_request_timed_three_times_keeps_its_least_time():
    # Plans of 5, 2 and 7 s by the clock: the least, 2 s, is the request's time.
    clock = _scripted_clock([0.0, 5.0, 10.0, 12.0, 20.0, 27.0])
    plan, message, seconds = bench._timed_plan(POSTURES['S1'], POSTURES['T1'], 0.72, NORMAL, 3,
                                               clock)
    assert plan is not None and plan.converged and message == ''
    assert seconds == 2.0


def test_a_refused_request_is_timed_once():
    # 90 deg of elbow in 0.05 s is faster than any path within the 360 deg/s limit.
    clock = _scripted_clock([0.0, 3.0, 100.0, 100.5])
    start = np.radians([30.0, 30.0])
    plan, message, seconds = bench._timed_plan(start, start + np.radians([0.0, 90.0]), 0.05,
                                               NORMAL, 3, clock)
    assert plan is None and 'speed limit' in message
    assert seconds == 3.0


def test_a_sweep_timed_fewer_than_once_is_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(['--sweep-repeats', '0', '--no-gradient', '--no-ros', '--no-sweep'])
    assert 'must be at least 1, got 0' in capsys.readouterr().err
