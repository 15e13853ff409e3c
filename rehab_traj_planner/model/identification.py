"""
Identify a patient's passive muscles from static holds (eq. 15; no rclpy).

A hold is a posture q = (th1, th2), rad, and the joint torque tau_hold the
robot needs to hold the relaxed arm there, N m. With no gravity (a planar
arm) and no motion, eq. (3) leaves tau_hold + tau_muscles = 0, so
tau_hold = tau_static = -tau_muscles = (dl/dth)^T F(l) (model-notes.md; the
robot's effort in joint_states has this sign).

The fit is a bounded nonlinear least squares (scipy.optimize.least_squares)
of eq. (15) over the muscles' l0_scale (and optionally F0). The passive
force of eq. (12) is zero below l0, so a hold that leaves a muscle slack
says nothing about its l0 and the residual has a kink wherever a hold sits
at l = l0. The fit therefore starts from several points (multi-start) and
keeps the best; identifiability is judged at the solution from the holds
that stretch each muscle past l0 and from the rank of the Jacobian there.
"""

import csv
from dataclasses import dataclass, field
import math

import numpy as np
from rehab_traj_planner.model.muscles import force_scales, MUSCLE_NAMES, N_MUSCLES, \
    passive_force, PassiveMuscles
from rehab_traj_planner.model.patient import patient_from_parameters
from scipy.optimize import least_squares

HOLD_GRID = (4, 4)            # default holds: shoulder levels x elbow levels
HOLD_MARGIN = math.radians(3.0)   # holds this far inside the range bounds
L0_SCALE_BOUNDS = (0.5, 1.6)  # searched l0_scale; above ~1.5 a muscle is slack everywhere
F0_BOUNDS = (1.0, 2000.0)     # searched F0, N
RANK_TOLERANCE = 1e-6         # relative singular value below which a direction is lost
CSV_COLUMNS = ('th1_deg', 'th2_deg', 'tau1', 'tau2')


def default_hold_postures(patient, grid=HOLD_GRID):
    """
    Return the default hold postures (rad, n x 2): a grid over the range of motion.

    Four shoulder by four elbow levels, the outer ones HOLD_MARGIN (3 deg)
    inside the range bounds, so that a trajectory to a hold need not end on
    a bound. Muscle lengths are linear in the joint angles (eq. 10), so each
    muscle is longest at a corner of the range: a muscle the grid leaves
    slack is slack over the whole range but for its last 3 degrees. Four
    levels per joint put at least two distinct stretched lengths of every
    muscle with l0_scale up to about 1.1 on the grid, and the elbow levels
    at each shoulder level separate the biarticular muscles (5, 6) from the
    single-joint ones. The order is serpentine, so a robot moves one grid
    step from each hold to the next.
    """
    grid = tuple(int(n) for n in grid)
    if len(grid) != 2 or min(grid) < 2:
        raise ValueError(f'the hold grid needs two levels or more per joint, got {list(grid)}')
    lower = patient.rom_lower + HOLD_MARGIN
    upper = patient.rom_upper - HOLD_MARGIN
    th1 = np.linspace(lower[0], upper[0], grid[0])
    th2 = np.linspace(lower[1], upper[1], grid[1])
    q = np.stack(np.meshgrid(th1, th2, indexing='ij'), axis=-1)
    q[1::2] = q[1::2, ::-1]        # serpentine order: each move to the next hold is short
    return q.reshape(-1, 2)


def holding_torque(patient, q):
    """Return the torque holding the relaxed arm at postures q (rad), eq. (15), N m."""
    q = np.asarray(q, dtype=float)
    if patient.muscles is None:
        return np.zeros(q.shape)
    return patient.muscles.static_torque(q)


def _force_l0_slope(length, l0, f0, k_sh):
    """Return dF/dl0 of eq. (12) at a fixed length, N/m (zero while slack)."""
    # F = g (exp(r (l - l0)) - 1) with r = 2 Ksh / l0: d[r (l - l0)]/dl0 = -r l / l0.
    gain, rate = force_scales(l0, f0, k_sh)
    stretched = length >= l0
    growth = np.exp(np.where(stretched, rate * (length - l0), 0.0))
    return np.where(stretched, -gain * growth * rate * length / l0, 0.0)


