"""
Global-polynomial solver: Gauss-Newton over one Chebyshev series per joint.

The solver of the torque-change cost, and a reference for the spline solver
(solvers.fast) in tests.

The arm is fully actuated, so tau follows from q, qd, qdd by inverse dynamics
(eq. 3). The joint path is

    q(T) = q0 + (qf - q0) (3T^2 - 2T^3) + T^2 (1 - T)^2 sum_k c_k Cheb_k(2T - 1),

with T = t / tf, which is at rest at both ends for any c, with free end
accelerations. With boundary_acceleration 'zero' the base is eq. (21)'s
10T^3 - 15T^4 + 6T^5 and the window T^3 (1 - T)^3, so qdd(0) = qdd(tf) = 0
for any c as well. J (eq. 22) is integrated by Gauss-Legendre quadrature split at
the times where a muscle crosses l = l0, so the kink of eq. (12) is integrated
exactly. The range of motion is enforced as linear constraints on c.
"""

import functools
import math
import time

import numpy as np
from numpy.polynomial import chebyshev as cheb
from numpy.polynomial import legendre
from rehab_traj_planner.model.dynamics import inverse_dynamics_curvature, inverse_dynamics_partials
from rehab_traj_planner.model.kinematics import UnreachableError
from rehab_traj_planner.model.muscles import passive_force
from rehab_traj_planner.solvers.problem import (JointSolution, minimum_jerk_motion, past,
                                                TIME_LIMIT_MESSAGE)
from scipy.optimize import minimize


DEFAULT_TERMS = 10        # polynomial terms per joint, no muscles, reaches up to 1 s
TERMS_PER_DOUBLING = 6    # slower reaches have sharper end layers: more terms per doubling
KINKED_TERMS = 16         # with muscles: the kink of eq. (12) makes d4q/dt4 jump
QUADRATURE_NODES = 32     # least Gauss nodes over the whole movement (none at a kink)
CROSSING_GRID = 129       # samples that bracket the l = l0 crossings


# Rest-to-rest base path in T, and the power p of the window (T (1-T))^p, by end condition.
_BASES = {'free': ([0.0, 0.0, 3.0, -2.0], 2),                    # 3T^2 - 2T^3
          'zero': ([0.0, 0.0, 0.0, 10.0, -15.0, 6.0], 3)}       # eq. (21)'s profile


def _degree(terms, ends='free'):
    """Return the polynomial degree of the path: K - 1 + 2p."""
    return terms - 1 + 2 * _BASES[ends][1]


@functools.lru_cache(maxsize=8)
def _basis(terms, ends='free'):
    """
    Chebyshev coefficients (in x = 2T - 1) of the base path and of each basis term.

    Returns a list over derivative order m = 0..3 of (base (d+1,), terms (d+1, K)),
    each differentiated m times with respect to T.
    """
    degree = _degree(terms, ends)
    base_in_t, power = _BASES[ends]
    window = np.array([1.0])
    for _ in range(power):
        window = cheb.chebmul(window, [0.125, 0.0, -0.125])   # T (1 - T) = (1 - x^2) / 4
    columns = np.zeros((degree + 1, terms))
    for k in range(terms):
        unit = np.zeros(k + 1)
        unit[k] = 1.0
        c = cheb.chebmul(window, unit)
        columns[:len(c), k] = c
    # The base path with T = (1 + x) / 2.
    base_in_x = np.polynomial.Polynomial(base_in_t)(np.polynomial.Polynomial([0.5, 0.5]))
    base = np.zeros(degree + 1)
    b = cheb.poly2cheb(base_in_x.coef)
    base[:len(b)] = b
    out = []
    for m in range(4):
        b = cheb.chebder(base, m, scl=2.0) if m else base
        c = cheb.chebder(columns, m, scl=2.0, axis=0) if m else columns
        bb = np.zeros(degree + 1)
        bb[:len(b)] = b
        cc = np.zeros((degree + 1, terms))
        cc[:c.shape[0]] = c
        out.append((bb, cc))
    return out


