"""
Millisecond minimum-torque solver: Newton over quintic B-spline joint paths.

The arm is fully actuated, so tau follows from q, qd, qdd by inverse dynamics
(eq. 3), and J (eq. 22) is a function of the spline's control points
(solvers.spline). J is integrated by Gauss-Legendre quadrature on each
segment, split at the times where a muscle crosses l = l0, so the kink of
eq. (12) is integrated exactly; the exact Hessian carries the moving split
points' term. The limits are rows on the control points (solvers.limits:
range of motion, excursion and speed by the convex hull, the hand corridor at
check times), handled by Newton and a primal-dual interior point whose Newton
systems stay banded (solvers.interior).
"""

import dataclasses
import functools
import math
import time

import numpy as np
from rehab_traj_planner.model.dynamics import inverse_dynamics_curvature, \
    inverse_dynamics_partials
from rehab_traj_planner.model.kinematics import line_offset, UnreachableError
from rehab_traj_planner.model.muscles import passive_force
from rehab_traj_planner.solvers.interior import DeadlineReached, Solver
from rehab_traj_planner.solvers.limits import box, CorridorLimits, Limits, LinearLimits
from rehab_traj_planner.solvers.problem import CORRIDOR_SLACK, JointSolution, \
    minimum_jerk_motion, minimum_jerk_profile, TIME_LIMIT_MESSAGE
from rehab_traj_planner.solvers.spline import BAND, gauss, greville, interpolate, LOCAL, \
    QuinticPath, refinement, split, uniform, WIDTH, windows

SEGMENT_TIME = 0.05       # s between knots
MIN_SEGMENTS = 16
MAX_SEGMENTS = 400
NODES = 5                 # Gauss nodes per segment (or per piece); 4 would err by 1e-6 in J
CROSSING_SAMPLES = 9      # samples per segment that bracket the l = l0 crossings
MULTISTART_DURATION = 1.5  # s; slower reaches with muscles try several initial guesses
COARSENING = 4            # ... ranked on a knot vector this many times coarser
COARSE_ITERATIONS = 30    # ... with at most this many iterations per phase each
BASIN = 0.02              # rad: a guess's run this close to an earlier one's end joins it
LOCAL_SPLIT = 4           # segments around limit junctions are cut in 4
CROSSING_REFINE_DURATION = 1.0  # s; ... and once around l0 crossings from this duration on,
CROSSING_REFINE_MAX = 16  # ... if there are no more crossings than this
REFINE_PASSES = 2         # ... re-detected after each re-solve, this many times at most
LOCATE_TOL = 1e-7         # tolerance of the solves before the last refinement
BINDING_SLACK = 1e-4      # a row with less slack than this binds (its junctions are refined)
PARK_SHARE = 0.25         # share of the duration spent moving to and from the parking posture
STRAY_SAMPLES = 33        # corridor samples per segment checked after a solve
STRAY_PASSES = 2          # ... and re-solves with the segments where the hand strays cut
PHASE_ONE_MARGIN = 0.05   # phase one aims this share inside the corridor radius
PHASE_ONE_ITERATIONS = 60
WARM_MU = 1e-4            # initial barrier weight (relative) from a warm start
JOINTS = ('shoulder', 'elbow')


class InfeasibleError(ValueError):
    """No path satisfies the problem's limits; the message names the binding limit."""


def default_segments(problem):
    """Return the knot count: one segment per SEGMENT_TIME, at least MIN_SEGMENTS."""
    return int(min(MAX_SEGMENTS, max(MIN_SEGMENTS, math.ceil(problem.duration / SEGMENT_TIME))))


class _Band:
    """Scatter local (b, 12, 12) blocks and (b, 12) vectors into banded global form."""

    def __init__(self, size):
        self.size = size
        a, b = np.triu_indices(LOCAL)
        self._a, self._b = a, b
        self._row = (BAND + a - b) * size + b     # flat offset of (a, b) at segment 0

    def vector(self, seg, local):
        idx = 2 * seg[:, None] + np.arange(LOCAL)
        return np.bincount(idx.ravel(), local.ravel(), minlength=self.size)

    def matrix(self, seg, blocks):
        idx = self._row + 2 * seg[:, None]
        return np.bincount(idx.ravel(), blocks[:, self._a, self._b].ravel(),
                           minlength=(BAND + 1) * self.size).reshape(BAND + 1, self.size)


