"""
Trajectory evaluation metrics of the seed paper, section 2.4 (eqs. 25-26, Fig. 4).

All quantities are in SI units (metres, seconds, m/s, m^2).

Curvature indices of a planar hand path ``hand`` (``n x 2`` array), computed from
its first point A to its last point B, with chord ``h = |B - A|``:

* NC (eq. 25, Fig. 4a): path length / h.  Equals 1 for a straight path.
* MxC (Fig. 4b): maximum perpendicular distance of the path points to the
  (infinite) straight line through A and B.  For a polyline this maximum over
  the vertices is also the maximum over the whole polyline.
* MdC (Fig. 4c): perpendicular distance between the path and the line "evaluated
  at half way", i.e. at the chord point A + h/2 * u: the offset of the path where
  it crosses the perpendicular bisector of the chord, linearly interpolated
  between the two samples that bracket the crossing (the first crossing along
  the path is used if there are several).
* TC (Fig. 4d): mean perpendicular distance.  Because samples are uniform in
  time, not in space, the default (``tc_method='chord'``) averages the distance
  over the chord abscissa s (projection of the path on the chord)::

      TC = integral(|d| |ds|) / integral(|ds|)

  which, for a path that advances monotonically along the chord, is
  ``(1/h) * integral_0^h |d(s)| ds``.  The integral is exact for the polyline
  through the samples (d and s are linear on each segment).  ``'samples'`` gives
  the literal plain mean of the distances of the sample points.
* W (Fig. 4e): signed area between the path and the chord, positive when the
  path is curved to the RIGHT of the vector A -> B.  Computed with the shoelace
  formula on the closed polygon path + chord back to A (exact for polylines).
  For a path crossing the chord the areas on either side cancel (net area).

Speed-profile metrics: time normalisation, the similarity index SI of Fig. 4f
(intersection over union of time-normalised speed profiles), the Pearson r (eq. 26)
and regression slope of predicted vs. measured indices, the peak-speed time (% of
the duration) and mean speed of Fig. 8. Detour report (beyond the paper): each
joint's overshoot beyond its start-goal interval, NC, and the share of the time
with the hand speed below 5 % of its peak.
"""

import dataclasses
from typing import Dict, Optional, Tuple

import numpy as np

__all__ = [
    'CurvatureIndices',
    'DetourReport',
    'TrajectoryMetrics',
    'chord_coordinates',
    'curvature_indices',
    'detour_report',
    'dwell_fraction',
    'joint_extremes',
    'joint_overshoot',
    'maximum_curvature',
    'mean_speed',
    'movement_report',
    'medium_curvature',
    'normal_curvature',
    'path_length',
    'pearson_r',
    'peak_speed',
    'peak_time_percent',
    'regression_line',
    'regression_slope',
    'similarity_index',
    'similarity_index_normalised',
    'speed_from_path',
    'time_normalise',
    'total_curvature',
    'trajectory_metrics',
    'whole_deviation',
]

# Relative tolerance below which the chord is considered degenerate (start == end).
_CHORD_RTOL = 1e-12
# Relative tolerance for round-off negative speeds (clipped to zero).
_NEG_SPEED_RTOL = 1e-9
_TC_METHODS = ('chord', 'samples')
# The hand 'dwells' while its speed is below this share of its peak speed.
DWELL_SHARE = 0.05


# ----------------------------------------------------------------------------
# Input validation
# ----------------------------------------------------------------------------

def _as_path(hand) -> np.ndarray:
    """Validate a hand path and return it as a float (n, 2) array."""
    p = np.asarray(hand, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f'hand path must be an (n, 2) array, got shape {p.shape}')
    if p.shape[0] < 2:
        raise ValueError(f'hand path needs at least 2 samples, got {p.shape[0]}')
    if not np.all(np.isfinite(p)):
        raise ValueError('hand path contains non-finite values')
    return p


