"""Known-answer tests for rehab_traj_planner.metrics (seed paper section 2.4)."""

import dataclasses
import math

import numpy as np
import pytest
from rehab_traj_planner import metrics as m
from scipy import integrate


# ----------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------

def _rot(phi):
    """Return a 2-D rotation matrix."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def _transform(p, phi=0.0, offset=(0.0, 0.0)):
    """Rotate a path by phi about the origin and translate it."""
    return p @ _rot(phi).T + np.asarray(offset)


def _warp(n):
    """Return n monotone, non-uniformly spaced parameters on [0, 1]."""
    u = np.linspace(0.0, 1.0, n)
    return u - 0.3 * np.sin(2.0 * np.pi * u) / (2.0 * np.pi)


def _arc(radius, half_angle, n=4000, side='right', theta=None):
    """Sample a circular arc whose chord runs along +x, bulging to `side`."""
    if theta is None:
        theta = -half_angle + 2.0 * half_angle * _warp(n)
    x = radius * np.sin(theta)
    y = radius * (np.cos(theta) - math.cos(half_angle))
    return np.column_stack([x, -y if side == 'right' else y])


def _minjerk_speed(t, duration, distance):
    """Return the minimum-jerk speed profile D/T (30T^2 - 60T^3 + 30T^4)."""
    tau = t / duration
    return distance / duration * (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4)


def _skewed(tau):
    """Return the skewed bell 60 tau^2 (1 - tau)^3 (unit area, peak at 2/5)."""
    return 60.0 * tau ** 2 * (1.0 - tau) ** 3


def _quad_si(f, g, points=None):
    """Compute SI of f and g on [0, 1] independently with scipy quad."""
    kw = {'points': points, 'limit': 200, 'epsabs': 1e-13, 'epsrel': 1e-12}
    inter = integrate.quad(lambda x: min(f(x), g(x)), 0.0, 1.0, **kw)[0]
    union = integrate.quad(lambda x: max(f(x), g(x)), 0.0, 1.0, **kw)[0]
    return inter / union


# ----------------------------------------------------------------------------
# Curvature indices
# ----------------------------------------------------------------------------

@pytest.mark.parametrize('phi', [0.0, 0.7, math.pi / 2, 2.5, -2.0])
def test_straight_line_nonuniform(phi):
    """Check a non-uniformly sampled straight line: NC = 1, others 0."""
    start = np.array([0.12, -0.35])
    u = np.array([math.cos(phi), math.sin(phi)])
    s = 0.27 * _warp(57) ** 2  # strongly non-uniform, monotone
    hand = start + s[:, None] * u
    ci = m.curvature_indices(hand)
    assert ci.nc == pytest.approx(1.0, abs=1e-12)
    for value in (ci.mxc, ci.mdc, ci.tc, ci.w):
        assert value == pytest.approx(0.0, abs=1e-14)
    assert m.total_curvature(hand, tc_method='samples') == pytest.approx(0.0, abs=1e-14)


def test_triangle_path_by_hand():
    """Check a two-edge path against hand-computed geometry."""
    # Start (0, 0), apex (0.3, -0.1) (right of +x), end (1, 0).
    hand = np.array([[0.0, 0.0], [0.3, -0.1], [1.0, 0.0]])
    ci = m.curvature_indices(hand)
    assert ci.nc == pytest.approx(math.hypot(0.3, 0.1) + math.hypot(0.7, 0.1))
    assert ci.mxc == pytest.approx(0.1)
    # Half way (s = 0.5) lies on the second edge: d = 0.1 (1 - 0.2 / 0.7).
    assert ci.mdc == pytest.approx(0.1 * (1.0 - 0.2 / 0.7))
    assert ci.w == pytest.approx(0.05)  # triangle area, right bulge -> +
    assert ci.tc == pytest.approx(0.05)  # area / h for a monotone path
    assert m.total_curvature(hand, 'samples') == pytest.approx(0.1 / 3.0)
    assert m.whole_deviation(hand[:, ::-1]) == pytest.approx(-0.05)


@pytest.mark.parametrize('radius,half_angle', [(0.3, 1.0), (0.5, 0.25), (0.2, 2.0)])
def test_circular_arc_analytic(radius, half_angle):
    """Check a circular arc against sagitta, segment area and quad."""
    r, a = radius, half_angle
    hand = _arc(r, a)  # even sample count: the apex is not a sample
    ci = m.curvature_indices(hand)
    sagitta = r * (1.0 - math.cos(a))
    segment = r * r * (2.0 * a - math.sin(2.0 * a)) / 2.0
    chord = 2.0 * r * math.sin(a)
    assert ci.nc == pytest.approx(2.0 * a * r / chord, rel=1e-6)
    assert ci.mxc == pytest.approx(sagitta, rel=1e-6)
    assert ci.mdc == pytest.approx(sagitta, rel=1e-6)
    assert ci.w == pytest.approx(segment, rel=1e-6)
    if a <= math.pi / 2:
        # TC ('chord'), monotone path: (1/h) * int d(x) dx over the chord, by quad.
        tc_ref = integrate.quad(
            lambda x: math.sqrt(r * r - x * x) - r * math.cos(a),
            -r * math.sin(a), r * math.sin(a), epsabs=1e-14)[0] / chord
    else:
        # Overhanging arc (s not monotone): int |d| |ds| / int |ds| in theta,
        # with s = r sin(theta) + const, d = r (cos(theta) - cos(a)).
        num = integrate.quad(lambda th: r * (math.cos(th) - math.cos(a)) * r
                             * abs(math.cos(th)), -a, a, points=[-math.pi / 2, math.pi / 2])[0]
        den = integrate.quad(lambda th: r * abs(math.cos(th)), -a, a,
                             points=[-math.pi / 2, math.pi / 2])[0]
        tc_ref = num / den
    assert ci.tc == pytest.approx(tc_ref, rel=1e-6)
    # Mirrored arc: same magnitudes, W negative.
    mirrored = m.curvature_indices(_arc(r, a, side='left'))
    assert mirrored.w == pytest.approx(-segment, rel=1e-6)
    for name in ('nc', 'mxc', 'mdc', 'tc'):
        assert getattr(mirrored, name) == pytest.approx(getattr(ci, name), rel=1e-12)


def test_arc_tc_samples_uniform_angle():
    """Check the sample-mean TC against the arc-length mean."""
    # Uniform in angle -> the sample mean tends to the arc-length mean of d.
    r, a, n = 0.3, 1.0, 20001
    hand = _arc(r, a, theta=np.linspace(-a, a, n))
    ref = integrate.quad(lambda th: r * (math.cos(th) - math.cos(a)), -a, a)[0] / (2 * a)
    assert m.total_curvature(hand, tc_method='samples') == pytest.approx(ref, rel=1e-4)
    assert m.maximum_curvature(hand) == pytest.approx(r * (1 - math.cos(a)), rel=1e-12)


def test_medium_curvature_interpolates():
    """Check that MdC interpolates at half the chord."""
    # Coarse arc (6 points, apex not sampled): interpolation at s = h/2.
    hand = np.array([[0.0, 0.0], [0.2, -0.1], [0.4, -0.2], [0.8, -0.1], [1.0, 0.0]])
    # Crossing on the edge (0.4, -0.2) -> (0.8, -0.1) at s = 0.5: d = -0.175.
    assert m.medium_curvature(hand) == pytest.approx(0.175)
    assert m.maximum_curvature(hand) == pytest.approx(0.2)


def test_sine_path_crossing_chord():
    """Check a path crossing the chord and the sign of W."""
    h, amp = 0.4, 0.03
    s = h * _warp(4001)
    hand = _transform(np.column_stack([s, amp * np.sin(2 * np.pi * s / h)]), 0.4, (1, 2))
    ci = m.curvature_indices(hand)
    assert ci.w == pytest.approx(0.0, abs=1e-12)  # net area cancels
    assert ci.mdc == pytest.approx(0.0, abs=1e-9)
    assert ci.mxc == pytest.approx(amp, rel=1e-5)
    assert ci.tc == pytest.approx(2.0 * amp / np.pi, rel=1e-6)
    # Half sine bulging right of start->end: W = +2 A h / pi.
    half = np.column_stack([s, -amp * np.sin(np.pi * s / h)])
    assert m.whole_deviation(half) == pytest.approx(2 * amp * h / np.pi, rel=1e-6)
    assert m.whole_deviation(half[::-1]) == pytest.approx(-2 * amp * h / np.pi, rel=1e-6)


@pytest.mark.parametrize('phi,offset', [(0.3, (0.1, -0.4)), (-2.2, (5.0, 3.0)),
                                        (math.pi, (0.0, 0.0))])
def test_rigid_motion_invariance_and_mirroring(phi, offset):
    """Check invariance to rigid motion and the W sign flip."""
    base = _arc(0.35, 0.8, n=501)
    ref = m.curvature_indices(base).as_dict()
    moved = m.curvature_indices(_transform(base, phi, offset)).as_dict()
    for key, value in ref.items():
        assert moved[key] == pytest.approx(value, rel=1e-9, abs=1e-14)
    # Reflection (x -> -x, then moved): W flips sign, the others are unchanged.
    mirrored = m.curvature_indices(_transform(base * [-1.0, 1.0], phi, offset)).as_dict()
    assert mirrored['w'] == pytest.approx(-ref['w'], rel=1e-9)
    for key in ('nc', 'mxc', 'mdc', 'tc'):
        assert mirrored[key] == pytest.approx(ref[key], rel=1e-9)


def test_single_index_functions_match_bundle():
    """Check single-index functions and chord coordinates."""
    hand = _transform(_arc(0.3, 0.6, n=300), 1.1, (0.2, 0.1))
    ci = m.curvature_indices(hand)
    assert m.normal_curvature(hand) == pytest.approx(ci.nc, rel=1e-12)
    assert m.maximum_curvature(hand) == pytest.approx(ci.mxc, rel=1e-12)
    assert m.medium_curvature(hand) == pytest.approx(ci.mdc, rel=1e-12)
    assert m.total_curvature(hand) == pytest.approx(ci.tc, rel=1e-12)
    assert m.whole_deviation(hand) == pytest.approx(ci.w, rel=1e-12)
    s, d, h = m.chord_coordinates(hand)
    assert s[0] == pytest.approx(0.0) and s[-1] == pytest.approx(h)
    assert d[0] == pytest.approx(0.0) and d[-1] == pytest.approx(0.0, abs=1e-15)
    assert h == pytest.approx(2 * 0.3 * math.sin(0.6))
    assert np.all(d <= 1e-15)  # right bulge -> negative (left-positive) offsets


# ----------------------------------------------------------------------------
# Speed profiles
# ----------------------------------------------------------------------------

def test_time_normalise_linear():
    """Check time normalisation of a linear profile."""
    tau, v = m.time_normalise([2.0, 3.0, 5.0], [0.0, 1.0, 3.0], n=4)
    np.testing.assert_allclose(tau, [0.0, 1 / 3, 2 / 3, 1.0])
    np.testing.assert_allclose(v, [0.0, 1.0, 2.0, 3.0])
    assert m.time_normalise([0.0, 1.0], [1.0, 1.0])[1].shape == (101,)


def test_similarity_identical_and_scaled():
    """Check SI of identical and scaled profiles."""
    t = np.linspace(0.0, 1.2, 200)
    v = _minjerk_speed(t, 1.2, 0.3)
    assert m.similarity_index(t, v, t, v) == pytest.approx(1.0, abs=1e-14)
    # Same shape, different duration and sample count: v2 = v1 / 2.5 in tau.
    t2 = np.linspace(0.0, 3.0, 157)
    v2 = _minjerk_speed(t2, 3.0, 0.3)
    t1 = np.linspace(0.0, 1.2, 1001)
    v1 = _minjerk_speed(t1, 1.2, 0.3)
    assert m.similarity_index(t1, v1, t2, v2) == pytest.approx(1.2 / 3.0, rel=1e-4)
    assert m.similarity_index(t1, v1, t2, v2, normalise_amplitude=True) == pytest.approx(
        1.0, abs=1e-4)
    assert m.similarity_index(t1, v1, t2, v2, n=2001) == pytest.approx(0.4, rel=1e-4)


def test_similarity_non_overlapping():
    """Check SI = 0 for disjoint profiles."""
    si = m.similarity_index([0, 0.25, 0.5, 1], [0, 1, 0, 0], [0, 0.5, 0.75, 1], [0, 0, 1, 0])
    assert si == 0.0


@pytest.mark.parametrize('peak,height,duration', [(0.8, 1.0, 2.0), (0.3, 1.7, 0.4)])
def test_similarity_two_triangles(peak, height, duration):
    """Check SI of two triangles against quad."""
    def f(x):
        """Return the symmetric unit triangle."""
        return 1.0 - abs(x - 0.5) / 0.5

    def g(x):
        """Return the skewed triangle."""
        return height * (x / peak if x <= peak else (1.0 - x) / (1.0 - peak))

    ref = _quad_si(f, g, points=[0.5, peak])
    si = m.similarity_index([0.0, 0.5, 1.0], [0.0, 1.0, 0.0],
                            duration * np.array([0.0, peak, 1.0]), [0.0, height, 0.0])
    assert si == pytest.approx(ref, rel=1e-10)  # exact for piecewise-linear input
    assert 0.0 < si < 1.0


def test_similarity_skewed_vs_mirrored_and_minjerk():
    """Check SI of skewed, mirrored and bell profiles against quad."""
    tau = np.linspace(0.0, 1.0, 2001)
    t = 0.9 * tau
    skew, mirror = _skewed(tau), _skewed(1.0 - tau)
    ref = _quad_si(_skewed, lambda x: _skewed(1.0 - x), points=[0.5])
    assert m.similarity_index(t, skew, t, mirror) == pytest.approx(ref, rel=1e-5)
    assert m.similarity_index(t, mirror, t, skew) == pytest.approx(ref, rel=1e-5)

    def bell(x):
        """Return the minimum-jerk bell shape."""
        return 30 * x ** 2 - 60 * x ** 3 + 30 * x ** 4

    ref_bell = _quad_si(bell, _skewed)
    assert m.similarity_index(t, bell(tau), t, skew) == pytest.approx(ref_bell, rel=1e-5)


def test_similarity_bounds_random():
    """Check SI bounds and symmetry on random profiles."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        t1 = np.cumsum(rng.uniform(0.01, 0.1, 30))
        t2 = np.cumsum(rng.uniform(0.01, 0.1, 45))
        v1, v2 = rng.uniform(0, 1, 30), rng.uniform(0, 1, 45)
        si = m.similarity_index(t1, v1, t2, v2)
        assert 0.0 <= si <= 1.0
        assert si == pytest.approx(m.similarity_index(t2, v2, t1, v1), rel=1e-12)


