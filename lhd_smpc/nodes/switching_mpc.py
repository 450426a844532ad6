"""
The switching_mpc node: the articulation-rate command from the tracking errors (paper §III).

Glue only: the switching MPC is :class:`lhd_smpc.switching.SwitchingController`, the geometric
baseline :class:`lhd_smpc.pure_pursuit.PurePursuit` (``controller: pure_pursuit``).

Inputs: ``tracking_error`` (x = e_d, y = e_h, z = e_c), ``tracking_reference`` (N_p + 1 poses
stamped ``control_period`` apart, checked: a preview spaced otherwise is refused with an ERROR
naming both periods; the curvature preview ``dpsi/dsigma`` along the vehicle heading by
:func:`lhd_smpc.direction.heading_curvature`, so that a reverse preview carries its sign),
``slip_estimate`` (x = beta_hat, y = alpha_hat), ``joint_states`` (gamma), ``odom`` (signed
speed twist.linear.x) and, for pure pursuit, the pose tracking_error reads (``pose_source``,
shared with it: ``odometry/filtered`` by default, ``odometry/gated``, or the pose of ``odom``
with ``raw``), so that a fix the slip EKF rejected moves neither controller. Outputs:
``cmd_articulation`` (the stamped command, ``sensor_msgs/JointState``: velocity [u] of
``joint_name``, stamped with the tracking_error stamp it answers; see
:mod:`lhd_smpc.nodes.conversions`), with
``publish_rate_command`` also ``cmd_articulation_rate`` (``std_msgs/Float64``, the bare
rate, for drivers that take one), ``switching_mode`` (1-based), ``predicted_path`` (the
predicted errors laid along the reference preview, in its frame, its poses stamped
``control_period`` apart) and ``/diagnostics``.

``trigger`` (:mod:`lhd_smpc.nodes.triggers`): ``input`` (lockstep) fires once per control
instant, a new ``tracking_error`` stamp at least ``control_period`` after the last answered,
when the ``tracking_reference`` of that very stamp and the ``joint_states`` and ``odom`` of
that stamp (within ``sync_tolerance``) are there (pure pursuit: and the pose), and the
``slip_estimate`` too when ``wait_for_slip``; ``event`` (real time) fires on the same inputs with
the node clock as now, and a watchdog steps as the timer does when no control instant came for
``control_period + watchdog_margin``; ``timer`` runs every ``control_period`` on the node clock
with the newest inputs. With ``timer`` and ``event`` any input older than its timeout gives the
command 0.0 and an ERROR diagnostic until fresh data returns. While ``goal_reached``
(std_msgs/Bool from tracking_error, transient local) is true, the vehicle is past the end of its
open path: every step commands 0.0 and the diagnostics say "goal reached". No slip estimate
yet: zero slip, mode 1 and a WARN. A non-finite command is never published.

Lockstep repeats (``trigger: input``), by stamp: the simulator re-publishes a state nobody
answered every ``resend_period``, and every node that answered that stamp already sends its
answer again (``StampSync`` ``repeat``), so a node restarted mid-step gets the inputs it missed.
A ``tracking_error`` of the stamp this node answered re-sends the same command (``resent``); one
of a stamp it skipped as between two control instants means the simulator waits on it (its
``control_period`` is shorter than this node's): it is answered with the controller, counted
(``period_mismatches``) and reported as a WARN naming both periods until the next regular step.
A repeat is the same state in lockstep (``sync_tolerance`` 0): any other ``tracking_error`` of
the stamp last taken (other errors, or any with a tolerance: in real time no one re-publishes a
state) is a second source on the topic (another chain in the DDS domain, say), dropped and
counted (``repeated_stamp``), neither re-sent nor answered.

Saturation: a step whose command sits on the rate bound or whose next articulation sits on its
bound is counted (``saturated_steps``), flagged (``saturated`` true, ``saturation``: ``rate``,
``articulation`` or both) and gives a WARN diagnostic and a throttled WARN log. The MPC has no
integrator and re-solves from the measured state every step, so nothing winds up: the error
returns when the path becomes feasible again.

Actuator and measurement age: with ``actuator_time_constant`` the lag is a state of the
prediction model; before each step the state is predicted from the ``tracking_error`` stamp to
the instant the new command acts (``now + actuator_delay``) through the commands already sent
(``compensated_s`` in diagnostics), now being the node clock with ``trigger: timer`` and
``event`` (a stamp after it counts as now), and the input's stamp in lockstep (the simulator
waits for the answer: the age is 0). Pure pursuit does the same. The controller in use
identifies the lag and the dead time online from its commands and the ``joint_states``
velocity, a fit a second in the step's callback: the first estimate's before the command, which
it steers, every later one once the command is out, used from the next step on (with
``actuator_identification``; the last fit is in the diagnostics either way).

Timing: the measured timer periods (node clock) and the compute latency of every step (from the
trigger to the published command, wall clock) are kept for the last ``TIMING_WINDOW`` steps
(:attr:`SwitchingMpc.timing`, a :class:`~lhd_smpc.nodes.controller_support.StepTiming`) and
shown in the diagnostics (``period_ms_*``, ``latency_ms_*``).
"""

