"""
J = int tau^T tau dt (eq. 22) over a QuinticPath, with exact derivatives (banded).

The arm is fully actuated, so tau follows from q, qd, qdd by inverse dynamics
(eq. 3), and J is a function of the spline's control points (solvers.spline).
J is integrated by Gauss-Legendre quadrature on each segment, split at the
times where a muscle crosses l = l0, so the kink of eq. (12) is integrated
exactly; the exact Hessian carries the moving split points' term. The pass
over the segments is compiled (_torque_kernel.c); a pass over PARALLEL_SEGMENTS
segments or more (LONG_SPLIT on a reach of LONG_REACH or more) runs as two
halves, the second on a worker thread where there are two CPUs
(REHAB_PLANNER_THREADS=1, or _torque_kernel.set_threads(1): one thread), with
the same bits either way.
"""

import numpy as np
from rehab_traj_planner.model.muscles import force_scales
from rehab_traj_planner.solvers import _torque_kernel
from rehab_traj_planner.solvers.spline import BAND, gauss, WIDTH

NODES = 5                 # Gauss nodes per segment (or per piece) of a reach under SLOW_REACH
#                           (4 would err by up to 5e-7 in J on the paper's reaches),
SLOW_NODES = 4            # ... and of a slower one: J within 3e-8 of 8 nodes' (sweep seeds
SLOW_REACH = 2.0          # ... 10 and 11), 10 % less time a plan; s
LONG_REACH = 6.4          # s: a reach this slow has its passes split in two from
LONG_SPLIT = 16           # ... this many segments, its coarse ones too (the kernel's
#                           default, PARALLEL_SEGMENTS, is for any reach: splitting short
#                           reaches' passes slowed their ROS replies, see _torque_kernel.c)
VALUE, EXACT, GAUSS_NEWTON = 0, 1, 2   # what the compiled pass adds up
_EMPTY = np.empty(0)


def quadrature_nodes(problem):
    """Return the Gauss nodes per segment (or piece) for the problem's duration."""
    return SLOW_NODES if problem.duration >= SLOW_REACH else NODES


_PACKED = {}    # (id(arm), id(muscles)) -> (arm, muscles, packed): both frozen, and held here


def kernel_model(problem):
    """Pack the arm (alpha, beta, delta, B) and the muscles' eq. (10, 12) rows for the kernel."""
    arm, mus = problem.arm, problem.muscles
    key = (id(arm), id(mus))
    known = _PACKED.get(key)
    if known is not None and known[0] is arm and known[1] is mus:
        return known[2]              # a plan makes several attempts on the same arm
    packed_arm = np.array([arm.alpha, arm.beta, arm.delta, *arm.damping_matrix.ravel()])
    rows = np.empty((0, 6))
    if problem.muscles_active:
        gain, rate = force_scales(mus.l0, mus.f0, mus.k_sh)
        rows = np.column_stack((mus.jacobian, mus.offset, mus.l0, gain, rate))
    for packed in (packed_arm, rows):
        packed.setflags(write=False)
    if len(_PACKED) >= 16:
        _PACKED.clear()
    _PACKED[key] = (arm, mus, (packed_arm, rows))
    return packed_arm, rows


class _Nodes:
    """Quadrature of one path: Gauss nodes per segment, split at l = l0 crossings."""

    def __init__(self, path, muscles):
        self.path = path
        self.muscles = muscles
        xg, wg = gauss(quadrature_nodes(path.problem))
        self.gauss = np.concatenate((xg, wg))
        # The basis at each segment's nodes, for the segments no crossing splits.
        self.table = np.empty((path.segments, xg.size, 3, WIDTH))
        _torque_kernel.node_basis(path.coef, path.h, self.gauss, self.table)

    def crossings(self, p):
        """Return (segment, local x, muscle) of every l = l0 crossing, sorted in time."""
        cap = self.path.segments * _torque_kernel.MAX_CROSSINGS
        seg, x, muscle = np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(cap, np.int64)
        n = _torque_kernel.crossings(self.muscles, p, self.path.coef, seg, x, muscle)
        return seg[:n], x[:n], muscle[:n]


class TorqueCost:
    """J = int tau^T tau dt (eq. 22) over a QuinticPath, with exact derivatives."""

    def __init__(self, path):
        self.path = path
        self.size = 2 * path.count
        self.arm, self.muscles = kernel_model(path.problem)
        self.quadrature = _Nodes(path, self.muscles)
        lo = 2 * path.fixed
        self.free = slice(lo, self.size - lo)
        # The last value pass's crossings and node states (the kernel's trace), for an
        # exact pass at its p: room for every segment split in two by one crossing.
        nodes, record = self.quadrature.gauss.size // 2, _torque_kernel.STATE + len(self.muscles)
        self._trace = np.empty(1 + path.segments * (3 + 2 * nodes * record))
        self._traced = None
        self._split = LONG_SPLIT if path.problem.duration >= LONG_REACH else 0   # 0: default

    def accumulate(self, mode, p):
        """
        Return J and, by mode, its gradient and Hessian (bands) over all control points p.

        A value pass keeps its crossings and node states (the kernel's trace); an exact
        pass at the same p reads them back: the same bits, 0.8 of the work.
        """
        grad = np.zeros(self.size) if mode != VALUE else _EMPTY
        hess = np.zeros((BAND + 1, self.size)) if mode != VALUE else _EMPTY
        nodes = self.quadrature
        key = p.tobytes()
        kept = mode == EXACT and self._traced == key
        trace = self._trace if mode == VALUE or kept else _EMPTY
        cost = _torque_kernel.accumulate(mode, self.arm, self.muscles, p, self.path.coef,
                                         self.path.h, nodes.gauss, nodes.table, grad, hess,
                                         trace, kept, self._split)
        if mode == VALUE:
            self._traced = key if self._trace[0] > 0.0 else None
        return cost, grad, hess

    def __call__(self, x, order=2):
        """
        Return J and, for order 2, the gradient, the exact Hessian and Gauss-Newton (bands).

        Gauss-Newton is a callable, evaluated only if the Hessian is not positive definite.
        """
        p = self.path.full(x)
        if order == 0:
            return self.accumulate(VALUE, p)[0], None, None, None
        cost, grad, hess = self.accumulate(EXACT, p)

        def gauss_newton():
            return self.accumulate(GAUSS_NEWTON, p)[2][:, self.free]
        return cost, grad[self.free], hess[:, self.free], gauss_newton