@dataclass(frozen=True)
class HoldModel:
    """Eq. (15) for all six muscles of one arm, as a function of l0_scale and F0."""

    lever: np.ndarray      # dl/dth, 6 x 2
    offset: np.ndarray     # eq. (10) constants, 6
    l0_normal: np.ndarray  # 6, m
    k_sh: float

    @classmethod
    def of(cls, patient):
        """Build the model of a patient's arm (geometry, l0,normal and K_sh)."""
        full = PassiveMuscles.build(patient.arm, [True] * N_MUSCLES, [1.0] * N_MUSCLES,
                                    patient.f0, patient.k_sh)
        return cls(full.jacobian, full.offset, full.l0, patient.k_sh)

    def lengths(self, q):
        """Return the six muscle lengths at postures q, m (n x 6)."""
        return np.asarray(q, dtype=float) @ self.lever.T + self.offset

    def torque(self, q, enabled, l0_scale, f0):
        """Return the holding torque of the enabled muscles, (dl/dth)^T F, N m (n x 2)."""
        force, _ = passive_force(self.lengths(q), np.asarray(l0_scale) * self.l0_normal, f0,
                                 self.k_sh)
        return (force * np.asarray(enabled, dtype=float)) @ self.lever

    def partials(self, q, enabled, l0_scale, f0):
        """Return d tau_hold / d l0_scale and d tau_hold / d F0, each n x 2 x 6."""
        length = self.lengths(q)
        l0 = np.asarray(l0_scale) * self.l0_normal
        on = np.asarray(enabled, dtype=float)
        force, _ = passive_force(length, l0, f0, self.k_sh)
        d_scale = _force_l0_slope(length, l0, f0, self.k_sh) * self.l0_normal * on
        d_f0 = force / np.asarray(f0, dtype=float) * on          # F is linear in F0
        return (np.einsum('nk,ki->nik', d_scale, self.lever),
                np.einsum('nk,ki->nik', d_f0, self.lever))


@dataclass
class Identification:
    """
    The identified passive muscles, their uncertainties and the residual report.

    ``names`` are the fitted parameters ('muscles.l0_scale[i]', 'muscles.f0[i]'),
    ``values`` their estimates, ``covariance`` s^2 (J^T J)^-1 at the solution
    with s^2 the residual variance, and ``uncertainty`` one standard
    deviation from it (nan where not identifiable).
    ``stretched`` counts the holds that stretch each muscle past l0 at the
    solution. ``parameters`` is the complete identified profile (flat ROS 2
    names) and ``patient`` the Patient built from it.
    """

    names: list
    values: np.ndarray
    uncertainty: np.ndarray
    covariance: np.ndarray
    identifiable: np.ndarray
    stretched: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    residuals: np.ndarray
    rank: int
    sigma: float
    dof: int
    warnings: list
    parameters: dict = field(repr=False)
    patient: object = field(repr=False)
    cost: float = 0.0

    @property
    def rms_residual(self):
        """RMS residual per joint, N m (2,)."""
        return np.sqrt(np.mean(self.residuals ** 2, axis=0))

    @property
    def max_residual(self):
        """Largest absolute residual, N m."""
        return float(np.max(np.abs(self.residuals)))

    def table(self):
        """Return the fitted table with uncertainties, the residual report and warnings."""
        lines = [f'{"parameter":<24} {"muscle":<22} {"value":>10} {"+-":>9} '
                 f'{"holds stretched":>15}']
        for name, value, sd, ok in zip(self.names, self.values, self.uncertainty,
                                       self.identifiable):
            muscle = int(name.split('[')[1].rstrip(']'))
            spread = f'{sd:9.4f}' if ok and math.isfinite(sd) else f'{"n/a":>9}'
            lines.append(f'{name:<24} {MUSCLE_NAMES[muscle]:<22} {value:10.4f} {spread} '
                         f'{int(self.stretched[muscle]):15d}')
        rms = self.rms_residual
        lines.append(f'{self.q.shape[0]} holds; residual RMS {rms[0]:.4f} N m (shoulder), '
                     f'{rms[1]:.4f} N m (elbow), max {self.max_residual:.4f} N m; '
                     f's = {self.sigma:.4f} N m on {self.dof} degrees of freedom; '
                     f'rank {self.rank} of {len(self.names)}')
        lines.extend(f'warning: {w}' for w in self.warnings)
        return '\n'.join(lines)

    def as_dict(self):
        """Return a JSON-ready summary (SI units)."""
        return {'parameters': {n: float(v) for n, v in zip(self.names, self.values)},
                'uncertainty': {n: float(u) if math.isfinite(u) else None
                                for n, u in zip(self.names, self.uncertainty)},
                'identifiable': {n: bool(i) for n, i in zip(self.names, self.identifiable)},
                'holds_stretched': self.stretched.astype(int).tolist(),
                'rms_residual': self.rms_residual.tolist(), 'max_residual': self.max_residual,
                'sigma': self.sigma if math.isfinite(self.sigma) else None, 'dof': self.dof,
                'rank': self.rank,
                'warnings': list(self.warnings),
                'muscles.enabled': list(self.parameters['muscles.enabled']),
                'muscles.l0_scale': list(self.parameters['muscles.l0_scale']),
                'muscles.f0': list(self.parameters['muscles.f0'])}