def _chebvander(x, degree):
    """Return the Chebyshev-Vandermonde matrix, T_k(x) = cos(k arccos x), k = 0..degree."""
    theta = np.arccos(np.clip(x, -1.0, 1.0))
    k = np.arange(degree + 1)
    return np.cos(np.multiply.outer(theta, k))


@functools.lru_cache(maxsize=256)
def _gauss(n):
    x, w = legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


class _Path:
    """The joint path family of one problem, evaluated at arbitrary normalised times."""

    def __init__(self, problem, terms):
        self.problem = problem
        self.terms = terms
        self.tf = problem.duration
        self.q0 = problem.start
        self.dq = problem.goal - problem.start
        self.ends = problem.boundary_acceleration
        self.coef = _basis(terms, self.ends)
        self.degree = _degree(terms, self.ends)
        self.quadrature_nodes = max(QUADRATURE_NODES, 2 * terms)
        self._fixed = {}

    def vander(self, tt):
        """Chebyshev-Vandermonde matrix at normalised times."""
        return _chebvander(2.0 * np.asarray(tt) - 1.0, self.degree)

    def design(self, tt, orders=3, key=None):
        """Return base terms (m, n, 2) and basis values (m, n, K) per derivative order m."""
        if key is not None and key in self._fixed:
            return self._fixed[key]
        v = self.vander(tt)
        base, phi = [], []
        for m in range(orders):
            scale = self.tf ** -m
            b, c = self.coef[m]
            base.append((self.q0 if m == 0 else 0.0) + np.outer(v @ b, self.dq) * scale)
            phi.append((v @ c) * scale)
        out = (np.array(base), np.array(phi))
        if key is not None:
            self._fixed[key] = out
        return out

    def lifted(self, phi, key=None):
        """_lift of the first three derivative orders, cached for fixed nodes."""
        if key is None:
            return _lift(phi[:3])
        name = ('lift', key)
        if name not in self._fixed:
            self._fixed[name] = _lift(phi[:3])
        return self._fixed[name]

    def joint_coefficients(self, c):
        """Chebyshev coefficients of q1(x), q2(x): (d+1, 2)."""
        b, cc = self.coef[0]
        out = np.outer(b, self.dq) + cc @ c
        out[0] += self.q0
        return out

    def crossings(self, c):
        """
        Normalised times in (0, 1) where an enabled muscle crosses l = l0 (eq. 12).

        Returns the sorted times and the index of the crossing muscle.
        """
        problem = self.problem
        if not problem.muscles_active:
            return np.empty(0), np.empty(0, dtype=int)
        rows = problem.muscles.crossing_coefficients()          # (k, 3)
        gc = self.joint_coefficients(c) @ rows[:, :2].T          # (d+1, k)
        gc[0] += rows[:, 2]
        key = ('crossing', CROSSING_GRID)
        if key not in self._fixed:
            grid = np.linspace(0.0, 1.0, CROSSING_GRID)
            self._fixed[key] = (grid, self.vander(grid))
        grid, vander = self._fixed[key]
        g = vander @ gc                                          # (n, k)
        idx, muscle = np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0.0)
        if idx.size == 0:
            return np.empty(0), np.empty(0, dtype=int)
        ga, gb = g[idx, muscle], g[idx + 1, muscle]
        lo, hi = grid[idx], grid[idx + 1]
        root = lo - ga * (hi - lo) / (gb - ga)
        coef = gc[:, muscle].T                                   # (s, d+1)
        k = np.arange(self.degree + 1)
        for _ in range(3):   # Newton on the polynomial l(T) - l0, kept inside its bracket
            # Inside (0, pi): the derivative formula below divides by sin(theta).
            theta = np.arccos(np.clip(2.0 * root - 1.0, -1.0 + 1e-12, 1.0 - 1e-12))
            kt = np.multiply.outer(theta, k)
            value = np.einsum('sd,sd->s', coef, np.cos(kt))
            # dT_k/dT = 2 k sin(k theta) / sin(theta)
            slope = 2.0 * np.einsum('sd,sd->s', coef, k * np.sin(kt)) / np.sin(theta)
            root = np.clip(root - value / slope, lo, hi)
        order = np.argsort(root)
        return root[order], muscle[order]

    def nodes(self, c):
        """Gauss-Legendre nodes and weights on [0, 1], split at the crossings."""
        cuts, muscle = self.crossings(c)
        if cuts.size == 0:
            x, w = _gauss(self.quadrature_nodes)
            return x, w, 'whole', (cuts, muscle)
        edges = np.concatenate(([0.0], cuts, [1.0]))
        xs, ws = [], []
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a < 1e-12:
                continue
            x, w = _gauss(max(self.terms // 2 + 6,
                              int(math.ceil(self.quadrature_nodes * (b - a)))))
            xs.append(a + (b - a) * x)
            ws.append((b - a) * w)
        return np.concatenate(xs), np.concatenate(ws), None, (cuts, muscle)


