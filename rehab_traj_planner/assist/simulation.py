"""
The mock robot's physics: the patient's arm on an impedance-controlled robot (no rclpy).

The simulated arm is the patient's two-link arm with their passive muscles
(eq. 3). Three torques act on it:

* the simulated patient's own torque, which follows the plan's required
  torque within their capacity: clip(tau_req(t), -c, c), with tau_req the
  inverse dynamics (eq. 3) of the reference at time t;
* the robot's trajectory effort (the assist-as-needed feedforward the
  planner sent), interpolated linearly between samples as
  joint_trajectory_controller does;
* the robot's impedance, a PD law around the planned positions and
  velocities. The robot's total torque (feedforward + PD) is saturated at
  the patient profile's robot torque limit.

The reference between samples is the C2 quintic Hermite spline through the
positions, velocities and accelerations of the samples
(interpolation.QuinticHermite), as joint_trajectory_controller interpolates.
Before and after a trajectory the robot holds its set point and compensates
the patient's static deficit (assist-as-needed on the holding torque).

Integration is fixed-step RK4 at ``rate`` Hz or faster (each trajectory
segment is split into equal substeps no longer than 1/rate), so that the
arm's state is measured exactly at every trajectory sample time.
"""

from dataclasses import dataclass
import math

import numpy as np

from rehab_traj_planner.assist.assistance import patient_torque, robot_feedforward
from rehab_traj_planner.model.dynamics import forward_dynamics, inverse_dynamics
from rehab_traj_planner.model.kinematics import forward_kinematics
from rehab_traj_planner.solvers.interpolation import QuinticHermite

HOLD_BLOCK = 0.01    # s, integration block while holding a set point


@dataclass(frozen=True)
class Impedance:
    """The robot's joint impedance: stiffness (N m/rad) and damping (N m s/rad) per joint."""

    stiffness: tuple = (60.0, 40.0)
    damping: tuple = (5.0, 3.0)

    def __post_init__(self):
        """Check the gains."""
        for name in ('stiffness', 'damping'):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (2,) or not np.all(np.isfinite(value)) or np.any(value < 0.0):
                raise ValueError(f'impedance {name} must be two finite numbers >= 0')
            object.__setattr__(self, name, tuple(float(v) for v in value))

    def torque(self, q_des, qd_des, q, qd):
        """PD torque around the set point, N m."""
        return (np.asarray(self.stiffness) * (q_des - q)
                + np.asarray(self.damping) * (qd_des - qd))


class Reference:
    """
    A joint trajectory to execute: samples at times t (s, from 0, strictly increasing).

    ``q``, ``qd``, ``qdd`` and ``effort`` are n x 2 (rad, rad/s, rad/s^2,
    N m). Missing velocities or accelerations are differentiated from the
    positions; missing effort is zero.
    """

    def __init__(self, t, q, qd=None, qdd=None, effort=None):
        """Check and store the samples."""
        t = np.asarray(t, dtype=float)
        q = np.asarray(q, dtype=float)
        if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or t[0] < 0.0:
            raise ValueError('trajectory times must be finite and start at or after 0 s')
        if t.size > 1 and np.any(np.diff(t) <= 0.0):
            raise ValueError('trajectory times must be strictly increasing')
        if q.shape != (t.size, 2) or not np.all(np.isfinite(q)):
            raise ValueError(f'trajectory positions must be finite, shape ({t.size}, 2)')
        if t[0] > 0.0:
            raise ValueError('trajectory must start at 0 s (use Reference.from_state)')

        def fill(value, source, name):
            if value is None:
                if t.size == 1:
                    return np.zeros_like(q)
                return np.gradient(source, t, axis=0)
            value = np.asarray(value, dtype=float)
            if value.shape != q.shape or not np.all(np.isfinite(value)):
                raise ValueError(f'trajectory {name} must be finite, shape {q.shape}')
            return value
        self.t = t
        self.q = q
        self.qd = fill(qd, q, 'velocities')
        self.qdd = fill(qdd, self.qd, 'accelerations')
        self.effort = np.zeros_like(q) if effort is None else fill(effort, None, 'effort')
        self._spline = QuinticHermite(t, q, self.qd, self.qdd) if t.size > 1 else None

    @classmethod
    def from_state(cls, t, q, qd, qdd, effort, q_now, qd_now):
        """
        Build a Reference that starts from the current state if t[0] > 0 s.

        As joint_trajectory_controller does, the arm's state at 0 s is
        prepended (zero acceleration and effort) when t[0] > 0.
        """
        t = np.asarray(t, dtype=float)
        if t.size and t[0] > 0.0:
            def prepend(value, first):
                return None if value is None else np.vstack((first, value))
            zero = np.zeros((1, 2))
            return cls(np.concatenate(([0.0], t)),
                       np.vstack((np.reshape(q_now, (1, 2)), q)),
                       prepend(qd, np.reshape(qd_now, (1, 2))), prepend(qdd, zero),
                       prepend(effort, zero))
        return cls(t, q, qd, qdd, effort)

    @property
    def duration(self):
        """Time of the last sample, s."""
        return float(self.t[-1])

    def evaluate(self, times):
        """Set point (q, qd, qdd) on the quintic spline at the given times (held after the end)."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        out_q = np.empty((times.size, 2))
        out_qd = np.empty((times.size, 2))
        out_qdd = np.empty((times.size, 2))
        after = times > self.t[-1] if self.t.size > 1 else np.ones(times.size, bool)
        out_q[after] = self.q[-1]
        out_qd[after] = self.qd[-1]
        out_qdd[after] = 0.0
        inside = ~after
        if np.any(inside):
            out_q[inside], out_qd[inside], out_qdd[inside] = self._spline(times[inside])
        return out_q, out_qd, out_qdd

    def effort_at(self, times):
        """Effort interpolated linearly between samples (last value held), N m."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        return np.stack([np.interp(times, self.t, self.effort[:, j]) for j in range(2)],
                        axis=-1)


