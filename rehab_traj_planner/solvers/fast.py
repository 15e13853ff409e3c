"""
Millisecond minimum-torque solver: Newton over quintic B-spline joint paths.

The cost is J of eq. (22) with exact banded derivatives (solvers.torque_cost);
the limits are rows on the control points (solvers.limits: range of motion,
excursion and speed by the convex hull, the hand corridor at check times),
handled by Newton and a primal-dual interior point whose Newton systems stay
banded (solvers.interior). This module is the strategy: knots, initial
guesses, multi-start, local refinement, the corridor's phase one.
"""

import dataclasses
import functools
import math
import time

import numpy as np
from rehab_traj_planner.model.kinematics import line_offset, UnreachableError
from rehab_traj_planner.solvers import refinement
from rehab_traj_planner.solvers.interior import COLD_MU, DeadlineReached, Solver
from rehab_traj_planner.solvers.limits import box, CorridorLimits, KinkLimits, Limits, \
    LinearLimits
from rehab_traj_planner.solvers.problem import CORRIDOR_SLACK, JointSolution, \
    minimum_jerk_motion, minimum_jerk_profile, TIME_LIMIT_MESSAGE
from rehab_traj_planner.solvers.riding import merged, onto_slack_side, riding_stretches
from rehab_traj_planner.solvers.spline import BAND, fixed_points, greville, inserted, \
    interpolate, QuinticPath, split, uniform, velocity_scale, WIDTH
from rehab_traj_planner.solvers.torque_cost import TorqueCost

SEGMENT_TIME = 0.05       # s between knots
MIN_SEGMENTS = 16
MAX_SEGMENTS = 400
MULTISTART_DURATION = 1.5  # s; slower reaches with muscles try several initial guesses
COARSENING = 8            # ... ranked on a knot vector this many times coarser
CORRIDOR_COARSENING = 4   # ... or this many with a corridor, its rows' check times
COARSE_ITERATIONS = 30    # ... with at most this many iterations per phase each
BASIN = 0.02              # rad: a guess's run this close to an earlier one's end joins it
REFINE_PASSES = 2         # knots cut where the plan needs them (solvers.refinement),
#                           re-detected after each re-solve, this many times at most,
EXTRA_PASSES = 2          # ... then up to this many more, each a level deeper, while the
REFINE_CHANGE = 1e-4      # ... last pass moved J by over this share
GRADED_PASSES = 6         # ... or this many for a reach whose end segments are graded for its
#                           speed bound (the grading takes levels): with 4, 4 of the 221 such
#                           plans of sweep seeds 371-720 ended over 1e-5 of their double
#                           resolution (to 1.2e-3), with 5 one, with 6 none; with 2, seed 612
#                           #110 (0.19 s) 4.4e-3
LOCATE_TOL = 1e-7         # tolerance of the solves before the last refinement
END_GRADING = 12          # times the end segments may be cut for a reach near its speed bound
PARK_SHARE = 0.25         # share of the duration spent moving to and from the parking posture
STRAY_SAMPLES = 33        # corridor samples per segment checked after a solve
STRAY_PASSES = 2          # ... and re-solves with the segments where the hand strays cut
PHASE_ONE_MARGIN = 0.05   # phase one aims this share inside the corridor radius
PHASE_ONE_ITERATIONS = 60
PROJECT_ITERATIONS = 5    # ... when it pulls an interior-point step back into the corridor
WARM_MARGIN = 0.002       # ... there and for warm starts, this share inside the radius
WARM_MU = 1e-4            # initial barrier weight (relative) from a warm start
RIDE_ITERATIONS = 60      # a first fine solve this long is searched for muscles riding l0
RIDE_CONVERGED = 20       # ... and one that converged after this many iterations too,
RIDE_CROSSINGS = 16       # ... or whose path crosses l0 more often than this
JOINTS = ('shoulder', 'elbow')


class InfeasibleError(ValueError):
    """No path satisfies the problem's limits; the message names the binding limit."""


