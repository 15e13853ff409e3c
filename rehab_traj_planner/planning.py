"""plan_reach: the planner's one entry point for scripts, the CLI and the ROS node."""

from dataclasses import dataclass, field
import math
import time

import numpy as np

from rehab_traj_planner.metrics import joint_extremes, joint_overshoot, movement_report
from rehab_traj_planner.model.dynamics import inverse_dynamics
from rehab_traj_planner.model.kinematics import (forward_kinematics, hand_speed,
                                                 inverse_kinematics, line_offset,
                                                 UnreachableError)
from rehab_traj_planner.model.patient import NORMAL, Patient
from rehab_traj_planner.solvers.fast import InfeasibleError, solve_fast
from rehab_traj_planner.solvers.gradient import solve_gradient
from rehab_traj_planner.solvers.polynomial import solve_polynomial
from rehab_traj_planner.solvers.problem import (CORRIDOR_SLACK, COSTS, minimum_jerk_motion,
                                                ReachProblem, TIME_LIMIT_MESSAGE)
from scipy import ndimage

SOLVER_FUNCTIONS = {'fast': solve_fast, 'gradient': solve_gradient}   # name -> JointSolution
SOLVERS = tuple(SOLVER_FUNCTIONS)
MAX_RATE = 10000.0
ROM_SLACK = 1e-5   # rad (0.0006 deg) the solvers may overshoot the range between samples
ROM_ROUND_OFF = 1e-12   # rad; a sample this close outside a bound is put on it, no more
ENVELOPE_RATE = 1000.0   # Hz; the safety envelope is checked this densely
CORRIDOR_GRID = math.radians(0.5)   # joint grid on which a corridor's passage is sought


class PlanningError(RuntimeError):
    """No safe plan: the solver did not converge or the plan leaves the safety envelope."""


class PlanningTimeout(PlanningError):
    """The solver was stopped at the request's time limit."""


@dataclass
class Plan:
    """A planned reach sampled at ``rate`` Hz; SI units, radians (REP 103)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    hand: np.ndarray
    speed: np.ndarray
    cost: float
    iterations: int
    converged: bool
    solve_time: float
    metrics: object
    solver: str
    cost_name: str
    duration: float
    start: np.ndarray
    goal: np.ndarray
    patient_name: str
    message: str = ''
    detour: object = None            # metrics.DetourReport
    history: list = field(default_factory=list, repr=False)
    evaluate: object = field(default=None, repr=False)
    patient: object = field(default=None, repr=False)

    def torque_at(self, t):
        """Return the plan's joint torque at any times in [0, duration] (eq. 3), N m."""
        q, qd, qdd = self.evaluate(np.atleast_1d(np.asarray(t, dtype=float)))
        return inverse_dynamics(self.patient.arm, q, qd, qdd, self.patient.muscles)

    def as_dict(self):
        """Return a JSON-ready dict of every field in SI units."""
        out = {name: getattr(self, name).tolist()
               for name in ('t', 'q', 'qd', 'qdd', 'tau', 'hand', 'speed', 'start', 'goal')}
        out.update(cost=self.cost, iterations=self.iterations, converged=self.converged,
                   solve_time=self.solve_time, solver=self.solver, cost_name=self.cost_name,
                   duration=self.duration, patient=self.patient_name, message=self.message,
                   metrics=self.metrics.as_dict(), detour=self.detour.as_dict())
        return out


def sample_times(duration, rate):
    """Return sample times every 1/rate s from 0, the last one exactly at ``duration``."""
    n = int(math.floor(duration * rate + 1e-9))
    t = np.arange(n + 1) / rate
    if duration - t[-1] < 0.5 / rate and n > 0:
        t[-1] = duration
    else:
        t = np.append(t, duration)
    return t


def _posture(value, name):
    try:
        q = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be two joint angles in rad, got {value!r}') from None
    if q.shape != (2,) or not np.all(np.isfinite(q)):
        raise ValueError(f'{name} must be two finite joint angles in rad, got {value!r}')
    return q


