"""
C2 piecewise quintic Hermite interpolation through values, first and second derivatives.

On each interval [t_i, t_i+1] of length h the interpolant is the unique quintic

    y(t_i + s) = y_i + y'_i s + y''_i s^2 / 2 + c3 s^3 + c4 s^4 + c5 s^5,   0 <= s <= h,

that also takes the value, slope and curvature of node i+1 at s = h. With the
residuals of the second-order Taylor polynomial of node i at s = h,

    r0 = y_i+1 - y_i - y'_i h - y''_i h^2 / 2,   r1 = y'_i+1 - y'_i - y''_i h,
    r2 = y''_i+1 - y''_i,

the three end conditions give

    c3 = (10 r0 - 4 r1 h + r2 h^2 / 2) / h^3,
    c4 = (-15 r0 + 7 r1 h - r2 h^2) / h^4,
    c5 = (6 r0 - 3 r1 h + r2 h^2 / 2) / h^5.

The pieces match in value, first and second derivative at the nodes, so the
interpolant is C2, and it is exact for any polynomial of degree <= 5. This is
how ROS 2's joint_trajectory_controller interpolates between trajectory points
that carry positions, velocities and accelerations (quintic spline per
segment). The mock robot's reference (simulation.Reference) and the gradient
solver's output (solvers.gradient) both use it.
"""

import numpy as np


class QuinticHermite:
    """
    The C2 quintic Hermite interpolant of samples at nodes ``t`` (see the module docstring).

    ``t`` (n,) is strictly increasing with n >= 2; ``y``, ``yd``, ``ydd`` are
    the values and the first and second derivatives at the nodes, each of shape
    (n, ...) (for example n x 2 joint angles). ``coefficients`` (n - 1, 6, ...)
    holds c0..c5 of each interval in ascending powers of s = t - t_i.
    """

    def __init__(self, t, y, yd, ydd):
        """Compute the coefficients of every interval."""
        t = np.asarray(t, dtype=float)
        y, yd, ydd = (np.asarray(v, dtype=float) for v in (y, yd, ydd))
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0.0):
            raise ValueError('quintic Hermite nodes must be 2 or more strictly increasing times')
        if y.shape[:1] != t.shape or yd.shape != y.shape or ydd.shape != y.shape:
            raise ValueError(f'values and derivatives must all have shape ({t.size}, ...)')
        h = np.diff(t).reshape((-1,) + (1,) * (y.ndim - 1))
        r0 = y[1:] - y[:-1] - yd[:-1] * h - 0.5 * ydd[:-1] * h * h
        r1 = yd[1:] - yd[:-1] - ydd[:-1] * h
        r2 = ydd[1:] - ydd[:-1]
        self.t = t
        self.coefficients = np.stack((
            y[:-1], yd[:-1], 0.5 * ydd[:-1],
            (10.0 * r0 - 4.0 * r1 * h + 0.5 * r2 * h * h) / h ** 3,
            (-15.0 * r0 + 7.0 * r1 * h - r2 * h * h) / h ** 4,
            (6.0 * r0 - 3.0 * r1 * h + 0.5 * r2 * h * h) / h ** 5), axis=1)

    def __call__(self, times):
        """
        Return the value and the first and second derivatives at ``times``.

        Each has shape times.shape + the samples' trailing shape. A time in
        [t_i, t_i+1) uses interval i, t_n-1 the last one; times outside
        [t_0, t_n-1] extrapolate the first or last interval's quintic.
        """
        times = np.asarray(times, dtype=float)
        flat = times.reshape(-1)
        idx = np.clip(np.searchsorted(self.t, flat, side='right') - 1, 0, self.t.size - 2)
        c = self.coefficients[idx]
        s = (flat - self.t[idx]).reshape((-1,) + (1,) * (c.ndim - 2))
        c0, c1, c2, c3, c4, c5 = (c[:, k] for k in range(6))
        value = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
        slope = c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
        curvature = 2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
        shape = times.shape + c.shape[2:]
        return value.reshape(shape), slope.reshape(shape), curvature.reshape(shape)