def default_segments(problem):
    """Return the knot count: one segment per SEGMENT_TIME, at least MIN_SEGMENTS."""
    return int(min(MAX_SEGMENTS, max(MIN_SEGMENTS, math.ceil(problem.duration / SEGMENT_TIME))))


def _joint_guess(path):
    """Joint-space minimum-jerk control points (eq. 21's profile at the Greville abscissae)."""
    problem = path.problem
    s = minimum_jerk_profile(greville(path.breaks, path.tf), problem.duration)[0]
    return path.free_of(problem.start + np.outer(s, problem.goal - problem.start))


def _cruise_guess(path):
    """Equal velocity control points between the fixed ones: the slowest peak speed."""
    problem = path.problem
    steps = _cruise_steps(path.breaks, path.tf, path.fixed)
    cum = np.concatenate(([0.0], np.cumsum(steps)))
    return path.free_of(problem.start + np.outer(cum / cum[-1], problem.goal - problem.start))


def _cruise_steps(breaks, duration, fixed):
    """
    Return P_{i+1} - P_i per unit velocity control point, 0 where V_i is fixed at rest.

    Of a path on these breaks with ``fixed`` control points at each end.
    """
    d = velocity_scale(breaks, duration)
    free = np.zeros(d.size, dtype=bool)
    free[fixed - 1:d.size + 1 - fixed] = True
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


def _first_inside(limits, path, x, shares):
    """Return the first of x moved off the faces by each share (None: as is) strictly inside."""
    for share in shares:
        trial = x if share is None else _off_the_faces(path, x, share)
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


def _speed_breaks(problem, segments):
    """
    Return breaks for a path within the speed limit, or raise InfeasibleError.

    A reach needs tf > |qf - q0| / vmax (the time-optimal bound); a spline at
    rest at both ends covers at most vmax (tf - lost), with lost ~ h/5 per end.
    Close to that bound the end segments are cut in refinement.LOCAL_SPLIT, up to
    END_GRADING times, where the path speeds up to its limit.
    """
    breaks = uniform(segments)
    vmax = problem.max_joint_velocity
    if vmax is None:
        return breaks
    need = np.abs(problem.goal - problem.start) / vmax
    j = int(np.argmax(need))
    if problem.duration <= need[j] * (1.0 + 1e-6):
        raise _too_fast(problem, j, f'above {need[j]:.3f} s')
    fixed = fixed_points(problem.boundary_acceleration == 'zero')
    for cuts in range(END_GRADING + 1):
        if cuts:
            breaks = split(breaks, {0, len(breaks) - 2}, refinement.LOCAL_SPLIT)
        capacity = np.sum(_cruise_steps(breaks, problem.duration, fixed))   # s per rad/s
        if np.all(need < capacity * (1.0 - 1e-6)):
            return breaks
    shortest = problem.duration - capacity + need[j]
    raise _too_fast(problem, j, f'about {shortest:.3f} s')


