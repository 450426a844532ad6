"""
Reference paths: arc-length parametrised curves with heading, curvature and projection.

This is the paper's "trajectory planner" (Nayl et al., MED 2012, §III, Fig. 4): it generates the
desired path in planar coordinates, which :mod:`lhd_smpc.tracking` then translates into the
displacement, heading and curvature errors of §II.C.

A :class:`ReferencePath` is stored as knots ``s_i`` (arc length [m]) with position ``p_i``, tangent
angle ``theta_i`` (unwrapped) and signed curvature ``kappa_i`` (left turn positive, REP-103).
Between knots the position is the cubic Hermite curve through ``p_i`` with tangents
``(cos theta_i, sin theta_i)``, and the tangent angle the cubic Hermite through ``theta_i`` with
slopes ``kappa_i``; the curvature is that slope, so it is continuous along the path. The builders
sample their curve's exact derivatives at the knots, so circles and lines are reproduced to
rounding and smooth curves to O(h^4).

Closed paths wrap ``s`` modulo their length; open paths clamp it to ``[0, length]``.
"""

import bisect
import csv
from dataclasses import dataclass
import math
import os

from lhd_smpc.geometry import wrap_angle
from lhd_smpc.validation import finite_number, NUMPY_REALS
import numpy as np
from scipy.interpolate import CubicSpline

DEFAULT_SPACING = 0.1
PATH_TYPES = ('circle', 'line', 'figure_eight', 's_curve', 'waypoints', 'csv')
DIRECTIONS = ('ccw', 'cw')
# Two points closer than this are the same point [m].
DUPLICATE_DISTANCE = 1e-6
# The most knots a path may have (20 km at the default spacing): the projection tables take
# about 1.3 kB per knot, so a radius of 1e12 m is a clear error, not an out-of-memory crash.
MAX_KNOTS = 200_000
# Five-point Gauss-Legendre rule on [0, 1] for arc lengths.
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)
_GAUSS_X = 0.5 * (_GAUSS_X + 1.0)
_GAUSS_W = 0.5 * _GAUSS_W


@dataclass(frozen=True)
class ProjectionSettings:
    """
    How :meth:`ReferencePath.project` searches for the closest point.

    :param window_behind: the windowed search covers ``[s_hint - window_behind, s_hint +
        window_ahead]`` [m]
    :param window_ahead: see ``window_behind`` [m]
    :param lost_distance: a windowed result farther than this from the pose triggers a full search,
        and a final result farther than this sets ``lost`` [m]
    :param branch_margin: in a full search given the pose's heading, the local distance minima
        within this much of the nearest are branches of about the same distance (a figure
        eight's crossing), and the one whose tangent is nearest the heading is taken [m]
    :raises ValueError: naming the field, for a non-finite or non-positive value
    """

    window_behind: float = 2.0
    window_ahead: float = 6.0
    lost_distance: float = 3.0
    branch_margin: float = 1.0

    def __post_init__(self):
        for name in ('window_behind', 'window_ahead', 'lost_distance', 'branch_margin'):
            finite_number(name, getattr(self, name), 0.0, strict=True)


_DEFAULT_SETTINGS = ProjectionSettings()
# Previews shorter than this are evaluated point by point on floats, longer ones by numpy.
_PREVIEW_LIST_LIMIT = 64
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Projection:
    """
    The closest point of a path to a position.

    :param s: arc length of the closest point [m], in ``[0, length)`` (closed) or
        ``[0, length]`` (open)
    :param point: the closest point ``(x, y)`` [m]
    :param heading: tangent angle there, in (-pi, pi] [rad]
    :param curvature: signed curvature there, left positive [1/m]
    :param lateral: signed offset of the position from the path along the left normal, left
        positive [m] (the displacement error ``e_d`` of §II.C)
    :param distance: Euclidean distance from the position to ``point`` [m]
    :param lost: the position is farther than ``lost_distance`` from the path even after a full
        search
    :param full_search: the whole path was searched (no hint, or the windowed search failed)
    """

    s: float
    point: np.ndarray
    heading: float
    curvature: float
    lateral: float
    distance: float
    lost: bool
    full_search: bool


def _all_finite(array):
    """Return whether every value of ``array`` is finite."""
    if array.size < _PREVIEW_LIST_LIMIT:
        # On Python floats: faster than numpy's for the few values of a preview.
        return all(map(math.isfinite, array.ravel().tolist()))
    return bool(np.isfinite(array).all())


