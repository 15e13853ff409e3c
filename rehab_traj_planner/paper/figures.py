"""
The seed paper's figures (2, 5-8, 10), the static field and minimum jerk, from Results.

One figure goes beyond the paper: the slow-reach study (tight flexors at 1x,
2x and 4x Table 5's durations, with and without the excursion limit).
"""

import math
import textwrap

from matplotlib import colormaps
from matplotlib.figure import Figure
import numpy as np
from rehab_traj_planner.metrics import pearson_r, regression_slope
from rehab_traj_planner.model.dynamics import inverse_dynamics
from rehab_traj_planner.model.kinematics import elbow_position, forward_kinematics, hand_speed
from rehab_traj_planner.model.muscles import (muscle_lengths, MUSCLE_NAMES, PAPER_GEOMETRY,
                                              PAPER_WORKSPACE, passive_force)
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import PARTS, POSTURES
from rehab_traj_planner.paper.results import (ARM_LABELS, DETOUR_FACTORS, DETOUR_REACHES,
                                              PAPER_F0, PAPER_STATIC_FIELD_MAX, reach_name)

FIGURES = {
    'fig02': ('fig02_passive_force.png', 'Fig. 2 - passive muscle force against length'),
    'field': ('fig_static_field.png', 'Static field of the flexor-tightness arm'),
    'fig05': ('fig05_gradient_iterations.png', 'Fig. 5 - gradient iterations on S1-T1'),
    'fig06': ('fig06_hand_paths.png', 'Fig. 6 - the nine hand paths, parts A-C'),
    'fig07': ('fig07_speed_profiles.png', 'Fig. 7 - speed profiles'),
    'fig08': ('fig08_peak_time_vs_mean_speed.png', 'Fig. 8 - peak-speed time and mean speed'),
    'fig10': ('fig10_tightness_vs_normal.png', 'Fig. 10 - normal against flexor tightness'),
    'jerk': ('fig_min_jerk_vs_min_torque.png', 'Minimum jerk against minimum torque'),
    'detour': ('fig_slow_tightness_detours.png',
               'Beyond the paper: slow reaches with tight flexors, with and without the '
               'excursion limit'),
}
_COLORS = ('tab:blue', 'tab:orange', 'tab:green')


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


def figure_detours(results, out):
    """Joint angles and hand paths of the slow-reach study; a missing plan says why."""
    fig = Figure(figsize=(14, 8.6), layout='constrained')
    axes = fig.subplots(len(DETOUR_REACHES), 3, width_ratios=(1, 1, 1.15))
    levels = np.linspace(0.0, float(results.field['value'].max()), 25)
    rom = (FLEXOR_TIGHTNESS.rom_lower, FLEXOR_TIGHTNESS.rom_upper)
    limit = math.degrees(FLEXOR_TIGHTNESS.max_excursion)
    cs = None
    for row, (s, g) in zip(axes, DETOUR_REACHES):
        name = reach_name(s, g)
        q0, q1 = np.degrees(POSTURES[s]), np.degrees(POSTURES[g])
        cs = _field_axes(row[2], results, fig, levels)
        notes = []
        for color, factor in zip(_COLORS, DETOUR_FACTORS):
            for limited, ls in ((False, '-'), (True, '--')):
                case = results.detours[(name, factor, limited)]
                tag = f'{factor:g}x ({case.duration:.2f} s), ' + (
                    f'limit {limit:.0f} deg' if limited else 'no limit')
                if case.plan is None:
                    notes.append(f'{tag}: {case.note}')
                    continue
                plan = case.plan
                over = np.degrees(plan.detour.max_overshoot)
                for j in range(2):
                    row[j].plot(plan.t / plan.duration, np.degrees(plan.q[:, j]), ls,
                                color=color, label=f'{tag}: shoulder {over[0]:.0f}, elbow '
                                f'{over[1]:.0f} deg past')
                row[2].plot(plan.hand[:, 0], plan.hand[:, 1], ls, color=color, lw=1.5)
        for j, joint in enumerate(('shoulder', 'elbow')):
            ax = row[j]
            low, high = min(q0[j], q1[j]), max(q0[j], q1[j])
            ax.axhspan(low, high, color='0.9', zorder=0)
            for bound in (low - limit, high + limit):
                ax.axhline(bound, color='0.4', ls=':', lw=0.8)
            for bound in rom:
                ax.axhline(math.degrees(bound[j]), color='k', lw=0.8)
            ax.set_xlabel('normalised time $t / t_f$')
            ax.set_ylabel(f'{joint} angle (deg)')
            ax.set_title(f'{name}: {joint}', fontsize=9)
        row[1].legend(fontsize=6.5, loc='upper right')
        row[1].set_ylim(None, 175.0)
        row[0].set_ylim(-110.0, None)          # room below the range for the missing plans
        if notes:
            row[0].text(0.02, 0.02, '\n'.join(textwrap.fill(n, 75) for n in notes),
                        transform=row[0].transAxes, fontsize=6, va='bottom',
                        bbox={'facecolor': 'white', 'alpha': 0.85, 'edgecolor': '0.6'})
        _mark_postures(row[2], FLEXOR_TIGHTNESS.arm, (s, g))
        row[2].set_xlim(-0.65, 0.75)
        row[2].set_ylim(-0.28, 0.76)
        row[2].set_title(f'{name} hand paths: solid no limit, dashed {limit:.0f} deg limit',
                         fontsize=8)
    fig.colorbar(cs, ax=axes[:, 2], label='static field $|\\tau_{static}|$ (N m)', shrink=0.8)
    fig.suptitle('Beyond the paper: minimum torque with flexor tightness at 1x (blue), 2x '
                 "(orange) and 4x (green) Table 5's durations, solid without and dashed with "
                 f'the {limit:.0f} deg excursion limit\ngrey: start-goal interval; dotted: '
                 f'{limit:.0f} deg beyond it; black: range of motion', fontsize=10)
    return _save(fig, out, 'detour')


FIGURE_MAKERS = {
    'fig02': figure_passive_force, 'field': figure_static_field, 'fig05': figure_gradient,
    'fig06': figure_hand_paths, 'fig07': figure_speed_profiles, 'fig08': figure_peak_timing,
    'fig10': figure_tightness, 'jerk': figure_min_jerk, 'detour': figure_detours,
}