@dataclass
class TrialReport:
    """
    Tracking of one executed trajectory, sampled at the trajectory's own times.

    Arrays are n x 2 unless noted: the set point (q_des, qd_des), the
    measured state (q, qd), the tracking error e = q_des - q (rad) and
    e_d = qd_des - qd (rad/s), the robot's applied feedforward, the robot's
    total torque (feedforward + PD, saturated) and the patient's own torque
    (N m), and the measured and planned hand paths (m). ``settled_*`` is the
    state after ``settle_time`` s of holding the goal.
    """

    t: np.ndarray
    q_des: np.ndarray
    qd_des: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    feedforward: np.ndarray
    robot_torque: np.ndarray
    patient_torque: np.ndarray
    hand: np.ndarray
    hand_des: np.ndarray
    settle_time: float
    settled_q: np.ndarray

    @property
    def error(self):
        """Joint tracking error q_des - q, rad (n x 2)."""
        return self.q_des - self.q

    @property
    def velocity_error(self):
        """Joint velocity error qd_des - qd, rad/s (n x 2)."""
        return self.qd_des - self.qd

    @property
    def rms_error(self):
        """RMS joint error over the trial, rad (2,)."""
        return np.sqrt(np.mean(self.error ** 2, axis=0))

    @property
    def max_error(self):
        """Largest absolute joint error, rad (2,)."""
        return np.max(np.abs(self.error), axis=0)

    @property
    def final_error(self):
        """Joint error at the last trajectory sample, rad (2,)."""
        return self.error[-1]

    @property
    def final_hand_error(self):
        """Hand distance from the planned goal at the last sample, m."""
        return float(np.linalg.norm(self.hand[-1] - self.hand_des[-1]))

    @property
    def rms_hand_error(self):
        """RMS hand distance from the planned path, m."""
        return float(np.sqrt(np.mean(np.sum((self.hand - self.hand_des) ** 2, axis=1))))

    @property
    def settled_error(self):
        """Joint error from the goal after settling, rad (2,)."""
        return self.q_des[-1] - self.settled_q

    def as_dict(self):
        """Summary figures in SI units."""
        return {'duration': float(self.t[-1]), 'samples': int(self.t.size),
                'rms_error': self.rms_error.tolist(), 'max_error': self.max_error.tolist(),
                'final_error': self.final_error.tolist(),
                'final_hand_error': self.final_hand_error,
                'rms_hand_error': self.rms_hand_error,
                'settled_error': self.settled_error.tolist(),
                'max_feedforward': np.max(np.abs(self.feedforward), axis=0).tolist(),
                'max_robot_torque': np.max(np.abs(self.robot_torque), axis=0).tolist()}


