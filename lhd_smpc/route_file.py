"""
Route files: waypoints with a direction each, smoothed within the articulation limits, as poses.

A route file lists waypoints in travel order, each with the direction of travel from it to the
next (``forward`` or ``reverse``; the last waypoint's is that of the way into it):

- YAML: ``waypoints: [[x, y, forward], [x, y, reverse], ...]`` (or mappings ``{x:, y:,
  direction:}``);
- CSV: one ``x, y, direction`` per line (``#`` comments, blank lines and a header are skipped).

Where the direction changes the waypoint is a cusp: the vehicle stops there and drives on the
other way. :func:`route_poses` smooths each segment between cusps by a cubic spline through its
waypoints (natural at the route's ends; at a cusp both segments share one vehicle heading, the
bisector of the way in and the way back), moves the inner waypoints together (Laplacian
smoothing, the ends and cusps fixed) until the curvature stays within
``CURVATURE_SHARE`` of what ``gamma_max`` allows at zero slip (eq. 14 with ``u = 0``, the rest
left for slip and corrections), refusing a bend that needs a waypoint moved by more than
:data:`MAX_SHIFT`, and samples it as poses in the Nav2 convention: travel order,
orientation = vehicle heading (against the travel on a reverse segment).
"""

import csv
from dataclasses import dataclass
import math
import os

from lhd_smpc.geometry import wrap_angle
from lhd_smpc.path import parametric_curvature
from lhd_smpc.vehicle import steady_state_curvature
import numpy as np
from scipy.interpolate import CubicSpline
import yaml

DIRECTIONS = {'forward': 1, 'reverse': -1}
# The share of the articulation's curvature a smoothed route may ask for.
CURVATURE_SHARE = 0.8
# The most a waypoint may be moved by the smoothing [m].
MAX_SHIFT = 2.0
# Laplacian smoothing: step and most iterations.
_SMOOTHING_STEP = 0.25
_SMOOTHING_ITERATIONS = 400


@dataclass(frozen=True)
class Route:
    """
    A smoothed route as poses.

    :param xy: positions in travel order, shape (N, 2) [m]
    :param yaw: vehicle headings [rad]
    :param directions: +1 / -1 per segment
    :param lengths: segment lengths [m]
    :param cusps: cusp positions, shape (C, 2) [m]
    :param max_curvature: the largest curvature magnitude of the smoothed route [1/m]
    :param curvature_limit: the limit it was smoothed to [1/m]
    """

    xy: np.ndarray
    yaw: np.ndarray
    directions: tuple
    lengths: tuple
    cusps: np.ndarray
    max_curvature: float
    curvature_limit: float


def _direction(value, number):
    name = str(value).strip().lower()
    if name not in DIRECTIONS:
        raise ValueError(f'route_file: waypoint {number}: direction {value!r} is not forward '
                         'or reverse')
    return DIRECTIONS[name]


def _number(value, number, name):
    try:
        result = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'route_file: waypoint {number}: {name} {value!r} is not a number') \
            from None
    if not math.isfinite(result):
        raise ValueError(f'route_file: waypoint {number}: {name} must be finite, got {value!r}')
    return result


def load_route_file(filename):
    """
    Read a route file (YAML by its ``.yaml`` / ``.yml`` suffix, else CSV).

    :return: ``(points (N, 2), directions (N,))``
    :raises ValueError: a missing or unreadable file, a bad row, a bad direction or fewer than
        two waypoints, each named with the waypoint
    """
    name = os.fspath(filename)
    try:
        with open(name, newline='') as stream:
            text = stream.read()
    except OSError as error:
        raise ValueError(f'route_file: cannot read {name!r}: {error.strerror}') from None
    rows = []
    if name.endswith(('.yaml', '.yml')):
        try:
            document = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f'route_file: {name!r} is not YAML: {error}') from None
        waypoints = document.get('waypoints') if isinstance(document, dict) else None
        if not isinstance(waypoints, list):
            raise ValueError(f'route_file: {name!r} has no list "waypoints"')
        for number, item in enumerate(waypoints, start=1):
            if isinstance(item, dict):
                item = [item.get('x'), item.get('y'), item.get('direction')]
            if not isinstance(item, (list, tuple)) or len(item) != 3:
                raise ValueError(f'route_file: waypoint {number}: expected [x, y, direction], '
                                 f'got {item!r}')
            rows.append((number, *item))
    else:
        number = 0
        for line, cells in enumerate(csv.reader(text.splitlines()), start=1):
            cells = [cell.strip() for cell in cells]
            if not any(cells) or cells[0].startswith('#'):
                continue
            if not rows and number == 0 and cells[0].lower() == 'x':
                continue  # a header
            number += 1
            if len(cells) != 3:
                raise ValueError(f'route_file: line {line}: expected x, y, direction, got '
                                 f'{",".join(cells)!r}')
            rows.append((number, *cells))
    points = np.array([(_number(x, number, 'x'), _number(y, number, 'y'))
                       for number, x, y, _ in rows]).reshape(-1, 2)
    directions = np.array([_direction(d, number) for number, _, _, d in rows], dtype=int)
    if len(points) < 2:
        raise ValueError(f'route_file: {len(points)} waypoint(s) in {name!r}, a route needs at '
                         'least 2')
    if np.any(np.hypot(*np.diff(points, axis=0).T) < 1e-6):
        bad = int(np.argmax(np.hypot(*np.diff(points, axis=0).T) < 1e-6)) + 2
        raise ValueError(f'route_file: waypoint {bad} repeats the one before it')
    return points, directions