def _as_series(x, name: str, min_len: int = 2) -> np.ndarray:
    """Validate a finite 1-D sequence and return it as a float array."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f'{name} must be 1-D, got shape {a.shape}')
    if a.size < min_len:
        raise ValueError(f'{name} needs at least {min_len} samples, got {a.size}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} contains non-finite values')
    return a


def _as_time(t, n: Optional[int] = None) -> np.ndarray:
    """Validate a strictly increasing time vector (optionally of length n)."""
    t = _as_series(t, 't')
    if n is not None and t.size != n:
        raise ValueError(f't has {t.size} samples but the data has {n}')
    if not np.all(np.diff(t) > 0.0):
        raise ValueError('t must be strictly increasing')
    return t


def _as_profile(t, v) -> Tuple[np.ndarray, np.ndarray]:
    """Validate a speed profile (t, v); tiny round-off negatives are clipped."""
    v = _as_series(v, 'speed')
    t = _as_time(t, v.size)
    vmax = float(np.max(np.abs(v)))
    if np.any(v < -_NEG_SPEED_RTOL * vmax):
        raise ValueError('speed profile must be non-negative')
    return t, np.clip(v, 0.0, None)


# ----------------------------------------------------------------------------
# Curvature indices (eq. 25, Fig. 4a-e)
# ----------------------------------------------------------------------------

def _chord_frame(p: np.ndarray) -> Tuple[np.ndarray, np.ndarray, float]:
    """Return (s, d, h) of a validated path; see :func:`chord_coordinates`."""
    q = p - p[0]
    chord = q[-1]
    h = float(np.hypot(chord[0], chord[1]))
    scale = float(np.max(np.abs(q)))
    if h == 0.0 or h <= _CHORD_RTOL * scale:
        raise ValueError('start and end points coincide: curvature indices undefined')
    u = chord / h
    n_left = np.array([-u[1], u[0]])
    return q @ u, q @ n_left, h


def chord_coordinates(hand) -> Tuple[np.ndarray, np.ndarray, float]:
    """
    Express a path (n, 2), m, in the chord frame of its start and end points.

    Returns (s, d, h): the abscissa of each point along the unit chord vector
    u = (end - start) / h (0 at the start, h at the end), its signed distance
    to the line through start and end (positive to the LEFT of start -> end)
    and the chord length h. Raises ValueError on a bad shape, non-finite
    values or start == end.
    """
    return _chord_frame(_as_path(hand))


# One private helper per index, on a validated path ``p`` and its chord
# coordinates (s, d, h): the single-index functions and curvature_indices all
# call these, so each formula is written once.

def _length(p: np.ndarray) -> float:
    """Return the polyline length of a validated path (m)."""
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


def _nc(p: np.ndarray, h: float) -> float:
    """NC of eq. (25): path length over chord length."""
    return _length(p) / h


def _mxc(d: np.ndarray) -> float:
    """MxC: the largest |d| over the vertices (the maximum over the polyline)."""
    return float(np.max(np.abs(d)))


def _mid_offset(s: np.ndarray, d: np.ndarray, h: float) -> float:
    """Interpolate the signed offset d where the path first crosses s = h/2."""
    g = s - 0.5 * h
    # g[0] = -h/2 < 0 and g[-1] = +h/2 > 0, so a crossing always exists.
    exact = np.flatnonzero(g == 0.0)
    brackets = np.flatnonzero(g[:-1] * g[1:] < 0.0)
    i_exact = exact[0] if exact.size else g.size
    i_br = brackets[0] if brackets.size else g.size
    if i_exact <= i_br:
        return float(d[i_exact])
    lam = g[i_br] / (g[i_br] - g[i_br + 1])
    return float(d[i_br] + lam * (d[i_br + 1] - d[i_br]))


def _mdc(s: np.ndarray, d: np.ndarray, h: float) -> float:
    """MdC: |d| where the path first crosses the perpendicular bisector of the chord."""
    return abs(_mid_offset(s, d, h))


def _check_tc_method(tc_method: str) -> None:
    """Raise ValueError unless ``tc_method`` is one of _TC_METHODS."""
    if tc_method not in _TC_METHODS:
        raise ValueError(f'tc_method must be one of {_TC_METHODS}, got {tc_method!r}')


def _tc_chord(s: np.ndarray, d: np.ndarray) -> float:
    """Average |d| over the chord abscissa, exactly for the polyline."""
    ds = np.abs(np.diff(s))
    a, b = np.abs(d[:-1]), np.abs(d[1:])
    same_side = d[:-1] * d[1:] >= 0.0
    total = a + b
    safe = np.where(total > 0.0, total, 1.0)
    # Mean of |d| along a segment where d is linear: trapezoid if no sign
    # change, else (a^2 + b^2) / (2 (a + b)) (two triangles).
    seg_mean = np.where(same_side, 0.5 * total, (a * a + b * b) / (2.0 * safe))
    return float(np.sum(seg_mean * ds) / np.sum(ds))


def _tc(s: np.ndarray, d: np.ndarray, tc_method: str) -> float:
    """TC by ``tc_method`` (already checked): chord-averaged or the plain sample mean."""
    if tc_method == 'samples':
        return float(np.mean(np.abs(d)))
    return _tc_chord(s, d)


def _w(s: np.ndarray, d: np.ndarray) -> float:
    """W: the shoelace area of path + chord in the chord frame, positive to the right."""
    return float(0.5 * np.sum(s[:-1] * d[1:] - s[1:] * d[:-1]))


def path_length(hand) -> float:
    """Return the length of the polyline through the path samples (m)."""
    return _length(_as_path(hand))


def normal_curvature(hand) -> float:
    """Return NC, the path length over the start-end distance (eq. 25)."""
    p = _as_path(hand)
    return _nc(p, _chord_frame(p)[2])


def maximum_curvature(hand) -> float:
    """Return MxC, the max perpendicular distance to the start-end line (m)."""
    _, d, _ = chord_coordinates(hand)
    return _mxc(d)


def medium_curvature(hand) -> float:
    """
    Return MdC, the path-to-line distance at half the chord (m).

    The path offset is taken where the path crosses the perpendicular bisector
    of the chord (chord abscissa h/2), interpolated linearly between the two
    bracketing samples; the first such crossing along the path is used.
    """
    return _mdc(*chord_coordinates(hand))


def total_curvature(hand, tc_method: str = 'chord') -> float:
    """
    Return TC, the mean perpendicular distance to the start-end line (m).

    Parameters
    ----------
    hand
        (n, 2) hand path in metres.
    tc_method
        ``'chord'`` (default) averages |d| over the chord abscissa,
        ``integral(|d| |ds|) / integral(|ds|)``, exact for the polyline and
        independent of the temporal sampling; ``'samples'`` is the plain
        mean of |d| over the sample points.

    """
    _check_tc_method(tc_method)
    s, d, _ = chord_coordinates(hand)
    return _tc(s, d, tc_method)


def whole_deviation(hand) -> float:
    """
    Return W, the signed path-chord area (m^2), positive if curved to the right.

    Shoelace formula on the closed polygon path + chord back to the start (the
    closing edge contributes nothing in coordinates relative to the start).  In
    the right-handed chord frame (u, left normal) a path bulging to the right of
    start -> end is traversed counter-clockwise, so the shoelace area is
    positive.
    """
    s, d, _ = chord_coordinates(hand)
    return _w(s, d)


@dataclasses.dataclass(frozen=True)
class CurvatureIndices:
    """
    Curvature indices of a hand path (section 2.4, Fig. 4a-e).

    Attributes
    ----------
    nc
        normal curvature, path length / chord (dimensionless, eq. 25).
    mxc
        maximum distance to the start-end line (m).
    mdc
        distance to the start-end line at half the chord (m).
    tc
        mean distance to the start-end line (m).
    w
        signed area between path and chord, positive to the right (m^2).

    """

    nc: float
    mxc: float
    mdc: float
    tc: float
    w: float

    def as_dict(self) -> Dict[str, float]:
        """Return the indices as a plain dict."""
        return dataclasses.asdict(self)


def curvature_indices(hand, tc_method: str = 'chord') -> CurvatureIndices:
    """
    Compute NC, MxC, MdC, TC and W of a hand path in one pass.

    The path is validated and put in its chord frame once; each index is the
    same private helper its single-index function calls. See
    :func:`total_curvature` for ``tc_method``.
    """
    _check_tc_method(tc_method)
    return _curvature_indices(_as_path(hand), tc_method)


def _curvature_indices(p, tc_method):
    """Return curvature_indices() of a validated path."""
    s, d, h = _chord_frame(p)
    return CurvatureIndices(nc=_nc(p, h), mxc=_mxc(d), mdc=_mdc(s, d, h),
                            tc=_tc(s, d, tc_method), w=_w(s, d))


# ----------------------------------------------------------------------------
# Speed-profile metrics (Fig. 4f, Fig. 8)
# ----------------------------------------------------------------------------

def speed_from_path(t, hand) -> np.ndarray:
    """Return the tangential speed (eq. 24) by finite differences of the path."""
    p = _as_path(hand)
    t = _as_time(t, p.shape[0])
    vel = np.gradient(p, t, axis=0, edge_order=2 if p.shape[0] > 2 else 1)
    return np.hypot(vel[:, 0], vel[:, 1])


def time_normalise(t, v, n: int = 101) -> Tuple[np.ndarray, np.ndarray]:
    """
    Resample a speed profile on normalised time 0..1 by linear interpolation.

    Parameters
    ----------
    t
        strictly increasing sample times (s).
    v
        speed samples (m/s), same length as ``t``.
    n
        number of output points (>= 2), uniformly spaced on [0, 1].

    Returns
    -------
    (tau, v_n)
        The normalised time grid and the resampled speeds.

    """
    if int(n) != n or n < 2:
        raise ValueError(f'n must be an integer >= 2, got {n}')
    v = _as_series(v, 'speed')
    t = _as_time(t, v.size)
    tau = np.linspace(0.0, 1.0, int(n))
    return tau, np.interp(tau, (t - t[0]) / (t[-1] - t[0]), v)


def _trapezoid(y: np.ndarray, x: np.ndarray) -> float:
    """Integrate samples y(x) with the trapezoid rule."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def similarity_index_normalised(tau, v1, v2) -> float:
    """
    Return SI of two profiles sampled on the same normalised time grid.

    SI = integral(min(v1, v2)) / integral(max(v1, v2)) (Fig. 4f).  The
    crossings of the two piecewise-linear profiles are inserted into the grid,
    so the trapezoid integrals are exact for the linear interpolants.
    """
    tau = _as_time(tau)
    a = _as_series(v1, 'v1')
    b = _as_series(v2, 'v2')
    if a.size != tau.size or b.size != tau.size:
        raise ValueError('tau, v1 and v2 must have the same length')
    if np.any(a < 0.0) or np.any(b < 0.0):
        raise ValueError('speed profiles must be non-negative')
    diff = a - b
    cross = np.flatnonzero(diff[:-1] * diff[1:] < 0.0)
    lam = diff[cross] / (diff[cross] - diff[cross + 1])
    tau_c = tau[cross] + lam * (tau[cross + 1] - tau[cross])
    v_c = a[cross] + lam * (a[cross + 1] - a[cross])
    order = np.argsort(np.concatenate([tau, tau_c]), kind='stable')
    x = np.concatenate([tau, tau_c])[order]
    lo = np.concatenate([np.minimum(a, b), v_c])[order]
    hi = np.concatenate([np.maximum(a, b), v_c])[order]
    union = _trapezoid(hi, x)
    if not union > 0.0:
        raise ValueError('both speed profiles are identically zero: SI undefined')
    return _trapezoid(lo, x) / union


