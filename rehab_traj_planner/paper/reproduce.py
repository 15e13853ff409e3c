"""
Reproduce the seed paper's figures, tables and qualitative claims (issue 5).

``reproduce(out)`` plans the nine reaches of Table 5 for the normal arm and
the flexor-tightness arm, with the fast solver, the paper's gradient
algorithm (Appendix B) and the minimum-jerk hand line (eq. 21), and writes
to ``out``:

* PNG figures (matplotlib, Agg, no display needed), listed in FIGURES;
* CSV tables: l0 against Table 3, one row per reach and arm, and the claims;
* ``report.md``, which embeds the figures and the tables, states the model's
  sign convention and errata, and gives one row per qualitative claim of the
  paper: the claim, what we measured, and whether it holds.

Every claim row is computed from the planned data by claim_rows(); no
measured number or verdict is typed in. Only the paper's own numbers
(Table 3, the 4.8 N m static-field maximum, about 300 iterations) appear as
constants, as the references they are compared with.

``quick=True`` runs the gradient solver on S1-T1 only (normal arm), so the
'J gradient' column is empty elsewhere, and skips the gradient runs at
ITERATIONS_WEIGHT; everything else is the full set.
SI units and radians throughout; degrees only in labels.
"""

import csv
import dataclasses
import math
import pathlib
import time

from matplotlib import colormaps
from matplotlib.figure import Figure
import numpy as np
from rehab_traj_planner.metrics import pearson_r, regression_slope, similarity_index
from rehab_traj_planner.model.dynamics import inverse_dynamics
from rehab_traj_planner.model.kinematics import elbow_position, forward_kinematics, hand_speed
from rehab_traj_planner.model.muscles import (muscle_lengths, MUSCLE_NAMES, PAPER_GEOMETRY,
                                              PAPER_WORKSPACE, passive_force, static_field_grid,
                                              workspace_mean_lengths)
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import PARTS, POSTURES, TABLE5_DURATIONS
from rehab_traj_planner.planning import plan_reach, PlanningError, sample_times
from rehab_traj_planner.solvers import gradient as gradient_solver
from rehab_traj_planner.solvers.gradient import solve_gradient
from rehab_traj_planner.solvers.problem import minimum_jerk_motion, ReachProblem
from scipy.integrate import simpson
from scipy.signal import find_peaks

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

FIGURES = {
    'fig02': ('fig02_passive_force.png', 'Fig. 2 - passive muscle force against length'),
    'field': ('fig_static_field.png', 'Static field of the flexor-tightness arm'),
    'fig05': ('fig05_gradient_iterations.png', 'Fig. 5 - gradient iterations on S1-T1'),
    'fig06': ('fig06_hand_paths.png', 'Fig. 6 - the nine hand paths, parts A-C'),
    'fig07': ('fig07_speed_profiles.png', 'Fig. 7 - speed profiles'),
    'fig08': ('fig08_peak_time_vs_mean_speed.png', 'Fig. 8 - peak-speed time and mean speed'),
    'fig10': ('fig10_tightness_vs_normal.png', 'Fig. 10 - normal against flexor tightness'),
    'jerk': ('fig_min_jerk_vs_min_torque.png', 'Minimum jerk against minimum torque'),
}
TABLES = {
    'l0': 'table3_l0.csv',
    'reaches': 'table_reaches.csv',
    'claims': 'claims.csv',
}
HOLDS, FAILS = 'holds', 'does not hold'
_COLORS = ('tab:blue', 'tab:orange', 'tab:green')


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
                      weighted={} if quick else _weighted_runs())
    results.compute_time = time.perf_counter() - began
    return results


# -- claims ------------------------------------------------------------------

def _fmt_names(names):
    return ', '.join(names) if names else 'none'


def _claim(key, claim, measured, holds, how, values):
    return {'id': key, 'claim': claim, 'measured': measured,
            'verdict': HOLDS if holds else FAILS, 'how': how, 'values': values}


def _metric(results, arm, attribute):
    """Return {name: metric} of the fast plans of one arm."""
    return {n: getattr(results.reach(arm, n).fast.metrics, attribute) for n in results.names()}


def claim_straight(results):
    """Check that S2-T1 and S3-T2 are nearly straight (section 3.1, Fig. 6)."""
    names = results.names()
    pair = ('S2-T1', 'S3-T2')
    mxc = _metric(results, 'normal', 'mxc')
    nc = _metric(results, 'normal', 'nc')
    chord = {n: results.reach('normal', n).fast.hand for n in names}
    rel = {n: mxc[n] / float(np.linalg.norm(chord[n][-1] - chord[n][0])) for n in names}
    ranked = sorted(names, key=lambda n: mxc[n])
    others = [n for n in names if n not in pair]
    holds = set(ranked[:2]) == set(pair) and all(nc[n] <= NEARLY_STRAIGHT_NC for n in pair)
    measured = (
        f'normal arm: NC {nc[pair[0]]:.3f} and {nc[pair[1]]:.3f}; MxC '
        f'{mxc[pair[0]] * 1e3:.1f} and {mxc[pair[1]] * 1e3:.1f} mm, the two smallest of the '
        f'nine are {_fmt_names(ranked[:2])} (the others {min(mxc[n] for n in others) * 1e3:.0f}'
        f'-{max(mxc[n] for n in others) * 1e3:.0f} mm). Relative to the chord, MxC/h is '
        f'{rel[pair[0]] * 100:.1f} % against {min(rel[n] for n in others) * 100:.1f}-'
        f'{max(rel[n] for n in others) * 100:.1f} % for the others: straight in absolute '
        'deviation, not in proportion to their length')
    how = (f'holds if both have the two smallest MxC of the nine normal-arm reaches and '
           f'NC <= {NEARLY_STRAIGHT_NC}')
    return _claim('straight', 'S2-T1 and S3-T2 are nearly straight', measured, holds, how,
                  {'nc': [nc[n] for n in pair], 'mxc': [mxc[n] for n in pair],
                   'smallest_mxc': ranked[:2]})


