"""
J = int tau^T tau dt (eq. 22) over a QuinticPath, with exact derivatives (banded).

The arm is fully actuated, so tau follows from q, qd, qdd by inverse dynamics
(eq. 3), and J is a function of the spline's control points (solvers.spline).
J is integrated by Gauss-Legendre quadrature on each segment, split at the
times where a muscle crosses l = l0, so the kink of eq. (12) is integrated
exactly; the exact Hessian carries the moving split points' term.
"""

import numpy as np
from rehab_traj_planner.model.muscles import force_scales, passive_force
from rehab_traj_planner.solvers._torque_kernel import accumulate
from rehab_traj_planner.solvers.spline import BAND, gauss, LOCAL, WIDTH, windows

NODES = 5                 # Gauss nodes per segment (or per piece); 4 would err by 1e-6 in J
CROSSING_SAMPLES = 9      # samples per segment that bracket the l = l0 crossings
VALUE, EXACT, GAUSS_NEWTON = 0, 1, 2   # what the compiled node loop adds up
_EMPTY = np.empty(0)


class _Band:
    """Scatter local (b, 12, 12) blocks into LAPACK upper band storage."""

    def __init__(self, size):
        self.size = size
        a, b = np.triu_indices(LOCAL)
        self._a, self._b = a, b
        self._row = (BAND + a - b) * size + b     # flat offset of (a, b) at segment 0

    def matrix(self, seg, blocks):
        idx = self._row + 2 * seg[:, None]
        return np.bincount(idx.ravel(), blocks[:, self._a, self._b].ravel(),
                           minlength=(BAND + 1) * self.size).reshape(BAND + 1, self.size)


def _kernel_model(problem):
    """Pack the arm (alpha, beta, delta, B) and the muscles' eq. (12) rows for the kernel."""
    arm = problem.arm
    packed_arm = np.array([arm.alpha, arm.beta, arm.delta, *arm.damping_matrix.ravel()])
    if not problem.muscles_active:
        return packed_arm, np.empty(0)
    mus = problem.muscles
    gain, rate = force_scales(mus.l0, mus.f0, mus.k_sh)
    rows = np.column_stack((mus.jacobian, mus.offset, mus.l0,
                            np.broadcast_to(gain, mus.l0.shape), rate))
    return packed_arm, np.ascontiguousarray(rows, dtype=float)


class _Blocks:
    """Quadrature nodes in blocks of NODES, one block per segment or per piece of one."""

    def __init__(self, seg, w, basis):
        self.seg = seg                                            # (b,)
        self.node_seg = np.ascontiguousarray(np.repeat(seg, NODES), dtype=np.int64)
        self.w = w                                                # (b * NODES,)
        # d^m B/dt^m at the nodes, m = 0, 1, 2: (b * NODES, 3, 6)
        self.kernel_basis = np.ascontiguousarray(np.stack(basis, axis=1))


_NO_CROSSINGS = (np.empty(0, dtype=int), np.empty(0), np.empty(0, dtype=int))


class _Nodes:
    """Quadrature of one path: Gauss nodes per segment, split at l = l0 crossings."""

    def __init__(self, path):
        self.path = path
        n = path.segments
        self.xg, self.wg = gauss(NODES)
        self.whole = _Blocks(np.arange(n), (path.h[:, None] * self.wg).ravel(),
                             path.basis_everywhere(tuple(self.xg)))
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


class TorqueCost:
    """J = int tau^T tau dt (eq. 22) over a QuinticPath, with exact derivatives."""

    def __init__(self, path):
        self.path = path
        self.quadrature = _Nodes(path)
        self.size = 2 * path.count
        self.band = _Band(self.size)
        problem = path.problem
        self.arm, self.muscles = problem.arm, problem.muscles
        lo = 2 * path.fixed
        self.free = slice(lo, self.size - lo)
        self.model = _kernel_model(problem)
        if problem.muscles_active:
            mus = problem.muscles
            self.kink = passive_force(mus.l0, mus.l0, mus.f0, mus.k_sh)[1]   # dF/dl at l0+

    def _accumulate(self, mode, p, blocks):
        """Run the compiled node loop over the blocks: J, gradient and Hessian (bands)."""
        grad = np.zeros(self.size) if mode != VALUE else _EMPTY
        hess = np.zeros((BAND + 1, self.size)) if mode != VALUE else _EMPTY
        cost = 0.0
        for blk, w in blocks:
            cost += accumulate(mode, *self.model, p, blk.node_seg, w, blk.kernel_basis,
                               grad, hess)
        return cost, grad, hess

    def __call__(self, x, order=2):
        """
        Return J and, for order 2, the gradient, the exact Hessian and Gauss-Newton (bands).

        Gauss-Newton is a callable, evaluated only if the Hessian is not positive definite.
        """
        p = self.path.full(x)
        blocks, cross, cross_basis = self.quadrature.blocks(p, order > 0)
        if order == 0:
            return self._accumulate(VALUE, p, blocks)[0], None, None, None
        cost, grad, hess = self._accumulate(EXACT, p, blocks)
        if cross[0].size:
            q, qd, qdd = self.path.values(p, cross[0], cross_basis)
            tau = self.path.problem.torque(q, qd, qdd)
            hess += self.band.matrix(cross[0], _crossing_blocks(
                self.muscles, self.kink, cross, cross_basis[0], qd, tau))

        def gauss_newton():
            return self._accumulate(GAUSS_NEWTON, p, blocks)[2][:, self.free]
        return cost, grad[self.free], hess[:, self.free], gauss_newton
