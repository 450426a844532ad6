"""
The path_planner node: publishes the reference path, latched, and again when it changes.

The paper's "trajectory planner" (§III, Fig. 4). The path is built by
:func:`lhd_smpc.path.build_path` from flat parameters (``path.type`` and the shape of that
type), sampled every ``sample_spacing`` metres (refused when the poses do not give the path back
within 1 cm) and published once on ``reference_path``
(nav_msgs/Path, transient local, so late subscribers get it). A parameter change re-publishes;
a change that does not give a valid path is refused with the reason and the last good path stays
published. A closed path's last pose repeats its first.

``path.type: route`` reads ``path.route_file`` (YAML or CSV waypoints with a direction each,
:mod:`lhd_smpc.route_file`), smooths each segment between cusps within the curvature the
articulation bounds allow (``l_f``, ``l_r``, ``gamma_min``, ``gamma_max``) and publishes the
poses in travel order with the vehicle heading as orientation (against the travel on a reverse
segment: the Nav2/Autoware convention). A missing file, a bad direction, too few waypoints or a
bend too sharp is refused with the reason (the node keeps its last path and says so in
``/diagnostics``).

A relative ``path.route_file`` or ``path.csv_file`` is looked for in the current directory, then
in the package's share directory (``config/lhd_cycle_route.csv`` is installed there), so a
scenario file names its data the same way from the repository and under a colcon install; a file
in neither is refused naming every place tried.
"""

import math

from lhd_smpc.nodes.conversions import path_to_msg
from lhd_smpc.nodes.diagnostics import Diagnostics
from lhd_smpc.nodes.managed import ManagedNode
from lhd_smpc.nodes.parameters import (LIFECYCLE_PARAMETERS, NodeParameters, ParamSpec,
                                       shared_parameters)
from lhd_smpc.nodes.qos import LATCHED_QOS
from lhd_smpc.nodes.runner import data_directories, run_node
from lhd_smpc.path import build_path, DIRECTIONS, MAX_KNOTS, PATH_TYPES, resampling_error
from lhd_smpc.settings import path_spec, planner_route, resolve_data_files
from nav_msgs.msg import Path

# The published poses must give the path back within this [m] (far below the position noise).
MAX_RESAMPLING_ERROR = 0.01
# Path types the planner builds from a route file (several directions), not by build_path.
ROUTE_TYPES = ('route',)

# A route is smoothed within the curvature the articulation bounds allow.
PARAMETERS = LIFECYCLE_PARAMETERS + shared_parameters('l_f', 'l_r', 'gamma_min', 'gamma_max') + (
    ParamSpec('path.type', 'circle', 'path shape: ' + ', '.join(PATH_TYPES + ROUTE_TYPES),
              choices=PATH_TYPES + ROUTE_TYPES),
    ParamSpec('path.center', [11.0, -3.0],
              'center (x, y) of a circle or figure_eight, in frame_id', 'm'),
    ParamSpec('path.radius', 10.0, 'circle radius', 'm', low=1e-3),
    ParamSpec('path.direction', 'ccw', 'circle direction: ccw (curvature > 0) or cw',
              choices=DIRECTIONS),
    ParamSpec('path.start_angle', -math.pi / 2,
              'polar angle of the circle start point (s = 0) about its center', 'rad'),
    ParamSpec('path.start', [0.0, 0.0], 'start (x, y) of a line or s_curve', 'm'),
    ParamSpec('path.end', [20.0, 0.0], 'end (x, y) of a line', 'm'),
    ParamSpec('path.heading', 0.0, 'initial heading of an s_curve', 'rad'),
    ParamSpec('path.length', 20.0, 'length of the s_curve shift', 'm', low=1e-3),
    ParamSpec('path.offset', 5.0, 'lateral shift of the s_curve, left positive', 'm'),
    ParamSpec('path.lead', 5.0, 'straight before and after the s_curve shift', 'm', low=0.0),
    ParamSpec('path.half_length', 10.0, 'figure_eight half extent along x', 'm', low=1e-3),
    ParamSpec('path.half_width', 5.0, 'figure_eight half extent along y', 'm', low=1e-3),
    ParamSpec('path.waypoints', [0.0, 0.0, 10.0, 0.0, 20.0, 5.0, 30.0, 5.0],
              'waypoints path: flat list x0, y0, x1, y1, ... (smoothed by a cubic spline)', 'm'),
    ParamSpec('path.csv_file', '', 'csv path: file with one "x, y" waypoint per line'),
    ParamSpec('path.closed', False, 'waypoints or csv path: a closed loop'),
    ParamSpec('path.route_file', '', 'route path: YAML or CSV file of x, y, direction '
              '(forward or reverse) waypoints'),
    ParamSpec('path.knot_spacing', 0.1, 'largest knot spacing of the internal path model', 'm',
              low=1e-3, high=10.0),
    ParamSpec('frame_id', 'odom', 'frame of the published path (the odometry frame)'),
    ParamSpec('sample_spacing', 0.1, 'largest spacing of the published poses', 'm', low=1e-3),
)