def _as_points(points, name):
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f'{name}: expected an array of shape (N, 2), got shape {array.shape}')
    if not _all_finite(array):
        bad = int(np.flatnonzero(~np.all(np.isfinite(array), axis=1))[0])
        raise ValueError(f'{name}: non-finite coordinate at index {bad}')
    return array


def _as_pair(value, name):
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        raise ValueError(f'{name}: expected two finite numbers (x, y), got {value!r}')
    return array


def _as_number(value, name, positive=False):
    return finite_number(name, value, 0.0 if positive else None, strict=True,
                         types=NUMPY_REALS)


def distinct_indices(points):
    """Return the indices of ``points`` (N, 2) without consecutive repeated positions."""
    keep = [0]
    for index in range(1, len(points)):
        if math.hypot(*(points[index] - points[keep[-1]])) > DUPLICATE_DISTANCE:
            keep.append(index)
    return keep


def parametric_curvature(dp, ddp):
    """Return the curvature ``(x' y'' - y' x'') / |p'|^3`` of a plane curve [1/m], per row."""
    speed = np.hypot(dp[:, 0], dp[:, 1])
    return (dp[:, 0] * ddp[:, 1] - dp[:, 1] * ddp[:, 0]) / speed ** 3


def _remove_duplicates(points, closed):
    """Drop consecutive repeated points (and a closing point equal to the first)."""
    points = points[distinct_indices(points)]
    if closed and len(points) > 1 and np.hypot(*(points[-1] - points[0])) <= DUPLICATE_DISTANCE:
        points = points[:-1]
    return points


def _sample_parametric(curve, breaks, spacing, closed):
    """
    Knots of a smooth parametric curve at arc-length spacing of at most ``spacing``.

    :param curve: ``curve(u) -> (p, dp, ddp)``, each of shape (n, 2), for an array ``u``
    :param breaks: increasing parameter values that become knots (pieces between them smooth)
    :return: ``(s, xy, heading, curvature)``
    """
    spacing = _as_number(spacing, 'spacing', positive=True)
    lengths = [_arc_lengths(curve, np.linspace(u_a, u_b, 33)).sum()
               for u_a, u_b in zip(breaks[:-1], breaks[1:])]
    pieces = [max(1, math.ceil(length / spacing - 1e-9)) for length in lengths]
    if sum(pieces) + 1 > MAX_KNOTS:
        raise ValueError(f'spacing: a {sum(lengths):.6g} m path at {spacing:g} m needs '
                         f'{sum(pieces) + 1} knots, more than the {MAX_KNOTS} a path may have')
    knots_u = [np.array([breaks[0]])]
    for u_a, u_b, count in zip(breaks[:-1], breaks[1:], pieces):
        knots_u.append(np.linspace(u_a, u_b, count + 1)[1:])
    u = np.concatenate(knots_u)
    segment = _arc_lengths(curve, u)
    s = np.concatenate(([0.0], np.cumsum(segment)))
    xy, dp, ddp = curve(u)
    speed = np.hypot(dp[:, 0], dp[:, 1])
    if np.any(speed <= 1e-9 * max(1.0, float(speed.max()))):
        raise ValueError('curve: its tangent vanishes (a cusp); the path has no heading there')
    heading = np.unwrap(np.arctan2(dp[:, 1], dp[:, 0]))
    curvature = parametric_curvature(dp, ddp)
    if closed:
        xy[-1] = xy[0]
        turns = round((heading[-1] - heading[0]) / (2.0 * math.pi))
        heading[-1] = heading[0] + 2.0 * math.pi * turns
        curvature[-1] = curvature[0]
    return s, xy, heading, curvature


def _arc_lengths(curve, u):
    """Arc length of the curve between consecutive parameter values (Gauss-Legendre)."""
    u_a = u[:-1, None]
    width = (u[1:] - u[:-1])[:, None]
    nodes = (u_a + width * _GAUSS_X[None, :]).reshape(-1)
    _, dp, _ = curve(nodes)
    speed = np.hypot(dp[:, 0], dp[:, 1]).reshape(-1, len(_GAUSS_X))
    return (speed * _GAUSS_W[None, :]).sum(axis=1) * width[:, 0]