def similarity_index(t1, v1, t2, v2, normalise_amplitude: bool = False,
                     n: Optional[int] = None) -> float:
    """
    Return the similarity index SI of two speed profiles (Fig. 4f), in [0, 1].

    Both profiles are time-normalised to 0..1 (they may have different
    durations and sample counts); SI is the area of their intersection
    (pointwise min) over the area of their union (pointwise max), SI = 1 - DI.

    Parameters
    ----------
    t1
        sample times of the first profile (s), strictly increasing.
    v1
        first speed profile (m/s), non-negative.
    t2
        sample times of the second profile (s), strictly increasing.
    v2
        second speed profile (m/s), non-negative.
    normalise_amplitude
        if True, divide each profile by its own peak
        before comparing (the paper normalises duration and profile).
    n
        if None (default) the union of both normalised sample grids is
        used, which is exact for the piecewise-linear profiles; otherwise
        both profiles are resampled on ``n`` uniform points.

    """
    t1, a = _as_profile(t1, v1)
    t2, b = _as_profile(t2, v2)
    tau1 = (t1 - t1[0]) / (t1[-1] - t1[0])
    tau2 = (t2 - t2[0]) / (t2[-1] - t2[0])
    if normalise_amplitude:
        if not (a.max() > 0.0 and b.max() > 0.0):
            raise ValueError('cannot normalise the amplitude of a zero speed profile')
        a = a / a.max()
        b = b / b.max()
    if n is None:
        tau = np.union1d(tau1, tau2)
    else:
        if int(n) != n or n < 2:
            raise ValueError(f'n must be an integer >= 2, got {n}')
        tau = np.linspace(0.0, 1.0, int(n))
    return similarity_index_normalised(tau, np.interp(tau, tau1, a), np.interp(tau, tau2, b))


