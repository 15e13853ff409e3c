"""
The limits of a reaching problem as inequality rows on the spline's free control points.

Each row touches neighbouring control points only, so the interior point's
Newton matrices stay banded. Linear rows hold the whole path by the convex-hull
property (range of motion, max_excursion, joint speed); the hand corridor is a
nonlinear row at check times, linearised at each step.
"""

import functools
import types

import numpy as np
from rehab_traj_planner.model.kinematics import hand_mirror, start_goal_line
from rehab_traj_planner.solvers import _interior_kernel, _limits_kernel
from rehab_traj_planner.solvers.spline import DEGREE, greville, LOCAL, velocity_scale

CORRIDOR_CHECKS = 8       # corridor check times per segment
ROW_WIDTH = 2             # a linear row touches two neighbouring control points at most (V_j;
#                           _limits_kernel.linear_rows lays them out so)
SPEED_MARGIN = 1e-9       # relative: the speed rows stay this far below the limit (round-off)
_NO_GRADIENT = np.empty(0)
_APPLY, _TRANSPOSE, _GRAM = 0, 1, 2   # the modes of _limits_kernel.rows


class _Rows:
    """
    Inequality rows g(x) <= b on the free variables, each with a few neighbouring entries.

    ``cols`` (R, W) ascending (int64) and ``coefs`` (R, W) hold the Jacobian of g;
    padding entries have coefficient 0. The products are compiled (_limits_kernel.c).
    """

    def __len__(self):
        return self.cols.shape[0]

    def linearize(self, x):
        """Refresh the Jacobian at x (linear rows keep theirs)."""

    def direction(self, dx):
        """Return G dx."""
        out = np.empty(len(self))
        _limits_kernel.rows(_APPLY, self.cols, self.coefs, dx, out)
        return out

    def transpose(self, y):
        """Return G^T y."""
        out = np.zeros(self.size)
        _limits_kernel.rows(_TRANSPOSE, self.cols, self.coefs, y, out)
        return out

    def add_weighted(self, band, sigma):
        """Add G^T diag(sigma) G to an upper band matrix in place."""
        _limits_kernel.rows(_GRAM, self.cols, self.coefs, sigma, band)


@functools.lru_cache(maxsize=64)    # about 140 bytes per row
def _linear_rows(count, fixed, finite):
    """
    Return the structure of the linear rows of a path of ``count`` control points.

    Blocks of rows per (joint, position or velocity, upper or lower side), in that
    order, those ``finite`` flags: position rows are P_j itself, velocity rows
    V_j / s_j = P_{j+1} - P_j, on the free control points j (point), each on
    ROW_WIDTH consecutive free columns (interleaved 2 i + joint, the row's sign
    on its coefficients). The weights of fixed start and goal points on a row
    are its end weights (``ends``: rows, ``end_weights``, joint and point).
    ``bound`` indexes each row's bound in the order of ``finite``; ``speed``
    lists the velocity rows, to be scaled by s_j of their point (velocity_scale).
    The box rows are the simple bounds +-x_i <= b: ``simple``, with their
    variable and sign. Made by _limits_kernel.linear_rows: every refined knot
    vector has a new count.
    """
    free = count - 2 * fixed
    blocks = [k for k in range(8) if finite[k]] if free > 0 else []
    speed_blocks = sum((k >> 1) & 1 for k in blocks)
    rows = sum(free + ((k >> 1) & 1) for k in blocks)
    speeds, ends = speed_blocks * (free + 1), 2 * speed_blocks
    index = np.int64
    out = types.SimpleNamespace(
        cols=np.empty((rows, ROW_WIDTH), index), coefs=np.empty((rows, ROW_WIDTH)),
        bound=np.empty(rows, index), point=np.empty(rows, index),
        segment=np.empty(rows, index), simple=np.empty(rows, bool),
        simple_var=np.empty(rows, index), simple_sign=np.empty(rows),
        speed=np.empty(speeds, index), speed_point=np.empty(speeds, index),
        ends=np.empty(ends, index), end_weights=np.empty((ends, 2)),
        end_joint=np.empty(ends, index), end_point=np.empty(ends, index))
    _limits_kernel.linear_rows(count, fixed, bytes(bool(f) for f in finite), out.cols,
                               out.coefs, out.bound, out.point, out.segment, out.simple,
                               out.simple_var, out.simple_sign, out.speed, out.speed_point,
                               out.ends, out.end_weights, out.end_joint, out.end_point)
    out.sign = 1.0 - 2.0 * (out.bound & 1)
    return out