def _lift(basis):
    """Return L with z = (q1, q2, qd1, qd2, qdd1, qdd2) = L P_local: (n, 6, 12)."""
    b = np.stack(basis, axis=1)                                   # (n, 3 orders, 6 points)
    out = np.zeros((b.shape[0], 3, 2, WIDTH, 2))
    out[:, :, 0, :, 0] = b
    out[:, :, 1, :, 1] = b
    return out.reshape(-1, 6, LOCAL)


class _Blocks:
    """Quadrature nodes in blocks of NODES, one block per segment or per piece of one."""

    def __init__(self, seg, w, basis):
        self.seg = seg                                            # (b,)
        self.node_seg = np.repeat(seg, NODES)
        self.w = w                                                # (b * NODES,)
        self.basis = basis                                        # d^m B/dt^m at the nodes
        self.lift = _lift(basis)
        self.stacked = None    # set on the whole path: values by segment windows

    def values(self, path, p):
        """Return q, qd, qdd at the nodes."""
        if self.stacked is not None:
            z = path.values_everywhere(p, self.stacked, 3)
            return z[:, 0], z[:, 1], z[:, 2]
        return path.values(p, self.node_seg, self.basis)


_NO_CROSSINGS = (np.empty(0, dtype=int), np.empty(0), np.empty(0, dtype=int))


class _Nodes:
    """Quadrature of one path: Gauss nodes per segment, split at l = l0 crossings."""

    def __init__(self, path):
        self.path = path
        n = path.segments
        self.xg, self.wg = gauss(NODES)
        self.whole = _Blocks(np.arange(n), (path.h[:, None] * self.wg).ravel(),
                             path.basis_everywhere(tuple(self.xg)))
        self.whole.stacked = np.stack(self.whole.basis, axis=1).reshape(n, NODES * 3, WIDTH)
        self.active = path.problem.muscles_active
        if self.active:
            rows = path.problem.muscles.crossing_coefficients()              # (k, 3)
            self.lever_rows, self.offsets = rows[:, :2].T.copy(), rows[:, 2]
            xs = np.linspace(0.0, 1.0, CROSSING_SAMPLES)
            self.sample_powers = (xs[:, None] ** np.arange(WIDTH)).T.copy()  # (6, 9)

    def crossings(self, p):
        """Return (segment, local x, muscle) of every l = l0 crossing, sorted in time."""
        if not self.active:
            return _NO_CROSSINGS
        path = self.path
        # l - l0 is a spline too, with control values g; by the convex hull a segment
        # can cross only where its six values change sign.
        g = windows(p @ self.lever_rows + self.offsets)                  # (N, 6, k)
        seg, muscle = np.nonzero((g.min(axis=1) < 0.0) & (g.max(axis=1) > 0.0))
        if seg.size == 0:
            return _NO_CROSSINGS
        # On a segment, l(x) - l0 is a quintic in x; bracket at samples, Newton inside.
        coef = (g[seg, :, muscle][:, None, :] @ path.coef[seg])[:, 0]    # (s, 6 powers)
        value = coef @ self.sample_powers
        cand, i = np.nonzero(value[:, :-1] * value[:, 1:] < 0.0)
        if cand.size == 0:
            return _NO_CROSSINGS
        seg, muscle, coef = seg[cand], muscle[cand], coef[cand]
        ga, gb = value[cand, i], value[cand, i + 1]
        lo = i / (CROSSING_SAMPLES - 1.0)
        hi = (i + 1) / (CROSSING_SAMPLES - 1.0)
        root = lo - ga * (hi - lo) / (gb - ga)
        powers = np.arange(WIDTH)
        slope_coef = coef[:, 1:] * powers[1:]
        for _ in range(3):     # from the secant start, quadratic: 1e-2, 1e-4, 1e-8, 1e-16
            xp = root[:, None] ** powers
            value = (coef * xp).sum(axis=1)
            slope = (slope_coef * xp[:, :-1]).sum(axis=1)
            root = np.minimum(np.maximum(root - value / np.where(slope == 0.0, 1.0, slope), lo),
                              hi)
        order = np.lexsort((root, seg))
        return seg[order], root[order], muscle[order]

    def blocks(self, p, with_crossings):
        """
        Return the quadrature blocks for control points p, the crossings and their basis.

        A segment with a crossing is integrated by one block per piece between
        crossings; its whole-segment nodes stay, with weight 0. The basis at
        the crossings themselves (None when not ``with_crossings``) comes from
        the same evaluation as the pieces'.
        """
        cross = self.crossings(p)
        whole = self.whole
        if cross[0].size == 0:
            return [(whole, whole.w)], cross, None
        path = self.path
        # Pieces [previous crossing or 0, crossing] and [last crossing, 1] per segment.
        seg, x = cross[0], cross[1]                     # sorted by segment, then time
        change = seg[1:] != seg[:-1]
        first = np.concatenate(([True], change))
        last = np.concatenate((change, [True]))
        lo = np.concatenate((np.where(first, 0.0, np.concatenate(([0.0], x[:-1]))), x[last]))
        hi = np.concatenate((x, np.ones(int(last.sum()))))
        piece = np.concatenate((seg, seg[last]))
        keep = hi - lo >= 1e-12
        piece, lo, width = piece[keep], lo[keep], (hi - lo)[keep]
        node_seg = np.repeat(piece, NODES)
        node_x = (lo[:, None] + width[:, None] * self.xg).ravel()
        n = node_seg.size
        if with_crossings:
            node_seg, node_x = np.concatenate((node_seg, seg)), np.concatenate((node_x, x))
        basis = path.basis(node_seg, node_x, 3)
        pieces = _Blocks(piece, ((width * path.h[piece])[:, None] * self.wg).ravel(),
                         [b[:n] for b in basis])
        w = whole.w.copy()
        w.reshape(-1, NODES)[seg] = 0.0
        return [(whole, w), (pieces, pieces.w)], cross, \
            ([b[n:] for b in basis] if with_crossings else None)


