"""The reproduce command: figures, tables, report, and claims computed from the data."""

import copy
import csv
import dataclasses
import math

import numpy as np
import pytest
from rehab_traj_planner.cli import main
from rehab_traj_planner.model.muscles import PAPER_GEOMETRY, workspace_mean_lengths
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import PARTS, TABLE5_DURATIONS
from rehab_traj_planner.paper import claims as paper_claims, figures, tables
from rehab_traj_planner.paper import results as paper_results
from rehab_traj_planner.paper.claims import FAILS, HOLDS
from scipy.integrate import trapezoid
from scipy.signal import find_peaks
from scipy.stats import spearmanr

PNG = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """Run `python -m rehab_traj_planner reproduce --quick` once; return its directory."""
    out = tmp_path_factory.mktemp('reproduce')
    assert main(['reproduce', '--out', str(out), '--quick']) == 0
    return out


@pytest.fixture(scope='module')
def results():
    """Compute the quick-mode results once (for the claim tests)."""
    return paper_results.compute(quick=True)


def _csv(path):
    with open(path, newline='', encoding='utf-8') as stream:
        return list(csv.DictReader(stream))


def test_every_figure_is_a_png(run):
    out = run
    assert len(figures.FIGURES) == 9
    for name, _ in figures.FIGURES.values():
        data = (out / name).read_bytes()
        assert data.startswith(PNG), name
        assert len(data) > 10_000, name


def test_every_table_exists_and_is_filled(run):
    out = run
    l0 = _csv(out / tables.TABLES['l0'])
    assert len(l0) == 6 and all(row['l0 normal, computed (m)'] for row in l0)
    reaches = _csv(out / tables.TABLES['reaches'])
    assert len(reaches) == 18
    for row in reaches:
        for column in ('duration (s)', 'J fast (N^2 m^2 s)', 'J min-jerk line (N^2 m^2 s)',
                       'iterations fast', 'solve time fast (ms)', 'NC', 'MxC (m)', 'MdC (m)',
                       'TC (m)', 'W (m^2)', 'peak time (%)', 'SI vs min-jerk (%)'):
            assert row[column] != '', (row['reach'], column)
    gradient = [r for r in reaches if r['J gradient (N^2 m^2 s)']]
    assert [(r['reach'], r['arm']) for r in gradient] == [('S1-T1', 'normal')]
    assert float(gradient[0]['J gradient (N^2 m^2 s)']) == \
        pytest.approx(float(gradient[0]['J fast (N^2 m^2 s)']), rel=1e-4)
    claims = _csv(out / tables.TABLES['claims'])
    assert len(claims) == len(paper_claims.CLAIMS)
    for row in claims:
        assert row['verdict'] in (HOLDS, FAILS)
        assert row['claim'] and row['measured'] and row['how']


def test_report_embeds_everything(run):
    out = run
    report = (out / 'report.md').read_text(encoding='utf-8')
    for name, title in figures.FIGURES.values():
        assert f'![{title}]({name})' in report
    for name in tables.TABLES.values():
        assert f'({name})' in report
    assert 'tau_muscles = -(dl/dth)^T F(l)' in report      # the sign convention
    assert 'Table 2 is garbled' in report                   # an erratum
    assert 'Quick mode' in report
    assert '| Pectoralis major' in report or '| pectoralis major' in report
    assert report.count('| S1-T1 |') == 2                     # both arms in the reach table
    for row in _csv(out / tables.TABLES['claims']):
        assert f"| {row['claim']} | " in report


def test_l0_table_matches_table3(results):
    rows = tables.l0_rows(results)
    np.testing.assert_allclose([r['l0 normal, computed (m)'] for r in rows],
                               paper_results.PAPER_L0_NORMAL, atol=6e-5)
    np.testing.assert_allclose(results.l0_normal,
                               workspace_mean_lengths(PAPER_GEOMETRY, NORMAL.arm.length[0]))


def test_peak_timing_claim_recomputed_independently(run, results):
    out = run
    normal = [r for r in _csv(out / tables.TABLES['reaches']) if r['arm'] == 'normal']
    speed = np.array([float(r['mean speed (m/s)']) for r in normal])
    peak = np.array([float(r['peak time (%)']) for r in normal])
    r = np.corrcoef(speed, peak)[0, 1]
    claim = paper_claims.claim_peak_timing(results)
    assert claim['values']['r'] == pytest.approx(r, abs=5e-3)
    assert f"r(mean speed, peak time) = {claim['values']['r']:+.3f}" in claim['measured']
    # Section 3.1 (Fig. 8): slow movements peak early, fast ones late. Checked here by
    # another criterion than the claim's: the rank correlation is positive and the slowest
    # reach peaks before mid-reach, the fastest after it. The paper's claim holds.
    assert spearmanr(speed, peak).statistic > 0.0
    assert peak[np.argmin(speed)] < 50.0 < peak[np.argmax(speed)]
    assert claim['verdict'] == HOLDS