def peak_speed(t, v, refine: bool = True) -> Tuple[float, float]:
    """
    Return the peak speed (m/s) and its time in % of the movement duration.

    Parameters
    ----------
    t
        strictly increasing sample times (s).
    v
        speed samples (m/s).
    refine
        if True and the peak sample is interior, fit a parabola through
        it and its two neighbours (non-uniform spacing allowed) and return
        the vertex; otherwise return the largest sample.

    Returns
    -------
    (v_peak, peak_time_percent)
        Peak speed (m/s) and its time in %, with 0 % at ``t[0]`` and 100 % at
        ``t[-1]``.

    """
    t, v = _as_profile(t, v)
    return _peak(t, v, refine)


def _peak(t, v, refine=True) -> Tuple[float, float]:
    """Return peak_speed() of a validated profile."""
    i = int(np.argmax(v))
    t_pk, v_pk = t[i], v[i]
    if refine and 0 < i < v.size - 1:
        # Parabola v[i] + c1 x + c2 x^2 (x = t - t[i]) through the peak and its neighbours.
        x0, x2 = t[i - 1] - t[i], t[i + 1] - t[i]
        d0, d2 = (v[i - 1] - v[i]) / x0, (v[i + 1] - v[i]) / x2
        c2 = (d2 - d0) / (x2 - x0)
        c1 = d2 - c2 * x2
        if c2 < 0.0:
            xv = float(min(max(-c1 / (2.0 * c2), x0), x2))
            t_pk = t[i] + xv
            v_pk = max(v_pk, v[i] + xv * (c1 + c2 * xv))
    return float(v_pk), float(100.0 * (t_pk - t[0]) / (t[-1] - t[0]))