def _crossing_blocks(muscles, kink, cross, position_basis, qd, tau):
    """
    Hessian blocks from the moving split points: dJ/dP jumps across each crossing.

    At a crossing of muscle m, d tau / dP jumps by k D_m^T (D_m B) with k = dF/dl
    at l0+ (eq. 12), and the crossing time moves by dt_s/dP = -(D_m B) / (dl/dt).
    ``kink`` holds dF/dl at l0+ per muscle; ``position_basis``, qd and tau are
    at the crossings.
    """
    muscle = cross[2]
    lever = muscles.jacobian[muscle]                              # (s, 2)
    dl_dt = (lever * qd).sum(axis=1)
    dl = (position_basis[:, :, None] * lever[:, None, :]).reshape(muscle.size, LOCAL)  # D_m B
    scale = 2.0 * kink[muscle] * (tau * lever).sum(axis=1) / np.abs(dl_dt)
    return scale[:, None, None] * dl[:, :, None] * dl[:, None, :]


def _project(lift, hz):
    """Return sum over each block's nodes of L^T Hz L: (b, 12, 12) from (n, 6, 6)."""
    t = (hz @ lift).reshape(-1, NODES * 6, LOCAL)
    return np.swapaxes(lift.reshape(-1, NODES * 6, LOCAL), 1, 2) @ t


