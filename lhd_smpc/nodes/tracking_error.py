"""
The tracking_error node: the pose in error coordinates, and the reference preview for the MPC.

Translates the planar pose into the displacement, heading and curvature errors of the paper
(§II.C, via :class:`lhd_smpc.tracking.Tracker`) and samples the reference at the MPC's
prediction instants (:meth:`lhd_smpc.path.ReferencePath.preview`). Pose ``i`` of
``tracking_reference`` is stamped ``t + i control_period`` (``t``: the odometry stamp), so the
MPC can check that the preview is spaced by its own ``control_period``.

It fires once per new odometry stamp (``StampSync``) when ``joint_states`` of the same stamp
(within ``sync_tolerance``) is there, and also the ``slip_estimate`` of that stamp when
``wait_for_slip`` is true; otherwise the newest slip estimate is used (zero before any). It
publishes nothing until it has a path and a pose, and never mixes frames: a path in another frame
than the odometry is an error in its diagnostics. Non-finite, malformed or out-of-order input is
dropped and counted. An odometry stamp that comes again after it was answered (the lockstep
simulator re-publishing a state nobody answered) gets the same outputs again (``resent``).

Stopped streams: no ``odom`` or ``joint_states`` for ``input_timeout`` (node clock) is an ERROR
(nothing is published then: the set is incomplete); a ``slip_estimate`` more than
``slip_timeout`` behind the odometry is an ERROR too (the last estimate is still used, the MPC
commands 0 on its own slip timeout). The status returns to OK by itself when data returns.
"""

import math

from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.nodes.common import (Diagnostics, LATCHED_QOS, LATEST_QOS, LIFECYCLE_PARAMETERS,
                                   ManagedNode, NodeParameters, ParamSpec, run_node,
                                   sensor_qos, SENSOR_QOS_OVERRIDES, shared_parameters,
                                   StampOrder, StampSync)
from lhd_smpc.nodes.conversions import (joint_state_of, msg_to_path, odometry_planar,
                                        path_to_msg, slip_of, stamp_to_seconds)
from lhd_smpc.path import ReferencePath
from lhd_smpc.settings import projection_settings, vehicle_params
from lhd_smpc.tracking import DEFINITIONS, Tracker
from nav_msgs.msg import Odometry, Path
import numpy as np
from sensor_msgs.msg import JointState

PARAMETERS = LIFECYCLE_PARAMETERS + shared_parameters(
    'prediction_horizon', 'control_period', 'l_f', 'l_r') + (
    ParamSpec('definition', 'slip_aware',
              'error definition: slip_aware (course heading theta_f + beta_hat) or paper '
              '(body heading theta_f)', choices=DEFINITIONS),
    ParamSpec('preview_speed', 2.0, 'speed for the preview while the vehicle is stopped',
              'm/s', low=1e-3),
    ParamSpec('min_speed', 0.05, 'the vehicle counts as stopped while the magnitude of odom '
              'twist linear.x is below this', 'm/s', low=0.0),
    ParamSpec('wait_for_slip', False,
              'fire only when a slip_estimate of the odometry stamp is there (lockstep)'),
    ParamSpec('sync_tolerance', 0.05,
              'largest stamp difference between odom, joint_states (and slip_estimate)', 's',
              low=0.0),
    ParamSpec('input_timeout', 1.0, 'odom or joint_states older than this: ERROR diagnostic',
              's', low=1e-3),
    ParamSpec('slip_timeout', 1.0,
              'slip_estimate older than this behind the odometry: ERROR diagnostic (the last '
              'estimate is still used)', 's', low=1e-3),
    ParamSpec('window_behind', 2.0, 'projection search window behind the last progress', 'm',
              low=1e-3),
    ParamSpec('window_ahead', 6.0, 'projection search window ahead of the last progress', 'm',
              low=1e-3),
    ParamSpec('lost_distance', 3.0, 'farther from the path than this: full search, and WARN',
              'm', low=1e-3),
    ParamSpec('branch_margin', 1.0,
              'full search: branches within this of the nearest are told apart by the heading '
              '(a figure eight crossing)', 'm', low=1e-3),
    ParamSpec('joint_name', 'articulation_joint', 'articulation joint in joint_states'),
)