def peak_time_percent(t, v, refine: bool = True) -> float:
    """Return the time of peak speed in % of the movement duration (Fig. 8)."""
    return peak_speed(t, v, refine=refine)[1]


def mean_speed(t, v) -> float:
    """Return the time-averaged speed, integral(v dt) / duration (trapezoid)."""
    return _mean_speed(*_as_profile(t, v))


def _mean_speed(t, v) -> float:
    """Return mean_speed() of a validated profile."""
    return _trapezoid(v, t) / float(t[-1] - t[0])


def dwell_fraction(t, v, share: float = DWELL_SHARE) -> float:
    """
    Return the share of the duration during which the speed is below ``share`` of its peak.

    Exact for the piecewise-linear profile through the samples.
    """
    return _dwell_fraction(*_as_profile(t, v), share)


def _dwell_fraction(t, v, share) -> float:
    """Return dwell_fraction() of a validated profile."""
    threshold = share * float(np.max(v))
    low, high = np.minimum(v[:-1], v[1:]), np.maximum(v[:-1], v[1:])
    span = np.where(high > low, high - low, 1.0)
    # Part of each interval below the threshold: all, none, or where the line crosses it.
    below = np.where(high <= threshold, 1.0,
                     np.where(low >= threshold, 0.0, (threshold - low) / span))
    return float(np.sum(below * np.diff(t)) / (t[-1] - t[0]))