def claim_most_curved(results):
    """Check that S1-T3 is the most curved path (section 3.1, Fig. 6)."""
    names = results.names()
    indices = ('nc', 'mxc', 'mdc', 'tc', 'w')
    most = {}
    for index in indices:
        values = _metric(results, 'normal', index)
        most[index] = max(names, key=lambda n: abs(values[n]))
    m = results.reach('normal', 'S1-T3').fast.metrics
    wins = [i for i in indices if most[i] == 'S1-T3']
    runner = {n: results.reach('normal', n).fast.metrics.nc for n in names if n != 'S1-T3'}
    second = max(runner, key=runner.get)
    tight = {n: results.reach('tightness', n).fast.metrics.mxc for n in names}
    measured = (
        f'normal arm S1-T3: NC {m.nc:.3f}, MxC {m.mxc * 1e3:.0f} mm, MdC {m.mdc * 1e3:.0f} mm, '
        f'TC {m.tc * 1e3:.0f} mm, W {m.w:+.4f} m^2; the largest of the nine by '
        f'{len(wins)}/5 indices ({", ".join(i.upper() for i in wins) or "none"}); next by NC: '
        f'{second} ({runner[second]:.3f}). Flexor tightness: largest MxC '
        f'{max(tight, key=tight.get)} ({max(tight.values()) * 1e3:.0f} mm)')
    return _claim('most_curved', 'S1-T3 is the most curved', measured, len(wins) == 5,
                  'holds if S1-T3 has the largest NC, MxC, MdC, TC and |W| of the nine '
                  'normal-arm reaches', {'largest': most})


def claim_peak_timing(results):
    """Check that slow movements peak early, fast ones late (section 3.1, Fig. 8)."""
    names = results.names()
    speed = _metric(results, 'normal', 'mean_speed')
    peak = _metric(results, 'normal', 'peak_time_percent')
    v = np.array([speed[n] for n in names])
    p = np.array([peak[n] for n in names])
    r = pearson_r(v, p)
    slope = regression_slope(v, p)
    median = float(np.median(v))
    slow = [n for n in names if speed[n] < median - 1e-6]
    fast = [n for n in names if speed[n] > median + 1e-6]
    slow_mean = float(np.mean([peak[n] for n in slow]))
    fast_mean = float(np.mean([peak[n] for n in fast]))
    holds = r > 0.0 and slow_mean < 50.0 < fast_mean
    tight_v = np.array([results.reach('tightness', n).fast.metrics.mean_speed for n in names])
    tight_p = np.array([results.reach('tightness', n).fast.metrics.peak_time_percent
                        for n in names])
    measured = (
        f'normal arm, nine reaches: r(mean speed, peak time) = {r:+.3f}, slope '
        f'{slope:+.1f} %/(m/s). Slow (mean speed below the median {median:.3f} m/s: '
        f'{_fmt_names(slow)}) peak at {min(peak[n] for n in slow):.1f}-'
        f'{max(peak[n] for n in slow):.1f} % (mean {slow_mean:.1f} %); fast (above: '
        f'{_fmt_names(fast)}) at {min(peak[n] for n in fast):.1f}-'
        f'{max(peak[n] for n in fast):.1f} % (mean {fast_mean:.1f} %). Flexor tightness: '
        f'r = {pearson_r(tight_v, tight_p):+.3f}, all peaks at {tight_p.min():.0f}-'
        f'{tight_p.max():.0f} %')
    how = ('slow/fast = mean speed below/above the median of the nine normal-arm reaches '
           '(reaches at the median left out); holds if the Pearson r of peak time against '
           'mean speed is positive and the slow group peaks before 50 % and the fast group '
           'after 50 % on average')
    return _claim('peak_timing', 'Peak speed early for slow movements, late for fast ones',
                  measured, holds, how, {'r': r, 'slope': slope, 'median': median,
                                         'slow': slow, 'fast': fast,
                                         'slow_mean_peak': slow_mean,
                                         'fast_mean_peak': fast_mean})


def _halves(plan, values):
    """Return the mean of ``values`` over the first and the second half of a plan's time."""
    first = plan.t < 0.5 * plan.duration
    weights = np.gradient(plan.t)
    return (float(np.average(values[first], weights=weights[first])),
            float(np.average(values[~first], weights=weights[~first])))


def tightness_zones(results, name):
    """Return the half-by-half speeds and fields of one reach under tightness and normally."""
    tight = results.reach('tightness', name)
    normal = results.reach('normal', name)
    f1, f2 = _halves(tight.fast, tight.field)
    v1, v2 = _halves(tight.fast, tight.fast.speed)
    n1, n2 = _halves(normal.fast, normal.fast.speed)
    return {'field': (f1, f2), 'speed': (v1, v2), 'normal_speed': (n1, n2),
            'r_speed_field': pearson_r(tight.fast.speed, tight.field),
            'ok': bool(f1 < f2 and v1 < v2 and v2 / v1 > n2 / n1)}


def claim_tightness_zones(results):
    """Check that tightness reaches are slow in the low static field, fast near the target."""
    names = results.names()
    zones = {n: tightness_zones(results, n) for n in names}
    named = [n for n in PAPER_NAMED_TIGHTNESS if n in zones]
    ok_named = [n for n in named if zones[n]['ok']]
    ok_all = [n for n in names if zones[n]['ok']]
    failed = [n for n in names if not zones[n]['ok']]

    def span(values, fmt):
        return f'{fmt.format(min(values))}-{fmt.format(max(values))}'
    ratio_t = [zones[n]['speed'][1] / zones[n]['speed'][0] for n in named]
    ratio_n = [zones[n]['normal_speed'][1] / zones[n]['normal_speed'][0] for n in named]
    exceptions = '; '.join(
        f"{n}: field {zones[n]['field'][0]:.1f} -> {zones[n]['field'][1]:.1f} N m, speed "
        f"{zones[n]['speed'][0]:.2f} -> {zones[n]['speed'][1]:.2f} m/s (normal "
        f"{zones[n]['normal_speed'][0]:.2f} -> {zones[n]['normal_speed'][1]:.2f})"
        for n in failed)
    r_values = [zones[n]['r_speed_field'] for n in names]
    measured = (
        f"the paper's {len(named)} named reaches ({_fmt_names(named)}): mean static field "
        f'first -> second half {span([zones[n]["field"][0] for n in named], "{:.1f}")} -> '
        f'{span([zones[n]["field"][1] for n in named], "{:.1f}")} N m; second-half / '
        f'first-half mean speed {span(ratio_t, "{:.2f}")} under tightness against '
        f'{span(ratio_n, "{:.2f}")} for the normal arm; criterion met by {len(ok_named)}/'
        f'{len(named)}. All nine: {len(ok_all)}/9'
        + (f' (not: {exceptions})' if failed else '')
        + f'. Pearson r of speed with the field along the tightness path: '
        f'{min(r_values):+.2f} to {max(r_values):+.2f}, positive in '
        f'{sum(v > 0 for v in r_values)}/9')
    how = ('per reach, split the movement time in halves; met if the tightness path has a '
           'lower mean static field in the first half, is slower in the first half, and its '
           "second-half/first-half speed ratio exceeds the normal arm's; holds if met by "
           'every reach the paper names')
    return _claim('tightness_zones', 'Tightness reaches are slow in the low static-field zone '
                  'and fast near the target', measured, len(ok_named) == len(named), how,
                  {'zones': zones, 'met': ok_all})


