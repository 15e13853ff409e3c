"""
Six passive Hill-type muscles (eqs. 10-15) with the physical torque sign.

Muscle order everywhere: pectoralis major, posterior deltoid, brachialis,
triceps lateral head, biceps, triceps long head.
"""

from dataclasses import dataclass
import functools
import math

import numpy as np

from rehab_traj_planner.model.kinematics import forward_kinematics

MUSCLE_NAMES = ('pectoralis major', 'posterior deltoid', 'brachialis',
                'triceps lateral head', 'biceps', 'triceps long head')
N_MUSCLES = len(MUSCLE_NAMES)

# Table 3.
PAPER_F0 = (120.0, 120.0, 120.0, 120.0, 100.0, 100.0)
# The paper's workspace, over which l0,normal is the mean muscle length.
PAPER_WORKSPACE = ((math.radians(-20.0), math.radians(120.0)),
                   (0.0, math.radians(135.0)))


@dataclass(frozen=True)
class MuscleGeometry:
    """Constant moment levers (Table 2, as corrected in the model notes), m."""

    a1: float = 0.055
    a2: float = 0.055
    a3: float = 0.045
    a4: float = 0.045
    a51: float = 0.055
    a52: float = 0.045
    a61: float = 0.055
    a62: float = 0.045
    b1: float = 0.080
    b2: float = 0.080
    b3: float = 0.120
    b4: float = 0.120

    def length_jacobian(self):
        """Return dl/dth, the constant 6 x 2 matrix of eq. (10); eq. (11) prints its transpose."""
        return np.array([[-self.a1, 0.0], [self.a2, 0.0], [0.0, -self.a3], [0.0, self.a4],
                         [-self.a51, -self.a52], [self.a61, self.a62]])

    def length_offset(self, upper_arm_length):
        """Return the constant terms of eq. (10), m; l = (dl/dth) th + offset."""
        def mono(a, b, base):
            return math.sqrt(b * b - a * a) + a * (base - math.acos(a / b))
        l1 = upper_arm_length
        half_pi = 0.5 * math.pi
        return np.array([
            mono(self.a1, self.b1, math.pi), mono(self.a2, self.b2, half_pi),
            mono(self.a3, self.b3, math.pi), mono(self.a4, self.b4, half_pi),
            half_pi * (self.a51 + self.a52) + math.hypot(l1, self.a51 - self.a52),
            math.hypot(l1, self.a61 - self.a62)])


PAPER_GEOMETRY = MuscleGeometry()


def muscle_lengths(geometry, upper_arm_length, q):
    """Return the six muscle lengths of eq. (10), m; shape (..., 6)."""
    q = np.asarray(q, dtype=float)
    return q @ geometry.length_jacobian().T + geometry.length_offset(upper_arm_length)


@functools.lru_cache(maxsize=32)   # every profile of an arm shares it (1 ms on a 141^2 grid)
def workspace_mean_lengths(geometry, upper_arm_length, workspace=PAPER_WORKSPACE, n=141):
    """Return l0,normal: each muscle's mean length over a workspace grid (section 2.1.5)."""
    (lo1, hi1), (lo2, hi2) = workspace
    th1, th2 = np.meshgrid(np.linspace(lo1, hi1, n), np.linspace(lo2, hi2, n), indexing='ij')
    q = np.stack((th1.ravel(), th2.ravel()), axis=-1)
    mean = muscle_lengths(geometry, upper_arm_length, q).mean(axis=0)
    mean.flags.writeable = False       # shared by the cache
    return mean


def force_scales(l0, f0, k_sh):
    """Return eq. (12)'s gain F0 / (e^Ksh - 1), N, and rate Ksh / (0.5 l0), 1/m."""
    gain = np.asarray(f0, dtype=float) / math.expm1(k_sh)
    return gain, k_sh / (0.5 * np.asarray(l0, dtype=float))


def passive_force(length, l0, f0, k_sh, derivatives=1):
    """
    Return the passive force of eq. (12), N, and its slope dF/dl, N/m (right-hand at l0).

    With derivatives=2 the curvature d2F/dl2, N/m^2, is returned too.
    """
    length = np.asarray(length, dtype=float)
    gain, rate = force_scales(l0, f0, k_sh)
    growth = np.exp(rate * np.maximum(length - l0, 0.0))      # 1 at and below l0
    force = gain * (growth - 1.0)
    slope = np.where(length >= l0, gain * rate * growth, 0.0)
    if derivatives < 2:
        return force, slope
    return force, slope, slope * rate


def elastic_energy(length, l0, f0, k_sh):
    """Return the strain energy of eq. (12), the integral of F from l0 to l, J."""
    length = np.asarray(length, dtype=float)
    gain, rate = force_scales(l0, f0, k_sh)
    stretch = np.maximum(length - l0, 0.0)
    return gain * (np.expm1(rate * stretch) / rate - stretch)


