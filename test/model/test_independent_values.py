"""
The arm model against values derived here by routes other than the code's formulas.

* Eq. (3)-(9) against the Euler-Lagrange equations of the kinetic energy of
  the two links, computed from their centre-of-mass velocities and
  differentiated numerically.
* One posture by hand (Newton-Euler), from Table 1's numbers.
* The de Leva (1996) link 2 (forearm + hand) built from the segment fractions
  by the parallel-axis theorem.
"""

import numpy as np
import pytest
from rehab_traj_planner.model.arm import arm_from_anthropometry, TABLE1
from rehab_traj_planner.model.dynamics import coriolis_matrix, inverse_dynamics, mass_matrix

# Table 1 of the paper, written out again: L, m, Lg (from the proximal joint), I (about the COM).
L1, L2 = 0.298, 0.419
M1, M2 = 2.089, 1.912
C1, C2 = 0.152, 0.181
I1, I2 = 0.0159, 0.0257
B = np.array([[0.74, 0.10], [0.10, 0.82]])   # eq. (16), N m s

POSTURES = np.radians([[110.0, 90.0], [5.0, 25.0], [-20.0, 135.0]])
RNG = np.random.default_rng(11)


def com_positions(q):
    """Centres of mass of the upper arm and of the forearm + hand in the shoulder frame, m."""
    a1, a12 = q[0], q[0] + q[1]
    elbow = L1 * np.array([np.cos(a1), np.sin(a1)])
    return (C1 * np.array([np.cos(a1), np.sin(a1)]),
            elbow + C2 * np.array([np.cos(a12), np.sin(a12)]))


def kinetic_energy(q, qd, h=1e-30):
    """T = sum 1/2 m |v_c|^2 + 1/2 I w^2; v_c = d/ds COM(q + s qd) by the complex step."""
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    v1, v2 = (p.imag / h for p in com_positions(q + 1j * h * qd))
    return 0.5 * (M1 * v1 @ v1 + M2 * v2 @ v2 + I1 * qd[0] ** 2 + I2 * (qd[0] + qd[1]) ** 2)


def momentum(q, qd, h=1.0):
    """dT/dqd by central differences (exact for any h: T is quadratic in qd)."""
    return np.array([(kinetic_energy(q, qd + h * e) - kinetic_energy(q, qd - h * e)) / (2 * h)
                     for e in np.eye(2)])


def lagrange_torque(q, qd, qdd, h=1e-5):
    """Return tau = d/dt dT/dqd - dT/dq + B qd along the motion (q, qd, qdd), numerically."""
    q, qd, qdd = (np.asarray(v, dtype=float) for v in (q, qd, qdd))
    rate = (momentum(q + h * qd, qd + h * qdd) - momentum(q - h * qd, qd - h * qdd)) / (2 * h)
    force = np.array([(kinetic_energy(q + h * e, qd) - kinetic_energy(q - h * e, qd)) / (2 * h)
                      for e in np.eye(2)])
    return rate - force + B @ qd