def _lift(phi):
    """Return A with z = (q, qd, qdd, ...) = A c at each node: (n, 2m, 2K), c flat (K, 2)."""
    orders, n, terms = phi.shape
    a = np.zeros((n, orders, 2, terms, 2))
    for j in range(2):
        a[:, :, j, :, j] = np.moveaxis(phi, 0, 1)
    return a.reshape(n, 2 * orders, 2 * terms)


def _crossing_hessian(path, c, crossings):
    """
    Hessian term from the moving split points: dJ/dc jumps across each crossing.

    At a crossing of muscle m at T_s, d tau / d c jumps by k D_m^T (D_m phi) with
    k = dF/dl at l0+ (eq. 12), and dT_s/dc = -(D_m phi) / (dl/dT).
    """
    cuts, muscle = crossings
    n = 2 * path.terms
    out = np.zeros((n, n))
    if cuts.size == 0:
        return out
    problem = path.problem
    mus = problem.muscles
    base, phi = path.design(cuts, 3)
    q, qd, qdd = (base[m] + phi[m] @ c for m in range(3))
    tau = problem.torque(q, qd, qdd)
    lever = mus.jacobian[muscle]                                  # (s, 2)
    _, kink = passive_force(mus.l0[muscle], mus.l0[muscle], mus.f0[muscle], mus.k_sh)
    dl_dt = np.einsum('si,si->s', lever, qd)
    dphi = (phi[0][:, :, None] * lever[:, None, :]).reshape(cuts.size, n)   # D_m phi
    scale = 2.0 * kink * np.einsum('si,si->s', tau, lever) / np.abs(dl_dt)
    return np.einsum('s,sp,sq->pq', scale, dphi, dphi)


def _torque_terms(path, c, order):
    """
    Return J = int tau^T tau dt (eq. 22) by quadrature, and its derivatives.

    Order 1 adds the gradient and the Gauss-Newton matrix, order 2 also the exact
    Hessian (all for c flattened).
    """
    tt, wt, key, crossings = path.nodes(c)
    base, phi = path.design(tt, 3, key)
    q, qd, qdd = (base[m] + phi[m] @ c for m in range(3))
    problem = path.problem
    tau, dq, dqd, mass = inverse_dynamics_partials(problem.arm, q, qd, qdd, problem.muscles)
    w = wt * path.tf
    wtau = w[:, None] * tau
    cost = float(np.vdot(wtau, tau))
    if order == 0:
        return cost, None, None, None
    lift = path.lifted(phi, key)                                  # (n, 6, 2K)
    jac = np.concatenate((dq, dqd, mass), axis=2) @ lift          # d tau / d c, (n, 2, 2K)
    grad = 2.0 * np.einsum('nip,ni->p', jac, wtau)
    flat = jac.reshape(-1, jac.shape[-1])
    gauss_newton = 2.0 * flat.T @ (w[:, None, None] * jac).reshape(flat.shape)
    if order == 1:
        return cost, grad, gauss_newton, None
    # Second-order term sum_n A_n^T S_n A_n with z = (q, qd, qdd) = A_n c, plus the kinks.
    curv = inverse_dynamics_curvature(problem.arm, q, qd, qdd, wtau, problem.muscles)
    lift_flat = lift.reshape(-1, lift.shape[-1])
    second = 2.0 * lift_flat.T @ (curv @ lift).reshape(lift_flat.shape)
    kinks = _crossing_hessian(path, c, crossings)
    return cost, grad, gauss_newton, gauss_newton + second + kinks


