"""
Newton while no limit binds, then a primal-dual interior point on the limits (banded).

Minimises a cost (J, gradient, banded Hessian, Gauss-Newton on demand) over
rows g(x) <= b from solvers.limits; a deadline is checked between iterations.
"""

import math
import time

import numpy as np
from rehab_traj_planner.solvers import _interior_kernel
from rehab_traj_planner.solvers.spline import BAND


JAMMED = 0.1        # an interior-point step this short re-centres the barrier,
JAM_LIMIT = 100     # ... unless so many in a row were (no corridor): the barrier falls
JAM_REUSE = 3       # after this many short steps in a row (no corridor) a line search starts at
JAM_GROWTH = 4.0    # ... this times the last step, not at 1 (Newton creeping along a kink
#                     of J, a path riding l = l0, had its steps cut 10-14 times each)
NOISE_FLOOR = 1e-6  # a line search stuck with a predicted decrease below this share of J
#                     is at the quadrature's noise floor: a new l = l0 crossing changes
#                     the quadrature rule of its segment, and J jumps by its error
STALLED = 5e-6      # a line search exhausted (J no longer falls by more than its rounding)
#                     still ends a solve as converged when the decrease predicted and the
#                     barrier's share m mu are below this share of J: J is then within
#                     about 1e-5 of the optimum (half the one plus the other)
SHIFTS = (1e-8, 1e-6)      # an indefinite Hessian is shifted by these shares
#                     of the cost's largest curvature before falling back on Gauss-Newton
SHIFT_RUN = 10      # after this many shifted interior-point steps in a row cut to SHIFT_CUT
SHIFT_CUT = 0.25    # ... or less, the shift starts at SHIFT_FLOOR and grows tenfold with
SHIFT_FLOOR = 1e-5  # ... each such run; it falls tenfold with each full step
BACKTRACK_MIN = 0.1  # an interpolating line search cuts a step to no less than this share
FRACTION = 0.995    # of the distance to the boundary a step may go (slacks, multipliers)
BOUND_PUSH = 1e-3   # rad: a cold interior-point start keeps this far inside the box
COLD_MU = 1e-3      # ... a start with at least this barrier weight is cold
NOISE_TOL = 1e-10   # the noise shares of a solve at a looser tol that is not locating scale
#                     with this tol (a final answer keeps NOISE_FLOOR's accuracy)


def interpolated_step(alpha, slope, rise):
    """
    Return the next trial step after a step alpha whose merit rose by ``rise``.

    The minimiser of the quadratic through the merit at 0, its slope there and
    the merit at alpha (Nocedal and Wright, sec. 3.5), kept within
    [BACKTRACK_MIN, 0.5] alpha; half of alpha when the rise is not finite.
    """
    if not math.isfinite(rise):
        return 0.5 * alpha
    curvature = (rise - slope * alpha) / (alpha * alpha)
    best = -slope / (2.0 * curvature) if curvature > 0.0 else 0.5 * alpha
    return min(max(best, BACKTRACK_MIN * alpha), 0.5 * alpha)


class DeadlineReached(Exception):
    """The caller's deadline passed between two iterations."""


def _solve_band(band, rhs):
    """Return the solution of a banded SPD system (Cholesky), or None if not PD or not finite."""
    step = np.empty(rhs.size)
    return step if _interior_kernel.band_solve(band, rhs, step) else None


def _to_boundary(v, dv, rows=None):
    """Return the fraction to the boundary: the longest step <= 1 keeping 0.5 % of v > 0."""
    return _interior_kernel.to_boundary(v, dv, _EVERY if rows is None else rows, FRACTION)


def _dual_step(mu, s, lam, sigma, ds):
    """Return lam + a dlam, dlam = mu / s - lam - sigma ds, a its fraction to the boundary."""
    out = np.empty(lam.size)
    _interior_kernel.dual_step(mu, s, lam, sigma, ds, FRACTION, out)
    return out


_EVERY = b''    # a mask of every row


