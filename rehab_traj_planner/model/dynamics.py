"""
Arm dynamics of eq. (3): M(q) qdd + C(q, qd) qd + B qd = tau + tau_muscles.

All functions take arrays of samples with a last axis of size 2 and an
optional ``muscles`` (a PassiveMuscles, or None for no muscle forces).
"""

import numpy as np


def mass_matrix(arm, q):
    """Inertia matrix M, eq. (4); shape (..., 2, 2)."""
    c2 = np.cos(np.asarray(q, dtype=float)[..., 1])
    b, d = arm.beta, arm.delta
    m = np.empty(c2.shape + (2, 2))
    m[..., 0, 0] = arm.alpha + 2.0 * b * c2
    m[..., 0, 1] = m[..., 1, 0] = d + b * c2
    m[..., 1, 1] = d
    return m


def coriolis_matrix(arm, q, qd):
    """Coriolis and centrifugal matrix C, eq. (5); shape (..., 2, 2)."""
    bs2 = arm.beta * np.sin(np.asarray(q, dtype=float)[..., 1])
    qd = np.asarray(qd, dtype=float)
    c = np.zeros(bs2.shape + (2, 2))
    c[..., 0, 0] = -bs2 * qd[..., 1]
    c[..., 0, 1] = -bs2 * (qd[..., 0] + qd[..., 1])
    c[..., 1, 0] = bs2 * qd[..., 0]
    return c


def _bias(arm, q, qd):
    """C qd + B qd, N m (eqs. 5, 6)."""
    qd = np.asarray(qd, dtype=float)
    bs2 = arm.beta * np.sin(np.asarray(q, dtype=float)[..., 1])
    w1, w2 = qd[..., 0], qd[..., 1]
    out = qd @ arm.damping_matrix.T
    out[..., 0] -= bs2 * (2.0 * w1 * w2 + w2 * w2)
    out[..., 1] += bs2 * w1 * w1
    return out


def _passive(muscles, q):
    if muscles is None or not muscles.active:
        return np.zeros(np.shape(q))
    return muscles.torque(q)


def inverse_dynamics(arm, q, qd, qdd, muscles=None):
    """Joint torque tau that produces a motion, eq. (3), N m."""
    qdd = np.asarray(qdd, dtype=float)
    m = mass_matrix(arm, q)
    return (m @ qdd[..., None])[..., 0] + _bias(arm, q, qd) - _passive(muscles, q)


def forward_dynamics(arm, q, qd, tau, muscles=None):
    """Joint accelerations under a torque, eq. (18), rad/s^2."""
    rhs = np.asarray(tau, dtype=float) + _passive(muscles, q) - _bias(arm, q, qd)
    return np.linalg.solve(mass_matrix(arm, q), rhs[..., None])[..., 0]


def inverse_dynamics_partials(arm, q, qd, qdd, muscles=None):
    """
    Eq. (3) and its derivatives: tau, dtau/dq, dtau/dqd and M (= dtau/dqdd).

    The derivatives have shape (..., 2, 2) with [..., i, j] = d tau_i / d x_j.
    """
    q, qd, qdd = (np.asarray(v, dtype=float) for v in (q, qd, qdd))
    b = arm.beta
    s2, c2 = np.sin(q[..., 1]), np.cos(q[..., 1])
    w1, w2 = qd[..., 0], qd[..., 1]
    a1, a2 = qdd[..., 0], qdd[..., 1]
    m = mass_matrix(arm, q)
    tau = (m @ qdd[..., None])[..., 0] + _bias(arm, q, qd)
    # d/dq2 of M qdd + C qd; tau does not depend on q1 but through the muscles.
    dtau_dq = np.zeros(s2.shape + (2, 2))
    dtau_dq[..., 0, 1] = -b * s2 * (2.0 * a1 + a2) - b * c2 * (2.0 * w1 * w2 + w2 * w2)
    dtau_dq[..., 1, 1] = -b * s2 * a1 + b * c2 * w1 * w1
    dtau_dqd = np.empty(s2.shape + (2, 2))
    dtau_dqd[...] = arm.damping_matrix
    dtau_dqd[..., 0, 0] -= 2.0 * b * s2 * w2
    dtau_dqd[..., 0, 1] -= 2.0 * b * s2 * (w1 + w2)
    dtau_dqd[..., 1, 0] += 2.0 * b * s2 * w1
    if muscles is not None and muscles.active:
        passive, stiffness = muscles.torque_and_stiffness(q)
        tau = tau - passive
        dtau_dq = dtau_dq - stiffness
    return tau, dtau_dq, dtau_dqd, m


