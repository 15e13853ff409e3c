"""
The paper's first-order gradient algorithm (Appendix B; Bryson and Ho 1975, ch. 7).

Shooting on the joint torque for J = int tau^T tau dt (eq. 22) subject to
x' = f(x, tau) of eq. (18), x = (th1, th2, w1, w2), at rest at both ends:

* tau(t) is piecewise linear between the nodes of a uniform grid of
  ``n_steps`` intervals;
* STEP (b) integrates x forward by classical RK4 on the grid, tau linearly
  interpolated at the mid-steps;
* STEP (c) integrates p (B.2) and R (B.3) backwards by RK4 with df/dx taken at
  the forward pass's stored RK4 stage states, in reverse order. That scheme is
  the exact discrete adjoint of the forward RK4 (Hager 2000), so the loads
  below are the exact derivatives of the discrete psi and J;
* STEP (d) forms (B.4)-(B.6) as L2 inner products of piecewise-linear
  functions of time (the grid's Galerkin mass matrix), so (B.9) gives the
  torque update at the nodes.

Passive muscles (eq. 12) have a kink at l = l0. A muscle that crosses it
inside a step splits the step at the crossing time (located to round-off),
and each sub-step integrates the formula of one side of the kink. The forward
map is then smooth in tau, and the kink is integrated as exactly as the rest;
the model is not smoothed. The crossing time's own dependence on tau is left
out of the adjoint: it multiplies the jump of f across l = l0, which is zero
(the force is continuous there), so it only carries the RK4 truncation error.
"""

import math
import time

import numpy as np
from rehab_traj_planner.model.dynamics import state_jacobians
from rehab_traj_planner.model.kinematics import UnreachableError
from rehab_traj_planner.model.muscles import force_scales
from rehab_traj_planner.solvers.interpolation import QuinticHermite
from rehab_traj_planner.solvers.problem import (JointSolution, minimum_jerk_motion,
                                                minimum_jerk_profile, past, TIME_LIMIT_MESSAGE)
from scipy.linalg import solveh_banded

DEFAULT_STEPS = 300          # grid intervals: J within ~5e-8 of its h -> 0 limit
DEFAULT_WEIGHT = 4.0         # w of (B.7): twice d2L/dtau2 = 2 I, i.e. half a Newton step
DEFAULT_EPSILON = 1.0        # epsilon of STEP (e)
DEFAULT_MAX_ITERATIONS = 2000
DEFAULT_TOL_PSI = 1e-8       # rad, on the scaled terminal error
DEFAULT_TOL_GRAD = 1e-9      # on I_JJ - I_Jpsi I_psipsi^-1 I_psiJ
_MIN_STEP = 1e-10            # the safeguard gives up below this step fraction
_MAX_EVENTS = 8              # kink crossings handled inside one grid step
_MAX_CONDITION = 1e13        # of the scaled I_psipsi
_HAND_GUESS = 'minimum-jerk hand path'

# Classical RK4: weights b_i and stage times c_i (as fractions of a step).
_B = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0
_C = np.array([0.0, 0.5, 0.5, 1.0])


def _muscle_rows(muscles):
    """
    Return, per enabled muscle, (c1, c2, e, gain, rate) as Python floats.

    l - l0 = c1 th1 + c2 th2 + e is PassiveMuscles.crossing_coefficients()
    (eq. 10 with the muscle's own l0), and on the stretched branch of eq. (12)
    F = gain (exp(rate (l - l0)) - 1) with gain = F0 / (exp(Ksh) - 1) and
    rate = Ksh / (0.5 l0), the constants of muscles.passive_force, from the
    muscles' own l0, F0 and Ksh. Plain floats feed _scalar_dynamics.
    """
    if muscles is None or not muscles.active:
        return ()
    gain, rate = force_scales(muscles.l0, muscles.f0, muscles.k_sh)
    coef = muscles.crossing_coefficients()
    return tuple(zip(coef[:, 0].tolist(), coef[:, 1].tolist(), coef[:, 2].tolist(),
                     gain.tolist(), rate.tolist()))