def _shifted(band, rhs, shares, scale):
    """Solve with band's diagonal raised by each share of scale in turn."""
    top = max(scale, 1e-300)
    for share in shares:
        damped = band.copy()
        damped[BAND] += share * top
        step = _solve_band(damped, rhs)
        if step is not None:
            return step
    return None


_POWERS = tuple(10.0 ** np.arange(-7, 1))


def _direction(cost_terms, sigma_band, rhs, shift=0.0):
    """
    Return the Newton direction and whether its Hessian had to be shifted.

    The exact Hessian, shifted if it is not positive definite: by the first of
    SHIFTS that makes it so, or from ``shift`` on (a share of the cost's largest
    curvature, when steps so shifted were cut again and again; see SHIFT_RUN).
    The shift keeps the curvature of the l = l0 crossings, which Gauss-Newton
    lacks: on a path riding l0, Gauss-Newton steps overshoot the kink and the
    line search cuts them to 1 %. Then Gauss-Newton, then Gauss-Newton damped.
    """
    hess, gauss_newton = cost_terms[2], cost_terms[3]
    extra = 0.0 if sigma_band is None else sigma_band
    full = hess + extra
    step = _solve_band(full, rhs)
    if step is not None:
        return step, False
    # Scaled by the cost's own curvature: the barrier's weights on rows pressed
    # on their bounds reach 1e9 and would freeze every other variable.
    shares = SHIFTS if shift <= SHIFTS[0] else (shift,) + tuple(
        p for p in _POWERS if p > shift)
    step = _shifted(full, rhs, shares, float(np.max(np.abs(hess[BAND]))))
    if step is not None:
        return step, True
    band = gauss_newton() + extra
    step = _solve_band(band, rhs)
    if step is None:
        step = _shifted(band, rhs, 10.0 ** np.arange(-10, 2), float(np.max(np.abs(band[BAND]))))
    return step, True


