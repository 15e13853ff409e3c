"""Identification of the passive muscles from static holds (eq. 15)."""

import math

import numpy as np
import pytest
from rehab_traj_planner.model.identification import (default_hold_postures, holding_torque,
                                                     HoldModel, identify, read_holds_csv,
                                                     write_holds_csv)
from rehab_traj_planner.model.patient import (FLEXOR_TIGHTNESS, load_patient, NORMAL,
                                              PARAMETERS, patient_from_parameters,
                                              read_parameter_file, write_parameter_file)
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import plan_reach

# Every muscle stretched somewhere on the default grid, tight and loose ones mixed.
SCALES = [0.9, 1.05, 0.88, 1.0, 0.93, 1.1]
SIX = patient_from_parameters({'muscles.enabled': [True] * 6, 'muscles.l0_scale': SCALES})
NOISE = 0.1   # N m


def synthetic_holds(patient, noise=0.0, seed=0, q=None):
    q = default_hold_postures(patient) if q is None else q
    tau = holding_torque(patient, q)
    return q, tau + np.random.default_rng(seed).normal(0.0, noise, tau.shape)


def test_holding_torque_balances_the_muscles_with_the_notes_sign():
    # Eq. (3) at rest with no gravity: tau_hold + tau_muscles = 0. The stretched
    # pectoralis major (shoulder extended) pulls to flexion, so the robot pushes back (-).
    q = np.radians([[-20.0, 60.0]])
    assert holding_torque(FLEXOR_TIGHTNESS, q) == pytest.approx(
        -FLEXOR_TIGHTNESS.muscles.torque(q), abs=1e-12)
    assert holding_torque(FLEXOR_TIGHTNESS, q)[0, 0] < -1.0
    assert np.all(holding_torque(NORMAL, q) == 0.0)


def test_default_holds_are_a_4_by_4_grid_three_degrees_inside_the_range_corners():
    q = default_hold_postures(NORMAL)
    assert q.shape == (16, 2)
    for corner in ((NORMAL.rom_lower[0], NORMAL.rom_lower[1]),
                   (NORMAL.rom_upper[0], NORMAL.rom_upper[1])):
        assert np.min(np.max(np.abs(q - corner), axis=1)) == pytest.approx(math.radians(3.0))
    assert np.all(np.linalg.norm(np.diff(q, axis=0), axis=1) < math.radians(46.0))
    # Every muscle of SIX is stretched past l0 at two or more distinct lengths.
    lengths = SIX.muscles.lengths(q)
    for i in range(6):
        assert len(np.unique(np.round(lengths[lengths[:, i] > SIX.muscles.l0[i], i], 9))) >= 2


def test_partials_match_finite_differences():
    model = HoldModel.of(SIX)
    q = default_hold_postures(SIX)
    scale, f0 = np.array(SCALES), np.array(SIX.f0)
    d_scale, d_f0 = model.partials(q, [True] * 6, scale, f0)
    h = 1e-7
    for i in range(6):
        e = np.eye(6)[i]
        num_s = (model.torque(q, [True] * 6, scale + h * e, f0)
                 - model.torque(q, [True] * 6, scale - h * e, f0)) / (2 * h)
        num_f = (model.torque(q, [True] * 6, scale, f0 + 1e-3 * e)
                 - model.torque(q, [True] * 6, scale, f0 - 1e-3 * e)) / 2e-3
        assert d_scale[..., i] == pytest.approx(num_s, rel=1e-5, abs=1e-6)
        assert d_f0[..., i] == pytest.approx(num_f, rel=1e-6, abs=1e-9)


def test_known_scales_recovered_within_one_percent_without_noise():
    result = identify(*synthetic_holds(SIX), NORMAL)
    assert result.values == pytest.approx(SCALES, rel=0.01)
    assert result.values == pytest.approx(SCALES, abs=1e-6)   # in fact exactly
    assert np.all(result.identifiable) and result.rank == 6 and not result.warnings
    assert result.max_residual < 1e-8


def test_f0_fitted_too_where_the_data_support_it():
    result = identify(*synthetic_holds(SIX), NORMAL, fit_f0=True)
    assert result.names[6:] == [f'muscles.f0[{i}]' for i in range(6)]
    assert result.values == pytest.approx(SCALES + list(SIX.f0), rel=0.01)
    assert result.rank == 12


def test_slack_muscles_of_the_flexor_arm_are_named_and_left_out():
    result = identify(*synthetic_holds(FLEXOR_TIGHTNESS), NORMAL)
    assert result.values[[0, 2, 4]] == pytest.approx([0.9, 0.9, 0.9], rel=0.01)
    assert result.identifiable.tolist() == [True, False, True, False, True, False]
    assert np.all(np.isnan(result.uncertainty[[1, 3, 5]]))
    for name in ('posterior deltoid', 'triceps lateral head', 'triceps long head'):
        assert any(name in w and 'no hold stretches it' in w for w in result.warnings)
    assert result.patient.muscles_enabled == FLEXOR_TIGHTNESS.muscles_enabled
    q = np.random.default_rng(1).uniform(NORMAL.rom_lower, NORMAL.rom_upper, (200, 2))
    assert holding_torque(result.patient, q) == pytest.approx(
        holding_torque(FLEXOR_TIGHTNESS, q), abs=1e-6)