class TorqueCost:
    """J = int tau^T tau dt (eq. 22) over a QuinticPath, with exact derivatives."""

    def __init__(self, path):
        self.path = path
        self.quadrature = _Nodes(path)
        self.band = _Band(2 * path.count)
        problem = path.problem
        self.arm, self.muscles = problem.arm, problem.muscles
        lo = 2 * path.fixed
        self.free = slice(lo, 2 * path.count - lo)
        if problem.muscles_active:
            mus = problem.muscles
            self.kink = passive_force(mus.l0, mus.l0, mus.f0, mus.k_sh)[1]   # dF/dl at l0+

    def __call__(self, x, order=2):
        """
        Return J and, for order 2, the gradient, the exact Hessian and Gauss-Newton (bands).

        Gauss-Newton is a callable, evaluated only if the Hessian is not positive definite.
        All nodes (and the crossings, at weight 0) go through eq. (3) in one batch.
        """
        path = self.path
        p = path.full(x)
        blocks, cross, cross_basis = self.quadrature.blocks(p, order > 0)
        values = [blk.values(path, p) for blk, _ in blocks]
        weights = [w for _, w in blocks]
        crossings = cross[0].size if order else 0
        if crossings:
            values.append(path.values(p, cross[0], cross_basis))
            weights.append(np.zeros(crossings))
        if len(values) > 1:
            q, qd, qdd = (np.concatenate(v) for v in zip(*values))
            w = np.concatenate(weights)
        else:
            (q, qd, qdd), w = values[0], weights[0]
        if order == 0:
            tau = self.path.problem.torque(q, qd, qdd)
            return float(np.vdot(w[:, None] * tau, tau)), None, None, None
        tau, dq, dqd, mass = inverse_dynamics_partials(self.arm, q, qd, qdd, self.muscles)
        wtau = w[:, None] * tau
        cost = float(np.vdot(wtau, tau))
        dz = np.concatenate((dq, dqd, mass), axis=2)                  # d tau / dz, (n, 2, 6)
        gz = 2.0 * (wtau[:, None, :] @ dz)[:, 0]                      # dJ/dz per node
        gnz = 2.0 * w[:, None, None] * (dz.transpose(0, 2, 1) @ dz)
        # Second-order term sum_i w tau_i d2 tau_i/dz2 of eq. (3).
        hz = gnz + 2.0 * inverse_dynamics_curvature(self.arm, q, qd, qdd, wtau, self.muscles)
        local, hblocks, ends = [], [], 0
        for blk, _ in blocks:
            part = slice(ends, ends + blk.w.size)
            ends += blk.w.size
            lift = blk.lift.reshape(-1, NODES * 6, LOCAL)
            local.append((lift.transpose(0, 2, 1) @ gz[part].reshape(-1, NODES * 6, 1))[:, :, 0])
            hblocks.append(_project(blk.lift, hz[part]))
        seg = blocks[0][0].seg if len(blocks) == 1 else \
            np.concatenate([blk.seg for blk, _ in blocks])
        grad = self.band.vector(seg, local[0] if len(local) == 1 else np.concatenate(local))
        hseg = [seg]
        if crossings:
            hseg.append(cross[0])
            hblocks.append(_crossing_blocks(self.muscles, self.kink, cross, cross_basis[0],
                                            qd[-crossings:], tau[-crossings:]))
        hess = self.band.matrix(np.concatenate(hseg) if crossings else seg,
                                np.concatenate(hblocks) if len(hblocks) > 1 else hblocks[0])

        def gauss_newton():
            gn, ends = [], 0
            for blk, _ in blocks:
                gn.append(_project(blk.lift, gnz[ends:ends + blk.w.size]))
                ends += blk.w.size
            return self.band.matrix(seg, np.concatenate(gn))[:, self.free]
        return cost, grad[self.free], hess[:, self.free], gauss_newton


def _joint_guess(path):
    """Joint-space minimum-jerk control points (eq. 21's profile at the Greville abscissae)."""
    problem = path.problem
    s = minimum_jerk_profile(greville(path.breaks, path.tf), problem.duration)[0]
    return path.free_of(problem.start + np.outer(s, problem.goal - problem.start))


def _cruise_guess(path):
    """Equal velocity control points between the fixed ones: the slowest peak speed."""
    problem = path.problem
    steps = _cruise_steps(path)
    cum = np.concatenate(([0.0], np.cumsum(steps)))
    return path.free_of(problem.start + np.outer(cum / cum[-1], problem.goal - problem.start))


def _cruise_steps(path):
    """Return P_{i+1} - P_i per unit velocity control point, 0 where V_i is fixed at rest."""
    d = path.velocity_scale()
    free = np.zeros(d.size, dtype=bool)
    free[path.fixed - 1:path.count - path.fixed] = True
    return np.where(free, 1.0 / d, 0.0)


def _hand_guess(path):
    """Control points on the minimum-jerk hand path (eq. 21); None off the workspace."""
    try:
        q = minimum_jerk_motion(path.problem, greville(path.breaks, path.tf),
                                with_torque=False)[0]
    except UnreachableError:
        return None
    return path.free_of(q)