def load_waypoints_csv(filename):
    """
    Read waypoints from a CSV file: two columns ``x, y`` [m] per line.

    Blank lines and lines starting with ``#`` are skipped, and so is a first row that is not
    numeric (a header such as ``x,y``). Further columns are ignored.

    :raises ValueError: the file cannot be read, or a row has fewer than two numbers (naming the
        line)
    """
    try:
        with open(filename, newline='') as stream:
            rows = list(csv.reader(stream))
    except OSError as error:
        raise ValueError(f'csv_file: cannot read {os.fspath(filename)!r}: {error.strerror}') \
            from None
    points = []
    seen_data = False
    for number, row in enumerate(rows, start=1):
        cells = [cell.strip() for cell in row]
        if not cells or not any(cells) or cells[0].startswith('#'):
            continue
        try:
            if len(cells) < 2:
                raise ValueError
            point = (float(cells[0]), float(cells[1]))
        except ValueError:
            if not seen_data and not points:
                seen_data = True  # a header row
                continue
            raise ValueError(f'csv_file: line {number}: expected two numbers x, y, got '
                             f'{",".join(row)!r}') from None
        seen_data = True
        points.append(point)
    if not points:
        raise ValueError(f'csv_file: no waypoints in {os.fspath(filename)!r}')
    return np.array(points)