from collections import Counter
import math
import time

from geometry_msgs.msg import TwistWithCovarianceStamped, Vector3Stamped
from lhd_smpc.direction import heading_curvature
from lhd_smpc.mpc import SOLVERS
from lhd_smpc.nodes.controller_support import (identification_values, observe_rate,
                                               saturation_kinds, StepTiming)
from lhd_smpc.nodes.conversions import (articulation_command, joint_state_of, msg_to_path,
                                        odometry_planar, path_to_msg, pose_spacing,
                                        seconds_to_stamp, slip_of, stamp_to_seconds)
from lhd_smpc.nodes.diagnostics import Diagnostics
from lhd_smpc.nodes.managed import ManagedNode
from lhd_smpc.nodes.parameters import (LIFECYCLE_PARAMETERS, NodeParameters, ParamSpec,
                                       POSE_TOPICS, shared_parameters)
from lhd_smpc.nodes.qos import LATCHED_QOS, LATEST_QOS, sensor_qos, SENSOR_QOS_OVERRIDES
from lhd_smpc.nodes.runner import run_node
from lhd_smpc.nodes.sync import conflict_reason, StampOrder, StampPairs, StampSync
from lhd_smpc.nodes.triggers import (ControlInstants, STAMP_TOLERANCE, SYNC_HISTORY, SYNCED,
                                     timer_period, TRIGGERS)
from lhd_smpc.prediction import ERROR_DEFINITIONS, MODELS, predicted_poses
from lhd_smpc.settings import controllers
from nav_msgs.msg import Odometry, Path
import numpy as np
import osqp
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, UInt8

CONTROLLERS = ('mpc', 'pure_pursuit')
REQUIRED = ('tracking_error', 'tracking_reference', 'joint_states', 'odom')
# The outputs tracking_error publishes for one stamp: a step takes both of one stamp.
PAIRED = ('tracking_error', 'tracking_reference')