def _uncorridored_guess(path):
    """Control points of the optimum without the corridor, when it leaves the corridor room."""
    try:
        free = solve_fast(dataclasses.replace(path.problem, hand_corridor=0.0))
    except InfeasibleError:
        return None
    if not free.converged:
        return None
    return path.free_of(free.evaluate(greville(path.breaks, path.tf))[0])


def _park_guess(path):
    """Move to the posture of least static torque inside the box, rest there, move on."""
    problem = path.problem
    lower, upper = box(problem)
    lower = np.where(np.isfinite(lower), lower, np.minimum(problem.start, problem.goal) - 1.0)
    upper = np.where(np.isfinite(upper), upper, np.maximum(problem.start, problem.goal) + 1.0)
    grid = np.stack(np.meshgrid(np.linspace(lower[0], upper[0], 15),
                                np.linspace(lower[1], upper[1], 15), indexing='ij'), -1)
    field = problem.muscles.static_field(grid.reshape(-1, 2))
    park = grid.reshape(-1, 2)[np.argmin(field)]
    tt = greville(path.breaks)
    a = minimum_jerk_profile(tt, PARK_SHARE)[0]
    b = minimum_jerk_profile(tt - (1.0 - PARK_SHARE), PARK_SHARE)[0]
    return path.free_of(problem.start + np.outer(a, park - problem.start)
                        + np.outer(b, problem.goal - park))


def _into_limits(limits, x, anchor):
    """Pull x toward a strictly feasible anchor until it is strictly feasible, else None."""
    for theta in (1.0, 1.0 - 1e-6, 0.999, 0.99, 0.9, 0.75, 0.5, 0.25, 0.1):
        trial = anchor + theta * (x - anchor)
        if limits.strict(trial):
            return trial
    return None


def _off_the_faces(path, x, share):
    """
    Return x with its free control points moved inside the box.

    share > 0 blends them that far toward the box centre (a start the barrier
    can move from), share 0 only clips them a hair inside.
    """
    lower, upper = box(path.problem)
    finite = np.isfinite(lower) & np.isfinite(upper)
    width = np.where(finite, upper - lower, 1.0)
    centre = np.where(finite, 0.5 * (np.where(finite, lower, 0.0) + np.where(finite, upper, 0.0)),
                      0.0)
    p = path.full(x)
    inner = slice(path.fixed, path.count - path.fixed)
    if share > 0.0:
        p[inner] += np.where(finite, share * (centre - p[inner]), 0.0)
    p[inner] = np.clip(p[inner], lower + 1e-6 * width, upper - 1e-6 * width)
    return path.free_of(p)


def _too_fast(problem, j, bound):
    vmax = problem.max_joint_velocity
    return InfeasibleError(
        f'the {JOINTS[j]} cannot move {math.degrees(abs(problem.goal[j] - problem.start[j])):.1f}'
        f' deg in {problem.duration:g} s within its speed limit {math.degrees(vmax[j]):.0f} '
        f'deg/s: the shortest feasible duration is {bound}')


def _speed_segments(problem, segments):
    """
    Return enough segments for a path within the speed limit, or raise InfeasibleError.

    A reach needs tf > |qf - q0| / vmax (the time-optimal bound); a spline at
    rest at both ends covers at most vmax (tf - lost) with lost ~ h/5 per end.
    """
    vmax = problem.max_joint_velocity
    if vmax is None:
        return segments
    need = np.abs(problem.goal - problem.start) / vmax
    j = int(np.argmax(need))
    if problem.duration <= need[j] * (1.0 + 1e-6):
        raise _too_fast(problem, j, f'above {need[j]:.3f} s')
    zero = problem.boundary_acceleration == 'zero'
    while True:
        path = QuinticPath(problem, uniform(segments), zero)
        capacity = np.sum(_cruise_steps(path))                  # s: reach per unit speed
        if np.all(need < capacity * (1.0 - 1e-6)) or segments >= MAX_SEGMENTS:
            break
        segments = min(MAX_SEGMENTS, 2 * segments)
    if not np.all(need < capacity * (1.0 - 1e-6)):
        shortest = problem.duration - capacity + need[j]
        raise _too_fast(problem, j, f'about {shortest:.3f} s')
    return segments