class ReferencePath:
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
        # Segment data for the projection: chords between knots, as contiguous arrays (twice
        # over for a closed path, so that any window is one slice, even across s = 0).
        self._segments = count - 1
        repeat = 2 if self.closed else 1
        chord = np.diff(xy, axis=0)
        chord2 = np.maximum(np.einsum('ij,ij->i', chord, chord), 1e-300)
        self._seg_x = np.tile(xy[:-1, 0], repeat)
        self._seg_y = np.tile(xy[:-1, 1], repeat)
        self._seg_dx = np.tile(chord[:, 0], repeat)
        self._seg_dy = np.tile(chord[:, 1], repeat)
        self._seg_inv2 = np.tile(1.0 / chord2, repeat)
        self._seg_s = np.concatenate([s[:-1] + lap * self.length for lap in range(repeat)])
        self._seg_len = np.tile(np.sqrt(chord2), repeat)
        self._seg_s_list = self._seg_s.tolist()
        self._seg_len_list = self._seg_len.tolist()
        self._s_list = s.tolist()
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

    # ----------------------------------------------------------------------------------- builders
    @classmethod
    def circle(cls, center=(0.0, 0.0), radius=10.0, direction='ccw', start_angle=-math.pi / 2,
               spacing=DEFAULT_SPACING):
        """
        Build a closed circle, the paper's scenario path (§IV, Fig. 5).

        :param center: ``(x, y)`` [m]
        :param radius: [m], > 0
        :param direction: ``'ccw'`` (curvature ``+1/radius``) or ``'cw'`` (``-1/radius``)
        :param start_angle: polar angle of the start point ``s = 0`` about the center [rad]; the
            default puts it at the bottom, heading +x when counter-clockwise
        :param spacing: largest knot spacing [m]
        """
        center = _as_pair(center, 'center')
        radius = _as_number(radius, 'radius', positive=True)
        start_angle = _as_number(start_angle, 'start_angle')
        if direction not in DIRECTIONS:
            raise ValueError(f'direction: expected one of {DIRECTIONS}, got {direction!r}')
        sign = 1.0 if direction == 'ccw' else -1.0

        def curve(u):
            angle = start_angle + sign * u
            radial = np.stack((np.cos(angle), np.sin(angle)), axis=1)
            normal = np.stack((-np.sin(angle), np.cos(angle)), axis=1)
            return center + radius * radial, sign * radius * normal, -radius * radial

        return cls(*_sample_parametric(curve, [0.0, 2.0 * math.pi], spacing, True), closed=True)

    @classmethod
    def line(cls, start=(0.0, 0.0), end=(20.0, 0.0), spacing=DEFAULT_SPACING):
        """
        Build an open straight line from ``start`` to ``end`` [m].

        :raises ValueError: the two points coincide
        """
        start = _as_pair(start, 'start')
        end = _as_pair(end, 'end')
        if np.hypot(*(end - start)) <= DUPLICATE_DISTANCE:
            raise ValueError('end: the line needs two distinct points')

        def curve(u):
            u = u[:, None]
            return start + u * (end - start), np.broadcast_to(end - start, u.shape[:1] + (2,)), \
                np.zeros(u.shape[:1] + (2,))

        return cls(*_sample_parametric(curve, [0.0, 1.0], spacing, False), closed=False)

    @classmethod
    def figure_eight(cls, center=(0.0, 0.0), half_length=10.0, half_width=5.0,
                     spacing=DEFAULT_SPACING):
        """
        Build a closed figure eight ``(x, y) = center + (a sin t, b sin 2t)``, t in [0, 2 pi).

        It starts at the crossing (the center) heading up-right, turns right (clockwise) through
        the lobe at ``x > 0`` and left through the other; curvature is continuous.

        :param half_length: ``a``, half the extent along x [m], > 0
        :param half_width: ``b``, half the extent along y [m], > 0
        """
        center = _as_pair(center, 'center')
        a = _as_number(half_length, 'half_length', positive=True)
        b = _as_number(half_width, 'half_width', positive=True)

        def curve(t):
            p = np.stack((a * np.sin(t), b * np.sin(2.0 * t)), axis=1)
            dp = np.stack((a * np.cos(t), 2.0 * b * np.cos(2.0 * t)), axis=1)
            ddp = np.stack((-a * np.sin(t), -4.0 * b * np.sin(2.0 * t)), axis=1)
            return center + p, dp, ddp

        breaks = [0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi, 2.0 * math.pi]
        return cls(*_sample_parametric(curve, breaks, spacing, True), closed=True)

    @classmethod
    def s_curve(cls, start=(0.0, 0.0), heading=0.0, length=20.0, offset=5.0, lead=5.0,
                spacing=DEFAULT_SPACING):
        """
        Build an open S-curve: a lateral shift by ``offset`` over ``length``, between straights.

        In the frame at ``start`` with x along ``heading``: a straight of ``lead``, then
        ``y = offset (u / length - sin(2 pi u / length) / (2 pi))`` for ``u`` in ``[0, length]``,
        then a straight of ``lead``. Heading and curvature are continuous (the curvature is zero
        where the straights join). ``offset > 0`` shifts to the left.

        :param length: [m], > 0
        :param offset: [m], any sign (0 gives a straight line)
        :param lead: straight before and after [m], >= 0
        """
        start = _as_pair(start, 'start')
        heading = _as_number(heading, 'heading')
        length = _as_number(length, 'length', positive=True)
        offset = _as_number(offset, 'offset')
        lead = _as_number(lead, 'lead')
        if lead < 0.0:
            raise ValueError(f'lead: must be >= 0, got {lead!r}')
        rotation = np.array([[math.cos(heading), -math.sin(heading)],
                             [math.sin(heading), math.cos(heading)]])
        omega = 2.0 * math.pi / length

        def curve(u):
            inside = (u > 0.0) & (u < length)
            clipped = np.clip(u, 0.0, length)
            y = offset * (clipped / length - np.sin(omega * clipped) / (2.0 * math.pi))
            dy = np.where(inside, offset / length * (1.0 - np.cos(omega * clipped)), 0.0)
            ddy = np.where(inside, offset / length * omega * np.sin(omega * clipped), 0.0)
            local = np.stack((u + lead, y), axis=1)
            dlocal = np.stack((np.ones_like(u), dy), axis=1)
            ddlocal = np.stack((np.zeros_like(u), ddy), axis=1)
            return start + local @ rotation.T, dlocal @ rotation.T, ddlocal @ rotation.T

        breaks = ([-lead] if lead > 0.0 else []) + [0.0, length] + \
            ([length + lead] if lead > 0.0 else [])
        return cls(*_sample_parametric(curve, breaks, spacing, False), closed=False)

    @classmethod
    def from_waypoints(cls, waypoints, closed=False, spacing=DEFAULT_SPACING):
        """
        Build a path through waypoints, smoothed by a cubic spline (curvature continuous).

        The spline is parametrised by the chord length and is natural (zero curvature at the
        ends) for an open path, periodic for a closed one. It passes through every waypoint;
        consecutive repeated points (and a last point equal to the first on a closed path) are
        removed first.

        :param waypoints: array-like of shape (N, 2) [m], or the name of a CSV file
            (:func:`load_waypoints_csv`)
        :param closed: the path is a loop
        :raises ValueError: non-finite coordinates, fewer than two distinct points (three for a
            closed path), or a spline with a cusp
        """
        if isinstance(waypoints, (str, os.PathLike)):
            waypoints = load_waypoints_csv(waypoints)
        points = _remove_duplicates(_as_points(waypoints, 'waypoints'), closed)
        needed = 3 if closed else 2
        if len(points) < needed:
            raise ValueError(f'waypoints: need at least {needed} distinct points for '
                             f'{"a closed" if closed else "an open"} path, got {len(points)}')
        if closed:
            points = np.vstack((points, points[:1]))
        chord = np.hypot(*np.diff(points, axis=0).T)
        u = np.concatenate(([0.0], np.cumsum(chord)))
        spline = CubicSpline(u, points, bc_type='periodic' if closed else 'natural')
        first, second = spline.derivative(1), spline.derivative(2)

        def curve(t):
            return spline(t), first(t), second(t)

        return cls(*_sample_parametric(curve, u, spacing, closed), closed=closed)

    @classmethod
    def from_poses(cls, xy, yaw, closed=None):
        """
        Rebuild a path from sampled poses, e.g. a received ``nav_msgs/Path``.

        The poses become the knots. Between two poses the arc length is that of the circular arc
        with their headings, ``chord * (dtheta / 2) / sin(dtheta / 2)`` (exact on circles and
        lines), and the knot curvature is the heading change over the two adjacent intervals.
        Consecutive repeated poses are removed.

        :param xy: positions, shape (N, 2) [m]
        :param yaw: headings, shape (N,) [rad]
        :param closed: ``None`` detects a loop: the last pose repeats the first
        :raises ValueError: fewer than two distinct poses, non-finite values, or headings that do
            not follow the positions (more than 1 rad off the chord between two poses)
        """
        xy = _as_points(xy, 'xy')
        yaw = np.asarray(yaw, dtype=float).reshape(-1)
        if len(yaw) != len(xy):
            raise ValueError(f'yaw: expected {len(xy)} headings, got {len(yaw)}')
        if not np.all(np.isfinite(yaw)):
            raise ValueError('yaw: non-finite heading')
        keep = distinct_indices(xy)
        xy, yaw = xy[keep], yaw[keep]
        if len(xy) < 2:
            raise ValueError(f'xy: a path needs at least two distinct poses, got {len(xy)}')
        if closed is None:
            closed = len(xy) >= 4 and np.hypot(*(xy[-1] - xy[0])) <= DUPLICATE_DISTANCE * 10
        elif closed and np.hypot(*(xy[-1] - xy[0])) > DUPLICATE_DISTANCE * 10:
            xy = np.vstack((xy, xy[:1]))
            yaw = np.append(yaw, yaw[0])
        if closed:
            xy[-1] = xy[0]
        chord_vec = np.diff(xy, axis=0)
        chord = np.hypot(chord_vec[:, 0], chord_vec[:, 1])
        chord_angle = np.arctan2(chord_vec[:, 1], chord_vec[:, 0])
        off = (np.abs(wrap_angle(chord_angle - yaw[:-1]))
               + np.abs(wrap_angle(chord_angle - yaw[1:])))
        if np.any(off > 2.0):
            bad = int(np.argmax(off > 2.0))
            raise ValueError(f'yaw: the headings of poses {bad} and {bad + 1} do not follow the '
                             'positions (more than 1 rad off the chord)')
        turn = wrap_angle(np.diff(yaw))
        heading = yaw[0] + np.concatenate(([0.0], np.cumsum(turn)))
        arc = _arc_from_chord(chord, turn)
        s = np.concatenate(([0.0], np.cumsum(arc)))
        curvature = np.empty(len(xy))
        interior = (turn[:-1] + turn[1:]) / (arc[:-1] + arc[1:])
        curvature[1:-1] = interior
        if closed:
            curvature[0] = curvature[-1] = (turn[-1] + turn[0]) / (arc[-1] + arc[0])
        else:
            curvature[0] = turn[0] / arc[0]
            curvature[-1] = turn[-1] / arc[-1]
        return cls(s, xy, heading, curvature, closed=bool(closed))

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

    # --------------------------------------------------------------------------------- projection
    def project(self, xy, s_hint=None, settings=None, heading=None):
        """
        Return the closest point of the path to ``xy``, interpolated along the curve.

        With ``s_hint`` (the previous progress) only the window ``[s_hint - window_behind,
        s_hint + window_ahead]`` is searched (on a closed path shorter than the window, the
        whole loop around the hint) and, of the local distance minima there, the one nearest to
        ``s_hint`` is taken: at a figure eight's crossing or a hairpin the progress stays on
        its branch. Without a hint, when the window's answer is farther than ``lost_distance``
        or lies on the window's edge, the whole path is searched; there, given ``heading``, of
        the local minima within ``branch_margin`` of the nearest the one whose tangent is
        nearest the heading is taken, so that a pose on a crossing finds its own branch (a
        vehicle driving forward along the path; rear-first, pass the heading plus pi). The
        chord result is refined by Newton steps on the curve (exact on circles).

        :param xy: position ``(x, y)`` [m]
        :param s_hint: previous progress [m], or ``None``
        :param settings: :class:`ProjectionSettings` (defaults if ``None``)
        :param heading: heading of the pose [rad], or ``None`` (distance alone)
        :raises ValueError: non-finite ``xy``, ``s_hint`` or ``heading``
        """
        try:
            px, py = float(xy[0]), float(xy[1])
        except (TypeError, IndexError, ValueError):
            raise ValueError(f'xy: expected two numbers (x, y), got {xy!r}') from None
        if not (math.isfinite(px) and math.isfinite(py)):
            raise ValueError(f'xy: must be finite, got ({px!r}, {py!r})')
        if heading is not None:
            heading = _as_number(heading, 'heading')
        return Projection(*self._project(px, py, s_hint, settings, heading))

    def _project(self, px, py, s_hint, settings, heading=None):
        """Return the fields of :meth:`project`'s result in order, for finite floats px, py."""
        settings = settings or _DEFAULT_SETTINGS
        found = None
        if s_hint is not None:
            s_hint = float(s_hint)
            if not math.isfinite(s_hint):
                raise ValueError(f's_hint: must be finite, got {s_hint!r}')
            found = self._window_search(px, py, s_hint, settings)
        full = found is None
        if found is not None:
            s, x, y, heading_found, curvature = self._refine(px, py, *found)
            if (px - x) ** 2 + (py - y) ** 2 > settings.lost_distance ** 2:
                full = True
        if full:
            s, x, y, tangent, curvature = self._refine(
                px, py, *self._full_search(px, py, heading, settings))
        else:
            tangent = heading_found
        distance = math.hypot(px - x, py - y)
        lateral = -(px - x) * math.sin(tangent) + (py - y) * math.cos(tangent)
        return (s, np.array((x, y)), wrap_angle(tangent), curvature, lateral, distance,
                distance > settings.lost_distance, full)

    def _chord_distances(self, px, py, window):
        """Return ``(t, d2)`` of the segments in ``window``: chord parameter, squared distance."""
        x, y = self._seg_x[window], self._seg_y[window]
        dx, dy = self._seg_dx[window], self._seg_dy[window]
        t = ((px - x) * dx + (py - y) * dy) * self._seg_inv2[window]
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        return t, (x + t * dx - px) ** 2 + (y + t * dy - py) ** 2

    def _full_search(self, px, py, heading=None, settings=_DEFAULT_SETTINGS):
        """
        Return ``(segment, t)`` of the globally closest chord point.

        Given ``heading``: of the local minima within ``branch_margin`` of the closest, the one
        whose chord direction is nearest the heading.
        """
        t, d2 = self._chord_distances(px, py, slice(0, self._segments))
        best = int(np.argmin(d2))
        if heading is None or self._segments < 3:
            return best, float(t[best])
        reach = (math.sqrt(d2[best]) + settings.branch_margin) ** 2
        if self.closed:
            before, after = np.roll(d2, 1), np.roll(d2, -1)
        else:
            before = np.concatenate(([np.inf], d2[:-1]))
            after = np.concatenate((d2[1:], [np.inf]))
        candidates = np.flatnonzero((d2 <= reach) & (d2 <= before) & (d2 <= after))
        if candidates.size > 1:
            direction = np.arctan2(self._seg_dy[candidates], self._seg_dx[candidates])
            misalignment = np.abs(wrap_angle(direction - heading))
            best = int(candidates[int(np.argmin(misalignment))])
        return best, float(t[best])

    def _window_search(self, px, py, s_hint, settings):
        """Return ``(segment, t)`` of the local minimum nearest the hint, or ``None``."""
        length = self.length
        if self.closed:
            behind, ahead = settings.window_behind, settings.window_ahead
            if behind + ahead >= length:
                # The whole loop but a sliver, split around the hint as the window would be.
                scale = length * (1.0 - 1e-6) / (behind + ahead)
                behind, ahead = behind * scale, ahead * scale
            low = (s_hint - behind) % length
            first = self._segment_of(low)
            last = self._segment_of((low + behind + ahead) % length)
            if low + behind + ahead >= length and last <= first:
                last += self._segments  # across s = 0: the segments are there twice over
            s_hint = (s_hint - self._s_list[first]) % length + self._s_list[first]
        else:
            s_hint = min(max(s_hint, 0.0), length)
            first = self._segment_of(max(s_hint - settings.window_behind, 0.0))
            last = self._segment_of(min(s_hint + settings.window_ahead, length))
        t, d2 = self._chord_distances(px, py, slice(first, last + 1))
        count = last - first + 1
        if count == 1:
            candidates = [0]
        else:
            inner = d2[1:-1]
            minimum = inner <= d2[:-2]
            minimum &= inner <= d2[2:]
            candidates = [index + 1 for index in minimum.nonzero()[0].tolist()]
            # A minimum clipped to the window's outer edge may continue outside: trusted only
            # at an end of an open path.
            if d2[0] <= d2[1] and (t[0] > 0.0 or (not self.closed and first == 0)):
                candidates.insert(0, 0)
            if d2[-1] <= d2[-2] and (t[-1] < 1.0 or (not self.closed
                                                     and last == self._segments - 1)):
                candidates.append(count - 1)
        if not candidates:
            return None
        limit = settings.lost_distance ** 2
        best = None
        best_gap = math.inf
        seg_s, seg_len = self._seg_s_list, self._seg_len_list
        for candidate in candidates:
            if d2[candidate] > limit and best is not None:
                continue
            index = first + candidate
            gap = abs(seg_s[index] + float(t[candidate]) * seg_len[index] - s_hint)
            if best is None or d2[best] > limit or gap < best_gap:
                best, best_gap = candidate, gap
        return (first + best) % self._segments, float(t[best])

    def _segment_of(self, s):
        # The segment i with s_i <= s < s_i+1, clamped to the first and the last.
        return bisect.bisect_right(self._inner_list, s)

    def _refine(self, px, py, index, t):
        """
        Return ``(s, x, y, heading, curvature)`` after Newton steps on ``(p - P(s)) . T(s) = 0``.

        Starts from the chord projection; steps are limited to one segment length.
        """
        s0, s1 = self._s_list[index], self._s_list[index + 1]
        limit = s1 - s0
        s = s0 + t * limit
        for _ in range(4):
            x, y, heading, curvature = self._evaluate_scalar(s)
            cos_h, sin_h = math.cos(heading), math.sin(heading)
            dx, dy = px - x, py - y
            along = dx * cos_h + dy * sin_h
            slope = 1.0 - curvature * (dy * cos_h - dx * sin_h)
            step = along / slope if slope > 0.1 else along
            if abs(step) < 1e-9:
                break
            step = min(max(step, -limit), limit)
            s_new = s + step
            if self.closed:
                s_new %= self.length
            else:
                s_new = min(max(s_new, 0.0), self.length)
            if s_new == s:
                break
            s = s_new
        else:
            x, y, heading, curvature = self._evaluate_scalar(s)
        return s, x, y, heading, curvature


