"""
Path builders: circles, lines, figure eights, S-curves, waypoints, CSV files and sampled poses.

Each builder samples its curve's exact derivatives at the knots of a :class:`ReferencePath`
(:mod:`lhd_smpc.path.curve`), at an arc-length spacing of at most ``spacing``; ``build_path``
(:meth:`PathBuilders.from_spec`) picks the builder from a plain dict (a scenario file or the
path_planner's parameters). The rebuild from poses (:meth:`PathBuilders.from_poses`,
:func:`curvature_from_poses`) is what a consumer of a published ``nav_msgs/Path`` does.
"""

import csv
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
# Previews shorter than this are evaluated point by point on floats, longer ones by numpy.
_PREVIEW_LIST_LIMIT = 64
_TWO_PI = 2.0 * math.pi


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


class PathBuilders:
    """
    The builders of :class:`lhd_smpc.path.ReferencePath`, as its class methods.

    Each returns ``cls(s, xy, heading, curvature, closed=...)``.
    """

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

    @classmethod
    def from_spec(cls, spec):
        """
        Build a path from a plain dict (a YAML mapping or node parameters).

        ``spec['type']`` selects the builder and the other keys are its arguments:

        - ``circle``: ``center``, ``radius``, ``direction``, ``start_angle``
        - ``line``: ``start``, ``end``
        - ``figure_eight``: ``center``, ``half_length``, ``half_width``
        - ``s_curve``: ``start``, ``heading``, ``length``, ``offset``, ``lead``
        - ``waypoints``: ``waypoints`` (list of ``[x, y]`` or a flat list ``x0, y0, x1, ...``),
          ``closed``
        - ``csv``: ``csv_file``, ``closed``

        and every type takes ``spacing`` (largest knot spacing [m]). Missing keys take the
        builder's default.

        :raises ValueError: unknown type or key, or a bad value (naming it)
        """
        if not isinstance(spec, dict):
            raise ValueError(f'spec: expected a dict, got {type(spec).__name__}')
        spec = dict(spec)
        kind = spec.pop('type', None)
        builders = {
            'circle': (cls.circle, ('center', 'radius', 'direction', 'start_angle')),
            'line': (cls.line, ('start', 'end')),
            'figure_eight': (cls.figure_eight, ('center', 'half_length', 'half_width')),
            's_curve': (cls.s_curve, ('start', 'heading', 'length', 'offset', 'lead')),
            'waypoints': (cls.from_waypoints, ('waypoints', 'closed')),
            'csv': (cls.from_waypoints, ('csv_file', 'closed')),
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
        rebuilt = type(path).from_poses(xy, yaw)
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