def _finite(*values):
    return all(math.isfinite(value) for value in values)


class TrackingError(ManagedNode):
    """Publish ``tracking_error`` and ``tracking_reference`` from the pose and the path."""

    def __init__(self, **kwargs):
        super().__init__('tracking_error', **kwargs)
        self.diagnostics = Diagnostics(self)
        self._params = NodeParameters(self, PARAMETERS, validate=self._validate,
                                      apply=self._apply)
        values = self._params.values
        self._vehicle, self._settings = self._models(values)
        self.path = None
        self.path_frame = None
        self._poses = None         # (xy, yaw) of the path message in force
        self.paths_received = 0    # accepted reference_path messages, the same again too
        self.tracker = None
        self.fired = 0  # synchronised input sets handled
        self.published = 0
        self._frame_error = None
        self._slip = None  # (stamp [s], beta, alpha)
        self._order = StampOrder()
        self._last_stamp = self._order.last  # newest accepted stamp per input
        self._received = {}  # node clock time [s] of the last accepted message, per input
        self._sync = StampSync('odom', self._sync_inputs(values), self._fire,
                               values['sync_tolerance'], repeat=self._on_repeat)
        self._last_output = None  # (stamp [s], tracking_error, tracking_reference) published
        self.resent = 0  # outputs sent again for a repeated odometry stamp
        self._error_pub = self.create_lifecycle_publisher(Vector3Stamped, 'tracking_error',
                                                          LATEST_QOS)
        self._reference_pub = self.create_lifecycle_publisher(Path, 'tracking_reference',
                                                              LATEST_QOS)
        self.create_timer(0.25, self._update_status)
        self._update_status()
        self.start()

    # ------------------------------------------------------------------------------- lifecycle
    def _activate(self):
        self.managed_subscription(Path, 'reference_path', self._on_path, LATCHED_QOS)
        for msg_type, topic, callback in ((Odometry, 'odom', self._on_odom),
                                          (JointState, 'joint_states', self._on_joint_states)):
            self.managed_subscription(msg_type, topic, callback, sensor_qos(),
                                      qos_overriding_options=SENSOR_QOS_OVERRIDES())
        self.managed_subscription(TwistWithCovarianceStamped, 'slip_estimate', self._on_slip,
                                  LATEST_QOS)
        self._update_status()

    def _deactivate(self):
        self.diagnostics.set_status('OK', 'inactive: publishing nothing')

    # ------------------------------------------------------------------------------ parameters
    @staticmethod
    def _models(values):
        return vehicle_params(values), projection_settings(values)

    @staticmethod
    def _sync_inputs(values):
        return ['joint_states'] + (['slip_estimate'] if values['wait_for_slip'] else [])

    def _validate(self, values):
        self._models(values)
        if not str(values['joint_name']).strip():
            raise ValueError('joint_name: must not be empty')

    def _apply(self, values, changed):
        self._vehicle, self._settings = self._models(values)
        if self.tracker is not None:
            self.tracker.params = self._vehicle
            self.tracker.settings = self._settings
            self.tracker.definition = values['definition']
        self._sync.required = set(self._sync_inputs(values))
        self._sync.tolerance = float(values['sync_tolerance'])
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')

    # ---------------------------------------------------------------------------------- inputs
    def _accept_stamp(self, kind, stamp):
        """Refuse a stamp older than the last of its stream; allow a restart after a timeout."""
        last = self._last_stamp.get(kind)
        verdict = self._order.check(kind, stamp, self._params['input_timeout'])
        if verdict == StampOrder.REJECT:
            self.diagnostics.reject(kind, f'stamp {stamp:.9f} s is older than the last '
                                          f'{last:.9f} s (out of order)')
            return False
        if verdict == StampOrder.RESTART:
            self.get_logger().warn(f'{kind}: time went back from {last:.3f} s to {stamp:.3f} s '
                                   'for longer than input_timeout; starting over')
            self._sync.reset()
            if self.tracker is not None:
                self.tracker.reset()
        self._received[kind] = self.get_clock().now().nanoseconds * 1e-9
        return True

    def _on_path(self, msg):
        frame = msg.header.frame_id.strip()
        try:
            if not frame:
                raise ValueError('header.frame_id is empty')
            if not msg.poses:
                raise ValueError('empty path (no poses)')
            xy, yaw = msg_to_path(msg)
        except ValueError as error:
            self.diagnostics.reject('reference_path', str(error))
            return
        if self.path is not None and frame == self.path_frame and \
                np.array_equal(xy, self._poses[0]) and np.array_equal(yaw, self._poses[1]):
            # The same path again (a planner restart or a change it does not use): the
            # progress stays on its branch.
            self._count_path()
            self.get_logger().info('reference path: the same again, progress kept')
            return
        note = 'from poses'
        try:
            path = ReferencePath.from_poses(xy, yaw)
        except ValueError as error:
            # Orientations that do not follow the positions (e.g. all identity quaternions):
            # smooth the positions instead, and say so.
            try:
                closed = len(xy) >= 4 and math.hypot(*(xy[-1] - xy[0])) < 1e-6
                path = ReferencePath.from_waypoints(xy, closed=closed)
            except ValueError:
                self.diagnostics.reject('reference_path', str(error))
                return
            note = f'orientations ignored ({error}); positions smoothed by a spline'
            self.get_logger().warn(f'reference_path: {note}')
        self.path = path
        self.path_frame = frame
        self._poses = (xy, yaw)
        self._count_path()
        self.tracker = Tracker(path, self._vehicle, self._params['definition'], self._settings)
        self.diagnostics.values.update({'path_length_m': f'{path.length:.3f}',
                                        'path_closed': path.closed, 'path_frame': frame,
                                        'path_source': note})
        self.get_logger().info(f'reference path: {path.length:.2f} m, '
                               f'{"closed" if path.closed else "open"}, frame {frame}')
        self._update_status()
        self._sync.try_fire()  # a pose that waited for the path is answered now

    def _count_path(self):
        self.paths_received += 1
        self.diagnostics.values['paths_received'] = self.paths_received

    def _on_odom(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            x, y, theta, speed = odometry_planar(msg)
        except ValueError as error:
            self.diagnostics.reject('odom', str(error))
            return
        if not self._accept_stamp('odom', stamp):
            return
        value = (x, y, theta, speed, msg.header.frame_id.strip(), msg.header.stamp)
        self._sync.update('odom', stamp, value)

    def _on_joint_states(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            gamma, _ = joint_state_of(msg, self._params['joint_name'])
        except ValueError as error:
            self.diagnostics.reject('joint_states', str(error))
            return
        if not self._accept_stamp('joint_states', stamp):
            return
        self._sync.update('joint_states', stamp, gamma)

    def _on_slip(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            beta, alpha = slip_of(msg)
        except ValueError as error:
            self.diagnostics.reject('slip_estimate', str(error))
            return
        if not self._accept_stamp('slip_estimate', stamp):
            return
        self._slip = (stamp, beta, alpha)
        if self._params['wait_for_slip']:
            self._sync.update('slip_estimate', stamp, (beta, alpha))

    # ----------------------------------------------------------------------------------- output
    def _fire(self, stamp, values):
        x, y, theta, speed, odom_frame, stamp_msg = values['odom']
        gamma = values['joint_states']
        self.fired += 1
        if self.path is None:
            self._update_status()
            return False
        if odom_frame != self.path_frame:
            reason = (f'frame mismatch: reference_path is in {self.path_frame!r} but odom in '
                      f'{odom_frame!r}; no output (no transform is applied)')
            if self._frame_error != reason:
                self.get_logger().error(reason)
            self._frame_error = reason
            self.diagnostics.reject('frame', reason)
            self._update_status()
            return False
        self._frame_error = None
        if self._params['wait_for_slip']:
            beta, alpha = values['slip_estimate']
        elif self._slip is not None:
            _, beta, alpha = self._slip
        else:
            beta = alpha = 0.0
        if abs(speed) < self._params['min_speed']:
            speed = self._params['preview_speed']
        step = speed * self._params['control_period']
        try:
            errors = self.tracker.update(x, y, theta, gamma, alpha, beta)
            _, xy, heading, _ = self.path.preview(errors.s, step,
                                                  self._params['prediction_horizon'])
        except (ValueError, ArithmeticError) as error:
            # Finite but absurd input (a position of 1e300 m overflows the projection).
            self.diagnostics.reject('odom', f'{type(error).__name__}: {error}')
            return
        if not np.all(np.isfinite(xy)) or not np.all(np.isfinite(heading)):
            self.diagnostics.reject('output', 'non-finite reference preview, not published')
            return
        output = Vector3Stamped()
        output.header.stamp = stamp_msg
        output.header.frame_id = self.path_frame
        output.vector.x, output.vector.y, output.vector.z = errors.e_d, errors.e_h, errors.e_c
        if not _finite(errors.e_d, errors.e_h, errors.e_c):
            self.diagnostics.reject('output', 'non-finite tracking error, not published')
            return
        reference = path_to_msg(xy, heading, self.path_frame, stamp_msg,
                                spacing=self._params['control_period'])
        self._error_pub.publish(output)
        self._reference_pub.publish(reference)
        self._last_output = (stamp, output, reference)
        self.published += 1
        self.diagnostics.values.update({
            'progress_m': f'{errors.s:.3f}', 'e_d_m': f'{errors.e_d:.4f}',
            'e_h_rad': f'{errors.e_h:.4f}', 'e_c_per_m': f'{errors.e_c:.4f}',
            'distance_m': f'{errors.distance:.3f}', 'lost': errors.lost,
            'definition': errors.definition, 'published': self.published})
        if errors.full_search:
            self.diagnostics.values['full_searches'] = \
                int(self.diagnostics.values.get('full_searches', 0)) + 1
        self._update_status()

    def _on_repeat(self, stamp):
        """Send the outputs of a repeated odometry stamp again (a restarted reader missed them)."""
        if self._last_output is not None and self._last_output[0] == stamp:
            self._error_pub.publish(self._last_output[1])
            self._reference_pub.publish(self._last_output[2])
            self.resent += 1
            self.diagnostics.values['resent'] = self.resent

    def _update_status(self):
        """Set the diagnostic level and message from the node's state (worst first)."""
        if not self.active:
            return  # the deactivation set the status
        diagnostics = self.diagnostics
        if self._frame_error is not None:
            diagnostics.set_status('ERROR', self._frame_error)
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        timeout = self._params['input_timeout']
        for kind in ('odom', 'joint_states'):
            if kind in self._received and now - self._received[kind] > timeout:
                diagnostics.set_status('ERROR', f'{kind}: nothing for '
                                                f'{now - self._received[kind]:.1f} s '
                                                f'(input_timeout {timeout:g} s)')
                return
        odom_stamp = self._last_stamp.get('odom')
        if self._slip is not None and odom_stamp is not None and \
                odom_stamp - self._slip[0] > self._params['slip_timeout']:
            diagnostics.set_status('ERROR', f'slip_estimate: {odom_stamp - self._slip[0]:.1f} s '
                                            'behind the odometry (slip_timeout '
                                            f'{self._params["slip_timeout"]:g} s); the last '
                                            'estimate is still used')
            return
        waiting = [name for name, missing in (
            ('reference_path', self.path is None), ('odom', 'odom' not in self._received),
            ('joint_states', 'joint_states' not in self._received),
            ('slip_estimate', self._params['wait_for_slip'] and self._slip is None))
            if missing]
        if waiting:
            diagnostics.set_status('WARN', 'waiting for ' + ', '.join(waiting)
                                   + '; publishing nothing')
            return
        if self.published == 0:
            diagnostics.set_status('WARN', 'waiting for odom and joint_states of the same stamp')
            return
        last = self.tracker.last if self.tracker is not None else None
        if last is not None and last.lost:
            diagnostics.set_status('WARN', f'lost: {last.distance:.2f} m from the path')
            return
        diagnostics.set_status('OK', 'tracking')


def main(args=None):
    """Run the tracking_error node."""
    run_node(TrackingError, args)


if __name__ == '__main__':
    main()
