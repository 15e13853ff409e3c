"""The arm and muscle model against the paper's tables and physical laws."""

import math
from pathlib import Path

import numpy as np
import pytest
from rehab_traj_planner import load_patient
from rehab_traj_planner.model.arm import arm_from_anthropometry, TABLE1
from rehab_traj_planner.model.dynamics import (forward_dynamics, inverse_dynamics,
                                               inverse_dynamics_curvature,
                                               inverse_dynamics_partials, kinetic_energy,
                                               mass_matrix, state_jacobians)
from rehab_traj_planner.model.kinematics import (forward_kinematics, hand_speed, hand_velocity,
                                                 inverse_kinematics, jacobian, UnreachableError)
from rehab_traj_planner.model.muscles import (muscle_lengths, PAPER_GEOMETRY, PAPER_WORKSPACE,
                                              PassiveMuscles, static_field_grid,
                                              workspace_mean_lengths)
from rehab_traj_planner.model.patient import (FLEXOR_TIGHTNESS, NORMAL, PARAMETERS,
                                              patient_from_parameters, read_parameter_file)
from rehab_traj_planner.model.postures import PAPER_REACHES, POSTURES, reach_distance
from scipy.integrate import cumulative_trapezoid, solve_ivp

CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'patients'
RNG = np.random.default_rng(7)
ALL_MUSCLES = PassiveMuscles.build(TABLE1, [True] * 6, [0.9] * 6,
                                   [120.0, 120.0, 120.0, 120.0, 100.0, 100.0], 1.0)


def workspace_samples(n=400):
    (lo1, hi1), (lo2, hi2) = PAPER_WORKSPACE
    return np.column_stack((RNG.uniform(lo1, hi1, n), RNG.uniform(lo2, hi2, n)))


def test_table3_nominal_lengths_from_workspace_average():
    table3_normal = [0.1382, 0.1478, 0.1462, 0.1816, 0.3542, 0.3992]
    table3_tight = [0.1244, 0.1330, 0.1316, 0.1634, 0.3188, 0.3593]
    l0 = workspace_mean_lengths(PAPER_GEOMETRY, TABLE1.length[0])
    assert np.round(l0, 4) == pytest.approx(table3_normal, abs=1e-12)
    assert np.round(0.9 * l0, 4) == pytest.approx(table3_tight, abs=1e-12)


def test_mean_length_is_the_length_at_the_workspace_centre():
    # Eq. (10) is linear in th, so the grid mean is the centre value on any grid.
    centre = np.array([np.mean(PAPER_WORKSPACE[0]), np.mean(PAPER_WORKSPACE[1])])
    coarse = workspace_mean_lengths(PAPER_GEOMETRY, 0.298, n=11)
    assert coarse == pytest.approx(muscle_lengths(PAPER_GEOMETRY, 0.298, centre), abs=1e-12)


def test_shared_mean_lengths_cannot_be_changed_by_one_patient():
    # Profiles of one arm share the cached l0,normal: a caller writing into it would
    # move every other profile's l0.
    l0 = workspace_mean_lengths(PAPER_GEOMETRY, 0.298)
    with pytest.raises(ValueError):
        l0[0] = 0.0
    assert workspace_mean_lengths(PAPER_GEOMETRY, 0.298) == pytest.approx(
        muscle_lengths(PAPER_GEOMETRY, 0.298, [np.mean(PAPER_WORKSPACE[0]),
                                               np.mean(PAPER_WORKSPACE[1])]), abs=1e-12)


@pytest.mark.parametrize('name, hand', [('S1', (-0.50, 0.14)), ('S2', (-0.25, 0.45)),
                                        ('S3', (0.14, 0.50)), ('T1', (-0.24, 0.66)),
                                        ('T2', (0.30, 0.63)), ('T3', (0.66, 0.24))])
def test_table4_hand_positions(name, hand):
    assert np.round(forward_kinematics(TABLE1, np.array(POSTURES[name])), 2) == \
        pytest.approx(hand, abs=1e-12)


def test_table5_distances():
    table5 = [0.58, 0.94, 1.16, 0.21, 0.58, 0.93, 0.41, 0.21, 0.58]
    got = [reach_distance(POSTURES[s], POSTURES[g]) for s, g in PAPER_REACHES]
    assert got == pytest.approx(table5, abs=0.01)


