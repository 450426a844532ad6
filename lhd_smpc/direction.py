"""
Direction of travel: forward and reverse segments of a route, cusps, and tracking them.

**Convention** (Nav2, Autoware): a ``nav_msgs/Path`` lists its poses in travel order, and each
orientation is the vehicle's (front body) heading. Where the chord to the next pose points along
the heading the vehicle drives forward, where it points against it, in reverse; the pose where
this changes is a cusp. :func:`split_route` cuts a route there into segments that share the cusp
pose.

**Which point is tracked in reverse, and why: still the front axle, with a signed speed.** The
kinematics of §II (eqs. 9, 10, 14) hold for any sign of ``v``:
``dx_f/dt = v cos(theta_f + beta)``, ``dy_f/dt = v sin(theta_f + beta)``,
``dtheta_f/dt = v kappa_ss(gamma) + g u`` with ``kappa_ss = sin(gamma + beta - alpha) / D`` and
``g = l_r cos(alpha) / D``. Describe each segment by the curve ``p(sigma)`` whose tangent angle
``psi(sigma)`` is the vehicle heading along it (the pose orientations), ``sigma`` increasing
along the heading: on a forward segment ``sigma`` is the travel distance, on a reverse one it
runs against travel (:func:`segment_path` reverses the pose order). With the closest point
``sigma*``, the left normal ``n`` of ``psi`` and ``kappa = dpsi/dsigma``:

- ``e_d = (p_f - p(sigma*)) . n``; ``e_h = theta_f + beta - psi(sigma*)``;
  ``e_c = kappa_ss - kappa``;
- ``dsigma*/dt = v cos(e_h) / (1 - kappa e_d)`` (negative in reverse: the progress runs back);
- ``de_d/dt = v sin(e_h)``; ``de_h/dt = v kappa_ss + g u - kappa dsigma*/dt
  = v e_c + g u - v kappa^2 e_d + O(e^2)``; ``de_c/dt = (d kappa_ss / d gamma) u`` plus the jumps
  of ``kappa`` along the preview.

These are the equations of :mod:`lhd_smpc.prediction` with ``v`` a signed parameter: nothing in
them assumes ``v > 0``, so the error coordinates (:mod:`lhd_smpc.tracking`), the slip-aware model,
the EKF (:mod:`lhd_smpc.estimation`, the same eqs. 9-14) and the MPC stay as they are, provided
the path is given along the heading and the curvature preview is ``dpsi/dsigma``
(:func:`heading_curvature`), not the turn per travelled metre (its sign flips in reverse).
The geometry of pure pursuit holds in reverse too, but a static law on the trailing axle does
not: :class:`lhd_smpc.pure_pursuit.PurePursuit` pursues from the rear axle in reverse.

The rear axle would lead in reverse, and tracking the leading axle avoids a non-minimum-phase
zero: from ``u`` to ``e_d`` the model above is ``v (g s + v k) / s^3`` (``k = d kappa_ss/d
gamma``), whose zero ``s = -v k / g`` lies in the right half plane for ``v < 0``
(``|v| k / g`` = 1.9 rad/s at 1.5 m/s with the paper's vehicle). The front axle is kept because
the paper's model, its slip sets and the EKF are all written for it, and the MPC sees the zero
within its horizon (``N_p T_s`` = 2 s, about four times ``1 / 1.9`` s): it handles the inverse
response where a static law (pure pursuit on a short lookahead) would not.

**Cusps.** The preview of a segment clamps at its end, so it never runs past a cusp. The vehicle
stops there (its speed is the plant's, :mod:`lhd_smpc.speed`); :class:`RouteTracker` moves on to
the next segment when the vehicle is past the segment's end, or within ``cusp_tolerance`` of the
cusp with ``|v|`` below ``stop_speed``.
"""

from dataclasses import dataclass, replace
import math

from lhd_smpc.path import (curvature_from_poses, distinct_indices, DUPLICATE_DISTANCE,
                           ProjectionSettings, ReferencePath)