def _scalar_dynamics(arm):
    """
    Return accel(q1, q2, w1, w2, t1, t2, stretched) -> (qdd1, qdd2) in Python floats.

    Eq. (18) with the formulas of dynamics.forward_dynamics (eqs. 3-9) and the
    passive torque -(dl/dth)^T F of the muscles in ``stretched`` (rows of
    _muscle_rows), whose force is the l >= l0 branch of eq. (12). The
    constants alpha, beta, delta (eqs. 7-9) and B (eq. 6) are the arm's own.

    Why a scalar copy of dynamics.forward_dynamics: the forward RK4 pass is
    sequential, 4 evaluations per step, 1200 per pass on the default grid,
    and at least one pass per iteration. On one sample this function takes
    about 1 us against about 30 us for the NumPy version (a 2 x 2 solve on
    arrays), so a pass costs about 1 ms instead of about 37 ms, and an
    iteration (about 4-5 ms now) would take about ten times longer. It also
    takes the branch of eq. (12) as given (``stretched``), which the kink
    handling needs and forward_dynamics does not offer. The tests check it
    against forward_dynamics.
    """
    a, b, d = arm.alpha, arm.beta, arm.delta
    (b11, b12), (b21, b22) = arm.damping
    exp, cos, sin = math.exp, math.cos, math.sin

    def accel(q1, q2, w1, w2, t1, t2, stretched):
        c2 = cos(q2)
        bs2 = b * sin(q2)
        # Eq. (3): M qdd = tau + tau_muscles - C qd - B qd.
        r1 = t1 + bs2 * (2.0 * w1 * w2 + w2 * w2) - b11 * w1 - b12 * w2
        r2 = t2 - bs2 * w1 * w1 - b21 * w1 - b22 * w2
        for c1, cc2, e, gain, rate in stretched:
            force = gain * (exp(rate * (c1 * q1 + cc2 * q2 + e)) - 1.0)
            r1 -= force * c1
            r2 -= force * cc2
        m11 = a + 2.0 * b * c2
        m12 = d + b * c2
        det = m11 * d - m12 * m12
        return (d * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    return accel


def _stretched_now(rows, q1, q2):
    """Which muscles are at or beyond l0 in a posture."""
    return tuple(c1 * q1 + c2 * q2 + e >= 0.0 for c1, c2, e, _, _ in rows)


class _Trajectory:
    """The forward pass (B.1): grid states, and every RK4 sub-step for the adjoint."""

    def __init__(self, states, qdd, step, start, length, stage_states, stretched):
        self.states = states                # (N+1, 4)
        self.qdd = qdd                      # (N+1, 2): f(x, tau) at the nodes
        self.step = step                    # (S,) grid step of each sub-step
        self.start = start                  # (S,) its start, as a fraction of the step
        self.length = length                # (S,) its length, as a fraction of the step
        self.stage_states = stage_states    # (S, 4 stages, 4)
        self.stretched = stretched          # (S, muscles) branch of eq. (12) used


def _forward(accel, rows, x0, tau, h):
    """STEP (b): RK4 on the grid from x(0), tau linear in each step; None if not finite."""
    t1, t2 = tau[:, 0].tolist(), tau[:, 1].tolist()
    x = tuple(float(v) for v in x0)
    mode = _stretched_now(rows, x[0], x[1])
    states, qdd = [x], []
    steps, starts, lengths, stage_list, modes = [], [], [], [], []

    def substep(x, k, a, b, active):
        """One RK4 step over the fraction [a, a + b] of grid step k."""
        s = b * h
        hh = 0.5 * s
        du1, du2 = t1[k + 1] - t1[k], t2[k + 1] - t2[k]
        th_m = a + 0.5 * b
        ua1, ua2 = t1[k] + a * du1, t2[k] + a * du2
        um1, um2 = t1[k] + th_m * du1, t2[k] + th_m * du2
        ub1, ub2 = t1[k] + (a + b) * du1, t2[k] + (a + b) * du2
        q1, q2, w1, w2 = x
        a1, a2 = accel(q1, q2, w1, w2, ua1, ua2, active)
        y2 = (q1 + hh * w1, q2 + hh * w2, w1 + hh * a1, w2 + hh * a2)
        b1, b2 = accel(*y2, um1, um2, active)
        y3 = (q1 + hh * y2[2], q2 + hh * y2[3], w1 + hh * b1, w2 + hh * b2)
        c1, c2 = accel(*y3, um1, um2, active)
        y4 = (q1 + s * y3[2], q2 + s * y3[3], w1 + s * c1, w2 + s * c2)
        d1, d2 = accel(*y4, ub1, ub2, active)
        s6 = s / 6.0
        end = (q1 + s6 * (w1 + 2.0 * (y2[2] + y3[2]) + y4[2]),
               q2 + s6 * (w2 + 2.0 * (y2[3] + y3[3]) + y4[3]),
               w1 + s6 * (a1 + 2.0 * (b1 + c1) + d1),
               w2 + s6 * (a2 + 2.0 * (b2 + c2) + d2))
        return end, (x, y2, y3, y4), (a1, a2)

    def active_rows(mode):
        return tuple(r for r, on in zip(rows, mode) if on)

    def crossing(x, k, a, b, active, j, g_hi):
        """Fraction of step k after ``a`` at which muscle j reaches l = l0 (safeguarded Newton)."""
        c1, c2, e = rows[j][:3]
        lo, hi = 0.0, b
        g_lo = c1 * x[0] + c2 * x[1] + e
        if g_lo == 0.0 or (g_lo > 0.0) == (g_hi > 0.0):
            return 0.0      # at l0 already, or the branch is stale: switch it right away
        frac = b * g_lo / (g_lo - g_hi)
        for _ in range(60):
            end = substep(x, k, a, frac, active)[0]
            g = c1 * end[0] + c2 * end[1] + e
            if g == 0.0:
                break
            if (g > 0.0) == (g_lo > 0.0):
                lo, g_lo = frac, g
            else:
                hi = frac
            rate = h * (c1 * end[2] + c2 * end[3])        # d(l - l0) / d fraction
            new = frac - g / rate if rate != 0.0 else -1.0
            if not lo <= new <= hi:
                new = 0.5 * (lo + hi)
            if abs(new - frac) <= 1e-15 or hi - lo <= 1e-15:
                frac = new
                break
            frac = new
        return frac

    try:
        for k in range(len(t1) - 1):
            a = 0.0
            active = active_rows(mode)
            for event in range(_MAX_EVENTS + 1):
                b = 1.0 - a
                end, stages, acc = substep(x, k, a, b, active)
                if event == 0:
                    qdd.append(acc)
                crossed = []
                if event < _MAX_EVENTS:
                    for j, (c1, c2, e, _, _) in enumerate(rows):
                        g_end = c1 * end[0] + c2 * end[1] + e
                        if (g_end >= 0.0) != mode[j]:
                            crossed.append((crossing(x, k, a, b, active, j, g_end), j))
                if crossed:
                    # Split at the earliest crossing; then switch that muscle's branch.
                    b, j = min(crossed)
                    end, stages, _ = substep(x, k, a, b, active)
                if b > 0.0:
                    steps.append(k)
                    starts.append(a)
                    lengths.append(b)
                    stage_list.append(stages)
                    modes.append(mode)
                    x = end
                    a += b
                if not crossed:
                    break
                mode = mode[:j] + (not mode[j],) + mode[j + 1:]
                active = active_rows(mode)
            states.append(x)
        qdd.append(accel(*x, t1[-1], t2[-1], active_rows(_stretched_now(rows, x[0], x[1]))))
    except (OverflowError, ValueError, ZeroDivisionError):
        return None
    states = np.array(states)
    if not np.all(np.isfinite(states)):
        return None
    return _Trajectory(states, np.array(qdd), np.array(steps), np.array(starts),
                       np.array(lengths), np.array(stage_list),
                       np.array(modes, dtype=bool).reshape(len(steps), len(rows)))


def _stage_jacobians(arm, rows, q, qd, tau, stretched):
    """
    df/dx (..., 4, 4) and df/dtau (..., 4, 2) on the branch of eq. (12) in ``stretched``.

    The rigid arm's part comes from dynamics.state_jacobians; the muscles add
    their torque -(dl/dth)^T F and stiffness M^-1 d tau_muscles / d th. These
    are PassiveMuscles.torque_and_stiffness, except that the branch of each
    muscle is the one the forward sub-step integrated (``stretched``) rather
    than the test l >= l0: a sub-step that ends on a kink crossing has l = l0
    only to round-off, and the adjoint must linearise the formula that was
    integrated to stay the exact derivative. The tests check it against
    dynamics.state_jacobians away from the kink.
    """
    if not rows:
        return state_jacobians(arm, q, qd, tau)[1:]
    c = np.array([r[:2] for r in rows])              # dl/dth, (m, 2)
    e = np.array([r[2] for r in rows])
    gain = np.array([r[3] for r in rows])
    rate = np.array([r[4] for r in rows])
    with np.errstate(over='ignore'):
        growth = np.exp(rate * (q @ c.T + e))
    force = np.where(stretched, gain * (growth - 1.0), 0.0)
    slope = np.where(stretched, gain * rate * growth, 0.0)
    _, f_x, f_u = state_jacobians(arm, q, qd, tau - force @ c)
    stiffness = -np.einsum('ki,...k,kj->...ij', c, slope, c)
    f_x[..., 2:, :2] += f_u[..., 2:, :] @ stiffness
    return f_x, f_u


def _backward(arm, rows, traj, tau, h):
    """
    Integrate p (B.2) and R (B.3) backwards (STEP c); return their loads on the nodes.

    Returns G (N+1, 2, 5): column j < 4 is d psi_j / d tau_node, the node load
    of R^T f_tau; column 4 is dJ / d tau_node, the load of (p^T f_tau + L_tau)^T.
    """
    n_sub = traj.step.shape[0]
    s = (traj.length * h)[:, None, None]                            # sub-step lengths
    theta = traj.start[:, None] + traj.length[:, None] * _C         # (S, 4) in-step times
    u = ((1.0 - theta)[..., None] * tau[traj.step][:, None, :]
         + theta[..., None] * tau[traj.step + 1][:, None, :])       # stage torques
    y = traj.stage_states
    stretched = np.broadcast_to(traj.stretched[:, None, :], y.shape[:2] + (len(rows),))
    f_x, f_u = _stage_jacobians(arm, rows, y[..., :2], y[..., 2:], u, stretched)
    jt = np.swapaxes(f_x, -1, -2)                                   # (S, 4, 4, 4)
    # L = tau^T tau (eq. 22): L_x = 0 and L_tau = 2 tau, kept general here.
    l_x = np.zeros(y.shape)
    l_u = 2.0 * u
    eye = np.eye(4)
    # Adjoint RK4 from the end of a sub-step: mu_i = T_i lam_end + c_i for stages 4, 3, 2, 1.
    t4 = np.broadcast_to(eye, (n_sub, 4, 4))
    x4, e4 = jt[:, 3], l_x[:, 3]
    t3 = eye + 0.5 * s * x4
    c3 = 0.5 * s[..., 0] * e4
    x3 = jt[:, 2] @ t3
    e3 = np.einsum('kij,kj->ki', jt[:, 2], c3) + l_x[:, 2]
    t2 = eye + 0.5 * s * x3
    c2 = 0.5 * s[..., 0] * e3
    x2 = jt[:, 1] @ t2
    e2 = np.einsum('kij,kj->ki', jt[:, 1], c2) + l_x[:, 1]
    t1 = eye + s * x2
    c1 = s[..., 0] * e2
    x1 = jt[:, 0] @ t1
    e1 = np.einsum('kij,kj->ki', jt[:, 0], c1) + l_x[:, 0]
    back = eye + s / 6.0 * (x1 + 2.0 * (x2 + x3) + x4)
    drive = s[..., 0] / 6.0 * (e1 + 2.0 * (e2 + e3) + e4)
    # (B.3) R(tf) = I and (B.2) p(tf) = 0, carried together as lam = [R | p].
    lam_end = np.empty((n_sub, 4, 5))
    lam = np.hstack((eye, np.zeros((4, 1))))
    for i in range(n_sub - 1, -1, -1):
        lam_end[i] = lam
        lam = back[i] @ lam
        lam[:, 4] += drive[i]
    mu = np.stack([t @ lam_end for t in (t1, t2, t3, t4)], axis=1)   # (S, 4, 4, 5)
    mu[..., 4] += np.stack((c1, c2, c3, np.zeros_like(c1)), axis=1)
    # Stage loads s b_i [f_tau^T mu_i (+ L_tau^T)], shared between the two nodes.
    load = s[..., None] * _B[None, :, None, None] * np.einsum('ksia,ksib->ksab', f_u, mu)
    load[..., 4] += s * _B[None, :, None] * l_u
    grad = np.zeros((tau.shape[0], 2, 5))
    np.add.at(grad, traj.step, np.einsum('ks,ksab->kab', 1.0 - theta, load))
    np.add.at(grad, traj.step + 1, np.einsum('ks,ksab->kab', theta, load))
    return grad


def _torque_cost(tau, h):
    """J of eq. (22), exact for the piecewise-linear tau (equal to the RK4 stage quadrature)."""
    left, right = tau[:-1], tau[1:]
    return float(h / 3.0 * np.sum(left * left + left * right + right * right))


def _mass_bands(n_nodes, h):
    """Upper banded form of the mass matrix int phi_i phi_j dt of the hat functions."""
    bands = np.empty((2, n_nodes))
    bands[0] = h / 6.0
    bands[1] = 2.0 * h / 3.0
    bands[1, [0, -1]] = h / 3.0
    return bands


def _initial_torque(problem, t):
    """
    STEP (a): the minimum-jerk hand path's torques (eq. 21, IK, eq. 3).

    When the straight hand line leaves the workspace, a minimum-jerk joint path
    is used instead.
    """
    try:
        return np.array(minimum_jerk_motion(problem, t)[3]), _HAND_GUESS
    except UnreachableError:
        s, sd, sdd = minimum_jerk_profile(t, problem.duration)
        step = problem.goal - problem.start
        q = problem.start + s[:, None] * step
        return (problem.torque(q, sd[:, None] * step, sdd[:, None] * step),
                'minimum-jerk joint path (the straight hand line leaves the workspace)')


def _check_arguments(problem, n_steps, weight, epsilon, max_iterations, tol_psi, tol_grad,
                     record_every):
    if problem.cost != 'torque':
        raise ValueError("the paper's gradient algorithm is implemented for the 'torque' cost "
                         f'J = int tau^T tau dt (eq. 22), not {problem.cost!r}')
    for name, value, low in (('n_steps', n_steps, 4), ('max_iterations', max_iterations, 0),
                             ('record_every', record_every, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f'{name} must be an integer >= {low}, got {value!r}')
    for name, value in (('weight', weight), ('tol_psi', tol_psi), ('tol_grad', tol_grad)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
            raise ValueError(f'{name} must be a positive number, got {value!r}')
    if not (isinstance(epsilon, (int, float)) and 0.0 < epsilon <= 1.0):
        raise ValueError(f'epsilon must satisfy 0 < epsilon <= 1 (STEP e), got {epsilon!r}')


def solve_gradient(problem, *, n_steps=None, weight=None, epsilon=DEFAULT_EPSILON,
                   max_iterations=DEFAULT_MAX_ITERATIONS, tol_psi=DEFAULT_TOL_PSI,
                   tol_grad=DEFAULT_TOL_GRAD, record_every=0, deadline=None):
    """
    Minimise J = int tau^T tau dt (eq. 22) by the first-order gradient algorithm (App. B).

    STEP (a) starts from the minimum-jerk torques on a uniform grid of
    ``n_steps`` intervals (default DEFAULT_STEPS); then each iteration
    integrates x forward (B.1), p and R backwards (B.2, B.3), forms the
    integrals (B.4)-(B.6) with Upsilon = ``weight`` * I (B.7, default
    DEFAULT_WEIGHT), takes nu from (B.8) with d psi = -``epsilon`` psi and
    updates tau by (B.9).

    It stops when |psi|_s < ``tol_psi`` and I_JJ - I_Jpsi I_psipsi^-1 I_psiJ
    < ``tol_grad`` (the paper's test, with the nominal w). |psi|_s is the
    Euclidean norm of (dth1, dth2, tf dw1, tf dw2), in rad.

    Step-size safeguard (the paper notes that convergence depends on w): a
    step is accepted only if it lowers the merit J + rho |psi_s|_1, rho being
    twice the largest multiplier estimate seen so far. Otherwise the step is
    halved: w is doubled and epsilon halved for that iteration, and they are
    relaxed back by a factor of 2 per accepted step.

    The range of motion (problem.rom_lower/rom_upper) is not enforced here;
    the fast solver enforces it.

    Returns a JointSolution. ``evaluate(t)`` is a C2 quintic Hermite through
    the grid's q, qd and qdd = f(x, tau), clipped to [0, tf]; ``cost`` is J of
    the final integrated torques; ``history`` holds one dict per iteration
    ('iteration', 'cost', 'psi_norm', 'gradient_norm' = I_JJ - I_Jpsi
    I_psipsi^-1 I_psiJ, 'weight' = the w used for the step), plus the grid
    path 'q' every ``record_every`` iterations (0 = never). The solution also
    carries ``grid_time`` (N+1,), ``grid_torque`` (N+1, 2), ``grid_state``
    (N+1, 4) and ``solve_time`` (s). A run that does not converge returns
    converged=False and says why; ValueError is raised for bad arguments only.
    Past ``deadline`` (time.perf_counter() s) it stops between iterations with
    message TIME_LIMIT_MESSAGE.
    """
    clock = time.perf_counter()
    n = DEFAULT_STEPS if n_steps is None else n_steps
    w = DEFAULT_WEIGHT if weight is None else weight
    _check_arguments(problem, n, w, epsilon, max_iterations, tol_psi, tol_grad, record_every)
    n, w, epsilon = int(n), float(w), float(epsilon)
    tf = float(problem.duration)
    h = tf / n
    t = np.linspace(0.0, tf, n + 1)
    arm = problem.arm
    rows = _muscle_rows(problem.muscles)
    accel = _scalar_dynamics(arm)
    x0 = np.concatenate((problem.start, np.zeros(2)))
    target = np.concatenate((problem.goal, np.zeros(2)))                 # (A.3), (20)
    scale = np.array([1.0, 1.0, tf, tf])
    bands = _mass_bands(n + 1, h)

    def nominal(tau):
        traj = _forward(accel, rows, x0, tau, h)
        if traj is None:
            return None
        traj.tau = tau
        traj.cost = _torque_cost(tau, h)
        traj.psi = traj.states[-1] - target                               # (B.1)
        return traj

    tau, guess = _initial_torque(problem, t)                              # STEP (a)
    current = nominal(tau)
    note = '' if guess == _HAND_GUESS else f'; initial guess: {guess}'
    history = []
    if current is None:
        return _failed(problem, t, tau, history, clock,
                       f'the state became non-finite integrating the initial torques ({guess})')
    rho = 0.0
    fraction = 1.0
    iteration = 0
    while True:
        grad = _backward(arm, rows, current, current.tau, h)              # STEPs (c), (d)
        z = solveh_banded(bands, grad.reshape(n + 1, 10)).reshape(n + 1, 2, 5)
        gram = np.einsum('kai,kaj->ij', grad, z)      # w times (B.4)-(B.6)
        i_pp, i_pj = gram[:4, :4], gram[:4, 4]
        psi_norm = float(np.linalg.norm(scale * current.psi))
        record = {'iteration': iteration, 'cost': current.cost, 'psi_norm': psi_norm}
        history.append(record)
        if record_every and iteration % record_every == 0:
            record['q'] = current.states[:, :2].copy()
        scaled = i_pp / np.outer(scale, scale)
        with np.errstate(divide='ignore', invalid='ignore'):
            d = 1.0 / np.sqrt(np.diag(scaled))
            normalised = scaled * np.outer(d, d)
        finite = np.all(np.isfinite(normalised))
        condition = float(np.linalg.cond(normalised)) if finite else math.inf
        if not np.isfinite(condition) or condition > _MAX_CONDITION:
            record['gradient_norm'] = math.nan
            return _result(problem, t, current, history, clock, False,
                           f'I_psipsi (B.4) is singular (condition number {condition:.2g}) '
                           f'after {iteration} iterations: psi cannot be steered by tau{note}')
        nu0 = -np.linalg.solve(i_pp, i_pj)           # multiplier estimate, (B.8) with d psi = 0
        stat = float(gram[4, 4] + i_pj @ nu0) / w    # I_JJ - I_Jpsi I_psipsi^-1 I_psiJ
        record['gradient_norm'] = stat
        summary = f'|psi|_s = {psi_norm:.2g} rad, I_JJ - I_Jpsi I_psipsi^-1 I_psiJ = {stat:.2g}'
        if psi_norm < tol_psi and stat < tol_grad:
            return _result(problem, t, current, history, clock, True,
                           f'converged in {iteration} iterations: {summary}{note}')
        if past(deadline):
            return _result(problem, t, current, history, clock, False, TIME_LIMIT_MESSAGE)
        if iteration >= max_iterations:
            return _result(problem, t, current, history, clock, False,
                           f'not converged within max_iterations = {max_iterations}: '
                           f'{summary}{note}')
        rho = max(rho, 2.0 * float(np.max(np.abs(nu0 / scale))))
        merit = current.cost + rho * float(np.sum(np.abs(scale * current.psi)))
        while True:
            w_step = w / fraction
            d_psi = -epsilon * fraction * current.psi                        # STEP (e)
            nu = -np.linalg.solve(i_pp / w_step, d_psi + i_pj / w_step)      # (B.8)
            d_tau = -(z[:, :, 4] + z[:, :, :4] @ nu) / w_step                 # (B.9)
            trial = nominal(current.tau + d_tau)
            if trial is not None and (trial.cost + rho * float(
                    np.sum(np.abs(scale * trial.psi)))) < merit:
                break
            fraction *= 0.5
            if fraction < _MIN_STEP:
                why = ('every trial state became non-finite' if trial is None
                       else 'J + rho |psi_s|_1 could not be lowered')
                return _result(problem, t, current, history, clock, False,
                               f'step-size safeguard failed after {iteration} iterations '
                               f'({why}): {summary}{note}')
        record['weight'] = w_step
        current = trial
        fraction = min(1.0, 2.0 * fraction)
        iteration += 1


def _result(problem, t, traj, history, clock, converged, message):
    """Package a forward pass as a JointSolution."""
    tf = float(problem.duration)
    spline = QuinticHermite(t, traj.states[:, :2], traj.states[:, 2:], traj.qdd)

    def evaluate(times):
        return spline(np.clip(np.asarray(times, dtype=float), 0.0, tf))

    solution = JointSolution(evaluate=evaluate, cost=traj.cost, iterations=len(history) - 1,
                             converged=bool(converged), message=message, history=history)
    solution.grid_time = t
    solution.grid_torque = traj.tau
    solution.grid_state = traj.states
    solution.solve_time = time.perf_counter() - clock
    return solution


def _failed(problem, t, tau, history, clock, message):
    """Package a run whose first forward pass already failed."""
    def evaluate(times):
        shape = np.shape(times) + (2,)
        return np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)

    solution = JointSolution(evaluate=evaluate, cost=math.nan, iterations=0, converged=False,
                             message=message, history=history)
    solution.grid_time = t
    solution.grid_torque = tau
    solution.grid_state = np.full((len(t), 4), np.nan)
    solution.solve_time = time.perf_counter() - clock
    return solution
