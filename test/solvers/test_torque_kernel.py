"""The compiled node loop of the spline torque cost against model.dynamics, node by node."""

import numpy as np
import pytest
from rehab_traj_planner.model.arm import ArmParameters
from rehab_traj_planner.model.dynamics import inverse_dynamics_curvature, \
    inverse_dynamics_partials
from rehab_traj_planner.model.muscles import PAPER_F0, PassiveMuscles
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.solvers import torque_cost
from rehab_traj_planner.solvers._torque_kernel import accumulate
from rehab_traj_planner.solvers.fast import _Attempt
from rehab_traj_planner.solvers.problem import ReachProblem
from rehab_traj_planner.solvers.spline import uniform


def dense(band):
    """Upper band storage (row BAND - k holds superdiagonal k) to a dense symmetric matrix."""
    top = band.shape[0] - 1
    n = band.shape[1]
    out = np.zeros((n, n))
    for k in range(top + 1):
        idx = np.arange(n - k)
        out[idx, idx + k] = out[idx + k, idx] = band[top - k, k:]
    return out


def reference(cost, p, blocks):
    """J, gradient, Hessian and Gauss-Newton from eq. (3)'s partials and a dense lift per node."""
    problem = cost.path.problem
    size = p.size
    j_total, grad, hess, gn = 0.0, np.zeros(size), np.zeros((size, size)), np.zeros((size, size))
    for blk, w in blocks:
        basis = blk.kernel_basis                                    # (n, 3 orders, 6)
        loc = p[blk.node_seg[:, None] + np.arange(6)]               # (n, 6 points, 2)
        z = np.einsum('noa,naj->noj', basis, loc)                   # q, qd, qdd
        q, qd, qdd = z[:, 0], z[:, 1], z[:, 2]
        tau, dq, dqd, mass = inverse_dynamics_partials(problem.arm, q, qd, qdd, problem.muscles)
        d = np.concatenate((dq, dqd, mass), axis=2)                 # (n, 2, 6)
        curv = inverse_dynamics_curvature(problem.arm, q, qd, qdd, 2.0 * w[:, None] * tau,
                                          problem.muscles)
        for i in range(w.size):
            lift = np.zeros((6, size))                              # z = lift @ p.ravel()
            for o in range(3):
                for a in range(6):
                    for jnt in range(2):
                        lift[2 * o + jnt, 2 * (blk.node_seg[i] + a) + jnt] = basis[i, o, a]
            j_total += w[i] * tau[i] @ tau[i]
            grad += 2.0 * w[i] * lift.T @ (d[i].T @ tau[i])
            gauss_newton = 2.0 * w[i] * lift.T @ d[i].T @ d[i] @ lift
            gn += gauss_newton
            hess += gauss_newton + lift.T @ curv[i] @ lift
    return j_total, grad, hess, gn


def random_problem(rng, patient):
    """Return a reach on an arm with random asymmetric damping and a random muscle subset."""
    damping = ((0.05 + 0.1 * rng.random(), 0.02), (0.01, 0.04 + 0.1 * rng.random()))
    arm = ArmParameters(damping=damping)
    enabled = rng.random(6) < 0.7
    enabled[rng.integers(6)] = True
    muscles = PassiveMuscles.build(arm, enabled, rng.uniform(0.8, 1.1, 6),
                                   rng.uniform(0.5, 2.0, 6) * np.array(PAPER_F0), 1.0)
    return ReachProblem(POSTURES['S1'], POSTURES['T3'], 1.2, arm, muscles if patient else None,
                        NORMAL.rom_lower, NORMAL.rom_upper)


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('with_muscles', [False, True])
def test_node_loop_matches_the_dynamics_model(seed, with_muscles):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, with_muscles)
    attempt = _Attempt(problem, uniform(7))
    cost = attempt.cost
    x = attempt.anchor + 0.1 * rng.standard_normal(attempt.anchor.size)
    p = attempt.path.full(x)
    blocks, cross, _ = cost.quadrature.blocks(p, False)
    if with_muscles:
        assert cross[0].size > 0       # pieces between l = l0 crossings are integrated too
    j_ref, g_ref, h_ref, gn_ref = reference(cost, p, blocks)
    value, grad, hess = cost._accumulate(torque_cost.EXACT, p, blocks)
    assert value == pytest.approx(j_ref, rel=1e-12)
    assert cost._accumulate(torque_cost.VALUE, p, blocks)[0] == pytest.approx(j_ref, rel=1e-12)
    scale = np.abs(h_ref).max()
    assert np.max(np.abs(grad - g_ref)) <= 1e-12 * np.abs(g_ref).max()
    assert np.max(np.abs(dense(hess) - h_ref)) <= 1e-12 * scale
    gauss_newton = dense(cost._accumulate(torque_cost.GAUSS_NEWTON, p, blocks)[2])
    assert np.max(np.abs(gauss_newton - gn_ref)) <= 1e-12 * scale
    assert np.max(np.abs(h_ref - gn_ref)) > 1e-6 * scale   # the curvature term counts


def test_the_cost_of_the_tight_arm_includes_its_passive_torque():
    # Same motion, muscles on and off: J differs by the muscles' share of eq. (3).
    attempt = _Attempt(ReachProblem(POSTURES['S1'], POSTURES['T3'], 1.0, FLEXOR_TIGHTNESS.arm,
                                    FLEXOR_TIGHTNESS.muscles, NORMAL.rom_lower,
                                    NORMAL.rom_upper), uniform(8))
    bare = _Attempt(ReachProblem(POSTURES['S1'], POSTURES['T3'], 1.0, FLEXOR_TIGHTNESS.arm, None,
                                 NORMAL.rom_lower, NORMAL.rom_upper), uniform(8))
    x = attempt.anchor
    p = attempt.path.full(x)
    for cost in (attempt.cost, bare.cost):
        blocks = cost.quadrature.blocks(p, False)[0]
        assert cost(x, 0)[0] == pytest.approx(reference(cost, p, blocks)[0], rel=1e-12)
    assert attempt.cost(x, 0)[0] > 1.5 * bare.cost(x, 0)[0]


def test_inconsistent_buffers_are_an_error_not_a_crash():
    cost = _Attempt(ReachProblem(POSTURES['S1'], POSTURES['T3'], 1.0, FLEXOR_TIGHTNESS.arm,
                                 FLEXOR_TIGHTNESS.muscles, NORMAL.rom_lower, NORMAL.rom_upper),
                    uniform(8)).cost
    blk, w = cost.quadrature.blocks(cost.path.full(np.zeros(2 * cost.path.free)), False)[0][0]
    p = np.zeros((cost.path.count, 2))
    grad, hess = np.zeros(p.size), np.zeros((12, p.size))
    arm, muscles = cost.model
    with pytest.raises(ValueError, match='segment out of range'):
        accumulate(1, arm, muscles, p, blk.node_seg + 4, w, blk.kernel_basis, grad, hess)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        accumulate(1, arm, muscles, p, blk.node_seg, w, blk.kernel_basis, grad[1:], hess)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        accumulate(1, arm, muscles, p, blk.node_seg.astype(np.int32), w, blk.kernel_basis,
                   grad, hess)
    with pytest.raises(ValueError, match='arm'):
        accumulate(1, arm[:6], muscles, p, blk.node_seg, w, blk.kernel_basis, grad, hess)
