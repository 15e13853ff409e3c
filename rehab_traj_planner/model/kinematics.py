"""
Planar two-link kinematics (eqs. 1, 2, 23, 24), vectorised over samples.

Joint arrays have shape (..., 2): (th1, th2) in rad, shoulder and elbow.
Hand arrays have shape (..., 2): (x, y) in m in the shoulder frame.

Either arm: the joint angles keep their anatomical meaning (flexion positive)
on both sides, and a left arm's hand is the right arm's mirrored in x. The
mirror is applied here only (hand_mirror), so forward and inverse
kinematics, the Jacobian and everything built on them agree.
"""

import numpy as np


class UnreachableError(ValueError):
    """A hand point lies outside the arm's annular workspace."""


def _angles(q):
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (2,):
        raise ValueError(f'joint angles must have a last axis of size 2, got shape {q.shape}')
    return q[..., 0], q[..., 0] + q[..., 1]


def hand_mirror(arm):
    """Return the factors (sx, 1) that take the right arm's hand frame to this arm's."""
    return np.array([-1.0 if arm.side == 'left' else 1.0, 1.0])


def elbow_position(arm, q):
    """Position of the elbow joint, m."""
    a1, _ = _angles(q)
    return arm.length[0] * np.stack((np.cos(a1), np.sin(a1)), axis=-1) * hand_mirror(arm)


def forward_kinematics(arm, q):
    """Hand position, eq. (1) (x mirrored for a left arm)."""
    a1, a12 = _angles(q)
    l1, l2 = arm.length
    return np.stack((l1 * np.cos(a1) + l2 * np.cos(a12),
                     l1 * np.sin(a1) + l2 * np.sin(a12)), axis=-1) * hand_mirror(arm)


def inverse_kinematics(arm, hand):
    """
    Joint angles (0 < th2 < pi, elbow flexed) for a hand position, eq. (2).

    A left arm's hand is mirrored into the right arm's frame first. Raises
    UnreachableError naming the first point out of reach.
    """
    hand = np.asarray(hand, dtype=float)
    if hand.shape[-1:] != (2,):
        raise ValueError(f'hand positions must have a last axis of size 2, got {hand.shape}')
    l1, l2 = arm.length
    mirror = hand_mirror(arm)
    x, y = hand[..., 0] * mirror[0], hand[..., 1]
    r = np.hypot(x, y)
    outer, inner = l1 + l2, abs(l1 - l2)
    bad = ~np.isfinite(r) | (r > outer) | (r < inner)
    if np.any(bad):
        i = np.argwhere(np.atleast_1d(bad))[0]
        px, py, pr = (float(np.atleast_1d(v)[tuple(i)]) for v in (x * mirror[0], y, r))
        if pr > outer:
            why = f'{pr:.3f} m > {outer:.3f} m'
        elif pr < inner:
            why = f'{pr:.3f} m < {inner:.3f} m'
        else:
            why = 'not a finite point'
        raise UnreachableError(f'hand point ({px:.2f}, {py:.2f}) m is out of reach: {why}')
    r = np.maximum(r, np.finfo(float).tiny)
    cos_shoulder = np.clip((r ** 2 + l1 ** 2 - l2 ** 2) / (2.0 * l1 * r), -1.0, 1.0)
    cos_elbow = np.clip((l1 ** 2 + l2 ** 2 - r ** 2) / (2.0 * l1 * l2), -1.0, 1.0)
    th1 = np.arctan2(y, x) - np.arccos(cos_shoulder)
    th1 = np.where(th1 <= -np.pi, th1 + 2.0 * np.pi, th1)   # into (-pi, pi]
    th2 = np.pi - np.arccos(cos_elbow)
    return np.stack((th1, th2), axis=-1)


def jacobian(arm, q):
    """Hand Jacobian d(x, y)/d(th1, th2), eq. (23); shape (..., 2, 2)."""
    a1, a12 = _angles(q)
    l1, l2 = arm.length
    s1, c1, s12, c12 = np.sin(a1), np.cos(a1), np.sin(a12), np.cos(a12)
    return np.stack((np.stack((-l1 * s1 - l2 * s12, -l2 * s12), axis=-1),
                     np.stack((l1 * c1 + l2 * c12, l2 * c12), axis=-1)),
                    axis=-2) * hand_mirror(arm)[:, None]


def jacobian_rate(arm, q, qd):
    """Time derivative of the Jacobian along a joint motion; shape (..., 2, 2)."""
    a1, a12 = _angles(q)
    qd = np.asarray(qd, dtype=float)
    w1, w12 = qd[..., 0], qd[..., 0] + qd[..., 1]
    l1, l2 = arm.length
    s1, c1, s12, c12 = np.sin(a1), np.cos(a1), np.sin(a12), np.cos(a12)
    return np.stack((np.stack((-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12), axis=-1),
                     np.stack((-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12), axis=-1)),
                    axis=-2) * hand_mirror(arm)[:, None]


def hand_velocity(arm, q, qd):
    """Hand velocity, eq. (23), m/s."""
    return np.einsum('...ij,...j->...i', jacobian(arm, q), np.asarray(qd, dtype=float))


def hand_speed(arm, q, qd):
    """Tangential hand speed, eq. (24), m/s."""
    return np.linalg.norm(hand_velocity(arm, q, qd), axis=-1)


def start_goal_line(arm, start, goal):
    """Return the hand at ``start`` (m) and the unit normal of the straight line to ``goal``."""
    ends = forward_kinematics(arm, np.stack((start, goal)))
    along = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
    return ends[0], np.array([-along[1], along[0]])


def line_offset(arm, start, goal, q, line=None):
    """
    Return the signed distance (m) of the hand at postures q from the start-goal line.

    ``line`` may pass start_goal_line(arm, start, goal), computed once.
    """
    origin, normal = start_goal_line(arm, start, goal) if line is None else line
    return (forward_kinematics(arm, q) - origin) @ normal


def joint_motion_from_hand(arm, hand, hand_vel, hand_acc):
    """Joint angles, rates and accelerations of a hand motion (IK and eq. 23)."""
    q = inverse_kinematics(arm, hand)
    jac = jacobian(arm, q)
    qd = np.linalg.solve(jac, np.asarray(hand_vel, dtype=float)[..., None])[..., 0]
    rhs = np.asarray(hand_acc, dtype=float) - np.einsum(
        '...ij,...j->...i', jacobian_rate(arm, q, qd), qd)
    qdd = np.linalg.solve(jac, rhs[..., None])[..., 0]
    return q, qd, qdd