def _torque_change_terms(path, c, order, fd_step=1e-6):
    """
    Return J = int dtau/dt^T dtau/dt dt (Uno, Kawato & Suzuki 1989), and derivatives.

    The Jacobian is by central differences; the Gauss-Newton matrix stands in for
    the Hessian. dtau/dt jumps where a muscle crosses l0 (the stiffness of eq. 12
    does), so the gradient carries the moving crossings' boundary terms.
    """
    tt, wt, key, crossings = path.nodes(c)
    base, phi = path.design(tt, 4, None if key is None else key + '4')
    w = wt * path.tf

    def rate_of_torque(cs):   # cs (b, K, 2)
        q, qd, qdd, qddd = (base[m] + np.einsum('nk,bkj->bnj', phi[m], cs) for m in range(4))
        _, dq, dqd, mass = inverse_dynamics_partials(path.problem.arm, q, qd, qdd,
                                                     path.problem.muscles)
        return (np.einsum('...ij,...j->...i', dq, qd) + np.einsum('...ij,...j->...i', dqd, qdd)
                + np.einsum('...ij,...j->...i', mass, qddd))

    if order == 0:
        r = rate_of_torque(c[None])[0]
        return float(np.einsum('n,ni,ni->', w, r, r)), None, None, None
    n = c.size
    steps = np.eye(n).reshape(n, *c.shape) * fd_step
    values = rate_of_torque(np.concatenate((c[None], c + steps, c - steps)))
    r = values[0]
    jac = np.moveaxis((values[1:n + 1] - values[n + 1:]) / (2.0 * fd_step), 0, -1)
    wj = w[:, None, None] * jac
    grad = 2.0 * np.einsum('nip,ni->p', wj, r) + _crossing_jump_gradient(path, c, crossings)
    gauss_newton = 2.0 * np.einsum('nip,niq->pq', wj, jac)
    return float(np.einsum('n,ni,ni->', w, r, r)), grad, gauss_newton, None


def _crossing_jump_gradient(path, c, crossings):
    """
    Return sum_s (f(t_s-) - f(t_s+)) dt_s/dc for f = |dtau/dt|^2 and the crossings t_s.

    Across l = l0 of muscle m, dtau/dt jumps by k D_m^T (D_m qd), k = dF/dl at
    l0+ (eq. 12); dt_s/dc = -(D_m phi) / (dl/dt).
    """
    cuts, muscle = crossings
    out = np.zeros(2 * path.terms)
    if cuts.size == 0:
        return out
    problem, mus = path.problem, path.problem.muscles
    base, phi = path.design(cuts, 4)
    q, qd, qdd, qddd = (base[m] + phi[m] @ c for m in range(4))
    _, dq, dqd, mass = inverse_dynamics_partials(problem.arm, q, qd, qdd, mus)
    rate = (np.einsum('sij,sj->si', dq, qd) + np.einsum('sij,sj->si', dqd, qdd)
            + np.einsum('sij,sj->si', mass, qddd))
    lever = mus.jacobian[muscle]                                  # (s, 2)
    _, kink = passive_force(mus.l0[muscle], mus.l0[muscle], mus.f0[muscle], mus.k_sh)
    dl_dt = np.einsum('si,si->s', lever, qd)
    jump = (kink * dl_dt)[:, None] * lever                        # stretched minus slack
    on = mus.lengths(q)[np.arange(cuts.size), muscle]
    slack = rate - np.where(on >= mus.l0[muscle], 1.0, 0.0)[:, None] * jump
    stretched = slack + jump
    f_slack, f_stretched = np.sum(slack ** 2, axis=1), np.sum(stretched ** 2, axis=1)
    # Before the crossing the muscle is slack if it is lengthening.
    before_minus_after = np.sign(dl_dt) * (f_slack - f_stretched)
    dphi = (phi[0][:, :, None] * lever[:, None, :]).reshape(cuts.size, -1)
    return -np.einsum('s,sp->p', before_minus_after / dl_dt, dphi)


