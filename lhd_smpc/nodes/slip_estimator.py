"""
The slip_estimator node: the tyre slip angles from odometry and the articulation encoder.

Runs the slip EKF of :mod:`lhd_smpc.estimation` (state ``[x_f, y_f, theta_f, gamma, alpha, beta]``,
measurements pose and articulation, known inputs wheel speed and articulation rate) once per new
``odom`` stamp when ``joint_states`` of the same stamp (within ``sync_tolerance``) is there
(``StampSync``), and publishes ``slip_estimate`` (geometry_msgs/TwistWithCovarianceStamped:
twist.linear x = beta_hat, y = alpha_hat [rad], their covariance in the x-y block; see
:mod:`lhd_smpc.nodes.conversions`) stamped with the measurement's stamp, for every stamp it
fires on: a measurement the filter rejects (gate) still gets the predicted estimate, so a
lockstep loop that waits for the estimate never stalls. The inputs: the speed is ``odom``
twist ``linear.x`` (the wheel speed), the articulation rate the ``joint_states`` velocity of
``joint_name`` (the rate applied over the interval that ends at the stamp, as kinematic_sim
reports it; see the ``input_timing`` parameter), not the command.

With each ``slip_estimate``, and before it (``tracking_error`` fires on the pose), it publishes the
filtered pose of the same EKF step as ``odometry/filtered`` (nav_msgs/Odometry, as
robot_localization names it; the same stamp and the frames of the incoming ``odom``): pose ``x_f``,
``y_f``, ``theta_f`` with their covariance from the filter (z, roll, pitch not estimated: a large
variance), twist ``linear.x`` the measured speed and ``angular.z`` the yaw rate of eq. 14
(:func:`lhd_smpc.estimation.estimate.filtered_pose`). A fix the gate rejects moves nothing there:
the pose follows the model's prediction through a glitch, so ``tracking_error`` (``pose_source:
filtered``, its default) never passes it to the controller. Then ``odometry/gated``, the same
message with the fix itself (and its covariance ``R``) where the gate took it and the prediction
where not (:func:`lhd_smpc.estimation.estimate.gated_pose`): the source of ``pose_source: gated``,
for one fix per control period, where the filter's lag after a slip step costs more than its
smoothing gains. Each of the two is built and sent only while someone subscribes to it (a repeat
sends both).

A call of the ``~/reset`` service (std_srvs/Trigger) re-initialises the filter (the next
measurement sets the pose; the slip restarts from ``initial_alpha``/``initial_beta``). Tuning is
validated as a whole (at start: the node refuses to start; live: the change is refused with the
reason). Malformed, non-finite or out-of-order input is dropped and counted in ``/diagnostics``; an
estimate that came out non-finite is never published (the filter starts over).

Stopped streams: no ``odom`` or no ``joint_states`` for ``input_timeout`` seconds (node clock)
is an ERROR (no estimate is published meanwhile: the measurement set is incomplete); the status
recovers by itself with the next estimate. An odometry stamp that comes again after it was
answered (the lockstep simulator re-publishing a state nobody answered) gets the same estimate
and poses again (``resent``). Any other odometry of the stamp answered (another pose, or any
with a ``sync_tolerance``: in real time no one re-publishes a state) is a second source on
``odom``: dropped and counted (``repeated_stamp``), so a stamp is answered once.
"""

from dataclasses import fields
import math

from geometry_msgs.msg import TwistWithCovarianceStamped
from lhd_smpc.estimation.ekf import SlipEKF
from lhd_smpc.estimation.estimate import filtered_pose, gated_pose
from lhd_smpc.estimation.settings import EkfSettings, INPUT_TIMINGS, SLIP_MODELS
from lhd_smpc.nodes.conversions import (filtered_odometry_msg, joint_state_of,
                                        odometry_planar, slip_estimate_msg, stamp_to_seconds)
from lhd_smpc.nodes.diagnostics import Diagnostics
from lhd_smpc.nodes.managed import ManagedNode
from lhd_smpc.nodes.parameters import (LIFECYCLE_PARAMETERS, NodeParameters, ParamSpec,
                                       shared_parameters)
