"""
The tracking_error node: the pose in error coordinates, and the reference preview for the MPC.

Translates the planar pose into the displacement, heading and curvature errors of the paper
(§II.C, via :class:`lhd_smpc.tracking.Tracker`) and samples the reference at the MPC's
prediction instants (:meth:`lhd_smpc.path.ReferencePath.preview`). Pose ``i`` of
``tracking_reference`` is stamped ``t + i control_period`` (``t``: the odometry stamp), so the
MPC can check that the preview is spaced by its own ``control_period``. The two messages of a
stamp are built first, then sent back to back (``tracking_error`` first): the MPC steps on the
pair, and a reader woken by the first can take the CPU before the second is out.

The pose comes from ``odometry/filtered`` (``pose_source: filtered``, the default: the slip
EKF's gated and smoothed pose, which a rejected localisation fix does not move), from
``odometry/gated`` (``gated``: the fix where the EKF's gate took it, the EKF's prediction where
not) or from the raw ``odom`` (``raw``); each is "the odometry" below and in the diagnostics
(kind ``odom``); the articulation is always the measured one of ``joint_states``. In lockstep the
filtered pose of a stamp comes from the same EKF step as its slip estimate, so each stamp
still gives one set.

It fires once per new odometry stamp (``StampSync``) when ``joint_states`` of the same stamp
(within ``sync_tolerance``) is there, and also the ``slip_estimate`` of that stamp when
``wait_for_slip`` is true; otherwise the newest slip estimate is used (zero before any; in real
time that of the previous odometry, as slip_estimator sends the pose of a stamp first). It
publishes nothing until it has a path and a pose, and never mixes frames: a path in another frame
than the odometry is an error in its diagnostics. Non-finite, malformed or out-of-order input is
dropped and counted. An odometry stamp that comes again after it was answered (the lockstep
simulator re-publishing a state nobody answered) gets the same outputs again (``resent``). Any
other odometry of the stamp answered (another pose, or any with a ``sync_tolerance``: in real
time no one re-publishes a state) is a second source on the topic (another slip_estimator in
the DDS domain, say): dropped and counted (``repeated_stamp``), so a stamp is answered once.

Closed or open (:func:`lhd_smpc.route.closed_of`): ``closed: auto`` takes a path whose last pose
repeats its first, or lies within ``closed_tolerance`` of it continuing the travel direction, as
a loop; ``true`` or ``false`` forces either. The choice and its reason are logged and shown in
the diagnostics (``path_closed``, ``path_closed_reason``).

Direction (:mod:`lhd_smpc.direction`): the poses are in travel order with the vehicle heading
as orientation (Nav2, Autoware); a pose whose chord points against its heading is in a reverse
segment, and the route is cut at the cusps. Each segment is tracked along the heading with the
signed odometry speed (the front axle in reverse too); the preview of a segment clamps at its
end, so it never runs past a cusp, and its orientations are the vehicle heading. A vehicle past
the cusp, or stopped (``|v|`` below ``min_speed``) within ``cusp_tolerance`` of it, drives the
next segment (``segment``, ``direction`` in the diagnostics, logged).

The end of an open path: once the vehicle is past the end of its last segment,
``goal_reached`` (std_msgs/Bool, transient local: a state a mission layer may read at any time,
also when it starts late) becomes true, and the diagnostics say "goal reached"; a new path sets it
false again. switching_mpc commands 0 while it is true.

Stopped streams: no ``odom`` or ``joint_states`` for ``input_timeout`` (node clock) is an ERROR
(nothing is published then: the set is incomplete); a ``slip_estimate`` more than
``slip_timeout`` behind the odometry is an ERROR too (the last estimate is still used, the MPC
commands 0 on its own slip timeout). The status returns to OK by itself when data returns.
"""

import math

from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.direction import DEFAULT_CUSP_TOLERANCE, FORWARD, RouteTracker
from lhd_smpc.nodes.conversions import (joint_state_of, msg_to_path, odometry_planar,
                                        path_to_msg, slip_of, stamp_to_seconds)
from lhd_smpc.nodes.diagnostics import Diagnostics
from lhd_smpc.nodes.managed import ManagedNode
from lhd_smpc.nodes.parameters import (LIFECYCLE_PARAMETERS, NodeParameters, ParamSpec,
                                       POSE_TOPICS, shared_parameters)
