"""
Hand targets to joint postures for the planning service (no rclpy).

A request names hand positions (x, y, m) in the shoulder frame. They are
turned into joint postures by the inverse kinematics of the patient's arm
(either side, kinematics.py), elbow flexed (0 < th2 < pi, eq. 2), with the
shoulder angle wrapped into (-pi, pi], and checked against the patient's
range of motion.

Goal tolerance (nav_msgs/GetPlan's ``tolerance``): when the goal is out of
reach or its posture lies outside the patient's range of motion, the goal
may be moved to the nearest hand point this patient can reach inside their
range, if that point is at most ``tolerance`` m away; otherwise the request
fails with the original reason. A tolerance of 0 means the exact goal.
"""

import math

import numpy as np
from rehab_traj_planner.model.kinematics import forward_kinematics, inverse_kinematics, jacobian, \
    UnreachableError
from scipy.optimize import least_squares


def hand_to_posture(arm, hand, what='goal'):
    """
    Joint posture (rad) of a hand point (m); ValueError naming ``what`` if out of reach.

    inverse_kinematics already puts the shoulder angle into (-pi, pi].
    """
    hand = np.asarray(hand, dtype=float)
    if hand.shape != (2,) or not np.all(np.isfinite(hand)):
        raise ValueError(f'{what} must be a finite hand position (x, y) in m')
    try:
        q = inverse_kinematics(arm, hand)
    except UnreachableError as err:
        raise UnreachableError(str(err).replace('hand point', what, 1)) from None
    return np.array(q, dtype=float)


def nearest_feasible_posture(arm, hand, lower, upper):
    """
    Find the posture inside [lower, upper] (rad) whose hand point is nearest ``hand`` (m).

    Returns (q, distance in m). The elbow range must lie within [0, pi], so
    the posture is on the elbow-up branch.
    """
    hand = np.asarray(hand, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)

    def residual(q):
        return forward_kinematics(arm, q) - hand

    def jac(q):
        return jacobian(arm, q)

    guesses = []
    l1, l2 = arm.length
    r = float(np.hypot(*hand))
    if r > 0.0:
        radius = min(max(r, abs(l1 - l2) + 1e-9), l1 + l2 - 1e-9)
        try:
            guesses.append(inverse_kinematics(arm, hand * radius / r))
        except UnreachableError:
            pass
    for a in (0.0, 0.5, 1.0):
        for b in (0.0, 0.5, 1.0):
            guesses.append(lower + np.array([a, b]) * (upper - lower))
    best, best_distance = None, math.inf
    for guess in guesses:
        start = np.clip(np.asarray(guess, dtype=float), lower, upper)
        start = np.clip(start, lower + 1e-12 * (upper - lower), upper - 1e-12 * (upper - lower))
        fit = least_squares(residual, start, jac=jac, bounds=(lower, upper), xtol=1e-12,
                            ftol=1e-12, gtol=1e-12)
        q = np.clip(fit.x, lower, upper)
        distance = float(np.linalg.norm(residual(q)))
        if distance < best_distance:
            best, best_distance = q, distance
    return best, best_distance


def resolve_goal(patient, hand, tolerance=0.0):
    """
    Goal posture (rad) for a hand point, and how far (m) it was moved to be feasible.

    Raises ValueError with a clinician-readable reason when the goal is out
    of reach or outside the patient's range of motion by more than
    ``tolerance`` m.
    """
    tolerance = float(tolerance)
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise ValueError(f'tolerance must be a distance >= 0 m, got {tolerance}')
    try:
        q = patient.check_posture(hand_to_posture(patient.arm, hand, 'goal'), 'goal')
        return q, 0.0
    except ValueError as err:
        if tolerance <= 0.0 or not np.all(np.isfinite(np.asarray(hand, dtype=float))):
            raise
        reason = str(err)
    q, distance = nearest_feasible_posture(patient.arm, hand, patient.rom_lower,
                                           patient.rom_upper)
    if distance > tolerance:
        raise ValueError(f'{reason}; the nearest point this patient can reach is '
                         f'{distance * 1000.0:.0f} mm away, more than the tolerance '
                         f'{tolerance * 1000.0:.0f} mm')
    return q, distance


def resolve_start(patient, hand):
    """Start posture (rad) for a hand point; no tolerance applies to the start."""
    return patient.check_posture(hand_to_posture(patient.arm, hand, 'start'), 'start')