PARAMETERS = LIFECYCLE_PARAMETERS + shared_parameters(
    'control_period', 'prediction_horizon', 'l_f', 'l_r', 'gamma_min', 'gamma_max',
    'gamma_rate_max', 'speed') + shared_parameters('pose_source', read_only=True) + (
    ParamSpec('controller', 'mpc', 'mpc (the switching MPC) or pure_pursuit (the baseline)',
              choices=CONTROLLERS),
    ParamSpec('model', 'slip_aware', 'prediction model: slip_aware or paper (eqs. 20-21)',
              choices=MODELS),
    ParamSpec('error_definition', 'slip_aware', 'heading error of tracking_error: slip_aware '
              '(course theta_f + beta_hat - theta_p) or paper (body); as tracking_error '
              'definition', choices=ERROR_DEFINITIONS),
    ParamSpec('trigger', 'timer', 'timer (every control_period on the node clock, newest '
              'inputs), input (once per new tracking_error stamp at least control_period '
              'after the last answered, its stamp as now: lockstep) or event (as input, the '
              'node clock as now, and a watchdog of control_period + watchdog_margin that '
              'steps as the timer does: real time)', choices=TRIGGERS),
    ParamSpec('watchdog_margin', 0.05, 'event trigger: no control instant answered for '
              'control_period + watchdog_margin on the node clock: a step on the newest inputs '
              '(0.0 and ERROR on stale ones), again each such interval until one comes', 's',
              low=1e-3, high=10.0),
    ParamSpec('control_horizon', 5, 'N_c: free moves, held to N_p; <= N_p', low=1, high=200),
    ParamSpec('q_weights', [10.0, 10.0, 1.0], 'Q of eq. 22 on [e_d, e_h, e_c]',
              '1/m^2, 1/rad^2, m^2', low=0.0),
    ParamSpec('r_weight', 1.0, 'R of eq. 22 on the input change du', 's^2/rad^2', low=0.0),
    ParamSpec('n_weight', 0.1, 'N of eq. 22 on u minus its set-point', 's^2/rad^2', low=0.0),
    ParamSpec('error_bounds', [0.2, 0.2, 0.2], 'soft bounds on |e_d|, |e_h|, |e_c|',
              'm, rad, 1/m', low=1e-9),
    ParamSpec('slack_weight', 1000.0, 'quadratic penalty on the error-bound slack', '',
              low=1e-9),
    ParamSpec('slack_linear_weight', 100.0, 'linear penalty on the error-bound slack', '',
              low=0.0),
    ParamSpec('linearization_curvature', 0.0, 'curvature of the slip-aware linearisation '
              '(the -v kappa^2 e_d term)', '1/m'),
    ParamSpec('speed_tolerance', 0.1, 'speed change that rebuilds the QP matrices', 'm/s',
              low=0.0),
    ParamSpec('speed_range', [0.0, 0.0], 'lowest and highest speed whose QPs are set up when '
              'the node configures (on the speed_tolerance grid; about 1 ms each per mode); '
              'other speeds are set up when first met', 'm/s'),
    ParamSpec('solver', 'daqp', 'QP solver: daqp (dense dual active set, PyPI daqp) or osqp '
              '(ADMM)', choices=SOLVERS),
    ParamSpec('solver_tolerance', 1e-6, 'OSQP eps_abs and eps_rel; DAQP primal tolerance', '',
              low=1e-12, high=1.0),
    ParamSpec('max_iterations', 4000, 'solver iteration limit', low=1, high=1000000),
    ParamSpec('switching', True, 'switch between the slip sets; false: mode 1 only'),
    ParamSpec('slip_set_bounds', [0.02, 0.04, 0.09],
              'increasing upper bounds of |beta_hat| of the slip sets', 'rad', low=1e-9),
    ParamSpec('mode_alpha', [0.01, 0.03, 0.065], 'nominal rear slip of each mode', 'rad'),
    ParamSpec('mode_beta', [0.01, 0.03, 0.065], 'nominal front slip of each mode', 'rad'),
    ParamSpec('hysteresis', 0.005, 'band past a set boundary before the mode changes', 'rad',
              low=0.0),
    ParamSpec('dwell_time', 1.0, 'minimum time in a mode', 's', low=0.0),
    ParamSpec('actuator_time_constant', 0.0, 'first-order lag tau of the articulation '
              'actuator, a state of the prediction model (dr/dt = (u - r) / tau); 0: the '
              "paper's ideal actuator gamma_dot = u", 's', low=0.0, high=10.0),
    ParamSpec('actuator_delay', 0.0, 'dead time from the command to the articulation '
              'actuator: the state is predicted through the commands sent to the instant '
              'the new command acts, from the measurement stamp (its age from the stamps); '
              'pure pursuit too', 's', low=0.0, high=5.0),
    ParamSpec('queue_size', 10, "joint_states kept: the subscription's depth; in lockstep at "
              'least kinematic_sim measurements_per_command, so that the actuator '
              'identification gets every rate of a burst', low=1, high=1000, read_only=True),
    ParamSpec('actuator_identification', True, 'use the lag and dead time identified online '
              'from the commands and the joint_states velocity, the MPC and pure pursuit alike '
              '(always reported in diagnostics: identified_time_constant_s, identified_delay_s) '
              'instead of actuator_time_constant and actuator_delay, once identified'),
    ParamSpec('lookahead', 2.0, 'pure pursuit: lookahead distance', 'm', low=1e-3),
    ParamSpec('pursuit_gain', 2.0, 'pure pursuit: u = gain (gamma* - gamma)', '1/s',
              low=1e-6),
    ParamSpec('wait_for_slip', False, 'input and event triggers: also wait for the '
              'slip_estimate of the tracking_error stamp'),
    ParamSpec('sync_tolerance', 0.05, 'largest stamp difference of the synchronised inputs '
              '(> 0: of each, the stamp nearest the tracking_error one is paired)', 's',
              low=0.0),
    ParamSpec('input_timeout', 1.0, 'tracking_error, tracking_reference, joint_states or '
              'odom older than this: command 0.0 and ERROR', 's', low=1e-3),
    ParamSpec('slip_timeout', 1.0, 'slip_estimate older than this (once received): command '
              '0.0 and ERROR', 's', low=1e-3),
    ParamSpec('joint_name', 'articulation_joint', 'articulation joint in joint_states and in '
              'the cmd_articulation command'),
    ParamSpec('publish_rate_command', True, 'also publish cmd_articulation_rate '
              '(std_msgs/Float64, no stamp) for drivers that take a bare rate',
              read_only=True),
)