class _Attempt:
    """One resolution of a problem: path, cost, limits and its strictly feasible anchor."""

    def __init__(self, problem, breaks):
        self.path = path = QuinticPath(problem, breaks, problem.boundary_acceleration == 'zero')
        self.cost = TorqueCost(path)
        sets = [LinearLimits(path)]
        if problem.hand_corridor > 0.0:
            sets.append(CorridorLimits(path))
        self.limits = Limits(sets)

    @functools.cached_property
    def stray_basis(self):
        """Return the position basis at STRAY_SAMPLES per segment, stacked by segment."""
        x = tuple(np.linspace(0.0, 1.0, STRAY_SAMPLES))
        return self.path.basis_everywhere(x, 1)[0].reshape(self.path.segments, -1, WIDTH)

    @functools.cached_property
    def anchor(self):
        """
        Return a strictly feasible start, made when first asked for (a warm start may not).

        Raises InfeasibleError, naming the limits, when no guess fits.
        """
        path, problem = self.path, self.path.problem
        # Tried in order and made only when needed: the last one is a whole solve.
        makers = [_joint_guess, _cruise_guess]
        if problem.hand_corridor > 0.0:
            makers = [_hand_guess] + makers + [_uncorridored_guess]
        for make in makers:
            guess = make(path)
            if guess is not None:
                for share in (None, 0.05, 0.01, 0.0):
                    x = guess if share is None else _off_the_faces(path, guess, share)
                    if self.limits.strict(x):
                        return x
        if problem.hand_corridor > 0.0:
            x = _into_corridor(self)
            if x is not None:
                return x
        why = ('the hand corridor: its straight line leaves the workspace or the range of '
               'motion, and no path found by the joint-space guesses, the optimum without '
               'the corridor or a search for the least corridor violation keeps to it'
               if problem.hand_corridor > 0.0 else
               'the range of motion, excursion and speed limits')
        raise InfeasibleError(f'no path found within {why}')

    def guesses(self, several):
        """Return the strictly feasible initial guesses: the anchor, then the others."""
        out = [self.anchor]
        if several:
            for guess in (_hand_guess(self.path), _park_guess(self.path)):
                if guess is not None:
                    guess = _into_limits(self.limits, guess, self.anchor)
                    if guess is not None:
                        out.append(guess)
        return out


class _CorridorViolation:
    """
    Phase one for the corridor: sum over its check times of max(|d| - r', 0)^2.

    d is the hand's distance from the start-goal line, r' the corridor radius
    less PHASE_ONE_MARGIN; Gauss-Newton on the linearised distances (banded),
    plus a small ridge so that the Newton matrix stays positive definite.
    """

    def __init__(self, path):
        self.rows = CorridorLimits(path)
        self.radius = path.problem.hand_corridor * (1.0 - PHASE_ONE_MARGIN)
        self.checks = len(self.rows) // 2
        self.size = 2 * path.free

    @property
    def margin(self):
        """Return how far inside the corridor phase one aims, m."""
        return self.rows.radius - self.radius

    def worst(self, x):
        """Return how far inside the corridor the path is at its check times, m (< 0: out)."""
        return self.rows.radius - float(np.max(np.abs(self.rows._distance(x)[1])))

    def __call__(self, x, order=2):
        _, d = self.rows._distance(x)
        excess = np.maximum(np.abs(d) - self.radius, 0.0)
        value = float(excess @ excess)
        if order == 0:
            return value, None, None, None
        self.rows.linearize(x)
        c = self.checks
        grad = np.bincount(self.rows.cols[:c].ravel(),
                           (self.rows.coefs[:c] * (2.0 * excess * np.sign(d))[:, None]).ravel(),
                           minlength=self.size)
        hess = np.zeros((BAND + 1, self.size))
        self.rows.add_weighted(hess, np.concatenate((2.0 * (excess > 0.0), np.zeros(c))))
        hess[BAND] += 1e-9 * max(float(np.max(hess[BAND])), 1.0)
        return value, grad, hess, lambda: hess