from lhd_smpc.route import DEFAULT_CLOSED_TOLERANCE, path_from_poses
from lhd_smpc.tracking import Tracker
from lhd_smpc.validation import finite_number
import numpy as np

FORWARD, REVERSE = 1, -1
# Default distance to a cusp within which a stopped vehicle has reached it [m].
DEFAULT_CUSP_TOLERANCE = 0.3
# Default speed below which the vehicle counts as stopped at a cusp [m/s].
DEFAULT_STOP_SPEED = 0.05


def _along(xy, yaw):
    """Return per interval the chord times the sum of its poses' heading vectors [m]."""
    chord = np.diff(xy, axis=0)
    return (chord[:, 0] * (np.cos(yaw[:-1]) + np.cos(yaw[1:]))
            + chord[:, 1] * (np.sin(yaw[:-1]) + np.sin(yaw[1:])))


def _interval_directions(xy, yaw):
    """Return +1 / -1 per interval: its chord along or against the heading of its poses."""
    return np.where(_along(xy, yaw) < 0.0, REVERSE, FORWARD)


@dataclass(frozen=True)
class Segment:
    """
    One direction of a route: poses in travel order, their headings, and the direction.

    :param xy: positions in travel order, shape (N, 2) [m]
    :param yaw: vehicle headings [rad]
    :param direction: :data:`FORWARD` (+1) or :data:`REVERSE` (-1)
    :param first: index of its first pose in the route
    """

    xy: np.ndarray
    yaw: np.ndarray
    direction: int
    first: int


def split_route(xy, yaw):
    """
    Cut poses in travel order into segments of one direction, at the cusps.

    Consecutive repeated positions are dropped first. Neighbouring segments share the cusp pose.

    :param xy: positions, shape (N, 2) [m]
    :param yaw: vehicle headings (the pose orientations) [rad]
    :return: list of :class:`Segment`
    :raises ValueError: fewer than two distinct poses, or mismatched shapes
    """
    xy = np.asarray(xy, dtype=float)
    yaw = np.asarray(yaw, dtype=float).reshape(-1)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(yaw) != len(xy):
        raise ValueError(f'xy, yaw: expected shapes (N, 2) and (N,), got {xy.shape} and '
                         f'{yaw.shape}')
    keep = distinct_indices(xy)
    xy, yaw = xy[keep], yaw[keep]
    if len(xy) < 2:
        raise ValueError(f'xy: a path needs at least two distinct poses, got {len(xy)}')
    directions = _interval_directions(xy, yaw)
    cusps = np.flatnonzero(np.diff(directions)) + 1
    bounds = [0, *cusps.tolist(), len(xy) - 1]
    segments = []
    for start, end in zip(bounds[:-1], bounds[1:]):
        segments.append(Segment(xy[start:end + 1].copy(), yaw[start:end + 1].copy(),
                                int(directions[start]), int(keep[start])))
    return segments


def segment_path(segment, closed='false', tolerance=DEFAULT_CLOSED_TOLERANCE):
    """
    Return the :class:`ReferencePath` of a segment along its heading, and the closed reason.

    A forward segment keeps its order; a reverse one is reversed, so that the path's tangent is
    the vehicle heading and its arc length ``sigma`` runs along it (the module docstring).

    :param closed: as :func:`lhd_smpc.route.closed_of` (a reverse segment is never a loop)
    """
    if segment.direction == FORWARD:
        return path_from_poses(segment.xy, segment.yaw, closed, tolerance)
    path = ReferencePath.from_poses(segment.xy[::-1], segment.yaw[::-1], closed=False)
    return path, 'open (a reverse segment)'