class LinearLimits(_Rows):
    """
    The box and speed limits as linear rows on the free control points.

    By the convex-hull property a path lies within the extremes of its control
    polygon, and its velocity within those of the velocity spline's. (The
    polygons after knot insertion would be closer to the curve, but their rows
    outnumber the variables where a path rests on a bound: degenerate for the
    interior point. Knots cut around the junctions serve instead.)
    """

    def __init__(self, path):
        problem = path.problem
        self.size = 2 * path.free
        lower, upper = box(problem)
        vmax = problem.max_joint_velocity
        speed = np.full(2, np.inf) if vmax is None else vmax * (1.0 - SPEED_MARGIN)
        # Bound per (joint, position or velocity, upper or lower side).
        bound = np.array([[[upper[j], lower[j]], [speed[j], -speed[j]]] for j in range(2)])
        rows = _linear_rows(path.count, path.fixed, tuple(np.isfinite(bound).ravel().tolist()))
        self.cols, self.segment = rows.cols, rows.segment
        self.group, self.point, self.sign = rows.bound, rows.point, rows.sign
        self.path = path
        self.simple, self.simple_var, self.simple_sign = rows.simple, rows.simple_var, \
            rows.simple_sign
        # Velocity rows: s_j of these knots, for a unit duration, then by 1 / duration.
        knot_scale = velocity_scale(path.breaks, 1.0)
        scale = 1.0 / problem.duration
        factor = np.ones(len(rows.cols))
        factor[rows.speed] = knot_scale[rows.speed_point] * scale
        self.coefs = rows.coefs * factor[:, None]
        bounds = bound.ravel()[rows.bound]
        self.limit = rows.sign * bounds        # each row's own limit, signed (hull_gaps)
        # Rows with a fixed start or goal point: its term moves to the bound.
        ends = np.stack((problem.start, problem.goal), axis=1)[rows.end_joint]      # (E, 2)
        bounds[rows.ends] -= scale * np.sum(
            rows.end_weights * knot_scale[rows.end_point][:, None] * ends, axis=1)
        self.bounds = rows.sign * bounds

    def slack(self, x):
        """Return b - G x."""
        return self.bounds - self.direction(x)

    def hull_gaps(self, x, rows, slack):
        """
        Return for these rows how far each one's control point lies beyond the path, and where.

        Position rows: sign (P_i - q(xi_i)) at the point's Greville abscissa xi_i;
        speed rows: sign (V_i - qd(xi_i)) at the velocity spline's. Where the path
        touches a limit, this is what the convex hull keeps it from. ``slack`` is
        self.slack(x); where: the segment of each xi_i.
        """
        path, group, i = self.path, self.group[rows], self.point[rows]
        speed, joint = ((group >> 1) & 1) == 1, group >> 2   # (joint, position or speed, side)
        place = greville(path.breaks, path.tf)[i]
        place[speed] = greville(path.breaks, path.tf, 1)[i[speed]]
        motion = path.piecewise(path.full(x), 2)(place)      # q, then qd, per joint
        curve = motion[np.arange(place.size), 2 * speed + joint]
        return self.limit[rows] - slack[rows] - self.sign[rows] * curve, path.locate(place)[0]