from lhd_smpc.nodes.qos import LATCHED_QOS, LATEST_QOS, sensor_qos, SENSOR_QOS_OVERRIDES
from lhd_smpc.nodes.runner import run_node
from lhd_smpc.nodes.sync import conflict_reason, StampOrder, StampSync
from lhd_smpc.path import ReferencePath
from lhd_smpc.route import CLOSED_CHOICES, closed_of, DEFAULT_CLOSED_TOLERANCE
from lhd_smpc.settings import projection_settings, vehicle_params
from lhd_smpc.tracking import DEFINITIONS
from nav_msgs.msg import Odometry, Path
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

PARAMETERS = LIFECYCLE_PARAMETERS + shared_parameters(
    'prediction_horizon', 'control_period', 'l_f', 'l_r') + shared_parameters(
    'pose_source', read_only=True) + (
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
    ParamSpec('closed', 'auto',
              'reference_path is a loop: auto (its last pose repeats the first or lies within '
              'closed_tolerance of it, continuing the travel direction), true or false',
              choices=CLOSED_CHOICES),
    ParamSpec('closed_tolerance', DEFAULT_CLOSED_TOLERANCE,
              'closed: auto takes a path whose last pose is this near its first as a loop', 'm',
              low=0.0),
    ParamSpec('cusp_tolerance', DEFAULT_CUSP_TOLERANCE,
              'a vehicle stopped (speed magnitude below min_speed) this near a cusp drives the '
              'next segment', 'm', low=0.0),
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
        self.route = None          # RouteTracker of the path in force
        self.path_frame = None
        self._poses = None         # (xy, yaw) of the path message in force
        self.paths_received = 0    # accepted reference_path messages, the same again too
        self.fired = 0  # synchronised input sets handled
        self.published = 0
        self._frame_error = None
        self._slip = None  # (stamp [s], beta, alpha)
        self._order = StampOrder()
        self._last_stamp = self._order.last  # newest accepted stamp per input
        self._received = {}  # node clock time [s] of the last accepted message, per input
        self._sync = StampSync('odom', self._sync_inputs(values), self._fire,
                               values['sync_tolerance'], repeat=self._on_repeat,
                               conflict=self._on_conflict)
        self._last_output = None  # (stamp [s], tracking_error, tracking_reference) published
        self.resent = 0  # outputs sent again for a repeated odometry stamp
        self._error_pub = self.create_lifecycle_publisher(Vector3Stamped, 'tracking_error',
                                                          LATEST_QOS)
        self._reference_pub = self.create_lifecycle_publisher(Path, 'tracking_reference',
                                                              LATEST_QOS)
        self.pose_topic = POSE_TOPICS[values['pose_source']]
        self.diagnostics.values['pose_topic'] = self.pose_topic
        # A state, not an event: latched, so a mission layer that starts late learns it too.
        self._goal_pub = self.create_lifecycle_publisher(Bool, 'goal_reached', LATCHED_QOS)
        self.goal_reached = None  # None until a path; then whether the vehicle passed its end
        self.create_timer(0.25, self._update_status)
        self._update_status()
        self.start()

    # ------------------------------------------------------------------------------- lifecycle
    def _activate(self):
        self.managed_subscription(Path, 'reference_path', self._on_path, LATCHED_QOS)
        for msg_type, topic, callback in ((Odometry, self.pose_topic, self._on_odom),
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
        if self.route is not None:
            self.route.configure(self._vehicle, values['definition'], self._settings)
            self.route.cusp_tolerance = float(values['cusp_tolerance'])
            self.route.stop_speed = float(values['min_speed'])
        self._sync.required = set(self._sync_inputs(values))
        self._sync.tolerance = float(values['sync_tolerance'])
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')
        if changed & {'closed', 'closed_tolerance'} and self._poses is not None:
            try:
                self._set_path(*self._rebuild(*self._poses))
            except ValueError as error:
                self.diagnostics.reject('reference_path', str(error))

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
            if self.route is not None:
                self.route.reset()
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
        try:
            route, note = self._rebuild(xy, yaw)
        except ValueError as error:
            self.diagnostics.reject('reference_path', str(error))
            return
        self.path_frame = frame
        self._poses = (xy, yaw)
        self._count_path()
        self._set_path(route, note)
        self._sync.try_fire()  # a pose that waited for the path is answered now

    def _rebuild(self, xy, yaw):
        """Return ``(RouteTracker, source note)`` of received poses; ``ValueError``."""
        values = self._params.values
        closed, tolerance = values['closed'], values['closed_tolerance']
        try:
            route = RouteTracker(xy, yaw, self._vehicle, values['definition'], self._settings,
                                 closed, tolerance, values['cusp_tolerance'],
                                 values['min_speed'])
            return route, 'from poses'
        except ValueError as error:
            # Orientations that do not follow the positions (e.g. all identity quaternions):
            # smooth the positions instead, and say so.
            is_closed, _ = closed_of(xy, closed, tolerance)
            try:
                path = ReferencePath.from_waypoints(xy, closed=is_closed)
            except ValueError:
                raise error from None
            note = f'orientations ignored ({error}); positions smoothed by a spline'
            self.get_logger().warn(f'reference_path: {note}')
            route = RouteTracker.from_path(path, self._vehicle, values['definition'],
                                           self._settings)
            route.cusp_tolerance = float(values['cusp_tolerance'])
            route.stop_speed = float(values['min_speed'])
            return route, note

    @property
    def path(self):
        """Return the path of the current segment (along the vehicle heading), or ``None``."""
        return None if self.route is None else self.route.path

    @property
    def tracker(self):
        """Return the tracker of the current segment, or ``None``."""
        return None if self.route is None else self.route.tracker

    def _set_path(self, route, note):
        self.route = route
        self._set_goal_reached(False)
        lengths = ', '.join(
            f'{"forward" if direction == FORWARD else "reverse"} {path.length:.2f} m'
            for direction, path in zip(route.directions, route.paths))
        self.diagnostics.values.update({
            'path_length_m': f'{sum(path.length for path in route.paths):.3f}',
            'path_closed': route.closed, 'path_closed_reason': route.closed_reason,
            'path_frame': self.path_frame, 'path_source': note, 'segments': lengths,
            'cusps': route.cusp_count})
        self._segment_values()
        self.get_logger().info(f'reference path: {lengths}; {route.closed_reason}, '
                               f'frame {self.path_frame}')
        self._update_status()

    def _segment_values(self):
        route = self.route
        self.diagnostics.values.update({
            'segment': route.index + 1,
            'direction': 'forward' if route.direction == FORWARD else 'reverse'})

    def _set_goal_reached(self, reached):
        if reached == self.goal_reached:
            return
        self.goal_reached = reached
        self._goal_pub.publish(Bool(data=reached))
        self.diagnostics.values['goal_reached'] = reached
        if reached:
            self.get_logger().info('goal reached: past the end of the path')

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
        if self.route is None:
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
        params = self._params
        route = self.route
        index = route.index
        try:
            errors = route.update(x, y, theta, gamma, alpha, beta, speed)
            _, xy, heading, _ = route.preview(speed, params['control_period'],
                                              params['prediction_horizon'],
                                              params['preview_speed'], params['min_speed'])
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
        if route.index != index:
            self._segment_values()
            self.get_logger().info(f'cusp reached: segment {route.index + 1} of '
                                   f'{len(route.paths)}, driving '
                                   f'{self.diagnostics.values["direction"]}')
        if route.goal_reached and not self.goal_reached:
            self._set_goal_reached(True)
        # Both built before either goes out: the MPC steps on the pair of a stamp, and a
        # publication wakes its readers, which on a busy machine take the CPU before this node
        # publishes the next. The errors first: the MPC's callback of them is the shorter.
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

    def _on_conflict(self, stamp):
        """Drop an odometry of an answered stamp that is not its lockstep repeat."""
        self.diagnostics.reject('repeated_stamp', conflict_reason(self.pose_topic, stamp))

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
            ('reference_path', self.route is None), ('odom', 'odom' not in self._received),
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
        if self.goal_reached:
            diagnostics.set_status('OK', 'goal reached: past the end of the path')
            return
        diagnostics.set_status('OK', 'tracking')


def main(args=None):
    """Run the tracking_error node."""
    run_node(TrackingError, args)


if __name__ == '__main__':
    main()
