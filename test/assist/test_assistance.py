"""Assist-as-needed feedforward and the Emken et al. (2007) trial-to-trial rule."""

import math

import numpy as np
import pytest

from rehab_traj_planner import plan_reach
from rehab_traj_planner.assist.assistance import (adapt, AdaptationMemory, assistance_shortfall,
                                                  patient_torque, robot_feedforward,
                                                  torque_deficit, unmet_torque)
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES, TABLE5_DURATIONS


def _patient(**assistance):
    values = {f'assistance.{k}': v for k, v in assistance.items()}
    return patient_from_parameters(values)


def test_deficit_is_the_torque_beyond_capacity():
    required = np.array([[1.0, -2.0], [5.0, -7.0], [-4.0, 3.0]])
    capacity = np.array([4.0, 3.0])
    np.testing.assert_allclose(torque_deficit(required, capacity),
                               [[0.0, 0.0], [1.0, -4.0], [0.0, 0.0]])
    np.testing.assert_allclose(patient_torque(required, capacity),
                               [[1.0, -2.0], [4.0, -3.0], [-4.0, 3.0]])
    # The patient's part and the deficit add up to the requirement.
    np.testing.assert_allclose(patient_torque(required, capacity)
                               + torque_deficit(required, capacity), required)
    with pytest.raises(ValueError, match='capacity'):
        torque_deficit(required, [-1.0, 1.0])


def test_feedforward_scales_with_level_and_never_exceeds_the_robot_limit():
    required = np.array([[10.0, -2.0], [30.0, -20.0], [-4.5, 3.5]])
    full = _patient(voluntary_capacity=[4.0, 3.0], level=1.0, max_robot_torque=[15.0, 10.0])
    np.testing.assert_allclose(robot_feedforward(required, full),
                               [[6.0, 0.0], [15.0, -10.0], [-0.5, 0.5]])
    half = _patient(voluntary_capacity=[4.0, 3.0], level=0.5, max_robot_torque=[15.0, 10.0])
    np.testing.assert_allclose(robot_feedforward(required, half),
                               [[3.0, 0.0], [13.0, -8.5], [-0.25, 0.25]])
    none = _patient(level=0.0)
    assert np.all(robot_feedforward(required, none) == 0.0)
    # A learned term adds to the model-based share, and the sum is saturated too.
    learned = np.array([[100.0, -100.0], [0.0, 0.0], [1.0, 1.0]])
    ff = robot_feedforward(required, full, learned)
    np.testing.assert_allclose(ff, [[15.0, -10.0], [15.0, -10.0], [0.5, 1.5]])
    assert np.all(np.abs(ff) <= full.max_robot_torque)
    with pytest.raises(ValueError, match='shape'):
        robot_feedforward(required, full, learned[:2])


def test_level_scales_the_learned_assistance_too():
    required = np.array([[10.0, -2.0], [30.0, -20.0], [-4.5, 3.5]])
    learned = np.array([[2.0, -2.0], [0.0, 0.0], [1.0, 1.0]])
    # Level 0 switches the assistance off, learned or not.
    off = _patient(voluntary_capacity=[4.0, 3.0], level=0.0)
    assert np.all(robot_feedforward(required, off, learned) == 0.0)
    # tau_robot = sat(a (d + u), tau_max).
    half = _patient(voluntary_capacity=[4.0, 3.0], level=0.5, max_robot_torque=[15.0, 10.0])
    np.testing.assert_allclose(robot_feedforward(required, half, learned),
                               [[4.0, -1.0], [13.0, -8.5], [0.25, 0.75]])


