"""The interior point's compiled vector work (_interior_kernel.c) against dense NumPy/SciPy."""

import numpy as np
import pytest
from rehab_traj_planner.solvers import _interior_kernel
from rehab_traj_planner.solvers.interior import _solve_band, _to_boundary
from rehab_traj_planner.solvers.spline import BAND
from scipy.linalg import solve


def spd_band(n, seed):
    """Return a random SPD matrix of bandwidth BAND, dense and in upper band storage."""
    rng = np.random.default_rng(seed)
    low = np.tril(np.triu(rng.normal(size=(n, n)), -BAND), 0)   # lower, bandwidth BAND
    np.fill_diagonal(low, rng.uniform(4.0, 6.0, n))          # well conditioned
    dense = low @ low.T                                       # SPD, bandwidth BAND
    band = np.zeros((BAND + 1, n))
    for i in range(n):
        for j in range(i, min(n, i + BAND + 1)):
            band[BAND + i - j, j] = dense[i, j]
    return dense, band


@pytest.mark.parametrize('n', [1, 5, BAND + 1, 40, 301])
def test_band_solve_is_the_dense_solution(n):
    dense, band = spd_band(n, n)
    rhs = np.random.default_rng(7).normal(size=n)
    before = band.copy()
    step = _solve_band(band, rhs)
    expected = solve(dense, rhs, assume_a='pos')
    assert np.abs(step - expected).max() <= 1e-10 * np.abs(expected).max()
    assert np.array_equal(band, before)        # the caller's band is reused by the shifts


def test_band_solve_refuses_a_matrix_that_is_not_positive_definite():
    dense, band = spd_band(30, 3)
    rhs = np.ones(30)
    indefinite = band.copy()
    indefinite[BAND, 17] = -abs(indefinite[BAND, 17])   # A[17, 17] < 0
    assert _solve_band(indefinite, rhs) is None
    singular = band.copy()
    singular[:, :] = 0.0                                # A = 0: the first pivot is 0
    assert _solve_band(singular, rhs) is None
    poisoned = band.copy()
    poisoned[BAND - 1, 20] = np.nan
    assert _solve_band(poisoned, rhs) is None
    assert _solve_band(band, np.full(30, np.inf)) is None   # a solution that is not finite


def test_band_solve_checks_its_buffers():
    _, band = spd_band(10, 1)
    with pytest.raises(ValueError):
        _interior_kernel.band_solve(band[:, :9].copy(), np.ones(10), np.empty(10))
    with pytest.raises(ValueError):
        _interior_kernel.band_solve(band, np.ones(10), np.empty(9))


def test_fraction_to_the_boundary_is_the_largest_safe_step():
    rng = np.random.default_rng(11)
    v = rng.uniform(0.1, 1.0, 200)
    dv = rng.normal(0.0, 3.0, 200)
    rows = rng.random(200) < 0.6
    shrinking = rows & (dv < 0.0)
    expected = min(1.0, 0.995 * np.min(v[shrinking] / -dv[shrinking]))
    assert _to_boundary(v, dv, rows) == expected
    assert _to_boundary(v, dv) == min(1.0, 0.995 * np.min(v[dv < 0.0] / -dv[dv < 0.0]))
    # The step it allows keeps 0.5 % of every flagged slack, and one of them to 0.5 %.
    kept = (v + expected * dv)[rows] / v[rows]
    if expected < 1.0:
        assert kept.min() == pytest.approx(0.005, abs=1e-12)
    assert _to_boundary(v, np.abs(dv)) == 1.0              # no slack shrinks: a full step
    assert _to_boundary(v, -np.abs(dv), np.zeros(200, dtype=bool)) == 1.0
    assert _to_boundary(np.empty(0), np.empty(0)) == 1.0


def test_keep_inside_clips_each_variable_toward_its_bounds_only():
    rng = np.random.default_rng(5)
    lower = np.array([-1.0, -np.inf, 0.0, -np.inf, -2.0])
    upper = np.array([1.0, 3.0, np.inf, np.inf, -1.0])
    start = np.array([0.0, 2.0, 1.0, 5.0, -1.5])
    step = rng.normal(0.0, 10.0, 5)
    x = start + 0.7 * step
    out = np.empty(5)
    _interior_kernel.keep_inside(start, step, 0.7, lower, upper, 0.005, out)
    with np.errstate(invalid='ignore'):                    # inf - inf where unbounded
        low = np.where(np.isfinite(lower), lower + 0.005 * (start - lower), -np.inf)
        high = np.where(np.isfinite(upper), upper - 0.005 * (upper - start), np.inf)
    assert np.array_equal(out, np.clip(x, low, high))
    assert out[3] == x[3]                                  # unbounded: unchanged
    with pytest.raises(ValueError):
        _interior_kernel.keep_inside(start, step[:4], 0.7, lower, upper, 0.005, out)


def test_dual_step_moves_the_multipliers_as_far_as_they_stay_positive():
    rng = np.random.default_rng(9)
    s, lam, sigma = rng.uniform(0.1, 1.0, (3, 300))
    ds = rng.normal(0.0, 2.0, 300)
    mu = 0.05
    dlam = mu / s - lam - sigma * ds
    step = min(1.0, 0.995 * np.min(lam[dlam < 0.0] / -dlam[dlam < 0.0]))
    from rehab_traj_planner.solvers.interior import _dual_step
    new = _dual_step(mu, s, lam, sigma, ds)
    assert np.array_equal(new, lam + step * dlam)
    assert step < 1.0 and np.min(new / lam) == pytest.approx(0.005, abs=1e-12)