class _Attempt:
    """One resolution of a problem: path, cost, limits and its strictly feasible anchor."""

    def __init__(self, problem, breaks, riding=()):
        self.path = path = QuinticPath(problem, breaks, problem.boundary_acceleration == 'zero')
        self.cost = TorqueCost(path)
        sets = [LinearLimits(path)]
        if problem.hand_corridor > 0.0:
            sets.append(CorridorLimits(path))
        # (muscle, from, to) in s: stretches where the muscle is held slack (_riding)
        self.riding = riding
        self.kinks = None
        if riding:
            t = greville(path.breaks, path.tf)
            inner = np.arange(path.fixed, path.count - path.fixed)
            points = [(k, i) for k, a, b in riding
                      for i in inner[(t[inner] >= a) & (t[inner] <= b)]]
            if points:
                muscles = problem.muscles
                self.kinks = KinkLimits(path, muscles.jacobian, muscles.l0 - muscles.offset,
                                        points)
                sets.append(self.kinks)
        self.limits = Limits(sets)

    @functools.cached_property
    def stray_basis(self):
        """Return the position basis at STRAY_SAMPLES per segment, stacked by segment."""
        x = tuple(np.linspace(0.0, 1.0, STRAY_SAMPLES))
        return self.path.basis_everywhere(x, 1)[0].reshape(self.path.segments, -1, WIDTH)

    @functools.cached_property
    def plain(self):
        """Return the limits but the corridor (phase one keeps to them)."""
        return Limits([part for part in self.limits.sets if not isinstance(part, CorridorLimits)])

    @functools.cached_property
    def _warm_violation(self):
        return _CorridorViolation(self.path, WARM_MARGIN)

    def repair(self, x, iterations=PHASE_ONE_ITERATIONS):
        """Return x pulled back WARM_MARGIN into the corridor by phase one, else None."""
        if not self.plain.strict(x):
            return None
        return _phase_one(self, self._warm_violation, x, (None, 0.0), iterations)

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
            x = None if guess is None else _first_inside(self.limits, path, guess,
                                                         (None, 0.05, 0.01, 0.0))
            if x is not None:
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
                # With a corridor the hand guess is the anchor itself: its run only joined.
                if guess is not None and not np.array_equal(guess, self.anchor):
                    guess = _into_limits(self.limits, guess, self.anchor)
                    if guess is not None:
                        out.append(guess)
        return out


class _CorridorViolation:
    """
    Phase one for the corridor: sum over its check times of max(|d| - r', 0)^2.

    d is the hand's distance from the start-goal line, r' the corridor radius
    less a margin (PHASE_ONE_MARGIN); Gauss-Newton on the linearised distances (banded),
    plus a small ridge so that the Newton matrix stays positive definite.
    """

    def __init__(self, path, margin=PHASE_ONE_MARGIN):
        self.rows = CorridorLimits(path)
        self.radius = path.problem.hand_corridor * (1.0 - margin)
        self.checks = len(self.rows) // 2
        self.size = 2 * path.free

    @property
    def margin(self):
        """Return how far inside the corridor phase one aims, m."""
        return self.rows.radius - self.radius

    def worst(self, x):
        """Return how far inside the corridor the path is at its check times, m (< 0: out)."""
        return self.rows.radius - float(np.max(np.abs(self.rows.distance(x))))

    def __call__(self, x, order=2):
        d = self.rows.linearize(x) if order else self.rows.distance(x)
        excess = np.maximum(np.abs(d) - self.radius, 0.0)
        value = float(excess @ excess)
        if order == 0:
            return value, None, None, None
        zero = np.zeros(self.checks)     # the upper rows carry d's gradient
        grad = self.rows.transpose(np.concatenate((2.0 * excess * np.sign(d), zero)))
        hess = np.zeros((BAND + 1, self.size))
        self.rows.add_weighted(hess, np.concatenate((2.0 * (excess > 0.0), zero)))
        hess[BAND] += 1e-9 * max(float(np.max(hess[BAND])), 1.0)
        return value, grad, hess, lambda: hess


def _phase_one(attempt, violation, start, shares, iterations=PHASE_ONE_ITERATIONS):
    """
    Minimise a _CorridorViolation from start, within the box and speed rows.

    Done once inside by half of its margin; then moved off the bounds phase
    one may have pressed on by the first of ``shares`` that leaves it strictly
    inside every limit (see _first_inside), else None.
    """
    search = Solver(violation, attempt.plain, None, 1e-12, iterations)
    # Inside by half the margin (so inside the corridor) and strictly inside the rest.
    search.joined = lambda x: (violation.worst(x) >= 0.5 * violation.margin
                               and attempt.plain.strict(x))
    x, _, _, _ = search.solve(start)
    return _first_inside(attempt.limits, attempt.path, x, shares)


def _into_corridor(attempt):
    """
    Return a start strictly inside the corridor and the other limits, found by phase one.

    From the joint-space guesses; None when no guess gets inside. Inside by
    half of PHASE_ONE_MARGIN: a start warm starts can be pulled toward.
    """
    path = attempt.path
    plain = attempt.plain
    for make in (_joint_guess, _cruise_guess):
        start = _first_inside(plain, path, make(path), (0.05, 0.01, 0.0))
        if start is None:
            continue
        x = _phase_one(attempt, _CorridorViolation(path), start, (0.02, 0.01, 0.005, 0.0))
        if x is not None:
            return x
    return None