# ----------------------------------------------------------------------------
# Detour report
# ----------------------------------------------------------------------------

def joint_overshoot(q, start, goal) -> np.ndarray:
    """
    Return how far each joint goes beyond the interval between its start and goal angles.

    ``q`` is (n, 2) joint samples (rad); returns (2,) rad, 0 for a joint that
    stays within [min(start, goal), max(start, goal)].
    """
    q_min, q_max = joint_extremes(q)
    low, high = np.minimum(start, goal), np.maximum(start, goal)
    return np.maximum(np.maximum(low - q_min, q_max - high), 0.0)


def joint_extremes(q) -> Tuple[np.ndarray, np.ndarray]:
    """Return the smallest and the largest value of each column of (n, k) samples."""
    q = np.asarray(q, dtype=float)   # by column: an axis-0 reduction over k = 2 is 5x slower
    columns = [q[:, j] for j in range(q.shape[1])]
    return np.array([c.min() for c in columns]), np.array([c.max() for c in columns])


@dataclasses.dataclass(frozen=True)
class DetourReport:
    """How far a plan strays from the direct reach."""

    max_overshoot: Tuple[float, float]   # rad per joint beyond [min, max] of start and goal
    path_length_ratio: float             # hand path length / straight distance (NC, eq. 25)
    dwell_fraction: float                # share of the time with speed < DWELL_SHARE of peak

    def as_dict(self) -> Dict[str, object]:
        """Return the report as a plain dict (max_overshoot as a list)."""
        return {'max_overshoot': list(self.max_overshoot),
                'path_length_ratio': self.path_length_ratio,
                'dwell_fraction': self.dwell_fraction}


def detour_report(t, hand, speed, q, start, goal) -> DetourReport:
    """
    Return the DetourReport of a movement.

    ``hand`` (m) and ``speed`` (m/s) are sampled at ``t`` (s), from the start
    to the goal; the joint samples ``q`` (rad) may be at other, denser times.
    """
    t, v = _as_profile(t, speed)
    return _detour_report(t, v, normal_curvature(hand), q, start, goal)


def _detour_report(t, v, nc, q, start, goal) -> DetourReport:
    """Return detour_report() of a validated profile whose path has normal curvature nc."""
    overshoot = joint_overshoot(q, start, goal)
    return DetourReport(max_overshoot=(float(overshoot[0]), float(overshoot[1])),
                        path_length_ratio=nc, dwell_fraction=_dwell_fraction(t, v, DWELL_SHARE))


# ----------------------------------------------------------------------------
# Statistics over reaches (eq. 26)
# ----------------------------------------------------------------------------