def test_double_peak_claim_recomputed_independently(results):
    claim = paper_claims.claim_double_peaks(results)
    for start, goal in PARTS['C']:
        name = paper_results.reach_name(start, goal)
        v = results.reach('tightness', name).fast.speed
        peaks, _ = find_peaks(v, prominence=paper_results.PEAK_PROMINENCE * v.max())
        assert claim['values']['counts'][name] == len(peaks)


def test_double_peak_claim_on_speed_profiles_of_known_shape(results):
    # Two humps with a deep dip between them, one hump with a 1 % ripple on it: the claim
    # counts 2 and 1, and holds only when every part-C reach has two.
    t = np.linspace(0.0, 1.0, 501)
    two = np.exp(-((t - 0.3) / 0.1) ** 2) + 0.8 * np.exp(-((t - 0.7) / 0.1) ** 2)
    one = np.sin(np.pi * t) ** 2 * (1.0 + 0.01 * np.sin(40.0 * np.pi * t))
    names = [paper_results.reach_name(*r) for r in PARTS['C']]

    def with_speed(speeds):
        new = copy.copy(results)
        new.reaches = dict(results.reaches)
        for name, v in zip(names, speeds):
            reach = results.reach('tightness', name)
            plan = dataclasses.replace(reach.fast, t=t, duration=1.0, speed=v)
            new.reaches[('tightness', name)] = dataclasses.replace(reach, fast=plan)
        return paper_claims.claim_double_peaks(new)
    claim = with_speed([two, two, two])
    assert [claim['values']['counts'][n] for n in names] == [2, 2, 2]
    assert claim['verdict'] == HOLDS
    claim = with_speed([two, one, two])
    assert [claim['values']['counts'][n] for n in names] == [2, 1, 2]
    assert claim['verdict'] == FAILS


def test_field_claim_reports_our_value(results):
    claim = paper_claims.claim_field_max(results)
    th = np.stack(np.meshgrid(np.radians(np.arange(-20.0, 121.0)),
                              np.radians(np.arange(0.0, 136.0)), indexing='ij'), axis=-1)
    ours = FLEXOR_TIGHTNESS.muscles.static_field(th).max()
    assert claim['values']['max'] == pytest.approx(ours)
    assert f'maximum {ours:.2f} N m' in claim['measured']
    assert claim['verdict'] == FAILS                      # ~18.5 N m, not 4.8 N m


def _with_metrics(results, arm, name, **changes):
    """Return a copy of ``results`` with one fast plan's metrics changed."""
    new = copy.copy(results)
    new.reaches = dict(results.reaches)
    reach = results.reach(arm, name)
    plan = dataclasses.replace(reach.fast,
                               metrics=dataclasses.replace(reach.fast.metrics, **changes))
    new.reaches[(arm, name)] = dataclasses.replace(reach, fast=plan)
    return new


def test_claims_follow_the_data(results):
    most = paper_claims.claim_most_curved(results)
    assert most['verdict'] == HOLDS
    straightened = _with_metrics(results, 'normal', 'S1-T3', nc=1.0, mxc=0.0, mdc=0.0, tc=0.0,
                                 w=0.0)
    changed = paper_claims.claim_most_curved(straightened)
    assert changed['verdict'] == FAILS
    assert changed['measured'] != most['measured']

    timing = paper_claims.claim_peak_timing(results)
    late = _with_metrics(results, 'normal', 'S2-T1', peak_time_percent=99.0)
    later = _with_metrics(late, 'normal', 'S3-T2', peak_time_percent=99.0)
    moved = paper_claims.claim_peak_timing(later)
    assert moved['values']['r'] < timing['values']['r']
    assert moved['verdict'] == FAILS

    field = copy.copy(results)
    field.field = dict(results.field)
    field.field['value'] = results.field['value'] * (paper_results.PAPER_STATIC_FIELD_MAX /
                                                     results.field['value'].max())
    assert paper_claims.claim_field_max(field)['verdict'] == HOLDS

    curve = paper_claims.claim_fig5(results)
    right = paper_claims.claim_fig5(_with_metrics(results, 'normal', 'S1-T1', w=0.02))
    assert curve['verdict'] != right['verdict']