def _carried_over(attempt, x):
    """
    Return x, a solution carried over from other knots, strictly inside this attempt's limits.

    A motion that kept to the corridor at other check times can stray from it
    between them by micrometres: phase one from there, to WARM_MARGIN inside,
    before pulling it toward the anchor.
    """
    if attempt.limits.strict(x):
        return x
    if attempt.path.problem.hand_corridor > 0.0:
        start = attempt.repair(x)
        if start is not None:
            return start
    start = _into_limits(attempt.limits, x, attempt.anchor)
    return attempt.anchor if start is None else start


def _projection(attempt):
    """
    Return x -> x pulled back inside the corridor by phase one, for the interior point.

    None without a corridor. A step along the corridor's edge leaves it by
    its curvature; the interior point, cut to the linearised rows, crept there
    by 1-3 % of its step (see Solver.project).
    """
    if attempt.path.problem.hand_corridor <= 0.0:
        return None
    return functools.partial(attempt.repair, iterations=PROJECT_ITERATIONS)


def _warm_start(attempt, evaluate):
    """Return the control points of a motion on this attempt's knots, strictly inside."""
    path = attempt.path
    q = evaluate(greville(path.breaks, path.tf))[0]
    return _placed(attempt, interpolate(path.breaks, path.tf, q))


def _riding(attempt, x):
    """Return the stretches where the path of x rides l = l0 (riding.riding_stretches)."""
    return riding_stretches(attempt.path, x)


def _grow_riding(attempt, x):
    """Join the stretches where the solution x on an attempt's knots rides l0 to its held ones."""
    attempt.riding = merged(attempt.riding + _riding(attempt, x))


def _kinked(problem, breaks, riding, p):
    """
    Return an attempt on these knots and control points p placed strictly inside it.

    Where ``riding`` holds muscles slack (KinkLimits), p is moved onto the slack
    side; if that cannot be made strictly feasible, the attempt goes without them.
    """
    attempt = _Attempt(problem, breaks, riding)
    if attempt.kinks is not None:
        x = onto_slack_side(attempt.kinks, attempt.limits,
                            _off_the_faces(attempt.path, attempt.path.free_of(p), 0.0))
        if x is not None:
            return attempt, x
        attempt = _Attempt(problem, breaks)
    return attempt, _placed(attempt, p)


def _placed(attempt, p):
    """Return the free points of all control points p made for these knots, strictly inside."""
    # Points made from other knots may cross a bound the motion touches: clip first.
    return _carried_over(attempt, _off_the_faces(attempt.path, attempt.path.free_of(p), 0.0))


def _strays(attempt, x):
    """Return the segments where the hand leaves the corridor between its check times."""
    path, problem = attempt.path, attempt.path.problem
    if problem.hand_corridor <= 0.0:
        return np.empty(0, dtype=int)
    q = path.values_everywhere(path.full(x), attempt.stray_basis, 1)[:, 0]
    off = line_offset(problem.arm, problem.start, problem.goal, q)
    stray = np.abs(off).reshape(path.segments, -1).max(axis=1)
    return np.flatnonzero(stray > problem.hand_corridor + CORRIDOR_SLACK)


