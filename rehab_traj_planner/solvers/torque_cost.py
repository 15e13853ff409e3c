"""
J = int tau^T tau dt (eq. 22) over a QuinticPath, with exact derivatives (banded).

The arm is fully actuated, so tau follows from q, qd, qdd by inverse dynamics
(eq. 3), and J is a function of the spline's control points (solvers.spline).
J is integrated by Gauss-Legendre quadrature on each segment, split at the
times where a muscle crosses l = l0, so the kink of eq. (12) is integrated
exactly; the exact Hessian carries the moving split points' term.
"""

import numpy as np
from rehab_traj_planner.model.dynamics import inverse_dynamics_curvature, \
    inverse_dynamics_partials
from rehab_traj_planner.model.muscles import passive_force
from rehab_traj_planner.solvers.spline import BAND, gauss, LOCAL, WIDTH, windows

NODES = 5                 # Gauss nodes per segment (or per piece); 4 would err by 1e-6 in J
CROSSING_SAMPLES = 9      # samples per segment that bracket the l = l0 crossings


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
