"""
Assist-as-needed torque feedforward and its trial-to-trial adaptation.

The robot supplies only the torque the patient cannot (no rclpy here):

* The plan's required joint torque tau_req(t) (eq. 3) is compared per joint
  with the patient's voluntary capacity c (N m). The deficit is the part of
  tau_req beyond +-c: d = tau_req - clip(tau_req, -c, c).
* The robot's feedforward on trial k of a reach is
  tau_ff,k(t) = sat(a (d(t) + u_k(t)), tau_max), with the assistance level
  a in [0, 1] scaling the whole robot share (model-based and learned, so
  a = 0 switches the assistance off) and the robot's torque limit tau_max.
* u_k is learned from trial to trial by the error-based rule with forgetting
  of Emken et al. (2007): u_{k+1}(t) = f u_k(t) + g e_k(t), with the
  forgetting factor f < 1, the gain g (N m/rad) and e_k = q_plan - q_measured
  (rad) the joint tracking error of trial k of the same reach, sample by
  sample. u_0 = 0. Where the patient falls behind the plan (e_k in the
  direction of motion) the assistance grows; where they manage (e_k ~ 0) it
  decays by f per trial, so the patient has to take over. u is kept within
  +-tau_max (anti-windup).
* What nobody supplies is reported, not hidden: the unmet torque is the
  part of the deficit d the robot's torque leaves uncovered, because of the
  robot's torque limit, an assistance level below 1 or learned assistance
  below the model's deficit. assistance_shortfall() says how much, where and
  why, in words for the clinician's engineer.

Reaches are keyed by start and goal posture (rad) and duration (s), matched
within a tolerance, so a reach re-planned from a measured joint state still
finds its history.
"""

from dataclasses import dataclass
import math

import numpy as np


def _pair(value, name):
    value = np.asarray(value, dtype=float)
    if value.shape != (2,) or not np.all(np.isfinite(value)):
        raise ValueError(f'{name} must be two finite numbers (shoulder, elbow)')
    return value


def _samples(value, name):
    value = np.asarray(value, dtype=float)
    if value.ndim != 2 or value.shape[1] != 2 or not np.all(np.isfinite(value)):
        raise ValueError(f'{name} must be a finite n x 2 array (shoulder, elbow)')
    return value


def torque_deficit(required, capacity):
    """
    Part of the required torque beyond the voluntary capacity, N m, same shape.

    ``required`` is (..., 2) N m, ``capacity`` the non-negative torque (2,) the
    patient can produce at shoulder and elbow.
    """
    required = np.asarray(required, dtype=float)
    capacity = np.asarray(capacity, dtype=float)
    if np.any(capacity < 0.0):
        raise ValueError(f'voluntary capacity must be >= 0 N m, got {capacity.tolist()}')
    return required - np.clip(required, -capacity, capacity)


def patient_torque(required, capacity):
    """Return the simulated patient's own torque: the requirement within capacity, N m."""
    required = np.asarray(required, dtype=float)
    capacity = np.asarray(capacity, dtype=float)
    return np.clip(required, -capacity, capacity)


def robot_feedforward(required, patient, learned=None):
    """
    Assist-as-needed robot torque sat(a (d + u), tau_max) for a plan's required torque.

    ``required`` is the plan's joint torque (n x 2, N m), ``patient`` a
    Patient (voluntary_capacity, assistance_level, max_robot_torque) and
    ``learned`` the adapted term u_k (n x 2, N m) or None for the first trial.
    The level a scales the learned term too: level 0 is no assistance at
    all. The result never exceeds the robot's torque limit.
    """
    required = _samples(required, 'required torque')
    share = torque_deficit(required, patient.voluntary_capacity)
    if learned is not None:
        learned = _samples(learned, 'learned assistance')
        if learned.shape != required.shape:
            raise ValueError(f'learned assistance has shape {learned.shape}, '
                             f'the plan {required.shape}')
        share = share + learned
    limit = np.asarray(patient.max_robot_torque, dtype=float)
    return np.clip(patient.assistance_level * share, -limit, limit)