def _refine(attempt, x, solver, strays_only=False, **where):
    """
    Cut the plan's knots where it needs them (refinement.cuts, with ``where``); re-solve.

    The current spline is exactly representable on the new knots: knot
    insertion gives the warm start. Segments where the hand leaves the corridor
    between its check times are cut on every pass (only they with
    ``strays_only``), however fine they are.
    """
    path = attempt.path
    p = path.full(x)
    strays = _strays(attempt, x)
    around, halved = set(strays.tolist()), []
    if not strays_only:
        ours = solver.multiplied is attempt.limits
        around, halved = refinement.cuts(attempt, x, solver.multipliers if ours else None,
                                         solver.last[0], around, **where)
    if not around and not halved:
        return attempt, x, solver.last[0], True, 'converged'
    breaks = refinement.refined_breaks(path, around, halved)
    try:
        refined, start = _kinked(path.problem, breaks, attempt.riding,
                                 inserted(path.breaks, breaks, p))
    except InfeasibleError:
        # No strictly feasible start on the refined knots: the plan stays on these.
        return attempt, x, solver.last[0], True, 'converged'
    _use(solver, refined, WARM_MU)
    x, value, ok, message = solver.solve(start)
    if refined.riding:
        _grow_riding(refined, x)
    return refined, x, value, ok, message


def _use(solver, attempt, mu_start):
    """Point the solver at an attempt's cost and limits, from a barrier weight mu_start."""
    solver.cost, solver.limits, solver.mu_start = attempt.cost, attempt.limits, mu_start
    solver.project = _projection(attempt)


