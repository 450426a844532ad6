"""
The reference curve: an arc-length parametrised path with heading and curvature.

A :class:`ReferencePath` is stored as knots ``s_i`` (arc length [m]) with position ``p_i``, tangent
angle ``theta_i`` (unwrapped) and signed curvature ``kappa_i`` (left turn positive, REP-103).
Between knots the position is the cubic Hermite curve through ``p_i`` with tangents
``(cos theta_i, sin theta_i)``, and the tangent angle the cubic Hermite through ``theta_i`` with
slopes ``kappa_i``; the curvature is that slope, so it is continuous along the path. The builders
(:mod:`lhd_smpc.path.builders`) sample their curve's exact derivatives at the knots, so circles
and lines are reproduced to rounding and smooth curves to O(h^4). The closest point to a
position is :mod:`lhd_smpc.path.projection`.

Closed paths wrap ``s`` modulo their length; open paths clamp it to ``[0, length]``.
"""

import bisect
import math

from lhd_smpc.geometry import wrap_angle
from lhd_smpc.path.builders import (_as_number, _as_points, _PREVIEW_LIST_LIMIT, _TWO_PI,
                                    DUPLICATE_DISTANCE, MAX_KNOTS, PathBuilders)
from lhd_smpc.path.projection import PathProjection
import numpy as np