def test_pearson_and_slope():
    """Check the correlation coefficient and regression slope."""
    x = np.array([1.0, 2.0, 3.0, 4.5, 7.0])
    assert m.pearson_r(x, x) == pytest.approx(1.0)
    assert m.regression_slope(x, x) == pytest.approx(1.0)
    assert m.pearson_r(x, 3.0 * x + 2.0) == pytest.approx(1.0)
    assert m.regression_line(x, 3.0 * x + 2.0) == pytest.approx((3.0, 2.0))
    assert m.pearson_r(x, -2.0 * x) == pytest.approx(-1.0)
    # By hand: dx = (-1, 0, 1), dy = (-1, 1, 0): r = 1 / 2, slope = 1 / 2.
    assert m.pearson_r([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    assert m.regression_slope([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)


def test_peak_time_and_mean_speed_minjerk():
    """Check peak time and mean speed of the minimum-jerk profile."""
    dist, dur = 0.3, 1.2
    t = np.linspace(0.0, dur, 201)
    v = _minjerk_speed(t, dur, dist)
    v_pk, t_pk = m.peak_speed(t, v)
    assert t_pk == pytest.approx(50.0, abs=1e-9)
    assert v_pk == pytest.approx(1.875 * dist / dur, rel=1e-12)
    assert m.peak_time_percent(t, v, refine=False) == pytest.approx(50.0, abs=1e-9)
    assert m.mean_speed(t, v) == pytest.approx(dist / dur, rel=1e-4)
    # Even sample count: the refined peak time is much closer than half a step.
    t_even = np.linspace(0.0, dur, 100)
    v_even = _minjerk_speed(t_even, dur, dist)
    coarse = m.peak_time_percent(t_even, v_even, refine=False)
    assert abs(coarse - 50.0) == pytest.approx(50.0 / 99, rel=1e-9)
    assert abs(m.peak_time_percent(t_even, v_even) - 50.0) < 0.05


def test_peak_time_skewed_nonuniform():
    """Check the peak time of a skewed bell on a non-uniform grid."""
    tau = _warp(301)
    t = 0.5 + 2.0 * tau  # nonzero start time
    assert m.peak_time_percent(t, _skewed(tau)) == pytest.approx(40.0, abs=0.01)
    # int v dt = 2 s * (unit area in tau), so the mean over 2 s is 1.
    assert m.mean_speed(t, _skewed(tau)) == pytest.approx(1.0, rel=1e-4)


def test_mean_speed_constant_exact():
    """Check the mean of a constant speed."""
    t = np.array([0.0, 0.1, 0.5, 2.0])
    assert m.mean_speed(t, np.full(4, 0.25)) == pytest.approx(0.25, rel=1e-14)


# ----------------------------------------------------------------------------
# Convenience wrapper
# ----------------------------------------------------------------------------

def test_trajectory_metrics_minjerk_reach():
    """Check the convenience wrapper on a straight minimum-jerk reach."""
    dist, dur = 0.25, 0.9
    t = np.linspace(0.0, dur, 401)
    tau = t / dur
    s = dist * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)
    u = np.array([math.cos(2.0), math.sin(2.0)])
    hand = np.array([0.1, 0.4]) + s[:, None] * u
    tm = m.trajectory_metrics(t, hand, _minjerk_speed(t, dur, dist))
    assert tm.nc == pytest.approx(1.0, abs=1e-12)
    assert max(abs(tm.mxc), abs(tm.mdc), abs(tm.tc), abs(tm.w)) < 1e-14
    assert tm.peak_time_percent == pytest.approx(50.0, abs=1e-9)
    assert tm.peak_speed == pytest.approx(1.875 * dist / dur, rel=1e-12)
    assert tm.mean_speed == pytest.approx(dist / dur, rel=1e-4)
    d = tm.as_dict()
    assert set(d) == {'nc', 'mxc', 'mdc', 'tc', 'w', 'peak_speed',
                      'peak_time_percent', 'mean_speed'}
    with pytest.raises(dataclasses.FrozenInstanceError):
        tm.nc = 2.0
    # Speed estimated from the path by finite differences.
    est = m.trajectory_metrics(t, hand)
    assert est.peak_speed == pytest.approx(tm.peak_speed, rel=1e-4)
    assert est.mean_speed == pytest.approx(tm.mean_speed, rel=1e-4)
    assert est.peak_time_percent == pytest.approx(50.0, abs=1e-6)


# ----------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------

@pytest.mark.parametrize('hand', [
    np.zeros((5, 3)),
    np.zeros(5),
    np.array([[0.0, 0.0]]),
    np.array([[0.0, 0.0], [0.1, 0.2], [0.0, 0.0]]),  # start == end
    np.array([[0.0, 0.0], [np.nan, 0.2], [1.0, 0.0]]),
    np.array([[0.0, 0.0], [0.5, np.inf], [1.0, 0.0]]),
])
def test_bad_paths_raise(hand):
    """Check that invalid paths raise ValueError."""
    with pytest.raises(ValueError):
        m.curvature_indices(hand)
    with pytest.raises(ValueError):
        m.whole_deviation(hand)


def test_bad_profiles_raise():
    """Check that invalid profiles and sequences raise ValueError."""
    t = np.linspace(0.0, 1.0, 5)
    v = np.ones(5)
    bad_calls = [
        lambda: m.time_normalise(t, v, n=1),
        lambda: m.time_normalise(t[::-1], v),
        lambda: m.time_normalise(t, v[:4]),
        lambda: m.time_normalise([0.0], [1.0]),
        lambda: m.mean_speed([0.0, 0.5, 0.5, 1.0], [1, 1, 1, 1]),
        lambda: m.mean_speed(t, [1, 1, np.nan, 1, 1]),
        lambda: m.peak_speed(t, -v),
        lambda: m.similarity_index(t, np.zeros(5), t, np.zeros(5)),
        lambda: m.similarity_index(t, np.zeros(5), t, v, normalise_amplitude=True),
        lambda: m.similarity_index(t, v, t, v, n=1),
        lambda: m.pearson_r([1, 1, 1], [1, 2, 3]),
        lambda: m.pearson_r([1, 2], [1, 2, 3]),
        lambda: m.regression_slope([2, 2], [1, 3]),
        lambda: m.total_curvature(np.array([[0, 0], [1, 0]]), tc_method='bogus'),
        lambda: m.trajectory_metrics(t[:3], np.array([[0, 0], [1, 0]])),
    ]
    for call in bad_calls:
        with pytest.raises(ValueError):
            call()


# ----------------------------------------------------------------------------
# Detour report
# ----------------------------------------------------------------------------

def test_dwell_fraction_of_the_minimum_jerk_profile():
    # v ~ 30 T^2 (1-T)^2 peaks at T = 1/2; v < 5 % of it while T (1-T) < sqrt(0.05) / 4.
    edge = 0.5 * (1.0 - math.sqrt(1.0 - math.sqrt(0.05)))
    t = np.linspace(0.0, 2.0, 2001)
    tt = t / 2.0
    v = 30.0 * tt ** 2 * (1.0 - tt) ** 2
    assert m.dwell_fraction(t, v) == pytest.approx(2.0 * edge, abs=1e-6)
    assert m.dwell_fraction(t, 3.0 * v) == pytest.approx(2.0 * edge, abs=1e-6)   # relative


def test_dwell_fraction_counts_a_rest_in_the_middle_exactly():
    # A triangle up to 1 m/s and down over 1 s, a 2 s rest, the triangle again: 4 s in all.
    t = np.array([0.0, 0.5, 1.0, 3.0, 3.5, 4.0])
    v = np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    # Below 0.05 m/s: 0.025 s at each of the four triangle feet, and the 2 s rest.
    assert m.dwell_fraction(t, v) == pytest.approx((4 * 0.025 + 2.0) / 4.0, rel=1e-12)
    assert m.dwell_fraction(t, v, share=1.0) == 1.0


def test_joint_overshoot_is_the_distance_beyond_the_start_goal_interval():
    start, goal = np.array([0.2, 1.0]), np.array([0.8, 0.4])     # elbow falls
    q = np.array([[0.2, 1.0], [0.1, 1.3], [0.9, 0.35], [0.8, 0.4]])
    assert m.joint_overshoot(q, start, goal) == pytest.approx([0.1, 0.3])
    assert m.joint_overshoot(q, goal, start) == pytest.approx([0.1, 0.3])
    inside = np.array([[0.2, 1.0], [0.5, 0.7], [0.8, 0.4]])
    assert np.array_equal(m.joint_overshoot(inside, start, goal), [0.0, 0.0])


def test_detour_report_of_a_corner_path():
    # Two legs of a right isosceles triangle: sqrt(2) times the straight distance.
    hand = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
    t = np.array([0.0, 1.0, 2.0])
    report = m.detour_report(t, hand, np.array([0.0, 1.0, 0.0]), np.zeros((3, 2)),
                             np.zeros(2), np.ones(2))
    assert report.path_length_ratio == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert report.max_overshoot == (0.0, 0.0)
    assert report.dwell_fraction == pytest.approx(0.05, rel=1e-12)
    assert report.as_dict() == {'max_overshoot': [0.0, 0.0],
                                'path_length_ratio': report.path_length_ratio,
                                'dwell_fraction': report.dwell_fraction}


def test_movement_report_of_a_semicircle_at_constant_speed():
    # Half a circle of radius 0.1 m in 2 s: NC = pi / 2, MxC = the radius, the peak at any
    # sample (constant speed), no dwell; the elbow swings 0.2 rad past its goal.
    t = np.linspace(0.0, 2.0, 2001)
    angle = math.pi * t / 2.0
    hand = 0.1 * np.column_stack((1.0 - np.cos(angle), np.sin(angle)))
    speed = np.full(t.size, 0.1 * math.pi / 2.0)
    q = np.column_stack((np.linspace(0.0, 1.0, t.size), 0.2 * np.sin(angle)))
    metrics, detour = m.movement_report(t, hand, speed, q, np.zeros(2), np.array([1.0, 0.0]))
    assert metrics.nc == pytest.approx(math.pi / 2.0, rel=1e-6)
    assert metrics.mxc == pytest.approx(0.1, rel=1e-9)
    assert metrics.mean_speed == pytest.approx(0.1 * math.pi / 2.0, rel=1e-12)
    assert detour.path_length_ratio == metrics.nc
    assert detour.dwell_fraction == 0.0
    assert detour.max_overshoot == pytest.approx((0.0, 0.2), abs=1e-12)
    assert (metrics, detour) == (m.trajectory_metrics(t, hand, speed),
                                 m.detour_report(t, hand, speed, q, np.zeros(2),
                                                 np.array([1.0, 0.0])))


def test_joint_extremes_are_the_column_minima_and_maxima():
    q = np.random.default_rng(3).normal(size=(501, 3))
    low, high = m.joint_extremes(q)
    assert np.array_equal(low, q.min(axis=0)) and np.array_equal(high, q.max(axis=0))
