"""
The plans and computed quantities behind the reproduction of the seed paper.

``compute()`` plans the nine reaches of Table 5 for the normal arm and the
flexor-tightness arm with the fast solver, the paper's gradient algorithm
(Appendix B) and the minimum-jerk hand line (eq. 21), and, beyond the
paper, the slow-reach study (DETOUR_REACHES at DETOUR_FACTORS times their
Table 5 durations on the flexor-tightness arm, with and without the
excursion limit); it returns Results,
from which the figures, tables and claims are made. Only the paper's own
numbers (Table 3, the 4.8 N m static-field maximum, about 300 iterations)
and the criteria of the claims appear here as constants.
"""

import dataclasses
import math
import time

import numpy as np
from rehab_traj_planner.metrics import similarity_index
from rehab_traj_planner.model.kinematics import forward_kinematics, hand_speed
from rehab_traj_planner.model.muscles import (PAPER_GEOMETRY, PAPER_WORKSPACE, static_field_grid,
                                              workspace_mean_lengths)
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL, patient_from_parameters
from rehab_traj_planner.model.postures import PARTS, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.planning import plan_reach, PlanningError, sample_times
from rehab_traj_planner.solvers import gradient as gradient_solver
from rehab_traj_planner.solvers.gradient import solve_gradient
from rehab_traj_planner.solvers.problem import minimum_jerk_motion, ReachProblem
from scipy.integrate import simpson

RATE = 500.0                        # Hz, samples of every plan
ARMS = {'normal': NORMAL, 'tightness': FLEXOR_TIGHTNESS}
ARM_LABELS = {'normal': 'normal', 'tightness': 'flexor tightness'}

# The paper's numbers, the references the measurements are compared with.
PAPER_L0_NORMAL = (0.1382, 0.1478, 0.1462, 0.1816, 0.3542, 0.3992)   # Table 3, m
PAPER_L0_TIGHT = (0.1244, 0.1330, 0.1316, 0.1634, 0.3188, 0.3593)    # Table 3, m
PAPER_F0 = (120.0, 120.0, 120.0, 120.0, 100.0, 100.0)                # Table 3, N
PAPER_STATIC_FIELD_MAX = 4.8        # N m, section 3.2
PAPER_ITERATIONS = 300              # 'about 300 iterations on average', section 3.1
PAPER_NAMED_TIGHTNESS = ('S1-T3', 'S1-T1', 'S1-T2', 'S2-T2', 'S2-T3')   # section 3.2

# Criteria, fixed here and stated in the report.
NEARLY_STRAIGHT_NC = 1.05           # path at most 5 % longer than the straight line
PEAK_PROMINENCE = 0.05              # a velocity peak stands out by >= 5 % of the peak speed
FIELD_TOLERANCE = 0.10              # the field maximum 'agrees' within 10 %
ITERATION_FACTOR = 2.0              # 'about 300' means within a factor of 2
FIG5_REACH = ('S1', 'T1')
FIG5_SLOW_FACTOR = 10.0             # Fig. 5 also shows a run with w 10x the solver's default
ITERATIONS_WEIGHT = 60.0            # w of (B.7) whose iteration count is near the paper's 300
# The slow-reach study (beyond the paper): tightness reaches at 1x, 2x, 4x Table 5's durations.
DETOUR_REACHES = (('S3', 'T3'), ('S2', 'T3'))
DETOUR_FACTORS = (1.0, 2.0, 4.0)
QUICK_DETOUR_FACTORS = (1.0, 2.0)   # quick mode: the 4x solves take seconds with some solvers


def reach_name(start, goal):
    """Return the paper's name of a reach, e.g. 'S1-T1'."""
    return f'{start}-{goal}'


def part_of(name):
    """Return the part, 'A'-'C', of a reach name."""
    for part, reaches in PARTS.items():
        if name in (reach_name(*r) for r in reaches):
            return part
    raise KeyError(name)


