"""
Paths that ride l = l0: where they do, and the control points moved onto the slack side.

A tight muscle whose optimum stays just slack for seconds makes J kinked across
the path (eq. 12's force has a kink at l0), and Newton creeps there. On the
slack side J is smooth: solvers.fast holds such stretches there by the rows of
limits.KinkLimits. Muscle lengths are linear in q (eq. 10), l = j . q + d, so
at the control points they are j . P_i + d.
"""

import numpy as np
from rehab_traj_planner.solvers.spline import greville, WIDTH

RIDE_TOL = 3e-6           # m: control points this close to l0, in runs of at least
RIDE_RUN = 2 * WIDTH      # ... this many (two segments' worth), ride it
RIDE_INSIDE = 1e-7        # m: held points start this far onto the slack side


def riding_stretches(path, x):
    """
    Return (muscle, from, to) of the stretches where the path of x rides l = l0, in s.

    Runs of RIDE_RUN control points or more within RIDE_TOL of l0, less their first
    and last point (the path leaves l0 there), by the points' Greville abscissae;
    muscles numbered as the problem's enabled ones.
    """
    problem = path.problem
    if not problem.muscles_active:
        return ()
    muscles = problem.muscles
    stretch = muscles.lengths(path.full(x)) - muscles.l0                 # (points, K), m
    t = greville(path.breaks, path.tf)
    out = []
    for k in range(stretch.shape[1]):
        on = np.concatenate(([0], (np.abs(stretch[:, k]) < RIDE_TOL).astype(int), [0]))
        edges = np.flatnonzero(np.diff(on))
        for a, b in zip(edges[::2], edges[1::2]):      # the run of points a .. b - 1
            if b - a >= RIDE_RUN:
                out.append((k, float(t[a + 1]), float(t[b - 2])))
    return tuple(out)


def merged(stretches):
    """Return (muscle, from, to) stretches with the overlapping ones of a muscle joined."""
    out = []
    for k, a, b in sorted(stretches):
        if out and out[-1][0] == k and a <= out[-1][2]:
            out[-1] = (k, out[-1][1], max(b, out[-1][2]))
        else:
            out.append((k, a, b))
    return tuple(out)


def onto_slack_side(kinks, limits, x):
    """
    Return x with each point of the kink rows RIDE_INSIDE onto its slack side, else None.

    Moved along one joint, the first (elbow, then shoulder) that stays inside its
    bounds: a path riding l0 may press the other on a face of the box at once.
    None unless the result is strictly inside every one of ``limits``.
    """
    lower, upper = limits.bounds
    x = x.copy()
    slack = kinks.slack(x)
    for r in np.flatnonzero(slack < RIDE_INSIDE):
        need = RIDE_INSIDE - slack[r]                  # l falls by need: lever . dP = -need
        for col, lever in sorted(zip(kinks.cols[r], kinks.coefs[r]), reverse=True):
            if lever != 0.0 and lower[col] < x[col] - need / lever < upper[col]:
                x[col] -= need / lever
                break
    return x if limits.strict(x) else None