class PathPlanner(ManagedNode):
    """Publish ``reference_path`` from parameters, latched; re-publish on a change."""

    def __init__(self, **kwargs):
        super().__init__('path_planner', **kwargs)
        self.diagnostics = Diagnostics(self)
        self._publisher = self.create_lifecycle_publisher(Path, 'reference_path', LATCHED_QOS)
        self._cache = None
        self.path = None
        self._msg = None
        self.published = 0
        self._started = False  # at start a refusal is the ParameterError, not a count
        self._params = NodeParameters(self, PARAMETERS, validate=self._validate,
                                      apply=self._apply)
        self._started = True
        self._apply(dict(self._params.values), set())
        self.start()

    def _activate(self):
        self._publish(set())

    def _deactivate(self):
        self.diagnostics.set_status('OK', 'inactive: the last path stays latched, no change '
                                          'is published')

    def _build(self, values):
        """Return ``(path, (xy, yaw))`` for a parameter set; ``ValueError`` if it is bad."""
        values = resolve_data_files(values, data_directories())
        key = repr(sorted((name, values[name]) for name in values
                          if name.startswith('path.') or name in (
                              'sample_spacing', 'l_f', 'l_r', 'gamma_min', 'gamma_max')))
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        if values['path.type'] in ROUTE_TYPES:
            result = (self._route(values), None)
            self._cache = (key, result)
            return result
        path = build_path(path_spec(values))
        spacing = values['sample_spacing']
        poses = path.pose_count(spacing)
        if poses > MAX_KNOTS:
            raise ValueError(f'sample_spacing: {spacing} m gives {poses} poses on a '
                             f'{path.length:.1f} m path, more than the {MAX_KNOTS} a path may '
                             'have')
        # The rebuild that tracking_error does, once per change: a few ms for the paper's
        # circle, about 2 s for a 19 km circle at 0.1 m (this machine).
        xy, yaw, error = resampling_error(path, spacing)
        if error > MAX_RESAMPLING_ERROR:
            raise ValueError(
                f'sample_spacing: {spacing:g} m is too coarse for this path: rebuilt from the '
                f'poses (as tracking_error does) it is '
                + ('no path' if math.isinf(error) else f'{error:.3g} m off')
                + f' (at most {MAX_RESAMPLING_ERROR:g} m)')
        result = (path, (xy, yaw))
        self._cache = (key, result)
        return result

    @staticmethod
    def _route(values):
        """Return the smoothed :class:`lhd_smpc.route_file.Route` of the route file."""
        route = planner_route(values)
        if len(route.xy) > MAX_KNOTS:
            raise ValueError(f'sample_spacing: {len(route.xy)} poses, more than {MAX_KNOTS}')
        return route

    def _validate(self, values):
        try:
            if not str(values['frame_id']).strip():
                raise ValueError('frame_id: must not be empty')
            self._build(values)
        except ValueError as error:
            if self._started:
                self.diagnostics.reject('parameters', str(error))
            raise

    def _apply(self, values, changed):
        path, poses = self._build(values)
        if poses is None:  # a route: path is its Route
            xy, yaw = path.xy, path.yaw
            length, closed = sum(path.lengths), False
            self.diagnostics.values.update({
                'segments': ', '.join(f'{"forward" if d > 0 else "reverse"} {l:.2f} m'
                                      for d, l in zip(path.directions, path.lengths)),
                'cusps': len(path.cusps),
                'max_curvature_per_m': f'{path.max_curvature:.4f}',
                'curvature_limit_per_m': f'{path.curvature_limit:.4f}'})
        else:
            xy, yaw = poses
            length, closed = path.length, path.closed
        self.path = path
        self._extent = (length, closed)
        self._msg = path_to_msg(xy, yaw, values['frame_id'], self.get_clock().now().to_msg())
        if self.active:
            self._publish(changed)

    def _publish(self, changed):
        values, msg = self._params.values, self._msg
        length, closed = self._extent
        self._publisher.publish(msg)
        self.published += 1
        kind = values['path.type']
        self.diagnostics.values.update({
            'path.type': kind, 'length_m': f'{length:.3f}', 'closed': closed,
            'poses': len(msg.poses), 'frame_id': values['frame_id'],
            'published': self.published})
        self.diagnostics.set_status(
            'OK', f'{kind} path, {length:.1f} m, {len(msg.poses)} poses in '
                  f'{values["frame_id"]}')
        self.get_logger().info(
            f'published {"closed " if closed else ""}{kind} path: {length:.2f} m, '
            f'{len(msg.poses)} poses in frame {values["frame_id"]}'
            + (f' (changed: {", ".join(sorted(changed))})' if changed else ''))


def main(args=None):
    """Run the path_planner node."""
    run_node(PathPlanner, args)


if __name__ == '__main__':
    main()
