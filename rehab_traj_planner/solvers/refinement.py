"""
Where a plan's knots are cut: limit junctions, l0 crossings, strained knots, costly hulls.

The local refinement of solvers.fast: after each solve, the segments where the
optimum is less smooth than a C4 spline with uniform knots resolves are cut
into LOCAL_SPLIT (and strained ones into ROUGH_SPLIT), and the problem is
re-solved on the new knots.
"""

import numpy as np
from rehab_traj_planner.solvers.spline import DEGREE, split

LOCAL_SPLIT = 4           # segments around limit junctions are cut in 4
ROUGHNESS = 0.05          # ... and in ROUGH_SPLIT where h^4 |jump of q^(5)| at a knot exceeds
ROUGH_SPLIT = 2           # ... this share of the reach's mean joint speed (rough)
STRAIN_ALONE = 250        # ... where the plan is re-solved anyway, or where one knot strains
#                           this many times more (the paper's reaches strain up to 165 times)
CROSSING_REFINE_MAX = 32  # ... and around l0 crossings if there are no more than this
HULL_SHARE = 1e-6         # ... and around rows whose convex hull holds J up by over this share
HULL_SLACK = 1e-3         # ... of the rows with less slack than this (at a loose solve a row
#                           about to bind has more than BINDING_SLACK, its multiplier decides)
REFINE_BINDING = 24       # ... and on the first pass a whole binding stretch of up to 24 segments
BINDING_SLACK = 1e-4      # a row with less slack than this binds (its junctions are refined)


def cuts(attempt, x, multipliers, value, around, *, stretch=False, crossings=False, depth=2,
         deepest=None, unrefined=None):
    """
    Return the segments to cut in LOCAL_SPLIT (a set, with ``around``) and in ROUGH_SPLIT.

    Where a muscle crosses l0 the optimum's third derivative jumps, and where a
    limit starts or stops binding the path's smoothness drops too; a C4 spline
    with uniform knots resolves these only at about h^2. Cut: the segments
    around each junction, with ``stretch`` a whole short binding stretch,
    around rows whose convex hull is costly (hull_costly; ``multipliers`` of
    the rows at x, None if unknown, and J = ``value``), and with ``crossings``
    around the crossings ('unbound': only if no limit binds). No segment is cut
    below 1 / LOCAL_SPLIT^depth of the one of the ``unrefined`` breaks it lies in
    (the largest segment if None), nor below 1 / LOCAL_SPLIT^deepest of the
    largest. Strained segments (rough) are halved only where the plan is re-solved
    anyway, or where a knot strains STRAIN_ALONE times more: a plan with no junction
    or crossing (the paper's normal-arm reaches) keeps its one solve.
    """
    path = attempt.path
    binding = attempt.limits.binding(x, path.segments, BINDING_SLACK)
    change = binding[1:] != binding[:-1]        # between segments k and k + 1
    junction = np.zeros(path.segments, dtype=bool)
    junction[1:] = change                       # the segments on both sides of each change
    junction[:-1] |= change
    whole = binding if (stretch and np.sum(binding) <= REFINE_BINDING) else False
    seg = np.concatenate((np.flatnonzero(junction | whole),
                          hull_costly(attempt, x, multipliers, value)))
    if crossings == 'unbound':
        # (A riding stretch held slack is no limit.)
        crossings = not any(np.any(part.slack(x) < BINDING_SLACK)
                            for part in attempt.limits.sets if part is not attempt.kinks)
    p = path.full(x)
    if crossings:
        crossing = attempt.cost.quadrature.crossings(p)[0]
        # A path that rides l = l0 crosses it often and gains little from it.
        if crossing.size <= CROSSING_REFINE_MAX:
            seg = np.concatenate((seg, crossing))
    seg = np.clip(np.concatenate((seg - 1, seg, seg + 1)), 0, path.segments - 1)
    coarse = path.h > 1.01 * unrefined_lengths(path, unrefined) / LOCAL_SPLIT ** depth
    if deepest is not None:
        # A reach at its speed bound has its end segments graded down to 1e-7 s, where
        # clipping a point onto the box moves its velocity by rad/s.
        coarse &= path.h > 1.01 * path.h.max() / LOCAL_SPLIT ** deepest
    if path.problem.boundary_acceleration == 'zero':
        # The torque ramps up over the end segments: cut, they would only shorten it
        # (J tends to the free ends' as they shrink; README, "Zero end accelerations").
        coarse &= ~ramps(path, unrefined)
    around = around | set(seg[coarse[seg]].tolist())
    strained, severe = rough(path, p)
    resolved = around or severe
    halved = sorted(set(strained[coarse[strained]].tolist()) - around) if resolved else []
    return around, halved