_COST_TERMS = {'torque': _torque_terms, 'torque_change': _torque_change_terms}


@functools.lru_cache(maxsize=8)
def _fit_operator(terms, nodes, ends):
    """Least-squares operator from joint samples at the Gauss nodes to the coefficients c."""
    tt, _ = _gauss(nodes)
    return np.linalg.pinv(_chebvander(2.0 * tt - 1.0, _degree(terms, ends))
                          @ _basis(terms, ends)[0][1])


def _initial_coefficients(path):
    """Least-squares fit of the minimum-jerk hand path (eq. 21) in joint space, else 0."""
    tt, _ = _gauss(path.quadrature_nodes)
    try:
        q = minimum_jerk_motion(path.problem, tt * path.tf, with_torque=False)[0]
    except UnreachableError:
        return np.zeros((path.terms, 2))
    base, _ = path.design(tt, 1)
    return _fit_operator(path.terms, path.quadrature_nodes, path.ends) @ (q - base[0])


def _newton(path, terms, c, max_iterations, tol, deadline=None):
    """
    Minimise by Newton's method with Armijo backtracking.

    Gauss-Newton replaces the Hessian where it is not positive definite. Returns
    c, J, iterations, ok, history, message.
    """
    history = []
    current = terms(path, c, 2)
    for it in range(max_iterations + 1):
        cost, grad, gauss_newton, hess = current
        history.append({'iteration': it, 'cost': cost})
        if it > 0 and past(deadline):
            return c, cost, it, False, history, TIME_LIMIT_MESSAGE
        step = None
        for matrix in (hess, gauss_newton):
            if matrix is None:
                continue
            try:
                np.linalg.cholesky(matrix)   # positive definite: a descent direction
            except np.linalg.LinAlgError:
                continue
            step = -np.linalg.solve(matrix, grad)
            break
        if step is None or not np.isfinite(cost):
            return c, cost, it, False, history, 'no descent direction (singular matrix)'
        slope = float(grad @ step)
        if -slope <= tol * max(cost, 1e-300):
            return c, cost, it, True, history, 'converged'
        if it == max_iterations:
            break
        alpha = 1.0
        trial = c + step.reshape(c.shape)
        candidate = terms(path, trial, 2)
        while not (np.isfinite(candidate[0]) and candidate[0] <= cost + 1e-4 * alpha * slope):
            alpha *= 0.5
            if alpha < 1e-8:
                if -slope <= 1e3 * tol * cost:   # at the quadrature's noise floor
                    return c, cost, it, True, history, 'converged'
                return c, cost, it, False, history, 'line search failed'
            trial = c + alpha * step.reshape(c.shape)
            candidate = (terms(path, trial, 0)[0],)
        c = trial
        current = candidate if len(candidate) > 1 else terms(path, c, 2)
        history[-1]['step'] = alpha
    return c, cost, max_iterations, False, history, 'iteration limit reached'


class _TimeUp(Exception):
    """The deadline passed inside SLSQP."""