def test_inverse_kinematics_inverts_forward_kinematics():
    q = workspace_samples()
    q = q[q[:, 1] > 1e-3]
    hand = forward_kinematics(TABLE1, q)
    assert forward_kinematics(TABLE1, inverse_kinematics(TABLE1, hand)) == \
        pytest.approx(hand, abs=1e-12)
    assert inverse_kinematics(TABLE1, hand) == pytest.approx(q, abs=1e-6)


def test_unreachable_point_names_the_reach():
    with pytest.raises(UnreachableError, match=r'\(0\.90, 0\.10\) m is out of reach: '
                                               r'0\.906 m > 0\.717 m'):
        inverse_kinematics(TABLE1, [[0.3, 0.3], [0.90, 0.10]])
    with pytest.raises(ValueError, match='< 0.121 m'):
        inverse_kinematics(TABLE1, [0.05, 0.0])


def test_jacobian_matches_finite_differences_and_gives_hand_speed():
    q, qd = workspace_samples(50), RNG.normal(size=(50, 2))
    h = 1e-6
    numeric = np.stack([(forward_kinematics(TABLE1, q + h * e) -
                         forward_kinematics(TABLE1, q - h * e)) / (2 * h)
                        for e in np.eye(2)], axis=-1)
    assert jacobian(TABLE1, q) == pytest.approx(numeric, abs=1e-8)
    assert hand_speed(TABLE1, q, qd) == pytest.approx(
        np.linalg.norm(hand_velocity(TABLE1, q, qd), axis=1), abs=1e-14)


def test_mass_matrix_symmetric_positive_definite_over_workspace():
    m = mass_matrix(TABLE1, workspace_samples())
    assert np.allclose(m, np.swapaxes(m, -1, -2))
    assert np.all(np.linalg.eigvalsh(m) > 0.0)


@pytest.mark.parametrize('muscles', [None, ALL_MUSCLES])
def test_inverse_and_forward_dynamics_invert_each_other(muscles):
    q, qd, qdd = workspace_samples(200), RNG.normal(size=(200, 2)), RNG.normal(size=(200, 2))
    tau = inverse_dynamics(TABLE1, q, qd, qdd, muscles)
    assert forward_dynamics(TABLE1, q, qd, tau, muscles) == pytest.approx(qdd, abs=1e-10)


def test_kinetic_energy_never_increases_without_torque_or_muscles():
    def rhs(_, x):
        return np.concatenate((x[2:], forward_dynamics(TABLE1, x[:2], x[2:], np.zeros(2))))
    x0 = np.array([0.3, 1.2, 4.0, -6.0])
    sol = solve_ivp(rhs, (0.0, 2.0), x0, rtol=1e-11, atol=1e-12, dense_output=True)
    x = sol.sol(np.linspace(0.0, 2.0, 2001)).T
    energy = kinetic_energy(TABLE1, x[:, :2], x[:, 2:])
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert energy[-1] < 0.5 * energy[0]
    # dE/dt = -qd^T B qd exactly, because dM/dt - 2C is skew-symmetric.
    qd = x[:, 2:]
    power = -np.einsum('ni,ij,nj->n', qd, TABLE1.damping_matrix, qd)
    dissipated = cumulative_trapezoid(power, dx=0.001, initial=0.0)
    assert energy - energy[0] == pytest.approx(dissipated, abs=1e-4 * energy[0])


def test_passive_torque_is_minus_the_energy_gradient():
    q = workspace_samples(200)
    h = 1e-7
    grad = np.stack([(ALL_MUSCLES.energy(q + h * e) - ALL_MUSCLES.energy(q - h * e)) / (2 * h)
                     for e in np.eye(2)], axis=-1)
    assert ALL_MUSCLES.torque(q) == pytest.approx(-grad, abs=1e-5)


def test_stretched_flexor_pulls_towards_flexion():
    # Pectoralis major stretched at low th1: its torque is +th1 (the notes' sign).
    pectoralis = PassiveMuscles.build(TABLE1, [True] + [False] * 5, [0.9] + [1.0] * 5,
                                      [120.0] * 6, 1.0)
    tau = pectoralis.torque(np.radians([-20.0, 60.0]))
    assert tau[0] > 0.0 and tau[1] == 0.0