def _corridor_passable(arm, start, goal, radius, lower, upper):
    """
    Tell whether a joint path inside [lower, upper] keeps the hand within ``radius`` of the line.

    The straight hand line is such a path when it stays in the box. Otherwise
    the start and goal must lie in one 8-connected part of the nodes of a
    CORRIDOR_GRID joint grid whose hand is within radius + delta of the line:
    delta bounds how far |d| can change over half a cell (|dd/dq1| <= L1 + L2,
    |dd/dq2| <= L2), so every feasible path keeps to such nodes and a
    passage is never missed.
    """
    ends = forward_kinematics(arm, np.stack((start, goal)))
    s = np.linspace(0.0, 1.0, 201)[:, None]
    try:
        line = inverse_kinematics(arm, ends[0] + s * (ends[1] - ends[0]))
        line[:, 0] = np.unwrap(line[:, 0]) + 2.0 * math.pi * round(
            (start[0] - line[0, 0]) / (2.0 * math.pi))
        if np.all((line >= lower - ROM_SLACK) & (line <= upper + ROM_SLACK)):
            return True
    except UnreachableError:
        pass
    axes = [np.linspace(lower[j], upper[j], max(2, int(math.ceil(
        (upper[j] - lower[j]) / CORRIDOR_GRID)) + 1)) for j in range(2)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1)
    step = [a[1] - a[0] for a in axes]
    delta = 0.5 * ((arm.length[0] + arm.length[1]) * step[0] + arm.length[1] * step[1])
    parts, _ = ndimage.label(np.abs(line_offset(arm, start, goal, grid)) <= radius + delta,
                             structure=np.ones((3, 3)))
    node = [tuple(int(np.argmin(np.abs(a - q[j]))) for j, a in enumerate(axes))
            for q in (start, goal)]
    return parts[node[0]] != 0 and parts[node[0]] == parts[node[1]]


def _check_corridor_passable(patient, start, goal):
    """Raise PlanningError when no path can keep to the patient's hand corridor."""
    radius, arm = patient.hand_corridor, patient.arm
    if radius <= 0.0:
        return
    lower, upper = patient.rom_lower, patient.rom_upper
    if not _corridor_passable(arm, start, goal, radius, lower, upper):
        ends = forward_kinematics(arm, np.stack((start, goal)))
        # The hand's nearest approach to the shoulder with the elbow at its upper bound.
        inner = float(np.linalg.norm(forward_kinematics(arm, np.array([0.0, upper[1]]))))
        along = ends[1] - ends[0]
        foot = ends[0] + np.clip(-ends[0] @ along / (along @ along), 0.0, 1.0) * along
        why = ''
        if np.linalg.norm(foot) < inner:
            why = (f': the line passes {np.linalg.norm(foot) * 1e3:.0f} mm from the shoulder, '
                   f'closer than the hand can come with the elbow bent to its '
                   f'{math.degrees(upper[1]):.0f} deg ({inner * 1e3:.0f} mm)')
        raise PlanningError(
            f"no path keeps the hand within this patient's hand_corridor of "
            f'{radius * 1e3:.0f} mm of the straight start-goal line and inside the workspace '
            f'and the range of motion{why}')
    if patient.max_excursion > 0.0:
        lower = np.maximum(lower, np.minimum(start, goal) - patient.max_excursion)
        upper = np.minimum(upper, np.maximum(start, goal) + patient.max_excursion)
        if not _corridor_passable(arm, start, goal, radius, lower, upper):
            raise PlanningError(
                f"no path keeps the hand within this patient's hand_corridor of "
                f'{radius * 1e3:.0f} mm of the straight start-goal line and every joint within '
                f'its max_excursion of {math.degrees(patient.max_excursion):.0f} deg')


