"""
Cross-check the fast solver's optimality with an independent direct collocation.

``python -m rehab_traj_planner.paper.crosscheck [--seed N] [--cases N]``
(``make crosscheck``) draws random requests as the benchmark's sweep does,
plans each with plan_reach, and solves the same problem by Hermite-Simpson
direct collocation with CasADi and IPOPT: state (q, qd), joint acceleration
as the control, J (eq. 22) by Simpson's rule, the range of motion, the
excursion limit and the joint-speed limit as bounds at every node and
midpoint. The dynamics of eqs. (3)-(16) are written out again here in
CasADi, not taken from model/, so the check is independent of the
planner's own formulas. IPOPT starts from the plan (a local check: is there
a better path nearby?) and from the joint-space minimum-jerk path (is there
a better one elsewhere?).

CasADi is an optional extra for this check only (``pip install
casadi==3.8.2``), never a runtime dependency. The passive force of eq. (12)
is written with fmax, whose kink at l = l0 IPOPT does not treat exactly;
IPOPT may fail on such problems, which the table reports as such.
"""

import argparse
import math
import time

import numpy as np
from rehab_traj_planner.model.muscles import force_scales
from rehab_traj_planner.paper.bench import sweep_cases
from rehab_traj_planner.planning import plan_reach, PlanningError

NODES_PER_SECOND = 60    # collocation intervals per second of movement
LEAST_INTERVALS = 20
MAX_DURATION = 6.0       # s; longer reaches make IPOPT's problem large and slow


def _torque(ca, patient, q, qd, qdd):
    """Eq. (3) with eqs. (4)-(16), written again in CasADi: M qdd + C qd + B qd - tau_m."""
    arm = patient.arm
    l1 = arm.length[0]
    (m1, m2), (g1, g2), (i1, i2) = arm.mass, arm.com, arm.inertia
    alpha = i1 + i2 + m1 * g1 ** 2 + m2 * (l1 ** 2 + g2 ** 2)     # eq. (7)
    beta = m2 * l1 * g2                                           # eq. (8)
    delta = i2 + m2 * g2 ** 2                                     # eq. (9)
    b = np.reshape(arm.damping, (2, 2))                           # eq. (16)
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
    tau1 = ((alpha + 2 * beta * c2) * qdd[0] + (delta + beta * c2) * qdd[1]
            - beta * s2 * (2 * qd[0] * qd[1] + qd[1] ** 2) + b[0, 0] * qd[0] + b[0, 1] * qd[1])
    tau2 = ((delta + beta * c2) * qdd[0] + delta * qdd[1] + beta * s2 * qd[0] ** 2
            + b[1, 0] * qd[0] + b[1, 1] * qd[1])
    tau = ca.vertcat(tau1, tau2)
    muscles = patient.muscles
    if muscles is not None:
        gain, rate = force_scales(muscles.l0, muscles.f0, muscles.k_sh)
        for k in range(len(muscles.l0)):
            lever = muscles.jacobian[k]
            length = lever[0] * q[0] + lever[1] * q[1] + muscles.offset[k]     # eq. (10)
            force = gain[k] * ca.fmax(0.0, ca.exp(rate[k] * (length - muscles.l0[k])) - 1.0)
            tau = tau + ca.vertcat(lever[0], lever[1]) * force    # minus tau_m = -D^T F
    return tau