def unmet_torque(required, patient, robot):
    """
    Return the required torque neither the patient nor the robot supplies, N m (n x 2).

    Per sample and joint this is required - clip(required, -c, c) - robot,
    the deficit d less the robot's (saturated) torque, counted only as far
    as the robot leaves d uncovered: a robot torque beyond the deficit (e.g.
    learned assistance) leaves nothing unmet, and where d = 0 nothing is. It
    has the sign of d.
    """
    required = _samples(required, 'required torque')
    robot = _samples(robot, 'robot torque')
    if robot.shape != required.shape:
        raise ValueError(f'robot torque has shape {robot.shape}, the plan {required.shape}')
    deficit = torque_deficit(required, patient.voluntary_capacity)
    gap = deficit - robot
    return np.where(deficit > 0.0, np.maximum(gap, 0.0),
                    np.where(deficit < 0.0, np.minimum(gap, 0.0), 0.0))


UNMET_TOLERANCE = 0.05   # N m; less unmet torque than this is not worth a warning
JOINTS = ('shoulder', 'elbow')


@dataclass(frozen=True)
class Shortfall:
    """How much of a plan's required torque is unmet (N m, per joint) and why."""

    unmet: np.ndarray       # n x 2, unmet_torque()
    peak: np.ndarray        # (2,) max |unmet| over the plan per joint
    joint: int              # the joint with the largest unmet torque
    robot_limited: bool     # the robot is at its torque limit where that joint's peak is
    message: str            # '' when nothing worth a warning is unmet

    def __bool__(self):
        """Tell whether enough torque is unmet to warn about it."""
        return bool(self.message)


def assistance_shortfall(required, patient, robot, tolerance=UNMET_TOLERANCE):
    """
    Say how much of the required torque the patient and the robot leave unmet, and why.

    ``required`` and ``robot`` are n x 2 (N m), the plan's torque and the
    robot's feedforward (robot_feedforward()). The Shortfall's message is
    empty when no joint has more than ``tolerance`` N m unmet; otherwise it
    names the joint, the torque and the cause (the robot's torque limit,
    assistance.level below 1, or learned assistance below the deficit) and
    what to change.
    """
    unmet = unmet_torque(required, patient, robot)
    peak = np.max(np.abs(unmet), axis=0) if unmet.size else np.zeros(2)
    j = int(np.argmax(peak))
    if unmet.size == 0 or peak[j] <= tolerance:
        return Shortfall(unmet, peak, j, False, '')
    i = int(np.argmax(np.abs(unmet[:, j])))
    limit = float(patient.max_robot_torque[j])
    robot_limited = abs(float(np.asarray(robot)[i, j])) >= limit * (1.0 - 1e-12)
    amount = f'{peak[j]:.1f} N m of the {JOINTS[j]} torque this reach needs'
    capacity = f"the patient's voluntary capacity is {patient.voluntary_capacity[j]:.1f} N m"
    level = float(patient.assistance_level)
    if robot_limited:
        message = (f'the robot cannot supply {amount} (limit {limit:.1f} N m): give the reach '
                   'more time or raise assistance.max_robot_torque')
    elif level < 1.0:
        message = (f'with assistance.level {level:g} nobody supplies {amount} ({capacity}): '
                   'the patient may fall behind the plan; raise assistance.level or give the '
                   'reach more time')
    else:
        message = (f'the learned assistance leaves {amount} unsupplied ({capacity}): '
                   'the trial-to-trial adaptation found the patient doing more than the '
                   'model expects')
    return Shortfall(unmet, peak, j, robot_limited, message)