def _check_holds(q, tau):
    q = np.asarray(q, dtype=float)
    tau = np.asarray(tau, dtype=float)
    if q.ndim != 2 or q.shape[1] != 2 or tau.shape != q.shape:
        raise ValueError(f'holds need postures and torques of shape (n, 2), got {q.shape} and '
                         f'{tau.shape}')
    if q.shape[0] == 0:
        raise ValueError('no holds to identify from')
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
        raise ValueError('hold postures and torques must be finite')
    return q, tau


def _starts(n_scale, f0, count, seed):
    """Multi-start points: uniform scales across the bounds, then seeded random ones."""
    low, high = L0_SCALE_BOUNDS
    points = [np.full(n_scale, s) for s in (0.8, 0.95, 1.1)]
    rng = np.random.default_rng(seed)
    points += [rng.uniform(0.75, 1.25, n_scale) for _ in range(max(0, count - len(points)))]
    return [np.concatenate((np.clip(p, low, high), f0)) for p in points]


class _Fit:
    """One bounded least-squares problem: the fitted muscles' l0_scale (and F0)."""

    def __init__(self, model, q, tau, enabled, scale, f0, fitted, fit_f0):
        self.model, self.q, self.tau = model, q, tau
        self.enabled, self.scale, self.f0 = enabled, scale, f0
        self.fitted, self.fit_f0 = fitted, fit_f0
        k = len(fitted)
        self.low = [L0_SCALE_BOUNDS[0]] * k + ([F0_BOUNDS[0]] * k if fit_f0 else [])
        self.high = [L0_SCALE_BOUNDS[1]] * k + ([F0_BOUNDS[1]] * k if fit_f0 else [])
        self.names = [f'muscles.l0_scale[{m}]' for m in fitted]
        self.names += [f'muscles.f0[{m}]' for m in fitted] if fit_f0 else []
        self.muscle_of = np.array(fitted * (2 if fit_f0 else 1), dtype=int)

    def unpack(self, theta):
        """Return the six l0_scale and F0 with theta's values in place."""
        k = len(self.fitted)
        scale, f0 = self.scale.copy(), self.f0.copy()
        scale[self.fitted] = theta[:k]
        if self.fit_f0:
            f0[self.fitted] = theta[k:]
        return scale, f0

    def residual(self, theta):
        """Return the model minus the measured holding torque, N m, flattened."""
        return (self.model.torque(self.q, self.enabled, *self.unpack(theta)) - self.tau).ravel()

    def jacobian(self, theta):
        """Return the Jacobian d residual / d theta (2n x p)."""
        d_scale, d_f0 = self.model.partials(self.q, self.enabled, *self.unpack(theta))
        cols = [d_scale[..., self.fitted]] + ([d_f0[..., self.fitted]] if self.fit_f0 else [])
        return np.concatenate(cols, axis=-1).reshape(self.tau.size, -1)

    def solve(self, starts):
        """Run least_squares from each start; return the lowest-cost result."""
        best = None
        for x0 in starts:
            fit = least_squares(self.residual, x0, jac=self.jacobian,
                                bounds=(self.low, self.high), method='trf', x_scale='jac',
                                xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
            if best is None or fit.cost < best.cost:
                best = fit
        return best


def identify(q, tau, base, muscles=None, fit_f0=False, starts=6, seed=0,
             name='identified'):
    """
    Fit the passive muscles of ``base`` (a Patient) to holds q (rad) and tau (N m), n x 2.

    ``muscles`` lists the muscle indices fitted (default: all six, each
    enabled); the others keep the base profile's values. ``fit_f0`` also fits
    their F0 (else held at the base profile's, Table 3 by default). A fitted
    muscle whose torque stays below twice the residual noise at every hold is
    indistinguishable from a slack one: it is dropped and the rest refitted.
    Returns an Identification whose profile is ``base`` with the fitted muscles.
    """
    q, tau = _check_holds(q, tau)
    fitted = list(range(N_MUSCLES)) if muscles is None else sorted({int(m) for m in muscles})
    if not fitted or not all(0 <= m < N_MUSCLES for m in fitted):
        raise ValueError(f'muscles to fit must be indices 0..{N_MUSCLES - 1}, got {muscles}')
    model = HoldModel.of(base)
    enabled = np.array(base.muscles_enabled, dtype=bool)
    enabled[fitted] = True
    f0 = np.array(base.f0, dtype=float)
    problem = _Fit(model, q, tau, enabled, np.array(base.l0_scale, dtype=float), f0, fitted,
                   fit_f0)
    fit = problem.solve(_starts(len(fitted), f0[fitted] if fit_f0 else [], starts, seed))
    weak = _weak_muscles(problem, fit)
    if weak:
        keep = [m for m in fitted if m not in weak]
        scale, f0 = problem.unpack(fit.x)
        enabled = enabled.copy()
        enabled[weak] = False
        problem = _Fit(model, q, tau, enabled, scale, f0, keep, fit_f0)
        if keep:
            x0 = np.concatenate((scale[keep], f0[keep] if fit_f0 else []))
            fit = problem.solve([x0])
    return _report(problem, fit, fitted, weak, base, name)


def _weak_muscles(problem, fit):
    """Return the fitted muscles whose holding torque stays below twice the residual noise."""
    residuals = fit.fun
    dof = residuals.size - len(problem.names)
    if dof <= 0:
        return []
    noise = math.sqrt(float(residuals @ residuals) / dof)
    scale, f0 = problem.unpack(fit.x)
    force, _ = passive_force(problem.model.lengths(problem.q),
                             scale * problem.model.l0_normal, f0, problem.model.k_sh)
    peak = np.max(force * np.linalg.norm(problem.model.lever, axis=1), axis=0)
    return [m for m in problem.fitted if 0.0 < peak[m] < 2.0 * noise]


class _Empty:
    """The result of fitting nothing (every muscle dropped)."""

    def __init__(self, problem):
        self.x = np.zeros(0)
        self.fun = problem.residual(self.x)
        self.cost = 0.5 * float(self.fun @ self.fun)
        self.active_mask = np.zeros(0, dtype=int)


def _report(problem, fit, requested, weak, base, name):
    """Judge identifiability, the uncertainties and the profile at the solution."""
    if not problem.fitted:
        fit = _Empty(problem)
    theta = fit.x
    scale, f0 = problem.unpack(theta)
    model, q = problem.model, problem.q
    lengths = model.lengths(q)
    stretched = np.sum(lengths > scale * model.l0_normal, axis=0)
    stretched[weak] = 0
    names, muscle_of = problem.names, problem.muscle_of
    warnings = []
    slack = [m for m in requested if stretched[m] == 0]
    for m in slack:
        bound = float(np.max(lengths[:, m]) / model.l0_normal[m])
        why = ('its passive torque stays below twice the residual noise at every hold, so it '
               'cannot be told from a slack muscle' if m in weak else
               'no hold stretches it past l0, so its l0_scale cannot be identified')
        warnings.append(f'{MUSCLE_NAMES[m]} (muscle {m + 1}): {why} (any l0_scale >= '
                        f'{bound:.3f} leaves it slack at every hold); it is left out of the '
                        'profile (muscles.enabled false)')
    jac = problem.jacobian(theta) if names else np.zeros((q.size, 0))
    informed = np.array([stretched[m] > 0 for m in muscle_of], dtype=bool)
    if problem.fit_f0:
        for m in problem.fitted:
            if 0 < stretched[m] < 2:
                warnings.append(f'{MUSCLE_NAMES[m]} (muscle {m + 1}): one hold stretches it, '
                                'too few to tell its F0 from its l0')
    identifiable = informed.copy()
    rank = 0
    cols = np.flatnonzero(informed)
    if cols.size:
        sub = jac[:, cols]
        _, sv, vt = np.linalg.svd(sub / np.linalg.norm(sub, axis=0), full_matrices=False)
        lost = sv < RANK_TOLERANCE * sv[0]
        rank = int(np.sum(~lost))
        if np.any(lost):
            bad = cols[np.any(np.abs(vt[lost]) > 0.1, axis=0)]
            identifiable[bad] = False
            warnings.append('the holds cannot tell apart ' + ', '.join(
                f'{names[i]} ({MUSCLE_NAMES[muscle_of[i]]})' for i in bad)
                + f': the Jacobian has rank {rank} of {cols.size}; add holds that stretch '
                'these muscles at different lengths')
    residuals = fit.fun.reshape(-1, 2)
    dof = residuals.size - int(np.sum(informed))
    sigma = math.sqrt(float(np.sum(residuals ** 2)) / dof) if dof > 0 else math.nan
    if dof <= 0:
        warnings.append('as many fitted parameters as torque values: no residual variance, '
                        'so no uncertainty; add holds')
    covariance = np.full((len(names), len(names)), math.nan)
    good = np.flatnonzero(identifiable)
    if good.size and dof > 0:
        sub = jac[:, good]
        # The linearised fit's covariance s^2 (J^T J)^-1 at the solution.
        covariance[np.ix_(good, good)] = sigma ** 2 * np.linalg.inv(sub.T @ sub)
    at_bound = [names[i] for i in good if fit.active_mask[i] != 0]
    if at_bound:
        warnings.append('at a search bound (the estimate may lie beyond it): '
                        + ', '.join(at_bound))
    profile_enabled = problem.enabled.copy()
    profile_enabled[slack] = False
    params = dict(base.parameters)
    params.update({'patient_name': name, 'muscles.enabled': profile_enabled.tolist(),
                   'muscles.l0_scale': [float(v) for v in scale],
                   'muscles.f0': [float(v) for v in f0]})
    # Report every requested parameter; the dropped muscles' with no uncertainty.
    full = _Fit(model, q, problem.tau, problem.enabled, scale, f0, requested, problem.fit_f0)
    where = [full.names.index(n) for n in names]
    values = np.concatenate((scale[requested], f0[requested] if problem.fit_f0 else []))
    spread = np.full((len(full.names),) * 2, math.nan)
    spread[np.ix_(where, where)] = covariance
    known = np.zeros(len(full.names), dtype=bool)
    known[where] = identifiable
    return Identification(names=full.names, values=values,
                          uncertainty=np.sqrt(np.diag(spread)), covariance=spread,
                          identifiable=known, stretched=stretched, q=q, tau=problem.tau,
                          residuals=residuals, rank=rank, sigma=sigma, dof=dof,
                          warnings=warnings, parameters=params,
                          patient=patient_from_parameters(params), cost=float(fit.cost))


def read_holds_csv(path):
    """
    Read holds from a CSV file with columns th1_deg,th2_deg,tau1,tau2.

    Angles in degrees (for humans), torques in N m as the robot holds the
    relaxed arm (tau_static, eq. 15). Returns q (rad) and tau (N m), n x 2.
    """
    try:
        with open(path, newline='', encoding='utf-8') as stream:
            rows = list(csv.reader(stream))
    except OSError as err:
        raise ValueError(f'cannot read holds file {path}: {err.strerror}') from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows or tuple(c.strip() for c in rows[0]) != CSV_COLUMNS:
        raise ValueError(f'{path}: the first line must be the header {",".join(CSV_COLUMNS)}')
    values = []
    for line, row in enumerate(rows[1:], start=2):
        try:
            if len(row) != 4:
                raise ValueError
            values.append([float(c) for c in row])
        except ValueError:
            raise ValueError(f'{path}, line {line}: expected four numbers, got '
                             f'{",".join(row)!r}') from None
    if not values:
        raise ValueError(f'{path}: no holds after the header')
    data = np.array(values)
    if not np.all(np.isfinite(data)):
        raise ValueError(f'{path}: every value must be finite')
    return np.radians(data[:, :2]), data[:, 2:]


def write_holds_csv(path, q, tau):
    """Write holds (q in rad, tau in N m) in read_holds_csv's format."""
    q, tau = _check_holds(q, tau)
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(CSV_COLUMNS)
        for (a, b), (t1, t2) in zip(np.degrees(q), tau):
            writer.writerow([repr(float(a)), repr(float(b)), repr(float(t1)), repr(float(t2))])