def velocity_peaks(plan, prominence=PEAK_PROMINENCE):
    """Return the times (% of duration), speeds and prominences of a plan's speed peaks."""
    v = plan.speed
    index, props = find_peaks(v, prominence=prominence * float(v.max()))
    return [(100.0 * plan.t[i] / plan.duration, float(v[i]), float(pr))
            for i, pr in zip(index, props['prominences'])]


def claim_double_peaks(results):
    """Check that part C tightness reaches have two velocity peaks (section 3.2, Fig. 10C)."""
    part_c = [reach_name(*r) for r in PARTS['C']]
    counts = {}
    details = []
    for name in results.names():
        plan = results.reach('tightness', name).fast
        counts[name] = len(velocity_peaks(plan))
    for name in part_c:
        plan = results.reach('tightness', name).fast
        small = velocity_peaks(plan, 0.01)
        peak = float(plan.speed.max())
        items = ', '.join(f'{t:.0f} % {v:.2f} m/s (prominence {pr / peak * 100:.1f} %)'
                          for t, v, pr in small)
        details.append(f'{name}: {counts[name]} [{items}]')
    others = [n for n in results.names() if n not in part_c]
    normal = [len(velocity_peaks(results.reach('normal', n).fast)) for n in results.names()]
    double = [n for n in part_c if counts[n] >= 2]
    measured = (
        f'peaks of the tightness speed profiles in part C: {"; ".join(details)}. Parts A-B: '
        f'{sum(counts[n] == 1 for n in others)}/6 single-peaked; normal arm: '
        f'{sum(c == 1 for c in normal)}/9 single-peaked. Double-peaked in part C: '
        f'{len(double)}/3')
    how = (f'local maxima of the speed with a prominence of at least {PEAK_PROMINENCE:.0%} '
           "of the reach's peak speed (scipy.signal.find_peaks; maxima down to 1 % listed); "
           'holds if all three part-C reaches have two or more')
    return _claim('double_peaks', 'Double velocity peaks in part C (flexor tightness)',
                  measured, len(double) == 3, how, {'counts': counts})


def claim_field_max(results):
    """Check that the static field's maximum is 4.8 N m (section 3.2)."""
    value, th1, th2 = results.field['value'], results.field['th1'], results.field['th2']
    i, j = np.unravel_index(np.argmax(value), value.shape)
    ours = float(value[i, j])
    muscles = FLEXOR_TIGHTNESS.muscles
    at = {k: float(muscles.static_field(np.array(POSTURES[k]))) for k in ('T2', 'T3', 'S3')}
    along = max(float(r.field.max()) for (arm, _), r in results.reaches.items()
                if arm == 'tightness')
    holds = abs(ours - PAPER_STATIC_FIELD_MAX) <= FIELD_TOLERANCE * PAPER_STATIC_FIELD_MAX
    measured = (
        f'our model (Tables 2-3, muscles 1, 3, 5 at 0.9 l0): maximum {ours:.2f} N m at th1 = '
        f'{math.degrees(th1[i]):.0f} deg, th2 = {math.degrees(th2[j]):.0f} deg (1 deg grid '
        f"over the workspace), {ours / PAPER_STATIC_FIELD_MAX:.1f} times the paper's "
        f'{PAPER_STATIC_FIELD_MAX} N m. Along the nine tightness paths at most {along:.2f} '
        f'N m; at T3 {at["T3"]:.2f}, T2 {at["T2"]:.2f}, S3 {at["S3"]:.2f} N m')
    how = (f'|tau_static| of eq. (15) on the workspace grid; holds if its maximum is within '
           f'{FIELD_TOLERANCE:.0%} of {PAPER_STATIC_FIELD_MAX} N m')
    return _claim('field_max', f'The static-field maximum is {PAPER_STATIC_FIELD_MAX} N m',
                  measured, holds, how, {'max': ours, 'along_paths': along, 'at': at})


def claim_fig5(results):
    """Check that S1-T1 curves left of the straight line, its peak slightly late (Fig. 5)."""
    m = results.reach('normal', 'S1-T1').fast.metrics
    holds = m.w < 0.0 and 50.0 < m.peak_time_percent
    measured = (f'normal arm S1-T1: W {m.w:+.4f} m^2 ({"left" if m.w < 0 else "right"} of '
                f'S1 -> T1), MxC {m.mxc * 1e3:.0f} mm; peak speed at '
                f'{m.peak_time_percent:.1f} % (minimum jerk: 50 %)')
    return _claim('fig5_shape', 'S1-T1 curves to the left of the straight line and its speed '
                  'peak moves slightly right of the middle', measured, holds,
                  'holds if W < 0 (W is positive for a path curved to the right) and the '
                  'peak time is after 50 %', {'w': m.w, 'peak': m.peak_time_percent})


def claim_iterations(results):
    """Check that the gradient algorithm needs about 300 iterations (section 3.1)."""
    solved = {arm: [r for (a, _), r in results.reaches.items() if a == arm and r.gradient]
              for arm in ARMS}
    normal = [r.gradient.iterations for r in solved['normal']]
    tight = [r.gradient.iterations for r in solved['tightness']]
    mean = float(np.mean(normal)) if normal else math.nan
    runs = results.fig5['runs']
    slow = max(runs)
    holds = bool(normal) and (PAPER_ITERATIONS / ITERATION_FACTOR <= mean
                              <= PAPER_ITERATIONS * ITERATION_FACTOR)
    measured = (f'default w = {min(runs):g}: mean {mean:.1f} iterations over '
                f'{len(normal)} normal-arm reach(es)'
                + (f', {np.mean(tight):.1f} over {len(tight)} tightness reach(es) (max '
                   f'{max(tight)})' if tight else '')
                + f'. With w = {slow:g} ({slow / min(runs):g}x smaller steps) S1-T1 takes '
                f'{runs[slow].iterations} iterations: the count is set by w, which the paper '
                'does not give')
    weighted = results.weighted
    counts = [solution.iterations for solution in weighted.values()]
    weighted_mean = float(np.mean(counts)) if counts else math.nan
    if counts:
        converged = sum(solution.converged for solution in weighted.values())
        measured += (f'. At w = {ITERATIONS_WEIGHT:g} the {len(counts)} normal-arm reaches take '
                     f'{weighted_mean:.0f} iterations on average ({min(counts)}-{max(counts)}, '
                     f"{converged}/{len(counts)} converged), against the paper's about "
                     f'{PAPER_ITERATIONS}')
    if results.quick:
        measured += (' (quick mode: gradient solver on S1-T1 only, and the runs at w = '
                     f'{ITERATIONS_WEIGHT:g} on the nine normal-arm reaches skipped)')
    how = (f'mean iterations of the gradient solver (default settings) over the normal-arm '
           f'reaches; holds if within a factor {ITERATION_FACTOR:g} of {PAPER_ITERATIONS}')
    return _claim('iterations', f'The gradient algorithm needs about {PAPER_ITERATIONS} '
                  'iterations on average', measured, holds, how,
                  {'mean': mean, 'weighted_mean': weighted_mean,
                   'weighted_iterations': {name: solution.iterations
                                           for name, solution in weighted.items()}})