def test_static_field_values_from_the_notes():
    field = FLEXOR_TIGHTNESS.muscles.static_field
    assert field(np.radians([-20.0, 0.0])) == pytest.approx(18.5, abs=0.05)
    assert field(np.array(POSTURES['T3'])) == pytest.approx(10.9, abs=0.05)
    assert field(np.array(POSTURES['T2'])) == pytest.approx(5.5, abs=0.05)


def test_static_field_zero_unstretched_and_monotonic_in_stretch():
    th1, th2, hand, field = static_field_grid(FLEXOR_TIGHTNESS.muscles, TABLE1)
    q = np.stack(np.meshgrid(th1, th2, indexing='ij'), axis=-1)
    stretch = FLEXOR_TIGHTNESS.muscles.lengths(q) - FLEXOR_TIGHTNESS.muscles.l0
    slack = np.all(stretch < 0.0, axis=-1)
    assert slack.any() and np.all(field[slack] == 0.0)
    assert hand.shape == q.shape
    for i in range(6):
        single = PassiveMuscles.build(TABLE1, np.arange(6) == i, [0.9] * 6, [100.0] * 6, 1.0)
        # Walk along the direction that lengthens muscle i.
        direction = single.jacobian[0] / np.linalg.norm(single.jacobian[0])
        path = np.radians([50.0, 67.5]) + np.linspace(-1.0, 1.0, 400)[:, None] * direction
        values = single.static_field(path)
        assert np.all(np.diff(values) >= 0.0) and values[-1] > values[0] == 0.0


def test_partials_match_finite_differences():
    muscles = ALL_MUSCLES
    q, qd, qdd = workspace_samples(30), RNG.normal(size=(30, 2)), RNG.normal(size=(30, 2))
    tau, dq, dqd, m = inverse_dynamics_partials(TABLE1, q, qd, qdd, muscles)
    assert tau == pytest.approx(inverse_dynamics(TABLE1, q, qd, qdd, muscles))
    h = 1e-6
    for arg, analytic in ((0, dq), (1, dqd), (2, m)):
        for j, e in enumerate(np.eye(2)):
            plus, minus = [q, qd, qdd], [q, qd, qdd]
            plus[arg], minus[arg] = plus[arg] + h * e, minus[arg] - h * e
            numeric = (inverse_dynamics(TABLE1, *plus, muscles)
                       - inverse_dynamics(TABLE1, *minus, muscles)) / (2 * h)
            assert analytic[..., j] == pytest.approx(numeric, abs=2e-5)
    weights = RNG.normal(size=(30, 2))
    curv = inverse_dynamics_curvature(TABLE1, q, qd, qdd, weights, muscles)
    for z in range(6):
        step = np.zeros(6)
        step[z] = h
        args = [q, qd, qdd]

        def wgrad(sign):
            shifted = [a + sign * step[2 * k:2 * k + 2] for k, a in enumerate(args)]
            _, a, b, c = inverse_dynamics_partials(TABLE1, *shifted, muscles)
            return np.einsum('ni,nij->nj', weights, np.concatenate((a, b, c), axis=-1))
        assert curv[:, z, :] == pytest.approx((wgrad(1) - wgrad(-1)) / (2 * h), abs=1e-4)


def test_state_jacobians_match_finite_differences():
    q, qd, tau = workspace_samples(20), RNG.normal(size=(20, 2)), RNG.normal(size=(20, 2))
    _, f_x, f_u = state_jacobians(TABLE1, q, qd, tau, ALL_MUSCLES)
    x = np.concatenate((q, qd), axis=1)
    h = 1e-6

    def f(x, tau):
        return np.concatenate((x[:, 2:], forward_dynamics(TABLE1, x[:, :2], x[:, 2:], tau,
                                                          ALL_MUSCLES)), axis=1)
    for j, e in enumerate(np.eye(4)):
        assert f_x[..., j] == pytest.approx((f(x + h * e, tau) - f(x - h * e, tau)) / (2 * h),
                                            abs=1e-5)
    for j, e in enumerate(np.eye(2)):
        assert f_u[..., j] == pytest.approx((f(x, tau + h * e) - f(x, tau - h * e)) / (2 * h),
                                            abs=1e-6)