@dataclass(frozen=True)
class PassiveMuscles:
    """
    The enabled muscles of one arm, ready to evaluate (eqs. 10-15).

    ``l0`` holds the nominal lengths actually used (l0,normal times the
    patient's scale); disabled muscles are left out of every sum.
    """

    jacobian: np.ndarray   # dl/dth of the enabled muscles, k x 2
    offset: np.ndarray     # eq. (10) constants, k
    l0: np.ndarray         # k, m
    f0: np.ndarray         # k, N
    k_sh: float
    index: tuple           # positions of the enabled muscles in MUSCLE_NAMES

    @classmethod
    def build(cls, arm, enabled, l0_scale, f0, k_sh, geometry=PAPER_GEOMETRY,
              workspace=PAPER_WORKSPACE):
        """Select and scale the muscles of an arm; l0 = scale * workspace mean."""
        enabled = np.asarray(enabled, dtype=bool)
        l0_normal = workspace_mean_lengths(geometry, arm.length[0], workspace)
        idx = np.flatnonzero(enabled)
        return cls(jacobian=geometry.length_jacobian()[idx],
                   offset=geometry.length_offset(arm.length[0])[idx],
                   l0=(np.asarray(l0_scale, dtype=float) * l0_normal)[idx],
                   f0=np.asarray(f0, dtype=float)[idx], k_sh=float(k_sh),
                   index=tuple(int(i) for i in idx))

    @property
    def active(self):
        """Tell whether at least one muscle is modelled."""
        return len(self.index) > 0

    def lengths(self, q):
        """Return the lengths of the enabled muscles, m; shape (..., k)."""
        return np.asarray(q, dtype=float) @ self.jacobian.T + self.offset

    def forces(self, q):
        """Return the passive force of eq. (12) and its slope for each enabled muscle."""
        return passive_force(self.lengths(q), self.l0, self.f0, self.k_sh)

    def torque(self, q):
        """Return the passive joint torque tau_muscles = -(dl/dth)^T F, N m (physical sign)."""
        force, _ = self.forces(q)
        return -force @ self.jacobian

    @functools.cached_property
    def _lever_products(self):
        """Return (dl_k/dth_i)(dl_k/dth_j) per muscle, flattened over (i, j): k x 4."""
        return np.einsum('ki,kj->kij', self.jacobian, self.jacobian).reshape(-1, 4)

    def _by_lever_products(self, per_muscle):
        """Return sum_k per_muscle_k (dl_k/dth)(dl_k/dth)^T, (..., 2, 2)."""
        return (per_muscle @ self._lever_products).reshape(per_muscle.shape[:-1] + (2, 2))

    def torque_and_stiffness(self, q):
        """Return the passive torque and its joint gradient d tau_muscles / d th, (..., 2, 2)."""
        force, slope = self.forces(q)
        return -force @ self.jacobian, -self._by_lever_products(slope)

    def curvature(self, q, weights):
        """Return sum_i weights_i d2 tau_muscles_i / dq dq, (..., 2, 2), for Newton's method."""
        _, _, second = passive_force(self.lengths(q), self.l0, self.f0, self.k_sh, 2)
        lever = np.asarray(weights, dtype=float) @ self.jacobian.T        # (..., k)
        return -self._by_lever_products(lever * second)

    def energy(self, q):
        """Return the total elastic energy of the enabled muscles, J."""
        return elastic_energy(self.lengths(q), self.l0, self.f0, self.k_sh).sum(axis=-1)

    def static_torque(self, q):
        """Return the torque holding a posture against the muscles, eq. (15), physical sign."""
        return -self.torque(q)

    def static_field(self, q):
        """Return the muscle static field |tau_static| (section 2.1.4), N m."""
        return np.linalg.norm(self.static_torque(q), axis=-1)

    def crossing_coefficients(self):
        """Return rows (c1, c2, d) with l - l0 = c1 th1 + c2 th2 + d, to locate l = l0."""
        return np.column_stack((self.jacobian, self.offset - self.l0))


def static_field_grid(muscles, arm, workspace=PAPER_WORKSPACE, n=(57, 55)):
    """
    Evaluate the static field on a uniform joint-space grid of the workspace.

    Returns th1 (n1,), th2 (n2,), the hand positions (n1, n2, 2) and
    |tau_static| (n1, n2); ``muscles`` None (no muscle modelled) gives a zero field.
    """
    (lo1, hi1), (lo2, hi2) = workspace
    th1, th2 = np.linspace(lo1, hi1, n[0]), np.linspace(lo2, hi2, n[1])
    q = np.stack(np.meshgrid(th1, th2, indexing='ij'), axis=-1)
    field = np.zeros(q.shape[:-1]) if muscles is None else muscles.static_field(q)
    return th1, th2, forward_kinematics(arm, q), field
