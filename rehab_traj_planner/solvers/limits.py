"""
The limits of a reaching problem as inequality rows on the spline's free control points.

Each row touches neighbouring control points only, so the interior point's
Newton matrices stay banded. Linear rows hold the whole path by the convex-hull
property (range of motion, max_excursion, joint speed); the hand corridor is a
nonlinear row at check times, linearised at each step.
"""

import functools

import numpy as np
from rehab_traj_planner.model.kinematics import jacobian, line_offset, start_goal_line
from rehab_traj_planner.solvers.spline import BAND, LOCAL, velocity_scale, WIDTH

CORRIDOR_CHECKS = 8       # corridor check times per segment
SPEED_MARGIN = 1e-9       # relative: the speed rows stay this far below the limit (round-off)


class _Rows:
    """
    Inequality rows g(x) <= b on the free variables, each with a few neighbouring entries.

    ``cols`` (R, W) ascending and ``coefs`` (R, W) hold the Jacobian of g;
    padding entries have coefficient 0.
    """

    def __len__(self):
        return self.cols.shape[0]

    def linearize(self, x):
        """Refresh the Jacobian at x (linear rows keep theirs)."""

    def direction(self, dx):
        """Return G dx."""
        return np.sum(self.coefs * dx[self.cols], axis=1)

    def transpose(self, y):
        """Return G^T y."""
        return np.bincount(self.cols.ravel(), (self.coefs * y[:, None]).ravel(),
                           minlength=self.size)

    paired = False     # rows r + R are the negatives of rows r: one product serves both

    def add_weighted(self, band, sigma):
        """Add G^T diag(sigma) G to an upper band matrix in place."""
        if self.paired:
            half = len(self) // 2
            sigma = sigma[:half] + sigma[half:]
        if getattr(self, '_pattern', None) is None:
            # The columns never change: where each product lands, once.
            cols = self.cols[:sigma.size]
            a, b = np.triu_indices(cols.shape[1])
            repeat = (cols[:, a] == cols[:, b]) & (a != b)[None, :]
            flat = (BAND + cols[:, a] - cols[:, b]) * self.size + cols[:, b]
            self._pattern = (a, b, ~repeat, flat.ravel())
        a, b, once, flat = self._pattern
        rows = np.flatnonzero(sigma)
        if rows.size < sigma.size // 2:     # phase one weights the violated rows only
            values = self._products(a, b, once, rows) * sigma[rows, None]
            flat = flat.reshape(sigma.size, -1)[rows].ravel()
        else:
            values = self._products(a, b, once, slice(0, sigma.size)) * sigma[:, None]
        band += np.bincount(flat, values.ravel(), minlength=band.size).reshape(band.shape)

    def _products(self, a, b, once, rows=slice(None)):
        """Return the coefficient products G_ra G_rb of rows (a repeated column once)."""
        coefs = self.coefs[rows]
        return coefs[:, a] * coefs[:, b] * once[rows]


@functools.lru_cache(maxsize=64)
def _polygon_rows(breaks, fixed):
    """
    Return the position and (unit-duration) velocity control polygons as local rows.

    For each: cols (R, 6) and coefs (R, 6) on one joint's free control points,
    and ends (R, 2), the weights of the fixed start and goal points. Rows of
    fixed points only are constant (rest, or the end postures) and dropped.
    """
    count = len(breaks) - 1 + 5
    scale = velocity_scale(breaks, 1.0)
    i = np.arange(count)
    j = np.arange(count - 1)
    # (row, column, value) of P itself and of V_j = s_j (P_{j+1} - P_j).
    return [_local_rows(count, fixed, i, i, np.ones(count)),
            _local_rows(count, fixed, np.concatenate((j, j)), np.concatenate((j, j + 1)),
                        np.concatenate((-scale, scale)))]