class ArmSimulation:
    """
    The patient's arm on the robot, integrated with fixed-step RK4.

    ``patient`` is a Patient (arm, muscles, assistance and robot torque
    limit). ``capacity`` is the simulated patient's true voluntary torque
    (2,) N m; None takes the profile's voluntary_capacity.
    ``use_feedforward`` False ignores the trajectory effort and the static
    compensation (PD alone). ``settle_time`` is how long the goal is held
    after a trajectory before its TrialReport is made.
    """

    def __init__(self, patient, impedance=None, rate=1000.0, capacity=None,
                 use_feedforward=True, settle_time=0.3):
        """Set up the simulation with the arm at rest at zero."""
        if not (math.isfinite(rate) and rate >= 1000.0):
            raise ValueError(f'integration rate must be at least 1000 Hz, got {rate}')
        if not (math.isfinite(settle_time) and settle_time >= 0.0):
            raise ValueError(f'settle time must be >= 0 s, got {settle_time}')
        self.patient = patient
        self.impedance = Impedance() if impedance is None else impedance
        self.rate = float(rate)
        self.capacity = np.array(patient.voluntary_capacity if capacity is None else capacity,
                                 dtype=float)
        if self.capacity.shape != (2,) or np.any(self.capacity < 0.0):
            raise ValueError('simulated capacity must be two torques >= 0 N m')
        self.use_feedforward = bool(use_feedforward)
        self.settle_time = float(settle_time)
        self.time = 0.0
        self.q = np.zeros(2)
        self.qd = np.zeros(2)
        self.robot_torque = np.zeros(2)
        self._hold = np.zeros(2)
        self._trial = None

    # -- state ------------------------------------------------------------

    def reset(self, q, qd=(0.0, 0.0)):
        """Put the arm at a posture (rad) and velocity, hold it there, and drop any trial."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if q.shape != (2,) or qd.shape != (2,) or not np.all(np.isfinite(np.r_[q, qd])):
            raise ValueError('reset state must be two finite angles and velocities')
        self.q, self.qd = q.copy(), qd.copy()
        self._hold = q.copy()
        self._trial = None
        self.robot_torque = self._hold_inputs(np.array([self.time]))[3][0]

    @property
    def busy(self):
        """Tell whether a trajectory is being executed or settled."""
        return self._trial is not None

    @property
    def hand(self):
        """Return the current hand position, m."""
        return forward_kinematics(self.patient.arm, self.q)

    # -- control ----------------------------------------------------------

    def execute(self, reference):
        """Start executing a Reference now; a running trial is replaced (no report)."""
        self._trial = {'ref': reference, 'start': self.time, 'k': 0,
                       'settle_until': None, 'samples': []}
        self._trial['samples'].append(self._measure(reference, 0))

    def advance_to(self, time, on_block=None):
        """
        Integrate whole blocks while they end at or before ``time`` (s).

        Blocks are the trajectory's sample intervals, or HOLD_BLOCK while
        holding. ``on_block()`` is called after each block. Returns the
        TrialReports finished on the way.
        """
        reports = []
        while True:
            start, end, kind = self._next_block()
            if end > time + 1e-12:
                return reports
            self._run_block(start, end, kind)
            report = self._after_block(kind)
            if report is not None:
                reports.append(report)
            if on_block is not None:
                on_block()

    def advance(self, duration, on_block=None):
        """Integrate about ``duration`` s (whole blocks); returns finished TrialReports."""
        return self.advance_to(self.time + duration, on_block)

    def run(self, reference, on_block=None):
        """Execute a Reference to the end of its settling and return its TrialReport."""
        self.execute(reference)
        while True:
            _, end, _ = self._next_block()
            for report in self.advance_to(end, on_block):
                return report

    # -- internals --------------------------------------------------------

    def _next_block(self):
        trial = self._trial
        if trial is None:
            return self.time, self.time + HOLD_BLOCK, 'hold'
        ref, k = trial['ref'], trial['k']
        if k < ref.t.size - 1:
            return self.time, trial['start'] + ref.t[k + 1], 'trial'
        if trial['settle_until'] is None:
            trial['settle_until'] = self.time + self.settle_time
        remaining = trial['settle_until'] - self.time
        if remaining <= 1e-12:
            return self.time, self.time, 'report'
        return self.time, self.time + min(HOLD_BLOCK, remaining), 'settle'

    def _hold_inputs(self, times):
        n = times.size
        q_des = np.tile(self._hold, (n, 1))
        qd_des = np.zeros((n, 2))
        required = inverse_dynamics(self.patient.arm, q_des, qd_des, np.zeros((n, 2)),
                                    self.patient.muscles)
        ff = robot_feedforward(required, self.patient) if self.use_feedforward else \
            np.zeros((n, 2))
        return q_des, qd_des, patient_torque(required, self.capacity), ff

    def _trial_inputs(self, times):
        trial = self._trial
        ref = trial['ref']
        local = times - trial['start']
        q_des, qd_des, qdd_des = ref.evaluate(local)
        required = inverse_dynamics(self.patient.arm, q_des, qd_des, qdd_des,
                                    self.patient.muscles)
        if self.use_feedforward:
            ff = np.clip(ref.effort_at(local), -self.patient.max_robot_torque,
                         self.patient.max_robot_torque)
        else:
            ff = np.zeros_like(q_des)
        return q_des, qd_des, patient_torque(required, self.capacity), ff

    def _inputs(self, times, kind):
        return self._trial_inputs(times) if kind == 'trial' else self._hold_inputs(times)

    def _robot(self, q_des, qd_des, ff, q, qd):
        limit = self.patient.max_robot_torque
        return np.clip(ff + self.impedance.torque(q_des, qd_des, q, qd), -limit, limit)

    def _run_block(self, start, end, kind):
        length = end - start
        if length <= 0.0:
            return
        m = max(1, int(math.ceil(length * self.rate - 1e-9)))
        h = length / m
        times = start + 0.5 * h * np.arange(2 * m + 1)
        q_des, qd_des, own, ff = self._inputs(times, kind)
        arm, muscles = self.patient.arm, self.patient.muscles
        q, qd = self.q, self.qd

        def accel(i, q, qd):
            tau = own[i] + self._robot(q_des[i], qd_des[i], ff[i], q, qd)
            return forward_dynamics(arm, q, qd, tau, muscles)

        for step in range(m):
            i = 2 * step
            k1v, k1a = qd, accel(i, q, qd)
            k2v = qd + 0.5 * h * k1a
            k2a = accel(i + 1, q + 0.5 * h * k1v, k2v)
            k3v = qd + 0.5 * h * k2a
            k3a = accel(i + 1, q + 0.5 * h * k2v, k3v)
            k4v = qd + h * k3a
            k4a = accel(i + 2, q + h * k3v, k4v)
            q = q + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            qd = qd + h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        self.q, self.qd = q, qd
        self.time = end
        self.robot_torque = self._robot(q_des[-1], qd_des[-1], ff[-1], q, qd)

    def _measure(self, ref, k):
        q_des, qd_des, own, ff = self._trial_inputs(np.array([self.time]))
        robot = self._robot(q_des[0], qd_des[0], ff[0], self.q, self.qd)
        return (ref.q[k], ref.qd[k], self.q.copy(), self.qd.copy(), ff[0], robot, own[0])

    def _after_block(self, kind):
        trial = self._trial
        if kind == 'trial':
            trial['k'] += 1
            trial['samples'].append(self._measure(trial['ref'], trial['k']))
            if trial['k'] == trial['ref'].t.size - 1:
                self._hold = trial['ref'].q[-1].copy()
            return None
        if kind == 'report':
            self._trial = None
            return self._report(trial)
        return None

    def _report(self, trial):
        ref = trial['ref']
        cols = [np.array(c) for c in zip(*trial['samples'])]
        q_des, qd_des, q, qd, ff, robot, own = cols
        arm = self.patient.arm
        return TrialReport(t=ref.t.copy(), q_des=q_des, qd_des=qd_des, q=q, qd=qd,
                           feedforward=ff, robot_torque=robot, patient_torque=own,
                           hand=forward_kinematics(arm, q),
                           hand_des=forward_kinematics(arm, q_des),
                           settle_time=self.settle_time, settled_q=self.q.copy())


def simulate_trial(patient, reference, start=None, impedance=None, capacity=None,
                   use_feedforward=True, settle_time=0.3, rate=1000.0):
    """Execute one Reference from rest at ``start`` (default: its first sample) offline."""
    sim = ArmSimulation(patient, impedance=impedance, rate=rate, capacity=capacity,
                        use_feedforward=use_feedforward, settle_time=settle_time)
    sim.reset(reference.q[0] if start is None else start)
    return sim.run(reference)