def _arc_from_chord(chord, turn):
    """Arc length of the circular arcs with chords ``chord`` turning by ``turn`` [m]."""
    half = 0.5 * np.abs(turn)
    factor = np.ones_like(half)
    np.divide(half, np.sin(half), out=factor, where=half > 1e-8)
    return chord * factor


def resampling_error(path, spacing):
    """
    Sample ``path`` as :meth:`ReferencePath.sample` does and rebuild it from the poses.

    The rebuild is :meth:`ReferencePath.from_poses`, what a consumer of the published
    ``nav_msgs/Path`` does (the tracking_error node). The error is the largest distance between
    the two paths at a quarter, the middle and three quarters of each sampling interval (at
    equal fractions of the length).

    :return: ``(xy, yaw, error [m])``; ``error`` is ``inf`` when the poses do not rebuild a path
        (too few, or headings that turn too much between them)
    :raises ValueError: too many poses (:meth:`ReferencePath.sample`)
    """
    xy, yaw = path.sample(spacing)
    try:
        rebuilt = ReferencePath.from_poses(xy, yaw)
    except ValueError:
        return xy, yaw, math.inf
    inside = ((np.arange(len(xy) - 1)[:, None] + (0.25, 0.5, 0.75)) / (len(xy) - 1)).ravel()
    gap = path.position(inside * path.length) - rebuilt.position(inside * rebuilt.length)
    return xy, yaw, float(np.max(np.hypot(gap[:, 0], gap[:, 1])))