def _check_envelope(patient, q, qd, start, goal, slack=ROM_SLACK, duration=None):
    """
    Raise PlanningError if any sample leaves the safety envelope; else return q's extremes.

    The envelope: the range of motion (by > slack), the speed limit, the
    excursion limit (by > slack) and the hand corridor (these two when set).
    With the reach's ``duration`` (s) the speed-limit reason names the shortest
    feasible duration: the time-scaled motion q(t T / T') has joint speeds
    T / T' times those of q, so T' = T max_j(peak_j / limit_j) (exact for a
    time-scalable cost such as jerk, an estimate for the torque costs).
    """
    joints = ('shoulder', 'elbow')
    q_min, q_max = joint_extremes(q)             # the extremes decide every bound
    for extreme, excess, word in ((q_min, patient.rom_lower - q_min, 'below'),
                                  (q_max, q_max - patient.rom_upper, 'above')):
        j = int(np.argmax(excess))
        if excess[j] > slack:
            raise PlanningError(
                f'the plan takes the {joints[j]} to {math.degrees(extreme[j]):.1f} deg, '
                f"{word} this patient's range {math.degrees(patient.rom_lower[j]):.0f}.."
                f'{math.degrees(patient.rom_upper[j]):.0f} deg')
    qd_min, qd_max = joint_extremes(qd)
    peak = np.maximum(qd_max, -qd_min)
    limit = np.asarray(patient.max_joint_velocity, dtype=float)
    for j in range(2):
        if peak[j] > limit[j]:
            shortest = ''
            if duration is not None:
                with np.errstate(divide='ignore'):
                    ratio = float(np.max(peak / limit))
                shortest = (f' (the shortest feasible duration is about '
                            f'{math.ceil(duration * ratio * 100.0) / 100.0:.2f} s)')
            raise PlanningError(
                f'the plan needs {joints[j]} speed {math.degrees(peak[j]):.0f} deg/s, above this '
                f"patient's limit {math.degrees(limit[j]):.0f} deg/s: "
                f'give the reach more time{shortest}')
    if patient.max_excursion > 0.0:
        overshoot = joint_overshoot(np.stack((q_min, q_max)), start, goal)
        j = int(np.argmax(overshoot))
        if overshoot[j] > patient.max_excursion + slack:
            raise PlanningError(
                f'the plan takes the {joints[j]} {math.degrees(overshoot[j]):.1f} deg beyond '
                f"the interval between its start and goal, more than this patient's "
                f'max_excursion {math.degrees(patient.max_excursion):.0f} deg')
    if patient.hand_corridor > 0.0:
        stray = float(np.max(np.abs(line_offset(patient.arm, start, goal, q))))
        if stray > patient.hand_corridor + CORRIDOR_SLACK:
            raise PlanningError(
                f'the plan takes the hand {stray * 1e3:.1f} mm from the straight start-goal '
                f"line, outside this patient's hand_corridor of "
                f'{patient.hand_corridor * 1e3:.1f} mm')
    return q_min, q_max


def check_envelope(patient, t, q, qd, effort=None, qdd=None):
    """
    Raise PlanningError unless every sample is inside the patient's safety envelope.

    The samples (times t, s; q, rad; qd, rad/s; effort, N m, and qdd,
    rad/s^2, each optional) must be finite, inside the envelope from the
    first to the last sample (range of motion, joint-speed limit, excursion
    and corridor), and |effort| within the robot's torque limit.
    The node's pre-publish gate and the mock robot apply it to the
    trajectory as published.
    """
    arrays = [np.asarray(a, dtype=float) for a in (t, q, qd, effort, qdd) if a is not None]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise PlanningError('the trajectory is not finite')
    _check_envelope(patient, arrays[1], arrays[2], arrays[1][0], arrays[1][-1],
                    slack=ROM_ROUND_OFF, duration=float(arrays[0][-1]))
    if effort is not None:
        effort = arrays[3]
        limit = np.asarray(patient.max_robot_torque, dtype=float)
        excess = np.abs(effort) - limit
        if np.any(excess > 1e-12):
            j = int(np.argmax(np.max(excess, axis=0)))
            raise PlanningError(
                f"the trajectory's {('shoulder', 'elbow')[j]} effort "
                f"{float(np.max(np.abs(effort[:, j]))):.2f} N m exceeds the robot's torque "
                f'limit {limit[j]:.2f} N m')