def test_unmet_torque_is_what_neither_the_patient_nor_the_robot_supplies():
    required = np.array([[10.0, -2.0], [30.0, -20.0], [-4.5, 3.5], [1.0, 0.0]])
    limited = _patient(voluntary_capacity=[4.0, 3.0], level=1.0, max_robot_torque=[2.0, 2.0])
    robot = robot_feedforward(required, limited)
    unmet = unmet_torque(required, limited, robot)
    np.testing.assert_allclose(unmet, [[4.0, 0.0], [24.0, -15.0], [0.0, 0.0], [0.0, 0.0]])
    # It closes the balance: patient (within capacity) + robot + unmet = required.
    np.testing.assert_allclose(patient_torque(required, limited.voluntary_capacity) + robot
                               + unmet, required)
    # Unlimited robot at level 1: nothing unmet; learned assistance beyond the deficit
    # (or where there is none) does not count as unmet.
    full = _patient(voluntary_capacity=[4.0, 3.0], level=1.0, max_robot_torque=[100.0, 100.0])
    deficit = torque_deficit(required, full.voluntary_capacity)
    learned = np.where(deficit != 0.0, np.sign(deficit), 1.0)
    assert np.all(unmet_torque(required, full, robot_feedforward(required, full)) == 0.0)
    assert np.all(unmet_torque(required, full,
                               robot_feedforward(required, full, learned)) == 0.0)
    assert not assistance_shortfall(required, full, robot_feedforward(required, full))
    # Half the assistance leaves half the deficit unmet.
    half = _patient(voluntary_capacity=[4.0, 3.0], level=0.5, max_robot_torque=[100.0, 100.0])
    np.testing.assert_allclose(
        unmet_torque(required, half, robot_feedforward(required, half)),
        0.5 * torque_deficit(required, half.voluntary_capacity))
    shortfall = assistance_shortfall(required, half, robot_feedforward(required, half))
    assert shortfall and not shortfall.robot_limited
    assert shortfall.message.startswith('with assistance.level 0.5 nobody supplies 13.0 N m '
                                        'of the shoulder torque this reach needs')


def test_the_robot_torque_limit_leaves_torque_unmet_on_a_tight_reach():
    # No excursion limit: the 1.5 s optimum below swings the shoulder 66 deg past its interval.
    patient = patient_from_parameters({**FLEXOR_TIGHTNESS.parameters, 'max_excursion': 0.0,
                                       'assistance.max_robot_torque': [2.0, 2.0]})
    plan = plan_reach(POSTURES['S3'], POSTURES['T3'], TABLE5_DURATIONS['S3', 'T3'], patient)
    robot = robot_feedforward(plan.tau, patient)
    shortfall = assistance_shortfall(plan.tau, patient, robot)
    assert shortfall and shortfall.robot_limited and shortfall.joint == 0
    # At level 1 the patient gives up to the capacity c and the robot up to 2 N m more, so
    # the peak unmet torque is max |tau| - c - 2 N m at each joint, where that is positive.
    expected = np.maximum(np.max(np.abs(plan.tau), axis=0) - patient.voluntary_capacity - 2.0,
                          0.0)
    assert expected[0] > expected[1] > 0.0
    np.testing.assert_allclose(shortfall.peak, expected, rtol=1e-12)
    assert shortfall.message == (
        f'the robot cannot supply {expected[0]:.1f} N m of the shoulder torque this reach '
        'needs (limit 2.0 N m): give the reach more time or raise assistance.max_robot_torque')
    # More time, less torque: the same reach in 1.5 s leaves much less unmet.
    slow = plan_reach(POSTURES['S3'], POSTURES['T3'], 1.5, patient)
    assert assistance_shortfall(slow.tau, patient, robot_feedforward(slow.tau, patient)).peak[
        0] < 2.0


def test_robot_supplies_only_what_the_patient_cannot():
    rng = np.random.default_rng(1)
    required = rng.normal(0.0, 6.0, size=(200, 2))
    patient = _patient(voluntary_capacity=[4.0, 3.0], level=1.0,
                       max_robot_torque=[100.0, 100.0])
    own = patient_torque(required, patient.voluntary_capacity)
    np.testing.assert_allclose(own + robot_feedforward(required, patient), required)
    # Wherever the patient can produce the torque alone, the robot adds nothing.
    inside = np.abs(required) <= patient.voluntary_capacity
    assert np.all(robot_feedforward(required, patient)[inside] == 0.0)


def test_emken_rule_values_and_limits():
    error = np.array([[0.1, -0.05], [0.0, 0.0], [1.0, 1.0]])
    u0 = np.array([[1.0, 1.0], [2.0, -2.0], [0.0, 0.0]])
    u1 = adapt(u0, error, 0.9, 20.0, [15.0, 10.0])
    np.testing.assert_allclose(u1, [[2.9, -0.1], [1.8, -1.8], [15.0, 10.0]])
    np.testing.assert_allclose(adapt(None, error, 0.9, 20.0, [100.0, 100.0]), 20.0 * error)
    with pytest.raises(ValueError, match='forgetting'):
        adapt(u0, error, 1.0, 20.0, [15.0, 10.0])
    with pytest.raises(ValueError, match='gain'):
        adapt(u0, error, 0.9, -1.0, [15.0, 10.0])


