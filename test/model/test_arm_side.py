"""Either arm: anatomical joint angles on both sides, the left hand mirrored in x."""

from pathlib import Path

import numpy as np
import pytest
from rehab_traj_planner.model.goals import resolve_goal
from rehab_traj_planner.model.kinematics import (elbow_position, forward_kinematics,
                                                 hand_speed, inverse_kinematics, jacobian,
                                                 jacobian_rate, UnreachableError)
from rehab_traj_planner.model.patient import (FLEXOR_TIGHTNESS, load_patient,
                                              patient_from_parameters)
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.planning import plan_reach

CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'patients'
LEFT = patient_from_parameters({**FLEXOR_TIGHTNESS.parameters, 'arm.side': 'left'})
MIRROR = np.array([-1.0, 1.0])


def samples(n=50, seed=2):
    rng = np.random.default_rng(seed)
    return rng.uniform(LEFT.rom_lower, LEFT.rom_upper, (n, 2)), rng.normal(0.0, 1.0, (n, 2))


def test_left_hand_is_the_right_hand_mirrored_and_ik_inverts_it():
    q, _ = samples()
    right = forward_kinematics(FLEXOR_TIGHTNESS.arm, q)
    left = forward_kinematics(LEFT.arm, q)
    assert left == pytest.approx(right * MIRROR, abs=1e-15)
    assert elbow_position(LEFT.arm, q) == pytest.approx(
        elbow_position(FLEXOR_TIGHTNESS.arm, q) * MIRROR, abs=1e-15)
    assert inverse_kinematics(LEFT.arm, left) == pytest.approx(q, abs=1e-9)
    with pytest.raises(UnreachableError, match=r'\(-0.90, 0.10\)'):
        inverse_kinematics(LEFT.arm, [-0.90, 0.10])


def test_left_jacobian_and_its_rate_are_the_derivatives_of_the_left_hand():
    q, qd = samples(5)
    h = 1e-6
    numeric = np.stack([(forward_kinematics(LEFT.arm, q + h * e)
                         - forward_kinematics(LEFT.arm, q - h * e)) / (2 * h)
                        for e in np.eye(2)], axis=-1)
    assert jacobian(LEFT.arm, q) == pytest.approx(numeric, abs=1e-8)
    rate = (jacobian(LEFT.arm, q + h * qd) - jacobian(LEFT.arm, q - h * qd)) / (2 * h)
    assert jacobian_rate(LEFT.arm, q, qd) == pytest.approx(rate, abs=1e-7)
    assert hand_speed(LEFT.arm, q, qd) == pytest.approx(
        hand_speed(FLEXOR_TIGHTNESS.arm, q, qd), abs=1e-14)


def test_mirrored_goal_resolves_to_the_same_posture_even_when_moved():
    for hand in ((-0.25, 0.45), (0.60, 0.40)):   # S2's hand; a point beyond the range
        right = resolve_goal(FLEXOR_TIGHTNESS, hand, tolerance=0.5)
        left = resolve_goal(LEFT, np.array(hand) * MIRROR, tolerance=0.5)
        assert left[0] == pytest.approx(right[0], abs=1e-7)
        assert left[1] == pytest.approx(right[1], abs=1e-9)


def test_left_plan_has_the_right_plans_joints_and_torque_and_mirrored_hand():
    right = plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, FLEXOR_TIGHTNESS)
    left = plan_reach(POSTURES['S1'], POSTURES['T3'], 0.9, LEFT)
    assert np.array_equal(left.q, right.q) and np.array_equal(left.tau, right.tau)
    assert left.hand[:, 0] == pytest.approx(-right.hand[:, 0], abs=1e-15)
    assert left.hand[:, 1] == pytest.approx(right.hand[:, 1], abs=1e-15)
    assert left.speed == pytest.approx(right.speed, abs=1e-14)
    # Curvature figures are mirror-invariant in size; the signed area changes sign.
    assert left.metrics.mxc == pytest.approx(right.metrics.mxc, abs=1e-12)
    assert left.metrics.w == pytest.approx(-right.metrics.w, abs=1e-12)


def test_shipped_left_profile_is_the_flexor_arm_on_the_left():
    left = load_patient(CONFIG / 'flexor_tightness_left.yaml')
    right = load_patient(CONFIG / 'flexor_tightness.yaml')
    assert left.arm.side == 'left' and right.arm.side == 'right'
    differ = {k for k in left.parameters if left.parameters[k] != right.parameters[k]}
    assert differ == {'patient_name', 'arm.side'}


def test_an_unknown_side_is_rejected_by_name():
    with pytest.raises(ValueError, match="arm.side must be 'right' or 'left', got 'middle'"):
        patient_from_parameters({'arm.side': 'middle'})
    anthropometric = patient_from_parameters({'arm.side': 'left', 'arm.height': 1.8})
    assert anthropometric.arm.side == 'left'