def solve_fast(problem, *, segments=None, max_iterations=800, tol=1e-8, deadline=None,
               initial=None):
    """
    Solve the minimum-torque reach to convergence in milliseconds.

    Slow reaches with muscles try several initial guesses (the joint-space and
    hand minimum-jerk paths, and a rest at the posture of least static torque)
    on a coarser knot vector, and refine the best. ``deadline`` is an absolute
    time.perf_counter() value checked between iterations; past it the result
    has converged=False and the message 'time limit reached'. ``initial``
    (a JointSolution of the same problem) replaces the initial guesses, e.g.
    to converge a plan at a finer resolution. ``max_iterations`` bounds each of
    its Newton and interior-point solves (a path pressed on its bounds for
    seconds can need 300, one creeping along the corridor's curved edge 650). Raises
    InfeasibleError when the limits admit no path.
    """
    if problem.cost != 'torque':
        raise ValueError(f"the fast solver optimises 'torque', not {problem.cost!r}")
    started = time.perf_counter()
    if segments is None:
        segments = default_segments(problem)
    breaks = _speed_breaks(problem, segments)
    graded = len(breaks) - 1 > segments
    several = (initial is None and problem.muscles_active
               and problem.duration >= MULTISTART_DURATION)
    coarsening = CORRIDOR_COARSENING if problem.hand_corridor > 0.0 else COARSENING
    ratio = min(coarsening, segments // MIN_SEGMENTS) if several and not graded else 1
    if ratio > 1:
        segments = ratio * math.ceil(segments / ratio)
        breaks = uniform(segments)
    fine = _Attempt(problem, breaks)
    solver = Solver(fine.cost, fine.limits, deadline, tol, max_iterations)
    # Along a Newton step into tight muscles' exponential range J can rise many times
    # faster than its model: the fine solves of reaches slow enough for the multi-start
    # interpolate their line searches' cuts. The multi-start's coarse runs and the
    # faster reaches, which have a single start, halve them: that keeps the basin each
    # start ends in (seed 241 #5, 1.19 s, ended 3.4e-2 higher when interpolating).
    solver.interpolating = problem.muscles_active and problem.duration >= MULTISTART_DURATION
    solver.project = _projection(fine)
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
            trial.project = _projection(coarse)
            best, found = None, []
            # A run that comes within BASIN of a solution found before will end there.
            trial.joined = lambda x: any(abs(x - y).max() < BASIN for y in found)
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
                if ratio > 1:     # the same spline with each segment cut in ratio
                    cut = split(coarse.path.breaks, range(coarse.path.segments), ratio)
                    p = inserted(coarse.path.breaks, cut, p)
                # Not a warm barrier: the coarse optimum can be far from the fine one.
                start = _carried_over(fine, fine.path.free_of(p))
        # Solves that only find where to refine stop at a looser tolerance.
        solver.tol = max(tol, LOCATE_TOL)
        solver.locating = solver.tol > tol
        begun = solver.iterations
        # Past RIDE_ITERATIONS, a solve whose path rides l = l0 stops to hold it slack.
        solver.joined = lambda x: (solver.iterations - begun >= RIDE_ITERATIONS
                                   and bool(_riding(fine, x)))
        x, value, ok, message = solver.solve(start)
        if not ok and message != 'joined' and start is not fine.anchor:
            # A path riding l = l0 makes J kinked along it, and Newton can creep there
            # for hundreds of steps: from a carried-over start, once more from the anchor.
            _use(solver, fine, COLD_MU)
            x, value, ok, message = solver.solve(fine.anchor)
        solver.joined = None
        # A solve that converged slowly may have crept along l0 too: its refined knots
        # would creep again, so its riding stretches are held as well if that costs no J.
        slow = ok and solver.iterations - begun >= RIDE_CONVERGED
        # So may one whose path crosses l0 often.
        crossed = ok and (fine.cost.quadrature.crossings(fine.path.full(x))[0].size
                          > RIDE_CROSSINGS)
        riding = _riding(fine, x) if message == 'joined' or slow or crossed else ()
        if riding:
            # Crept along l0: hold those stretches slack (smooth), here and on refined knots.
            held, inside = _kinked(problem, fine.path.breaks, riding, fine.path.full(x))
            if held.kinks is not None:
                _use(solver, held, WARM_MU)
                solved = solver.solve(inside)
                if solved[2] and (not ok or solved[1] <= value):
                    fine, (x, value, ok, message) = held, solved
                    # Found early, the stretches grow as the held solve converges.
                    _grow_riding(fine, x)
                else:
                    _use(solver, fine, WARM_MU)
        known, reached = x, solver.tol     # the latest solution on fine's knots, its tol
        # A reach near its limits resolves its junctions slowly: more passes while J moves,
        # its crossings cut again too (also where a limit binds: a goal on its bound does;
        # but where the corridor binds, not: its solves on more knots creep along the
        # corridor's edge, seed 25 #15 of the corridor sweep 147 -> 552 ms for 4e-9 of J).
        again = 'unbound' if problem.hand_corridor > 0.0 else True
        change, unrefined = math.inf, fine.path.breaks
        passes = REFINE_PASSES + (GRADED_PASSES if graded else EXTRA_PASSES)
        for k in range(passes):
            moving = change > REFINE_CHANGE * abs(value)
            if not ok or (k >= REFINE_PASSES and not moving):
                break
            if k == REFINE_PASSES - 1:
                solver.tol, solver.locating = tol, False
            before = fine
            fine, *solved = _refine(fine, x, solver, stretch=k == 0,
                                    crossings=True if k == 0 else moving and again,
                                    depth=max(REFINE_PASSES, k + 1), unrefined=unrefined,
                                    deepest=passes)
            if fine is before:
                break
            if not solved[2]:
                # The refined knots' solve failed (creeping, as above): finish on these.
                fine = before
                _use(solver, fine, WARM_MU)
                break
            change = abs(solved[1] - value)
            x, value, ok, message = solved
            known, reached = x, solver.tol
        if ok and reached > tol:
            solver.tol, solver.locating, solver.mu_start = tol, False, WARM_MU
            x, value, ok, message = solver.solve(x)
        for _ in range(STRAY_PASSES):
            if not ok:
                break
            before = fine
            fine, x, value, ok, message = _refine(fine, x, solver, strays_only=True)
            known = x
            if fine is before:
                break
    except DeadlineReached:
        x = known if known is not None else fine.anchor
        value, ok, message = math.nan, False, TIME_LIMIT_MESSAGE
    path = fine.path
    motion = path.piecewise(path.full(x))

    def evaluate(t):
        both = motion(np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, path.tf))
        return both[:, 0:2], both[:, 2:4], both[:, 4:6]

    return JointSolution(evaluate=evaluate, cost=value, iterations=solver.iterations,
                         converged=bool(ok and np.isfinite(value)), message=message,
                         history=solver.history, solve_time=time.perf_counter() - started)