@dataclasses.dataclass
class Reach:
    """One reach of Table 5 for one arm, planned three ways."""

    name: str
    arm: str
    duration: float
    fast: object                     # Plan, minimum torque, fast solver
    jerk: object                     # JerkMotion, minimum-jerk hand line
    gradient: object = None          # Plan of the gradient solver, or None
    gradient_error: str = ''         # why there is no gradient plan
    jerk_torque_cost: float = math.nan   # J of eq. (22) along the minimum-jerk line
    si_vs_jerk: float = math.nan     # SI of the fast plan's speed against minimum jerk
    field: np.ndarray = None         # static field along the fast path (tightness muscles)


@dataclasses.dataclass
class Results:
    """Everything the figures, tables and claims are made of."""

    quick: bool
    reaches: dict                    # (arm, name) -> Reach
    l0_normal: np.ndarray            # computed l0,normal, m
    field: dict                      # th1, th2, hand, value of the tightness static field
    fig5: dict                       # gradient runs on S1-T1: weight -> JointSolution
    # Gradient runs at ITERATIONS_WEIGHT, normal arm: name -> JointSolution (empty if quick).
    weighted: dict = dataclasses.field(default_factory=dict)
    # The slow-reach study: (name, factor, limited) -> DetourCase.
    detours: dict = dataclasses.field(default_factory=dict)
    compute_time: float = 0.0

    def reach(self, arm, name):
        """Return the Reach of an arm ('normal' or 'tightness') and a name."""
        return self.reaches[(arm, name)]

    def names(self):
        """Return the nine reach names in the paper's order."""
        return [reach_name(*r) for part in PARTS.values() for r in part]


# -- computing ---------------------------------------------------------------

def _torque_cost(plan):
    """Return J = int tau^T tau dt (eq. 22) of a sampled plan by Simpson's rule."""
    return float(simpson(np.sum(plan.tau ** 2, axis=1), x=plan.t))


