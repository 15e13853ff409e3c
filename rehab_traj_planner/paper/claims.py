"""One row per qualitative claim of the seed paper, computed from Results."""

import math

import numpy as np
from rehab_traj_planner.metrics import pearson_r, regression_slope
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS
from rehab_traj_planner.model.postures import PARTS, POSTURES
from rehab_traj_planner.paper.results import (ARMS, FIELD_TOLERANCE, ITERATION_FACTOR,
                                              ITERATIONS_WEIGHT, NEARLY_STRAIGHT_NC,
                                              PAPER_ITERATIONS, PAPER_NAMED_TIGHTNESS,
                                              PAPER_STATIC_FIELD_MAX, PEAK_PROMINENCE, reach_name)
from scipy.signal import find_peaks

HOLDS, FAILS = 'holds', 'does not hold'


def fmt_names(names):
    """Join reach names for a sentence, 'none' when there are none."""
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
        f'nine are {fmt_names(ranked[:2])} (the others {min(mxc[n] for n in others) * 1e3:.0f}'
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
        f'{fmt_names(slow)}) peak at {min(peak[n] for n in slow):.1f}-'
        f'{max(peak[n] for n in slow):.1f} % (mean {slow_mean:.1f} %); fast (above: '
        f'{fmt_names(fast)}) at {min(peak[n] for n in fast):.1f}-'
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
        f"the paper's {len(named)} named reaches ({fmt_names(named)}): mean static field "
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