from lhd_smpc.nodes.qos import LATEST_QOS, sensor_qos, SENSOR_QOS_OVERRIDES
from lhd_smpc.nodes.runner import run_node
from lhd_smpc.nodes.sync import conflict_reason, StampOrder, StampSync
from lhd_smpc.vehicle import VehicleParams
from nav_msgs.msg import Odometry
import numpy as np
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

_DEFAULT = EkfSettings()

# The filter's tuning: one parameter per EkfSettings field, same name.
FILTER_PARAMETERS = (
    ParamSpec('position_std', _DEFAULT.position_std, 'measurement noise of x_f and y_f', 'm',
              low=1e-9),
    ParamSpec('heading_std', _DEFAULT.heading_std, 'measurement noise of theta_f', 'rad',
              low=1e-9),
    ParamSpec('articulation_std', _DEFAULT.articulation_std,
              'measurement noise of the articulation gamma', 'rad', low=1e-9),
    ParamSpec('position_process_noise', _DEFAULT.position_process_noise,
              'process noise density of x_f and y_f (unmodelled motion)', 'm/sqrt(s)',
              low=0.0),
    ParamSpec('heading_process_noise', _DEFAULT.heading_process_noise,
              'process noise density of theta_f (unmodelled yaw)', 'rad/sqrt(s)', low=0.0),
    ParamSpec('articulation_process_noise', _DEFAULT.articulation_process_noise,
              'process noise density of gamma (articulation rate error)', 'rad/sqrt(s)',
              low=0.0),
    ParamSpec('slip_process_noise', _DEFAULT.slip_process_noise,
              'random walk density of each slip angle (its slow drift)', 'rad/sqrt(s)',
              low=0.0),
    ParamSpec('slip_jump_std', _DEFAULT.slip_jump_std,
              'standard deviation of a slip step (added by a change hypothesis)', 'rad',
              low=1e-9),
    ParamSpec('change_rate', _DEFAULT.change_rate,
              'prior rate of slip steps; 0: no step detection', '1/s', low=0.0),
    ParamSpec('change_interval', _DEFAULT.change_interval,
              'time between two change hypotheses (at most one per measurement)', 's',
              low=1e-3),
    ParamSpec('change_window', _DEFAULT.change_window,
              'age at which a new-change hypothesis is dropped (an alternative onset: twice '
              'this age)', 's', low=1e-3),
    ParamSpec('change_probability', _DEFAULT.change_probability,
              'posterior probability of a step at which the filter takes it over', '',
              low=1e-6, high=1.0),
    ParamSpec('change_trigger', _DEFAULT.change_trigger,
              '0: the bank of change hypotheses runs at every step; above: only from when a '
              'CUSUM test on the innovations exceeds this bound, rebuilt from the last '
              'change_window as if it had run all along', 'sqrt(s)', low=0.0),
    ParamSpec('initial_alpha', _DEFAULT.initial_alpha,
              'rear slip alpha at (re-)initialisation', 'rad', low=-1.5, high=1.5),
    ParamSpec('initial_beta', _DEFAULT.initial_beta,
              'front slip beta at (re-)initialisation', 'rad', low=-1.5, high=1.5),
    ParamSpec('initial_slip_std', _DEFAULT.initial_slip_std,
              'standard deviation of the initial slip', 'rad', low=1e-9),
    ParamSpec('min_speed', _DEFAULT.min_speed,
              'below this speed magnitude the slip is unobservable and frozen', 'm/s', low=0.0),
    ParamSpec('gate_probability', _DEFAULT.gate_probability,
              'chi-square gate (4 dof) on the innovation; 1.0: no gate', '', low=1e-6,
              high=1.0),
    ParamSpec('gate_timeout', _DEFAULT.gate_timeout,
              'every measurement gated out for this long: the pose is re-initialised (the '
              'track before is kept twice as long and taken back if the fixes return to it)',
              's', low=1e-3),
    ParamSpec('max_interval', _DEFAULT.max_interval,
              'a gap longer than this between measurements re-initialises the pose', 's',
              low=1e-3),
    ParamSpec('max_substep', _DEFAULT.max_substep, 'longest Runge-Kutta step of the '
              'prediction', 's', low=1e-4),
    ParamSpec('slip_model', _DEFAULT.slip_model,
              'independent: alpha and beta estimated apart; tied: alpha = beta (paper)',
              choices=SLIP_MODELS),
    ParamSpec('input_timing', _DEFAULT.input_timing,
              'interval_end: the inputs of a measurement were held over the interval ending at '
              'it; interval_start: those of the previous measurement', choices=INPUT_TIMINGS),
)
NODE_PARAMETERS = LIFECYCLE_PARAMETERS + shared_parameters('l_f', 'l_r', read_only=True) + (
    ParamSpec('sync_tolerance', 0.05,
              'largest stamp difference between odom and joint_states', 's', low=0.0),
    ParamSpec('restart_timeout', 1.0, 'only stamps older than the last for this long (wall '
              'time): the source restarted, start over', 's', low=1e-3),
    ParamSpec('input_timeout', 1.0, 'no odom or no joint_states for this long (node clock): '
              'ERROR diagnostic until they return', 's', low=1e-3),
    ParamSpec('joint_name', 'articulation_joint', 'articulation joint in joint_states',
              read_only=True),
    ParamSpec('queue_size', 10, "odom and joint_states kept: the subscriptions' depth and "
              'the stamps paired; in lockstep at least kinematic_sim measurements_per_command, '
              'so that a burst is fused whole', low=1, high=1000, read_only=True),
)
PARAMETERS = FILTER_PARAMETERS + NODE_PARAMETERS
SETTINGS_FIELDS = tuple(item.name for item in fields(EkfSettings))