def _local_rows(count, fixed, row, col, value):
    """Return cols, coefs (R, 6) and ends (R, 2) of the sparse rows given by their entries."""
    free = count - 2 * fixed
    local = col - fixed
    inside = (local >= 0) & (local < free) & (value != 0.0)
    keep = np.unique(row[inside])
    index = np.full(row.max() + 1, -1)
    index[keep] = np.arange(keep.size)
    first = np.full(keep.size, free)
    np.minimum.at(first, index[row[inside]], local[inside])
    first = np.minimum(first, max(free - WIDTH, 0))
    cols = np.minimum(first[:, None] + np.arange(WIDTH), free - 1)
    coefs = np.zeros((keep.size, WIDTH))
    r = index[row[inside]]
    coefs[r, local[inside] - first[r]] = value[inside]
    ends = np.zeros((keep.size, 2))
    mine = index[row] >= 0
    for side, where in enumerate((col < fixed, col >= count - fixed)):
        np.add.at(ends[:, side], index[row[where & mine]], value[where & mine])
    return cols, coefs, ends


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
        position, velocity = _polygon_rows(path.breaks, path.fixed)
        cols, coefs, bounds = [], [], []
        for j in range(2):
            speed = np.inf if vmax is None else vmax[j] * (1.0 - SPEED_MARGIN)
            ends = np.array([problem.start[j], problem.goal[j]])
            for (c, g, e), scale, low, high in ((position, 1.0, lower[j], upper[j]),
                                                (velocity, 1.0 / problem.duration, -speed,
                                                 speed)):
                const = scale * (e @ ends)
                for bound, sign in ((high, 1.0), (low, -1.0)):
                    if np.isfinite(bound):
                        cols.append(2 * c + j)
                        coefs.append(sign * scale * g)
                        bounds.append(sign * (bound - const))
        self.cols = np.concatenate(cols) if cols else np.zeros((0, WIDTH), dtype=int)
        self.coefs = np.concatenate(coefs) if cols else np.zeros((0, WIDTH))
        self.bounds = np.concatenate(bounds) if cols else np.zeros(0)
        # The segment a row's control points centre on (for refining where limits bind).
        self.segment = np.clip(self.cols[:, 0] // 2 + path.fixed, 0, path.segments - 1)
        # Box rows are simple bounds +-x_i <= b: one coefficient, +-1.
        nonzero = self.coefs != 0.0
        self.simple = (nonzero.sum(axis=1) == 1) & (np.abs(self.coefs).sum(axis=1) == 1.0)
        pick = np.argmax(nonzero, axis=1)
        rows = np.arange(len(self))
        self.simple_var = self.cols[rows, pick]
        self.simple_sign = self.coefs[rows, pick]

    def slack(self, x):
        """Return b - G x."""
        return self.bounds - np.sum(self.coefs * x[self.cols], axis=1)

    def _products(self, a, b, once, rows=slice(None)):
        if getattr(self, '_fixed_products', None) is None:
            self._fixed_products = super()._products(a, b, once)    # linear rows: constant
        return self._fixed_products[rows]


class CorridorLimits(_Rows):
    """
    |n . (hand - hand0)| <= r at check times: the hand within r of the start-goal line.

    Rows at CORRIDOR_CHECKS times per segment of the longest length (fewer on shorter
    ones, at least 2), linearised (Gauss-Newton) each step.
    """

    paired = True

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
        self.basis = path.basis(self.seg, x, 1)[0]                           # (c, 6)
        self._stacked = (self.basis.reshape(n, CORRIDOR_CHECKS, WIDTH)
                         if np.all(counts == CORRIDOR_CHECKS) else None)
        local = 2 * self.seg[:, None] + np.arange(LOCAL) - 2 * path.fixed
        self._inside = (local >= 0) & (local < self.size)
        self.cols = np.tile(np.clip(local, 0, self.size - 1), (2, 1))
        self.coefs = np.zeros(self.cols.shape)
        self.segment = np.tile(self.seg, 2)

    def _distance(self, x):
        p = self.path.full(x)
        q = (self.path.values(p, self.seg, [self.basis])[0] if self._stacked is None else
             self.path.values_everywhere(p, self._stacked, 1)[:, 0])
        problem = self.path.problem
        return q, line_offset(problem.arm, problem.start, problem.goal, q, self.line)

    def slack(self, x):
        """Return r - d and r + d at the check times."""
        _, d = self._distance(x)
        return np.concatenate((self.radius - d, self.radius + d))

    def linearize(self, x):
        """dd/dP_local = n^T J_hand(q) B."""
        q, _ = self._distance(x)
        grad = np.einsum('i,nij->nj', self.line[1], jacobian(self.path.problem.arm, q))
        local = (self.basis[:, :, None] * grad[:, None, :]).reshape(-1, LOCAL) * self._inside
        self.coefs = np.concatenate((local, -local))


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
        return [y[part] for part in self._slices]

    def slack(self, x):
        return np.concatenate([part.slack(x) for part in self.sets]) if self.sets \
            else np.zeros(0)

    @property
    def simple(self):
        """Return a bool per row: a simple bound +-x_i <= b."""
        return np.concatenate([getattr(part, 'simple', np.zeros(len(part), dtype=bool))
                               for part in self.sets]) if self.sets else np.zeros(0, dtype=bool)

    @property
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
            np.maximum.at(lower, var[sign < 0.0], -bound[sign < 0.0])
            np.minimum.at(upper, var[sign > 0.0], bound[sign > 0.0])
        return lower, upper

    def keep_inside(self, x, start, share):
        """
        Return x with each variable keeping ``share`` of the slack to its bounds it had at start.

        The fraction-to-the-boundary rule, per variable: along a Newton step,
        every control point may approach its bound, none may reach it.
        """
        lower, upper = self.bounds
        with np.errstate(invalid='ignore'):      # inf - inf where a bound is absent
            low = np.where(np.isfinite(lower), lower + share * (start - lower), -np.inf)
            high = np.where(np.isfinite(upper), upper - share * (upper - start), np.inf)
        return np.minimum(np.maximum(x, low), high)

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

    def linearize(self, x):
        for part in self.sets:
            part.linearize(x)

    def direction(self, dx):
        return np.concatenate([part.direction(dx) for part in self.sets])

    def transpose(self, y):
        return sum(part.transpose(v) for part, v in zip(self.sets, self._split(y)))

    def add_weighted(self, band, sigma):
        for part, v in zip(self.sets, self._split(sigma)):
            part.add_weighted(band, v)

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