def curvature_from_poses(xy, yaw):
    """
    Return the mean curvature of each interval between consecutive poses [1/m].

    The heading change over the arc length of the circular arc through two poses (exact for
    circles and lines). This recovers the curvature preview from ``tracking_reference``: its
    ``N_p + 1`` poses give ``N_p`` values. An interval whose poses coincide (the preview clamped
    at the end of an open path) repeats the previous interval's value (0 for the first).

    :param xy: positions, shape (N, 2), N >= 2 [m]
    :param yaw: headings, shape (N,) [rad]
    :return: array of shape (N - 1,)
    :raises ValueError: wrong shapes, fewer than two poses or non-finite values
    """
    xy = _as_points(xy, 'xy')
    yaw = np.asarray(yaw, dtype=float).reshape(-1)
    if len(yaw) != len(xy):
        raise ValueError(f'yaw: expected {len(xy)} headings, got {len(yaw)}')
    if len(xy) < 2:
        raise ValueError(f'xy: need at least two poses, got {len(xy)}')
    if not _all_finite(yaw):
        raise ValueError('yaw: non-finite heading')
    chord_vector = xy[1:] - xy[:-1]
    chord = np.hypot(chord_vector[:, 0], chord_vector[:, 1])
    if len(chord) < _PREVIEW_LIST_LIMIT:
        # wrap_angle and _arc_from_chord on Python floats, with numpy's sine: the same
        # operations and so the same values, faster for the dozen poses of a preview.
        headings = yaw.tolist()
        turn = []
        for start, end in zip(headings, headings[1:]):
            angle = (end - start + math.pi) % _TWO_PI - math.pi
            turn.append(math.pi if angle == -math.pi else angle)
        half = [0.5 * abs(angle) for angle in turn]
        arc = [length * (value / sine if value > 1e-8 else 1.0)
               for length, value, sine in zip(chord.tolist(), half, np.sin(half).tolist())]
        if all(length > DUPLICATE_DISTANCE for length in arc):
            return np.array([angle / length for angle, length in zip(turn, arc)])
    else:
        turn = wrap_angle(yaw[1:] - yaw[:-1])
        arc = _arc_from_chord(chord, turn)
        if (arc > DUPLICATE_DISTANCE).all():
            return turn / arc
    result = np.zeros(len(chord))
    previous = 0.0
    for index, (length, angle) in enumerate(zip(arc, turn)):
        if length > DUPLICATE_DISTANCE:
            previous = angle / length
        result[index] = previous
    return result