def test_de_leva_arm_is_close_to_table1():
    arm = arm_from_anthropometry(1.78, 80.0, 'male')
    for got, paper in ((arm.length, TABLE1.length), (arm.mass, TABLE1.mass),
                       (arm.com, TABLE1.com)):
        assert got == pytest.approx(paper, rel=0.10)
    female = arm_from_anthropometry(1.78, 80.0, 'female')
    assert female.mass[1] < arm.mass[1]
    with pytest.raises(ValueError, match='sex'):
        arm_from_anthropometry(1.78, 80.0, 'x')
    with pytest.raises(ValueError, match='height'):
        arm_from_anthropometry(17.8, 80.0)


def test_patient_files_are_the_papers_two_arms():
    normal = load_patient(CONFIG / 'normal.yaml')
    tight = load_patient(CONFIG / 'flexor_tightness.yaml')
    assert normal.muscles is None and normal.arm == TABLE1
    assert tight.muscles.index == (0, 2, 4)
    l0 = workspace_mean_lengths(PAPER_GEOMETRY, 0.298)
    assert tight.muscles.l0 == pytest.approx(0.9 * l0[[0, 2, 4]])
    assert tight.rom_upper[1] == math.radians(135.0)
    assert np.array_equal(normal.rom_lower, NORMAL.rom_lower) and np.array_equal(
        normal.rom_upper, NORMAL.rom_upper)


def test_both_patient_files_set_every_parameter_with_the_clinical_defaults():
    for name in ('normal.yaml', 'flexor_tightness.yaml', 'flexor_tightness_left.yaml'):
        assert set(read_parameter_file(CONFIG / name)) == {spec.name for spec in PARAMETERS}
        patient = load_patient(CONFIG / name)
        assert patient.max_excursion == pytest.approx(math.radians(30.0), abs=1e-12)
        assert patient.hand_corridor == 0.0 and patient.boundary_acceleration == 'free'


@pytest.mark.parametrize('change, message', [
    ({'muscles.l0_scale': [0.9, 1.0, -0.5, 1.0, 1.0, 1.0]}, r'muscles.l0_scale\[2\]'),
    ({'boundary_acceleration': 'smooth'},
     "boundary_acceleration must be one of free, zero, got 'smooth'"),
    ({'max_excursion': -0.1}, 'max_excursion = -0.1 is out of range'),
    ({'hand_corridor': 'wide'}, 'hand_corridor must be numeric'),
    ({'muscles.enabled': [True, False]}, 'must have 6 entries'),
    ({'arm.mass': [2.0, float('nan')]}, 'finite'),
    ({'arm.mass': [-2.0, 1.9]}, 'out of range'),
    ({'range_of_motion.lower': [0.5, 0.0], 'range_of_motion.upper': [0.4, 2.0]},
     'shoulder lower 28.6 deg must be below upper 22.9 deg'),
    ({'muscles.enable': [True] * 6}, 'unknown patient parameter'),
    ({'muscles.k_sh': 'one'}, 'numeric'),
])
def test_invalid_profiles_are_rejected_with_a_reason(change, message):
    with pytest.raises(ValueError, match=message):
        patient_from_parameters(change)


def test_load_patient_reports_the_file(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('rehab_traj_planner:\n  ros__parameters:\n    muscles:\n'
                   '      l0_scale: [1.0, 1.0]\n')
    with pytest.raises(ValueError, match='bad.yaml: muscles.l0_scale must have 6 entries'):
        load_patient(bad)
    with pytest.raises(ValueError, match='cannot read'):
        load_patient(tmp_path / 'missing.yaml')


def test_round_off_at_a_bound_is_accepted_and_a_real_overshoot_named_precisely():
    lower = NORMAL.rom_lower[0]
    assert NORMAL.check_posture([lower - 1e-12, 0.5])[0] == lower
    with pytest.raises(ValueError, match=r'shoulder -20.01 deg is outside'):
        NORMAL.check_posture([lower - math.radians(0.01), 0.5])


def test_unphysical_damping_and_anthropometry_are_rejected_by_name():
    with pytest.raises(ValueError, match='arm.damping must be symmetric'):
        patient_from_parameters({'arm.damping': [0.74, 5.0, -5.0, 0.82]})
    with pytest.raises(ValueError, match='arm.height.*height 0.5'):
        patient_from_parameters({'arm.height': 0.5})