def collocation(patient, start, goal, duration, guess=None):
    """Return (J, solved, IPOPT status) of the Hermite-Simpson optimum; guess(t) -> q, qd, qdd."""
    import casadi as ca
    n = max(LEAST_INTERVALS, int(math.ceil(NODES_PER_SECOND * duration)))
    h = duration / n
    opti = ca.Opti()
    q, v, u = (opti.variable(2, n + 1) for _ in range(3))
    qm, vm, um = (opti.variable(2, n) for _ in range(3))
    cost = 0
    for k in range(n):
        opti.subject_to(qm[:, k] == (q[:, k] + q[:, k + 1]) / 2 + h / 8 * (v[:, k] - v[:, k + 1]))
        opti.subject_to(vm[:, k] == (v[:, k] + v[:, k + 1]) / 2 + h / 8 * (u[:, k] - u[:, k + 1]))
        opti.subject_to(q[:, k + 1] - q[:, k] == h / 6 * (v[:, k] + 4 * vm[:, k] + v[:, k + 1]))
        opti.subject_to(v[:, k + 1] - v[:, k] == h / 6 * (u[:, k] + 4 * um[:, k] + u[:, k + 1]))
        cost += h / 6 * (ca.sumsqr(_torque(ca, patient, q[:, k], v[:, k], u[:, k]))
                         + 4 * ca.sumsqr(_torque(ca, patient, qm[:, k], vm[:, k], um[:, k]))
                         + ca.sumsqr(_torque(ca, patient, q[:, k + 1], v[:, k + 1],
                                             u[:, k + 1])))
    opti.minimize(cost)
    opti.subject_to(q[:, 0] == start)
    opti.subject_to(q[:, n] == goal)
    opti.subject_to(v[:, 0] == 0)
    opti.subject_to(v[:, n] == 0)
    lower, upper = np.array(patient.rom_lower), np.array(patient.rom_upper)
    if patient.max_excursion > 0.0:
        lower = np.maximum(lower, np.minimum(start, goal) - patient.max_excursion)
        upper = np.minimum(upper, np.maximum(start, goal) + patient.max_excursion)
    speed = np.asarray(patient.max_joint_velocity)
    for j in range(2):
        for x in (q, qm):
            opti.subject_to(opti.bounded(lower[j], x[j, :], upper[j]))
        for x in (v, vm):
            opti.subject_to(opti.bounded(-speed[j], x[j, :], speed[j]))
    nodes = np.linspace(0.0, duration, n + 1)
    if guess is None:
        s = nodes / duration
        path = s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)          # eq. (21)'s profile
        opti.set_initial(q, (start[:, None] + np.outer(goal - start, path)))
    else:
        for times, variables in ((nodes, (q, v, u)), (nodes[:-1] + h / 2, (qm, vm, um))):
            for variable, value in zip(variables, guess(times)):
                opti.set_initial(variable, value.T)
    opti.solver('ipopt', {'print_time': False},
                {'print_level': 0, 'sb': 'yes', 'tol': 1e-10, 'max_iter': 500})
    try:
        opti.solve()
        return float(opti.value(cost)), True, 'solved'
    except RuntimeError:
        return float(opti.debug.value(cost)), False, opti.stats().get('return_status', '?')


def run(seed, count):
    """Compare plan_reach with IPOPT on random feasible requests; print a row each."""
    print(f'cross-check, seed {seed}: J of plan_reach against Hermite-Simpson + IPOPT '
          f'({NODES_PER_SECOND} intervals/s), from the plan and from joint minimum jerk')
    print(f'{"profile":<17}{"T s":>6}{"J plan":>12}{"J ipopt":>12}{"rel":>10}  ipopt')
    worse = compared = 0
    for kind, patient, start, goal, duration in sweep_cases(seed, count):
        if duration > MAX_DURATION:
            continue
        try:
            plan = plan_reach(start, goal, duration, patient)
        except PlanningError:
            continue
        began = time.perf_counter()
        runs = [collocation(patient, start, goal, duration, plan.evaluate),
                collocation(patient, start, goal, duration)]
        solved = [r for r in runs if r[1]]
        best = min((r[0] for r in solved), default=math.nan)
        rel = (plan.cost - best) / best if solved else math.nan
        status = ', '.join(r[2] for r in runs)
        compared += bool(solved)
        # HS at 60 intervals/s is itself accurate to ~1e-5 in J.
        flag = ''
        if solved and rel > 1e-4:
            worse += 1
            flag = '  <- IPOPT found a lower J'
        print(f'{kind:<17}{duration:>6.2f}{plan.cost:>12.6f}{best:>12.6f}{rel:>10.1e}  '
              f'{status} ({time.perf_counter() - began:.1f} s){flag}', flush=True)
    print(f'{compared} compared: IPOPT lower by more than 1e-4 on {worse}')
    return worse == 0


def main(argv=None):
    """Run the cross-check; exit 1 when IPOPT finds a markedly lower cost."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--seed', type=int, default=20, help='random seed (default 20)')
    parser.add_argument('--cases', type=int, default=30,
                        help='requests to draw; longer than 6 s are skipped (default 30)')
    args = parser.parse_args(argv)
    try:
        import casadi  # noqa: F401
    except ImportError:
        print('casadi is not installed: pip install casadi==3.8.2 (an optional extra)')
        return 0
    return 0 if run(args.seed, args.cases) else 1


if __name__ == '__main__':
    raise SystemExit(main())