def _constrained(path, terms, c, check_tt, deadline=None):
    """
    Re-solve with the range of motion as linear constraints on c (SLSQP).

    Each row is divided by the window (T (1 - T))^p that every basis term
    carries, so that rows near the ends stay well conditioned when the start
    or goal lies on the boundary; the end points themselves are fixed.
    """
    problem = path.problem
    check_tt = check_tt[(check_tt > 0.0) & (check_tt < 1.0)]
    base, phi = path.design(check_tt, 1)
    window = (check_tt * (1.0 - check_tt)) ** _BASES[path.ends][1]
    rows, lows = [], []
    for j in range(2):
        a = np.zeros((check_tt.size, path.terms, 2))
        a[:, :, j] = phi[0] / window[:, None]
        a = a.reshape(check_tt.size, -1)
        if np.isfinite(problem.rom_lower[j]):
            rows.append(a)
            lows.append((problem.rom_lower[j] - base[0][:, j]) / window)
        if np.isfinite(problem.rom_upper[j]):
            rows.append(-a)
            lows.append((base[0][:, j] - problem.rom_upper[j]) / window)
    a_mat, b_vec = np.vstack(rows), np.concatenate(lows)
    shape = c.shape

    def fun(x):
        if past(deadline):
            raise _TimeUp
        cost, grad, _, _ = terms(path, x.reshape(shape), 1)
        return cost, grad

    try:
        result = minimize(fun, c.ravel(), jac=True, method='SLSQP',
                          constraints=[{'type': 'ineq', 'fun': lambda x: a_mat @ x - b_vec,
                                        'jac': lambda x: a_mat}],
                          options={'maxiter': 500, 'ftol': 1e-14})
    except _TimeUp:
        return c, math.nan, 0, False, TIME_LIMIT_MESSAGE
    c_new = result.x.reshape(shape)
    feasible = bool(np.all(a_mat @ result.x - b_vec >= -1e-9))
    return c_new, float(result.fun), int(result.nit), bool(result.success) and feasible, \
        str(result.message)


def default_terms(problem):
    """
    Return the polynomial terms per joint that keep J within ~1e-5 of the optimum.

    Measured on the paper's reaches at 1-5 times their durations: 10 terms
    (16 with muscles) up to 1 s, and 6 more for every doubling of the duration.
    """
    base = KINKED_TERMS if problem.muscles_active else DEFAULT_TERMS
    doublings = max(0, math.ceil(math.log2(problem.duration)))
    return base + TERMS_PER_DOUBLING * doublings


def solve_polynomial(problem, *, terms=None, max_iterations=None, tol=1e-10,
                     check_times=None, deadline=None):
    """
    Solve the minimum-torque (or torque-change) reach to convergence in milliseconds.

    ``check_times`` (s) are the times at which the range of motion must hold,
    besides a dense grid; planning passes the output sample times. Past
    ``deadline`` (time.perf_counter() s) it stops, converged=False, with
    message TIME_LIMIT_MESSAGE.
    """
    if problem.cost not in _COST_TERMS:
        raise ValueError(f"the fast solver optimises 'torque' and 'torque_change', "
                         f'not {problem.cost!r}')
    start = time.perf_counter()
    if terms is None:
        terms = default_terms(problem)
    path = _Path(problem, terms)
    if max_iterations is None:
        # Newton (torque) converges quadratically, Gauss-Newton (torque change) linearly.
        max_iterations = 50 if problem.cost == 'torque' else 200
    terms_of = _COST_TERMS[problem.cost]
    c = _initial_coefficients(path)
    c, cost, iterations, ok, history, message = _newton(
        path, terms_of, c, max_iterations, tol, deadline)
    check = np.linspace(0.0, 1.0, 201)
    if check_times is not None:
        check = np.union1d(check, np.clip(np.asarray(check_times) / problem.duration, 0, 1))
    base, phi = path.design(check, 1)
    q_check = base[0] + phi[0] @ c
    if ok and (np.any(q_check < problem.rom_lower) or np.any(q_check > problem.rom_upper)):
        c, cost, extra, ok, message = _constrained(path, terms_of, c, check, deadline)
        iterations += extra
        history.append({'iteration': iterations, 'cost': cost, 'constrained': True})
        message = 'converged on the range-of-motion boundary' if ok else message

    def evaluate(t):
        tt = np.clip(np.asarray(t, dtype=float) / problem.duration, 0.0, 1.0)
        base, phi = path.design(tt, 3)
        return tuple(base[m] + phi[m] @ c for m in range(3))

    return JointSolution(evaluate=evaluate, cost=cost, iterations=iterations,
                         converged=bool(ok and np.isfinite(cost)), message=message,
                         history=history, solve_time=time.perf_counter() - start)