CLAIMS = (claim_straight, claim_most_curved, claim_peak_timing, claim_tightness_zones,
          claim_double_peaks, claim_field_max, claim_fig5, claim_iterations)


def claim_rows(results):
    """Return one dict per claim: id, claim, measured, verdict, how, values."""
    return [claim(results) for claim in CLAIMS]


# -- tables ------------------------------------------------------------------

def l0_rows(results):
    """Return the rows of the l0 table: computed against Table 3."""
    rows = []
    for k, name in enumerate(MUSCLE_NAMES):
        computed = float(results.l0_normal[k])
        rows.append({'muscle': name, 'F0 (N)': PAPER_F0[k],
                     'l0 normal, Table 3 (m)': PAPER_L0_NORMAL[k],
                     'l0 normal, computed (m)': round(computed, 6),
                     'difference (mm)': round((computed - PAPER_L0_NORMAL[k]) * 1e3, 3),
                     'l0 m.t., Table 3 (m)': PAPER_L0_TIGHT[k],
                     'l0 m.t. = 0.9 l0 computed (m)': round(0.9 * computed, 6),
                     'difference m.t. (mm)': round((0.9 * computed - PAPER_L0_TIGHT[k]) * 1e3,
                                                   3)})
    return rows


def reach_rows(results):
    """Return the rows of the per-reach table (both arms, metrics of the fast plan)."""
    rows = []
    for arm in ARMS:
        for name in results.names():
            r = results.reach(arm, name)
            m = r.fast.metrics
            g = r.gradient
            rows.append({
                'reach': name, 'part': part_of(name), 'arm': ARM_LABELS[arm],
                'duration (s)': r.duration,
                'J fast (N^2 m^2 s)': round(r.fast.cost, 5),
                'J gradient (N^2 m^2 s)': round(g.cost, 5) if g else '',
                'J min-jerk line (N^2 m^2 s)': round(r.jerk_torque_cost, 5),
                'min-jerk line leaves ROM': r.jerk.rom_note or 'no',
                'iterations fast': r.fast.iterations,
                'iterations gradient': g.iterations if g else '',
                'solve time fast (ms)': round(r.fast.solve_time * 1e3, 1),
                'solve time gradient (ms)': round(g.solve_time * 1e3, 1) if g else '',
                'NC': round(m.nc, 4), 'MxC (m)': round(m.mxc, 4), 'MdC (m)': round(m.mdc, 4),
                'TC (m)': round(m.tc, 4), 'W (m^2)': round(m.w, 5),
                'peak speed (m/s)': round(m.peak_speed, 3),
                'peak time (%)': round(m.peak_time_percent, 1),
                'mean speed (m/s)': round(m.mean_speed, 3),
                'SI vs min-jerk (%)': round(100.0 * r.si_vs_jerk, 1),
                'gradient note': '' if g else r.gradient_error})
    return rows


def claims_table_rows(claims):
    """Return the claims as CSV rows (without the raw values)."""
    return [{k: c[k] for k in ('id', 'claim', 'measured', 'verdict', 'how')} for c in claims]


