"""The compiled pass of the spline torque cost (_torque_kernel.c) against model.dynamics."""

import multiprocessing

import numpy as np
import pytest
from rehab_traj_planner.model.arm import ArmParameters
from rehab_traj_planner.model.dynamics import inverse_dynamics, inverse_dynamics_curvature, \
    inverse_dynamics_partials
from rehab_traj_planner.model.muscles import PAPER_F0, passive_force, PassiveMuscles
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, NORMAL
from rehab_traj_planner.model.postures import POSTURES
from rehab_traj_planner.solvers import _torque_kernel, torque_cost
from rehab_traj_planner.solvers._torque_kernel import accumulate, crossings, node_basis
from rehab_traj_planner.solvers.fast import _Attempt
from rehab_traj_planner.solvers.problem import ReachProblem
from rehab_traj_planner.solvers.spline import gauss, uniform


def dense(band):
    """Upper band storage (row BAND - k holds superdiagonal k) to a dense symmetric matrix."""
    top = band.shape[0] - 1
    n = band.shape[1]
    out = np.zeros((n, n))
    for k in range(top + 1):
        idx = np.arange(n - k)
        out[idx, idx + k] = out[idx + k, idx] = band[top - k, k:]
    return out


def quadrature_nodes(path, crossings):
    """Gauss nodes on every segment, or on each piece between its crossings: seg, x, weight."""
    xg, wg = gauss(torque_cost.quadrature_nodes(path.problem))
    seg, x, w = [], [], []
    for s in range(path.segments):
        cuts = np.concatenate(([0.0], np.sort(crossings[1][crossings[0] == s]), [1.0]))
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            seg.append(np.full(xg.size, s))
            x.append(lo + (hi - lo) * xg)
            w.append((hi - lo) * path.h[s] * wg)
    return np.concatenate(seg), np.concatenate(x), np.concatenate(w)


def reference(cost, p):
    """J, gradient, Hessian and Gauss-Newton from eq. (3)'s partials and a dense lift per node."""
    path = cost.path
    problem = path.problem
    crossings = cost.quadrature.crossings(p)
    seg, x, w = quadrature_nodes(path, crossings)
    basis = np.stack(path.basis(seg, x, 3), axis=1)                 # (n, 3 orders, 6)
    size = p.size
    lift = np.zeros((seg.size, 6, size))                            # z = lift @ p.ravel()
    for o in range(3):
        for a in range(6):
            for jnt in range(2):
                lift[np.arange(seg.size), 2 * o + jnt, 2 * (seg + a) + jnt] = basis[:, o, a]
    z = lift @ p.ravel()
    q, qd, qdd = z[:, 0:2], z[:, 2:4], z[:, 4:6]
    tau, dq, dqd, mass = inverse_dynamics_partials(problem.arm, q, qd, qdd, problem.muscles)
    d = np.concatenate((dq, dqd, mass), axis=2) @ lift             # d tau / dP, (n, 2, size)
    curv = inverse_dynamics_curvature(problem.arm, q, qd, qdd, 2.0 * w[:, None] * tau,
                                      problem.muscles)
    cost_value = np.sum(w * np.sum(tau ** 2, axis=1))
    grad = 2.0 * np.einsum('n,ni,nip->p', w, tau, d)
    gn = 2.0 * np.einsum('n,nip,niq->pq', w, d, d)
    hess = gn + np.einsum('nzp,nzy,nyq->pq', lift, curv, lift)
    # The moving split points: at a crossing of muscle m, d tau/dP jumps by
    # k D_m^T (D_m B) (k = dF/dl at l0+, eq. 12), and the crossing moves by -(D_m B)/(dl/dt).
    if crossings[0].size:
        mus = problem.muscles
        cs, cx, cm = crossings
        cb = np.stack(path.basis(cs, cx, 3), axis=1)
        cz = np.einsum('noa,naj->noj', cb, p[cs[:, None] + np.arange(6)])
        ctau = inverse_dynamics(problem.arm, cz[:, 0], cz[:, 1], cz[:, 2], mus)
        kink = passive_force(mus.l0, mus.l0, mus.f0, mus.k_sh)[1][cm]
        lever = mus.jacobian[cm]
        for i in range(cs.size):
            dl = np.zeros(size)
            for a in range(6):
                dl[2 * (cs[i] + a):2 * (cs[i] + a) + 2] = cb[i, 0, a] * lever[i]
            scale = 2.0 * kink[i] * (ctau[i] @ lever[i]) / abs(lever[i] @ cz[i, 1])
            hess += scale * np.outer(dl, dl)
    return cost_value, grad, hess, gn