class CorridorLimits(_Rows):
    """
    |n . (hand - hand0)| <= r at check times: the hand within r of the start-goal line.

    Rows at CORRIDOR_CHECKS times per segment of the longest length (fewer on shorter
    ones, at least 2), linearised (Gauss-Newton) each step.
    """

    def __init__(self, path):
        problem = path.problem
        self.path, self.size = path, 2 * path.free
        self.radius = problem.hand_corridor
        self.line = start_goal_line(problem.arm, problem.start, problem.goal)   # origin, normal
        n = path.segments
        # As densely in time on cut segments as on the others: fewer per segment, 2 at least.
        counts = np.maximum(2, np.round(CORRIDOR_CHECKS * path.h / path.h.max())).astype(int)
        self.seg = np.repeat(np.arange(n), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        x = (np.arange(self.seg.size) - first + 0.5) / counts[self.seg]
        self.basis = np.ascontiguousarray(path.basis(self.seg, x, 1)[0])     # (c, 6)
        origin, normal = self.line
        self._line = np.array([*problem.arm.length, hand_mirror(problem.arm)[0], *origin,
                               *normal])
        local = 2 * self.seg[:, None] + np.arange(LOCAL) - 2 * path.fixed
        self.cols = np.tile(np.clip(local, 0, self.size - 1), (2, 1))
        self.coefs = np.zeros(self.cols.shape)
        self._gradient = np.zeros((self.seg.size, LOCAL))     # of the upper rows, at x
        self.segment = np.tile(self.seg, 2)

    def distance(self, x, gradient=_NO_GRADIENT):
        """Return the hand's signed distance from the start-goal line at the check times, m."""
        d = np.empty(self.seg.size)
        _limits_kernel.distances(self._line, self.path.full(x), self.seg, self.basis,
                                 self.path.fixed, self.size, d, gradient)
        return d

    def slack(self, x):
        """Return r - d and r + d at the check times."""
        d = self.distance(x)
        return np.concatenate((self.radius - d, self.radius + d))

    def linearize(self, x):
        """Set dd/dP_local = n^T J_hand(q) B (0 on fixed control points); return d."""
        d = self.distance(x, self._gradient)
        self.coefs = np.concatenate((self._gradient, -self._gradient))
        return d

    def add_weighted(self, band, sigma):
        """Add G^T diag(sigma) G to an upper band matrix in place (mirrored rows share G_r)."""
        half = len(self) // 2
        _limits_kernel.rows(_GRAM, self.cols[:half], self._gradient,
                            sigma[:half] + sigma[half:], band)


class KinkLimits(_Rows):
    """
    l_k(P_i) <= l0_k on chosen control points: muscle k slack there, the smooth side of eq. (12).

    Where the optimum rides l = l0 for seconds (a tight muscle just slack), J has a
    kink across the path and Newton creeps; on the slack side it is smooth. l is
    linear in q, so by the convex hull these rows keep each segment whose six
    points carry them slack: j_k . P_i <= l0_k - d_k. ``points`` are (muscle, point).
    """

    def __init__(self, path, levers, rest, points):
        self.size = 2 * path.free
        muscle, point = np.array(points, dtype=np.int64).reshape(-1, 2).T
        free = point - path.fixed
        self.cols = np.ascontiguousarray(np.stack((2 * free, 2 * free + 1), axis=1))
        self.coefs = np.ascontiguousarray(levers[muscle], dtype=float)
        self.bounds = rest[muscle].astype(float)
        self.segment = np.clip(point - DEGREE // 2 - 1, 0, path.segments - 1)

    def slack(self, x):
        """Return l0 - l at the rows' control points, m."""
        return self.bounds - self.direction(x)


class Limits:
    """All inequality rows of a problem, stacked: slack(x) = b - g(x) > 0 inside."""

    def __init__(self, sets):
        self.sets = [part for part in sets if len(part)]
        self.sizes = [len(part) for part in self.sets]
        ends = np.cumsum([0] + self.sizes)
        self._slices = [slice(a, b) for a, b in zip(ends[:-1], ends[1:])]

    def __len__(self):
        return sum(self.sizes)

    def _split(self, y):
        return [y] if len(self.sets) == 1 else [y[part] for part in self._slices]

    def _stacked(self, per_set):
        """Return the sets' row values as one array (the one set's own, without a copy)."""
        if len(per_set) == 1:
            return per_set[0]
        return np.concatenate(per_set) if per_set else np.zeros(0)

    def slack(self, x):
        return self._stacked([part.slack(x) for part in self.sets])

    @functools.cached_property
    def simple(self):
        """Return a bool per row: a simple bound +-x_i <= b."""
        return np.concatenate([getattr(part, 'simple', np.zeros(len(part), dtype=bool))
                               for part in self.sets]) if self.sets else np.zeros(0, dtype=bool)

    @functools.cached_property
    def curved(self):
        """Return a bool per row: nonlinear in x (its linearisation only predicts it)."""
        return np.concatenate([np.full(len(part), isinstance(part, CorridorLimits))
                               for part in self.sets]) if self.sets else np.zeros(0, dtype=bool)

    @functools.cached_property
    def bounds(self):
        """Return the lower and upper limit of each variable by its simple rows, +-inf if none."""
        size = self.sets[0].size if self.sets else 0
        lower, upper = np.full(size, -np.inf), np.full(size, np.inf)
        for part in self.sets:
            rows = getattr(part, 'simple', None)
            if rows is None or not np.any(rows):
                continue
            var, sign, bound = part.simple_var[rows], part.simple_sign[rows], part.bounds[rows]
            # A set bounds a variable once on each side at most.
            low, high = var[sign < 0.0], var[sign > 0.0]
            lower[low] = np.maximum(lower[low], -bound[sign < 0.0])
            upper[high] = np.minimum(upper[high], bound[sign > 0.0])
        return lower, upper

    def keep_inside(self, start, step, alpha, share):
        """
        Return start + alpha step with each variable keeping ``share`` of its slack at start.

        The fraction-to-the-boundary rule, per variable: along a Newton step,
        every control point may approach its bound, none may reach it.
        """
        out = np.empty(start.size)
        _interior_kernel.keep_inside(start, step, alpha, *self.bounds, share, out)
        return out

    def push_off(self, x, width):
        """
        Return x with every variable at least ``width`` inside its simple bounds.

        A variable whose bounds lie closer than 2 width goes to their middle.
        A cold interior-point start from the faces of the box would begin with
        huge multipliers there, and free those control points slowly.
        """
        lower, upper = self.bounds
        low, high = lower + width, upper - width
        narrow = low > high
        out = np.minimum(np.maximum(x, low), high)
        return np.where(narrow, 0.5 * (lower + upper), out)

    def strict(self, x):
        return all(np.all(part.slack(x) > 0.0) for part in self.sets)

    @functools.cached_property
    def _linear(self):
        """Return the one set when it is linear (its products fused, compiled), else None."""
        one = self.sets[0] if len(self.sets) == 1 else None
        return one if isinstance(one, LinearLimits) else None

    def barrier_terms(self, grad, s, lam, mu, like):
        """
        Return the interior point's Newton terms at slacks s and multipliers lam.

        sigma = lam / s, grad + G^T (mu / s) and G^T diag(sigma) G, a band shaped like ``like``.
        """
        linear = self._linear
        if linear is None:
            sigma, band = lam / s, np.zeros_like(like)
            self.add_weighted(band, sigma)
            return sigma, grad + self.transpose(mu / s), band
        sigma, barrier_grad, band = np.empty(s.size), np.empty(grad.size), np.empty_like(like)
        _limits_kernel.barrier(linear.cols, linear.coefs, s, lam, mu, grad, sigma,
                               barrier_grad, band)
        return sigma, barrier_grad, band

    def slack_barrier(self, x):
        """Return the slacks b - g(x) and their log barrier sum log s (nan outside)."""
        linear = self._linear
        if linear is None:
            s = self.slack(x)
            return s, _limits_kernel.log_barrier(s)
        s = np.empty(len(linear))
        return s, _limits_kernel.slack_barrier(linear.cols, linear.coefs, linear.bounds, x, s)

    def linearize(self, x):
        for part in self.sets:
            part.linearize(x)

    def direction(self, dx):
        if len(self.sets) == 1:
            return self.sets[0].direction(dx)
        return self._stacked([part.direction(dx) for part in self.sets])

    def transpose(self, y):
        parts = [part.transpose(v) for part, v in zip(self.sets, self._split(y))]
        total = parts[0] if parts else 0.0
        for more in parts[1:]:
            total = total + more
        return total

    def add_weighted(self, band, sigma):
        for part, v in zip(self.sets, self._split(sigma)):
            part.add_weighted(band, v)

    def hull_costs(self, x, multipliers, tol):
        """
        Return lambda times the hull gap of each linear row with slack below tol, and its segment.

        To first order, the product is the J the row's convex hull holds up
        (LinearLimits.hull_gaps); a row far from its bound has a multiplier of
        about mu / slack, negligible.
        """
        for part, rows in zip(self.sets, self._slices):
            if isinstance(part, LinearLimits):
                slack = part.slack(x)
                tight = np.flatnonzero(slack < tol)
                if tight.size == 0:
                    break
                gap, seg = part.hull_gaps(x, tight, slack)
                return multipliers[rows][tight] * np.maximum(gap, 0.0), seg
        return np.zeros(0), np.zeros(0, dtype=int)

    def binding(self, x, segments, tol=1e-6):
        """Return a bool per segment: some row there has slack below tol (it binds)."""
        out = np.zeros(segments, dtype=bool)
        for part in self.sets:
            out[part.segment[part.slack(x) < tol]] = True
        return out


def box(problem):
    """Return per-joint lower and upper bounds: the range of motion and the excursion limit."""
    lower, upper = problem.rom_lower.copy(), problem.rom_upper.copy()
    if problem.max_excursion > 0.0:
        lo = np.minimum(problem.start, problem.goal) - problem.max_excursion
        hi = np.maximum(problem.start, problem.goal) + problem.max_excursion
        lower, upper = np.maximum(lower, lo), np.minimum(upper, hi)
    return lower, upper