def heading_curvature(xy, yaw):
    """
    Return ``dpsi/dsigma`` of each interval of poses in travel order [1/m].

    :func:`lhd_smpc.path.curvature_from_poses` is the heading change per travelled metre; along
    a reverse interval ``sigma`` runs against travel, so its sign flips. An interval of
    coincident poses (a preview clamped at a cusp) takes the direction of the one before it.

    :raises ValueError: as :func:`curvature_from_poses`
    """
    curvature = curvature_from_poses(xy, yaw)
    along = _along(np.asarray(xy, dtype=float), np.asarray(yaw, dtype=float).reshape(-1))
    if not (along < 0.0).any():
        return curvature
    sign, previous = np.ones(len(along)), 1.0
    for index, value in enumerate(along.tolist()):
        if abs(value) > DUPLICATE_DISTANCE:
            previous = -1.0 if value < 0.0 else 1.0
        sign[index] = previous
    first = np.flatnonzero(np.abs(along) > DUPLICATE_DISTANCE)
    if first.size:
        sign[:first[0]] = sign[first[0]]
    return curvature * sign


def passed_segment_end(path, direction, s, x, y):
    """
    Return whether ``(x, y)`` with progress ``s`` is past the travel end of a segment.

    The travel end is ``sigma = length`` going forward and ``sigma = 0`` in reverse; past it
    means on or beyond the normal through it, in the travel direction.
    """
    if path.closed:
        return False
    end = path.length if direction == FORWARD else 0.0
    if (s < end - 1e-9) if direction == FORWARD else (s > end + 1e-9):
        return False
    (end_x, end_y), = path.position([end])
    heading = path.heading(end)
    along = (x - end_x) * math.cos(heading) + (y - end_y) * math.sin(heading)
    return along * direction >= -1e-9


def _window(settings, direction):
    """Return the projection settings of a segment: in reverse the window turned round."""
    if direction == FORWARD:
        return settings
    return replace(settings, window_behind=settings.window_ahead,
                   window_ahead=settings.window_behind)