def test_noisy_estimates_lie_within_their_stated_uncertainty_over_many_seeds():
    z, sigma = [], []
    for seed in range(20):
        result = identify(*synthetic_holds(SIX, NOISE, seed), NORMAL)
        assert np.all(result.identifiable)
        z.extend((result.values - SCALES) / result.uncertainty)
        sigma.append(result.sigma)
    z = np.abs(z)
    # Gaussian coverage: 68 % within 1 sd, 99.7 % within 3 (120 estimates).
    assert 0.55 <= np.mean(z < 1.0) <= 0.82
    assert np.mean(z < 3.0) >= 0.97
    assert np.mean(sigma) == pytest.approx(NOISE, rel=0.15)


def test_noise_below_the_noise_floor_is_not_taken_for_a_muscle():
    result = identify(*synthetic_holds(FLEXOR_TIGHTNESS, NOISE, 4), NORMAL)
    # The noise stretches a muscle the arm does not have a little; it is dropped, named.
    assert any('below twice the residual noise' in w for w in result.warnings)
    assert result.identifiable.tolist() == [True, False, True, False, True, False]
    assert result.patient.muscles_enabled == FLEXOR_TIGHTNESS.muscles_enabled
    within = np.abs(result.values[[0, 2, 4]] - 0.9) / result.uncertainty[[0, 2, 4]]
    assert np.all(within < 4.0)


def test_one_elbow_angle_cannot_tell_the_elbow_antagonists_apart():
    tight = patient_from_parameters({'muscles.enabled': [True] * 6,
                                     'muscles.l0_scale': [0.9] * 6})
    q = np.column_stack((np.radians(np.linspace(-20.0, 120.0, 12)),
                         np.full(12, math.radians(67.5))))
    result = identify(*synthetic_holds(tight, q=q), NORMAL)
    assert result.rank == 5
    assert result.identifiable.tolist() == [True, True, False, False, True, True]
    assert np.all(np.isnan(result.uncertainty[[2, 3]]))
    (warning,) = [w for w in result.warnings if 'cannot tell apart' in w]
    assert 'brachialis' in warning and 'triceps lateral head' in warning
    assert 'pectoralis' not in warning


def test_one_posture_repeated_is_rank_deficient():
    q = np.repeat(np.radians([[30.0, 40.0]]), 12, axis=0)
    result = identify(*synthetic_holds(SIX, q=q), NORMAL)
    assert result.rank <= 2 and not np.any(result.identifiable)
    assert any('rank' in w for w in result.warnings)


def test_planning_with_the_identified_profile_matches_the_true_one():
    result = identify(*synthetic_holds(FLEXOR_TIGHTNESS), NORMAL)
    for start, goal, duration in (('S1', 'T3', 0.9), ('S3', 'T1', 0.66)):
        true = plan_reach(POSTURES[start], POSTURES[goal], duration, FLEXOR_TIGHTNESS)
        found = plan_reach(POSTURES[start], POSTURES[goal], duration, result.patient)
        assert abs(found.cost / true.cost - 1.0) < 0.01
        assert np.max(np.abs(found.q - true.q)) < 1e-4


def test_with_noisy_holds_the_cost_stays_within_its_propagated_uncertainty():
    # J is steep in l0 (eq. 12 is exponential): 0.1 N m of noise moves it by about 1 %,
    # as much as the covariance of the scales, propagated through J, predicts.
    result = identify(*synthetic_holds(FLEXOR_TIGHTNESS, NOISE, 6), NORMAL)
    tight = [0, 2, 4]
    cov = result.covariance[np.ix_(tight, tight)]
    start, goal, duration = POSTURES['S2'], POSTURES['T1'], 0.60
    true = plan_reach(start, goal, duration, FLEXOR_TIGHTNESS)
    found = plan_reach(start, goal, duration, result.patient)
    assert np.max(np.abs(found.q - true.q)) < math.radians(0.5)
    h = 1e-3
    grad = []
    for i in tight:
        scale = list(result.patient.l0_scale)
        scale[i] += h
        moved = patient_from_parameters({**result.parameters, 'muscles.l0_scale': scale})
        grad.append((plan_reach(start, goal, duration, moved).cost - found.cost) / h)
    sd = math.sqrt(np.array(grad) @ cov @ np.array(grad))
    assert 0.003 * true.cost < sd < 0.03 * true.cost
    assert abs(found.cost - true.cost) < 3.0 * sd


def test_identified_profile_file_is_complete_and_loads_back(tmp_path):
    result = identify(*synthetic_holds(SIX, NOISE, 0), NORMAL, name='measured')
    path = tmp_path / 'measured.yaml'
    write_parameter_file(path, result.parameters, 'identified')
    assert set(read_parameter_file(path)) == {spec.name for spec in PARAMETERS}
    loaded = load_patient(path)
    assert loaded.name == 'measured'
    assert loaded.l0_scale == pytest.approx(result.values)
    assert loaded.parameters == result.patient.parameters


def test_holds_csv_round_trip_and_errors(tmp_path):
    q, tau = synthetic_holds(SIX, NOISE, 1)
    path = tmp_path / 'holds.csv'
    write_holds_csv(path, q, tau)
    assert path.read_text().splitlines()[0] == 'th1_deg,th2_deg,tau1,tau2'
    q2, tau2 = read_holds_csv(path)
    assert q2 == pytest.approx(q, abs=1e-14) and tau2 == pytest.approx(tau, abs=1e-14)
    bad = tmp_path / 'bad.csv'
    bad.write_text('th1_deg,th2_deg,tau1,tau2\n10,20,0.5\n')
    with pytest.raises(ValueError, match='line 2: expected four numbers'):
        read_holds_csv(bad)
    bad.write_text('th1,th2,tau1,tau2\n10,20,0.5,1\n')
    with pytest.raises(ValueError, match='header th1_deg,th2_deg,tau1,tau2'):
        read_holds_csv(bad)