def _write_csv(path, rows):
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _markdown_table(rows, columns=None):
    columns = list(rows[0]) if columns is None else columns

    def cell(value):
        return str(value).replace('|', '\\|').replace('\n', ' ')
    lines = ['| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns)]
    lines += ['| ' + ' | '.join(cell(row[c]) for c in columns) + ' |' for row in rows]
    return '\n'.join(lines)


# -- figures -----------------------------------------------------------------

def _save(fig, out, key):
    path = out / FIGURES[key][0]
    fig.savefig(path, dpi=110)
    return path


def _draw_arm(ax, arm, q, **style):
    """Draw the two links of a posture (shoulder at the origin)."""
    q = np.asarray(q, dtype=float)
    pts = np.array([[0.0, 0.0], elbow_position(arm, q), forward_kinematics(arm, q)])
    ax.plot(pts[:, 0], pts[:, 1], **style)


def _mark_postures(ax, arm, names=None, color='k'):
    names = POSTURES if names is None else names
    for name in names:
        x, y = forward_kinematics(arm, np.array(POSTURES[name]))
        marker = 'o' if name.startswith('S') else 's'
        ax.plot(x, y, marker, color=color, ms=5, mfc='white' if name.startswith('S') else color)
        ax.annotate(name, (x, y), textcoords='offset points', xytext=(4, 4), fontsize=8)


def figure_passive_force(results, out):
    """Fig. 2: passive force against length, normal (solid) and tight (dashed)."""
    fig = Figure(figsize=(10, 4), layout='constrained')
    ax1, ax2 = fig.subplots(1, 2)
    ratio = np.linspace(0.7, 1.45, 400)
    for scale, style, label in ((1.0, '-', 'normal, $l_0 = l_{0,normal}$'),
                                (0.9, '--', 'tightness, $l_0 = 0.9\\,l_{0,normal}$')):
        force, _ = passive_force(ratio, scale, 1.0, FLEXOR_TIGHTNESS.k_sh)
        ax1.plot(ratio, force, style, color='k', label=label)
        ax1.axvline(scale, color='0.6', ls=':', lw=0.8)
    ax1.set_xlabel('muscle length $l / l_{0,normal}$')
    ax1.set_ylabel('passive force $F / F_0$ (eq. 12)')
    ax1.set_title('Normalised (the same for every muscle)')
    ax1.legend(fontsize=8)
    (lo1, hi1), (lo2, hi2) = PAPER_WORKSPACE
    grid = np.stack(np.meshgrid(np.linspace(lo1, hi1, 71), np.linspace(lo2, hi2, 68)), -1)
    lengths = muscle_lengths(PAPER_GEOMETRY, NORMAL.arm.length[0], grid.reshape(-1, 2))
    for color, k in zip(_COLORS, (0, 2, 4)):
        ls = np.linspace(lengths[:, k].min(), lengths[:, k].max(), 300)
        l0 = results.l0_normal[k]
        for scale, style in ((1.0, '-'), (0.9, '--')):
            force, _ = passive_force(ls, scale * l0, PAPER_F0[k], FLEXOR_TIGHTNESS.k_sh)
            ax2.plot(ls, force, style, color=color,
                     label=MUSCLE_NAMES[k] if scale == 1.0 else None)
    ax2.set_xlabel('muscle length $l$ (m), over the workspace')
    ax2.set_ylabel('passive force $F$ (N)')
    ax2.set_title('The three flexors (solid normal, dashed tightness)')
    ax2.legend(fontsize=8)
    return _save(fig, out, 'fig02')


def _field_axes(ax, results, fig, levels=None):
    """Draw the static field in hand coordinates on ``ax``; return the contour set."""
    hand, value = results.field['hand'], results.field['value']
    levels = np.linspace(0.0, float(value.max()), 25) if levels is None else levels
    cs = ax.contourf(hand[..., 0], hand[..., 1], value, levels=levels, cmap='YlOrRd')
    ax.contour(hand[..., 0], hand[..., 1], value, levels=[1.0, 2.5, 5.0, 10.0, 15.0],
               colors='0.35', linewidths=0.5)
    ax.set_aspect('equal')
    ax.set_xlabel('hand x (m)')
    ax.set_ylabel('hand y (m)')
    return cs


def figure_static_field(results, out):
    """Plot the flexor-tightness static field over the hand workspace, postures marked."""
    fig = Figure(figsize=(7.5, 6), layout='constrained')
    ax = fig.subplots()
    cs = _field_axes(ax, results, fig)
    fig.colorbar(cs, ax=ax, label='static field $|\\tau_{static}|$ (N m)')
    _mark_postures(ax, FLEXOR_TIGHTNESS.arm)
    value, th1, th2 = results.field['value'], results.field['th1'], results.field['th2']
    i, j = np.unravel_index(np.argmax(value), value.shape)
    x, y = results.field['hand'][i, j]
    ax.plot(x, y, '*', color='k', ms=12)
    ax.annotate(f'max {value[i, j]:.1f} N m\n({math.degrees(th1[i]):.0f} deg, '
                f'{math.degrees(th2[j]):.0f} deg)', (x, y), textcoords='offset points',
                xytext=(-90, -30), fontsize=8)
    ax.plot(0.0, 0.0, 'k+', ms=10)
    ax.set_title('Flexor tightness (muscles 1, 3, 5 at 0.9 $l_0$): static field, eq. (15)\n'
                 f'workspace -20..120 deg x 0..135 deg; paper: max {PAPER_STATIC_FIELD_MAX} '
                 'N m', fontsize=9)
    return _save(fig, out, 'field')


def _grid_motion(arm, t, q, muscles=None):
    """Return the hand path, speed and torque of a joint path on a grid (finite differences)."""
    qd = np.gradient(q, t, axis=0, edge_order=2)
    qdd = np.gradient(qd, t, axis=0, edge_order=2)
    return (forward_kinematics(arm, q), hand_speed(arm, q, qd),
            inverse_dynamics(arm, q, qd, qdd, muscles))


def figure_gradient(results, out):
    """Fig. 5: the gradient iterations on S1-T1: paths, speeds, torques and convergence."""
    problem, runs = results.fig5['problem'], results.fig5['runs']
    arm = problem.arm
    show_w = max(runs)
    run = runs[show_w]
    t = run.grid_time
    fig = Figure(figsize=(11, 8.5), layout='constrained')
    (ax_path, ax_speed), (ax_tau, ax_conv) = fig.subplots(2, 2)
    recorded = [h for h in run.history if 'q' in h]
    cmap = colormaps['Greys']
    for k, h in enumerate(recorded):
        hand, speed, tau = _grid_motion(arm, t, h['q'])
        shade = cmap(0.35 + 0.5 * k / max(1, len(recorded) - 1))
        first = h['iteration'] == 0
        style = {'color': 'k', 'ls': '--', 'lw': 1.2} if first else {'color': shade, 'lw': 0.8}
        label = 'iteration 0 (minimum jerk)' if first else None
        ax_path.plot(hand[:, 0], hand[:, 1], label=label, **style)
        ax_speed.plot(t / problem.duration * 100.0, speed, label=label, **style)
        for j in range(2):
            ax_tau.plot(t, tau[:, j], **style)
    q0 = run.grid_state[:, :2]
    hand, speed, _ = _grid_motion(arm, t, q0)
    label = f'optimum, iteration {run.iterations}'
    ax_path.plot(hand[:, 0], hand[:, 1], color='red', lw=2, label=label)
    ax_speed.plot(t / problem.duration * 100.0, speed, color='red', lw=2, label=label)
    for j, name in enumerate(('shoulder $\\tau_1$', 'elbow $\\tau_2$')):
        ax_tau.plot(t, run.grid_torque[:, j], color='red', lw=2, ls='-' if j == 0 else '-.',
                    label=name + ' (optimum)')
    _mark_postures(ax_path, arm, ('S1', 'T1'))
    ax_path.set_aspect('equal')
    ax_path.set_xlabel('hand x (m)')
    ax_path.set_ylabel('hand y (m)')
    ax_path.set_title(f'S1-T1 hand paths, every 10th iteration (w = {show_w:g})', fontsize=9)
    ax_path.legend(fontsize=7)
    ax_speed.set_xlabel('time (% of duration)')
    ax_speed.set_ylabel('hand speed (m/s)')
    ax_speed.set_title('speed profiles', fontsize=9)
    ax_speed.legend(fontsize=7)
    ax_tau.set_xlabel('time (s)')
    ax_tau.set_ylabel('joint torque (N m)')
    ax_tau.set_title('torques (grey: iterations)', fontsize=9)
    ax_tau.legend(fontsize=7)
    twin = ax_conv.twinx()
    for (w, sol), color in zip(sorted(runs.items()), ('k', 'tab:blue')):
        it = [h['iteration'] for h in sol.history]
        ax_conv.plot(it, [h['cost'] for h in sol.history], '-o', ms=2, color=color,
                     label=f'J, w = {w:g} ({sol.iterations} iterations)')
        twin.semilogy(it, [max(h['psi_norm'], 1e-16) for h in sol.history], ':', color=color,
                      label=f'|psi|, w = {w:g}')
    ax_conv.set_xscale('symlog', linthresh=10)
    ax_conv.set_xlabel('iteration')
    ax_conv.set_ylabel('J (N$^2$ m$^2$ s), solid')
    twin.set_ylabel('|psi| scaled terminal error (rad), dotted')
    lines = ax_conv.get_legend_handles_labels()
    lines2 = twin.get_legend_handles_labels()
    ax_conv.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7)
    ax_conv.set_title('convergence of the first-order gradient algorithm', fontsize=9)
    return _save(fig, out, 'fig05')