class Solver:
    """Newton while the limits hold, then a primal-dual interior point on them."""

    def __init__(self, cost, limits, deadline, tol, max_iterations):
        self.cost, self.limits = cost, limits
        self.deadline, self.tol = deadline, tol
        self.max_iterations = max_iterations
        self.iterations = 0
        self.history = []
        self.mu_start = 1e-3       # initial barrier weight, relative to J / rows
        self.locating = False      # a loose solve that only finds where to refine
        self.joined = None         # optional x -> bool: stop, this run joins a known solution
        self.project = None        # optional x -> x or None: back inside the curved rows
        self._known = None         # (cost, x, terms) where the last solve converged
        self.multipliers = None    # of the rows at the last iterate (None: Newton only)
        self.multiplied = None     # ... of these limits
        self.interpolating = False  # line searches interpolate their cuts (else halve them)

    def _tick(self, value):
        self.history.append({'iteration': self.iterations, 'cost': value})
        self.iterations += 1
        if self.deadline is not None and time.perf_counter() > self.deadline:
            raise DeadlineReached

    def _backtrack(self, alpha, slope, rise):
        """Return the next trial step of a line search: interpolated, or half of alpha."""
        return interpolated_step(alpha, slope, rise) if self.interpolating else 0.5 * alpha

    def _noise_tol(self):
        """Return the tol the noise shares scale with: tol, at most NOISE_TOL unless locating."""
        return self.tol if self.locating else min(self.tol, NOISE_TOL)

    def _at_floor(self, slope, value):
        """Tell whether a predicted decrease is within the quadrature's noise (see NOISE_FLOOR)."""
        return -slope <= max(1e3 * self._noise_tol(), NOISE_FLOOR) * value

    def _kinked(self, slope, value, cut):
        """
        Tell whether the last step was cut and the decrease now predicted is noise.

        Noise is under min(NOISE_FLOOR, 1e3 tol) of J (_kink_share). On a path
        riding l = l0 the quadratic model lacks the curvature of the crossings
        to come; Newton then creeps by 1e-9 J per step, at the level of the
        quadrature's error (see NOISE_FLOOR).
        """
        return cut and -slope <= self._kink_share() * value

    def _kink_share(self):
        """Return the share of J below which a cut step's predicted decrease is noise."""
        return min(NOISE_FLOOR, 1e3 * self._noise_tol())

    def solve(self, x):
        """Minimise from a strictly feasible x; return x, J, ok, message."""
        self.multipliers, self.multiplied = None, self.limits
        x, value, ok, message, inside = self._newton(x)
        if inside is not None:
            x, value, ok, message = self._interior(*inside)
        self.last = (value, ok)
        return x, value, ok, message

    def _newton(self, x):
        """
        Newton with Armijo backtracking while no limit binds.

        Returns x, J, ok, message and, if a step would cross a limit, the last
        strictly feasible iterate and its cost terms to hand to the interior
        point (else None).
        """
        known = self._known
        if known is not None and known[0] is self.cost and np.array_equal(known[1], x):
            terms = known[2]       # a tighter solve from where a looser one stopped
        else:
            terms = self.cost(x)
        # The first trial of a step gets the exact terms unless the last step was cut
        # (hopeful): a rejected trial's Hessian is wasted. J is the same either way.
        cut, hopeful = False, True
        for _ in range(self.max_iterations):
            value, grad = terms[0], terms[1]
            self._tick(value)
            step = _direction(terms, None, -grad)[0]
            if step is None or not math.isfinite(value):
                return x, value, False, 'no descent direction', None
            slope = float(grad @ step)
            if -slope <= self.tol * max(value, 1e-300) or self._kinked(slope, value, cut):
                self._known = (self.cost, x, terms)
                return x, value, True, 'converged', None
            alpha = 1.0
            while True:
                trial = x + alpha * step
                if not self.limits.strict(trial):
                    return x, value, False, '', (x, terms)
                candidate = self.cost(trial, 2 if alpha == 1.0 and hopeful else 0)
                if math.isfinite(candidate[0]) and candidate[0] <= value + 1e-4 * alpha * slope:
                    break
                alpha = self._backtrack(alpha, slope, candidate[0] - value)
                if alpha < 1e-8:
                    if self._at_floor(slope, value) or -slope <= STALLED * value:
                        return x, value, True, 'converged', None
                    return x, value, False, 'line search failed', None
            x, cut = trial, alpha < 1.0
            hopeful = not cut
            terms = candidate if candidate[1] is not None else self.cost(x)
            if self.joined is not None and self.joined(x):
                return x, terms[0], False, 'joined', None
        return x, terms[0], False, 'iteration limit reached', None

    def _interior(self, x, terms):
        """
        Primal-dual barrier method for g(x) <= b from a strictly feasible x.

        Newton on J - mu sum log s with the primal-dual weights lambda / s
        (banded: each row touches neighbouring control points only), Armijo
        on the barrier function, fraction to the boundary 0.995, and mu cut
        superlinearly once the barrier problem is nearly solved.
        """
        lim = self.limits
        m = len(lim)
        general = ~lim.simple
        curved = lim.curved
        if self.mu_start >= COLD_MU:
            # A cold start: off the faces of the box first (a warm one keeps its contacts).
            pushed = lim.push_off(x, BOUND_PUSH)
            if lim.strict(pushed):
                x, terms = pushed, self.cost(pushed)
        scale = max(terms[0], 1e-300) / m
        mu_final = self.tol * scale     # the barrier's share of J at the end: tol
        mu = max(self.mu_start * scale, mu_final)
        s, log_s = lim.slack_barrier(x)
        lam = self.multipliers = mu / s
        # Without curved rows a long run of short steps is the per-variable clip jamming,
        # which re-centring does not undo; the corridor's curved edge needs re-centring.
        bends = bool(np.any(curved))
        jam_limit = JAM_LIMIT if not bends else math.inf
        reuse = JAM_REUSE if not bends else math.inf      # (the corridor's took more steps)
        cut, jammed, hopeful, last = False, 0, True, 1.0
        shift, cuts = 0.0, 0   # the grown shift of indefinite Hessians, its run (SHIFT_RUN)
        for k in range(self.max_iterations):
            value, grad = terms[0], terms[1]
            if k:   # the first iterate was counted by Newton
                self._tick(value)
            if bends:
                lim.linearize(x)
            # Primal-dual weights: a variable pressed on its bound (slack ~1e-10 after the
            # per-variable fraction to the boundary) leaves it as soon as lambda drops;
            # the primal mu / s^2 would pin it, doubling its slack per step at best.
            sigma, barrier_grad, sigma_band = lim.barrier_terms(grad, s, lam, mu, terms[2])
            step, shifted = _direction(terms, sigma_band, -barrier_grad, shift)
            if step is None or not math.isfinite(value):
                return x, value, False, 'no descent direction'
            ds = -lim.direction(step)
            slope = float(barrier_grad @ step)
            if mu <= max(mu_final, self._kink_share() * scale) and self._kinked(slope, value, cut):
                self._known = (self.cost, x, terms)
                return x, value, True, 'converged'
            if -slope <= self.tol * value:
                if mu <= mu_final:
                    self._known = (self.cost, x, terms)
                    return x, value, True, 'converged'
                mu = max(mu_final, min(0.1 * mu, (mu / scale) ** 1.5 * scale))
                continue
            # Simple bounds keep 0.5 % of their slack variable by variable, so a long
            # stretch of the path can come to a bound in one step; other rows cut the step.
            alpha = _to_boundary(s, ds, general)
            # Cut short by the linearised corridor, whose edge curves away from the step:
            # take the step the other rows allow and pull it back inside (project).
            projecting = self.project is not None and alpha < JAMMED
            if projecting:
                alpha = _to_boundary(s, ds, general & ~curved)
            phi = value - mu * log_s
            # At the quadrature's noise floor the merit cannot fall any more: done.
            floor = self._at_floor(slope, value) and mu <= max(mu_final, NOISE_FLOOR * scale)
            first, longest = True, alpha
            if jammed >= reuse:
                alpha = min(alpha, JAM_GROWTH * last)
            while True:
                trial = lim.keep_inside(x, step, alpha, 0.005)
                s_trial, barrier = lim.slack_barrier(trial)
                if projecting and not np.all(s_trial[curved] > 0.0):
                    projected = self.project(trial)
                    if projected is not None:
                        trial, (s_trial, barrier) = projected, lim.slack_barrier(projected)
                merit = math.nan
                if not math.isnan(barrier):
                    candidate = self.cost(trial, 2 if first and hopeful else 0)
                    first = False
                    merit = candidate[0] - mu * barrier
                    if math.isfinite(merit) and merit <= phi + 1e-4 * alpha * slope:
                        break
                alpha = self._backtrack(alpha, slope, merit - phi)
                if floor and alpha < 1e-4:
                    self._known = (self.cost, x, terms)
                    return x, value, True, 'converged'
                if alpha < 1e-10:
                    if -slope <= STALLED * value and mu <= STALLED * scale:
                        self._known = (self.cost, x, terms)
                        return x, value, True, 'converged'
                    return x, value, False, 'line search failed'
            lam = self.multipliers = _dual_step(mu, s, lam, sigma, ds)
            x, s, log_s, cut, last = trial, s_trial, barrier, alpha < longest, alpha
            hopeful = not cut
            terms = candidate if candidate[1] is not None else self.cost(x)
            if self.joined is not None and self.joined(x):
                return x, terms[0], False, 'joined'
            jammed = jammed + 1 if alpha < JAMMED else 0
            # Shifted steps cut again and again: too little shift for the negative curvature.
            if shifted and alpha <= SHIFT_CUT:
                cuts += 1
                if cuts >= SHIFT_RUN:
                    shift, cuts = max(10.0 * shift, SHIFT_FLOOR), 0
            else:
                cuts = 0
                if alpha == 1.0:
                    shift *= 0.1
            if 0 < jammed < jam_limit:
                # Short steps: the iterate left the central path; aim the barrier at a
                # tenth of the mean complementarity again, which spreads the slacks.
                mu = max(mu, 0.1 * (float(np.add.reduce(s * lam)) / m))     # the mean
            elif -slope <= 10.0 * m * mu:
                mu = max(mu_final, min(0.2 * mu, (mu / scale) ** 1.5 * scale))
        return x, terms[0], False, 'iteration limit reached'