def _jerk_solution(problem):
    """Return the minimum-jerk hand path (Flash & Hogan 1985, eq. 21) as a joint motion."""
    def evaluate(t):
        q, qd, qdd, _ = minimum_jerk_motion(problem, np.atleast_1d(t))
        return q, qd, qdd
    try:
        evaluate(np.linspace(0.0, problem.duration, 201))
    except UnreachableError as err:
        raise PlanningError(f'the straight minimum-jerk hand line leaves the workspace: {err}') \
            from None
    hand = forward_kinematics(problem.arm, np.stack((problem.start, problem.goal)))
    # int |x'''|^2 dt of eq. (21) is 720 |xf - x0|^2 / tf^5.
    cost = 720.0 * float(np.sum((hand[1] - hand[0]) ** 2)) / problem.duration ** 5
    return evaluate, cost, 0, 'closed form'


def reach_problem(patient, start, goal, duration, cost='torque'):
    """Return the ReachProblem of a request: the patient's arm, muscles and every limit."""
    return ReachProblem(np.asarray(start, dtype=float), np.asarray(goal, dtype=float),
                        duration, patient.arm, patient.muscles, patient.rom_lower,
                        patient.rom_upper, cost, max_joint_velocity=patient.max_joint_velocity,
                        max_excursion=patient.max_excursion,
                        hand_corridor=patient.hand_corridor,
                        boundary_acceleration=patient.boundary_acceleration)