def _peak_point(plan):
    i = int(np.argmax(plan.speed))
    return plan.hand[i]


def figure_hand_paths(results, out):
    """Fig. 6: the nine predicted hand paths in parts A-C, peak speed marked."""
    fig = Figure(figsize=(13, 3.9), layout='constrained')
    axes = fig.subplots(1, 3, sharex=True, sharey=True)
    arm = NORMAL.arm
    for ax, (part, reaches) in zip(axes, PARTS.items()):
        for color, (s, g) in zip(_COLORS, reaches):
            plan = results.reach('normal', reach_name(s, g)).fast
            _draw_arm(ax, arm, POSTURES[g], color='0.8', lw=1)
            ax.plot(plan.hand[:, 0], plan.hand[:, 1], color=color, label=reach_name(s, g))
            ax.plot(*plan.hand[[0, -1]].T, ':', color=color, lw=0.8)
            ax.plot(*_peak_point(plan), 'D', color=color, ms=6)
        _draw_arm(ax, arm, POSTURES[reaches[0][0]], color='0.5', lw=1.5)
        _mark_postures(ax, arm)
        ax.set_aspect('equal')
        ax.set_title(f'part {part} (normal arm, minimum torque)', fontsize=9)
        ax.set_xlabel('hand x (m)')
        ax.legend(fontsize=8, loc='lower right')
    axes[0].set_ylabel('hand y (m)')
    fig.suptitle('Predicted hand paths (solid), straight lines (dotted), peak speed '
                 '(diamonds); grey: start and target postures', fontsize=10)
    return _save(fig, out, 'fig06')


def figure_speed_profiles(results, out):
    """Fig. 7: speed profiles against normalised time."""
    fig = Figure(figsize=(13, 4), layout='constrained')
    axes = fig.subplots(1, 3, sharey=True)
    for ax, (part, reaches) in zip(axes, PARTS.items()):
        for color, (s, g) in zip(_COLORS, reaches):
            plan = results.reach('normal', reach_name(s, g)).fast
            ax.plot(plan.t / plan.duration, plan.speed, color=color, label=reach_name(s, g))
        ax.axvline(0.5, color='0.6', ls=':', lw=0.8)
        ax.set_title(f'part {part}', fontsize=9)
        ax.set_xlabel('normalised time $t / t_f$')
        ax.legend(fontsize=8)
    axes[0].set_ylabel('hand speed (m/s)')
    fig.suptitle('Predicted speed profiles, normal arm, minimum torque (no experimental '
                 'profiles are available to overlay)', fontsize=10)
    return _save(fig, out, 'fig07')


def figure_peak_timing(results, out):
    """Fig. 8: peak-speed time in % against mean speed."""
    names = results.names()
    fig = Figure(figsize=(12, 4.5), layout='constrained')
    ax_bar, ax_sc = fig.subplots(1, 2, width_ratios=(1.4, 1))
    normal = [results.reach('normal', n).fast.metrics for n in names]
    x = np.arange(len(names))
    ax_bar.bar(x, [m.mean_speed for m in normal], color='0.75', label='mean speed')
    ax_bar.set_xticks(x, names, rotation=45, fontsize=8)
    ax_bar.set_ylabel('mean speed (m/s), bars')
    twin = ax_bar.twinx()
    twin.plot(x, [m.peak_time_percent for m in normal], 'D', color='k', label='peak time')
    twin.axhline(50.0, color='k', ls=':', lw=0.8)
    twin.set_ylim(0, 100)
    twin.set_ylabel('peak-speed time (% of duration), diamonds')
    ax_bar.set_title('normal arm, minimum torque', fontsize=9)
    for arm, marker in (('normal', 'D'), ('tightness', 'o')):
        ms = [results.reach(arm, n).fast.metrics for n in names]
        v = np.array([m.mean_speed for m in ms])
        p = np.array([m.peak_time_percent for m in ms])
        slope = regression_slope(v, p)
        ax_sc.plot(v, p, marker, mfc='k' if arm == 'normal' else 'none', color='k',
                   label=f'{ARM_LABELS[arm]}: r = {pearson_r(v, p):+.2f}')
        line = np.linspace(v.min(), v.max(), 2)
        ax_sc.plot(line, p.mean() + slope * (line - v.mean()),
                   '-' if arm == 'normal' else '--', color='0.4', lw=0.8)
        if arm == 'normal':
            groups = {}
            for n, vi, pi in zip(names, v, p):
                groups.setdefault((round(vi, 4), round(pi, 2)), []).append(n)
            for (vi, pi), group in groups.items():
                ax_sc.annotate(', '.join(group), (vi, pi), textcoords='offset points',
                               xytext=(4, -10), fontsize=7)
    ax_sc.axhline(50.0, color='k', ls=':', lw=0.8)
    ax_sc.set_xlabel('mean speed (m/s)')
    ax_sc.set_ylabel('peak-speed time (% of duration)')
    ax_sc.set_title('peak time against mean speed, least-squares lines', fontsize=9)
    ax_sc.legend(fontsize=8)
    return _save(fig, out, 'fig08')