class ReferencePath(PathBuilders, PathProjection):
    """
    An arc-length parametrised planar path, open or closed (see the module docstring).

    :param s: knot arc lengths [m], strictly increasing from 0
    :param xy: knot positions, shape (N, 2) [m]
    :param heading: knot tangent angles [rad], unwrapped (continuous along the path)
    :param curvature: knot signed curvatures, left positive [1/m]
    :param closed: the path is a loop; then the last knot repeats the first (same position,
        heading up to a multiple of 2 pi)
    :raises ValueError: naming the argument, for wrong shapes, non-finite values, fewer than two
        knots, non-increasing ``s`` or a closed path whose ends do not meet
    """

    def __init__(self, s, xy, heading, curvature, closed=False):
        s = np.asarray(s, dtype=float).reshape(-1)
        xy = _as_points(xy, 'xy')
        heading = np.asarray(heading, dtype=float).reshape(-1)
        curvature = np.asarray(curvature, dtype=float).reshape(-1)
        count = len(s)
        if count < 2:
            raise ValueError(f's: a path needs at least two knots, got {count}')
        if count > MAX_KNOTS:
            raise ValueError(f's: {count} knots, more than the {MAX_KNOTS} a path may have')
        for name, array in (('xy', xy), ('heading', heading), ('curvature', curvature)):
            if len(array) != count:
                raise ValueError(f'{name}: expected {count} entries like s, got {len(array)}')
        for name, array in (('s', s), ('heading', heading), ('curvature', curvature)):
            if not np.all(np.isfinite(array)):
                raise ValueError(f'{name}: non-finite value')
        if s[0] != 0.0:
            raise ValueError(f's: must start at 0, got {s[0]!r}')
        if not np.all(np.diff(s) > 0.0):
            raise ValueError('s: must be strictly increasing (zero-length segment)')
        if np.any(np.abs(np.diff(heading)) > math.pi / 2):
            raise ValueError('heading: jumps by more than pi/2 between knots (unwrap it)')
        if closed:
            gap = float(np.hypot(*(xy[-1] - xy[0])))
            if gap > DUPLICATE_DISTANCE * max(1.0, float(s[-1])):
                raise ValueError(f'xy: a closed path must end where it starts, gap {gap:.3g} m')
            turns = (heading[-1] - heading[0]) / (2.0 * math.pi)
            if abs(turns - round(turns)) > 1e-6:
                raise ValueError('heading: a closed path must end with its start heading')
        self.closed = bool(closed)
        self._s = s
        self._xy = xy
        self._heading = heading
        self._curvature = curvature
        self.length = float(s[-1])
        self._set_chords(s, xy)
        # Segment table of the vectorised evaluation, one row per segment (one fancy index
        # fetches a whole segment): its start s_i and length h_i, then for each end knot the
        # values (x, y, heading) and their Hermite slopes (the tangent's direction cosines,
        # curvature); and the inner knots for the segment search.
        knot_values = np.column_stack((xy, heading))
        knot_slopes = np.column_stack((np.cos(heading), np.sin(heading), curvature))
        self._segment_table = np.column_stack((
            s[:-1], np.diff(s), knot_values[:-1], knot_slopes[:-1], knot_values[1:],
            knot_slopes[1:]))
        self._inner_knots = s[1:-1].copy()
        # The same as lists, for the evaluation point by point (Python floats are faster one by
        # one): as they are for the preview, with the direction cosines of math for the
        # projection's scalar evaluation.
        self._segment_rows = self._segment_table.tolist()
        self._scalar_rows = [row[:5] + [math.cos(row[4]), math.sin(row[4])] + row[7:11]
                             + [math.cos(row[10]), math.sin(row[10]), row[13]]
                             for row in self._segment_rows]
        self._inner_list = self._inner_knots.tolist()

    def __repr__(self):
        kind = 'closed' if self.closed else 'open'
        return f'ReferencePath({kind}, length={self.length:.3f} m, knots={len(self._s)})'

    @property
    def knots(self):
        """Return the knot arrays ``(s, xy, heading, curvature)`` (copies)."""
        return (self._s.copy(), self._xy.copy(), self._heading.copy(), self._curvature.copy())

    # --------------------------------------------------------------------------------- evaluation
    def _wrap_s(self, s):
        if self.closed:
            wrapped = np.mod(s, self.length)
            return np.where(wrapped >= self.length, 0.0, wrapped)
        return np.clip(s, 0.0, self.length)

    def _evaluate(self, s):
        """Return position (..., 2), unwrapped heading and curvature at wrapped ``s``."""
        # The segment i with s_i <= s < s_i+1, clamped to the first and the last.
        segment = self._segment_table[np.searchsorted(self._inner_knots, s, side='right')]
        h = segment[..., 1]
        t = (s - segment[..., 0]) / h
        t2 = t * t
        t3 = t2 * t
        # Hermite basis h00 = 2t^3 - 3t^2 + 1, h10 = t^3 - 2t^2 + t, h01 = -2t^3 + 3t^2,
        # h11 = t^3 - t^2 and its derivatives, sharing their common terms.
        three_t2 = 3.0 * t2
        cubic = 2.0 * t3 - three_t2
        h00, h10, h01, h11 = cubic + 1.0, t3 - 2.0 * t2 + t, 0.0 - cubic, t3 - t2
        d00 = 6.0 * t2 - 6.0 * t
        d10, d01, d11 = three_t2 - 4.0 * t + 1.0, 0.0 - d00, three_t2 - 2.0 * t
        a, b = h10 * h, h11 * h
        # x, y and heading at once: columns 2-4 and 8-10 hold the end values, 5-7 and 11-13
        # their slopes (each column gets the same operations in the same order as alone).
        values = (h00[..., None] * segment[..., 2:5] + a[..., None] * segment[..., 5:8]
                  + h01[..., None] * segment[..., 8:11] + b[..., None] * segment[..., 11:14])
        th0, th1 = segment[..., 4], segment[..., 10]
        curvature = (d00 * th0 + d01 * th1) / h + d10 * segment[..., 7] + d11 * segment[..., 13]
        return values[..., :2], values[..., 2], curvature

    def _evaluate_scalar(self, s):
        """Return ``x, y, heading (unwrapped), curvature`` at a wrapped scalar ``s``."""
        s0, h, x0, y0, th0, cos0, sin0, k0, x1, y1, th1, cos1, sin1, k1 = \
            self._scalar_rows[bisect.bisect_right(self._inner_list, s)]
        t = (s - s0) / h
        t2 = t * t
        t3 = t2 * t
        h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
        a, b = h10 * h, h11 * h
        x = h00 * x0 + a * cos0 + h01 * x1 + b * cos1
        y = h00 * y0 + a * sin0 + h01 * y1 + b * sin1
        heading = h00 * th0 + a * k0 + h01 * th1 + b * k1
        curvature = ((6 * t2 - 6 * t) * (th0 - th1) / h + (3 * t2 - 4 * t + 1) * k0
                     + (3 * t2 - 2 * t) * k1)
        return x, y, heading, curvature

    def _preview_lists(self, s, step, count):
        """
        Return :meth:`preview` as lists: ``s_k``, the flat ``x, y`` pairs, heading, curvature.

        :meth:`_wrap_s`, :meth:`_evaluate` and :func:`wrap_angle` point by point on Python
        floats, with the same operations in the same order (so the same values): for the
        dozen points of an MPC preview this is several times faster than numpy.
        """
        rows, inner, bisect_right = self._segment_rows, self._inner_list, bisect.bisect_right
        length, closed = self.length, self.closed
        pi, two_pi = math.pi, _TWO_PI
        s_k, xy, headings, curvatures = [], [], [], []
        for k in range(count + 1):
            q = s + step * k
            if closed:
                q %= length
                if q >= length:
                    q = 0.0
            else:
                q = min(max(q, 0.0), length)
            s0, h, x0, y0, th0, cos0, sin0, k0, x1, y1, th1, cos1, sin1, k1 = \
                rows[bisect_right(inner, q)]
            t = (q - s0) / h
            t2 = t * t
            t3 = t2 * t
            three_t2 = 3.0 * t2
            cubic = 2.0 * t3 - three_t2
            h00, h01 = cubic + 1.0, 0.0 - cubic
            a, b = (t3 - 2.0 * t2 + t) * h, (t3 - t2) * h
            d00 = 6.0 * t2 - 6.0 * t
            heading = (h00 * th0 + a * k0 + h01 * th1 + b * k1 + pi) % two_pi - pi
            s_k.append(q)
            xy.append(h00 * x0 + a * cos0 + h01 * x1 + b * cos1)
            xy.append(h00 * y0 + a * sin0 + h01 * y1 + b * sin1)
            headings.append(pi if heading == -pi else heading)
            curvatures.append((d00 * th0 + (0.0 - d00) * th1) / h + (three_t2 - 4.0 * t + 1.0) * k0
                              + (three_t2 - 2.0 * t) * k1)
        return s_k, xy, headings, curvatures

    def wrap(self, s):
        """Map arc length(s) into the path: modulo the length (closed) or clamped (open)."""
        wrapped = self._wrap_s(np.asarray(s, dtype=float))
        return float(wrapped) if wrapped.ndim == 0 else wrapped

    def position(self, s):
        """Return the position at arc length ``s`` (scalar or array) [m]: shape ``(..., 2)``."""
        position, _, _ = self._evaluate(self._wrap_s(np.asarray(s, dtype=float)))
        return position

    def heading(self, s):
        """Return the tangent angle(s) at arc length ``s``, wrapped to (-pi, pi] [rad]."""
        _, heading, _ = self._evaluate(self._wrap_s(np.asarray(s, dtype=float)))
        heading = wrap_angle(heading)
        return float(heading) if np.ndim(heading) == 0 else heading

    def curvature(self, s):
        """Return the signed curvature at arc length ``s`` (scalar or array), left + [1/m]."""
        _, _, curvature = self._evaluate(self._wrap_s(np.asarray(s, dtype=float)))
        return float(curvature) if np.ndim(curvature) == 0 else curvature

    def preview(self, s, step, count):
        """
        Return the path at ``s_k = s + step k`` for ``k = 0..count`` (the MPC's preview).

        With ``step = v T_s`` these are the reference poses at the prediction instants. Closed
        paths wrap, open paths clamp at their ends (the preview then repeats the end point).

        :param s: start arc length [m]
        :param step: arc length between consecutive points [m] (may be 0 or negative)
        :param count: number of steps ``N_p`` (>= 0)
        :return: ``(s_k (count+1,), xy (count+1, 2), heading (count+1,), curvature (count+1,))``,
            heading wrapped to (-pi, pi]
        :raises ValueError: ``count`` negative or not an integer, ``s`` or ``step`` non-finite
        """
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
            raise ValueError(f'count: expected an integer >= 0, got {count!r}')
        s = _as_number(s, 's')
        step = _as_number(step, 'step')
        if count < _PREVIEW_LIST_LIMIT:
            s_k, xy, heading, curvature = self._preview_lists(s, step, count)
            return (np.array(s_k), np.array(xy).reshape(count + 1, 2), np.array(heading),
                    np.array(curvature))
        s_k = self._wrap_s(s + step * np.arange(count + 1))
        position, heading, curvature = self._evaluate(s_k)
        return s_k, position, wrap_angle(heading), curvature

    def pose_count(self, spacing):
        """Return how many poses :meth:`sample` gives at ``spacing`` [m], both ends included."""
        spacing = _as_number(spacing, 'spacing', positive=True)
        return max(1, math.ceil(self.length / spacing - 1e-9)) + 1

    def sample(self, spacing):
        """
        Return poses at equal arc-length steps of at most ``spacing`` [m], both ends included.

        A closed path's last pose repeats its first, which :meth:`from_poses` recognises.

        :return: ``(xy (M, 2), yaw (M,))``, yaw wrapped to (-pi, pi]
        :raises ValueError: more than :data:`MAX_KNOTS` poses (a consumer could not rebuild the
            path from them), checked before they are computed
        """
        count = self.pose_count(spacing)
        if count > MAX_KNOTS:
            raise ValueError(f'spacing: {spacing:g} m gives {count} poses on a '
                             f'{self.length:.1f} m path, more than the {MAX_KNOTS} a path may '
                             'have')
        s = np.linspace(0.0, self.length, count)
        position, heading, _ = self._evaluate(s)
        if self.closed:
            position[-1] = position[0]
        return position, wrap_angle(heading)