def test_assistance_grows_where_the_patient_falls_behind_and_fades_where_they_manage():
    t = np.linspace(0.0, 1.0, 101)
    behind = (t > 0.3) & (t < 0.6)
    error = np.zeros((t.size, 2))
    error[behind, 0] = 0.05       # the shoulder lags the plan mid-reach
    u = np.zeros_like(error)
    u[:, 1] = 2.0                 # assistance at the elbow that the patient no longer needs
    history = [u]
    for _ in range(8):
        u = adapt(u, error, 0.9, 20.0, [15.0, 10.0])
        history.append(u)
    shoulder = np.array([h[behind, 0].mean() for h in history])
    elbow = np.array([h[:, 1].mean() for h in history])
    assert np.all(np.diff(shoulder) > 0.0)                 # grows where behind
    np.testing.assert_allclose(shoulder[-1], 1.0 * (1 - 0.9 ** 8) / (1 - 0.9), rtol=1e-12)
    assert np.all(np.array([h[~behind, 0] for h in history]) == 0.0)
    np.testing.assert_allclose(elbow, 2.0 * 0.9 ** np.arange(9), rtol=1e-12)   # fades by f


def test_memory_keys_reaches_by_start_goal_and_duration():
    memory = AdaptationMemory(tolerance=0.01, duration_tolerance=1e-3)
    a, b, c = np.array([1.9, 1.57]), np.array([0.09, 0.44]), np.array([1.1, 1.57])
    t = np.linspace(0.0, 0.9, 91)
    error = np.full((t.size, 2), 0.01)
    learned, trials = memory.learned(a, b, 0.9, t)
    assert trials == 0 and np.all(learned == 0.0)
    h = memory.update(a, b, 0.9, t, learned, error, 0.9, 20.0, [15.0, 10.0])
    assert h.trials == 1
    # The same reach re-planned from a measured posture a little off still matches.
    learned, trials = memory.learned(a + 0.005, b - 0.005, 0.9, t)
    assert trials == 1
    np.testing.assert_allclose(learned, 0.2)
    memory.update(a + 0.005, b, 0.9, t, learned, error, 0.9, 20.0, [15.0, 10.0])
    assert memory.find(a, b, 0.9).trials == 2
    np.testing.assert_allclose(memory.learned(a, b, 0.9, t)[0], 0.9 * 0.2 + 0.2)
    # Another start, another duration: other reaches.
    assert memory.learned(c, b, 0.9, t)[1] == 0
    assert memory.learned(a, b, 0.8, t)[1] == 0
    assert len(memory) == 1
    # Resampled onto another grid of the same reach (e.g. another output rate).
    fine = np.linspace(0.0, 0.9, 181)
    np.testing.assert_allclose(memory.learned(a, b, 0.9, fine)[0], 0.38)
    memory.reset()
    assert len(memory) == 0


def test_memory_forgets_the_least_recently_used_reach():
    memory = AdaptationMemory(capacity=3)
    t = np.linspace(0.0, 0.5, 11)
    error = np.zeros((t.size, 2))
    goals = [np.array([0.1 * k, 0.5]) for k in range(5)]
    for goal in goals:
        memory.update(np.zeros(2), goal, 0.5, t, None, error, 0.9, 20.0, [15.0, 10.0])
    assert len(memory) == 3
    assert memory.find(np.zeros(2), goals[0], 0.5) is None
    assert memory.find(np.zeros(2), goals[4], 0.5) is not None
    with pytest.raises(ValueError, match='increasing'):
        memory.update(np.zeros(2), goals[0], 0.5, t[::-1], None, error, 0.9, 20.0,
                      [15.0, 10.0])


def test_default_profile_assistance_parameters():
    assert 0.0 <= NORMAL.forgetting_factor < 1.0
    assert NORMAL.adaptation_gain >= 0.0
    assert np.all(NORMAL.max_robot_torque > 0.0)
    assert math.isclose(NORMAL.assistance_level, 1.0)