def build_settings(values):
    """Return the :class:`EkfSettings` of a parameter dict (``ValueError`` naming a field)."""
    return EkfSettings(**{name: values[name] for name in SETTINGS_FIELDS})


def build_vehicle(values):
    """Return the :class:`VehicleParams` of a parameter dict (``ValueError`` naming a field)."""
    return VehicleParams(l_f=values['l_f'], l_r=values['l_r'])


def _validate(values):
    build_settings(values)
    build_vehicle(values)
    if not str(values['joint_name']).strip():
        raise ValueError('joint_name: must not be empty')


class SlipEstimator(ManagedNode):
    """Publish ``slip_estimate`` from ``odom`` and ``joint_states``; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('slip_estimator', **kwargs)
        self.diagnostics = Diagnostics(self)
        self._params = NodeParameters(self, PARAMETERS, validate=_validate, apply=self._apply)
        values = self._params.values
        self.ekf = SlipEKF(build_vehicle(values), build_settings(values))
        # In lockstep (sync_tolerance 0) pairs odom and joint_states by stamp over the last
        # queue_size of each, so that a burst whose two streams interleave loses nothing.
        self._sync = StampSync('odom', ['joint_states'], self._fire,
                               tolerance=values['sync_tolerance'], history=values['queue_size'],
                               repeat=self._on_repeat, conflict=self._on_conflict)
        self._last_output = None  # the last slip_estimate published
        self._last_poses = None   # with its odometry/filtered and odometry/gated (or None)
        self._last_step = None    # [filtered, gated pose, stamp, frames]: their content
        self.resent = 0  # estimates sent again for a repeated odometry stamp
        self.last_estimate = None
        self.published = 0
        self.last_pose = None  # the FilteredPose last published on odometry/filtered
        self._order = StampOrder()
        self._last_stamp = self._order.last  # newest accepted stamp per input
        self._received = {}  # node clock time [s] of the last accepted message, per input
        self.stale = []
        self._estimate_pub = self.create_lifecycle_publisher(
            TwistWithCovarianceStamped, 'slip_estimate', LATEST_QOS)
        pose_qos = sensor_qos('reliable', values['queue_size'])
        self._pose_pub = self.create_lifecycle_publisher(Odometry, 'odometry/filtered', pose_qos)
        self._gated_pub = self.create_lifecycle_publisher(Odometry, 'odometry/gated', pose_qos)
        self._reset_service = self.create_service(Trigger, '~/reset', self._on_reset)
        self._status_timer = self.create_timer(0.1, self._update_status)
        self.start()

    # -- lifecycle ------------------------------------------------------------------------
    def _activate(self):
        for msg_type, topic, callback in ((Odometry, 'odom', self._on_odom),
                                          (JointState, 'joint_states', self._on_joint_states)):
            self.managed_subscription(msg_type, topic, callback,
                                      sensor_qos(depth=self._params['queue_size']),
                                      qos_overriding_options=SENSOR_QOS_OVERRIDES())
        self.diagnostics.set_status('WARN', 'waiting for odom and joint_states')

    def _deactivate(self):
        self.diagnostics.set_status('OK', 'inactive: publishing nothing')

    # -- parameters -----------------------------------------------------------------------
    def _apply(self, values, changed):
        if changed & set(SETTINGS_FIELDS):
            self.ekf.update_settings(build_settings(values))
        self._sync.tolerance = values['sync_tolerance']
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')

    # -- input ----------------------------------------------------------------------------
    def _accept_stamp(self, kind, stamp):
        """Refuse a stamp older than the last of its stream; start over after a restart."""
        last = self._last_stamp.get(kind)
        verdict = self._order.check(kind, stamp, self._params['restart_timeout'])
        if verdict == StampOrder.REJECT:
            self.diagnostics.reject('out_of_order', f'{kind}: stamp {stamp:.9f} s is '
                                    f'older than the last {last:.9f} s')
            return False
        if verdict == StampOrder.RESTART:
            self.get_logger().warn(f'{kind}: time went back from {last:.3f} s to {stamp:.3f} s '
                                   'for longer than restart_timeout; re-initialising')
            self._restart()
            self._order.check(kind, stamp, self._params['restart_timeout'])
        self._received[kind] = self._now()
        return True

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            x, y, theta, speed = odometry_planar(msg)
        except ValueError as error:
            self.diagnostics.reject('odom', str(error))
            return
        if not self._accept_stamp('odom', stamp):
            return
        frame = msg.child_frame_id.strip() or 'base_link'
        self._sync.update('odom', stamp, (x, y, theta, speed, frame, msg.header.stamp,
                                          msg.header.frame_id.strip() or 'odom'))

    def _on_joint_states(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            gamma, rate = joint_state_of(msg, self._params['joint_name'], velocity=True)
        except ValueError as error:
            self.diagnostics.reject('joint_states', str(error))
            return
        if not self._accept_stamp('joint_states', stamp):
            return
        self._sync.update('joint_states', stamp, (gamma, rate))

    def _on_reset(self, _request, response):
        """Serve ``~/reset`` (std_srvs/Trigger): the filter starts over."""
        self.ekf.reset()
        self.last_estimate = None
        self.get_logger().info('reset: the filter starts over with the next measurement')
        if self.active:
            self.diagnostics.set_status('WARN', 'reset: waiting for the next measurement')
        response.success = True
        response.message = 'the slip filter starts over with the next measurement'
        return response

    def _restart(self):
        self.ekf.reset()
        self.last_estimate = None
        self._sync.reset()
        self._order.clear()

    # -- output ---------------------------------------------------------------------------
    def _fire(self, stamp, values):
        x, y, theta, speed, frame, stamp_msg, odom_frame = values['odom']
        gamma, rate = values['joint_states']
        estimate = self.ekf.step(stamp, (x, y, theta, gamma), speed, rate)
        if estimate is None:
            return
        pose = filtered_pose(estimate, speed, rate, self.ekf.params)
        if not (math.isfinite(estimate.alpha) and math.isfinite(estimate.beta)
                and np.all(np.isfinite(estimate.state))
                and np.all(np.isfinite(pose.covariance)) and math.isfinite(pose.yaw_rate)):
            self.diagnostics.reject('output', 'the filter produced a non-finite estimate: not '
                                    'published; the filter starts over')
            self.ekf.reset()
            self.last_estimate = None
            return
        if not estimate.accepted:
            kind, _, reason = estimate.reason.partition(': ')
            self.diagnostics.reject(kind, reason)
        self.last_estimate = estimate
        # The filtered pose first, then the gated one (computed after the filtered one went out),
        # then the slip estimate: tracking_error steps on the pose (pose_source) and in real time
        # takes the newest slip estimate without waiting for it, and a publication wakes its
        # readers, which on a busy machine take the CPU before this node publishes the next. In
        # lockstep both readers wait for the estimate of the stamp: the order changes nothing. A
        # pose topic nobody subscribes to (odometry/filtered under pose_source gated, say) gets
        # its message built only when a repeat finds a subscriber.
        self.last_pose = pose
        self._last_step = [pose, None, stamp_msg, odom_frame, frame]
        self._last_poses = [None, None]
        self._publish_pose(0, only_subscribed=True)
        self._last_step[1] = gated_pose(estimate, (x, y, theta, gamma), speed, rate,
                                        self.ekf.params, self.ekf.settings)
        self._publish_pose(1, only_subscribed=True)
        output = slip_estimate_msg(estimate.beta, estimate.alpha, estimate.covariance, stamp_msg,
                                   frame)
        self._estimate_pub.publish(output)
        self._last_output = output
        self.published += 1
        self._set_status(estimate)

    def _publish_pose(self, index, only_subscribed):
        """Publish the ``odometry/filtered`` (0) or ``odometry/gated`` (1) of the last step."""
        publisher = (self._pose_pub, self._gated_pub)[index]
        if only_subscribed and not publisher.get_subscription_count():
            return
        if self._last_poses[index] is None:
            stamp_msg, odom_frame, frame = self._last_step[2:]
            self._last_poses[index] = filtered_odometry_msg(self._last_step[index], stamp_msg,
                                                            odom_frame, frame)
        publisher.publish(self._last_poses[index])

    def _on_repeat(self, stamp):
        """Send the estimate and poses of a repeated odometry stamp again (a reader missed it)."""
        if self._last_output is not None and \
                stamp_to_seconds(self._last_output.header.stamp) == stamp:
            self._publish_pose(0, only_subscribed=False)
            self._publish_pose(1, only_subscribed=False)
            self._estimate_pub.publish(self._last_output)
            self.resent += 1
            self.diagnostics.values['resent'] = self.resent

    def _on_conflict(self, stamp):
        """Drop an odometry of an answered stamp that is not its lockstep repeat."""
        self.diagnostics.reject('repeated_stamp', conflict_reason('odom', stamp))

    def _stale_inputs(self):
        now = self._now()
        timeout = self._params['input_timeout']
        return [(kind, now - self._received[kind]) for kind in ('odom', 'joint_states')
                if kind in self._received and now - self._received[kind] > timeout]

    def _update_status(self):
        """Report a stopped input as ERROR; otherwise the status of the last estimate."""
        if not self.active:
            return  # the deactivation set the status
        stale = self._stale_inputs()
        was_stale = bool(self.stale)
        self.stale = [kind for kind, _ in stale]
        if stale:
            self.diagnostics.set_status('ERROR', '; '.join(
                f'{kind}: nothing for {age:.1f} s' for kind, age in stale)
                + f' (input_timeout {self._params["input_timeout"]:g} s); no estimate')
        elif was_stale:
            if self.last_estimate is not None:
                self._set_status(self.last_estimate)
            else:
                self.diagnostics.set_status('WARN', 'waiting for odom and joint_states')

    def _set_status(self, estimate):
        values = self.diagnostics.values
        sigma_alpha, sigma_beta = estimate.std
        values['beta'] = f'{estimate.beta:.6g}'
        values['alpha'] = f'{estimate.alpha:.6g}'
        values['std_beta'] = f'{sigma_beta:.3g}'
        values['std_alpha'] = f'{sigma_alpha:.3g}'
        values['cov_alpha_beta'] = f'{estimate.covariance[0, 1]:.3g}'
        values['frozen'] = estimate.frozen
        values['change_probability'] = f'{estimate.change_probability:.3f}'
        values['slip_steps'] = estimate.changes
        values['pose_reinitialised'] = estimate.reinitialised
        values['pose_reacquired'] = estimate.reacquired
        values['nis'] = f'{estimate.nis:.3g}'
        values['published'] = self.published
        values['unpaired_odom'] = self._sync.passed
        if estimate.frozen:
            self.diagnostics.set_status(
                'WARN', f'slip frozen: |v| below min_speed {self.ekf.settings.min_speed} m/s '
                '(unobservable)')
        elif not estimate.accepted:
            self.diagnostics.set_status('WARN', f'measurement rejected: {estimate.reason}')
        else:
            self.diagnostics.set_status('OK', f'beta {estimate.beta:.4f} +- {sigma_beta:.4f} '
                                        f'rad, alpha {estimate.alpha:.4f} +- '
                                        f'{sigma_alpha:.4f} rad')


def main(args=None):
    """Run the slip_estimator node (console script ``slip_estimator``)."""
    run_node(SlipEstimator, args)


if __name__ == '__main__':
    main()
