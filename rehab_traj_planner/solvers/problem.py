"""The rest-to-rest reaching problem shared by every solver (Appendix A)."""

from dataclasses import dataclass
import math
import time

import numpy as np

from rehab_traj_planner.model.dynamics import inverse_dynamics
from rehab_traj_planner.model.kinematics import forward_kinematics, joint_motion_from_hand

COSTS = ('torque', 'torque_change', 'jerk')
BOUNDARY_ACCELERATIONS = ('free', 'zero')


@dataclass(frozen=True)
class ReachProblem:
    """
    Move from ``start`` to ``goal`` (rad) in ``duration`` s, at rest at both ends.

    ``muscles`` is a PassiveMuscles or None; the range of motion
    [rom_lower, rom_upper] (rad) is a hard constraint on the path, and so
    are, when set: the joint-speed limit ``max_joint_velocity`` (rad/s),
    ``max_excursion`` (rad; no joint goes further beyond the interval
    between its start and goal values) and ``hand_corridor`` (m; the hand
    stays this close to the straight start-goal line). 0 turns the last two
    off. ``boundary_acceleration`` 'zero' adds qdd(0) = qdd(T) = 0.
    """

    start: np.ndarray
    goal: np.ndarray
    duration: float
    arm: object
    muscles: object = None
    rom_lower: np.ndarray = None
    rom_upper: np.ndarray = None
    cost: str = 'torque'
    max_joint_velocity: np.ndarray = None
    max_excursion: float = 0.0
    hand_corridor: float = 0.0
    boundary_acceleration: str = 'free'

    def __post_init__(self):
        """Check the problem's numbers."""
        for name in ('start', 'goal'):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (2,) or not np.all(np.isfinite(value)):
                raise ValueError(f'{name} must be two finite joint angles in rad')
            object.__setattr__(self, name, value)
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f'duration must be a positive number of seconds, got {self.duration}')
        if self.cost not in COSTS:
            raise ValueError(f'cost must be one of {", ".join(COSTS)}, got {self.cost!r}')
        lower = np.full(2, -np.inf) if self.rom_lower is None else np.asarray(self.rom_lower)
        upper = np.full(2, np.inf) if self.rom_upper is None else np.asarray(self.rom_upper)
        object.__setattr__(self, 'rom_lower', np.asarray(lower, dtype=float))
        object.__setattr__(self, 'rom_upper', np.asarray(upper, dtype=float))
        if self.max_joint_velocity is not None:
            vmax = np.asarray(self.max_joint_velocity, dtype=float)
            if vmax.shape != (2,) or not np.all(vmax > 0.0):
                raise ValueError('max_joint_velocity must be two positive speeds in rad/s')
            object.__setattr__(self, 'max_joint_velocity', vmax)
        for name in ('max_excursion', 'hand_corridor'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be >= 0 (0 = off), got {value}')
            object.__setattr__(self, name, value)
        if self.boundary_acceleration not in BOUNDARY_ACCELERATIONS:
            raise ValueError("boundary_acceleration must be 'free' or 'zero', "
                             f'got {self.boundary_acceleration!r}')

    @property
    def muscles_active(self):
        """Tell whether passive muscle forces act."""
        return self.muscles is not None and self.muscles.active

    def torque(self, q, qd, qdd):
        """Return the joint torque of a motion, eq. (3)."""
        return inverse_dynamics(self.arm, q, qd, qdd, self.muscles)


def minimum_jerk_profile(t, duration):
    """Return eq. (21)'s s(T) = 10T^3 - 15T^4 + 6T^5 and its two time derivatives."""
    tt = np.clip(np.asarray(t, dtype=float) / duration, 0.0, 1.0)
    s = tt ** 3 * (10.0 + tt * (-15.0 + 6.0 * tt))
    sd = 30.0 * tt ** 2 * (1.0 - tt) ** 2 / duration
    sdd = 60.0 * tt * (1.0 - tt) * (1.0 - 2.0 * tt) / duration ** 2
    return s, sd, sdd


def minimum_jerk_hand_path(problem, t):
    """Return the straight minimum-jerk hand path of eq. (21): position, velocity, acceleration."""
    hand0, handf = forward_kinematics(problem.arm, np.stack((problem.start, problem.goal)))
    s, sd, sdd = minimum_jerk_profile(t, problem.duration)
    step = handf - hand0
    return hand0 + s[:, None] * step, sd[:, None] * step, sdd[:, None] * step


def minimum_jerk_motion(problem, t, with_torque=True):
    """
    Return the joint motion and torque of the minimum-jerk hand path (the initial guess).

    Raises UnreachableError when the straight hand line leaves the workspace.
    """
    t = np.asarray(t, dtype=float)
    q, qd, qdd = joint_motion_from_hand(problem.arm, *minimum_jerk_hand_path(problem, t))
    # IK picks th1 in (-pi, pi]; keep the path continuous with the start posture.
    q[:, 0] += 2.0 * math.pi * np.round((problem.start[0] - q[0, 0]) / (2.0 * math.pi))
    q[:, 0] = np.unwrap(q[:, 0])
    return q, qd, qdd, (problem.torque(q, qd, qdd) if with_torque else None)


TIME_LIMIT_MESSAGE = 'time limit reached'   # a solver's message when its deadline passed
CORRIDOR_SLACK = 1e-6    # m the hand may stray beyond hand_corridor (round-off)


def past(deadline):
    """Tell whether a solver's ``deadline`` (time.perf_counter() s, None = none) has passed."""
    return deadline is not None and time.perf_counter() > deadline


@dataclass
class JointSolution:
    """
    What a solver returns: a joint motion that can be sampled at any time.

    ``evaluate(t)`` returns q, qd, qdd at times t in [0, duration].
    ``history`` holds per-iteration records for convergence plots, and
    ``solve_time`` the solver's wall-clock time, s.
    """

    evaluate: object
    cost: float
    iterations: int
    converged: bool
    message: str
    history: list
    solve_time: float = math.nan