def test_tightness_zone_claim_matches_its_parts(results):
    claim = paper_claims.claim_tightness_zones(results)
    zones = claim['values']['zones']
    for name in paper_results.PAPER_NAMED_TIGHTNESS:
        z = zones[name]
        f1, f2 = z['field']
        v1, v2 = z['speed']
        n1, n2 = z['normal_speed']
        # The half-by-half means, recomputed here as time averages by the trapezoid rule.
        tight = results.reach('tightness', name)
        normal = results.reach('normal', name).fast
        for (first, second), plan, values in (((f1, f2), tight.fast, tight.field),
                                              ((v1, v2), tight.fast, tight.fast.speed),
                                              ((n1, n2), normal, normal.speed)):
            mid, tol = 0.5 * plan.duration, 0.01 * np.max(values)   # a sample's worth
            early, late = plan.t <= mid, plan.t >= mid
            assert first == pytest.approx(trapezoid(values[early], plan.t[early]) / mid,
                                          abs=tol)
            assert second == pytest.approx(trapezoid(values[late], plan.t[late]) / mid,
                                           abs=tol)
    # Section 3.2: slow in the low static-field zone, fast near the target. The paper's
    # named reaches show it here too.
    assert claim['verdict'] == HOLDS


def test_iteration_claim_reports_the_paper_like_weight(results):
    claim = paper_claims.claim_iterations(results)
    assert results.weighted == {}                          # skipped in quick mode
    assert f'w = {paper_results.ITERATIONS_WEIGHT:g} on the nine normal-arm reaches skipped' in \
        claim['measured']
    # Given runs at that weight (here the Fig. 5 runs, standing in), it reports their mean.
    runs = results.fig5['runs']
    weighted = copy.copy(results)
    weighted.weighted = {'S1-T1': runs[min(runs)], 'S2-T2': runs[max(runs)]}
    claim = paper_claims.claim_iterations(weighted)
    mean = (runs[min(runs)].iterations + runs[max(runs)].iterations) / 2.0
    assert claim['values']['weighted_mean'] == mean
    assert (f'At w = {paper_results.ITERATIONS_WEIGHT:g} the 2 normal-arm reaches take {mean:.0f} '
            'iterations on average') in claim['measured']
    # The default w decides the verdict.
    assert claim['verdict'] == paper_claims.claim_iterations(results)['verdict']


def _overshoot(plan):
    """Return the overshoot beyond [min(start, goal), max(start, goal)] per joint, by clipping."""
    low, high = np.minimum(plan.start, plan.goal), np.maximum(plan.start, plan.goal)
    return np.max(np.abs(plan.q - np.clip(plan.q, low, high)), axis=0)


def test_slow_tightness_reaches_swing_past_the_target_unless_limited(results):
    cases = results.detours
    quick = {key for key, case in cases.items() if case.note == 'not run (quick mode)'}
    assert quick == {(name, 4.0, limited) for name in ('S3-T3', 'S2-T3')
                     for limited in (False, True)}
    limit = FLEXOR_TIGHTNESS.max_excursion
    for (name, factor, limited), case in cases.items():
        if (name, factor, limited) in quick:
            continue
        assert case.plan is not None or (limited and 'max_excursion' in case.note), case.note
        if case.plan is not None:
            assert case.duration == pytest.approx(factor * TABLE5_DURATIONS[
                tuple(name.split('-'))])
            if limited:
                assert np.all(_overshoot(case.plan) <= limit + 1e-5)
    # The finding: twice as slow, S3-T3's optimum swings the shoulder over 60 deg past the
    # interval between its start and goal, where at the paper's duration it stays within 15.
    fast, slow = cases[('S3-T3', 1.0, False)].plan, cases[('S3-T3', 2.0, False)].plan
    assert math.degrees(_overshoot(fast)[0]) < 15.0 < 60.0 < math.degrees(_overshoot(slow)[0])
    assert slow.detour.path_length_ratio > 2.0 * fast.detour.path_length_ratio


def test_the_detour_figure_says_why_a_case_has_no_plan(results, tmp_path):
    broken = copy.copy(results)
    broken.detours = dict(results.detours)
    key = ('S2-T3', 2.0, True)
    broken.detours[key] = dataclasses.replace(
        results.detours[key], plan=None,
        note='not converged: the fast solver did not converge: iteration limit reached')
    assert figures.figure_detours(broken, tmp_path).read_bytes().startswith(PNG)
    rows = {(r['reach'], r['times Table 5'], r['excursion limit']): r
            for r in tables.detour_rows(broken)}
    row = rows[('S2-T3', '2', '30 deg')]
    assert row['outcome'] == 'not converged' and row['J (N^2 m^2 s)'] == ''
    assert row['why no plan'] == 'the fast solver did not converge: iteration limit reached'
