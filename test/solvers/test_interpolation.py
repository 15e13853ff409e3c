"""The C2 quintic Hermite interpolant shared by the mock robot and the gradient solver."""

import numpy as np
import pytest
from rehab_traj_planner.solvers.interpolation import QuinticHermite

# A quintic per column, as coefficients of t^0..t^5.
QUINTIC = np.array([[0.3, -1.0], [1.2, 0.5], [-2.0, 0.7], [0.9, -0.4], [0.5, 1.1],
                    [-0.8, 0.2]])


def _polynomial(t, order=0):
    """Return the QUINTIC columns (or their derivative of ``order``) at times t, (n, 2)."""
    t = np.asarray(t, dtype=float)
    out = np.zeros(t.shape + (2,))
    for k in range(order, 6):
        factor = np.prod(np.arange(k - order + 1, k + 1)) if order else 1.0
        out += factor * QUINTIC[k] * t[..., None] ** (k - order)
    return out


def test_reproduces_the_nodes():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.05, 0.4, 9))
    y, yd, ydd = (rng.normal(size=(t.size, 2)) for _ in range(3))
    value, slope, curvature = QuinticHermite(t, y, yd, ydd)(t)
    np.testing.assert_allclose(value, y, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(slope, yd, rtol=0.0, atol=1e-11)
    np.testing.assert_allclose(curvature, ydd, rtol=0.0, atol=1e-10)


def test_is_c2_at_the_nodes():
    rng = np.random.default_rng(4)
    t = np.array([0.0, 0.3, 0.5, 1.1])
    y, yd, ydd = (rng.normal(size=(t.size, 2)) for _ in range(3))
    spline = QuinticHermite(t, y, yd, ydd)
    # Each interval's own quintic meets the next node's value, slope and curvature at its
    # right end, where the next interval starts from them: the pieces join C2.
    c = spline.coefficients
    h = np.diff(t)[:, None]
    value = sum(c[:, k] * h ** k for k in range(6))
    slope = sum(k * c[:, k] * h ** (k - 1) for k in range(1, 6))
    curvature = sum(k * (k - 1) * c[:, k] * h ** (k - 2) for k in range(2, 6))
    np.testing.assert_allclose(value, y[1:], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(slope, yd[1:], rtol=0.0, atol=1e-11)
    np.testing.assert_allclose(curvature, ydd[1:], rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(c[:, 0], y[:-1], rtol=0.0, atol=0.0)
    np.testing.assert_allclose(c[:, 1], yd[:-1], rtol=0.0, atol=0.0)
    np.testing.assert_allclose(2.0 * c[:, 2], ydd[:-1], rtol=0.0, atol=0.0)


def test_is_exact_for_a_quintic_polynomial():
    t = np.array([0.0, 0.17, 0.4, 0.55, 1.0])
    spline = QuinticHermite(t, _polynomial(t), _polynomial(t, 1), _polynomial(t, 2))
    times = np.linspace(0.0, 1.0, 301)
    for order, got in enumerate(spline(times)):
        np.testing.assert_allclose(got, _polynomial(times, order), rtol=0.0, atol=1e-11)


def test_shapes_follow_the_times_and_the_samples():
    t = np.array([0.0, 1.0, 2.0])
    scalar = QuinticHermite(t, [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert [np.shape(v) for v in scalar(0.5)] == [(), (), ()]
    assert [np.shape(v) for v in scalar(np.zeros((4, 3)))] == [(4, 3)] * 3
    joints = QuinticHermite(t, np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)))
    assert [np.shape(v) for v in joints(0.5)] == [(2,)] * 3
    assert [np.shape(v) for v in joints([0.5, 1.5])] == [(2, 2)] * 3
    # Rest to rest at unit distance: the minimum-jerk quintic 10s^3 - 15s^4 + 6s^5.
    value, slope, _ = scalar(0.5)
    assert value == pytest.approx(0.5) and slope == pytest.approx(1.875)


@pytest.mark.parametrize('t', [[0.0], [0.0, 0.0, 1.0], [[0.0, 1.0]]])
def test_rejects_bad_nodes(t):
    n = np.size(t)
    with pytest.raises(ValueError, match='nodes'):
        QuinticHermite(t, np.zeros(n), np.zeros(n), np.zeros(n))


def test_rejects_mismatched_samples():
    with pytest.raises(ValueError, match='shape'):
        QuinticHermite([0.0, 1.0], np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2))