def adapt(learned, error, forgetting, gain, limit):
    """
    One step of Emken et al. (2007): u_{k+1} = f u_k + g e_k, kept within +-limit.

    ``learned`` u_k (n x 2, N m) or None for zero, ``error`` e_k (n x 2, rad),
    ``forgetting`` f in [0, 1), ``gain`` g >= 0 (N m/rad), ``limit`` (2,) N m.
    """
    error = _samples(error, 'tracking error')
    if not (0.0 <= forgetting < 1.0):
        raise ValueError(f'forgetting factor must be in [0, 1), got {forgetting}')
    if not (math.isfinite(gain) and gain >= 0.0):
        raise ValueError(f'adaptation gain must be >= 0 N m/rad, got {gain}')
    previous = np.zeros_like(error) if learned is None else _samples(learned, 'learned')
    if previous.shape != error.shape:
        raise ValueError(f'learned assistance has shape {previous.shape}, '
                         f'the tracking error {error.shape}')
    limit = _pair(limit, 'robot torque limit')
    return np.clip(forgetting * previous + gain * error, -limit, limit)


@dataclass
class ReachHistory:
    """What one reach has learned: u on its own time grid, after ``trials`` reports."""

    start: np.ndarray
    goal: np.ndarray
    duration: float
    t: np.ndarray
    learned: np.ndarray
    trials: int

    def learned_at(self, t):
        """Return the learned term resampled at times t (s), N m; zero outside the reach."""
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.t, self.learned[:, j], left=0.0, right=0.0)
                         for j in range(2)], axis=-1)


class AdaptationMemory:
    """
    Learned assistance u_k per reach, keyed by start, goal and duration.

    Two reaches are the same when each joint of start and goal agrees within
    ``tolerance`` rad and the durations within ``duration_tolerance`` s.
    The least recently used reaches are dropped beyond ``capacity``.
    Not thread-safe: the node guards it with its lock.
    """

    def __init__(self, tolerance=0.02, duration_tolerance=1e-3, capacity=256):
        """Create an empty memory."""
        if not (tolerance >= 0.0 and duration_tolerance >= 0.0 and capacity >= 1):
            raise ValueError('tolerances must be >= 0 and the capacity >= 1')
        self.tolerance = float(tolerance)
        self.duration_tolerance = float(duration_tolerance)
        self.capacity = int(capacity)
        self._reaches = []

    def __len__(self):
        """Return the number of reaches with a history."""
        return len(self._reaches)

    def reset(self):
        """Forget everything, e.g. when another patient is loaded."""
        self._reaches.clear()

    def find(self, start, goal, duration):
        """Return the ReachHistory of a reach, or None."""
        start, goal = _pair(start, 'start'), _pair(goal, 'goal')
        best, best_distance = None, math.inf
        for history in self._reaches:
            if abs(history.duration - duration) > self.duration_tolerance:
                continue
            distance = max(np.max(np.abs(history.start - start)),
                           np.max(np.abs(history.goal - goal)))
            if distance <= self.tolerance and distance < best_distance:
                best, best_distance = history, distance
        return best

    def learned(self, start, goal, duration, t):
        """u_k of a reach at times t (s) and its trial count k; zeros and 0 if new."""
        history = self.find(start, goal, duration)
        if history is None:
            return np.zeros((np.size(t), 2)), 0
        return history.learned_at(t), history.trials

    def update(self, start, goal, duration, t, used, error, forgetting, gain, limit):
        """
        Record trial k of a reach: u_{k+1} = f u_k + g e_k. Returns the ReachHistory.

        ``used`` is the u_k that trial ran with (n x 2), ``error`` its
        tracking error e_k (n x 2, rad), both at times t (s).
        """
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0.0):
            raise ValueError('trial times must be strictly increasing')
        new = adapt(used, error, forgetting, gain, limit)
        if new.shape[0] != t.size:
            raise ValueError(f'{new.shape[0]} error samples for {t.size} times')
        history = self.find(start, goal, duration)
        if history is None:
            history = ReachHistory(_pair(start, 'start').copy(), _pair(goal, 'goal').copy(),
                                   float(duration), t.copy(), new, 1)
        else:
            self._reaches.remove(history)
            history.t, history.learned, history.trials = t.copy(), new, history.trials + 1
        self._reaches.append(history)
        del self._reaches[:-self.capacity]
        return history