def figure_tightness(results, out):
    """Fig. 10: normal against tightness paths over the static field, with speed profiles."""
    fig = Figure(figsize=(14, 7.6), layout='constrained')
    axes = fig.subplots(2, 3, height_ratios=(1, 1.45))
    levels = np.linspace(0.0, float(results.field['value'].max()), 25)
    arm = FLEXOR_TIGHTNESS.arm
    cs = None
    for col, (part, reaches) in enumerate(PARTS.items()):
        ax_v, ax_p = axes[0, col], axes[1, col]
        cs = _field_axes(ax_p, results, fig, levels)
        for color, (s, g) in zip(_COLORS, reaches):
            name = reach_name(s, g)
            for arm_key, ls in (('normal', '-'), ('tightness', '--')):
                plan = results.reach(arm_key, name).fast
                label = f'{name} {ARM_LABELS[arm_key]}'
                ax_v.plot(plan.t / plan.duration, plan.speed, ls, color=color, label=label)
                ax_p.plot(plan.hand[:, 0], plan.hand[:, 1], ls, color=color, lw=1.6)
                ax_p.plot(*_peak_point(plan), 'D', color=color, ms=6,
                          mfc=color if arm_key == 'normal' else 'white')
        _mark_postures(ax_p, arm)
        ax_p.set_xlim(-0.65, 0.75)
        ax_p.set_ylim(-0.28, 0.76)
        ax_p.set_title(f'part {part}: solid normal, dashed tightness; diamonds peak speed',
                       fontsize=8)
        ax_v.set_title(f'part {part}: speed profiles', fontsize=9)
        ax_v.set_xlabel('normalised time $t / t_f$')
        ax_v.set_ylabel('hand speed (m/s)')
        ax_v.legend(fontsize=6.5, ncol=2)
    fig.colorbar(cs, ax=axes[1, :], label='static field $|\\tau_{static}|$ (N m)', shrink=0.8)
    return _save(fig, out, 'fig10')


def figure_min_jerk(results, out):
    """Plot the nine reaches with minimum jerk next to the minimum-torque plans."""
    fig = Figure(figsize=(14, 6.8), layout='constrained')
    axes = fig.subplots(2, 3, height_ratios=(1, 1))
    arm = NORMAL.arm
    for col, (part, reaches) in enumerate(PARTS.items()):
        ax_p, ax_v = axes[0, col], axes[1, col]
        for color, (s, g) in zip(_COLORS, reaches):
            name = reach_name(s, g)
            jerk = results.reach('normal', name).jerk
            normal = results.reach('normal', name).fast
            tight = results.reach('tightness', name).fast
            for plan, ls, tag in ((jerk, ':', 'min jerk'), (normal, '-', 'min torque normal'),
                                  (tight, '--', 'min torque tightness')):
                ax_p.plot(plan.hand[:, 0], plan.hand[:, 1], ls, color=color, lw=1.5)
                ax_v.plot(plan.t / plan.duration, plan.speed, ls, color=color,
                          label=f'{name} {tag}')
        _mark_postures(ax_p, arm)
        ax_p.set_aspect('equal')
        ax_p.set_xlim(-0.6, 0.75)
        ax_p.set_ylim(0.08, 0.72)
        ax_p.set_title(f'part {part}', fontsize=9)
        ax_p.set_xlabel('hand x (m)')
        ax_p.set_ylabel('hand y (m)')
        ax_v.set_xlabel('normalised time $t / t_f$')
        ax_v.set_ylabel('hand speed (m/s)')
        ax_v.legend(fontsize=6, ncol=1)
    fig.suptitle("Dotted: minimum jerk (the straight line of today's training); solid: "
                 'minimum torque, normal arm; dashed: minimum torque, flexor tightness',
                 fontsize=10)
    return _save(fig, out, 'jerk')


FIGURE_MAKERS = {
    'fig02': figure_passive_force, 'field': figure_static_field, 'fig05': figure_gradient,
    'fig06': figure_hand_paths, 'fig07': figure_speed_profiles, 'fig08': figure_peak_timing,
    'fig10': figure_tightness, 'jerk': figure_min_jerk,
}


# -- report ------------------------------------------------------------------

MODEL_TEXT = """\
## Model, sign convention and errata

* Arm: Table 1 (L = 0.298, 0.419 m; m = 2.089, 1.912 kg; Lg = 0.152, 0.181 m;
  I = 0.0159, 0.0257 kg m^2 about the centre of mass, eq. 7 adds m Lg^2), damping
  B = [[0.74, 0.10], [0.10, 0.82]] N m s (eq. 16), no gravity (horizontal plane).
* **Sign of the passive muscle torque (erratum to eqs. 11 and 14).** Eq. (11) prints the
  lever matrix as W^T = dl/dth, and eq. (14) gives tau_muscles = W^T F. A stretched flexor
  (muscle 1, whose length falls as th1 grows) must pull the joint toward flexion, +th1;
  eq. (14) as printed would push every stretched muscle further into stretch (a negative
  stiffness). We use the physical sign **tau_muscles = -(dl/dth)^T F(l)**, and the static
  holding torque **tau_static = -tau_muscles = (dl/dth)^T F(l)**. The static field
  |tau_static| (eq. 15) does not depend on the sign.
* **Table 2 is garbled in the text.** The values that reproduce Table 3: a1 = a2 = 0.055,
  a3 = a4 = 0.045 m (printed as "a4-5"), a51 = 0.055, a52 = 0.045, a61 = 0.055,
  a62 = 0.045, b1 = b2 = 0.080, b3 = b4 = 0.120 m, Ksh = 1.
* Table 3: F0 = 120 N (muscles 1-4), 100 N (5-6); l0,normal is the mean of each muscle
  length (eq. 10) over the workspace -20 deg < th1 < 120 deg, 0 deg < th2 < 135 deg
  (uniform grid); l0,m.t. = 0.9 l0,normal (see the l0 table below).
* Which muscles are modelled: the **normal** arm (the comparison with Suzuki et al.) has
  no muscle forces at all; **flexor tightness** (Fig. 10) has only muscles 1, 3 and 5
  (pectoralis major, brachialis, biceps), each with l0 = 0.9 l0,normal.
* The minimum-jerk guess (eq. 21) is x(t) = x0 + (xf - x0)(10T^3 - 15T^4 + 6T^5),
  T = t/tf; the paper's printed form is the same expression.
* The passive force (eq. 12) has a kink at l = l0. Both solvers integrate J exactly
  across the l = l0 crossings (the fast solver splits its quadrature there, the gradient
  solver splits its RK4 steps); the model is not smoothed.
* The paper's claim of a 4.8 N m static-field maximum is not what its own equations and
  Tables 2-3 give (see the claims). No experimental samples of Suzuki et al. are given, so
  the correlations with them (r = 0.986-0.999, SI 81 +- 5 %, Fig. 9) cannot be re-run;
  the SI column below compares each plan's speed profile with the minimum-jerk one
  instead.
"""


def _figure_md(key, caption):
    name, title = FIGURES[key]
    return f'### {title}\n\n![{title}]({name})\n\n{caption}\n'