class RouteTracker:
    """
    Error coordinates along a route of forward and reverse segments (module docstring).

    Each segment has its own :class:`lhd_smpc.tracking.Tracker` on its path along the heading
    (in reverse with the search window turned round: the progress runs back). The current
    segment is left for the next one once the vehicle is past its end, or within
    ``cusp_tolerance`` of the cusp and slower than ``stop_speed``. Past the end of the last
    segment of an open route, :attr:`goal_reached` is true.

    :param xy: route positions in travel order, shape (N, 2) [m]
    :param yaw: vehicle headings [rad]
    :param params: :class:`lhd_smpc.vehicle.VehicleParams`
    :param definition: ``'slip_aware'`` or ``'paper'``
    :param settings: :class:`lhd_smpc.path.ProjectionSettings`
    :param closed: a single forward segment may be a loop (:func:`lhd_smpc.route.closed_of`)
    :param closed_tolerance: see ``closed`` [m]
    :param cusp_tolerance: distance to a cusp within which a stopped vehicle is at it [m]
    :param stop_speed: below this ``|v|`` the vehicle is stopped [m/s]
    :raises ValueError: naming a bad argument or route
    """

    def __init__(self, xy, yaw, params=None, definition='slip_aware', settings=None,
                 closed='auto', closed_tolerance=DEFAULT_CLOSED_TOLERANCE,
                 cusp_tolerance=DEFAULT_CUSP_TOLERANCE, stop_speed=DEFAULT_STOP_SPEED):
        self.cusp_tolerance = finite_number('cusp_tolerance', cusp_tolerance, 0.0)
        self.stop_speed = finite_number('stop_speed', stop_speed, 0.0)
        segments = split_route(xy, yaw)
        settings = settings if settings is not None else ProjectionSettings()
        self.segments = segments
        self.paths, self.trackers = [], []
        self.closed_reason = ''
        for segment in segments:
            loop = closed if len(segments) == 1 else 'false'
            path, reason = segment_path(segment, loop, closed_tolerance)
            if len(segments) == 1:
                self.closed_reason = reason
            self.paths.append(path)
            self.trackers.append(Tracker(path, params, definition,
                                         _window(settings, segment.direction)))
        if len(segments) > 1:
            self.closed_reason = f'open ({len(segments)} segments, {len(segments) - 1} cusps)'
        self.index = 0
        self.goal_reached = False
        self._ends = None

    @classmethod
    def from_path(cls, path, params=None, definition='slip_aware', settings=None):
        """Return a route of one forward segment that tracks ``path`` itself."""
        route = cls.__new__(cls)
        route.cusp_tolerance, route.stop_speed = DEFAULT_CUSP_TOLERANCE, DEFAULT_STOP_SPEED
        route.segments = [None]
        route.paths = [path]
        route.trackers = [Tracker(path, params, definition, settings)]
        route.closed_reason = 'closed' if path.closed else 'open'
        route.index = 0
        route.goal_reached = False
        route._ends = None
        return route

    def configure(self, params, definition, settings):
        """Set the vehicle, the error definition and the projection of every segment."""
        for segment, tracker in zip(self.segments, self.trackers):
            tracker.params, tracker.definition = params, definition
            tracker.settings = _window(settings, FORWARD if segment is None
                                       else segment.direction)

    @property
    def closed(self):
        """Return whether the route is one closed loop."""
        return len(self.paths) == 1 and self.paths[0].closed

    @property
    def direction(self):
        """Return +1 (forward) or -1 (reverse): the current segment's direction."""
        segment = self.segments[self.index]
        return FORWARD if segment is None else segment.direction

    @property
    def path(self):
        """Return the current segment's :class:`ReferencePath` (along the heading)."""
        return self.paths[self.index]

    @property
    def tracker(self):
        """Return the current segment's tracker."""
        return self.trackers[self.index]

    @property
    def cusp_count(self):
        """Return the number of cusps of the route."""
        return len(self.paths) - 1

    @property
    def directions(self):
        """Return the direction of each segment (+1 forward, -1 reverse)."""
        return [FORWARD if segment is None else segment.direction for segment in self.segments]

    def segment_ends(self):
        """Return the travel end ``(x, y)`` of each segment: its cusp, or the route's end."""
        if self._ends is None:
            self._ends = [path.position(path.length if direction == FORWARD else 0.0)
                          for path, direction in zip(self.paths, self.directions)]
        return self._ends

    def cusp_point(self):
        """Return the travel end of the current segment ``(x, y)`` [m]."""
        return self.segment_ends()[self.index]

    def reset(self):
        """Start over at the first segment (the next update searches it all)."""
        for tracker in self.trackers:
            tracker.reset()
        self.index = 0
        self.goal_reached = False

    def update(self, x, y, theta, gamma, alpha_hat=0.0, beta_hat=0.0, speed=0.0):
        """
        Return the :class:`lhd_smpc.tracking.TrackingErrors` of a pose on the current segment.

        First moves on past a cusp reached (see the class docstring) and sets
        :attr:`goal_reached` past the end of the route.

        :param speed: signed speed from the odometry [m/s]
        :raises ValueError: a non-finite input (the progress is kept)
        """
        errors = self.tracker.update(x, y, theta, gamma, alpha_hat, beta_hat)
        while True:
            passed = passed_segment_end(self.path, self.direction, errors.s, x, y)
            last = self.index == len(self.paths) - 1
            if last:
                if passed:
                    self.goal_reached = True
                return errors
            stopped_at_cusp = abs(speed) < self.stop_speed and math.hypot(
                *(self.cusp_point() - (x, y))) <= self.cusp_tolerance
            if not (passed or stopped_at_cusp):
                return errors
            self.index += 1
            tracker = self.tracker
            tracker.reset(0.0 if self.direction == FORWARD else self.path.length)
            errors = tracker.update(x, y, theta, gamma, alpha_hat, beta_hat)

    def preview(self, speed, period, horizon, preview_speed, min_speed):
        """
        Return the reference preview of the current segment from the current progress.

        The step is ``v T_s`` with the signed odometry speed; while ``|v|`` is below
        ``min_speed``, ``preview_speed`` in the segment's direction. The preview clamps at the
        segment's ends, so it never runs past a cusp.

        :return: ``(s_k, xy, heading, curvature)`` as :meth:`ReferencePath.preview`
        """
        if abs(speed) < min_speed:
            speed = self.direction * abs(preview_speed)
        return self.tracker.preview(speed, period, horizon)