def inverse_dynamics_curvature(arm, q, qd, qdd, weights, muscles=None):
    """
    Sum_i weights_i d2 tau_i / dz dz for z = (q1, q2, qd1, qd2, qdd1, qdd2); (..., 6, 6).

    The second-order term of Newton's method on costs built from eq. (3).
    """
    q, qd, qdd, lam = (np.asarray(v, dtype=float) for v in (q, qd, qdd, weights))
    b = arm.beta
    s2, c2 = np.sin(q[..., 1]), np.cos(q[..., 1])
    w1, w2 = qd[..., 0], qd[..., 1]
    a1, a2 = qdd[..., 0], qdd[..., 1]
    l1, l2 = lam[..., 0], lam[..., 1]
    out = np.zeros(np.shape(s2) + (6, 6))
    out[..., 1, 1] = (l1 * (-b * c2 * (2.0 * a1 + a2) + b * s2 * (2.0 * w1 * w2 + w2 * w2))
                      + l2 * (-b * c2 * a1 - b * s2 * w1 * w1))
    q2_w1 = l1 * (-2.0 * b * c2 * w2) + l2 * (2.0 * b * c2 * w1)
    q2_w2 = l1 * (-2.0 * b * c2 * (w1 + w2))
    q2_a1 = -b * s2 * (2.0 * l1 + l2)
    q2_a2 = -b * s2 * l1
    for j, value in ((2, q2_w1), (3, q2_w2), (4, q2_a1), (5, q2_a2)):
        out[..., 1, j] = value
        out[..., j, 1] = value
    out[..., 2, 2] = 2.0 * b * s2 * l2
    out[..., 2, 3] = out[..., 3, 2] = -2.0 * b * s2 * l1
    out[..., 3, 3] = -2.0 * b * s2 * l1
    if muscles is not None and muscles.active:
        out[..., :2, :2] -= muscles.curvature(q, lam)
    return out


def state_jacobians(arm, q, qd, tau, muscles=None):
    """
    Linearise eq. (18), x' = f(x, tau), x = (q, qd): qdd, df/dx (..., 4, 4), df/dtau (..., 4, 2).

    By the implicit function theorem on eq. (3): dqdd/dq = -M^-1 dtau/dq,
    dqdd/dqd = -M^-1 dtau/dqd, dqdd/dtau = M^-1.
    """
    qdd = forward_dynamics(arm, q, qd, tau, muscles)
    _, dtau_dq, dtau_dqd, m = inverse_dynamics_partials(arm, q, qd, qdd, muscles)
    m_inv = np.linalg.inv(m)
    shape = np.shape(qdd)[:-1]
    f_x = np.zeros(shape + (4, 4))
    f_x[..., 0, 2] = 1.0
    f_x[..., 1, 3] = 1.0
    f_x[..., 2:, :2] = -m_inv @ dtau_dq
    f_x[..., 2:, 2:] = -m_inv @ dtau_dqd
    f_u = np.zeros(shape + (4, 2))
    f_u[..., 2:, :] = m_inv
    return qdd, f_x, f_u


def kinetic_energy(arm, q, qd):
    """Kinetic energy 0.5 qd^T M qd, J."""
    qd = np.asarray(qd, dtype=float)
    return 0.5 * np.einsum('...i,...ij,...j->...', qd, mass_matrix(arm, q), qd)
