"""
Reproduce the seed paper's figures, tables and qualitative claims (issue 5).

``reproduce(out)`` plans the nine reaches of Table 5 for the normal arm and
the flexor-tightness arm, with the fast solver, the paper's gradient
algorithm (Appendix B) and the minimum-jerk hand line (eq. 21), and writes
to ``out``:

* PNG figures (matplotlib, Agg, no display needed), listed in figures.FIGURES;
* CSV tables: l0 against Table 3, one row per reach and arm, and the claims;
* ``report.md``, which embeds the figures and the tables, states the model's
  sign convention and errata, and gives one row per qualitative claim of the
  paper: the claim, what we measured, and whether it holds.

The plans come from results.compute(); every claim row is computed from
them by claims.claim_rows(); no
measured number or verdict is typed in. Only the paper's own numbers
(Table 3, the 4.8 N m static-field maximum, about 300 iterations) appear as
constants, as the references they are compared with.

``quick=True`` runs the gradient solver on S1-T1 only (normal arm), so the
'J gradient' column is empty elsewhere, and skips the gradient runs at
ITERATIONS_WEIGHT; everything else is the full set.
SI units and radians throughout; degrees only in labels.
"""

import math
import pathlib
import time

import numpy as np
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS
from rehab_traj_planner.paper.claims import claim_rows, fmt_names
from rehab_traj_planner.paper.figures import FIGURE_MAKERS, FIGURES
from rehab_traj_planner.paper.results import compute, RATE
from rehab_traj_planner.paper.tables import (claims_table_rows, detour_rows, l0_rows,
                                             markdown_table, reach_rows, TABLES, write_csv)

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


def _detour_caption(results):
    """Caption of the slow-reach figure, from its plans."""
    free = [c for c in results.detours.values() if not c.limited and c.plan is not None]
    worst = max(free, key=lambda c: c.plan.detour.max_overshoot[0])
    missing = [f'{c.name} {c.factor:g}x {"with" if c.limited else "without"} the limit '
               f'({c.note.split(":")[0]})' for c in results.detours.values() if c.plan is None]
    return ('Beyond the paper. Minimum torque (eq. 22) with flexor tightness at 1x, 2x and 4x '
            'the Table 5 durations: solid without an excursion limit (max_excursion 0), '
            f'dashed with the default max_excursion of '
            f'{math.degrees(FLEXOR_TIGHTNESS.max_excursion):.0f} deg. Where the tight '
            'flexors go slack, at full shoulder flexion, the arm rests at no torque: the '
            'slower the reach, the further the optimum swings past the target to park there '
            f'(without the limit, {worst.name} at {worst.factor:g}x swings the shoulder '
            f'{math.degrees(worst.plan.detour.max_overshoot[0]):.0f} deg past its start-goal '
            'interval). '
            'A case without a plan says why in its panel'
            + (f': {", ".join(missing)}' if missing else '') + '. The table "Slow reaches '
            'with tight flexors" below gives each case.')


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
                f'deg, 0..135 deg) on {fmt_names(leaves)}: a straight-line tunnel there '
                'asks for postures the arm cannot take.',
        'detour': _detour_caption(results),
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
              'Each row is computed from the plans by `rehab_traj_planner.paper.claims.'
              'claim_rows`; the criterion of each is in the last column.', '',
              markdown_table(claims_table_rows(claims),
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
              markdown_table(l0_rows(results)), '',
              '### Per reach and arm', '',
              'J in N^2 m^2 s (eq. 22); "J min-jerk line" is J along the straight '
              "minimum-jerk hand path (the gradient solver's initial guess). Curvature "
              'indices (section 2.4): NC, MxC, MdC, TC in m, W in m^2 (positive when the '
              'path bends right of start -> target). SI: similarity index of the speed '
              'profile against the minimum-jerk profile.', '',
              markdown_table(reach_rows(results)), '',
              '### Slow reaches with tight flexors (beyond the paper)', '',
              "The flexor-tightness arm at multiples of Table 5's durations, with the "
              'excursion limit off and on; overshoot beyond the start-goal interval (on a 1 kHz '
              'grid); path length over the straight distance; dwell: share '
              'of the time with hand speed below 5 % of its peak.', '',
              markdown_table(detour_rows(results)), '',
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
                      ('claims', claims_table_rows(claims)),
                      ('detours', detour_rows(results))):
        tables[key] = out / TABLES[key]
        write_csv(tables[key], rows)
    elapsed = time.perf_counter() - began
    report = write_report(results, out, claims, elapsed)
    for claim in claims:
        print(f"[{claim['verdict']}] {claim['claim']}")
    print(f'wrote {report} ({len(figures)} figures, {len(tables)} tables) in {elapsed:.1f} s')
    return {'report': report, 'figures': figures, 'tables': tables, 'claims': claims,
            'elapsed': elapsed, 'results': results}
