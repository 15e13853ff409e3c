"""The mock robot's physics: integration, impedance, feedforward and adaptation."""

import numpy as np
import pytest
from rehab_traj_planner import plan_reach
from rehab_traj_planner.assist.assistance import AdaptationMemory, robot_feedforward
from rehab_traj_planner.assist.simulation import (ArmSimulation, Impedance, Reference,
                                                  simulate_trial)
from rehab_traj_planner.model.dynamics import forward_dynamics
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import POSTURES, TABLE5_DURATIONS
from scipy.integrate import solve_ivp


def _plan(patient, reach=('S1', 'T3')):
    start, goal = reach
    return plan_reach(POSTURES[start], POSTURES[goal], TABLE5_DURATIONS[reach], patient)


def _reference(plan, effort=None):
    return Reference(plan.t, plan.q, plan.qd, plan.qdd, effort)


def test_quintic_reference_is_exact_for_a_quintic_motion():
    coef = np.array([[0.2, -0.1], [0.5, 0.3], [-0.4, 0.2], [1.0, -0.7], [-0.6, 0.5],
                     [0.1, -0.2]])

    def motion(t):
        powers = np.stack([t ** k for k in range(6)], axis=-1)
        d1 = np.stack([k * t ** max(k - 1, 0) for k in range(6)], axis=-1)
        d2 = np.stack([k * (k - 1) * t ** max(k - 2, 0) for k in range(6)], axis=-1)
        return powers @ coef, d1 @ coef, d2 @ coef
    t = np.linspace(0.0, 1.0, 11)
    ref = Reference(t, *motion(t))
    fine = np.linspace(0.0, 1.0, 997)
    for got, want in zip(ref.evaluate(fine), motion(fine)):
        np.testing.assert_allclose(got, want, atol=1e-12)
    q, qd, qdd = ref.evaluate([1.5])
    np.testing.assert_allclose(q[0], ref.q[-1])
    assert np.all(qdd == 0.0)
    with pytest.raises(ValueError, match='increasing'):
        Reference(t[::-1], *motion(t))


