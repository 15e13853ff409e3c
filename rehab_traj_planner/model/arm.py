"""Arm segment parameters: the paper's Table 1, or de Leva (1996) from anthropometry."""

from dataclasses import dataclass
import math

import numpy as np

SIDES = ('right', 'left')
# Eq. (16): joint viscosity, N m s.
PAPER_DAMPING = ((0.74, 0.10), (0.10, 0.82))

# de Leva (1996), Table 4: segment length of the reference subject (m), mass
# fraction of body mass, COM from the proximal end and radius of gyration for
# flexion-extension (transverse axis), both as fractions of segment length.
_DE_LEVA = {
    'male': {
        'stature': 1.741,
        'upper_arm': (0.2817, 0.0271, 0.5772, 0.269),
        'forearm': (0.2689, 0.0162, 0.4574, 0.265),
        'hand': (0.0862, 0.0061, 0.7900, 0.513),
    },
    'female': {
        'stature': 1.735,
        'upper_arm': (0.2751, 0.0255, 0.5754, 0.260),
        'forearm': (0.2643, 0.0138, 0.4559, 0.257),
        'hand': (0.0780, 0.0056, 0.7474, 0.454),
    },
}

# The paper's link 2 ends at the distal end of the first phalanx of the middle
# finger; de Leva's hand ends at MET3. The proximal phalanx adds, as a fraction
# of stature (adult means, Buryanov & Kotiuk 2010):
_PROXIMAL_PHALANX = {'male': 0.0258, 'female': 0.0240}


@dataclass(frozen=True)
class ArmParameters:
    """
    Two-link planar arm (Fig. 1a, Table 1), SI units.

    ``length``, ``mass``, ``com`` (L_g, from the proximal joint) and ``inertia``
    (about the segment COM) are (upper arm, forearm + hand) pairs. ``side`` is
    'right' (the paper's arm) or 'left': the joint angles keep their anatomical
    meaning, and kinematics.py mirrors the hand x of a left arm.
    """

    length: tuple = (0.298, 0.419)
    mass: tuple = (2.089, 1.912)
    com: tuple = (0.152, 0.181)
    inertia: tuple = (0.0159, 0.0257)
    damping: tuple = PAPER_DAMPING
    side: str = 'right'

    def __post_init__(self):
        """Check that every parameter is physical."""
        if self.side not in SIDES:
            raise ValueError(f"arm side must be 'right' or 'left', got {self.side!r}")
        for name in ('length', 'mass', 'com', 'inertia'):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (2,) or not np.all(np.isfinite(value)):
                raise ValueError(f'arm {name} must be two finite numbers, got {value.tolist()}')
            if np.any(value <= 0.0):
                raise ValueError(f'arm {name} must be positive, got {value.tolist()}')
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if not all(0.0 < c < seg for c, seg in zip(self.com, self.length)):
            raise ValueError(f'arm com {self.com} m must lie inside the segments {self.length} m')
        b = np.asarray(self.damping, dtype=float).reshape(-1)
        if b.shape != (4,) or not np.all(np.isfinite(b)):
            raise ValueError('arm damping must be four finite numbers [b11, b12, b21, b22]')
        b = b.reshape(2, 2)
        if np.any(np.linalg.eigvalsh(0.5 * (b + b.T)) < 0.0):
            raise ValueError(f'arm damping {b.tolist()} N m s must be positive semi-definite')
        object.__setattr__(self, 'damping', tuple(tuple(float(v) for v in r) for r in b))

    @property
    def alpha(self):
        """Eq. (7), kg m^2."""
        return (self.inertia[0] + self.inertia[1] + self.mass[0] * self.com[0] ** 2
                + self.mass[1] * (self.length[0] ** 2 + self.com[1] ** 2))

    @property
    def beta(self):
        """Eq. (8), kg m^2."""
        return self.mass[1] * self.length[0] * self.com[1]

    @property
    def delta(self):
        """Eq. (9), kg m^2."""
        return self.inertia[1] + self.mass[1] * self.com[1] ** 2

    @property
    def damping_matrix(self):
        """Eq. (6) as a 2 x 2 array, N m s."""
        return np.array(self.damping)

    @property
    def reach(self):
        """Largest shoulder-to-hand distance, m."""
        return self.length[0] + self.length[1]


TABLE1 = ArmParameters()


def arm_from_anthropometry(height, body_mass, sex='male', damping=PAPER_DAMPING, side='right'):
    """
    Scale de Leva (1996) segment fractions to a patient's height (m) and mass (kg).

    The forearm and hand are joined into link 2 by the parallel-axis theorem;
    link 2 is measured to the paper's fingertip landmark.
    """
    sex = str(sex).lower()
    if sex not in _DE_LEVA:
        raise ValueError(f"sex must be 'male' or 'female', got {sex!r}")
    for name, value, low, high in (('height', height, 1.0, 2.5),
                                   ('body mass', body_mass, 20.0, 250.0)):
        if not (math.isfinite(value) and low <= value <= high):
            raise ValueError(f'{name} {value} is outside the plausible adult range {low}..{high}')
    table = _DE_LEVA[sex]
    scale = height / table['stature']

    def segment(name):
        length, mass_fraction, com_fraction, gyration = table[name]
        length *= scale
        mass = mass_fraction * body_mass
        return length, mass, com_fraction * length, mass * (gyration * length) ** 2

    l1, m1, c1, i1 = segment('upper_arm')
    lf, mf, cf, i_f = segment('forearm')
    _, mh, ch, ih = segment('hand')
    m2 = mf + mh
    hand_com = lf + ch
    c2 = (mf * cf + mh * hand_com) / m2
    i2 = i_f + mf * (cf - c2) ** 2 + ih + mh * (hand_com - c2) ** 2
    l2 = lf + (table['hand'][0] + _PROXIMAL_PHALANX[sex] * table['stature']) * scale
    return ArmParameters(length=(l1, l2), mass=(m1, m2), com=(c1, c2),
                         inertia=(i1, i2), damping=damping, side=side)
