"""The paper's postures (Table 4), reaches and durations (Table 5), and a duration law."""

import math

import numpy as np

from rehab_traj_planner.model.arm import TABLE1
from rehab_traj_planner.model.kinematics import forward_kinematics

# Table 4, (th1, th2) in rad.
POSTURES = {name: (math.radians(a), math.radians(b)) for name, (a, b) in {
    'S1': (110.0, 90.0), 'S2': (65.0, 90.0), 'S3': (20.0, 90.0),
    'T1': (95.0, 25.0), 'T2': (50.0, 25.0), 'T3': (5.0, 25.0)}.items()}

# Table 5, s.
TABLE5_DURATIONS = {
    ('S1', 'T1'): 0.72, ('S1', 'T2'): 0.83, ('S1', 'T3'): 0.90,
    ('S2', 'T1'): 0.60, ('S2', 'T2'): 0.72, ('S2', 'T3'): 0.83,
    ('S3', 'T1'): 0.66, ('S3', 'T2'): 0.60, ('S3', 'T3'): 0.72}

# Table 5's parts A-C, in the paper's order.
PAPER_REACHES = tuple(TABLE5_DURATIONS)
PARTS = {'A': PAPER_REACHES[0:3], 'B': PAPER_REACHES[3:6], 'C': PAPER_REACHES[6:9]}


def reach_distance(start, goal, arm=TABLE1):
    """Return the straight hand distance between two postures, m (Table 5's 'Distance')."""
    hand = forward_kinematics(arm, np.array([start, goal], dtype=float))
    return float(np.linalg.norm(hand[1] - hand[0]))


def _fit_duration_law():
    # Least squares T = a + b D over Table 5 (D from the Table 1 arm).
    dist = np.array([reach_distance(POSTURES[s], POSTURES[g]) for s, g in PAPER_REACHES])
    dur = np.array([TABLE5_DURATIONS[r] for r in PAPER_REACHES])
    slope, intercept = np.polyfit(dist, dur, 1)
    return float(intercept), float(slope)


DURATION_INTERCEPT, DURATION_SLOPE = _fit_duration_law()


def duration_law(distance):
    """Return the duration, s, for a hand distance, m: T = a + b D fitted to Table 5."""
    distance = float(distance)
    if not (math.isfinite(distance) and distance >= 0.0):
        raise ValueError(f'reach distance must be a non-negative number of metres, got {distance}')
    return DURATION_INTERCEPT + DURATION_SLOPE * distance


def default_duration(start, goal, arm=TABLE1):
    """Return Table 5's duration for a paper pair of postures, else the fitted law."""
    for (s, g), dur in TABLE5_DURATIONS.items():
        if np.allclose(start, POSTURES[s], atol=1e-9) and np.allclose(goal, POSTURES[g],
                                                                      atol=1e-9):
            return dur
    return duration_law(reach_distance(start, goal, arm))


def parse_posture(text):
    """Parse a paper posture name (S1-S3, T1-T3) or 'th1,th2' in degrees, to radians."""
    key = text.strip().upper()
    if key in POSTURES:
        return np.array(POSTURES[key])
    parts = text.split(',')
    try:
        if len(parts) != 2:
            raise ValueError
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f'posture {text!r} is neither a paper posture (S1-S3, T1-T3) nor '
                         "'th1,th2' in degrees") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f'posture {text!r} must be finite angles in degrees')
    return np.radians(values)