def random_problem(rng, patient, duration=1.2):
    """Return a reach on an arm with random asymmetric damping and a random muscle subset."""
    damping = ((0.05 + 0.1 * rng.random(), 0.02), (0.01, 0.04 + 0.1 * rng.random()))
    arm = ArmParameters(damping=damping)
    enabled = rng.random(6) < 0.7
    enabled[rng.integers(6)] = True
    muscles = PassiveMuscles.build(arm, enabled, rng.uniform(0.8, 1.1, 6),
                                   rng.uniform(0.5, 2.0, 6) * np.array(PAPER_F0), 1.0)
    return ReachProblem(POSTURES['S1'], POSTURES['T3'], duration, arm,
                        muscles if patient else None, NORMAL.rom_lower, NORMAL.rom_upper)


@pytest.mark.parametrize('seed, duration', [(0, 1.2), (1, 1.2), (2, 1.2), (3, 3.0)])
@pytest.mark.parametrize('with_muscles', [False, True])
def test_compiled_pass_matches_the_dynamics_model(seed, duration, with_muscles):
    # 3 s: a slow reach's quadrature (torque_cost.SLOW_NODES per segment or piece)
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, with_muscles, duration)
    attempt = _Attempt(problem, uniform(7))
    cost = attempt.cost
    x = attempt.anchor + 0.1 * rng.standard_normal(attempt.anchor.size)
    p = attempt.path.full(x)
    if with_muscles:
        assert cost.quadrature.crossings(p)[0].size > 0    # pieces and split points count
    j_ref, g_ref, h_ref, gn_ref = reference(cost, p)
    value, grad, hess = cost.accumulate(torque_cost.EXACT, p)
    assert value == pytest.approx(j_ref, rel=1e-12)
    assert cost.accumulate(torque_cost.VALUE, p)[0] == pytest.approx(j_ref, rel=1e-12)
    scale = np.abs(h_ref).max()
    assert np.max(np.abs(grad - g_ref)) <= 1e-12 * np.abs(g_ref).max()
    assert np.max(np.abs(dense(hess) - h_ref)) <= 1e-11 * scale
    gauss_newton = dense(cost.accumulate(torque_cost.GAUSS_NEWTON, p)[2])
    assert np.max(np.abs(gauss_newton - gn_ref)) <= 1e-12 * scale
    assert np.max(np.abs(h_ref - gn_ref)) > 1e-6 * scale   # the curvature term counts


def _record_argument(monkeypatch, index):
    """Return the list that the compiled pass's argument ``index`` is appended to, call by call."""
    seen = []
    compiled = torque_cost._torque_kernel.accumulate
    monkeypatch.setattr(torque_cost._torque_kernel, 'accumulate',
                        lambda *args: seen.append(args[index]) or compiled(*args))
    return seen


@pytest.mark.parametrize('seed, duration', [(0, 1.2), (3, 3.0)])
def test_an_exact_pass_after_a_value_pass_at_its_point_gives_the_same_bits(
        monkeypatch, seed, duration):
    # The exact pass reads back the value pass's crossings and node states (its trace).
    rng = np.random.default_rng(seed)
    attempt = _Attempt(random_problem(rng, True, duration), uniform(7))
    cost = attempt.cost
    x = attempt.anchor + 0.1 * rng.standard_normal(attempt.anchor.size)
    y = x + 0.05 * rng.standard_normal(x.size)
    p, q = attempt.path.full(x), attempt.path.full(y)
    assert cost.quadrature.crossings(p)[0].size > 0
    fresh = cost.accumulate(torque_cost.EXACT, p)
    fresh_y = cost.accumulate(torque_cost.EXACT, q)
    kept = _record_argument(monkeypatch, 11)
    assert cost(x, 0)[0] == fresh[0]
    at_x = cost(x)
    assert kept[-1]
    assert at_x[0] == fresh[0] and np.array_equal(at_x[1], fresh[1][cost.free])
    assert np.array_equal(at_x[2], fresh[2][:, cost.free])
    # A value pass at x serves the exact one at x only, even when it is not the last call.
    cost(x, 0)
    at_y = cost(y)
    assert not kept[-1]
    assert at_y[0] == fresh_y[0] and np.array_equal(at_y[2], fresh_y[2][:, cost.free])
    cost(x, 0)
    cost.accumulate(torque_cost.VALUE, q)
    value = cost.accumulate(torque_cost.EXACT, p)[0]
    assert value == fresh[0] and not kept[-1]