@pytest.mark.parametrize('q', POSTURES, ids=['S1', 'T3', 'corner'])
def test_mass_matrix_is_the_hessian_of_the_kinetic_energy(q):
    h = 1.0   # T is quadratic in qd: the central difference is exact
    hessian = np.array([[(kinetic_energy(q, h * (ei + ej)) - kinetic_energy(q, h * (ei - ej))
                          - kinetic_energy(q, h * (ej - ei)) + kinetic_energy(q, -h * (ei + ej)))
                         / (4 * h * h) for ej in np.eye(2)] for ei in np.eye(2)])
    np.testing.assert_allclose(mass_matrix(TABLE1, q), hessian, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize('q', POSTURES, ids=['S1', 'T3', 'corner'])
def test_inverse_dynamics_is_the_euler_lagrange_equation(q):
    for _ in range(3):
        qd, qdd = RNG.normal(scale=3.0, size=2), RNG.normal(scale=20.0, size=2)
        np.testing.assert_allclose(inverse_dynamics(TABLE1, q, qd, qdd),
                                   lagrange_torque(q, qd, qdd), rtol=1e-8, atol=1e-8)
        # Without acceleration, what is left besides damping is C(q, qd) qd (eq. 5).
        np.testing.assert_allclose(coriolis_matrix(TABLE1, q, qd) @ qd,
                                   lagrange_torque(q, qd, np.zeros(2)) - B @ qd,
                                   rtol=1e-8, atol=1e-8)


def test_one_posture_by_hand():
    # Upper arm along x, forearm straight up (th = 0, 90 deg): elbow at (0.298, 0),
    # forearm COM at (0.298, 0.181) m.
    q = np.radians([0.0, 90.0])
    # Shoulder angular acceleration 1 rad/s^2 from rest, elbow locked (qdd = (1, 0)):
    # tau1 = I1 + m1 Lg1^2 + I2 + m2 |r_c2|^2, |r_c2|^2 = 0.298^2 + 0.181^2 = 0.121565;
    #      = 0.0159 + 2.089 * 0.023104 + 0.0257 + 1.912 * 0.121565 = 0.322296536 N m.
    # tau2 = I2 + (elbow -> COM) x m2 a_c2, a_c2 = (-0.181, 0.298):
    #      = 0.0257 + 1.912 * 0.181 * 0.181 = 0.088339032 N m.
    np.testing.assert_allclose(inverse_dynamics(TABLE1, q, [0.0, 0.0], [1.0, 0.0]),
                               [0.322296536, 0.088339032], rtol=1e-12)
    # Shoulder turning at 1 rad/s, elbow locked (qd = (1, 0), qdd = 0): the forearm COM
    # accelerates centripetally, a_c2 = -(0.298, 0.181) m/s^2. Constant angular momentum
    # about the shoulder: tau1 = damping only, B11 = 0.74 N m.
    # tau2 = (elbow -> COM) x m2 a_c2 + B21 = 1.912 * 0.181 * 0.298 + 0.10 = 0.203129456 N m.
    np.testing.assert_allclose(inverse_dynamics(TABLE1, q, [1.0, 0.0], [0.0, 0.0]),
                               [0.74, 0.203129456], rtol=1e-12)
    # Straight arm (th2 = 0): r_c2 = 0.298 + 0.181 = 0.479 m from the shoulder.
    # tau1 = 0.0159 + 0.048264256 + 0.0257 + 1.912 * 0.479^2 = 0.528555448 N m,
    # tau2 = 0.0257 + 1.912 * 0.181 * 0.479 = 0.191468488 N m.
    np.testing.assert_allclose(inverse_dynamics(TABLE1, [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]),
                               [0.528555448, 0.191468488], rtol=1e-12)


# de Leva (1996), Table 4, written out again: stature of the reference subject (m), and per
# segment length (m), mass fraction, COM from the proximal end and sagittal radius of gyration
# (fractions of the segment length). The proximal phalanx of the middle finger extends link 2
# to the paper's landmark by a fraction of stature (Buryanov & Kotiuk 2010).
DE_LEVA = {'male': (1.741, (0.2817, 0.0271, 0.5772, 0.269), (0.2689, 0.0162, 0.4574, 0.265),
                    (0.0862, 0.0061, 0.7900, 0.513), 0.0258),
           'female': (1.735, (0.2751, 0.0255, 0.5754, 0.260), (0.2643, 0.0138, 0.4559, 0.257),
                      (0.0780, 0.0056, 0.7474, 0.454), 0.0240)}


@pytest.mark.parametrize('height, body_mass, sex',
                         [(1.78, 80.0, 'male'), (1.62, 58.0, 'female')])
def test_de_leva_link2_by_the_parallel_axis_theorem(height, body_mass, sex):
    stature, upper, forearm, hand, phalanx = DE_LEVA[sex]
    scale = height / stature
    lf, lh = forearm[0] * scale, hand[0] * scale
    mf, mh = forearm[1] * body_mass, hand[1] * body_mass
    cf, ch = forearm[2] * lf, lf + hand[2] * lh          # from the elbow
    # Moment of inertia about the elbow: each segment's own plus m d^2 to the elbow ...
    elbow_inertia = mf * (forearm[3] * lf) ** 2 + mf * cf ** 2 \
        + mh * (hand[3] * lh) ** 2 + mh * ch ** 2
    m2 = mf + mh
    c2 = (mf * cf + mh * ch) / m2
    # ... and back to the combined COM.
    i2 = elbow_inertia - m2 * c2 ** 2
    l1 = upper[0] * scale
    arm = arm_from_anthropometry(height, body_mass, sex)
    assert arm.length == pytest.approx((l1, lf + lh + phalanx * stature * scale), rel=1e-12)
    assert arm.mass == pytest.approx((upper[1] * body_mass, m2), rel=1e-12)
    assert arm.com == pytest.approx((upper[2] * l1, c2), rel=1e-12)
    assert arm.inertia == pytest.approx((upper[1] * body_mass * (upper[3] * l1) ** 2, i2),
                                        rel=1e-12)
    # The parallel-axis terms matter: without them I2 would be 40-50 % smaller.
    assert i2 > 1.4 * (mf * (forearm[3] * lf) ** 2 + mh * (hand[3] * lh) ** 2)