def _xy(x, y) -> Tuple[np.ndarray, np.ndarray]:
    """Validate two paired sequences of equal length (>= 2)."""
    x = _as_series(x, 'x')
    y = _as_series(y, 'y')
    if x.size != y.size:
        raise ValueError(f'x and y must have the same length, got {x.size} and {y.size}')
    return x, y


def pearson_r(x, y) -> float:
    """Return the Pearson correlation coefficient r of two sequences (eq. 26)."""
    x, y = _xy(x, y)
    dx = x - x.mean()
    dy = y - y.mean()
    sxx = float(dx @ dx)
    syy = float(dy @ dy)
    if not (sxx > 0.0 and syy > 0.0):
        raise ValueError('correlation undefined for a constant sequence')
    return float(np.clip((dx @ dy) / np.sqrt(sxx * syy), -1.0, 1.0))


def regression_line(x, y) -> Tuple[float, float]:
    """Return ``(slope, intercept)`` of the least-squares line of y on x."""
    x, y = _xy(x, y)
    dx = x - x.mean()
    sxx = float(dx @ dx)
    if not sxx > 0.0:
        raise ValueError('regression slope undefined for constant x')
    slope = float(dx @ (y - y.mean())) / sxx
    return slope, float(y.mean() - slope * x.mean())


def regression_slope(x, y) -> float:
    """Return the least-squares regression slope of y on x (1 for a perfect match)."""
    return regression_line(x, y)[0]


# ----------------------------------------------------------------------------
# Convenience
# ----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class TrajectoryMetrics:
    """Section 2.4 / Fig. 8 metrics of one reaching movement."""

    nc: float                  # normal curvature (eq. 25)
    mxc: float                 # largest distance to the start-end line, m
    mdc: float                 # distance to the start-end line at half the chord, m
    tc: float                  # mean distance to the start-end line, chord-averaged, m
    w: float                   # signed path-chord area, positive to the right, m^2
    peak_speed: float          # peak tangential speed, m/s
    peak_time_percent: float   # time of the peak speed, % of the duration
    mean_speed: float          # time-averaged speed, m/s

    def as_dict(self) -> Dict[str, float]:
        """Return the metrics as a plain dict."""
        return dataclasses.asdict(self)


def trajectory_metrics(t, hand, speed=None, tc_method: str = 'chord') -> TrajectoryMetrics:
    """
    Compute the curvature indices and speed metrics of one movement.

    ``hand`` (n, 2) (m) and ``speed`` (m/s; None: from ``hand`` by finite
    differences, eq. 24) are sampled at the strictly increasing times ``t``
    (s); ``tc_method`` as for total_curvature().
    """
    _check_tc_method(tc_method)
    return _trajectory_metrics(*_as_movement(t, hand, speed), tc_method)


def movement_report(t, hand, speed, q, start, goal) -> Tuple[TrajectoryMetrics, DetourReport]:
    """
    Return trajectory_metrics() and detour_report() of one movement.

    The samples are validated and the path put in its chord frame once.
    """
    t, p, v = _as_movement(t, hand, speed)
    metrics = _trajectory_metrics(t, p, v, 'chord')
    return metrics, _detour_report(t, v, metrics.nc, q, start, goal)


def _as_movement(t, hand, speed):
    """Validate a hand path with its times and speed (None: by finite differences)."""
    p = _as_path(hand)
    t = _as_time(t, p.shape[0])
    t, v = _as_profile(t, speed_from_path(t, p) if speed is None else speed)
    return t, p, v


def _trajectory_metrics(t, p, v, tc_method):
    """Return trajectory_metrics() of validated samples."""
    ci = _curvature_indices(p, tc_method)
    v_pk, t_pk = _peak(t, v)
    return TrajectoryMetrics(
        nc=ci.nc, mxc=ci.mxc, mdc=ci.mdc, tc=ci.tc, w=ci.w,
        peak_speed=v_pk, peak_time_percent=t_pk, mean_speed=_mean_speed(t, v),
    )