def test_a_trajectory_starting_later_begins_at_the_current_state():
    t = np.array([0.1, 0.2])
    q = np.array([[0.5, 1.0], [0.6, 1.1]])
    ref = Reference.from_state(t, q, None, None, None, np.array([0.4, 0.9]), np.zeros(2))
    np.testing.assert_allclose(ref.t, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(ref.q[0], [0.4, 0.9])


def test_rk4_matches_a_tight_reference_integration_of_the_passive_arm():
    # No robot, no patient torque: the tight arm released at T3 moves under its muscles
    # and damping only (eq. 18 with tau = 0).
    patient = FLEXOR_TIGHTNESS
    sim = ArmSimulation(patient, impedance=Impedance((0.0, 0.0), (0.0, 0.0)),
                        capacity=[0.0, 0.0], use_feedforward=False)
    q0 = np.array(POSTURES['T3'])
    sim.reset(q0)
    sim.advance(0.5)
    fit = solve_ivp(lambda t, x: np.concatenate((x[2:], forward_dynamics(
        patient.arm, x[:2], x[2:], np.zeros(2), patient.muscles))), (0.0, sim.time),
        np.concatenate((q0, np.zeros(2))), method='DOP853', rtol=1e-11, atol=1e-12)
    assert abs(sim.time - 0.5) < 1e-9
    np.testing.assert_allclose(sim.q, fit.y[:2, -1], atol=1e-7)
    np.testing.assert_allclose(sim.qd, fit.y[2:, -1], atol=1e-6)
    assert np.max(np.abs(sim.q - q0)) > 0.01     # the muscles did move the arm


def test_integration_rate_is_at_least_one_kilohertz():
    with pytest.raises(ValueError, match='1000 Hz'):
        ArmSimulation(NORMAL, rate=500.0)


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_a_patient_who_can_produce_the_plan_follows_it_open_loop(patient):
    # Unlimited capacity and no impedance: the simulated patient's own torque alone
    # (the plan's required torque, eq. 3) drives the arm along the plan.
    plan = _plan(patient)
    report = simulate_trial(patient, _reference(plan), capacity=[1e6, 1e6],
                            impedance=Impedance((0.0, 0.0), (0.0, 0.0)),
                            use_feedforward=False, settle_time=0.0)
    assert np.degrees(np.max(np.abs(report.error))) < 0.05
    assert report.final_hand_error < 5e-4


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_feedforward_tracks_better_than_pd_alone_and_reaches_the_goal(patient):
    plan = _plan(patient)
    effort = robot_feedforward(plan.tau, patient)
    assert np.max(np.abs(effort)) > 0.5          # the default patient needs help here
    with_ff = simulate_trial(patient, _reference(plan, effort))
    pd_only = simulate_trial(patient, _reference(plan, effort), use_feedforward=False)
    assert np.all(with_ff.rms_error < 0.2 * pd_only.rms_error)
    assert with_ff.rms_hand_error < 0.2 * pd_only.rms_hand_error
    assert with_ff.final_hand_error < 0.002
    assert np.degrees(np.max(np.abs(with_ff.settled_error))) < 0.1
    # The report is sampled at the trajectory's own times; e = planned - measured.
    np.testing.assert_array_equal(with_ff.t, plan.t)
    np.testing.assert_allclose(with_ff.error, with_ff.q_des - with_ff.q)
    np.testing.assert_allclose(with_ff.q_des, plan.q)


def test_robot_torque_respects_its_limit_even_with_stiff_gains():
    patient = FLEXOR_TIGHTNESS
    plan = _plan(patient, ('S3', 'T3'))
    effort = robot_feedforward(plan.tau, patient)
    # The arm starts far from the plan's start: the stiff PD asks for far too much.
    report = simulate_trial(patient, _reference(plan, effort), start=POSTURES['S1'],
                            capacity=[0.0, 0.0],
                            impedance=Impedance((5000.0, 5000.0), (50.0, 50.0)))
    assert np.all(np.abs(report.robot_torque) <= patient.max_robot_torque + 1e-12)
    assert np.all(np.abs(report.feedforward) <= patient.max_robot_torque + 1e-12)
    peak = np.max(np.abs(report.robot_torque), axis=0)
    assert np.any(np.isclose(peak, patient.max_robot_torque))   # it did saturate


def _trials(patient, plan, capacities):
    memory = AdaptationMemory()
    sim = ArmSimulation(patient)
    rows = []
    for capacity in capacities:
        sim.capacity = np.asarray(capacity)
        learned, _ = memory.learned(plan.start, plan.goal, plan.duration, plan.t)
        effort = robot_feedforward(plan.tau, patient, learned)
        sim.reset(plan.start)
        report = sim.run(_reference(plan, effort))
        memory.update(plan.start, plan.goal, plan.duration, plan.t, learned, report.error,
                      patient.forgetting_factor, patient.adaptation_gain,
                      patient.max_robot_torque)
        rows.append((float(np.sqrt(np.mean(report.error ** 2))),
                     float(np.sqrt(np.mean(effort ** 2)))))
    return np.array(rows)


@pytest.mark.parametrize('patient', [NORMAL, FLEXOR_TIGHTNESS], ids=lambda p: p.name)
def test_adaptation_cuts_the_error_over_five_trials(patient):
    # The simulated patient is weaker than the profile says: the model-based
    # feedforward falls short and the learned assistance makes up for it.
    plan = _plan(patient)
    weak = 0.3 * patient.voluntary_capacity
    rows = _trials(patient, plan, [weak] * 5)
    error, assistance = rows[:, 0], rows[:, 1]
    assert np.all(np.diff(error) < 0.0)
    assert error[-1] < 0.5 * error[0]
    assert np.all(np.diff(assistance) > 0.0)


def test_assistance_fades_once_the_patient_covers_the_need():
    patient = NORMAL
    plan = _plan(patient)
    weak, strong = 0.3 * patient.voluntary_capacity, 10.0 * patient.voluntary_capacity
    rows = _trials(patient, plan, [weak] * 5 + [strong] * 6)
    assistance = rows[:, 1]
    assert np.all(np.diff(assistance[5:]) < 0.0)        # fades trial after trial
    assert assistance[-1] < 0.4 * assistance[5]
    assert rows[-1, 0] < rows[5, 0]                     # and the patient tracks the plan


def test_pure_emken_assistance_decays_by_the_forgetting_factor():
    # The profile expects no deficit (a large capacity): all assistance is learned.
    # Once the patient manages alone, each trial keeps only f of it, plus g times the
    # error it caused.
    patient = patient_from_parameters({'assistance.voluntary_capacity': [200.0, 200.0]})
    plan = _plan(patient)
    weak, strong = 0.3 * NORMAL.voluntary_capacity, 1e6 * np.ones(2)
    rows = _trials(patient, plan, [weak] * 4 + [strong] * 5)
    assistance = rows[:, 1]
    assert assistance[0] == 0.0 and np.all(np.diff(assistance[:5]) > 0.0)
    error = rows[:, 0]
    assert np.all(np.diff(assistance[4:]) < 0.0)
    # u_k+1 = f u_k + g e_k, so by the triangle inequality of the RMS norm
    # rms u_k+1 >= f rms u_k - g rms e_k (the effort is u: no deficit, level 1). The
    # error the surplus assistance causes works against it: rms u_k+1 < f rms u_k.
    f, g = patient.forgetting_factor, patient.adaptation_gain
    kept, before = assistance[5:], assistance[4:-1]
    assert np.all(kept >= f * before - g * error[4:-1])
    assert np.all(kept < f * before)


def test_reset_drops_a_running_trial_and_holds_the_new_posture():
    patient = FLEXOR_TIGHTNESS
    sim = ArmSimulation(patient)
    plan = _plan(patient)
    sim.reset(plan.start)
    sim.execute(_reference(plan, robot_feedforward(plan.tau, patient)))
    sim.advance(0.2)
    assert sim.busy
    sim.reset(POSTURES['T2'])
    assert not sim.busy
    assert sim.advance(1.0) == []
    # Holding T2 against the tight muscles: static compensation keeps it there.
    assert np.degrees(np.max(np.abs(sim.q - POSTURES['T2']))) < 0.01