def _captions(results, claims):
    by_id = {c['id']: c for c in claims}
    runs = results.fig5['runs']
    default, slow = min(runs), max(runs)
    leaves = [f'{r.name} ({r.jerk.rom_note})' for (arm, _), r in results.reaches.items()
              if arm == 'normal' and r.jerk.rom_note]
    si = [r.si_vs_jerk * 100.0 for r in results.reaches.values()]
    return {
        'fig02': 'Eq. (12) with Ksh = 1. Left: F/F0 against l/l0,normal, the same curve for '
                 'every muscle; tightness shifts the onset to 0.9 l0,normal. Right: the three '
                 'flexors in newtons over the lengths they take in the workspace.',
        'field': 'Eq. (15) for the flexor-tightness arm on a 1 deg grid of the joint '
                 'workspace, drawn in hand coordinates (shoulder at the origin). Starts: '
                 f'circles; targets: squares. {by_id["field_max"]["measured"]}.',
        'fig05': f'Solid red: the optimum. Hand paths, speeds and torques of every 10th '
                 f'iteration of a run with w = {slow:g} in (B.7), which takes '
                 f"{runs[slow].iterations} iterations; the solver's default w = {default:g} "
                 f'converges in {runs[default].iterations}. Both reach '
                 f'the same J ({runs[default].cost:.4f} and {runs[slow].cost:.4f} N^2 m^2 s). '
                 'Torques of the iterations are from inverse dynamics of the recorded paths.',
        'fig06': 'Normal arm (no muscles), minimum torque (eq. 22), Table 5 durations.',
        'fig07': 'Normal arm. Identical joint motions shifted in th1 (S1-T1, S2-T2, S3-T3; '
                 'S1-T2, S2-T3; S2-T1, S3-T2) have identical speed profiles: with no muscles '
                 'and no gravity the dynamics depend on th2 only.',
        'fig08': "Left: as the paper's Fig. 8, mean speed (bars) and peak-speed time "
                 '(diamonds), normal arm. Right: the same against each other, with the '
                 'flexor-tightness arm for comparison.',
        'fig10': 'Top: speed profiles, solid normal, dashed flexor tightness. Bottom: hand '
                 'paths over the tightness static field; filled diamonds: normal peak speed, '
                 'open diamonds: tightness peak speed.',
        'jerk': 'Dotted: the minimum-jerk hand line (eq. 21), what straight-line robot '
                'training follows. Solid: minimum torque, normal arm. Dashed: minimum '
                'torque with flexor tightness. The table gives J of each, and SI of the '
                f'minimum-torque speed profile against the minimum-jerk one ({min(si):.0f}-'
                f'{max(si):.0f} %). The straight line leaves the range of motion (-20..120 '
                f'deg, 0..135 deg) on {_fmt_names(leaves)}: a straight-line tunnel there '
                'asks for postures the arm cannot take.',
    }


def write_report(results, out, claims, elapsed):
    """Write report.md in ``out`` from the results, the claims and the figure files."""
    lines = ['# Reproduction of "Planar arm movement trajectory formation: an optimization '
             'based simulation study"', '',
             'Generated by `python -m rehab_traj_planner reproduce'
             + (' --quick' if results.quick else '') + f'` in {elapsed:.1f} s '
             f'(planning {results.compute_time:.1f} s). All plans sampled at {RATE:.0f} Hz; '
             "metrics of the fast solver's plans unless said otherwise.", '']
    if results.quick:
        lines += ['**Quick mode:** the gradient solver ran on S1-T1 (normal arm) only, so the '
                  '"J gradient" column is empty elsewhere and the iteration claim rests on '
                  'one reach. Run `make reproduce` for the full set.', '']
    lines += [MODEL_TEXT, '## Claims', '',
              'Each row is computed from the plans by `rehab_traj_planner.paper.reproduce.'
              'claim_rows`; the criterion of each is in the last column.', '',
              _markdown_table(claims_table_rows(claims),
                              ['claim', 'measured', 'verdict', 'how']), '']
    both = [r for r in results.reaches.values() if r.gradient]
    if both:
        diff = max(float(np.max(np.linalg.norm(r.fast.hand - r.gradient.hand, axis=1)))
                   for r in both)
        rel = max(abs(r.fast.cost - r.gradient.cost) / r.gradient.cost for r in both)
        lines += [f'Fast against gradient solver on the {len(both)} reach(es) both solved: '
                  f'hand paths within {diff * 1e3:.2f} mm, J within {rel * 100:.3f} %.', '']
    lines += ['## Figures', '']
    captions = _captions(results, claims)
    for key in FIGURES:
        lines.append(_figure_md(key, captions[key]))
    lines += ['## Tables', '', '### l0: computed against Table 3', '',
              _markdown_table(l0_rows(results)), '',
              '### Per reach and arm', '',
              'J in N^2 m^2 s (eq. 22); "J min-jerk line" is J along the straight '
              "minimum-jerk hand path (the gradient solver's initial guess). Curvature "
              'indices (section 2.4): NC, MxC, MdC, TC in m, W in m^2 (positive when the '
              'path bends right of start -> target). SI: similarity index of the speed '
              'profile against the minimum-jerk profile.', '',
              _markdown_table(reach_rows(results)), '',
              'CSV files: ' + ', '.join(f'[{name}]({name})' for name in TABLES.values()), '']
    path = out / 'report.md'
    path.write_text('\n'.join(lines), encoding='utf-8')
    return path


def reproduce(out, quick=False):
    """
    Compute everything, write the figures, tables and report.md into ``out``.

    Return a dict with the paths written ('report', 'figures', 'tables'), the
    claim rows and the elapsed time in s.
    """
    began = time.perf_counter()
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = compute(quick=quick)
    claims = claim_rows(results)
    figures = {key: make(results, out) for key, make in FIGURE_MAKERS.items()}
    tables = {}
    for key, rows in (('l0', l0_rows(results)), ('reaches', reach_rows(results)),
                      ('claims', claims_table_rows(claims))):
        tables[key] = out / TABLES[key]
        _write_csv(tables[key], rows)
    elapsed = time.perf_counter() - began
    report = write_report(results, out, claims, elapsed)
    for claim in claims:
        print(f"[{claim['verdict']}] {claim['claim']}")
    print(f'wrote {report} ({len(figures)} figures, {len(tables)} tables) in {elapsed:.1f} s')
    return {'report': report, 'figures': figures, 'tables': tables, 'claims': claims,
            'elapsed': elapsed, 'results': results}