def build_path(spec):
    """
    Build a :class:`ReferencePath` from a plain dict (a YAML mapping or node parameters).

    ``spec['type']`` selects the builder and the other keys are its arguments:

    - ``circle``: ``center``, ``radius``, ``direction``, ``start_angle``
    - ``line``: ``start``, ``end``
    - ``figure_eight``: ``center``, ``half_length``, ``half_width``
    - ``s_curve``: ``start``, ``heading``, ``length``, ``offset``, ``lead``
    - ``waypoints``: ``waypoints`` (list of ``[x, y]`` or a flat list ``x0, y0, x1, ...``),
      ``closed``
    - ``csv``: ``csv_file``, ``closed``

    and every type takes ``spacing`` (largest knot spacing [m]). Missing keys take the builder's
    default.

    :raises ValueError: unknown type or key, or a bad value (naming it)
    """
    if not isinstance(spec, dict):
        raise ValueError(f'spec: expected a dict, got {type(spec).__name__}')
    spec = dict(spec)
    kind = spec.pop('type', None)
    builders = {
        'circle': (ReferencePath.circle, ('center', 'radius', 'direction', 'start_angle')),
        'line': (ReferencePath.line, ('start', 'end')),
        'figure_eight': (ReferencePath.figure_eight, ('center', 'half_length', 'half_width')),
        's_curve': (ReferencePath.s_curve, ('start', 'heading', 'length', 'offset', 'lead')),
        'waypoints': (ReferencePath.from_waypoints, ('waypoints', 'closed')),
        'csv': (ReferencePath.from_waypoints, ('csv_file', 'closed')),
    }
    if kind not in builders:
        raise ValueError(f'type: expected one of {", ".join(PATH_TYPES)}, got {kind!r}')
    builder, keys = builders[kind]
    unknown = sorted(set(spec) - set(keys) - {'spacing'})
    if unknown:
        raise ValueError(f'{unknown[0]}: not a {kind} path setting (expected some of '
                         f'{", ".join(keys + ("spacing",))})')
    if 'closed' in spec and not isinstance(spec['closed'], bool):
        raise ValueError(f'closed: expected true or false, got {spec["closed"]!r}')
    if kind == 'waypoints':
        if 'waypoints' not in spec:
            raise ValueError('waypoints: required for a waypoints path')
        points = spec['waypoints']
        try:
            flat = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'waypoints: expected numbers, got {points!r}') from None
        if flat.ndim == 1:
            if len(flat) % 2:
                raise ValueError(f'waypoints: a flat list needs an even count x0, y0, x1, y1, '
                                 f'..., got {len(flat)} numbers')
            flat = flat.reshape(-1, 2)
        spec['waypoints'] = flat
    if kind == 'csv':
        name = spec.pop('csv_file', None)
        if not isinstance(name, str) or not name:
            raise ValueError(f'csv_file: expected a file name, got {name!r}')
        spec['waypoints'] = name
    return builder(**spec)