def _into_corridor(attempt):
    """
    Return a start strictly inside the corridor and the other limits, found by phase one.

    From the joint-space guesses, minimise the corridor violation within the
    box and speed rows; None when no guess gets inside.
    """
    path = attempt.path
    plain = Limits([part for part in attempt.limits.sets
                    if not isinstance(part, CorridorLimits)])
    for make in (_joint_guess, _cruise_guess):
        start = next((x for x in (_off_the_faces(path, make(path), share)
                                  for share in (0.05, 0.01, 0.0)) if plain.strict(x)), None)
        if start is None:
            continue
        violation = _CorridorViolation(path)
        search = Solver(violation, plain, None, 1e-12, PHASE_ONE_ITERATIONS)
        # Done once inside by half the margin: a start warm starts can be pulled toward.
        search.joined = lambda x: (violation.worst(x) >= 0.5 * violation.margin
                                   and attempt.limits.strict(x))
        x, _, _, _ = search.solve(start)
        # Off the bounds phase one may have pressed on, while still inside the corridor.
        for share in (0.02, 0.01, 0.005, 0.0):
            trial = _off_the_faces(path, x, share)
            if attempt.limits.strict(trial):
                return trial
    return None


def _warm_start(attempt, evaluate):
    """Return the control points of a motion on this attempt's knots, strictly inside."""
    path = attempt.path
    q = evaluate(greville(path.breaks, path.tf))[0]
    # Interpolation on other knots may cross a bound the motion touches: clip first.
    x = _off_the_faces(path, path.free_of(interpolate(path.breaks, path.tf, q)), 0.0)
    if attempt.limits.strict(x):
        return x
    start = _into_limits(attempt.limits, x, attempt.anchor)
    return attempt.anchor if start is None else start


def _strays(attempt, x):
    """Return the segments where the hand leaves the corridor between its check times."""
    path, problem = attempt.path, attempt.path.problem
    if problem.hand_corridor <= 0.0:
        return np.empty(0, dtype=int)
    q = path.values_everywhere(path.full(x), attempt.stray_basis, 1)[:, 0]
    off = line_offset(problem.arm, problem.start, problem.goal, q)
    out = np.abs(off).reshape(path.segments, -1).max(axis=1) > (problem.hand_corridor
                                                                 + CORRIDOR_SLACK)
    return np.flatnonzero(out)


def _refine(attempt, x, solver, first, strays_only=False):
    """
    Cut the segments around l = l0 crossings and limit junctions into LOCAL_SPLIT; re-solve.

    Where a muscle crosses l0 the optimum's third derivative jumps, and where a
    limit starts or stops binding the path's smoothness drops too; a C4 spline
    with uniform knots resolves these only at about h^2. The current spline is
    exactly representable on the new knots (a warm start). Crossings count on
    the ``first`` pass only. Segments where the hand leaves the corridor
    between its check times are cut on every pass (only they with
    ``strays_only``), however fine they are already.
    """
    path = attempt.path
    p = path.full(x)
    strays = _strays(attempt, x)
    seg = np.empty(0, dtype=int)
    if not strays_only:
        binding = attempt.limits.binding(x, path.segments, BINDING_SLACK)
        junction = binding != np.roll(binding, 1)
        junction[0] = False
        junction |= np.roll(junction, -1)
        seg = np.flatnonzero(junction)
        crossing = attempt.cost.quadrature.crossings(p)[0] if first else np.empty(0, dtype=int)
        # Faster reaches meet 1e-5 without; a path that rides l = l0 gains little from it.
        if path.tf >= CROSSING_REFINE_DURATION and crossing.size <= CROSSING_REFINE_MAX:
            seg = np.concatenate((seg, crossing))
        seg = np.clip(np.concatenate((seg - 1, seg, seg + 1)), 0, path.segments - 1)
        coarse = path.h > 1.01 * path.h.max() / LOCAL_SPLIT ** REFINE_PASSES
        seg = seg[coarse[seg]]
    around = set(seg.tolist()) | set(strays.tolist())
    if not around:
        return attempt, x, solver.last[0], True, 'converged'
    refined = _Attempt(path.problem, split(path.breaks, around, LOCAL_SPLIT))
    start = _warm_start(refined, lambda t: path.evaluate(p, t, 1))
    solver.cost, solver.limits, solver.mu_start = refined.cost, refined.limits, WARM_MU
    x, value, ok, message = solver.solve(start)
    return refined, x, value, ok, message


