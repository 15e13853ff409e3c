"""
The report's tables: l0 against Table 3, one row per reach, the claims; CSV and Markdown.

Beyond the paper: one row per case of the slow-reach study.
"""

import csv
import math

from rehab_traj_planner.model.muscles import MUSCLE_NAMES
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS
from rehab_traj_planner.paper.results import (ARM_LABELS, ARMS, PAPER_F0, PAPER_L0_NORMAL,
                                              PAPER_L0_TIGHT, part_of)

TABLES = {
    'l0': 'table3_l0.csv',
    'reaches': 'table_reaches.csv',
    'claims': 'claims.csv',
    'detours': 'table_slow_tightness.csv',
}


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


def detour_rows(results):
    """Return one row per case of the slow-reach study: its detour, or why it has no plan."""
    rows = []
    for case in results.detours.values():
        plan = case.plan
        over = [''] * 2 if plan is None else [round(math.degrees(v), 1)
                                              for v in plan.detour.max_overshoot]
        rows.append({
            'reach': case.name, 'times Table 5': f'{case.factor:g}',
            'duration (s)': round(case.duration, 3),
            'excursion limit': f'{math.degrees(FLEXOR_TIGHTNESS.max_excursion):.0f} deg'
            if case.limited else 'off',
            'outcome': 'planned' if plan is not None else case.note.split(':')[0],
            'J (N^2 m^2 s)': '' if plan is None else round(plan.cost, 4),
            'shoulder overshoot (deg)': over[0], 'elbow overshoot (deg)': over[1],
            'path length ratio': '' if plan is None else round(plan.detour.path_length_ratio,
                                                               3),
            'dwell (%)': '' if plan is None else round(100.0 * plan.detour.dwell_fraction, 1),
            'solve time (ms)': '' if plan is None else round(plan.solve_time * 1e3, 1),
            'why no plan': case.note.partition(': ')[2]})
    return rows


def claims_table_rows(claims):
    """Return the claims as CSV rows (without the raw values)."""
    return [{k: c[k] for k in ('id', 'claim', 'measured', 'verdict', 'how')} for c in claims]


def write_csv(path, rows):
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def markdown_table(rows, columns=None):
    columns = list(rows[0]) if columns is None else columns

    def cell(value):
        return str(value).replace('|', '\\|').replace('\n', ' ')
    lines = ['| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns)]
    lines += ['| ' + ' | '.join(cell(row[c]) for c in columns) + ' |' for row in rows]
    return '\n'.join(lines)