@pytest.fixture
def kernel_settings():
    """Restore the kernel's threads and split after a test."""
    threads = _torque_kernel.threads()
    yield
    _torque_kernel.set_threads(threads)
    _torque_kernel.set_split(_torque_kernel.PARALLEL_SEGMENTS)


def _long_pass_point(seed=5, segments=3 * _torque_kernel.PARALLEL_SEGMENTS):
    """Return a cost on enough segments for two halves, and a point whose path crosses l0."""
    rng = np.random.default_rng(seed)
    attempt = _Attempt(random_problem(rng, True, 6.0), uniform(segments))
    x = attempt.anchor + 0.1 * rng.standard_normal(attempt.anchor.size)
    assert attempt.cost.quadrature.crossings(attempt.path.full(x))[0].size > 2
    return attempt.cost, x


def _every_mode(cost, x):
    """Return J alone, then J, gradient, Hessian (from the value pass) and Gauss-Newton."""
    value = cost(x, 0)[0]
    terms = cost(x)
    return value, terms[0], terms[1], terms[2], terms[3]()


def test_a_long_pass_in_two_halves_is_the_pass_in_one(kernel_settings):
    # The second half's sums apart, then added: the same J and derivatives to rounding.
    cost, x = _long_pass_point()
    halves = _every_mode(cost, x)
    _torque_kernel.set_split(10 ** 9)
    whole = _every_mode(cost, x)
    assert halves[0] == pytest.approx(whole[0], rel=1e-13)
    assert halves[1] == pytest.approx(whole[1], rel=1e-13)
    for a, b in zip(halves[2:], whole[2:]):
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))
    # The halves' sums are added in another order: not the same bits (else one pass ran).
    assert halves[1] != whole[1] or not np.array_equal(halves[3], whole[3])


def test_a_long_pass_gives_the_same_bits_with_one_thread_or_two(kernel_settings):
    cost, x = _long_pass_point(6)
    _torque_kernel.set_threads(2)
    two = _every_mode(cost, x)
    _torque_kernel.set_threads(1)
    one = _every_mode(cost, x)
    assert two[0] == one[0] and two[1] == one[1]
    assert all(np.array_equal(a, b) for a, b in zip(two[2:], one[2:]))
    with pytest.raises(ValueError, match='1 or 2'):
        _torque_kernel.set_threads(3)
    with pytest.raises(ValueError, match='at least 2'):
        _torque_kernel.set_split(1)


@pytest.mark.parametrize('duration, split', [(torque_cost.LONG_REACH, torque_cost.LONG_SPLIT),
                                             (0.9 * torque_cost.LONG_REACH, 0)])
def test_only_long_reaches_split_their_short_passes(monkeypatch, duration, split):
    # A long reach's coarse passes (16-47 segments) run in two halves too; a shorter
    # reach's passes keep the kernel's default (PARALLEL_SEGMENTS), which spares the
    # short reaches' ROS replies the worker's polling.
    rng = np.random.default_rng(8)
    attempt = _Attempt(random_problem(rng, True, duration), uniform(24))
    calls = _record_argument(monkeypatch, 12)
    attempt.cost(attempt.anchor, 0)
    attempt.cost(attempt.anchor)
    assert calls == [split, split]


def _plan_cost(seed):
    cost, x = _long_pass_point(seed)
    return cost(x)[0]


def test_a_forked_process_plans_with_its_own_worker(kernel_settings):
    # Threads do not survive fork: the child must not wait for the parent's worker.
    _torque_kernel.set_threads(2)
    here = _plan_cost(7)
    with multiprocessing.get_context('fork').Pool(1) as pool:
        there = pool.apply_async(_plan_cost, (7,)).get(timeout=60)
    assert there == here