def solve_fast(problem, *, segments=None, max_iterations=100, tol=1e-10, deadline=None,
               initial=None):
    """
    Solve the minimum-torque reach to convergence in milliseconds.

    Slow reaches with muscles try several initial guesses (the joint-space and
    hand minimum-jerk paths, and a rest at the posture of least static torque)
    on a coarser knot vector, and refine the best. ``deadline`` is an absolute
    time.perf_counter() value checked between iterations; past it the result
    has converged=False and the message 'time limit reached'. ``initial``
    (a JointSolution of the same problem) replaces the initial guesses, e.g.
    to converge a plan at a finer resolution. Raises InfeasibleError when the
    limits admit no path.
    """
    if problem.cost != 'torque':
        raise ValueError(f"the fast solver optimises 'torque', not {problem.cost!r}")
    started = time.perf_counter()
    if segments is None:
        segments = default_segments(problem)
    segments = _speed_segments(problem, segments)
    several = (initial is None and problem.muscles_active
               and problem.duration >= MULTISTART_DURATION)
    ratio = min(COARSENING, segments // MIN_SEGMENTS) if several else 1
    if ratio > 1:
        segments = ratio * math.ceil(segments / ratio)
    fine = _Attempt(problem, uniform(segments))
    solver = Solver(fine.cost, fine.limits, deadline, tol, max_iterations)
    known = None
    try:
        start = fine.anchor
        if initial is not None:
            start = _warm_start(fine, initial.evaluate)
            solver.mu_start = WARM_MU
        if several:
            # Rank the guesses on a coarser nested knot vector, refine the best exactly.
            coarse = _Attempt(problem, uniform(segments // ratio)) if ratio > 1 else fine
            trial = Solver(coarse.cost, coarse.limits, deadline, tol, COARSE_ITERATIONS)
            best, found = None, []
            # A run that comes within BASIN of a solution found before will end there.
            trial.joined = lambda x: any(np.max(np.abs(x - y)) < BASIN for y in found)
            for guess in coarse.guesses(True):
                x, value, _, message = trial.solve(guess)
                if message == 'joined':
                    continue
                found.append(x)
                if np.isfinite(value) and (best is None or value < best[1]):
                    best = (x, value)
            solver.iterations, solver.history = trial.iterations, trial.history
            if best is not None:
                p = coarse.path.full(best[0])
                if ratio > 1:
                    p = refinement(coarse.path.breaks, ratio) @ p
                start = _into_limits(fine.limits, fine.path.free_of(p), fine.anchor)
                # Not a warm barrier: the coarse optimum can be far from the fine one.
                start = fine.anchor if start is None else start
        # Solves that only find where to refine stop at a looser tolerance.
        solver.tol = max(tol, LOCATE_TOL)
        x, value, ok, message = solver.solve(start)
        known = x                      # the latest solution on fine's knots
        for k in range(REFINE_PASSES):
            if not ok:
                break
            if k == REFINE_PASSES - 1:
                solver.tol = tol
            before = fine
            fine, x, value, ok, message = _refine(fine, x, solver, k == 0)
            known = x
            if fine is before:
                break
        if ok and solver.tol > tol:
            solver.tol, solver.mu_start = tol, WARM_MU
            x, value, ok, message = solver.solve(x)
        for _ in range(STRAY_PASSES):
            if not ok:
                break
            before = fine
            fine, x, value, ok, message = _refine(fine, x, solver, False, strays_only=True)
            known = x
            if fine is before:
                break
    except DeadlineReached:
        x = known if known is not None else fine.anchor
        value, ok, message = math.nan, False, TIME_LIMIT_MESSAGE
    p = fine.path.full(x)
    packed = fine.path.packed(p)

    def evaluate(t):
        return fine.path.evaluate(p, np.asarray(t, dtype=float), packed=packed)

    return JointSolution(evaluate=evaluate, cost=value, iterations=solver.iterations,
                         converged=bool(ok and np.isfinite(value)), message=message,
                         history=solver.history, solve_time=time.perf_counter() - started)