def refined_breaks(path, around, halved):
    """Return the breaks with the ``around`` segments cut in LOCAL_SPLIT, ``halved`` in two."""
    breaks = split(path.breaks, around, LOCAL_SPLIT)
    if halved:
        # The strained segments' indices on the new breaks, each cut in ROUGH_SPLIT.
        extra = np.zeros(path.segments, dtype=int)
        extra[list(around)] = LOCAL_SPLIT - 1
        moved = np.cumsum(extra) - extra + np.arange(path.segments)
        breaks = split(breaks, set(moved[halved].tolist()), ROUGH_SPLIT)
    return breaks


def unrefined_lengths(path, unrefined):
    """Return per segment the length of the segment of ``unrefined`` breaks it lies in, s."""
    if unrefined is None:
        return path.h.max()
    b = np.asarray(unrefined)
    return np.diff(b)[np.searchsorted(b, path.breaks[:-1], side='right') - 1] * path.tf


def hull_costly(attempt, x, multipliers, value):
    """
    Return the segments where a limit row's convex hull holds J up by over HULL_SHARE.

    Where the path touches a bound inside a stretch where another binds (the
    shoulder its range while the elbow rests on its own), no junction shows;
    the multiplier of the touching row times its hull gap (Limits.hull_costs)
    estimates what cutting the knots there would gain.
    """
    if multipliers is None:
        return np.empty(0, dtype=int)
    cost, seg = attempt.limits.hull_costs(x, multipliers, HULL_SLACK)
    return seg[cost > HULL_SHARE * abs(value)]


def ramps(path, unrefined):
    """Return per segment whether it lies in the first or last segment of ``unrefined`` breaks."""
    b = path.breaks if unrefined is None else unrefined
    starts = np.asarray(path.breaks[:-1])
    return (starts < b[1]) | (starts >= b[-2])


def rough(path, p):
    """
    Return the segments beside knots where the spline strains to follow the optimum.

    q^(5) is constant on each segment of a quintic spline; where it jumps at a
    knot, h^4 |jump| estimates the velocity error of the spline near it (what a
    finer knot vector adds there). Segments beside knots where that exceeds
    ROUGHNESS x the reach's mean joint speed are returned, and whether one
    exceeds STRAIN_ALONE times that. Cut in two where a plan is refined anyway,
    they bring plans over 1e-5 of their double resolution on sweep seeds 10, 11,
    21, 33 and 40 from 68 of 577 to 27 (cut in every plan: 22, but the paper's
    reaches then take two solves); cut where a knot strains 250 times more, two
    plans of unseen seeds (651 #113, 937 #68, 447 and 354 times, no junction and
    no crossing) come within 1e-5.
    """
    top = (path.coef[:, None, :, DEGREE] @ path.windows(p))[:, 0]   # x^5 coefficients
    fifth = 120.0 * top / path.h[:, None] ** DEGREE                  # rad/s^5, per segment
    h = np.minimum(path.h[1:], path.h[:-1])
    at_knot = np.max(h[:, None] ** 4 * np.abs(np.diff(fifth, axis=0)), axis=1)
    strain = np.zeros(path.segments)
    strain[1:] = at_knot
    strain[:-1] = np.maximum(strain[:-1], at_knot)
    speed = max(float(np.max(np.abs(p[-1] - p[0]))) / path.tf, 1e-3)
    return np.flatnonzero(strain > ROUGHNESS * speed), \
        bool(np.max(strain) > STRAIN_ALONE * ROUGHNESS * speed)