def test_a_value_pass_without_room_for_its_trace_keeps_none():
    rng = np.random.default_rng(0)
    attempt = _Attempt(random_problem(rng, True), uniform(7))
    cost = attempt.cost
    p = attempt.path.full(attempt.anchor + 0.1 * rng.standard_normal(attempt.anchor.size))
    grad, hess = np.zeros(p.size), np.zeros((12, p.size))
    args = (cost.arm, cost.muscles, p, cost.path.coef, cost.path.h, cost.quadrature.gauss,
            cost.quadrature.table)
    trace = np.zeros(20)                     # room for a few nodes only
    value = accumulate(torque_cost.VALUE, *args, np.empty(0), np.empty(0), trace, False)
    assert trace[0] == -1.0
    assert value == cost.accumulate(torque_cost.VALUE, p)[0]
    with pytest.raises(ValueError, match='no value pass kept'):
        accumulate(torque_cost.EXACT, *args, grad, hess, trace, True)
    with pytest.raises(ValueError, match='no value pass kept'):
        accumulate(torque_cost.EXACT, *args, grad, hess, np.empty(0), True)


@pytest.mark.parametrize('seed', [3, 4])
def test_crossings_are_where_a_muscle_length_meets_l0(seed):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, True)
    attempt = _Attempt(problem, uniform(9))
    path = attempt.path
    p = path.full(attempt.anchor + 0.2 * rng.standard_normal(attempt.anchor.size))
    seg, x, muscle = attempt.cost.quadrature.crossings(p)
    mus = problem.muscles
    # At each crossing l = l0, and the crossings are sorted in time.
    q = path.values(p, seg, path.basis(seg, x, 1))[0]
    assert np.abs(np.sum(q * mus.jacobian[muscle], axis=1) + mus.offset[muscle]
                  - mus.l0[muscle]) == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(path.starts[seg] + x * path.h[seg]) >= 0.0)
    # As many as the sign changes of l - l0 on a dense grid.
    t = np.linspace(0.0, path.tf, 20001)
    stretch = mus.lengths(path.piecewise(p, 1)(t)) - mus.l0
    assert seg.size == np.sum(stretch[1:] * stretch[:-1] < 0.0) > 2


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
        assert cost(x, 0)[0] == pytest.approx(reference(cost, p)[0], rel=1e-12)
    assert attempt.cost(x, 0)[0] > 1.5 * bare.cost(x, 0)[0]


def test_inconsistent_buffers_are_an_error_not_a_crash():
    cost = _Attempt(ReachProblem(POSTURES['S1'], POSTURES['T3'], 1.0, FLEXOR_TIGHTNESS.arm,
                                 FLEXOR_TIGHTNESS.muscles, NORMAL.rom_lower, NORMAL.rom_upper),
                    uniform(8)).cost
    p = np.zeros((cost.path.count, 2))
    grad, hess = np.zeros(p.size), np.zeros((12, p.size))
    coef, h, nodes = cost.path.coef, cost.path.h, cost.quadrature.gauss
    table = cost.quadrature.table
    with pytest.raises(ValueError, match='inconsistent sizes'):
        accumulate(1, cost.arm, cost.muscles, p[1:], coef, h, nodes, table, grad, hess)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        accumulate(1, cost.arm, cost.muscles, p, coef, h, nodes, table, grad[1:], hess)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        accumulate(1, cost.arm, cost.muscles, p, coef, h, nodes[1:], table, grad, hess)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        accumulate(1, cost.arm, cost.muscles, p, coef, h, nodes, table[1:], grad, hess)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        node_basis(coef, h, nodes, np.empty((len(h), 4, 3, 6)))
    with pytest.raises(ValueError, match='arm'):
        accumulate(1, cost.arm[:6], cost.muscles, p, coef, h, nodes, table, grad, hess)
    with pytest.raises(ValueError, match='muscles'):
        accumulate(1, cost.arm, cost.muscles.ravel()[:-1], p, coef, h, nodes, table, grad,
                   hess)
    out = np.empty(3, dtype=np.int64)
    with pytest.raises(ValueError, match='inconsistent sizes'):
        crossings(cost.muscles, p, coef, out, np.empty(3), out)