def curvature_limit(params, share=CURVATURE_SHARE):
    """Return ``share`` of the curvature the articulation bounds allow at zero slip [1/m]."""
    reachable = steady_state_curvature(np.array([params.gamma_min, params.gamma_max]), 0.0,
                                       0.0, params)
    return share * float(np.min(np.abs(reachable)))


def _unit(vector):
    return vector / np.hypot(*vector)


def _spline(points, start_tangent, end_tangent):
    chord = np.hypot(*np.diff(points, axis=0).T)
    u = np.concatenate(([0.0], np.cumsum(chord)))
    start = (2, np.zeros(2)) if start_tangent is None else (1, start_tangent)
    end = (2, np.zeros(2)) if end_tangent is None else (1, end_tangent)
    if len(points) == 2 and start_tangent is None and end_tangent is None:
        start = end = (1, _unit(points[1] - points[0]))
    return CubicSpline(u, points, bc_type=(start, end)), u[-1]


def _max_curvature(spline, length, spacing):
    u = np.linspace(0.0, length, max(8, int(math.ceil(length / (0.25 * spacing)))))
    first = spline(u, 1)
    curvature = parametric_curvature(first, spline(u, 2))
    return float(np.max(np.abs(curvature))), float(np.hypot(first[:, 0], first[:, 1]).min())


def route_poses(points, directions, params, spacing=0.1, share=CURVATURE_SHARE):
    """
    Smooth a route within the articulation limits and sample it as poses (module docstring).

    :param points: waypoints in travel order (N, 2) [m]
    :param directions: +1 / -1 per waypoint, the direction from it to the next
    :param params: :class:`lhd_smpc.vehicle.VehicleParams` (``l_f``, ``l_r``, ``gamma_*``)
    :param spacing: largest pose spacing [m]
    :return: :class:`Route`
    :raises ValueError: a segment that cannot be smoothed within the limit, naming it
    """
    points = np.asarray(points, dtype=float)
    directions = np.asarray(directions, dtype=int)
    limit = curvature_limit(params, share)
    travel = directions[:-1]
    cusps = (np.flatnonzero(np.diff(travel)) + 1).tolist()
    bounds = [0, *cusps, len(points) - 1]
    # The travel tangent at each cusp for the segment that ends there: the bisector of the way
    # in and the way back out (the next segment leaves along its negative).
    tangents = {}
    for c in cusps:
        way_in, way_out = _unit(points[c] - points[c - 1]), _unit(points[c + 1] - points[c])
        if np.hypot(*(way_in - way_out)) < 0.1:
            raise ValueError(f'route_file: waypoint {c + 1}: the direction changes but the '
                             'route goes on the same way (at a cusp it must turn back)')
        tangents[c] = _unit(way_in - way_out)
    xy, yaw, lengths, worst = [], [], [], 0.0
    for number, (first, last) in enumerate(zip(bounds[:-1], bounds[1:]), start=1):
        given = points[first:last + 1]
        segment = given.copy()
        start = -tangents[first] if first in tangents else None
        end = tangents[last] if last in tangents else None
        for _ in range(_SMOOTHING_ITERATIONS):
            spline, length = _spline(segment, start, end)
            curvature, speed = _max_curvature(spline, length, spacing)
            if curvature <= limit and speed > 0.2:
                break
            inner = segment[1:-1]
            inner += _SMOOTHING_STEP * (segment[:-2] + segment[2:] - 2.0 * inner)
            if np.hypot(*(segment - given).T).max() > MAX_SHIFT:
                break
        if curvature > limit or speed <= 0.2:
            raise ValueError(f'route_file: segment {number} (waypoints {first + 1} to '
                             f'{last + 1}) turns sharper than {limit:.3f} 1/m (the articulation '
                             f'allows {limit / share:.3f}) unless its waypoints move more than '
                             f'{MAX_SHIFT:g} m: soften the bend')
        worst = max(worst, curvature)
        count = max(1, int(math.ceil(length / spacing - 1e-9)))
        u = np.linspace(0.0, length, count + 1)
        position, tangent = spline(u), spline(u, 1)
        direction = int(travel[first])
        heading = np.arctan2(tangent[:, 1], tangent[:, 0]) + (0.0 if direction > 0 else math.pi)
        skip = 1 if xy else 0  # the cusp pose is the last of the segment before
        xy.append(position[skip:])
        yaw.append(wrap_angle(heading[skip:]))
        lengths.append(float(np.sum(np.hypot(*np.diff(position, axis=0).T))))
    return Route(xy=np.vstack(xy), yaw=np.concatenate(yaw),
                 directions=tuple(int(travel[first]) for first in bounds[:-1]),
                 lengths=tuple(lengths), cusps=points[cusps].reshape(-1, 2),
                 max_curvature=worst, curvature_limit=limit)
