"""
The path_planner node: publishes the reference path, latched, and again when it changes.

The paper's "trajectory planner" (§III, Fig. 4). The path is built by
:func:`lhd_smpc.path.build_path` from flat parameters (``path.type`` and the shape of that
type), sampled every ``sample_spacing`` metres (refused when the poses do not give the path back
within 1 cm) and published once on ``reference_path``
(nav_msgs/Path, transient local, so late subscribers get it). A parameter change re-publishes;
a change that does not give a valid path is refused with the reason and the last good path stays
published. A closed path's last pose repeats its first.
"""

import math

from lhd_smpc.nodes.common import (Diagnostics, LATCHED_QOS, LIFECYCLE_PARAMETERS, ManagedNode,
                                   NodeParameters, ParamSpec, run_node)
from lhd_smpc.nodes.conversions import path_to_msg
from lhd_smpc.path import build_path, DIRECTIONS, MAX_KNOTS, PATH_TYPES, resampling_error
from lhd_smpc.settings import path_spec
from nav_msgs.msg import Path

# The published poses must give the path back within this [m] (far below the position noise).
MAX_RESAMPLING_ERROR = 0.01

PARAMETERS = LIFECYCLE_PARAMETERS + (
    ParamSpec('path.type', 'circle', 'path shape: ' + ', '.join(PATH_TYPES), choices=PATH_TYPES),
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
        key = repr(sorted((name, values[name]) for name in values
                          if name.startswith('path.') or name == 'sample_spacing'))
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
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
        path, (xy, yaw) = self._build(values)
        self.path = path
        self._msg = path_to_msg(xy, yaw, values['frame_id'], self.get_clock().now().to_msg())
        if self.active:
            self._publish(changed)

    def _publish(self, changed):
        values, msg, path = self._params.values, self._msg, self.path
        self._publisher.publish(msg)
        self.published += 1
        kind = values['path.type']
        self.diagnostics.values.update({
            'path.type': kind, 'length_m': f'{path.length:.3f}', 'closed': path.closed,
            'poses': len(msg.poses), 'frame_id': values['frame_id'],
            'published': self.published})
        self.diagnostics.set_status(
            'OK', f'{kind} path, {path.length:.1f} m, {len(msg.poses)} poses in '
                  f'{values["frame_id"]}')
        self.get_logger().info(
            f'published {"closed " if path.closed else ""}{kind} path: {path.length:.2f} m, '
            f'{len(msg.poses)} poses in frame {values["frame_id"]}'
            + (f' (changed: {", ".join(sorted(changed))})' if changed else ''))


def main(args=None):
    """Run the path_planner node."""
    run_node(PathPlanner, args)


if __name__ == '__main__':
    main()