class SwitchingMpc(ManagedNode):
    """Publish ``cmd_articulation_rate``, ``switching_mode`` and ``predicted_path``."""

    def __init__(self, **kwargs):
        super().__init__('switching_mpc', **kwargs)
        self.diagnostics = Diagnostics(self)
        self._params = NodeParameters(self, PARAMETERS, validate=self._validate,
                                      apply=self._apply)
        values = self._params.values
        self.controller, self.pursuit = controllers(values)
        self.controller.prepare()  # every speed in speed_range: no QP set up in a step
        self.latest = {}           # kind -> (stamp [s], value)
        self._received = {}        # kind -> node clock time [s] of the last accepted message
        self._order = StampOrder()  # per-input stamp order
        self.received = Counter()  # kind -> accepted messages
        self.commands = 0
        self.last_result = None
        self.last_command = None
        self.stale = []
        self.timing = StepTiming()
        self.saturated_steps = 0
        self.saturation = ''       # 'rate', 'articulation', 'rate, articulation' or ''
        self.resent = 0            # lockstep: commands sent again for a repeated state
        self.period_mismatches = 0  # lockstep: skipped states the simulator waited on
        self.watchdog_steps = 0    # event trigger: no control instant for the watchdog's period
        self.instants = ControlInstants()  # input and event triggers: the control instants
        self._waited = None        # stamp of the last period mismatch, until a regular step
        self._last_command_msg = None  # the last stamped command (re-sent on a repeat)
        self._refusal = None       # why the last step commanded 0.0, until a step succeeds
        self._mismatch = None      # a tracking_reference not at the prediction instants
        self.goal_reached = False  # tracking_error: the vehicle is past the end of the path
        self.pose_topic = POSE_TOPICS[values['pose_source']]  # pure pursuit's pose
        self._pose_subscription = None  # to pose_topic, while pure pursuit runs
        # tracking_error and tracking_reference of one state: paired by their stamp, always.
        self._sync = StampSync('tracking_error', self._sync_inputs(values), self._on_sync,
                               float(values['sync_tolerance']), repeat=self._on_repeat,
                               conflict=self._on_conflict, exact=('tracking_reference',),
                               nearest=SYNC_HISTORY)
        self._pairs = StampPairs(PAIRED)
        self._command_pub = self.create_lifecycle_publisher(JointState, 'cmd_articulation',
                                                            LATEST_QOS)
        self._rate_pub = (self.create_lifecycle_publisher(Float64, 'cmd_articulation_rate',
                                                          LATEST_QOS)
                          if values['publish_rate_command'] else None)
        self._mode_pub = self.create_lifecycle_publisher(UInt8, 'switching_mode', LATEST_QOS)
        self._path_pub = self.create_lifecycle_publisher(Path, 'predicted_path', LATEST_QOS)
        self._timer = None
        self.create_timer(0.25, self._on_status_timer)
        self._update_status()
        self.start()

    # ------------------------------------------------------------------------------- lifecycle
    def _activate(self):
        self.managed_subscription(Vector3Stamped, 'tracking_error', self._on_error, LATEST_QOS)
        self.managed_subscription(Path, 'tracking_reference', self._on_reference, LATEST_QOS)
        self.managed_subscription(TwistWithCovarianceStamped, 'slip_estimate', self._on_slip,
                                  LATEST_QOS)
        for msg_type, topic, callback, depth in (
                (JointState, 'joint_states', self._on_joint_states, self._params['queue_size']),
                (Odometry, 'odom', self._on_odom, None)):
            self.managed_subscription(msg_type, topic, callback, sensor_qos(depth=depth),
                                      qos_overriding_options=SENSOR_QOS_OVERRIDES())
        self._pose_subscription = None
        self._subscribe_pose(self._params.values)
        self.managed_subscription(Bool, 'goal_reached', self._on_goal_reached, LATCHED_QOS)
        self._configure_timer(self._params.values)
        self._update_status()

    def _deactivate(self):
        """Command 0.0 once (stamped now: it answers no state), then nothing until active."""
        self._publish_command(0.0, self.get_clock().now().to_msg())
        self._timer = None  # destroyed with the managed timers
        self.timing.reset()
        self.diagnostics.set_status('OK', 'inactive: commanded 0.0 once, publishing nothing')

    def _subscribe_pose(self, values):
        """Subscribe to the pose of ``pose_source`` while pure pursuit reads it, else not."""
        wanted = bool(self._pose_input(values))
        if wanted and self._pose_subscription is None:
            self._pose_subscription = self.managed_subscription(
                Odometry, self.pose_topic, self._on_pose, sensor_qos(),
                qos_overriding_options=SENSOR_QOS_OVERRIDES())
        elif not wanted and self._pose_subscription is not None:
            self.destroy_managed(self._pose_subscription)
            self._pose_subscription = None

    # ------------------------------------------------------------------------------ parameters
    @staticmethod
    def _pose_input(values):
        """Return ``['pose']`` where pure pursuit reads a pose other than odom's, else ``[]``."""
        return ['pose'] if values['controller'] == 'pure_pursuit' and \
            values['pose_source'] != 'raw' else []

    @classmethod
    def _sync_inputs(cls, values):
        return ['tracking_reference', 'joint_states', 'odom'] + cls._pose_input(values) + (
            ['slip_estimate'] if values['wait_for_slip'] else [])

    def _required(self):
        """Return the inputs a step needs: :data:`REQUIRED`, and the pose for pure pursuit."""
        return REQUIRED + tuple(self._pose_input(self._params.values))

    def _validate(self, values):
        if not str(values['joint_name']).strip():
            raise ValueError('joint_name: must not be empty')
        controllers(values)  # first: sorted sets, one nominal per set, the QP settings
        bounds = list(values['slip_set_bounds'])
        for name in ('mode_alpha', 'mode_beta'):
            for index, nominal in enumerate(values[name][:len(bounds)]):
                low = bounds[index - 1] if index else 0.0
                if not low <= abs(nominal) <= bounds[index]:
                    raise ValueError(f'{name}[{index}]: the nominal slip {nominal!r} of mode '
                                     f'{index + 1} lies outside its slip set [{low}, '
                                     f'{bounds[index]}]')

    def _apply(self, values, changed):
        controller, pursuit = controllers(values)
        controller.prepare()
        controller.carry_over(self.controller)
        pursuit.identification = self.pursuit.identification  # the streams so far
        self.controller, self.pursuit = controller, pursuit
        self._sync.required = set(self._sync_inputs(values))
        self._sync.tolerance = float(values['sync_tolerance'])
        if changed & {'trigger', 'control_period', 'watchdog_margin'}:
            self._configure_timer(values)
        if 'controller' in changed and self.active:
            self._subscribe_pose(values)
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}; QPs rebuilt')

    def _configure_timer(self, values):
        self.timing.reset()
        if self._timer is not None:
            self.destroy_managed(self._timer)
            self._timer = None
        period = timer_period(values)  # event: the watchdog
        if period is not None and self.active:
            self._timer = self.managed_timer(period, self._on_timer)

    # ---------------------------------------------------------------------------------- inputs
    def _store(self, kind, stamp, value):
        if self._params['trigger'] in SYNCED and self._sync.conflicts(kind, stamp, value):
            self._on_conflict(stamp)  # before it replaces the state answered
            return
        last = self._order.last.get(kind)
        verdict = self._order.check(kind, stamp, self._params['input_timeout'])
        if verdict == StampOrder.REJECT:
            self.diagnostics.reject(kind, f'stamp {stamp:.9f} s is older than the last '
                                          f'{last:.9f} s (out of order)')
            return
        if verdict == StampOrder.RESTART:
            self.get_logger().warn(f'{kind}: time went back from {last:.3f} s to {stamp:.3f} s '
                                   'for longer than input_timeout; starting over')
            self.latest.clear()
            self._sync.reset()
            self._pairs.reset()
            self.instants.reset()
        self._received[kind] = self._now()
        self.received[kind] += 1
        self.latest[kind] = (stamp, value)
        if kind in PAIRED:
            self._pairs.update(kind, stamp, value)
        if self._params['trigger'] in SYNCED:
            self._sync.update(kind, stamp, value)

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_error(self, msg):
        errors = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        if not np.all(np.isfinite(errors)):
            self.diagnostics.reject('tracking_error', f'non-finite value: {errors.tolist()}')
            return
        self._store('tracking_error', stamp_to_seconds(msg.header.stamp),
                    (errors, msg.header.stamp))

    def _on_goal_reached(self, msg):
        self.goal_reached = bool(msg.data)
        self.diagnostics.values['goal_reached'] = self.goal_reached
        self.get_logger().info('goal reached: commanding 0.0' if self.goal_reached
                               else 'goal_reached false: tracking')
        self._update_status()

    def _on_reference(self, msg):
        needed = self._params['prediction_horizon'] + 1
        try:
            if len(msg.poses) < needed:
                raise ValueError(f'{len(msg.poses)} poses, need N_p + 1 = {needed}')
            self._check_spacing(pose_spacing(msg)[:needed - 1])
            xy, yaw = msg_to_path(msg)
            xy, yaw = xy[:needed], yaw[:needed]
            curvature = heading_curvature(xy, yaw)
        except ValueError as error:
            self.diagnostics.reject('tracking_reference', str(error))
            return
        if not np.all(np.isfinite(curvature)):
            self.diagnostics.reject('tracking_reference', 'non-finite curvature preview')
            return
        self._store('tracking_reference', stamp_to_seconds(msg.header.stamp),
                    (xy, yaw, curvature, msg.header.frame_id.strip()))

    def _check_spacing(self, spacing):
        """Refuse a preview not spaced by control_period: a model error across processes."""
        period = self._params['control_period']
        expected = int(round(period * 1e9))
        wrong = [ns for ns in spacing if abs(ns - expected) > STAMP_TOLERANCE * 1e9]
        if wrong:
            self._mismatch = (f'tracking_reference: poses stamped {wrong[0] * 1e-9:.9g} s apart '
                              f'but control_period is {period:g} s (the preview must be at the '
                              'prediction instants: set one control_period for both nodes, in '
                              "the scenario's /** block)")
            raise ValueError(self._mismatch)
        self._mismatch = None

    def _on_slip(self, msg):
        try:
            beta, alpha = slip_of(msg)
        except ValueError as error:
            self.diagnostics.reject('slip_estimate', str(error))
            return
        self._store('slip_estimate', stamp_to_seconds(msg.header.stamp), (beta, alpha))

    def _on_joint_states(self, msg):
        try:
            gamma, _ = joint_state_of(msg, self._params['joint_name'])
        except ValueError as error:
            self.diagnostics.reject('joint_states', str(error))
            return
        stamp = stamp_to_seconds(msg.header.stamp)
        # The rate first: storing the angle may complete a step's inputs and run the step, which
        # must see the rate of its own stamp (as the core loop does) whatever the arrival order.
        observe_rate(self._active(), msg, stamp, self._params['joint_name'])
        self._store('joint_states', stamp, float(gamma))

    def _active(self):
        """Return the controller in use (it keeps the actuator identification of its commands)."""
        return self.pursuit if self._params['controller'] == 'pure_pursuit' else self.controller

    def _on_odom(self, msg):
        try:
            x, y, theta, speed = odometry_planar(msg)
        except ValueError as error:
            self.diagnostics.reject('odom', str(error))
            return
        self._store('odom', stamp_to_seconds(msg.header.stamp),
                    (x, y, theta, speed, msg.header.frame_id.strip()))

    def _on_pose(self, msg):
        """Keep the pose of ``pose_source`` (pure pursuit's; the MPC gets it as the errors)."""
        try:
            x, y, theta, _ = odometry_planar(msg)
        except ValueError as error:
            self.diagnostics.reject('pose', str(error))
            return
        self._store('pose', stamp_to_seconds(msg.header.stamp),
                    (x, y, theta, msg.header.frame_id.strip()))

    # ---------------------------------------------------------------------------------- control
    def _on_sync(self, stamp, values):
        if not self.instants.take(stamp, self._params['control_period']):
            return  # a measurement between two control instants: consumed, not answered
        self._waited = None
        start = time.perf_counter()
        now = stamp
        if self._params['trigger'] == 'event':
            now = self._now()  # the node clock: the measurement's age counts
            if self._timer is not None:
                self._timer.reset()  # the watchdog: a control instant answered
            self.timing.start(now)
            self.stale = self._stale_inputs()  # a slip_estimate not waited for, say
            if self.stale:
                return self._command_zero(values['tracking_error'][1], start)
        self._control(values, values['tracking_error'][1], now, start, measured_at=stamp)

    def _on_repeat(self, stamp):
        """Answer a lockstep repeat: the same command again, or a skipped state waited on."""
        if stamp == self.instants.answered and self._last_command_msg is not None and \
                stamp_to_seconds(self._last_command_msg.header.stamp) == stamp:
            self._command_pub.publish(self._last_command_msg)
            if self._rate_pub is not None:
                self._rate_pub.publish(Float64(data=self.last_command))
            self.resent += 1
            self.diagnostics.values['resent_commands'] = self.resent
            return
        if stamp != self.instants.last_skipped:
            return
        self.period_mismatches += 1
        self.diagnostics.values['period_mismatches'] = self.period_mismatches
        self.instants.answered = stamp
        self._waited = stamp
        self.get_logger().warn(
            f'lockstep: state {stamp:.3f} s, skipped as less than control_period = '
            f'{self._params["control_period"]} s after the last answered, is waiting for a '
            "command: is the simulator's control_period shorter? Answered",
            throttle_duration_sec=5.0)
        values = {kind: value for kind, (_, value) in self.latest.items()}
        self._control(values, values['tracking_error'][1], stamp, time.perf_counter(),
                      measured_at=stamp)

    def _on_conflict(self, stamp):
        """Drop a tracking_error of an answered stamp that is not its lockstep repeat."""
        self.diagnostics.reject('repeated_stamp', conflict_reason('tracking_error', stamp))

    def _on_timer(self):
        start = time.perf_counter()
        now = self._now()
        self.timing.start(now)
        if self._params['trigger'] == 'event':
            self.watchdog_steps += 1
            self.diagnostics.values['watchdog_steps'] = self.watchdog_steps
        self.stale = self._stale_inputs()
        if self.stale or any(kind not in self.latest for kind in self._required()):
            return self._command_zero(seconds_to_stamp(now), start)  # answers no state: now
        values = {kind: value for kind, (_, value) in self.latest.items()}
        # The errors and the reference of one stamp, the newest both came for (the newest of
        # each where no stamp has both: a reference source of other stamps).
        measured_at, paired = self._pairs.newest() or (None, {})
        values.update(paired)
        self._control(values, seconds_to_stamp(now), now, start, measured_at=measured_at)

    def _command_zero(self, stamp, start):
        """Command 0.0 stamped ``stamp`` (an input stale or missing), from ``start``."""
        self._publish_command(0.0, stamp)
        self.timing.latencies.append(time.perf_counter() - start)
        self._update_status()

    def _stale_inputs(self):
        now = self._now()
        timeout = self._params['input_timeout']
        stale = [kind for kind in self._required()
                 if kind in self._received and now - self._received[kind] > timeout]
        if 'slip_estimate' in self._received and \
                now - self._received['slip_estimate'] > self._params['slip_timeout']:
            stale.append('slip_estimate')
        return stale

    def _control(self, values, stamp_msg, now, start, measured_at=None):
        errors, answered = values['tracking_error']  # the command carries the state's stamp
        xy, yaw, curvature, frame = values['tracking_reference']
        gamma = values['joint_states']
        x, y, theta, speed, odom_frame = values['odom']
        if measured_at is None:
            # The stamp of the measurement the errors come from: its age is now minus it.
            measured_at = self.latest['tracking_error'][0]
        slip = values.get('slip_estimate')
        beta, alpha = slip if slip is not None else (0.0, 0.0)
        self._refusal = None
        if self.goal_reached:
            self._publish_command(0.0, answered)
            self.timing.latencies.append(time.perf_counter() - start)
            self.saturation = ''
            self._update_status()
            return
        try:
            if self._params['controller'] == 'pure_pursuit':
                if self._pose_input(self._params.values):
                    x, y, theta, odom_frame = values['pose']
                if odom_frame != frame:
                    raise ValueError(f'frame mismatch: tracking_reference in {frame!r}, '
                                     f'{self.pose_topic} in {odom_frame!r}')
                result = self.pursuit.step((x, y, theta), gamma, xy, alpha, beta, speed,
                                           now=now, measured_at=measured_at)
                self._publish_command(result.u, answered)
                self.timing.latencies.append(time.perf_counter() - start)
                self.last_result = result
                self.diagnostics.values.update({
                    'controller': 'pure_pursuit', 'curvature_per_m': f'{result.curvature:.4f}',
                    'gamma_target_rad': f'{result.gamma_target:.4f}'})
                self._saturation(result, result.gamma_target)
            else:
                result = self.controller.step(errors, gamma, speed, curvature, alpha, beta,
                                              now=now, measured_at=measured_at)
                self._publish_command(result.u, answered)
                self.timing.latencies.append(time.perf_counter() - start)
                if self._mode_pub.get_subscription_count():
                    self._mode_pub.publish(UInt8(data=int(result.mode)))
                if self._path_pub.get_subscription_count():
                    self._publish_predicted_path(xy, yaw, result.predicted, beta, frame,
                                                 stamp_msg)
                self.last_result = result
                self.diagnostics.values.update({
                    'controller': 'mpc', 'model': self._params['model'], 'mode': result.mode,
                    'solver_status': result.status, 'iterations': result.iterations,
                    'solve_time_us': f'{result.solve_time * 1e6:.0f}',
                    'slack_used': ' '.join(f'{v:.4g}' for v in result.slack),
                    'fallback': result.fallback or 'none',
                    'beyond_last_set': result.beyond_last_set,
                    'compensated_s': f'{self.controller.compensated:.3f}'})
                self._saturation(result, result.predicted_gamma[1])
                if result.fallback:
                    self.get_logger().warn(f'solver {result.status}: {result.fallback} used',
                                           throttle_duration_sec=5.0)
        except (ValueError, ArithmeticError, osqp.OSQPException) as error:
            self._refusal = f'{type(error).__name__}: {error}'
            self.diagnostics.reject('control', self._refusal)
            self._publish_command(0.0, answered)
            self.saturation = ''
        else:
            try:  # the identification's fit, the command out: a failure is reported, not sent
                self._active().after_step(now)
            except (ValueError, ArithmeticError, osqp.OSQPException) as error:
                self.diagnostics.reject('identification', f'{type(error).__name__}: {error}')
        self._update_status()

    def _saturation(self, result, gamma):
        """
        Classify, count and report a step limited by the rate or articulation bound.

        :param gamma: the articulation the step leads to (MPC: the predicted next one; pure
            pursuit: its target)
        """
        kinds = saturation_kinds(result, gamma, self._params)
        self.saturation = ', '.join(kinds)
        values = self.diagnostics.values
        values['saturated'] = bool(kinds)
        values['saturation'] = self.saturation or 'none'
        if kinds:
            self.saturated_steps += 1
            values['saturated_steps'] = self.saturated_steps
            self.get_logger().warn(f'saturated at the {self.saturation} bound: the path asks '
                                   'for more than the vehicle can turn', throttle_duration_sec=5.0)

    def _publish_predicted_path(self, xy, yaw, predicted, beta, frame, stamp_msg):
        """Publish the MPC's predicted poses (built only for a subscriber, as the mode is)."""
        poses, headings = predicted_poses(xy, yaw, predicted, beta,
                                          self._params['error_definition'])
        if np.all(np.isfinite(poses)) and np.all(np.isfinite(headings)):
            self._path_pub.publish(path_to_msg(poses, headings, frame, stamp_msg,
                                               spacing=self._params['control_period']))
        else:
            self.diagnostics.reject('output', 'non-finite predicted path, not published')

    def _publish_command(self, u, stamp):
        """Publish ``u`` stamped ``stamp`` (the state it answers); 0.0 instead of non-finite."""
        u = float(u)
        if not math.isfinite(u):
            self._refusal = f'non-finite command {u}; 0.0 published'
            self.diagnostics.reject('command', self._refusal)
            u = 0.0
        self._last_command_msg = articulation_command(u, stamp, self._params['joint_name'])
        self._command_pub.publish(self._last_command_msg)
        if self._rate_pub is not None and self._rate_pub.get_subscription_count():
            self._rate_pub.publish(Float64(data=u))
        self.last_command = u
        self.commands += 1
        self.diagnostics.values['commands'] = self.commands
        self.diagnostics.values['last_command_rad_s'] = f'{u:.5f}'

    # ----------------------------------------------------------------------------------- status
    def _on_status_timer(self):
        self.diagnostics.values.update(self.timing.summary())
        self.diagnostics.values.update(identification_values(self._active()))
        if self._params['trigger'] in SYNCED:
            self.diagnostics.values['skipped_stamps'] = self.instants.skipped
        self._update_status()

    def _update_status(self):
        if not self.active:
            return  # the deactivation set the status
        now = self._now()
        for kind in self._required() + ('slip_estimate',):
            if kind in self._received:
                self.diagnostics.values[f'age.{kind}_s'] = f'{now - self._received[kind]:.3f}'
        stale = self._stale_inputs()
        diagnostics = self.diagnostics
        if stale:
            zero = self._params['trigger'] != 'input'
            diagnostics.set_status('ERROR', 'stale input: ' + ', '.join(stale)
                                   + ('; commanding 0.0' if zero else '; waiting'))
            return
        if self._mismatch is not None:
            diagnostics.set_status('ERROR', self._mismatch)
            return
        missing = [kind for kind in self._required() if kind not in self.latest]
        if missing:
            diagnostics.set_status('WARN', 'waiting for ' + ', '.join(missing))
            return
        if self._refusal is not None:
            diagnostics.set_status('ERROR', f'last step commanded 0.0: {self._refusal}')
            return
        if self.goal_reached:
            diagnostics.set_status('OK', 'goal reached: commanding 0.0')
            return
        result = self.last_result
        if 'slip_estimate' not in self.latest:
            diagnostics.set_status('WARN', 'no slip estimate yet: zero slip, mode 1')
            return
        if result is not None and getattr(result, 'fallback', ''):
            diagnostics.set_status('WARN', f'solver {result.status}: {result.fallback} used')
            return
        if self._waited is not None:
            diagnostics.set_status('WARN', f'lockstep: the simulator waited on state '
                                           f'{self._waited:.3f} s, less than control_period = '
                                           f'{self._params["control_period"]} s after the last '
                                           'answered: is its control_period shorter?')
            return
        if result is not None and getattr(result, 'beyond_last_set', False):
            diagnostics.set_status('WARN', 'slip beyond the last set: last mode')
            return
        if self.saturation:
            diagnostics.set_status('WARN', f'saturated at the {self.saturation} bound')
            return
        diagnostics.set_status('OK', f'{self._params["controller"]} running'
                               + (f', mode {result.mode}' if hasattr(result, 'mode') else ''))


def main(args=None):
    """Run the switching_mpc node."""
    run_node(SwitchingMpc, args)


if __name__ == '__main__':
    main()