def plan_reach(start, goal, duration, patient=None, solver='fast', cost='torque', rate=100.0,
               time_limit=None):
    """
    Plan a rest-to-rest reach from ``start`` to ``goal`` (rad) in ``duration`` s.

    ``patient`` comes from load_patient(); None is the Table 1 arm with no
    muscles. ``solver`` is 'fast' or 'gradient' (the paper's, Appendix B);
    ``cost`` is 'torque' (eq. 22), 'torque_change' or 'jerk'. ``time_limit``
    (s; None or 0 = none) bounds the solve: past it PlanningTimeout is
    raised. Raises ValueError for bad arguments and PlanningError when no
    safe plan exists: the solver did not converge, the plan leaves the
    patient's safety envelope (range of motion, speed limit, max_excursion,
    hand_corridor; a plan is refused, never clipped), or no path can keep
    to the corridor.
    """
    start, goal = _posture(start, 'start'), _posture(goal, 'goal')
    patient = NORMAL if patient is None else patient
    if not isinstance(patient, Patient):
        raise ValueError('patient must come from load_patient() (or be None)')
    try:
        duration = float(duration)
        rate = float(rate)
    except (TypeError, ValueError):
        raise ValueError('duration and rate must be numbers (s and Hz)') from None
    if not (math.isfinite(duration) and 0.05 <= duration <= 20.0):
        raise ValueError(f'duration must be between 0.05 and 20 s, got {duration}')
    if not (math.isfinite(rate) and 1.0 / duration <= rate <= MAX_RATE):
        raise ValueError(f'rate must be between 1/duration and {MAX_RATE:.0f} Hz, got {rate}')
    if solver not in SOLVERS:
        raise ValueError(f'solver must be one of {", ".join(SOLVERS)}, got {solver!r}')
    if cost not in COSTS:
        raise ValueError(f'cost must be one of {", ".join(COSTS)}, got {cost!r}')
    try:
        time_limit = float(time_limit or 0.0)
    except (TypeError, ValueError):
        raise ValueError(f'time_limit must be a number of s, got {time_limit!r}') from None
    if not (math.isfinite(time_limit) and time_limit >= 0.0):
        raise ValueError(f'time_limit must be >= 0 s (0: no limit), got {time_limit}')
    if solver == 'gradient' and cost != 'jerk' and patient.boundary_acceleration != 'free':
        raise ValueError("the gradient solver (the paper's, Appendix B) leaves the end "
                         "accelerations free: use boundary_acceleration 'free' or the fast "
                         'solver')
    start = patient.check_posture(start, 'start')
    goal = patient.check_posture(goal, 'goal')
    if np.all(np.abs(start - goal) <= 1e-9 + 1e-5 * np.abs(goal)):   # np.allclose's test
        raise ValueError('start and goal are the same posture: there is nothing to plan')
    _check_corridor_passable(patient, start, goal)
    problem = reach_problem(patient, start, goal, duration, cost)
    t = sample_times(duration, rate)
    began = time.perf_counter()
    deadline = began + time_limit if time_limit > 0.0 else None
    if cost == 'jerk':
        evaluate, value, iterations, message = _jerk_solution(problem)
        history = []
    else:
        try:
            if solver == 'fast' and cost == 'torque_change':
                solution = solve_polynomial(problem, check_times=t, deadline=deadline)
            else:
                solution = SOLVER_FUNCTIONS[solver](problem, deadline=deadline)
        except InfeasibleError as err:
            raise PlanningError(str(err)) from None
        if not solution.converged and solution.message == TIME_LIMIT_MESSAGE:
            raise PlanningTimeout(f'no plan within {time_limit:g} s')
        if not solution.converged:
            raise PlanningError(f'the {solver} solver did not converge: {solution.message}')
        evaluate, value = solution.evaluate, solution.cost
        iterations, message, history = solution.iterations, solution.message, solution.history
    solve_time = time.perf_counter() - began
    # The envelope must hold between the samples too, where a controller interpolates.
    dense = np.linspace(0.0, duration, max(t.size, int(ENVELOPE_RATE * duration) + 1))
    q_all, qd_all, qdd_all = evaluate(np.concatenate((dense, t)))
    q_dense, qd_dense = q_all[:dense.size], qd_all[:dense.size]
    extremes = _check_envelope(patient, q_dense, qd_dense, start, goal, duration=duration)
    q, qd, qdd = (v[dense.size:].copy() for v in (q_all, qd_all, qdd_all))
    # Exact rest at the ends, as a trajectory controller requires.
    q[0], q[-1], qd[0], qd[-1] = start, goal, 0.0, 0.0
    # The published samples: inside but for round-off, which alone is put on the bound
    # (no clip that could hide a larger excess from a test).
    extremes += _check_envelope(patient, q, qd, start, goal, slack=ROM_ROUND_OFF,
                                duration=duration)
    lower, upper = patient.rom_lower, patient.rom_upper
    q = np.where((q < lower) & (q >= lower - ROM_ROUND_OFF), lower, q)
    q = np.where((q > upper) & (q <= upper + ROM_ROUND_OFF), upper, q)
    tau = inverse_dynamics(patient.arm, q, qd, qdd, patient.muscles)
    hand = forward_kinematics(patient.arm, q)
    speed = hand_speed(patient.arm, q, qd)
    # The overshoot of the dense and the published samples: their extremes decide it.
    metrics, detour = movement_report(t, hand, speed, np.stack(extremes), start, goal)
    return Plan(t=t, q=q, qd=qd, qdd=qdd, tau=tau, hand=hand, speed=speed, cost=float(value),
                iterations=int(iterations), converged=True, solve_time=solve_time,
                metrics=metrics, solver=solver, cost_name=cost,
                duration=duration, start=start, goal=goal, patient_name=patient.name,
                message=message, detour=detour, history=history, evaluate=evaluate,
                patient=patient)