@dataclasses.dataclass
class JerkMotion:
    """The straight minimum-jerk hand line of eq. (21) as a joint motion, sampled."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    hand: np.ndarray
    speed: np.ndarray
    duration: float
    rom_note: str                    # '' if it stays in the range of motion, else where not


def _problem(patient, start, goal):
    """Return the ReachProblem of a Table 5 reach (posture names) for a patient."""
    return ReachProblem(np.array(POSTURES[start]), np.array(POSTURES[goal]),
                        TABLE5_DURATIONS[(start, goal)], patient.arm, patient.muscles,
                        patient.rom_lower, patient.rom_upper)


def _jerk_motion(patient, problem):
    """
    Return the minimum-jerk line of a reach, whether or not it stays in the range of motion.

    The motion is problem.minimum_jerk_motion's, as plan_reach(cost='jerk')
    plans it; but plan_reach refuses a line that leaves the patient's range
    of motion, and the report shows it anyway, since it is what straight-line
    training asks for, and says where it leaves the range.
    """
    duration = problem.duration
    t = sample_times(duration, RATE)
    q, qd, _, tau = minimum_jerk_motion(problem, t)
    notes = []
    for j, joint in enumerate(('shoulder', 'elbow')):
        low, high = float(q[:, j].min()), float(q[:, j].max())
        if low < patient.rom_lower[j] - 1e-9:
            notes.append(f'{joint} to {math.degrees(low):.1f} deg')
        if high > patient.rom_upper[j] + 1e-9:
            notes.append(f'{joint} to {math.degrees(high):.1f} deg')
    return JerkMotion(t=t, q=q, tau=tau, hand=forward_kinematics(patient.arm, q),
                      speed=hand_speed(patient.arm, q, qd), duration=duration,
                      rom_note=', '.join(notes))


def _plan(start, goal, arm, gradient):
    """Plan one reach for one arm; return a Reach."""
    patient = ARMS[arm]
    problem = _problem(patient, start, goal)
    q0, q1, duration = problem.start, problem.goal, problem.duration
    fast = plan_reach(q0, q1, duration, patient=patient, rate=RATE)
    jerk = _jerk_motion(patient, problem)
    reach = Reach(name=reach_name(start, goal), arm=arm, duration=duration, fast=fast,
                  jerk=jerk, jerk_torque_cost=_torque_cost(jerk),
                  si_vs_jerk=similarity_index(fast.t, fast.speed, jerk.t, jerk.speed),
                  field=FLEXOR_TIGHTNESS.muscles.static_field(fast.q))
    if gradient:
        try:
            reach.gradient = plan_reach(q0, q1, duration, patient=patient, solver='gradient',
                                        rate=RATE)
        except PlanningError as err:
            reach.gradient_error = str(err)
    else:
        reach.gradient_error = 'not run (quick mode)'
    return reach


def _fig5_runs():
    """Run the gradient solver on S1-T1 (normal arm) for each weight, recording the paths."""
    problem = _problem(NORMAL, *FIG5_REACH)
    default = float(gradient_solver.DEFAULT_WEIGHT)
    runs = {default: solve_gradient(problem, record_every=1),
            FIG5_SLOW_FACTOR * default: solve_gradient(problem, weight=FIG5_SLOW_FACTOR * default,
                                                       record_every=10, max_iterations=20000)}
    return problem, runs


def _weighted_runs(weight=ITERATIONS_WEIGHT):
    """Run the gradient solver at ``weight`` on the nine normal-arm reaches; name -> solution."""
    return {reach_name(start, goal): solve_gradient(_problem(NORMAL, start, goal),
                                                    weight=weight)
            for part in PARTS.values() for start, goal in part}


@dataclasses.dataclass
class DetourCase:
    """One reach of the slow-reach study: its plan, or why there is none."""

    name: str
    factor: float                    # times the Table 5 duration
    limited: bool                    # with the patient's max_excursion (else 0, off)
    duration: float
    plan: object = None              # Plan, or None
    note: str = ''                   # 'refused: ...', 'not converged: ...' or 'not run ...'


def _detour_case(start, goal, factor, limited, run):
    """Plan one reach of the slow-reach study on the flexor-tightness arm."""
    duration = TABLE5_DURATIONS[(start, goal)] * factor
    case = DetourCase(name=reach_name(start, goal), factor=factor, limited=limited,
                      duration=duration)
    if not run:
        case.note = 'not run (quick mode)'
        return case
    patient = FLEXOR_TIGHTNESS if limited else patient_from_parameters(
        dict(FLEXOR_TIGHTNESS.parameters, max_excursion=0.0))
    try:
        case.plan = plan_reach(POSTURES[start], POSTURES[goal], duration, patient=patient,
                               rate=RATE)
    except PlanningError as err:
        converged = 'did not converge' not in str(err)
        case.note = f"{'refused' if converged else 'not converged'}: {err}"
    return case


def _detour_study(quick):
    """Plan the slow-reach study; (name, factor, limited) -> DetourCase."""
    factors = QUICK_DETOUR_FACTORS if quick else DETOUR_FACTORS
    cases = {}
    for start, goal in DETOUR_REACHES:
        for factor in DETOUR_FACTORS:
            for limited in (False, True):
                case = _detour_case(start, goal, factor, limited, factor in factors)
                cases[(case.name, factor, limited)] = case
    return cases


def compute(quick=False):
    """Plan everything the report needs; return Results."""
    began = time.perf_counter()
    reaches = {}
    for arm in ARMS:
        for part in PARTS.values():
            for start, goal in part:
                gradient = not quick or (arm == 'normal' and (start, goal) == FIG5_REACH)
                reach = _plan(start, goal, arm, gradient)
                reaches[(arm, reach.name)] = reach
    muscles = FLEXOR_TIGHTNESS.muscles
    n1 = int(round(math.degrees(PAPER_WORKSPACE[0][1] - PAPER_WORKSPACE[0][0]))) + 1
    n2 = int(round(math.degrees(PAPER_WORKSPACE[1][1] - PAPER_WORKSPACE[1][0]))) + 1
    th1, th2, hand, value = static_field_grid(muscles, FLEXOR_TIGHTNESS.arm, PAPER_WORKSPACE,
                                              (n1, n2))
    problem, runs = _fig5_runs()
    results = Results(quick=bool(quick), reaches=reaches,
                      l0_normal=workspace_mean_lengths(PAPER_GEOMETRY, NORMAL.arm.length[0]),
                      field={'th1': th1, 'th2': th2, 'hand': hand, 'value': value},
                      fig5={'problem': problem, 'runs': runs},
                      weighted={} if quick else _weighted_runs(),
                      detours=_detour_study(quick))
    results.compute_time = time.perf_counter() - began
    return results
